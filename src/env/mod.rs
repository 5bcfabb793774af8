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
