//! Cache keys and staleness: what a stage's key is made of, and why it changed.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::{Result, anyhow};
use serde_json::{Value as J, json};

use super::config::{InputSource, Pipeline, StageDef};
use super::graph::Dag;
use super::hash::{hash_path, key_of, subtree, toml_to_json};
use super::lock::LockFile;
use super::store::{IndexEntry, Store};
use crate::core::seed::derive_seed;

/// Computes keys, memoising project-file hashes within one command.
pub struct Planner<'a> {
    pub pipeline: &'a Pipeline,
    memo: Mutex<HashMap<PathBuf, String>>,
}

/// A stage's key and the manifest it was hashed from.
#[derive(Clone, Debug)]
pub struct Keyed {
    pub key: String,
    pub manifest: J,
    pub seed: u64,
    /// Absolute path of each input, by name (upstream inputs point into the store).
    pub input_paths: BTreeMap<String, PathBuf>,
}

impl<'a> Planner<'a> {
    pub fn new(pipeline: &'a Pipeline) -> Self {
        Planner {
            pipeline,
            memo: Mutex::new(HashMap::new()),
        }
    }

    fn project_hash(&self, path: &PathBuf) -> Result<String> {
        if let Some(h) = self.memo.lock().ok().and_then(|m| m.get(path).cloned()) {
            return Ok(h);
        }
        let h = hash_path(path)?;
        if let Ok(mut m) = self.memo.lock() {
            m.insert(path.clone(), h.clone());
        }
        Ok(h)
    }

    /// The key of `def`, given the committed outputs of all its upstream stages.
    pub fn key(
        &self,
        def: &StageDef,
        store: &Store,
        upstream: &BTreeMap<String, IndexEntry>,
    ) -> Result<Keyed> {
        let mut inputs = serde_json::Map::new();
        let mut input_paths = BTreeMap::new();
        for input in &def.inputs {
            let (hash, path) = match &input.source {
                InputSource::Project {
                    path, companions, ..
                } => {
                    let mut h = self.project_hash(path)?;
                    for c in companions {
                        h = format!("{h}+{}", self.project_hash(c)?);
                    }
                    (h, path.clone())
                }
                InputSource::Upstream { stage, sub } => {
                    let entry = upstream
                        .get(stage)
                        .ok_or_else(|| anyhow!("upstream stage `{stage}` has no output"))?;
                    let base = store.object_dir(&entry.output);
                    match sub {
                        None => (format!("tree:{}", entry.output), base),
                        Some(sub) => {
                            let h = subtree(&entry.files, sub).ok_or_else(|| {
                                let have: Vec<&str> =
                                    entry.files.keys().map(String::as_str).take(20).collect();
                                anyhow!(
                                    "input `{}` = \"{}\": the output of `{stage}` has no `{sub}` (it has: {})",
                                    input.name,
                                    input.spec,
                                    if have.is_empty() { "no files".to_string() } else { have.join(", ") }
                                )
                            })?;
                            (h, base.join(sub))
                        }
                    }
                }
            };
            inputs.insert(
                input.name.clone(),
                json!({ "spec": input.spec, "hash": hash }),
            );
            input_paths.insert(input.name.clone(), path);
        }
        let mut ups = serde_json::Map::new();
        for dep in def.dep_ids() {
            if let Some(e) = upstream.get(&dep) {
                ups.insert(dep, J::String(e.output.clone()));
            }
        }
        let seed = def
            .seed
            .unwrap_or_else(|| derive_seed(self.pipeline.seed, &def.id));
        let manifest = json!({
            "kind": def.kind,
            "code": def.code,
            "seed": seed,
            "params": toml_to_json(&def.params),
            "inputs": inputs,
            "upstream": ups,
        });
        Ok(Keyed {
            key: key_of(&manifest),
            manifest,
            seed,
            input_paths,
        })
    }
}

/// Where a stage stands relative to the store and the lock file.
#[derive(Clone, Debug)]
pub enum StageStatus {
    UpToDate {
        key: String,
        entry: IndexEntry,
    },
    NeverRun,
    Stale {
        key: Option<String>,
        reasons: Vec<String>,
    },
}

/// The status of every stage, in topological order, without running anything. With
/// `verify`, a stored output counts only if it still hashes to its name (`status`, `show`);
/// without, only if it is there (the lock writer, right after a run checked it).
pub fn statuses(
    planner: &Planner<'_>,
    dag: &Dag,
    store: &Store,
    lock: Option<&LockFile>,
    verify: bool,
) -> Vec<(String, StageStatus)> {
    let p = planner.pipeline;
    let mut done: BTreeMap<String, IndexEntry> = BTreeMap::new();
    let mut out = Vec::new();
    for id in &dag.order {
        let def = &p.stages[id];
        let locked = lock.and_then(|l| l.stages.get(id));
        let blocked: Vec<String> = def
            .dep_ids()
            .into_iter()
            .filter(|d| !done.contains_key(d))
            .collect();
        let status = if !blocked.is_empty() {
            if locked.is_none() {
                StageStatus::NeverRun
            } else {
                StageStatus::Stale {
                    key: None,
                    reasons: blocked
                        .iter()
                        .map(|d| format!("upstream `{d}` is not up to date"))
                        .collect(),
                }
            }
        } else {
            match planner.key(def, store, &done) {
                Err(e) => StageStatus::Stale {
                    key: None,
                    reasons: vec![format!("{e:#}")],
                },
                Ok(k) => match store.lookup(&k.key) {
                    // Up to date only if the output is there and intact (status tells the
                    // truth; a run would recompute it).
                    Some(entry) if verify => match store.object_problem(&entry) {
                        None => StageStatus::UpToDate { key: k.key, entry },
                        Some(problem) => StageStatus::Stale {
                            key: Some(k.key),
                            reasons: vec![format!(
                                "inputs unchanged, but its stored output {} is {}",
                                super::hash::short(&entry.output),
                                problem.describe()
                            )],
                        },
                    },
                    Some(entry) if store.object_dir(&entry.output).is_dir() => {
                        StageStatus::UpToDate { key: k.key, entry }
                    }
                    _ if store.work_dir(&k.key).is_dir() => StageStatus::Stale {
                        reasons: vec![format!(
                            "a run of it was interrupted: `run` resumes from its checkpoint {} \
                             (`run --force {id}` starts afresh)",
                            store.work_dir(&k.key).display()
                        )],
                        key: Some(k.key),
                    },
                    _ => match locked {
                        None => StageStatus::NeverRun,
                        Some(l) if l.key == k.key => StageStatus::Stale {
                            reasons: vec![if store.has_index_file(&k.key) {
                                "inputs unchanged, but its index entry in the store is unreadable (corrupted)".into()
                            } else {
                                "inputs unchanged, but the output is not in the store".into()
                            }],
                            key: Some(k.key),
                        },
                        Some(l) => {
                            let reasons = match store.lookup(&l.key) {
                                Some(prev) => explain(&prev.manifest, &k.manifest),
                                None => vec![
                                    "its key changed since the lock file (the previous inputs are not in this store)".into(),
                                ],
                            };
                            StageStatus::Stale {
                                key: Some(k.key),
                                reasons,
                            }
                        }
                    },
                },
            }
        };
        if let StageStatus::UpToDate { entry, .. } = &status {
            done.insert(id.clone(), entry.clone());
        }
        out.push((id.clone(), status));
    }
    out
}

/// Human-readable differences between two manifests (old -> new).
pub fn explain(old: &J, new: &J) -> Vec<String> {
    let mut r = Vec::new();
    if old["kind"] != new["kind"] {
        r.push(format!(
            "stage kind changed: {} -> {}",
            old["kind"], new["kind"]
        ));
    }
    if old["code"] != new["code"] {
        let short = |v: &J| {
            v.as_str()
                .map_or("none".to_string(), |s| super::hash::short(s).to_string())
        };
        r.push(format!(
            "the code of kind {} changed: {} -> {} (hwcpipe kinds lists the files it covers)",
            new["kind"].as_str().unwrap_or("?"),
            short(&old["code"]),
            short(&new["code"])
        ));
    }
    if old["seed"] != new["seed"] {
        r.push(format!("seed changed: {} -> {}", old["seed"], new["seed"]));
    }
    diff_values("", &old["params"], &new["params"], &mut r);
    diff_maps(&old["inputs"], &new["inputs"], &mut r, |name, a, b| {
        if a["spec"] != b["spec"] {
            None // already reported as a parameter change
        } else if a["hash"] != b["hash"] {
            Some(format!(
                "input `{name}` ({}) changed",
                b["spec"].as_str().unwrap_or("?")
            ))
        } else {
            None
        }
    });
    diff_maps(&old["upstream"], &new["upstream"], &mut r, |name, a, b| {
        (a != b).then(|| format!("upstream `{name}` output changed"))
    });
    if r.is_empty() {
        r.push("key changed".into());
    }
    r
}

fn diff_maps(
    old: &J,
    new: &J,
    out: &mut Vec<String>,
    changed: impl Fn(&str, &J, &J) -> Option<String>,
) {
    let (Some(a), Some(b)) = (old.as_object(), new.as_object()) else {
        return;
    };
    for (k, v) in b {
        if let Some(o) = a.get(k)
            && let Some(msg) = changed(k, o, v)
        {
            out.push(msg);
        }
    }
}

fn diff_values(path: &str, old: &J, new: &J, out: &mut Vec<String>) {
    match (old, new) {
        (J::Object(a), J::Object(b)) => {
            let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => diff_values(&p, x, y, out),
                    (None, Some(y)) => out.push(format!("param `{p}` added: {y}")),
                    (Some(x), None) => out.push(format!("param `{p}` removed (was {x})")),
                    (None, None) => {}
                }
            }
        }
        (a, b) if a != b => out.push(format!("param `{path}` changed: {a} -> {b}")),
        _ => {}
    }
}
