//! Looking at a pipeline: its stages' status, its graph, one stage's outputs, and the
//! difference between two of its lock files.

use std::path::Path;

use anyhow::{Result, bail};
use serde_json::json;

use super::workspace::{EXIT_FAILED, Workspace, print_json};
use crate::pipeline::config::display_path;
use crate::pipeline::hash::short;
use crate::pipeline::lock::{self, LockFile};
use crate::pipeline::plan::{Planner, StageStatus, statuses};
use crate::pipeline::run;
use crate::pipeline::store::Store;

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
