//! The artifact store: `hwcpipe verify` re-hashes it, `hwcpipe gc` prunes it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::json;

use super::workspace::{EXIT_FAILED, Workspace, print_json};
use crate::pipeline::lock::{self, LockFile};
use crate::pipeline::store::{Problem, Store, WorkspaceLock};

pub fn verify(ws: &Workspace, json: bool) -> Result<i32> {
    let store = Store::existing(ws.store_dir.clone());
    if !store.dir.is_dir() {
        bail!("no store at {}", store.dir.display());
    }
    let entries = store.index_entries();
    let objects = store.objects()?;
    let checked = objects.len();
    let corrupted: Vec<String> = objects.into_iter().filter(|o| !store.intact(o)).collect();
    let missing: Vec<String> = entries
        .iter()
        .filter(|e| !store.object_dir(&e.output).is_dir())
        .map(|e| e.output.clone())
        .collect();
    // Entries naming an intact object that their key did not produce.
    let misfiled: Vec<String> = entries
        .iter()
        .filter(|e| store.object_problem(e) == Some(Problem::Misfiled))
        .map(|e| store.index_file(&e.key).display().to_string())
        .collect();
    let bad_index: Vec<String> = store
        .bad_index_files()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let intact =
        corrupted.is_empty() && missing.is_empty() && misfiled.is_empty() && bad_index.is_empty();
    if json {
        print_json(&json!({
            "checked": checked, "corrupted": corrupted, "missing": missing,
            "misfiled_index": misfiled, "corrupted_index": bad_index,
        }))?;
    } else {
        for c in &corrupted {
            eprintln!("corrupted object: {}", store.object_dir(c).display());
        }
        for m in &missing {
            eprintln!("missing object (listed in the index): {m}");
        }
        for m in &misfiled {
            eprintln!("misfiled index entry (names an object its key did not produce): {m}");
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
                "verified {checked} objects: {} corrupted, {} missing; {} index entries misfiled, \
                 {} corrupted; `hwcpipe run` recomputes them",
                corrupted.len(),
                missing.len(),
                misfiled.len(),
                bad_index.len()
            );
        }
    }
    Ok(if intact { 0 } else { EXIT_FAILED })
}

/// `hwcpipe gc`: deletes the objects no given pipeline's lock references. It refuses,
/// unless `yes`, when a lock lists fewer stages than its pipeline has (a truncated or
/// partial lock would send the rest to the bin) or when more than half of the store's
/// objects would go.
pub fn gc(
    ws: &Workspace,
    pipelines: &[PathBuf],
    (dry_run, yes): (bool, bool),
    json: bool,
) -> Result<i32> {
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
        if !yes {
            check_complete(ws, &path, &lock_file, &l)?;
        }
        for s in l.stages.values() {
            keep_keys.insert(s.key.clone());
            keep_outputs.insert(s.output.clone());
        }
    }
    let objects = store.objects()?;
    let doomed = objects
        .iter()
        .filter(|o| !keep_outputs.contains(*o))
        .count();
    if !yes && !dry_run && doomed * 2 > objects.len() {
        bail!(
            "gc would delete {doomed} of the store's {} objects; check that every pipeline \
             whose outputs you keep is named (see `--dry-run`), then pass --yes",
            objects.len()
        );
    }
    let mut removed = Vec::new();
    let mut freed = 0u64;
    for obj in objects {
        if keep_outputs.contains(&obj) {
            continue;
        }
        let dir = store.object_dir(&obj);
        freed += crate::pipeline::hash::list_tree(&dir, false)
            .map(|f| f.values().map(|e| e.size).sum::<u64>())
            .unwrap_or(0);
        if !dry_run {
            store.discard_object(&obj)?;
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

/// A pipeline's lock lists every stage of the pipeline (a lock named directly, without
/// its pipeline, is taken as it is).
fn check_complete(ws: &Workspace, path: &Path, lock_file: &Path, l: &LockFile) -> Result<()> {
    if path == lock_file || !path.is_file() {
        return Ok(());
    }
    let (p, _) = ws.load(Some(path), &[])?;
    let missing: Vec<&str> = p
        .stages
        .keys()
        .filter(|id| !l.stages.contains_key(*id))
        .map(String::as_str)
        .collect();
    if !missing.is_empty() {
        bail!(
            "{} lists {} of the pipeline's {} stages (no {}): gc would delete what the rest \
             made. Run the pipeline to complete the lock, or pass --yes",
            lock_file.display(),
            l.stages.len(),
            p.stages.len(),
            missing.join(", ")
        );
    }
    Ok(())
}
