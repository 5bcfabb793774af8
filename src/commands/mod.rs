//! The bodies of the CLI commands: load, plan, run, print. `main.rs` only parses flags
//! and calls one function here per subcommand, so the binary needs nothing else of the
//! library. One file per concept: running a pipeline, looking at one, its report, the
//! store, the stage kinds, exporting a trained controller, and the tools for robots, motions, rollouts, self-tests and
//! benchmarks.

mod bench;
mod export;
mod kinds;
mod motion;
mod pipeline;
mod report;
mod robot;
mod rollout;
mod run;
mod selftest;
mod store;
mod workspace;

pub use bench::{BenchEnvArgs, bench_engine, bench_env, bench_learn, bench_train};
pub use export::{PROVENANCE, Provenance, export, is_training_record};
pub use kinds::{kinds, schema};
pub use motion::motion_inspect;
pub use pipeline::{dag, diff, show, status};
pub use report::report;
pub use robot::{robot_export, robot_show};
pub use rollout::{RolloutArgs, rollout};
pub use run::{ExecutorChoice, RunArgs, run, stage_guard, stage_job};
pub use selftest::selftest;
pub use store::{gc, verify};
pub use workspace::{ConfigError, EXIT_CONFIG, EXIT_FAILED, EXIT_INTERRUPTED, Workspace};

/// The most envs of one batch (`--envs` is checked against it in `main.rs`).
pub use crate::env::MAX_ENVS;
/// The simulator a `--physics` flag names (clap parses it in `main.rs`).
pub use crate::sim::world::Physics;
