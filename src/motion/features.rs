//! The discriminator input s^d of HWC-LoCo A.6: `[q, v, w, roll, pitch, k]` — joint
//! positions, base linear and angular velocity (base frame), roll, pitch, and the 12
//! keypoints in the base frame (63 values for H1, 67 for G1). The retargeted clips and the
//! simulated robot are both turned into rows by [`write_row`], so the two sides of the
//! motion prior cannot drift apart.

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
