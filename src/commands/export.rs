//! `hwcpipe export`: a trained controller's acting files out of the store, into a folder
//! of the repository (`models/`), with a provenance file naming the stage and the lock
//! that vouch for them, so that a user and a test can run it without training.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::workspace::Workspace;
use crate::pipeline::config::display_path;
use crate::pipeline::lock;
use crate::pipeline::plan::{Planner, StageStatus, statuses};
use crate::pipeline::run;
use crate::pipeline::store::Store;

/// The provenance file `export` writes beside the files.
pub const PROVENANCE: &str = "provenance.toml";

/// Where exported files come from (`provenance.toml`).
#[derive(serde::Serialize, serde::Deserialize)]
pub struct Provenance {
    pub pipeline: String,
    pub lock: String,
    pub stage: String,
    pub kind: String,
    pub key: String,
    pub output: String,
}

/// Files of a stage output that record the training rather than act: curves, metrics,
/// TensorBoard events, and the discriminator (it scores motions; it does not act).
pub fn is_training_record(path: &str) -> bool {
    path == "curves.csv"
        || path == "metrics.json"
        || path.starts_with("events.out.tfevents")
        || path.starts_with("discriminator/")
}

/// Copies the acting files of stage `id` of `pipeline` (up to date in the store) into
/// `dir`, which must not exist or be empty, and writes its provenance.
pub fn export(
    ws: &Workspace,
    pipeline: &Path,
    sets: &[String],
    id: &str,
    dir: &Path,
) -> Result<i32> {
    let (p, dag) = ws.load(Some(pipeline), sets)?;
    run::check_ids(&p, &[id.to_string()], "export")?;
    let store = Store::existing(ws.store_dir.clone());
    let planner = Planner::new(&p);
    let all = statuses(&planner, &dag, &store, None, true);
    let Some((_, StageStatus::UpToDate { key, entry })) = all.into_iter().find(|(s, _)| s == id)
    else {
        bail!(
            "stage `{id}` has no up-to-date output; run `hwcpipe run {}` first",
            display_path(&ws.root, &p.file)
        );
    };
    refuse_non_empty(dir)?;
    let from = store.object_dir(&entry.output);
    let mut copied = 0usize;
    for (rel, file) in entry.files.iter().filter(|(f, _)| !is_training_record(f)) {
        let to = dir.join(rel);
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        std::fs::copy(from.join(rel), &to)
            .with_context(|| format!("copying {rel} to {}", to.display()))?;
        println!("{}  {rel}", crate::pipeline::hash::short(&file.hash));
        copied += 1;
    }
    let provenance = Provenance {
        pipeline: display_path(&ws.root, &p.file),
        lock: display_path(&ws.root, &lock::lock_path(&p.file)),
        stage: id.to_string(),
        kind: p.stages[id].kind.to_string(),
        key,
        output: entry.output.clone(),
    };
    let provenance = format!(
        "# Written by `hwcpipe export`: the stage these files are the acting part of, and the\n\
         # lock that vouches for them (each file's hash is in it, under the stage).\n{}",
        toml::to_string(&provenance)?
    );
    crate::core::files::write(dir.join(PROVENANCE), provenance)?;
    println!("{copied} files of stage `{id}` in {}", dir.display());
    Ok(0)
}

/// An export never mixes with older files: the folder is new or empty.
fn refuse_non_empty(dir: &Path) -> Result<()> {
    let entries: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(d) => d.filter_map(|e| e.ok().map(|e| e.path())).collect(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", dir.display())),
    };
    if !entries.is_empty() {
        bail!(
            "{} is not empty: remove it first (an export never mixes with older files)",
            dir.display()
        );
    }
    Ok(())
}
