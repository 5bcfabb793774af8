//! Learning core on burn (flex CPU backend, autodiff): networks, Gaussian and RealNVP flow
//! policies, PPO with GAE and a NaN guard, running normalizers, exact checkpoints, and the
//! self-tests that prove it learns.

pub mod activation;
pub mod checkpoint;
pub mod discriminator;
pub mod dqn;
pub mod estimator;
pub mod lagrangian;
pub mod nn;
pub mod normalizer;
pub mod onnx;
pub mod policy;
pub mod ppo;
pub mod selftest;

/// The widest hidden layer a network may have (its weights are width^2 floats: 2^16 is
/// 16 GiB). More is a typo, refused at its key before anything is allocated.
pub const MAX_WIDTH: usize = 1 << 16;
