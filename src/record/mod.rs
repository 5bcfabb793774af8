//! Recordings: MCAP files that Foxglove opens. 3D content uses Foxglove's well-known
//! `foxglove.SceneUpdate` schema; other data goes on JSON-schema channels. Training curves
//! also go to TensorBoard event files (`tfevents`).

pub mod scene;
pub mod tfevents;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result, anyhow};

pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
    /// For error messages (a full disk or a file-size limit shows up on a later write).
    path: std::path::PathBuf,
}

impl Recorder {
    pub fn create(path: &Path) -> Result<Recorder> {
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile("")
            .library("hwcpipe")
            .create(BufWriter::new(file))
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
        Ok(Recorder {
            writer,
            channels: BTreeMap::new(),
            sequence: 0,
            path: path.to_path_buf(),
        })
    }

    /// A JSON channel on `topic` with a JSON schema named `schema` (Foxglove renders
    /// well-known names such as `foxglove.SceneUpdate` natively).
    pub fn channel(
        &mut self,
        topic: &str,
        schema: &str,
        json_schema: &serde_json::Value,
    ) -> Result<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = self
            .writer
            .add_schema(
                schema,
                "jsonschema",
                serde_json::to_string(json_schema)?.as_bytes(),
            )
            .map_err(|e| anyhow!("{}: {e}", self.path.display()))?;
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(|e| anyhow!("{}: {e}", self.path.display()))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one message at `time_ns` (log and publish time: simulated time, so two
    /// recordings of the same run are byte-identical).
    pub fn write(&mut self, channel: u16, time_ns: u64, message: &serde_json::Value) -> Result<()> {
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.writer
            .write_to_known_channel(&header, serde_json::to_string(message)?.as_bytes())
            .map_err(|e| anyhow!("{}: {e}", self.path.display()))
    }

    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .map_err(|e| anyhow!("{}: {e}", self.path.display()))?;
        Ok(())
    }
}
