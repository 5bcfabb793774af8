//! Physics: a rapier world built from the robot's kinematic model (reduced-coordinate
//! multibody joints, joint-space PD motors with torque limits), flat ground, sensor readout.

pub mod terrain;
pub mod world;
pub mod zmp;
