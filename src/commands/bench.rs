//! `hwcpipe bench ...`: the figures are `crate::bench`'s; this turns flags into its calls.

use anyhow::Result;

use super::workspace::Workspace;
use crate::sim::world::{Physics, SimOptions};

/// `hwcpipe bench engine`: wall time of a fully cached `hwcpipe run`.
pub fn bench_engine(stages: usize, repeat: usize, json: bool) -> Result<i32> {
    crate::bench::engine_cached(stages, repeat, json)
}

/// `hwcpipe bench learn`: PPO update throughput and actor inference latency.
pub fn bench_learn(batch: usize, repeat: usize, only: Option<&str>, json: bool) -> Result<i32> {
    crate::bench::learn(batch, repeat, only, json)
}

/// `hwcpipe bench train`: a training stage of a pipeline for a few iterations.
pub fn bench_train(
    ws: &Workspace,
    pipeline: &std::path::Path,
    stage: &str,
    iterations: u64,
    threads: usize,
    json: bool,
) -> Result<i32> {
    crate::bench::train(&crate::bench::TrainBench {
        root: &ws.root,
        pipeline,
        stage,
        iterations,
        threads,
        json,
    })
}

/// `hwcpipe bench env`'s flags, as the command line gives them.
pub struct BenchEnvArgs {
    pub robot: String,
    pub terrain: String,
    pub envs: usize,
    /// Control steps per env.
    pub steps: u64,
    pub threads: usize,
    pub solver_iterations: usize,
    pub pgs_iterations: Option<usize>,
    /// None: the default backend.
    pub physics: Option<Physics>,
    /// Physics only: the worlds stepped under PD, without the env.
    pub bare: bool,
    pub json: bool,
}

/// `hwcpipe bench env`: simulation throughput of the stand controller.
pub fn bench_env(ws: &Workspace, a: &BenchEnvArgs) -> Result<i32> {
    crate::bench::env(
        &ws.root,
        &a.robot,
        &a.terrain,
        a.envs,
        a.steps,
        a.threads,
        a.bare,
        SimOptions::with_iterations(
            Some(a.physics.unwrap_or_default()),
            a.solver_iterations,
            a.pgs_iterations,
        ),
        a.json,
    )
}
