//! The locomotion task on top of the simulator: commands, observations (HWC-LoCo A.2 and
//! the NFPO URG layouts), rewards from named terms, terminations, domain randomization,
//! noise, disturbances, extreme initial states, the terrain curriculum, and a batch of
//! envs stepped in parallel.

pub mod config;
pub mod locomotion;
pub mod presets;
pub mod reward;
pub mod start_states;
pub mod vec_env;

/// The most envs one batch may hold: about 150 KB each while training, so 2^20 of them
/// are 150 GB. More is a typo; the check names the key before anything is allocated.
pub const MAX_ENVS: usize = 1 << 20;
