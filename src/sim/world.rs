//! One robot on the ground, stepped by either physics backend: `tree` (this project's
//! reduced-coordinate tree dynamics, `sim::tree`) or `rapier` (rapier's multibody,
//! `sim::rapier`, kept as the cross-check and the sim2sim simulator). The env and every
//! tool talk to [`RobotWorld`]; which backend runs is the env's `physics` key.

use anyhow::Result;
use nalgebra::{Isometry3, Vector3};

use super::rapier::RapierWorld;
use super::terrain::Terrain;
use super::tree::TreeWorld;
pub use super::types::{Drive, Dynamics, Physics, SimOptions};
use crate::robot::spec::Robot;

/// One robot world, of either backend.
pub enum RobotWorld {
    Tree(Box<TreeWorld>),
    Rapier(Box<RapierWorld>),
}

macro_rules! each {
    ($self:expr, $w:ident => $e:expr) => {
        match $self {
            RobotWorld::Tree($w) => $e,
            RobotWorld::Rapier($w) => $e,
        }
    };
}

impl RobotWorld {
    /// The robot with its root at `base` and joints at `initial_q` (at rest), on `terrain`,
    /// in the backend `opts.physics` names.
    pub fn new(
        robot: &Robot,
        base: &Isometry3<f64>,
        initial_q: &[f64],
        opts: &SimOptions,
        terrain: &Terrain,
        dynamics: &Dynamics,
    ) -> Result<RobotWorld> {
        Ok(match opts.physics.unwrap_or_default() {
            Physics::Tree => RobotWorld::Tree(Box::new(TreeWorld::new(
                robot, base, initial_q, opts, terrain, dynamics,
            )?)),
            Physics::Rapier => RobotWorld::Rapier(Box::new(RapierWorld::new(
                robot, base, initial_q, opts, terrain, dynamics,
            )?)),
        })
    }

    pub fn physics(&self) -> Physics {
        match self {
            RobotWorld::Tree(_) => Physics::Tree,
            RobotWorld::Rapier(_) => Physics::Rapier,
        }
    }

    pub fn set_drive(&mut self, drive: Drive) {
        each!(self, w => w.set_drive(drive))
    }

    /// PD targets, gains and torque limits (per dof) for the next control step, without
    /// allocating (the env calls this at every step with randomized gains).
    pub fn set_pd(&mut self, targets: &[f64], kp: &[f64], kd: &[f64], tau: &[f64]) {
        each!(self, w => w.set_pd(targets, kp, kd, tau))
    }

    /// External force and torque (world frame, at each body's centre of mass) on every
    /// body, held until changed; `wrenches[k]` for body k, missing ones are zero.
    pub fn set_wrenches(&mut self, wrenches: &[(Vector3<f64>, Vector3<f64>)]) {
        each!(self, w => w.set_wrenches(wrenches))
    }

    /// Sets the root's linear (centre of mass) and angular velocity (world frame) and the
    /// joint velocities, e.g. for extreme initial states (HWC-LoCo Table 9).
    pub fn set_velocities(&mut self, lin: Vector3<f64>, ang: Vector3<f64>, qd: &[f64]) {
        each!(self, w => w.set_velocities(lin, ang, qd))
    }

    /// Physics steps per control step.
    pub fn control_substeps(&self) -> usize {
        each!(self, w => w.control_substeps())
    }

    /// Length of one control step (s).
    pub fn control_dt(&self) -> f64 {
        each!(self, w => w.control_dt())
    }

    /// One control step: `physics_hz / control_hz` physics steps.
    pub fn step(&mut self) {
        each!(self, w => w.step())
    }

    /// Physics steps taken.
    pub fn steps(&self) -> u64 {
        each!(self, w => w.steps)
    }

    /// Joint positions and velocities, one per dof.
    pub fn joint_state(&self) -> (Vec<f64>, Vec<f64>) {
        each!(self, w => w.joint_state())
    }

    /// Whole-body centre of mass and its velocity (world frame).
    pub fn com(&self) -> (Vector3<f64>, Vector3<f64>) {
        each!(self, w => w.com())
    }

    /// Ground reaction force on every body (N, world frame, body order: the root first,
    /// then tree order) over the last physics step.
    pub fn contact_forces(&self, out: &mut Vec<Vector3<f64>>) {
        each!(self, w => w.contact_forces(out))
    }

    /// Index of the body (as in `contact_forces`) that URDF link `link` belongs to.
    pub fn body_of_link(&self, link: usize) -> usize {
        each!(self, w => w.body_of_link(link))
    }

    /// Body index of each foot.
    pub fn foot_bodies(&self) -> Vec<usize> {
        each!(self, w => w.foot_bodies())
    }

    pub fn body_count(&self) -> usize {
        each!(self, w => w.body_count())
    }

    /// Mass of each body (kg), body order.
    pub fn body_masses(&self) -> Vec<f64> {
        each!(self, w => w.body_masses())
    }

    /// Position and velocity (world frame) of each foot's sole centre.
    pub fn foot_states(&self) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        each!(self, w => w.foot_states())
    }

    /// World position of each foot's sole centre.
    pub fn sole_centres(&self) -> Vec<Vector3<f64>> {
        each!(self, w => w.sole_centres())
    }

    pub fn base_pose(&self) -> Isometry3<f64> {
        each!(self, w => w.base_pose())
    }

    /// The root's centre-of-mass velocity and its angular velocity (world frame).
    pub fn base_velocity(&self) -> (Vector3<f64>, Vector3<f64>) {
        each!(self, w => w.base_velocity())
    }

    /// Every body's pose and velocity, as bytes, in a fixed order (for state hashes).
    pub fn state_bytes(&self, out: &mut Vec<u8>) {
        each!(self, w => w.state_bytes(out))
    }

    /// True when any value of the state is NaN or infinite.
    pub fn has_non_finite(&self) -> bool {
        each!(self, w => w.has_non_finite())
    }

    /// Non-finite, or moving faster than any robot link can (a solver blow-up that has
    /// not reached NaN yet: 50 m/s, 300 rad/s).
    pub fn has_diverged(&self) -> bool {
        each!(self, w => w.has_diverged())
    }
}
