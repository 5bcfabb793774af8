//! The scheduler: walks the DAG, reuses cached outputs, runs what changed (independent
//! stages in parallel, up to `jobs` at a time), commits outputs and writes the lock file.

use std::collections::{BTreeMap, BTreeSet};
use std::panic::AssertUnwindSafe;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde::Serialize;

use super::config::{Pipeline, StageDef};
use super::graph::Dag;
use super::hash::short;
use super::lock::{LOCK_VERSION, LockFile, LockedStage};
use super::plan::{Keyed, Planner, StageStatus, statuses};
use super::stage::StageCtx;
use super::store::{IndexEntry, Problem, Store, remove_dir_all_forced};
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
    /// Write the lock file beside the pipeline (a benchmark's variant run does not).
    pub write_lock: bool,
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
    report: impl FnMut(&StageReport, &MultiProgress),
) -> Result<RunReport> {
    check_ids(p, &opts.only, "--only")?;
    check_ids(p, &opts.force, "--force")?;
    let mut sched = Scheduler::new(p, dag, store, opts, cancel, report);
    std::thread::scope(|scope| -> Result<()> {
        let (tx, rx) = mpsc::channel::<Finished>();
        loop {
            // Everything that can move now (skips, dry-run verdicts, cache hits, launches)
            // moves before waiting, so independent stages overlap up to `jobs`.
            while let Some((id, inputs)) = sched.ready() {
                if let Some(job) = sched.start(&id, inputs)? {
                    launch(scope, job, tx.clone());
                }
            }
            if sched.running == 0 {
                break;
            }
            let Ok(f) = rx.recv() else { break };
            sched.finish(f);
        }
        Ok(())
    })?;
    sched.mark_never_started_as_interrupted();
    let mut out = sched.out;
    if !opts.dry_run && opts.write_lock {
        out.lock_written = write_lock(&sched.planner, dag, store)?;
    }
    Ok(out)
}

/// Where a stage of this run stands.
enum Status {
    /// Not started: its inputs are not all done, or no job is free.
    Waiting,
    /// Running on its thread (here or as a Slurm job).
    Started,
    Finished(Outcome),
}

impl Status {
    fn finished_and(&self, test: fn(&Outcome) -> bool) -> bool {
        matches!(self, Status::Finished(o) if test(o))
    }
}

/// How a stage finished; each is the status its report line shows.
enum Outcome {
    Cached(Box<IndexEntry>),
    Ran(Box<IndexEntry>),
    Resumed(Box<IndexEntry>),
    Failed,
    /// An input did not finish.
    Skipped,
    Interrupted,
    /// Dry run: would run (or resume), so descendants' keys are unknown.
    WouldRun,
    WouldResume,
}

impl Outcome {
    fn label(&self) -> &'static str {
        match self {
            Outcome::Cached(_) => "cached",
            Outcome::Ran(_) => "ran",
            Outcome::Resumed(_) => "resumed",
            Outcome::Failed => "failed",
            Outcome::Skipped => "skipped",
            Outcome::Interrupted => "interrupted",
            Outcome::WouldRun => "would-run",
            Outcome::WouldResume => "would-resume",
        }
    }

    /// The output in the store, when descendants may use it.
    fn entry(&self) -> Option<&IndexEntry> {
        match self {
            Outcome::Cached(e) | Outcome::Ran(e) | Outcome::Resumed(e) => Some(e),
            _ => None,
        }
    }

    /// Descendants cannot run.
    fn is_broken(&self) -> bool {
        matches!(
            self,
            Outcome::Failed | Outcome::Skipped | Outcome::Interrupted
        )
    }

    /// Dry run: descendants would run too.
    fn is_pending(&self) -> bool {
        matches!(self, Outcome::WouldRun | Outcome::WouldResume)
    }
}

/// What a stage's report line shows besides its status and output.
#[derive(Default)]
struct Detail {
    key: Option<String>,
    seconds: Option<f64>,
    error: Option<String>,
}

/// Where a waiting stage's inputs stand.
enum Inputs {
    /// These upstream stages did not finish.
    Broken(Vec<String>),
    /// Dry run: an upstream stage would run.
    Pending,
    /// All done, with their outputs.
    Done(BTreeMap<String, IndexEntry>),
    /// Some still waiting or running.
    NotYet,
}

/// A stage to run on a thread of its own.
struct Job<'a> {
    def: &'a StageDef,
    keyed: Keyed,
    store: &'a Store,
    cancel: &'a AtomicBool,
    opts: &'a RunOptions,
    progress: ProgressBar,
}

/// What a stage's thread sends back.
struct Finished {
    id: String,
    key: String,
    seconds: f64,
    result: Result<(IndexEntry, bool)>,
}

/// The run's state: every selected stage's status and the report so far.
struct Scheduler<'a, R> {
    p: &'a Pipeline,
    dag: &'a Dag,
    store: &'a Store,
    opts: &'a RunOptions,
    cancel: &'a AtomicBool,
    planner: Planner<'a>,
    force: BTreeSet<&'a str>,
    mp: MultiProgress,
    status: BTreeMap<String, Status>,
    running: usize,
    jobs: usize,
    out: RunReport,
    report: R,
}

impl<'a, R: FnMut(&StageReport, &MultiProgress)> Scheduler<'a, R> {
    fn new(
        p: &'a Pipeline,
        dag: &'a Dag,
        store: &'a Store,
        opts: &'a RunOptions,
        cancel: &'a AtomicBool,
        report: R,
    ) -> Self {
        // `--only` runs the named stages and what they need.
        let selected: BTreeSet<String> = if opts.only.is_empty() {
            dag.order.iter().cloned().collect()
        } else {
            dag.with_ancestors(&opts.only)
        };
        Scheduler {
            p,
            dag,
            store,
            opts,
            cancel,
            planner: Planner::new(p),
            force: opts.force.iter().map(String::as_str).collect(),
            mp: MultiProgress::new(),
            status: selected
                .into_iter()
                .map(|id| (id, Status::Waiting))
                .collect(),
            running: 0,
            jobs: opts.jobs.max(1),
            out: RunReport::default(),
            report,
        }
    }

    /// The first waiting stage, in DAG order, that can move now: an input broke or would
    /// run, or all are done and a job is free (and no interrupt came).
    fn ready(&self) -> Option<(String, Inputs)> {
        for id in &self.dag.order {
            if !matches!(self.status.get(id), Some(Status::Waiting)) {
                continue;
            }
            let inputs = self.inputs(&self.p.stages[id]);
            let movable = match inputs {
                Inputs::Broken(_) | Inputs::Pending => true,
                Inputs::Done(_) => !self.interrupted() && self.running < self.jobs,
                Inputs::NotYet => false,
            };
            if movable {
                return Some((id.clone(), inputs));
            }
        }
        None
    }

    /// Where the inputs of `def` stand (stages outside the run do not count).
    fn inputs(&self, def: &StageDef) -> Inputs {
        let deps = def.dep_ids();
        let states: Vec<(&String, &Status)> = deps
            .iter()
            .filter_map(|d| self.status.get(d).map(|s| (d, s)))
            .collect();
        let broken: Vec<String> = states
            .iter()
            .filter(|(_, s)| s.finished_and(Outcome::is_broken))
            .map(|(d, _)| d.to_string())
            .collect();
        if !broken.is_empty() {
            return Inputs::Broken(broken);
        }
        if states
            .iter()
            .any(|(_, s)| s.finished_and(Outcome::is_pending))
        {
            return Inputs::Pending;
        }
        let mut done = BTreeMap::new();
        for (d, s) in states {
            let Status::Finished(o) = s else {
                return Inputs::NotYet;
            };
            let Some(entry) = o.entry() else {
                return Inputs::NotYet;
            };
            done.insert(d.clone(), entry.clone());
        }
        Inputs::Done(done)
    }

    /// Moves a ready stage on: skipped or would-run after its inputs, failed when its key
    /// cannot be computed, cached, would-run (dry run), or started: the job to launch.
    fn start(&mut self, id: &str, inputs: Inputs) -> Result<Option<Job<'a>>> {
        let upstream = match inputs {
            Inputs::Broken(failed) => {
                let error = Some(format!("upstream {failed:?} did not finish"));
                self.record(
                    id,
                    Outcome::Skipped,
                    Detail {
                        error,
                        ..Detail::default()
                    },
                );
                return Ok(None);
            }
            Inputs::Pending => {
                self.record(id, Outcome::WouldRun, Detail::default());
                return Ok(None);
            }
            Inputs::Done(upstream) => upstream,
            Inputs::NotYet => return Ok(None),
        };
        let (p, store) = (self.p, self.store);
        let def = &p.stages[id];
        let keyed = match self.planner.key(def, store, &upstream) {
            Ok(k) => k,
            Err(e) if e.downcast_ref::<Interrupted>().is_some() => {
                self.record(id, Outcome::Interrupted, Detail::default());
                return Ok(None);
            }
            Err(e) => {
                let error = Some(format!("{e:#}"));
                self.record(
                    id,
                    Outcome::Failed,
                    Detail {
                        error,
                        ..Detail::default()
                    },
                );
                return Ok(None);
            }
        };
        if let Some(entry) = self.usable_cache(id, &keyed)? {
            self.record(id, Outcome::Cached(Box::new(entry)), Detail::default());
            return Ok(None);
        }
        if self.opts.dry_run {
            // A checkpoint left by an interrupted run means it would resume.
            let outcome = if store.work_dir(&keyed.key).is_dir() {
                Outcome::WouldResume
            } else {
                Outcome::WouldRun
            };
            let key = Some(keyed.key.clone());
            self.record(
                id,
                outcome,
                Detail {
                    key,
                    ..Detail::default()
                },
            );
            return Ok(None);
        }
        self.status.insert(id.to_string(), Status::Started);
        self.running += 1;
        Ok(Some(Job {
            def,
            keyed,
            store,
            cancel: self.cancel,
            opts: self.opts,
            progress: self.spinner(id),
        }))
    }

    /// The stored output for `keyed`, unless the stage is forced or the output unusable.
    /// An unreadable index entry or a damaged object is reported, and a damaged one
    /// removed (outside a dry run), so that the stage runs again.
    fn usable_cache(&self, id: &str, keyed: &Keyed) -> Result<Option<IndexEntry>> {
        let store = self.store;
        let forced = self.force.contains(id);
        let cached = (!forced).then(|| store.lookup(&keyed.key)).flatten();
        if cached.is_none() && !forced && store.has_index_file(&keyed.key) {
            self.mp.suspend(|| {
                eprintln!(
                    "warning: the store's index entry for stage `{id}` (key {}) is unreadable; running `{id}` again",
                    short(&keyed.key)
                )
            });
        }
        let Some(entry) = cached else {
            return Ok(None);
        };
        let Some(problem) = store.object_problem(&entry) else {
            return Ok(Some(entry));
        };
        self.mp.suspend(|| {
            eprintln!(
                "warning: the stored output {} of stage `{id}` is {}; running `{id}` again",
                short(&entry.output),
                problem.describe()
            )
        });
        if !self.opts.dry_run {
            // Only a corrupted object goes: an intact one may be another stage's output.
            if problem == Problem::Corrupted {
                store.discard_object(&entry.output)?;
            }
            store.remove_index(&keyed.key)?;
        }
        Ok(None)
    }

    /// The progress line of a started stage.
    fn spinner(&self, id: &str) -> ProgressBar {
        let pb = self.mp.add(ProgressBar::new_spinner());
        pb.set_style(
            ProgressStyle::with_template("{spinner} {msg} [{elapsed}] {wide_bar} {pos}/{len}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        pb.set_message(id.to_string());
        pb.enable_steady_tick(Duration::from_millis(120));
        pb
    }

    /// Records what a started stage's thread sent back.
    fn finish(&mut self, f: Finished) {
        self.running -= 1;
        match f.result {
            Ok((entry, resumed)) => {
                let entry = Box::new(entry);
                let outcome = if resumed {
                    Outcome::Resumed(entry)
                } else {
                    Outcome::Ran(entry)
                };
                let seconds = Some(f.seconds);
                self.record(
                    &f.id,
                    outcome,
                    Detail {
                        seconds,
                        ..Detail::default()
                    },
                );
            }
            Err(e) => {
                let (outcome, error) = if e.downcast_ref::<Interrupted>().is_some() {
                    (Outcome::Interrupted, None)
                } else {
                    (Outcome::Failed, Some(format!("{e:#}")))
                };
                let detail = Detail {
                    key: Some(f.key),
                    seconds: Some(f.seconds),
                    error,
                };
                self.record(&f.id, outcome, detail);
            }
        }
    }

    /// Commits a stage's outcome: its status, its report line and the failure lists.
    fn record(&mut self, id: &str, outcome: Outcome, detail: Detail) {
        let mut r = simple(id, outcome.label(), outcome.entry(), detail.error);
        if detail.key.is_some() {
            r.key = detail.key;
        }
        r.seconds = detail.seconds;
        match outcome {
            Outcome::Failed => self.out.failed.push(id.to_string()),
            Outcome::Interrupted => self.out.interrupted.push(id.to_string()),
            _ => {}
        }
        (self.report)(&r, &self.mp);
        self.out.stages.push(r);
        self.status
            .insert(id.to_string(), Status::Finished(outcome));
    }

    fn interrupted(&self) -> bool {
        self.cancel.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// Stages that never started because of an interrupt count as interrupted too.
    fn mark_never_started_as_interrupted(&mut self) {
        if !self.interrupted() {
            return;
        }
        for (id, s) in &self.status {
            if matches!(s, Status::Waiting) && !self.out.interrupted.contains(id) {
                self.out.interrupted.push(id.clone());
            }
        }
    }
}

/// Runs `job` on a thread of `scope` and sends back how it went; a panic is the stage's
/// failure, not the run's.
fn launch<'scope, 'a: 'scope>(
    scope: &'scope std::thread::Scope<'scope, '_>,
    job: Job<'a>,
    tx: mpsc::Sender<Finished>,
) {
    scope.spawn(move || {
        let started = Instant::now();
        let Job {
            def,
            keyed,
            store,
            cancel,
            opts,
            progress,
        } = job;
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
            execute(def, &keyed, store, cancel, opts, progress.clone())
        }))
        .unwrap_or_else(|panic| {
            let msg = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            Err(anyhow!("the stage panicked: {msg}"))
        });
        progress.finish_and_clear();
        let _ = tx.send(Finished {
            id: def.id.clone(),
            key: keyed.key,
            seconds: started.elapsed().as_secs_f64(),
            result,
        });
    });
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
    // A forced stage starts afresh: `--force` is also the way past a damaged checkpoint.
    if opts.force.contains(&def.id) && work.exists() {
        remove_dir_all_forced(&work)?;
    }
    let resumed = std::fs::read_dir(&work).is_ok_and(|mut d| d.next().is_some());
    std::fs::create_dir_all(&work).with_context(|| format!("cannot create {}", work.display()))?;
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
            if disk_full(&e) {
                return Err(e.context(format!(
                    "the disk of the store {} is full: free space, then run again (what \
                     finished is kept{})",
                    store.dir.display(),
                    if work.is_dir() {
                        ", and this stage resumes from its checkpoint"
                    } else {
                        ""
                    }
                )));
            }
            if resumed && e.downcast_ref::<Interrupted>().is_none() {
                return Err(e.context(format!(
                    "stage `{}` resumed from its checkpoint {}; if that checkpoint is \
                     damaged, `hwcpipe run --force {}` starts the stage afresh",
                    def.id,
                    work.display(),
                    def.id
                )));
            }
            Err(e)
        }
    }
}

/// Whether an error comes from a full disk (or an exhausted quota).
fn disk_full(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>().is_some_and(|io| {
            matches!(
                io.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
            )
        })
    })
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
