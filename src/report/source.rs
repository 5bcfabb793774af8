//! What a report is built from: the stage outputs it reads, and their JSON files.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// One stage output to report on.
pub struct Source {
    /// The stage name (`goal_tracking`, `eval`, ...).
    pub label: String,
    pub dir: PathBuf,
}

/// A JSON file of a stage output; errors name the file.
pub(crate) fn read_json(p: &Path) -> Result<serde_json::Value> {
    let t = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    serde_json::from_str(&t).with_context(|| format!("{}", p.display()))
}
