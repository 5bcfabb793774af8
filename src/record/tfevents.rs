//! TensorBoard event files (`events.out.tfevents.*`), so `tensorboard --logdir` shows the
//! training curves.
//!
//! The format is TensorFlow's record file: each record is its length (u64, little-endian),
//! the masked CRC-32C of those 8 bytes, the payload, and the payload's masked CRC-32C. A
//! payload is an `Event` protobuf (tensorflow/core/util/event.proto); the first one carries
//! the file version, the others a `Summary` of scalars at a step. Only the fields written
//! here are declared.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use prost::Message;

#[derive(Clone, PartialEq, Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(string, optional, tag = "3")]
    file_version: Option<String>,
    #[prost(message, optional, tag = "5")]
    summary: Option<Summary>,
}

#[derive(Clone, PartialEq, Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

#[derive(Clone, PartialEq, Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// The CRC the record format stores: CRC-32C, rotated and offset so that a CRC of data
/// holding CRCs is not itself trivial.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Where the wall time of each event comes from.
#[derive(Clone, Copy, Debug)]
pub enum Clock {
    /// The system clock, for live logs.
    Wall,
    /// Always 0, for artifacts: their bytes must not depend on when they were made.
    Zero,
}

impl Clock {
    fn now(self) -> f64 {
        match self {
            Clock::Wall => std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            Clock::Zero => 0.0,
        }
    }
}

/// Appends events to one event file, flushing after each step so a reader follows live.
pub struct EventWriter {
    out: BufWriter<File>,
    clock: Clock,
    path: PathBuf,
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<name>` (TensorBoard reads every file of a run
    /// directory whose name holds `tfevents`) and writes the version record.
    pub fn create(dir: &Path, name: &str, clock: Clock) -> Result<EventWriter> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join(format!("events.out.tfevents.{name}"));
        let file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut w = EventWriter {
            out: BufWriter::new(file),
            clock,
            path,
        };
        w.event(&Event {
            wall_time: clock.now(),
            step: 0,
            file_version: Some("brain.Event:2".into()),
            summary: None,
        })?;
        w.flush()?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the scalars of one step (non-finite values included, as TensorBoard shows
    /// them).
    pub fn scalars(&mut self, step: u64, values: &[(String, f64)]) -> Result<()> {
        let summary = Summary {
            value: values
                .iter()
                .map(|(tag, v)| SummaryValue {
                    tag: tag.clone(),
                    simple_value: Some(*v as f32),
                })
                .collect(),
        };
        self.event(&Event {
            wall_time: self.clock.now(),
            step: step as i64,
            file_version: None,
            summary: Some(summary),
        })?;
        self.flush()
    }

    fn event(&mut self, e: &Event) -> Result<()> {
        let data = e.encode_to_vec();
        let len = (data.len() as u64).to_le_bytes();
        let mut record = Vec::with_capacity(data.len() + 16);
        record.extend_from_slice(&len);
        record.extend_from_slice(&masked_crc(&len).to_le_bytes());
        record.extend_from_slice(&data);
        record.extend_from_slice(&masked_crc(&data).to_le_bytes());
        self.out
            .write_all(&record)
            .with_context(|| format!("cannot write {}", self.path.display()))
    }

    fn flush(&mut self) -> Result<()> {
        self.out
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

/// A live event file beside a stage's log, written as training goes: best effort, like
/// the log (a file that cannot be written never fails the stage; it warns once).
pub struct LiveEvents {
    writer: std::sync::Mutex<Option<EventWriter>>,
}

impl LiveEvents {
    /// Starts a new file in `dir` (one per attempt: TensorBoard joins a run's files, and a
    /// resumed stage goes on from its checkpoint's step).
    pub fn start(dir: &Path) -> LiveEvents {
        let secs = Clock::Wall.now() as u64;
        let name = format!("{secs}.{}", std::process::id());
        let writer = EventWriter::create(dir, &name, Clock::Wall)
            .map_err(|e| tracing::warn!("no live TensorBoard curves: {e:#}"))
            .ok();
        LiveEvents {
            writer: std::sync::Mutex::new(writer),
        }
    }

    pub fn scalars(&self, step: u64, values: &[(String, f64)]) {
        let mut guard = self
            .writer
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some(w) = guard.as_mut()
            && let Err(e) = w.scalars(step, values)
        {
            tracing::warn!("live TensorBoard curves stop: {e:#}");
            *guard = None;
        }
    }
}

/// A curve row's numeric fields as TensorBoard scalars, tagged `group/field` with the
/// group from `group_of` (TensorBoard draws a section per group). Undefined cells (None)
/// are left out, as curves.csv leaves them empty.
pub fn row_scalars<T: serde::Serialize>(
    row: &T,
    skip: &[&str],
    group_of: &dyn Fn(&str) -> &'static str,
) -> Vec<(String, f64)> {
    let Ok(serde_json::Value::Object(fields)) = serde_json::to_value(row) else {
        return Vec::new();
    };
    fields
        .iter()
        .filter(|(k, _)| !skip.contains(&k.as_str()))
        .filter_map(|(k, v)| v.as_f64().map(|x| (format!("{}/{k}", group_of(k)), x)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masked_crc_is_tensorflows() {
        // CRC-32C("123456789") = 0xE3069283, the standard check value.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(
            masked_crc(b"123456789"),
            0xE306_9283u32.rotate_right(15).wrapping_add(0xa282_ead8)
        );
    }

    #[test]
    fn records_are_framed_with_their_length_and_crcs() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path(), "t", Clock::Zero).unwrap();
        w.scalars(3, &[("a/b".into(), 1.5)]).unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        let mut at = 0;
        let mut events = Vec::new();
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            let crc_len = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap());
            assert_eq!(crc_len, masked_crc(&bytes[at..at + 8]));
            let data = &bytes[at + 12..at + 12 + len];
            let crc = u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap());
            assert_eq!(crc, masked_crc(data));
            events.push(Event::decode(data).unwrap());
            at += 16 + len;
        }
        assert_eq!(events.len(), 2);
        assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
        let s = events[1].summary.as_ref().unwrap();
        assert_eq!(events[1].step, 3);
        assert_eq!(s.value[0].tag, "a/b");
        assert_eq!(s.value[0].simple_value, Some(1.5));
    }
}
