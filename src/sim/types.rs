//! The types the world and both backends share: which backend runs (`Physics`), the
//! solver settings (`SimOptions`), the randomized physical parameters (`Dynamics`) and
//! what drives the joints (`Drive`). They live apart from `world.rs` so the backends can
//! take them without importing the world that dispatches to them.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The physics backend.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Physics {
    /// Floating-base tree dynamics in generalized coordinates (`sim::tree`).
    #[default]
    Tree,
    /// rapier3d's reduced-coordinate multibody (`sim::rapier`).
    Rapier,
}

impl Physics {
    pub fn name(self) -> &'static str {
        match self {
            Physics::Tree => "tree",
            Physics::Rapier => "rapier",
        }
    }
}

impl std::str::FromStr for Physics {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Physics, String> {
        match s {
            "tree" => Ok(Physics::Tree),
            "rapier" => Ok(Physics::Rapier),
            _ => Err(format!("unknown physics `{s}` (tree or rapier)")),
        }
    }
}

/// Physics settings that are not the robot's.
#[derive(Clone, Debug)]
pub struct SimOptions {
    /// Solver iterations (substeps) per physics step: each rebuilds the multibody mass
    /// matrix, so cost grows linearly.
    pub solver_iterations: usize,
    /// Gauss-Seidel passes inside each solver iteration (cheap: no mass-matrix rebuild).
    pub pgs_iterations: usize,
    /// Which simulator steps the robot; None: the env config's `physics` (and for a
    /// world built outside an env, the default backend). Set, it overrides the env's.
    pub physics: Option<Physics>,
    /// Projected Gauss-Seidel sweeps of the tree backend's contact solve.
    pub tree_iterations: usize,
}

impl Default for SimOptions {
    fn default() -> Self {
        // One mass-matrix rebuild per step with four Gauss-Seidel passes: as stable as two
        // full iterations (stand and push tests) at about half the cost.
        SimOptions {
            solver_iterations: 1,
            pgs_iterations: 4,
            physics: None,
            tree_iterations: super::tree::contact::ContactParams::default().iterations,
        }
    }
}

impl SimOptions {
    /// The defaults with `physics` and the iteration counts of the command line: the
    /// Gauss-Seidel count goes to the backend that runs (rapier's passes per solver
    /// iteration, or the tree's sweeps per step); unset, each keeps its default.
    pub fn with_iterations(
        physics: Option<Physics>,
        solver_iterations: usize,
        pgs_iterations: Option<usize>,
    ) -> SimOptions {
        let mut o = SimOptions {
            physics,
            solver_iterations,
            ..SimOptions::default()
        };
        if let Some(n) = pgs_iterations {
            o.pgs_iterations = n;
            o.tree_iterations = n;
        }
        o
    }
}

/// The physical parameters of one env that domain randomization changes (HWC-LoCo
/// Table 8); the default is the nominal robot on ground of friction 1.
#[derive(Clone, Debug)]
pub struct Dynamics {
    pub friction: f64,
    /// Added to (0, 0, -9.81) m/s^2.
    pub gravity_offset: Vector3<f64>,
    /// Mass (and inertia) factor per URDF link; empty means 1 for every link.
    pub link_mass_scale: Vec<f64>,
    /// Mass added to the root link at its centre of mass (kg).
    pub base_added_mass: f64,
    /// Shift of the root link's centre of mass (m, root frame).
    pub base_com_offset: Vector3<f64>,
}

impl Default for Dynamics {
    fn default() -> Self {
        Dynamics {
            friction: 1.0,
            gravity_offset: Vector3::zeros(),
            link_mass_scale: Vec::new(),
            base_added_mass: 0.0,
            base_com_offset: Vector3::zeros(),
        }
    }
}

/// What drives the joints.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Drive {
    /// PD to the given targets.
    Pd,
    /// No joint torque at all: the robot collapses.
    Limp,
}
