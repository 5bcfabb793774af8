//! The scheduler: walks the DAG, reuses cached outputs, runs what changed (independent
//! stages in parallel, up to `jobs` at a time), commits outputs and writes the lock file.

use std::collections::{BTreeMap, BTreeSet};
use std::panic::AssertUnwindSafe;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde::Serialize;

use super::config::{Pipeline, StageDef};
use super::graph::Dag;
use super::hash::short;
use super::lock::{LOCK_VERSION, LockFile, LockedStage};
use super::plan::{Keyed, Planner, StageStatus, statuses};
use super::stage::StageCtx;
use super::store::{IndexEntry, Store, remove_dir_all_forced};
use crate::core::cancel::Interrupted;

pub struct RunOptions {
    pub jobs: usize,
    pub only: Vec<String>,
    pub force: Vec<String>,
    pub dry_run: bool,
    /// How long a stopping stage may take to checkpoint after an interrupt.
    pub grace: Duration,
    /// Threads each stage may use (0: one per core).
    pub threads: usize,
    /// Where stages run.
    pub executor: Executor,
}

/// Where the stages that must run are run.
#[derive(Clone, Debug, Default)]
pub enum Executor {
    /// In this process, a thread per running stage.
    #[default]
    Local,
    /// As Slurm batch jobs on the shared store.
    Slurm(super::slurm::SlurmOptions),
}

#[derive(Clone, Debug, Serialize)]
pub struct StageReport {
    pub stage: String,
    /// cached, ran, resumed, failed, skipped, interrupted, would-run, would-resume
    pub status: String,
    pub key: Option<String>,
    pub output: Option<String>,
    pub seconds: Option<f64>,
    pub error: Option<String>,
}

#[derive(Debug, Default, Serialize)]
pub struct RunReport {
    pub stages: Vec<StageReport>,
    pub interrupted: Vec<String>,
    pub failed: Vec<String>,
    pub lock_written: bool,
}

#[derive(Clone)]
enum St {
    Waiting,
    Running,
    Done(Box<IndexEntry>),
    /// Failed, skipped or interrupted: descendants cannot run.
    Broken,
    /// Dry run: would run, so descendants' keys are unknown.
    Pending,
}

struct Finished {
    id: String,
    key: String,
    seconds: f64,
    result: Result<(IndexEntry, bool)>,
}

pub fn check_ids(p: &Pipeline, ids: &[String], flag: &str) -> Result<()> {
    for id in ids {
        if !p.stages.contains_key(id) {
            let known: Vec<&str> = p.stages.keys().map(String::as_str).collect();
            bail!(
                "{flag} {id}: no stage named `{id}` (stages: {})",
                known.join(", ")
            );
        }
    }
    Ok(())
}

pub fn run(
    p: &Pipeline,
    dag: &Dag,
    store: &Store,
    opts: &RunOptions,
    cancel: &AtomicBool,
    mut report: impl FnMut(&StageReport, &MultiProgress),
) -> Result<RunReport> {
    check_ids(p, &opts.only, "--only")?;
    check_ids(p, &opts.force, "--force")?;
    let selected: BTreeSet<String> = if opts.only.is_empty() {
        dag.order.iter().cloned().collect()
    } else {
        dag.with_ancestors(&opts.only)
    };
    let force: BTreeSet<&String> = opts.force.iter().collect();
    let planner = Planner::new(p);
    let mp = MultiProgress::new();
    let mut state: BTreeMap<String, St> = selected
        .iter()
        .map(|id| (id.clone(), St::Waiting))
        .collect();
    let mut out = RunReport::default();
    let jobs = opts.jobs.max(1);

    let mut emit = |r: StageReport, out: &mut RunReport, mp: &MultiProgress| {
        report(&r, mp);
        out.stages.push(r);
    };

    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = mpsc::channel::<Finished>();
        let mut running = 0usize;
        loop {
            let mut progressed = true;
            while progressed {
                progressed = false;
                for id in &dag.order {
                    if !matches!(state.get(id), Some(St::Waiting)) {
                        continue;
                    }
                    let def = &p.stages[id];
                    let deps = def.dep_ids();
                    let dep_states: Vec<&St> = deps.iter().filter_map(|d| state.get(d)).collect();
                    if dep_states.iter().any(|s| matches!(s, St::Broken)) {
                        state.insert(id.clone(), St::Broken);
                        let failed: Vec<&String> = deps
                            .iter()
                            .filter(|d| matches!(state.get(*d), Some(St::Broken)))
                            .collect();
                        emit(
                            simple(
                                id,
                                "skipped",
                                None,
                                Some(format!("upstream {failed:?} did not finish")),
                            ),
                            &mut out,
                            &mp,
                        );
                        progressed = true;
                        continue;
                    }
                    if dep_states.iter().any(|s| matches!(s, St::Pending)) {
                        state.insert(id.clone(), St::Pending);
                        emit(simple(id, "would-run", None, None), &mut out, &mp);
                        progressed = true;
                        continue;
                    }
                    if !dep_states.iter().all(|s| matches!(s, St::Done(_))) {
                        continue;
                    }
                    if cancel.load(std::sync::atomic::Ordering::SeqCst) || running >= jobs {
                        continue;
                    }
                    let upstream: BTreeMap<String, IndexEntry> = deps
                        .iter()
                        .filter_map(|d| match state.get(d) {
                            Some(St::Done(e)) => Some((d.clone(), (**e).clone())),
                            _ => None,
                        })
                        .collect();
                    progressed = true;
                    let keyed = match planner.key(def, store, &upstream) {
                        Ok(k) => k,
                        Err(e) => {
                            state.insert(id.clone(), St::Broken);
                            out.failed.push(id.clone());
                            emit(
                                simple(id, "failed", None, Some(format!("{e:#}"))),
                                &mut out,
                                &mp,
                            );
                            continue;
                        }
                    };
                    let cached = (!force.contains(id))
                        .then(|| store.lookup(&keyed.key))
                        .flatten();
                    if cached.is_none() && !force.contains(id) && store.has_index_file(&keyed.key) {
                        mp.suspend(|| {
                            eprintln!(
                                "warning: the store's index entry for stage `{id}` (key {}) is unreadable; running `{id}` again",
                                short(&keyed.key)
                            )
                        });
                    }
                    if let Some(entry) = cached {
                        let Some(problem) = store.object_problem(&entry) else {
                            emit(simple(id, "cached", Some(&entry), None), &mut out, &mp);
                            state.insert(id.clone(), St::Done(Box::new(entry)));
                            continue;
                        };
                        mp.suspend(|| {
                            eprintln!(
                                "warning: the stored output {} of stage `{id}` is {problem}; running `{id}` again",
                                short(&entry.output)
                            )
                        });
                        if !opts.dry_run {
                            store.discard_object(&entry.output)?;
                            store.remove_index(&keyed.key)?;
                        }
                    }
                    if opts.dry_run {
                        let resumable = store.work_dir(&keyed.key).is_dir();
                        state.insert(id.clone(), St::Pending);
                        let mut r = simple(
                            id,
                            if resumable {
                                "would-resume"
                            } else {
                                "would-run"
                            },
                            None,
                            None,
                        );
                        r.key = Some(keyed.key.clone());
                        emit(r, &mut out, &mp);
                        continue;
                    }
                    state.insert(id.clone(), St::Running);
                    running += 1;
                    let tx = tx.clone();
                    let pb = mp.add(ProgressBar::new_spinner());
                    pb.set_style(
                        ProgressStyle::with_template(
                            "{spinner} {msg} [{elapsed}] {wide_bar} {pos}/{len}",
                        )
                        .unwrap_or_else(|_| ProgressStyle::default_spinner()),
                    );
                    pb.set_message(id.clone());
                    pb.enable_steady_tick(Duration::from_millis(120));
                    scope.spawn(move || {
                        let started = Instant::now();
                        let key = keyed.key.clone();
                        let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
                            execute(def, &keyed, store, cancel, opts, pb.clone())
                        }))
                        .unwrap_or_else(|panic| {
                            let msg = panic
                                .downcast_ref::<String>()
                                .cloned()
                                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                                .unwrap_or_else(|| "unknown panic".into());
                            Err(anyhow!("the stage panicked: {msg}"))
                        });
                        pb.finish_and_clear();
                        let _ = tx.send(Finished {
                            id: def.id.clone(),
                            key,
                            seconds: started.elapsed().as_secs_f64(),
                            result,
                        });
                    });
                }
            }
            if running == 0 {
                break;
            }
            let Ok(f) = rx.recv() else { break };
            running -= 1;
            match f.result {
                Ok((entry, resumed)) => {
                    let mut r = simple(
                        &f.id,
                        if resumed { "resumed" } else { "ran" },
                        Some(&entry),
                        None,
                    );
                    r.seconds = Some(f.seconds);
                    emit(r, &mut out, &mp);
                    state.insert(f.id, St::Done(Box::new(entry)));
                }
                Err(e) => {
                    let interrupted = e.downcast_ref::<Interrupted>().is_some();
                    let mut r = simple(
                        &f.id,
                        if interrupted { "interrupted" } else { "failed" },
                        None,
                        (!interrupted).then(|| format!("{e:#}")),
                    );
                    r.key = Some(f.key);
                    r.seconds = Some(f.seconds);
                    if interrupted {
                        out.interrupted.push(f.id.clone());
                    } else {
                        out.failed.push(f.id.clone());
                    }
                    emit(r, &mut out, &mp);
                    state.insert(f.id, St::Broken);
                }
            }
        }
        Ok(())
    })?;

    // Stages that never started because of an interrupt count as interrupted too.
    if cancel.load(std::sync::atomic::Ordering::SeqCst) {
        for (id, s) in &state {
            if matches!(s, St::Waiting) && !out.interrupted.contains(id) {
                out.interrupted.push(id.clone());
            }
        }
    }
    if !opts.dry_run {
        out.lock_written = write_lock(&planner, dag, store)?;
    }
    Ok(out)
}

fn simple(
    id: &str,
    status: &str,
    entry: Option<&IndexEntry>,
    error: Option<String>,
) -> StageReport {
    StageReport {
        stage: id.to_string(),
        status: status.to_string(),
        key: entry.map(|e| e.key.clone()),
        output: entry.map(|e| e.output.clone()),
        seconds: None,
        error,
    }
}

/// Runs one stage into a fresh directory and commits it. Returns the entry and whether it
/// resumed from a checkpoint.
fn execute(
    def: &StageDef,
    keyed: &Keyed,
    store: &Store,
    cancel: &AtomicBool,
    opts: &RunOptions,
    progress: ProgressBar,
) -> Result<(IndexEntry, bool)> {
    let work = store.work_dir(&keyed.key);
    // Locally this process holds the checkpoint's lock; a Slurm job takes it where it runs.
    enum Runner<'a> {
        Here(std::fs::File),
        Slurm(&'a super::slurm::SlurmOptions),
    }
    let runner = match &opts.executor {
        Executor::Local => Runner::Here(store.lock_checkpoint(&keyed.key, &def.id)?),
        Executor::Slurm(slurm) => Runner::Slurm(slurm),
    };
    let resumed = std::fs::read_dir(&work).is_ok_and(|mut d| d.next().is_some());
    std::fs::create_dir_all(&work)?;
    let tmp = store.new_tmp_dir(&keyed.key)?;
    let log_path = store.log_path(&def.id, &keyed.key);
    crate::core::files::write(
        &log_path,
        format!(
            "# hwcpipe stage {} (kind {}, key {}){}\n",
            def.id,
            def.kind,
            short(&keyed.key),
            if resumed {
                ", resuming from checkpoint"
            } else {
                ""
            }
        ),
    )?;
    let started = std::time::Instant::now();
    let ran = match &runner {
        Runner::Slurm(slurm) => super::slurm::run_job(
            &super::slurm::Job {
                stage: &def.id,
                key: &keyed.key,
                short_key: short(&keyed.key),
                out_dir: &tmp,
                resources: &def.resources,
                threads: opts.threads,
                store: &store.dir,
                log_path: &log_path,
            },
            slurm,
            cancel,
        ),
        Runner::Here(writer) => run_here(
            def,
            keyed,
            (&tmp, &work),
            log_path,
            resumed,
            (opts.grace, opts.threads),
            cancel,
            progress,
            writer,
        ),
    };
    let result = ran.and_then(|()| {
        let seconds = Some(started.elapsed().as_secs_f64());
        store.commit(&keyed.key, &tmp, keyed.manifest.clone(), seconds)
    });
    match result {
        Ok(entry) => {
            remove_dir_all_forced(&work)?;
            store.remove_checkpoint_lock(&keyed.key);
            Ok((entry, resumed))
        }
        Err(e) => {
            let _ = remove_dir_all_forced(&tmp);
            // An empty checkpoint directory would make the next attempt look "resumed".
            if std::fs::read_dir(&work).is_ok_and(|mut d| d.next().is_none()) {
                let _ = std::fs::remove_dir(&work);
            }
            Err(e)
        }
    }
}

/// Runs a keyed stage in this process into `out` (the local executor, and a Slurm job's
/// `hwcpipe stage-job`); `writer` is the checkpoint's lock, held.
#[allow(clippy::too_many_arguments)]
pub fn run_here(
    def: &StageDef,
    keyed: &Keyed,
    (out, work): (&std::path::Path, &std::path::Path),
    log_path: std::path::PathBuf,
    resumed: bool,
    (grace, threads): (Duration, usize),
    cancel: &AtomicBool,
    progress: ProgressBar,
    writer: &std::fs::File,
) -> Result<()> {
    let ctx = StageCtx {
        id: &def.id,
        out_dir: out.to_path_buf(),
        checkpoint_dir: work.to_path_buf(),
        resumed,
        inputs: keyed.input_paths.clone(),
        seed: keyed.seed,
        log_path,
        grace,
        threads,
        cancel,
        progress,
        writer,
    };
    def.stage.run(&ctx)
}

/// Rewrites the lock file: every stage whose current key is in the store gets its entry;
/// a stage of the pipeline that is not up to date (interrupted, failed, skipped or left out
/// by `--only`) keeps the entry the lock already had, so an unfinished run never deletes
/// what an earlier run recorded. Stages no longer in the pipeline are dropped.
pub fn write_lock(planner: &Planner<'_>, dag: &Dag, store: &Store) -> Result<bool> {
    let p = planner.pipeline;
    let path = super::lock::lock_path(&p.file);
    let mut previous = match LockFile::read_if_exists(&path) {
        Ok(lock) => lock.map(|l| l.stages).unwrap_or_default(),
        Err(e) => {
            tracing::warn!("{e:#}; writing a fresh lock");
            BTreeMap::new()
        }
    };
    let mut lock = LockFile {
        version: LOCK_VERSION,
        pipeline: p.name.clone(),
        stages: BTreeMap::new(),
    };
    for (id, status) in statuses(planner, dag, store, None, false) {
        if let StageStatus::UpToDate { key, entry } = status {
            lock.stages.insert(
                id.clone(),
                LockedStage {
                    kind: p.stages[&id].kind.clone(),
                    key,
                    output: entry.output,
                    files: entry.files,
                    metrics: entry.metrics,
                },
            );
        } else if let Some(old) = previous.remove(&id) {
            lock.stages.insert(id, old);
        }
    }
    lock.write(&path)
}
