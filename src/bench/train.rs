//! `hwcpipe bench train`: one training stage of a pipeline, its recipe unchanged but for
//! the iteration count, run end to end through the scheduler in a temporary store (the
//! pipeline's own store and lock are left alone). It reports samples per second and where
//! the loop's wall time went: the policy acting, the envs stepping, the motion prior and
//! the PPO update, so a change is judged on the real workload.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use serde_json::json;

use crate::pipeline::config::{self, LoadOptions};
use crate::pipeline::graph::Dag;
use crate::pipeline::plan::{Planner, StageStatus, statuses};
use crate::pipeline::run::{self, Executor, RunOptions};
use crate::pipeline::store::Store;
use crate::stages::train_policy::PHASES_PREFIX;
use crate::train::PhaseTimes;

/// What to benchmark.
pub struct TrainBench<'a> {
    pub root: &'a Path,
    pub pipeline: &'a Path,
    /// A `train_policy` stage of the pipeline.
    pub stage: &'a str,
    pub iterations: u64,
    /// Worker threads (0: one per core).
    pub threads: usize,
    pub json: bool,
}

/// What one benchmark run measured.
struct Measured {
    samples: f64,
    stage_s: f64,
    phases: PhaseTimes,
}

pub fn train(b: &TrainBench<'_>) -> Result<i32> {
    let store_dir = tempfile::tempdir()?;
    let store = Store::open(store_dir.path().to_path_buf())?;
    let m = run_stage(b, &store)?;
    let ph = &m.phases;
    let rate = m.samples / ph.loop_s.max(1e-9);
    if b.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "bench": "train", "pipeline": b.pipeline, "stage": b.stage,
                "iterations": ph.iterations, "samples": m.samples, "samples_per_s": rate,
                "stage_s": m.stage_s, "phases": ph,
            }))?
        );
        return Ok(0);
    }
    println!(
        "{} of {}: {} iterations, {:.2} M samples in {:.1} s: {:.0} samples/s \
         (whole stage {:.1} s, with setup and export)",
        b.stage,
        b.pipeline.display(),
        ph.iterations,
        m.samples / 1e6,
        ph.loop_s,
        rate,
        m.stage_s
    );
    let other = ph.loop_s - ph.act_s - ph.env_s - ph.prior_s - ph.update_s;
    for (what, s) in [
        ("policy acting (actions, log-probs, values)", ph.act_s),
        ("envs stepping (physics, observations, rewards)", ph.env_s),
        ("constraint and motion prior", ph.prior_s),
        ("PPO update (with the estimator)", ph.update_s),
        ("bookkeeping and checkpoints", other),
    ] {
        println!(
            "  {what:<48} {s:>7.1} s  {:>5.1} %",
            100.0 * s / ph.loop_s.max(1e-9)
        );
    }
    Ok(0)
}

/// Runs the stage (and what it needs) in `store`; its samples, time and phase times.
fn run_stage(b: &TrainBench<'_>, store: &Store) -> Result<Measured> {
    let (n, id) = (b.iterations.max(1), b.stage);
    let sets = [
        format!("stages.{id}.iterations={n}"),
        format!("stages.{id}.checkpoint_every={n}"),
    ];
    let p = config::load(
        b.pipeline,
        &LoadOptions {
            root: b.root,
            sets: &sets,
            registry: &crate::stages::registry(),
        },
    )
    .map_err(|d| anyhow::anyhow!("{d}"))?;
    match p.stages.get(id) {
        Some(s) if s.kind == "train_policy" => {}
        Some(s) => bail!("stage `{id}` is a {} stage, not train_policy", s.kind),
        None => bail!("{} has no stage `{id}`", b.pipeline.display()),
    }
    let dag = Dag::build(&p).map_err(|d| anyhow::anyhow!("{d}"))?;
    let opts = RunOptions {
        jobs: 1,
        only: vec![id.to_string()],
        force: Vec::new(),
        dry_run: false,
        grace: Duration::from_secs(10),
        threads: b.threads,
        executor: Executor::Local,
        write_lock: false,
    };
    let cancel = AtomicBool::new(false);
    let report = run::run(&p, &dag, store, &opts, &cancel, |_, _| {})?;
    let Some(r) = report
        .stages
        .iter()
        .find(|r| r.stage == id && r.status == "ran")
    else {
        let why = report.stages.iter().find_map(|r| r.error.clone());
        bail!("stage `{id}` did not run: {}", why.unwrap_or_default());
    };
    let planner = Planner::new(&p);
    let Some((_, StageStatus::UpToDate { key, entry })) =
        statuses(&planner, &dag, store, None, true)
            .into_iter()
            .find(|(s, _)| s == id)
    else {
        bail!("stage `{id}` left no output");
    };
    Ok(Measured {
        samples: entry.metrics.get("samples").copied().unwrap_or(0.0),
        stage_s: r.seconds.unwrap_or(f64::NAN),
        phases: read_phases(&store.log_path(id, &key))?,
    })
}

/// The phase times the stage logged last.
fn read_phases(log: &Path) -> Result<PhaseTimes> {
    let text =
        std::fs::read_to_string(log).with_context(|| format!("reading {}", log.display()))?;
    let line = text
        .lines()
        .rev()
        .find_map(|l| l.split_once(PHASES_PREFIX).map(|(_, j)| j))
        .with_context(|| format!("{}: no phase times", log.display()))?;
    serde_json::from_str(line).with_context(|| format!("{}: phase times", log.display()))
}
