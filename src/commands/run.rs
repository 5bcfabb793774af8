//! `hwcpipe run` and `hwcpipe stage-job`: a pipeline's stages run, here or as Slurm jobs.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result, bail};

use super::workspace::{EXIT_FAILED, EXIT_INTERRUPTED, Workspace, print_json};
use crate::pipeline::config::display_path;
use crate::pipeline::hash::short;
use crate::pipeline::plan::{Planner, StageStatus, statuses};
use crate::pipeline::run::{self, RunOptions, StageReport};
use crate::pipeline::store::{Store, WorkspaceLock};

pub struct RunArgs<'a> {
    pub pipeline: Option<&'a Path>,
    pub sets: &'a [String],
    pub only: Vec<String>,
    pub force: Vec<String>,
    pub jobs: usize,
    pub dry_run: bool,
    pub wait: bool,
    pub json: bool,
    pub grace: Duration,
    pub threads: usize,
    pub executor: ExecutorChoice,
}

/// `--executor` and its options, as the command line gives them.
#[derive(Clone, Debug)]
pub enum ExecutorChoice {
    Local,
    Slurm { retries: u32, poll_max: Duration },
}

pub fn run(ws: &Workspace, args: RunArgs<'_>, cancel: &AtomicBool) -> Result<i32> {
    let (p, dag) = ws.load(args.pipeline, args.sets)?;
    let store = Store::open(ws.store_dir.clone())?;
    if let Some(why) = crate::numerics::portability_warning() {
        eprintln!("warning: {why}");
    }
    let _guard = if args.dry_run {
        None
    } else {
        let guard = WorkspaceLock::acquire(&store, args.wait)?;
        if let Some(pid) = guard.took_over_from {
            tracing::info!(
                "took over the store lock left by pid {pid}, which is no longer running"
            );
        }
        store.clean_tmp()?;
        Some(guard)
    };
    let width = p.stages.keys().map(String::len).max().unwrap_or(0);
    let json_out = args.json;
    let executor = match args.executor {
        ExecutorChoice::Local => run::Executor::Local,
        ExecutorChoice::Slurm { retries, poll_max } => {
            let exe = std::env::current_exe().context("cannot find the hwcpipe binary")?;
            let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
            run::Executor::Slurm(crate::pipeline::slurm::SlurmOptions {
                hwcpipe: vec![
                    exe.into(),
                    "--root".into(),
                    abs(&ws.root).into(),
                    "--store".into(),
                    abs(&store.dir).into(),
                ],
                pipeline: p.file.clone(),
                sets: args.sets.to_vec(),
                root: abs(&ws.root),
                retries,
                poll_max,
            })
        }
    };
    let opts = RunOptions {
        jobs: args.jobs,
        only: args.only,
        force: args.force,
        dry_run: args.dry_run,
        grace: args.grace,
        threads: args.threads,
        executor,
        // The lock vouches for the pipeline as written: a run with overrides leaves it.
        write_lock: args.sets.is_empty(),
    };
    if !args.sets.is_empty() && !args.dry_run && !json_out {
        eprintln!(
            "note: --set overrides are not recorded: {} is left as it was",
            display_path(&ws.root, &crate::pipeline::lock::lock_path(&p.file))
        );
    }
    let report = run::run(&p, &dag, &store, &opts, cancel, |r: &StageReport, mp| {
        if json_out {
            return;
        }
        mp.suspend(|| {
            let key = r.key.as_deref().map(short).unwrap_or("-");
            let secs = r
                .seconds
                .map(|s| format!("  ({s:.1} s)"))
                .unwrap_or_default();
            println!("{:<12} {:<width$}  {key}{secs}", r.status, r.stage);
            if let Some(e) = &r.error {
                eprintln!("error: stage `{}`: {e}", r.stage);
            }
        });
    })?;
    if json_out {
        print_json(&report)?;
    }
    let shown = display_path(&ws.root, &p.file);
    if !report.interrupted.is_empty() {
        eprintln!(
            "interrupted: {} did not finish; their checkpoints are kept in {}.\nRun `hwcpipe run {shown}` again to resume.",
            report.interrupted.join(", "),
            display_path(&ws.root, &store.dir.join("work"))
        );
        return Ok(EXIT_INTERRUPTED);
    }
    if !report.failed.is_empty() {
        eprintln!("failed: {}", report.failed.join(", "));
        return Ok(EXIT_FAILED);
    }
    Ok(0)
}

/// `hwcpipe stage-guard PID -- program...`: a command stage's program under its guard.
pub fn stage_guard(runner: u32, program: &[String]) -> Result<i32> {
    crate::stages::command::guard(runner, program)
}

/// `hwcpipe stage-job`: what a Slurm job of `hwcpipe run --executor slurm` runs. It keys
/// the stage again from the workspace and the store (its inputs are committed there),
/// refuses when that key is not the one it was submitted for, takes the checkpoint's
/// lock and runs the stage into `out`; the scheduler commits it.
#[allow(clippy::too_many_arguments)]
pub fn stage_job(
    ws: &Workspace,
    pipeline: &Path,
    sets: &[String],
    stage: &str,
    key: &str,
    out: &Path,
    (threads, grace): (usize, Duration),
    cancel: &AtomicBool,
) -> Result<i32> {
    let (p, dag) = ws.load(Some(pipeline), sets)?;
    let store = Store::existing(ws.store_dir.clone());
    let Some(def) = p.stages.get(stage) else {
        bail!(
            "stage-job: no stage named `{stage}` in {}",
            p.file.display()
        );
    };
    let planner = Planner::new(&p);
    let deps = def.dep_ids();
    let upstream = statuses(&planner, &dag, &store, None, false)
        .into_iter()
        .filter(|(id, _)| deps.contains(id))
        .filter_map(|(id, s)| match s {
            StageStatus::UpToDate { entry, .. } => Some((id, entry)),
            _ => None,
        })
        .collect();
    let keyed = planner.key(def, &store, &upstream)?;
    if keyed.key != key {
        bail!(
            "stage `{stage}`: its key is now {} but the job was submitted for {}: the \
             workspace or the store changed since; run the pipeline again",
            short(&keyed.key),
            short(key)
        );
    }
    let writer = store.lock_checkpoint(key, stage)?;
    let work = store.work_dir(key);
    let resumed = std::fs::read_dir(&work).is_ok_and(|mut d| d.next().is_some());
    std::fs::create_dir_all(&work)?;
    // The CPUs Slurm gave the job, unless told.
    let threads = if threads > 0 {
        threads
    } else {
        ["SLURM_CPUS_PER_TASK", "SLURM_CPUS_ON_NODE"]
            .iter()
            .find_map(|v| std::env::var(v).ok()?.parse().ok())
            .unwrap_or(0)
    };
    let result = run::run_here(
        def,
        &keyed,
        (out, &work),
        store.log_path(stage, key),
        resumed,
        (grace, threads),
        cancel,
        indicatif::ProgressBar::hidden(),
        &writer,
    );
    match result {
        Ok(()) => Ok(0),
        Err(e)
            if e.downcast_ref::<crate::core::cancel::Interrupted>()
                .is_some() =>
        {
            eprintln!("stage `{stage}` interrupted; its checkpoint is kept");
            Ok(EXIT_INTERRUPTED)
        }
        Err(e) => Err(e),
    }
}
