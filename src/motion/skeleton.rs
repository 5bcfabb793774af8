//! Human forward kinematics for ASF/AMC: world positions and orientations of every bone,
//! in metres, in the robot convention (x forward in the rest pose, y left, z up).
//!
//! Acclaim convention: bone i has a local frame C_i (its `axis`) and a rest offset
//! d_i * length_i given in world coordinates. A motion rotation M_i acts in the local
//! frame, so in rest-world terms it is C_i M_i C_i^-1, and world rotations accumulate
//! down the tree: G_i = G_parent C_i M_i C_i^-1; the bone ends at start + G_i d_i l_i.

use nalgebra::{Point3, Unit, UnitQuaternion, Vector3};

use super::amc::Amc;
use super::asf::{Asf, AxisOrder, Dof};

/// CMU is y-up with the rest pose facing +z and its left side at +x. This rotation gives
/// the robot convention instead — x forward, y left, z up: (x, y, z) -> (z, x, y).
pub fn cmu_to_robot_frame() -> UnitQuaternion<f64> {
    // The cyclic permutation of the axes is a rotation of 120 degrees about (1, 1, 1).
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.5, 0.5, 0.5, 0.5))
}

fn axis_rotation(axis: usize, angle: f64) -> UnitQuaternion<f64> {
    let a = match axis {
        0 => Vector3::x_axis(),
        1 => Vector3::y_axis(),
        _ => Vector3::z_axis(),
    };
    UnitQuaternion::from_axis_angle(&a, angle)
}

/// Euler angles applied in `order` (the first axis of the order is applied first).
pub fn euler(angles: [f64; 3], order: AxisOrder) -> UnitQuaternion<f64> {
    let mut q = UnitQuaternion::identity();
    for &ax in &order {
        q = axis_rotation(ax, angles[ax]) * q;
    }
    q
}

/// One frame of the human: per bone, where it starts and ends and how its local frame is
/// oriented, all in the z-up world in metres.
#[derive(Clone, Debug)]
pub struct HumanPose {
    pub root_position: Point3<f64>,
    pub root_orientation: UnitQuaternion<f64>,
    pub bone_start: Vec<Point3<f64>>,
    pub bone_end: Vec<Point3<f64>>,
    pub bone_frame: Vec<UnitQuaternion<f64>>,
    /// Each bone's rotation relative to the rest pose, in world axes (G_i seen in the
    /// robot frame): what retargeting applies to the robot's own rest directions.
    pub bone_rotation: Vec<UnitQuaternion<f64>>,
    /// The root's rotation relative to the rest pose, in world axes.
    pub root_rotation: UnitQuaternion<f64>,
}

/// An ASF skeleton prepared for repeated forward kinematics.
pub struct Skeleton<'a> {
    pub asf: &'a Asf,
    c: Vec<UnitQuaternion<f64>>,
    offsets: Vec<Vector3<f64>>,
    root_c: UnitQuaternion<f64>,
    /// Bones with parents before children.
    order: Vec<usize>,
    unit_m: f64,
}

impl<'a> Skeleton<'a> {
    pub fn new(asf: &'a Asf) -> Skeleton<'a> {
        let unit_m = asf.length_to_m();
        let c = asf
            .bones
            .iter()
            .map(|b| euler(b.axis, b.axis_order))
            .collect();
        let offsets = asf
            .bones
            .iter()
            .map(|b| Vector3::from(b.direction) * b.length * unit_m)
            .collect();
        let mut order = Vec::with_capacity(asf.bones.len());
        let mut stack: Vec<usize> = asf.root.children.iter().rev().copied().collect();
        while let Some(i) = stack.pop() {
            order.push(i);
            stack.extend(asf.bones[i].children.iter().rev().copied());
        }
        Skeleton {
            asf,
            c,
            offsets,
            root_c: euler(asf.root.orientation, asf.root.axis_order),
            order,
            unit_m,
        }
    }

    /// The pose of one frame (`root` in root order, `bones[i]` in bone i's dof order).
    pub fn pose(&self, root: &[f64], bones: &[Vec<f64>]) -> HumanPose {
        let asf = self.asf;
        let mut pos = Vector3::from(asf.root.position) * self.unit_m;
        let mut rot = [0.0; 3];
        for (d, v) in asf.root.order.iter().zip(root) {
            match d {
                Dof::Tx => pos.x = v * self.unit_m,
                Dof::Ty => pos.y = v * self.unit_m,
                Dof::Tz => pos.z = v * self.unit_m,
                Dof::Rx => rot[0] = *v,
                Dof::Ry => rot[1] = *v,
                Dof::Rz => rot[2] = *v,
                Dof::L => {}
            }
        }
        let m_root = euler(rot, asf.root.axis_order);
        let g_root = self.root_c * m_root * self.root_c.inverse();
        let n = asf.bones.len();
        let mut g = vec![UnitQuaternion::identity(); n];
        let mut start = vec![Point3::origin(); n];
        let mut end = vec![Point3::origin(); n];
        let root_point = Point3::from(pos);
        for &i in &self.order {
            let b = &asf.bones[i];
            let mut m = UnitQuaternion::identity();
            if let Some(vals) = bones.get(i) {
                for (d, v) in b.dofs.iter().zip(vals) {
                    let ax = match d {
                        Dof::Rx => 0,
                        Dof::Ry => 1,
                        Dof::Rz => 2,
                        _ => continue,
                    };
                    m = axis_rotation(ax, *v) * m;
                }
            }
            let (g_parent, s) = match b.parent {
                Some(p) => (g[p], end[p]),
                None => (g_root, root_point),
            };
            g[i] = g_parent * self.c[i] * m * self.c[i].inverse();
            start[i] = s;
            end[i] = s + g[i] * self.offsets[i];
        }
        let w = cmu_to_robot_frame();
        HumanPose {
            root_position: w * root_point,
            root_orientation: w * g_root * self.root_c,
            bone_start: start.iter().map(|p| w * p).collect(),
            bone_end: end.iter().map(|p| w * p).collect(),
            bone_frame: g.iter().zip(&self.c).map(|(gi, ci)| w * gi * ci).collect(),
            bone_rotation: g.iter().map(|gi| w * gi * w.inverse()).collect(),
            root_rotation: w * g_root * w.inverse(),
        }
    }

    pub fn poses(&self, amc: &Amc) -> Vec<HumanPose> {
        (0..amc.frames())
            .map(|f| self.pose(&amc.root[f], &amc.values[f]))
            .collect()
    }

    pub fn bone_index(&self, name: &str) -> Option<usize> {
        self.asf.by_name.get(name).copied()
    }
}

/// Mean horizontal root speed (m/s) over a motion sampled at `rate_hz`.
pub fn mean_root_speed(poses: &[HumanPose], rate_hz: f64) -> f64 {
    if poses.len() < 2 {
        return 0.0;
    }
    let path: f64 = poses
        .windows(2)
        .map(|w| {
            let d = w[1].root_position - w[0].root_position;
            (d.x * d.x + d.y * d.y).sqrt()
        })
        .sum();
    path / ((poses.len() - 1) as f64 / rate_hz)
}

/// A rotation that maps `from` onto `to` (both non-zero).
pub fn rotation_between(from: &Vector3<f64>, to: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(from, to).unwrap_or_else(|| {
        // Opposite vectors: any perpendicular axis works.
        let perp = from.cross(&Vector3::x());
        let axis = if perp.norm() > 1e-9 {
            perp
        } else {
            from.cross(&Vector3::y())
        };
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), std::f64::consts::PI)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_applies_the_first_axis_first() {
        let q = euler(
            [
                std::f64::consts::FRAC_PI_2,
                0.0,
                std::f64::consts::FRAC_PI_2,
            ],
            [0, 1, 2],
        );
        // x first: y -> z, then z about z stays z.
        let v = q * Vector3::y();
        assert!((v - Vector3::z()).norm() < 1e-12, "{v}");
    }

    #[test]
    fn cmu_axes_become_forward_left_up() {
        let w = cmu_to_robot_frame();
        assert!((w * Vector3::y() - Vector3::z()).norm() < 1e-12, "up");
        assert!((w * Vector3::z() - Vector3::x()).norm() < 1e-12, "forward");
        assert!((w * Vector3::x() - Vector3::y()).norm() < 1e-12, "left");
    }
}
