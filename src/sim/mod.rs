//! Physics: one robot on terrain, stepped by the tree backend (reduced-coordinate tree
//! dynamics with soft ground contacts) or the rapier backend (rapier's multibody), behind
//! one world interface; the terrains; the ZMP readout.

pub mod rapier;
pub mod terrain;
pub mod tree;
pub mod types;
pub mod world;
pub mod zmp;
