//! What a report is built from: the stage outputs it reads, and their JSON files.

use std::collections::BTreeMap;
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

/// Numeric columns of a CSV by header (empty cells are NaN: "not measured").
pub(crate) fn read_csv(p: &Path) -> Result<BTreeMap<String, Vec<f64>>> {
    let mut r = csv::Reader::from_path(p).with_context(|| format!("reading {}", p.display()))?;
    let headers: Vec<String> = r.headers()?.iter().map(str::to_string).collect();
    let mut cols: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for rec in r.records() {
        let rec = rec?;
        for (h, v) in headers.iter().zip(rec.iter()) {
            cols.entry(h.clone())
                .or_default()
                .push(v.parse().unwrap_or(f64::NAN));
        }
    }
    Ok(cols)
}

/// A stage output's metrics flattened to dotted keys (none where it has no metrics.json).
pub(crate) fn flat_metrics(dir: &Path) -> Result<BTreeMap<String, f64>> {
    if !dir.join("metrics.json").is_file() {
        return Ok(BTreeMap::new());
    }
    crate::pipeline::store::read_metrics(dir)
}
