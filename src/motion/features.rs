//! The discriminator input s^d of HWC-LoCo A.6: `[q, v, w, roll, pitch, k]` — joint
//! positions, base linear and angular velocity (base frame), roll, pitch, and the 12
//! keypoints in the base frame (63 values for H1, 67 for G1). The retargeted clips and the
//! simulated robot are both turned into rows by [`write_row`], so the two sides of the
//! motion prior cannot drift apart.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};

use crate::robot::spec::Robot;

/// Values per row for `dofs` joints and `keypoints` keypoints.
pub fn dim(dofs: usize, keypoints: usize) -> usize {
    dofs + 3 + 3 + 2 + 3 * keypoints
}

/// Values are clamped to +- this: a state that extreme (a diverging simulation, an
/// extreme start) carries no style information and would only blow up the critic.
pub const CLAMP: f64 = 50.0;

/// Appends one row (non-finite values become 0, the rest are clamped to +- CLAMP).
pub fn write_row(
    q: &[f64],
    lin_vel: [f64; 3],
    ang_vel: [f64; 3],
    roll: f64,
    pitch: f64,
    keypoints: impl IntoIterator<Item = [f64; 3]>,
    out: &mut Vec<f32>,
) {
    let f = |v: f64| {
        if v.is_finite() {
            v.clamp(-CLAMP, CLAMP) as f32
        } else {
            0.0
        }
    };
    out.extend(q.iter().map(|v| f(*v)));
    out.extend(lin_vel.iter().map(|v| f(*v)));
    out.extend(ang_vel.iter().map(|v| f(*v)));
    out.push(f(roll));
    out.push(f(pitch));
    for k in keypoints {
        out.extend(k.iter().map(|v| f(*v)));
    }
}

/// The row of a simulated robot: base rotation, joint positions and base-frame
/// velocities; the keypoints come from the robot's own kinematics.
pub fn robot_row(
    robot: &Robot,
    rotation: &UnitQuaternion<f64>,
    q: &[f64],
    lin_vel: &Vector3<f64>,
    ang_vel: &Vector3<f64>,
    out: &mut Vec<f32>,
) {
    let poses = robot.model.forward(q, &Isometry3::identity());
    let (roll, pitch, _) = rotation.euler_angles();
    let kps = robot.control.iter().flat_map(|c| {
        c.keypoints.iter().map(|k| {
            let p = poses[k.link] * Point3::from(k.offset);
            [p.x, p.y, p.z]
        })
    });
    write_row(
        q,
        [lin_vel.x, lin_vel.y, lin_vel.z],
        [ang_vel.x, ang_vel.y, ang_vel.z],
        roll,
        pitch,
        kps,
        out,
    );
}

/// Expert rows from a `retarget` output directory (`clips.safetensors` + `clips.json`).
pub struct ExpertSet {
    pub dim: usize,
    pub rows: Vec<f32>,
    pub clips: usize,
    pub robot: String,
}

impl ExpertSet {
    pub fn frames(&self) -> usize {
        self.rows.len() / self.dim.max(1)
    }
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
pub fn load_expert(dir: &Path, robot: &Robot) -> Result<ExpertSet> {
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
