//! Zero-moment point and the feasibility indicator of HWC-LoCo eq. (11), (12):
//! p_zmp = p_com - z_com / g * a_com (x, y), with the CoM acceleration from the current and
//! previous CoM velocities, and phi = |p_zmp - p_ac| for the centre p_ac of the support
//! polygon of the feet in contact.

use nalgebra::{Vector2, Vector3};

pub const GRAVITY: f64 = 9.81;
/// Vertical ground force above which a foot counts as in contact (N).
pub const CONTACT_FORCE_N: f64 = 5.0;
/// phi and the ZMP offset are capped at this distance (m): beyond it the ZMP is simply
/// infeasible, and an uncapped value (a CoM jolt in a fall gives 10^3 m and more) made
/// the Lagrangian cost overflow the value loss.
pub const MAX_PHI_M: f64 = 1.0;

#[derive(Clone, Debug, Default)]
pub struct ZmpTracker {
    prev_velocity: Option<Vector3<f64>>,
}

#[derive(Clone, Copy, Debug)]
pub struct Zmp {
    pub point: Vector2<f64>,
    pub support_centre: Vector2<f64>,
    pub phi: f64,
    pub feet_in_contact: usize,
}

impl ZmpTracker {
    /// One update per control step of length `dt`. The support centre is the mean of the
    /// sole centres of the feet in contact (of all feet when none is).
    pub fn update(
        &mut self,
        com: Vector3<f64>,
        com_velocity: Vector3<f64>,
        dt: f64,
        soles: &[Vector3<f64>],
        forces: &[Vector3<f64>],
    ) -> Zmp {
        let acc = match self.prev_velocity {
            Some(prev) if dt > 0.0 => (com_velocity - prev) / dt,
            _ => Vector3::zeros(),
        };
        self.prev_velocity = Some(com_velocity);
        let point = com.xy() - com.z / GRAVITY * acc.xy();
        let touching: Vec<&Vector3<f64>> = soles
            .iter()
            .zip(forces)
            .filter(|(_, f)| f.z > CONTACT_FORCE_N)
            .map(|(s, _)| s)
            .collect();
        let used: Vec<&Vector3<f64>> = if touching.is_empty() {
            soles.iter().collect()
        } else {
            touching.clone()
        };
        let support_centre =
            used.iter().map(|s| s.xy()).sum::<Vector2<f64>>() / used.len().max(1) as f64;
        let offset = point - support_centre;
        let dist = offset.norm();
        let point = if dist > MAX_PHI_M {
            support_centre + offset * (MAX_PHI_M / dist)
        } else if dist.is_finite() {
            point
        } else {
            support_centre
        };
        Zmp {
            point,
            support_centre,
            phi: (point - support_centre).norm(),
            feet_in_contact: touching.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zmp_of_a_resting_body_is_below_its_com_and_shifts_against_acceleration() {
        let mut t = ZmpTracker::default();
        let soles = [Vector3::new(0.0, 0.1, 0.0), Vector3::new(0.0, -0.1, 0.0)];
        let forces = [Vector3::new(0.0, 0.0, 100.0); 2];
        let com = Vector3::new(0.02, 0.0, 1.0);
        let z = t.update(com, Vector3::zeros(), 0.01, &soles, &forces);
        assert!((z.point - Vector2::new(0.02, 0.0)).norm() < 1e-12);
        assert!((z.phi - 0.02).abs() < 1e-12);
        assert_eq!(z.feet_in_contact, 2);
        // Accelerating forward at 1 m/s^2 moves the ZMP back by z/g.
        let z = t.update(com, Vector3::new(0.01, 0.0, 0.0), 0.01, &soles, &forces);
        assert!((z.point.x - (0.02 - 1.0 / GRAVITY)).abs() < 1e-9);
    }
}
