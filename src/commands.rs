//! The bodies of the CLI commands: load, plan, run, print. `main.rs` only parses flags.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use serde_json::json;

use crate::core::diag::Diagnostics;
use crate::pipeline::config::{self, Pipeline, display_path};
use crate::pipeline::graph::Dag;
use crate::pipeline::hash::short;
use crate::pipeline::lock::{self, LockFile};
use crate::pipeline::plan::{Planner, StageStatus, statuses};
use crate::pipeline::run::{self, RunOptions, StageReport};
use crate::pipeline::store::{Store, WorkspaceLock, remove_dir_all_forced};

/// Exit codes: 0 ok, 1 a stage or check failed, 2 bad configuration or usage, 130 interrupted.
pub const EXIT_FAILED: i32 = 1;
pub const EXIT_CONFIG: i32 = 2;
pub const EXIT_INTERRUPTED: i32 = 130;

/// A configuration error already printed in full; carries the exit code.
#[derive(Debug)]
pub struct ConfigError(pub Diagnostics);

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl std::error::Error for ConfigError {}

pub struct Workspace {
    pub root: PathBuf,
    pub store_dir: PathBuf,
}

impl Workspace {
    pub fn new(root: Option<PathBuf>, store: Option<PathBuf>) -> Result<Workspace> {
        let root = match root {
            Some(r) => std::path::absolute(&r)?,
            None => std::env::current_dir()?,
        };
        if !root.is_dir() {
            bail!("--root {}: not a directory", root.display());
        }
        let store_dir = match store {
            Some(s) => std::path::absolute(s)?,
            None => root.join(".hwcpipe"),
        };
        Ok(Workspace { root, store_dir })
    }

    /// A pipeline argument: as given (relative to the current directory), else under the root.
    pub fn pipeline_path(&self, arg: Option<&Path>) -> PathBuf {
        let arg = arg.map_or_else(
            || PathBuf::from("pipelines/quickstart.toml"),
            Path::to_path_buf,
        );
        if arg.is_absolute() || arg.exists() {
            arg
        } else {
            self.root.join(arg)
        }
    }

    pub fn load(&self, pipeline: Option<&Path>, sets: &[String]) -> Result<(Pipeline, Dag)> {
        let file = self.pipeline_path(pipeline);
        let p = config::load(
            &file,
            &config::LoadOptions {
                root: &self.root,
                sets,
                registry: &crate::stages::registry(),
            },
        )
        .map_err(ConfigError)?;
        let dag = Dag::build(&p).map_err(ConfigError)?;
        Ok((p, dag))
    }
}

fn print_json(v: &impl serde::Serialize) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}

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
    };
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

pub fn status(ws: &Workspace, pipeline: Option<&Path>, sets: &[String], json: bool) -> Result<i32> {
    let (p, dag) = ws.load(pipeline, sets)?;
    let store = Store::existing(ws.store_dir.clone());
    let lock = LockFile::read_if_exists(&lock::lock_path(&p.file))?;
    let planner = Planner::new(&p);
    let all = statuses(&planner, &dag, &store, lock.as_ref(), true);
    if json {
        let v: Vec<_> = all
            .iter()
            .map(|(id, s)| match s {
                StageStatus::UpToDate { key, entry } => {
                    json!({"stage": id, "status": "up-to-date", "key": key, "output": entry.output})
                }
                StageStatus::NeverRun => json!({"stage": id, "status": "never run"}),
                StageStatus::Stale { key, reasons } => {
                    json!({"stage": id, "status": "stale", "key": key, "reasons": reasons})
                }
            })
            .collect();
        print_json(&v)?;
        return Ok(0);
    }
    let width = all.iter().map(|(id, _)| id.len()).max().unwrap_or(0);
    for (id, s) in &all {
        match s {
            StageStatus::UpToDate { key, .. } => {
                println!("{id:<width$}  up-to-date  {}", short(key))
            }
            StageStatus::NeverRun => println!("{id:<width$}  never run"),
            StageStatus::Stale { reasons, .. } => {
                println!("{id:<width$}  stale");
                for r in reasons {
                    println!("{:<width$}    - {r}", "");
                }
            }
        }
    }
    Ok(0)
}

/// Writes `<store>/reports/<pipeline>.html` (and `.md`) from the pipeline's last `report`
/// stage, with a section on this run of the pipeline, and prints the page's path.
pub fn report(ws: &Workspace, pipeline: Option<&Path>, sets: &[String], open: bool) -> Result<i32> {
    let (p, dag) = ws.load(pipeline, sets)?;
    let store = Store::existing(ws.store_dir.clone());
    let lock = LockFile::read_if_exists(&lock::lock_path(&p.file))?;
    let planner = Planner::new(&p);
    let all = statuses(&planner, &dag, &store, lock.as_ref(), false);
    let Some(id) = dag
        .order
        .iter()
        .rev()
        .find(|id| p.stages[*id].kind == "report")
    else {
        bail!(
            "{}: no stage of kind `report` in this pipeline",
            display_path(&ws.root, &p.file)
        );
    };
    let Some((_, StageStatus::UpToDate { entry, .. })) = all.iter().find(|(s, _)| s == id) else {
        bail!(
            "stage {id} is not up to date: run `hwcpipe run {}` first",
            display_path(&ws.root, &p.file)
        );
    };
    let dir = store.object_dir(&entry.output);
    let page = std::fs::read_to_string(dir.join("report.html"))
        .with_context(|| format!("stage {id}: reading its report.html"))?;
    let summary = std::fs::read_to_string(dir.join("summary.md")).unwrap_or_default();
    let mut html = String::from(
        "<section id=\"run\"><h2>Pipeline</h2><table><tr><th>stage</th><th>kind</th>\
         <th>needs</th><th>key</th><th>status</th><th>run time (s)</th></tr>",
    );
    let mut md = String::from(
        "\n## Pipeline\n\n| stage | kind | key | status | run time (s) |\n|---|---|---|---|---:|\n",
    );
    for (sid, st) in &all {
        let (key, status, secs) = match st {
            StageStatus::UpToDate { key, entry } => (
                short(key).to_string(),
                "up to date (cached)",
                entry.seconds.map_or("-".to_string(), |s| format!("{s:.1}")),
            ),
            StageStatus::NeverRun => ("-".into(), "never run", "-".into()),
            StageStatus::Stale { key, .. } => (
                key.as_deref().map_or("-".into(), |k| short(k).to_string()),
                "stale",
                "-".into(),
            ),
        };
        let kind = &p.stages[sid].kind;
        let needs = dag.parents(sid).join(", ");
        let e = crate::report::esc;
        html.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td><code>{key}</code></td><td>{status}</td>\
             <td>{secs}</td></tr>",
            e(sid),
            e(kind),
            e(&needs)
        ));
        md.push_str(&format!(
            "| {sid} | {kind} | `{key}` | {status} | {secs} |\n"
        ));
    }
    html.push_str("</table></section>\n");
    // The headline's line: the run time of every stage that ran, and their sum.
    let ran: Vec<(String, f64)> = all
        .iter()
        .filter_map(|(sid, st)| match st {
            StageStatus::UpToDate { entry, .. } => entry.seconds.map(|s| (sid.clone(), s)),
            _ => None,
        })
        .collect();
    let times = if ran.is_empty() {
        String::new()
    } else {
        let list: Vec<String> = ran
            .iter()
            .map(|(sid, s)| format!("{} {s:.0} s", crate::report::esc(sid)))
            .collect();
        format!(
            "<p>Stage run times (when each last ran; stages that ran together overlap): {}; \
             sum {:.0} s.</p>",
            list.join(", "),
            ran.iter().map(|(_, s)| s).sum::<f64>()
        )
    };
    let out_dir = store.dir.join("reports");
    std::fs::create_dir_all(&out_dir)?;
    let out = out_dir.join(format!("{}.html", p.name));
    crate::pipeline::store::write_atomic(
        &out,
        crate::report::with_run_section(&page, &html, &times).as_bytes(),
    )?;
    crate::pipeline::store::write_atomic(
        &out_dir.join(format!("{}.md", p.name)),
        format!("{summary}{md}").as_bytes(),
    )?;
    println!("{}", out.display());
    if open {
        let _ = std::process::Command::new("xdg-open").arg(&out).status();
    }
    Ok(0)
}

pub fn dag(
    ws: &Workspace,
    pipeline: Option<&Path>,
    sets: &[String],
    dot: bool,
    json: bool,
) -> Result<i32> {
    let (p, dag) = ws.load(pipeline, sets)?;
    if dot {
        print!("{}", dag.to_dot(&p.name));
    } else if json {
        let stages: Vec<_> = dag
            .order
            .iter()
            .map(|id| {
                let s = &p.stages[id];
                // The parameters and inputs as the cache key sees them, so a reader can
                // check what an `extends` or a matrix expanded to.
                let inputs: serde_json::Map<String, serde_json::Value> = s
                    .inputs
                    .iter()
                    .map(|i| (i.name.clone(), json!(i.spec)))
                    .collect();
                json!({"stage": id, "kind": s.kind, "needs": dag.parents(id),
                       "params": s.params, "inputs": inputs})
            })
            .collect();
        print_json(&json!({"pipeline": p.name, "description": p.description, "stages": stages}))?;
    } else {
        let width = dag.order.iter().map(String::len).max().unwrap_or(0);
        for id in &dag.order {
            let parents = dag.parents(id);
            let kind = &p.stages[id].kind;
            if parents.is_empty() {
                println!("{id:<width$}  [{kind}]");
            } else {
                println!("{id:<width$}  [{kind}] <- {}", parents.join(", "));
            }
        }
    }
    Ok(0)
}

pub fn diff(a: &Path, b: &Path, exit_code: bool, json: bool) -> Result<i32> {
    let la = LockFile::read(a)?;
    let lb = LockFile::read(b)?;
    let d = lock::diff(&la, &lb);
    if json {
        print_json(&d)?;
    } else if d.is_empty() {
        println!("no differences");
    } else {
        for s in &d.added {
            println!("+ {s}  (stage added)");
        }
        for s in &d.removed {
            println!("- {s}  (stage removed)");
        }
        for c in &d.changed {
            let what = if c.output_old != c.output_new {
                format!(
                    "output {} -> {}",
                    short(&c.output_old),
                    short(&c.output_new)
                )
            } else {
                "output unchanged".to_string()
            };
            let key = if c.key_changed { "key changed, " } else { "" };
            println!("~ {}  ({key}{what})", c.stage);
            for f in &c.files_added {
                println!("    + {f}");
            }
            for f in &c.files_removed {
                println!("    - {f}");
            }
            for f in &c.files_changed {
                println!("    ~ {f}");
            }
            for m in &c.metrics {
                let fmt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x}"));
                let delta = m.delta.map(|x| format!("  ({x:+})")).unwrap_or_default();
                println!("    {}: {} -> {}{delta}", m.name, fmt(m.old), fmt(m.new));
            }
        }
    }
    Ok(if exit_code && !d.is_empty() {
        EXIT_FAILED
    } else {
        0
    })
}

pub fn show(
    ws: &Workspace,
    pipeline: Option<&Path>,
    sets: &[String],
    id: &str,
    json: bool,
) -> Result<i32> {
    let (p, dag) = ws.load(pipeline, sets)?;
    run::check_ids(&p, &[id.to_string()], "show")?;
    let store = Store::existing(ws.store_dir.clone());
    let planner = Planner::new(&p);
    let all = statuses(&planner, &dag, &store, None, true);
    let Some((_, st)) = all.into_iter().find(|(s, _)| s == id) else {
        bail!("no stage named `{id}`");
    };
    let StageStatus::UpToDate { key, entry } = st else {
        bail!(
            "stage `{id}` has no up-to-date output; run `hwcpipe run {}` first",
            display_path(&ws.root, &p.file)
        );
    };
    let dir = store.object_dir(&entry.output);
    if json {
        print_json(&json!({
            "stage": id, "kind": p.stages[id].kind, "key": key, "code": p.stages[id].code,
            "output": entry.output, "path": dir, "files": entry.files, "metrics": entry.metrics,
            "log": store.log_path(id, &key),
        }))?;
        return Ok(0);
    }
    println!("stage    {id} ({})", p.stages[id].kind);
    println!(
        "code     {} (the kind's sources; `hwcpipe kinds --json` lists them)",
        short(&p.stages[id].code)
    );
    println!("key      {key}");
    println!("output   {}", entry.output);
    println!("path     {}", dir.display());
    let log = store.log_path(id, &key);
    if log.exists() {
        println!("log      {}", log.display());
    }
    println!("files:");
    for (f, e) in &entry.files {
        println!("  {:>10}  {}  {f}", e.size, short(&e.hash));
    }
    if !entry.metrics.is_empty() {
        println!("metrics:");
        for (k, v) in &entry.metrics {
            println!("  {k} = {v}");
        }
    }
    Ok(0)
}

pub fn verify(ws: &Workspace, json: bool) -> Result<i32> {
    let store = Store::existing(ws.store_dir.clone());
    if !store.dir.is_dir() {
        bail!("no store at {}", store.dir.display());
    }
    let mut corrupted = Vec::new();
    let entries = store.index_entries();
    let mut checked = 0usize;
    // Each object is checked against an index entry that names it (same output, same files).
    let mut by_output = std::collections::BTreeMap::new();
    for e in &entries {
        by_output.entry(e.output.clone()).or_insert(e);
    }
    for obj in store.objects()? {
        checked += 1;
        let ok = match by_output.get(&obj) {
            Some(e) => store.verify_object(e),
            None => crate::pipeline::hash::list_tree(&store.object_dir(&obj), false)
                .map(|f| crate::pipeline::hash::tree_hash(&f) == obj)
                .unwrap_or(false),
        };
        if !ok {
            corrupted.push(obj);
        }
    }
    let missing: Vec<String> = entries
        .iter()
        .filter(|e| !store.object_dir(&e.output).is_dir())
        .map(|e| e.output.clone())
        .collect();
    let bad_index: Vec<String> = store
        .bad_index_files()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let intact = corrupted.is_empty() && missing.is_empty() && bad_index.is_empty();
    if json {
        print_json(&json!({
            "checked": checked, "corrupted": corrupted, "missing": missing,
            "corrupted_index": bad_index,
        }))?;
    } else {
        for c in &corrupted {
            eprintln!("corrupted object: {}", store.object_dir(c).display());
        }
        for m in &missing {
            eprintln!("missing object (listed in the index): {m}");
        }
        for b in &bad_index {
            eprintln!("corrupted index entry (unreadable): {b}");
        }
        if intact {
            println!(
                "verified {checked} objects and {} index entries: all intact",
                entries.len()
            );
        } else {
            println!(
                "verified {checked} objects: {} corrupted, {} missing, {} index entries corrupted; \
                 `hwcpipe run` recomputes them",
                corrupted.len(),
                missing.len(),
                bad_index.len()
            );
        }
    }
    Ok(if intact { 0 } else { EXIT_FAILED })
}

pub fn gc(ws: &Workspace, pipelines: &[PathBuf], dry_run: bool, json: bool) -> Result<i32> {
    if pipelines.is_empty() {
        bail!("gc needs the pipelines whose outputs to keep, e.g. `hwcpipe gc pipelines/*.toml`");
    }
    let store = Store::open(ws.store_dir.clone())?;
    let _guard = WorkspaceLock::acquire(&store, false)?;
    let mut keep_keys = std::collections::BTreeSet::new();
    let mut keep_outputs = std::collections::BTreeSet::new();
    for pl in pipelines {
        let path = ws.pipeline_path(Some(pl));
        let lock_file = if path.extension().is_some_and(|e| e == "lock") {
            path.clone()
        } else {
            lock::lock_path(&path)
        };
        let l = LockFile::read(&lock_file).with_context(|| {
            format!(
                "gc keeps what lock files reference; {} has none",
                path.display()
            )
        })?;
        for s in l.stages.values() {
            keep_keys.insert(s.key.clone());
            keep_outputs.insert(s.output.clone());
        }
    }
    let mut removed = Vec::new();
    let mut freed = 0u64;
    for obj in store.objects()? {
        if keep_outputs.contains(&obj) {
            continue;
        }
        let dir = store.object_dir(&obj);
        freed += crate::pipeline::hash::list_tree(&dir, false)
            .map(|f| f.values().map(|e| e.size).sum::<u64>())
            .unwrap_or(0);
        if !dry_run {
            remove_dir_all_forced(&dir)?;
        }
        removed.push(obj);
    }
    let mut dropped_keys = 0usize;
    for e in store.index_entries() {
        if !keep_keys.contains(&e.key) && !keep_outputs.contains(&e.output) {
            dropped_keys += 1;
            if !dry_run {
                store.remove_index(&e.key)?;
            }
        }
    }
    if json {
        print_json(
            &json!({"removed": removed, "freed_bytes": freed, "index_entries_removed": dropped_keys, "dry_run": dry_run}),
        )?;
    } else {
        let verb = if dry_run { "would remove" } else { "removed" };
        println!(
            "{verb} {} objects ({freed} bytes) and {dropped_keys} index entries",
            removed.len()
        );
    }
    Ok(0)
}

/// `hwcpipe schema`: the pipeline format's JSON Schema.
pub fn schema() -> Result<i32> {
    print_json(&crate::pipeline::schema::pipeline_schema(
        &crate::stages::registry(),
    ))?;
    Ok(0)
}

pub fn kinds(json: bool) -> Result<i32> {
    let reg = crate::stages::registry();
    if json {
        let v: Vec<_> = reg
            .kinds()
            .map(|k| {
                json!({"kind": k.kind.name(), "code": k.code, "files": k.files,
                       "summary": k.kind.summary()})
            })
            .collect();
        print_json(&v)?;
    } else {
        for k in reg.kinds() {
            println!(
                "{:<16} {}  {}",
                k.kind.name(),
                short(k.code),
                k.kind.summary()
            );
        }
    }
    Ok(0)
}

/// `hwcpipe motion inspect`: what a clip holds, from the real parse and forward kinematics.
pub fn motion_inspect(
    amc_path: &Path,
    asf_path: Option<&Path>,
    rate: f64,
    record: Option<&Path>,
    json: bool,
) -> Result<i32> {
    use crate::motion::{amc, asf, skeleton};
    if !(rate > 0.0 && rate.is_finite()) {
        bail!("--rate must be a positive frame rate");
    }
    let asf_path = match asf_path {
        Some(p) => p.to_path_buf(),
        None => {
            let stem = amc_path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let subject = stem.split('_').next().unwrap_or(stem);
            amc_path.with_file_name(format!("{subject}.asf"))
        }
    };
    let read = |p: &Path| {
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))
    };
    let skel_file = asf::parse(&asf_path.display().to_string(), &read(&asf_path)?)?;
    let motion = amc::parse(
        &amc_path.display().to_string(),
        &read(amc_path)?,
        &skel_file,
    )?;
    let sk = skeleton::Skeleton::new(&skel_file);
    let poses = sk.poses(&motion);
    let speed = skeleton::mean_root_speed(&poses, rate);
    let heights: Vec<f64> = poses
        .iter()
        .map(|p| {
            let zs = p.bone_end.iter().map(|e| e.z);
            zs.clone().fold(f64::MIN, f64::max) - zs.fold(f64::MAX, f64::min)
        })
        .collect();
    let mean_extent = heights.iter().sum::<f64>() / heights.len().max(1) as f64;
    let bones: Vec<serde_json::Value> = skel_file
        .bones
        .iter()
        .map(|b| {
            json!({
                "name": b.name,
                "parent": b.parent.map(|p| skel_file.bones[p].name.clone()).unwrap_or_else(|| "root".into()),
                "length_m": b.length * skel_file.length_to_m(),
                "dof": b.dofs.len(),
            })
        })
        .collect();
    let frames = motion.frames();
    let duration = frames as f64 / rate;
    if let Some(out) = record {
        use crate::record::{Recorder, scene};
        let mut rec = Recorder::create(out)?;
        let ch = rec.channel("/human/scene", scene::SCENE_UPDATE, &scene::scene_schema())?;
        for (f, p) in poses.iter().enumerate() {
            let t = (f as f64 / rate * 1e9) as u64;
            let arr = |q: &nalgebra::Point3<f64>| [q.x, q.y, q.z];
            let segs: Vec<([f64; 3], [f64; 3])> = p
                .bone_start
                .iter()
                .zip(&p.bone_end)
                .map(|(a, b)| (arr(a), arr(b)))
                .collect();
            let joints: Vec<[f64; 3]> = p.bone_end.iter().map(arr).collect();
            rec.write(
                ch,
                t,
                &scene::update(vec![scene::skeleton(
                    "human",
                    t,
                    &segs,
                    &joints,
                    (1.0, 0.5, 0.2),
                )]),
            )?;
        }
        rec.finish()?;
    }
    if json {
        print_json(&json!({
            "amc": amc_path, "asf": asf_path, "frames": frames, "rate_hz": rate,
            "duration_s": duration, "bones": bones, "mean_root_speed_mps": speed,
            "mean_vertical_extent_m": mean_extent,
        }))?;
    } else {
        println!("clip      {}", amc_path.display());
        println!("skeleton  {} ({} bones)", asf_path.display(), bones.len());
        println!("frames    {frames} at {rate} Hz = {duration:.2} s");
        println!("root      mean horizontal speed {speed:.2} m/s");
        println!("body      mean vertical extent {mean_extent:.2} m");
    }
    Ok(0)
}

/// `hwcpipe robot export --mjcf FILE`.
pub fn robot_export(ws: &Workspace, arg: &str, mjcf: &Path, stand_gains: bool) -> Result<i32> {
    let robot = crate::robot::spec::load(&ws.root, arg)?;
    let text = crate::robot::mjcf::to_mjcf(&robot, stand_gains)?;
    crate::core::files::write(mjcf, text)?;
    println!(
        "wrote {} ({} DoF, {} actuators, {:.2} kg)",
        mjcf.display(),
        robot.model.dof_count(),
        robot.model.dof_count(),
        robot.model.total_mass()
    );
    Ok(0)
}

/// `hwcpipe robot show`: the loaded model as the simulator and retargeting will see it.
pub fn robot_show(ws: &Workspace, arg: &str, json: bool) -> Result<i32> {
    use nalgebra::Isometry3;
    let robot = crate::robot::spec::load(&ws.root, arg)?;
    let m = &robot.model;
    let ctl = robot.control.as_ref();
    let q0: Vec<f64> = ctl.map_or_else(|| vec![0.0; m.dof_count()], |c| c.default_q.clone());
    let poses = m.forward(&q0, &Isometry3::identity());
    let com = m.com(&poses);
    // Standing height: root frame above the lowest sole corner (or link origin) in the default pose.
    let standing = robot
        .height_over_ground(&q0, &Isometry3::identity(), |_, _| 0.0, 0.0)
        .unwrap_or_else(|| {
            -poses
                .iter()
                .map(|p| p.translation.z)
                .fold(f64::INFINITY, f64::min)
        });
    let joints: Vec<serde_json::Value> = m
        .dofs
        .iter()
        .enumerate()
        .map(|(d, &j)| {
            let jt = &m.joints[j];
            let mut v = json!({
                "name": jt.name, "axis": [jt.axis.x, jt.axis.y, jt.axis.z],
                "lower": jt.lower, "upper": jt.upper, "effort": jt.effort, "velocity": jt.velocity,
            });
            if let Some(c) = ctl {
                v["stiffness"] = json!(c.pd.stiffness[d]);
                v["damping"] = json!(c.pd.damping[d]);
                v["torque_limit"] = json!(c.pd.torque_limit[d]);
                v["default"] = json!(c.default_q[d]);
            }
            v
        })
        .collect();
    let names = |ix: &[usize]| {
        ix.iter()
            .map(|&l| m.links[l].name.clone())
            .collect::<Vec<_>>()
    };
    let info = json!({
        "name": robot.name, "description": robot.description, "urdf": robot.urdf,
        "dof": m.dof_count(), "links": m.links.len(), "total_mass_kg": m.total_mass(),
        "com_default_pose": [com.x, com.y, com.z], "standing_height_m": standing,
        "sole_centres_default_pose": ctl.map(|c| c.feet.iter().map(|&f| {
            let p = poses[f] * c.sole_centre();
            [p.x, p.y, p.z]
        }).collect::<Vec<_>>()),
        "joints": joints,
        "control": ctl.map(|c| json!({
            "control_hz": c.control_hz, "physics_hz": c.physics_hz, "action_scale": c.action_scale,
            "nominal_base_height": c.nominal_base_height, "feet": names(&c.feet), "sole": c.sole,
            "keypoints": c.keypoints.iter().map(|k| json!({"name": k.name, "link": m.links[k.link].name, "offset": k.offset})).collect::<Vec<_>>(),
            "termination_contacts": names(&c.termination_contacts),
        })),
    });
    if json {
        print_json(&info)?;
        return Ok(0);
    }
    println!(
        "robot     {} — {}",
        robot.name,
        robot.description.as_deref().unwrap_or("")
    );
    println!("urdf      {}", robot.urdf.display());
    println!(
        "dof       {}   links {}   total mass {:.3} kg",
        m.dof_count(),
        m.links.len(),
        m.total_mass()
    );
    println!(
        "standing  root {:.3} m above the soles in the default pose; CoM at z {:+.3} m",
        standing, com.z
    );
    if let Some(c) = ctl {
        println!(
            "control   {} Hz, physics {} Hz, action scale {}",
            c.control_hz, c.physics_hz, c.action_scale
        );
        println!("feet      {}", names(&c.feet).join(", "));
        println!(
            "keypoints {}",
            c.keypoints
                .iter()
                .map(|k| k.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
        println!("falls on  {}", names(&c.termination_contacts).join(", "));
    }
    println!(
        "{:<28} {:>8} {:>8} {:>7} {:>6} {:>6} {:>6} {:>7}",
        "joint", "lower", "upper", "effort", "kp", "kd", "tau", "default"
    );
    for j in &joints {
        let f = |k: &str| j[k].as_f64().map_or("-".to_string(), |v| format!("{v:.2}"));
        println!(
            "{:<28} {:>8} {:>8} {:>7} {:>6} {:>6} {:>6} {:>7}",
            j["name"].as_str().unwrap_or(""),
            f("lower"),
            f("upper"),
            f("effort"),
            f("stiffness"),
            f("damping"),
            f("torque_limit"),
            f("default")
        );
    }
    Ok(0)
}

/// `hwcpipe rollout`: a controller on many envs.
pub fn rollout(
    ws: &Workspace,
    robot: &str,
    controller: &str,
    opts: &crate::eval::rollout::RolloutOptions,
    json: bool,
) -> Result<i32> {
    let robot = crate::robot::spec::load(&ws.root, robot)?;
    let agent = crate::artifacts::controller::load(controller, None)?;
    let t = std::time::Instant::now();
    let r = crate::eval::rollout::rollout(&robot, agent, opts)?;
    let secs = t.elapsed().as_secs_f64();
    if json {
        print_json(&r)?;
        return Ok(0);
    }
    println!(
        "robot {} on {} · {} envs · {} control steps ({} physics steps) in {secs:.1} s",
        robot.name, r.terrain, r.envs, r.control_steps, r.physics_steps
    );
    println!("fell        {:.1} % of envs", 100.0 * r.fell_fraction);
    println!(
        "base height min {:.3}  mean {:.3}  max {:.3} m",
        r.base_height_min, r.base_height_mean, r.base_height_max
    );
    println!("mean speed  {:.3} m/s", r.mean_speed_mps);
    println!(
        "ZMP phi     mean {:.3}  max {:.3} m (while standing)",
        r.zmp_phi_mean, r.zmp_phi_max
    );
    println!(
        "foot force  {:.2} x body weight (mean)",
        r.foot_force_over_weight
    );
    if r.nan_resets > 0 {
        println!("NaN resets  {}", r.nan_resets);
    }
    println!("state hash  {}", r.state_hash);
    Ok(0)
}

/// `hwcpipe selftest`: exit 0 when every check passed, 1 otherwise.
pub fn selftest(names: &[String], list: bool, json: bool) -> Result<i32> {
    use crate::learn::selftest;
    if list {
        for n in selftest::NAMES {
            println!("{n}");
        }
        return Ok(0);
    }
    let chosen: Vec<String> = if names.is_empty() {
        selftest::NAMES.iter().map(|s| s.to_string()).collect()
    } else {
        names.to_vec()
    };
    let mut all = true;
    for n in &chosen {
        let t = std::time::Instant::now();
        let o = selftest::run(n)?;
        all &= o.passed;
        if json {
            println!("{}", serde_json::to_string(&o)?);
        } else {
            println!(
                "{:<14} {}  ({:.1} s)  {}",
                o.name,
                if o.passed { "passed" } else { "FAILED" },
                t.elapsed().as_secs_f64(),
                serde_json::to_string(&o.figures)?
            );
        }
    }
    Ok(if all { 0 } else { 1 })
}
