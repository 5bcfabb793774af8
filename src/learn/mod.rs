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
