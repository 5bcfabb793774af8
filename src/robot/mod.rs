//! Robots: URDF (urdf-rs) -> kinematic tree (nalgebra) with forward kinematics and
//! whole-body centre of mass, and the `robot.toml` that adds control settings.

pub mod mirror;
pub mod mjcf;
pub mod model;
pub mod spec;
