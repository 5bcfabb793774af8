//! Robot states as rows of a table (HWC-LoCo A.4 "Extreme-Case Analysis"): what the
//! `uncertainty_set` stage collects before falls and near-falls, and what the recovery
//! policy's extreme resets start from.
//!
//! A row is [base height above the terrain, roll, pitch, base-frame linear velocity (3),
//! base-frame angular velocity (3), q (dofs), qd (dofs)]; `columns` names them.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use safetensors::Dtype;
use safetensors::tensor::TensorView;

/// Values before the joint blocks.
pub const BASE_COLUMNS: [&str; 9] = [
    "base_height",
    "roll",
    "pitch",
    "lin_vel_x",
    "lin_vel_y",
    "lin_vel_z",
    "ang_vel_x",
    "ang_vel_y",
    "ang_vel_z",
];

/// Column names for a robot with these dofs.
pub fn columns<S: AsRef<str>>(dof_names: &[S]) -> Vec<String> {
    let mut c: Vec<String> = BASE_COLUMNS.iter().map(|s| s.to_string()).collect();
    c.extend(dof_names.iter().map(|n| format!("q.{}", n.as_ref())));
    c.extend(dof_names.iter().map(|n| format!("qd.{}", n.as_ref())));
    c
}

pub fn row_len(dofs: usize) -> usize {
    BASE_COLUMNS.len() + 2 * dofs
}

/// One row, decoded.
#[derive(Clone, Debug, PartialEq)]
pub struct StartState {
    pub height: f64,
    pub roll: f64,
    pub pitch: f64,
    pub lin_vel: [f64; 3],
    pub ang_vel: [f64; 3],
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
}

impl StartState {
    pub fn write_row(&self, out: &mut Vec<f32>) {
        out.extend([self.height, self.roll, self.pitch].map(|v| v as f32));
        out.extend(self.lin_vel.map(|v| v as f32));
        out.extend(self.ang_vel.map(|v| v as f32));
        out.extend(self.q.iter().map(|v| *v as f32));
        out.extend(self.qd.iter().map(|v| *v as f32));
    }

    pub fn from_row(row: &[f32], dofs: usize) -> StartState {
        let v = |i: usize| row[i] as f64;
        let b = BASE_COLUMNS.len();
        StartState {
            height: v(0),
            roll: v(1),
            pitch: v(2),
            lin_vel: [v(3), v(4), v(5)],
            ang_vel: [v(6), v(7), v(8)],
            q: (0..dofs).map(|d| v(b + d)).collect(),
            qd: (0..dofs).map(|d| v(b + dofs + d)).collect(),
        }
    }
}

/// A table of rows with their column names.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateTable {
    pub columns: Vec<String>,
    /// Row-major, `columns.len()` values per row.
    pub values: Vec<f32>,
}

impl StateTable {
    pub fn new(columns: Vec<String>) -> StateTable {
        StateTable {
            columns,
            values: Vec::new(),
        }
    }

    pub fn width(&self) -> usize {
        self.columns.len()
    }

    pub fn rows(&self) -> usize {
        self.values.len() / self.width().max(1)
    }

    pub fn row(&self, i: usize) -> &[f32] {
        let w = self.width();
        &self.values[i * w..(i + 1) * w]
    }

    pub fn column(&self, c: usize) -> impl Iterator<Item = f32> + '_ {
        let w = self.width();
        self.values.iter().skip(c).step_by(w.max(1)).copied()
    }
}

/// Writes named tables (same columns) to one safetensors file; the columns go in the
/// metadata as JSON.
pub fn save(path: &Path, tables: &[(&str, &StateTable)]) -> Result<()> {
    let Some((_, first)) = tables.first() else {
        bail!("no state tables to write");
    };
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tables
        .iter()
        .map(|(name, t)| {
            let data: Vec<u8> = t.values.iter().flat_map(|v| v.to_le_bytes()).collect();
            (name.to_string(), data, vec![t.rows(), t.width()])
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(n, d, shape)| TensorView::new(Dtype::F32, shape.clone(), d).map(|v| (n.clone(), v)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| anyhow!("safetensors: {e}"))?;
    let meta = std::collections::HashMap::from([(
        "columns".to_string(),
        serde_json::to_string(&first.columns)?,
    )]);
    let out = safetensors::tensor::serialize(views, Some(meta))
        .map_err(|e| anyhow!("safetensors: {e}"))?;
    crate::core::files::write(path, out)
}

/// Reads one table back.
pub fn load(path: &Path, name: &str) -> Result<StateTable> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let columns: Vec<String> = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("columns"))
        .ok_or_else(|| anyhow!("{}: no `columns` in the metadata", path.display()))
        .and_then(|c| {
            serde_json::from_str(c).map_err(|e| anyhow!("{}: columns: {e}", path.display()))
        })?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let t = st
        .tensor(name)
        .map_err(|e| anyhow!("{}: tensor `{name}`: {e}", path.display()))?;
    if t.dtype() != Dtype::F32 || t.shape().len() != 2 || t.shape()[1] != columns.len() {
        bail!(
            "{}: tensor `{name}` is {:?} {:?}, expected F32 [rows, {}]",
            path.display(),
            t.dtype(),
            t.shape(),
            columns.len()
        );
    }
    let values = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok(StateTable { columns, values })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_and_files_round_trip() {
        let names = vec!["a".to_string(), "b".to_string()];
        let s = StartState {
            height: 0.9,
            roll: 0.1,
            pitch: -0.2,
            lin_vel: [1.0, 0.0, -0.5],
            ang_vel: [0.0, 0.25, 2.0],
            q: vec![0.5, -0.5],
            qd: vec![3.0, -4.0],
        };
        let mut t = StateTable::new(columns(&names));
        s.write_row(&mut t.values);
        s.write_row(&mut t.values);
        assert_eq!(t.rows(), 2);
        assert_eq!(t.width(), row_len(2));
        let back = StartState::from_row(t.row(1), 2);
        assert!((back.pitch + 0.2).abs() < 1e-6 && back.qd == vec![3.0, -4.0]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.safetensors");
        save(
            &p,
            &[
                ("extreme", &t),
                ("normal", &StateTable::new(t.columns.clone())),
            ],
        )
        .unwrap();
        assert_eq!(load(&p, "extreme").unwrap(), t);
        assert_eq!(load(&p, "normal").unwrap().rows(), 0);
        assert!(load(&p, "missing").is_err());
    }
}
