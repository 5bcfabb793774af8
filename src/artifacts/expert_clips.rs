//! A `retarget` output: `clips.json` (robot, rates, joint and keypoint names, and per clip
//! its name, label and frame counts) and `clips.safetensors` (per clip `<name>.<field>`
//! f32 tensors: root_pos, root_quat_xyzw, dof_pos, dof_vel, keypoints_base, base_lin_vel,
//! base_ang_vel, roll, pitch). Read back as the motion prior's expert rows.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use serde_json::json;

use crate::motion::features::{ExpertSet, dim, write_row};
use crate::motion::retarget::RobotClip;
use crate::robot::spec::Robot;

/// Where a retargeted clip came from.
pub struct ClipSource<'a> {
    pub name: &'a str,
    pub label: &'a str,
    /// The mocap frame range used.
    pub source_frames: [usize; 2],
}

pub fn write(
    out: &Path,
    robot: &Robot,
    clips: &[ClipSource<'_>],
    results: &[RobotClip],
) -> Result<()> {
    write_tensors(out, clips, results)?;
    let control = robot
        .control
        .as_ref()
        .ok_or_else(|| anyhow!("robot has no control settings"))?;
    let kp_names: Vec<&str> = control.keypoints.iter().map(|k| k.name.as_str()).collect();
    let listing = json!({
        "robot": robot.name, "rate_hz": control.control_hz, "dof_names": robot.model.dof_names(),
        "keypoint_names": kp_names,
        "clips": clips.iter().zip(results).map(|(c, r)| json!({
            "name": c.name, "label": c.label, "frames": r.dof_pos.len(),
            "duration_s": r.dof_pos.len() as f64 / r.rate_hz, "source_frames": c.source_frames,
        })).collect::<Vec<_>>(),
    });
    crate::core::files::write(
        out.join("clips.json"),
        serde_json::to_string_pretty(&listing)?,
    )
}

fn write_tensors(out: &Path, clips: &[ClipSource<'_>], results: &[RobotClip]) -> Result<()> {
    use safetensors::Dtype;
    use safetensors::tensor::TensorView;
    let mut buffers: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    let mut add = |name: String, shape: Vec<usize>, values: Vec<f64>| {
        let bytes: Vec<u8> = values
            .iter()
            .flat_map(|v| (*v as f32).to_le_bytes())
            .collect();
        buffers.push((name, shape, bytes));
    };
    for (c, r) in clips.iter().zip(results) {
        let t = r.dof_pos.len();
        let n = r.dof_pos.first().map_or(0, Vec::len);
        let k = r.keypoints_base.first().map_or(0, Vec::len);
        let flat3 = |v: &[[f64; 3]]| v.iter().flatten().copied().collect::<Vec<f64>>();
        add(
            format!("{}.root_pos", c.name),
            vec![t, 3],
            flat3(&r.root_pos),
        );
        add(
            format!("{}.root_quat_xyzw", c.name),
            vec![t, 4],
            r.root_quat_xyzw.iter().flatten().copied().collect(),
        );
        add(
            format!("{}.dof_pos", c.name),
            vec![t, n],
            r.dof_pos.iter().flatten().copied().collect(),
        );
        add(
            format!("{}.dof_vel", c.name),
            vec![t, n],
            r.dof_vel.iter().flatten().copied().collect(),
        );
        add(
            format!("{}.keypoints_base", c.name),
            vec![t, k, 3],
            r.keypoints_base
                .iter()
                .flatten()
                .flatten()
                .copied()
                .collect(),
        );
        add(
            format!("{}.base_lin_vel", c.name),
            vec![t, 3],
            flat3(&r.base_lin_vel),
        );
        add(
            format!("{}.base_ang_vel", c.name),
            vec![t, 3],
            flat3(&r.base_ang_vel),
        );
        add(format!("{}.roll", c.name), vec![t], r.roll.clone());
        add(format!("{}.pitch", c.name), vec![t], r.pitch.clone());
    }
    let views = buffers
        .iter()
        .map(|(name, shape, bytes)| {
            Ok((
                name.clone(),
                TensorView::new(Dtype::F32, shape.clone(), bytes)?,
            ))
        })
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| anyhow!("safetensors: {e}"))?;
    // One metadata entry only: the header must serialize identically every time.
    let meta =
        std::collections::HashMap::from([("format".to_string(), "hwcpipe-clips/1".to_string())]);
    let bytes = safetensors::tensor::serialize(views, Some(meta))
        .map_err(|e| anyhow!("safetensors: {e}"))?;
    crate::core::files::write(out.join("clips.safetensors"), bytes)?;
    Ok(())
}

#[derive(serde::Deserialize)]
struct ClipsJson {
    robot: String,
    clips: Vec<ClipEntry>,
}

#[derive(serde::Deserialize)]
struct ClipEntry {
    name: String,
}

/// Loads every clip of a retarget output as s^d rows, checked against `robot`.
pub fn read(dir: &Path, robot: &Robot) -> Result<ExpertSet> {
    let listing_path = dir.join("clips.json");
    let listing: ClipsJson =
        serde_json::from_str(&std::fs::read_to_string(&listing_path).with_context(|| {
            format!(
                "cannot read {} (is it a retarget output?)",
                listing_path.display()
            )
        })?)
        .with_context(|| format!("{}: not a clip listing", listing_path.display()))?;
    if listing.robot != robot.name {
        bail!(
            "{}: the clips were retargeted to robot `{}`, the policy trains robot `{}`",
            listing_path.display(),
            listing.robot,
            robot.name
        );
    }
    let st_path = dir.join("clips.safetensors");
    let raw =
        std::fs::read(&st_path).with_context(|| format!("cannot read {}", st_path.display()))?;
    let st = safetensors::SafeTensors::deserialize(&raw)
        .with_context(|| format!("{}: not safetensors", st_path.display()))?;
    let get = |clip: &str, field: &str| -> Result<(Vec<usize>, Vec<f64>)> {
        let name = format!("{clip}.{field}");
        let t = st
            .tensor(&name)
            .map_err(|_| anyhow!("{}: no tensor `{name}`", st_path.display()))?;
        let v = t
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
            .collect();
        Ok((t.shape().to_vec(), v))
    };
    let n = robot.model.dof_count();
    let k = robot.control.as_ref().map_or(0, |c| c.keypoints.len());
    let d = dim(n, k);
    let mut rows = Vec::new();
    for c in &listing.clips {
        let (qs, q) = get(&c.name, "dof_pos")?;
        let (_, lin) = get(&c.name, "base_lin_vel")?;
        let (_, ang) = get(&c.name, "base_ang_vel")?;
        let (_, roll) = get(&c.name, "roll")?;
        let (_, pitch) = get(&c.name, "pitch")?;
        let (ks, kp) = get(&c.name, "keypoints_base")?;
        if qs.get(1) != Some(&n) || ks.get(1) != Some(&k) {
            bail!(
                "{}: clip {} has shape {qs:?} joints and {ks:?} keypoints; robot {} has {n} and {k}",
                st_path.display(),
                c.name,
                robot.name
            );
        }
        for t in 0..qs[0] {
            let v3 = |a: &[f64]| [a[3 * t], a[3 * t + 1], a[3 * t + 2]];
            write_row(
                &q[t * n..(t + 1) * n],
                v3(&lin),
                v3(&ang),
                roll[t],
                pitch[t],
                (0..k).map(|j| {
                    let o = (t * k + j) * 3;
                    [kp[o], kp[o + 1], kp[o + 2]]
                }),
                &mut rows,
            );
        }
    }
    if rows.is_empty() {
        bail!("{}: no frames", st_path.display());
    }
    Ok(ExpertSet {
        dim: d,
        rows,
        clips: listing.clips.len(),
        robot: listing.robot,
    })
}
