//! The content-addressed store (`.hwcpipe/` by default).
//!
//! ```text
//! objects/<output hash>/...   committed stage outputs, read-only
//! index/<key>.json            cache key -> output hash, file list, metrics, manifest
//! work/<key>/                 checkpoint directories of unfinished stages
//! tmp/                        outputs being written (renamed into objects/ on success)
//! logs/<stage>-<key>.log      full stage logs
//! lock                        workspace lock (pid of the running `hwcpipe run`)
//! ```
//! An object only becomes visible by an atomic rename of a complete directory, so a
//! crash never leaves a half-written object behind.

use std::collections::BTreeMap;
use std::fs::{self, File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use super::hash::{FileMap, list_tree, tree_hash};

pub struct Store {
    pub dir: PathBuf,
}

/// What the store knows about one cache key.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IndexEntry {
    pub key: String,
    pub output: String,
    pub files: FileMap,
    pub metrics: BTreeMap<String, f64>,
    /// Everything the key was computed from, to explain later why a stage is stale.
    pub manifest: serde_json::Value,
    /// How long the run that made it took (s); a fact about the run, not the content,
    /// so it stays out of the lock.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seconds: Option<f64>,
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

impl Store {
    pub fn open(dir: PathBuf) -> Result<Store> {
        for sub in ["objects", "index", "work", "tmp", "logs"] {
            fs::create_dir_all(dir.join(sub)).with_context(|| {
                format!("cannot create store directory {}", dir.join(sub).display())
            })?;
        }
        Ok(Store { dir })
    }

    /// Opens an existing store without creating anything (for read-only commands).
    pub fn existing(dir: PathBuf) -> Store {
        Store { dir }
    }

    pub fn object_dir(&self, output: &str) -> PathBuf {
        self.dir.join("objects").join(output)
    }

    pub fn work_dir(&self, key: &str) -> PathBuf {
        self.dir.join("work").join(key)
    }

    fn checkpoint_lock_path(&self, key: &str) -> PathBuf {
        self.work_dir(key).with_extension("writer")
    }

    /// Takes the exclusive lock on a stage's checkpoint directory (`work/<key>.writer`).
    /// The run holds it, and so does every process the stage starts (they inherit it), so
    /// it is still taken while a process of a killed run writes that directory. The caller
    /// holds the store's lock, so a holder is left over from a killed run; one finishing a
    /// last short command lets go within moments, so this waits 5 s before refusing.
    pub fn lock_checkpoint(&self, key: &str, stage: &str) -> Result<File> {
        let path = self.checkpoint_lock_path(key);
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent)?;
        }
        let mut file = open_lock_file(&path)?;
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        loop {
            match file.try_lock() {
                Ok(()) => return Ok(file),
                Err(fs::TryLockError::WouldBlock) if std::time::Instant::now() < deadline => {
                    std::thread::sleep(std::time::Duration::from_millis(50));
                }
                Err(fs::TryLockError::WouldBlock) => {
                    let how = match read_pid(&mut file) {
                        Some(group) => format!(" (process group {group}: `kill -- -{group}`)"),
                        None => String::new(),
                    };
                    bail!(
                        "stage `{stage}`: a process of an earlier run still writes its checkpoint \
                         {}{how}; stop it, then run again",
                        self.work_dir(key).display()
                    );
                }
                Err(fs::TryLockError::Error(e)) => {
                    return Err(e).with_context(|| format!("cannot lock {}", path.display()));
                }
            }
        }
    }

    /// Drops a finished stage's checkpoint lock file.
    pub fn remove_checkpoint_lock(&self, key: &str) {
        let _ = fs::remove_file(self.checkpoint_lock_path(key));
    }

    pub fn log_path(&self, stage: &str, key: &str) -> PathBuf {
        self.dir
            .join("logs")
            .join(format!("{stage}-{}.log", super::hash::short(key)))
    }

    fn index_path(&self, key: &str) -> PathBuf {
        self.dir.join("index").join(format!("{key}.json"))
    }

    pub fn lookup(&self, key: &str) -> Option<IndexEntry> {
        let text = fs::read_to_string(self.index_path(key)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// True when the object exists and its content still hashes to its name.
    pub fn verify_object(&self, entry: &IndexEntry) -> bool {
        self.object_problem(entry).is_none()
    }

    /// What is wrong with an entry's object, if anything: "missing" (no such directory)
    /// or "corrupted" (its content no longer hashes to its name).
    pub fn object_problem(&self, entry: &IndexEntry) -> Option<&'static str> {
        let dir = self.object_dir(&entry.output);
        if !dir.is_dir() {
            return Some("missing");
        }
        match list_tree(&dir, false) {
            Ok(files) if files == entry.files && tree_hash(&files) == entry.output => None,
            _ => Some("corrupted"),
        }
    }

    /// Index files that cannot be read as an entry for the key they are named after
    /// (truncated, edited, or another key's entry).
    pub fn bad_index_files(&self) -> Vec<PathBuf> {
        let mut bad = Vec::new();
        if let Ok(entries) = fs::read_dir(self.dir.join("index")) {
            for e in entries.flatten() {
                let path = e.path();
                let key = path
                    .file_stem()
                    .and_then(|s| s.to_str())
                    .unwrap_or_default();
                let ok = fs::read_to_string(&path)
                    .ok()
                    .and_then(|t| serde_json::from_str::<IndexEntry>(&t).ok())
                    .is_some_and(|entry| entry.key == key);
                if !ok {
                    bad.push(path);
                }
            }
        }
        bad.sort();
        bad
    }

    /// Whether the store has an index file for this key (readable or not).
    pub fn has_index_file(&self, key: &str) -> bool {
        self.index_path(key).exists()
    }

    /// A fresh, empty directory to write a stage's output into.
    pub fn new_tmp_dir(&self, key: &str) -> Result<PathBuf> {
        let n = TMP_COUNTER.fetch_add(1, Ordering::SeqCst);
        let dir = self.dir.join("tmp").join(format!(
            "{}-{}-{n}",
            super::hash::short(key),
            std::process::id()
        ));
        if dir.exists() {
            remove_dir_all_forced(&dir)?;
        }
        fs::create_dir_all(&dir)?;
        Ok(dir)
    }

    /// Leftovers of killed runs; only called while holding the workspace lock.
    pub fn clean_tmp(&self) -> Result<()> {
        let tmp = self.dir.join("tmp");
        if let Ok(entries) = fs::read_dir(&tmp) {
            for e in entries.flatten() {
                remove_dir_all_forced(&e.path())?;
            }
        }
        Ok(())
    }

    /// Hashes a finished output, makes it read-only and moves it into place; then records
    /// the key. The index is written last, so a crash in between only wastes work.
    pub fn commit(
        &self,
        key: &str,
        tmp: &Path,
        manifest: serde_json::Value,
        seconds: Option<f64>,
    ) -> Result<IndexEntry> {
        let files = list_tree(tmp, false)?;
        let output = tree_hash(&files);
        let metrics = read_metrics(tmp)?;
        sync_tree(tmp)?;
        let target = self.object_dir(&output);
        let entry = IndexEntry {
            key: key.to_string(),
            output: output.clone(),
            files,
            metrics,
            manifest,
            seconds,
        };
        if target.exists() {
            if self.verify_object(&entry) {
                remove_dir_all_forced(tmp)?;
            } else {
                remove_dir_all_forced(&target)?;
                publish(tmp, &target)?;
            }
        } else {
            publish(tmp, &target)?;
        }
        write_atomic(
            &self.index_path(key),
            serde_json::to_string_pretty(&entry)?.as_bytes(),
        )?;
        Ok(entry)
    }

    /// Removes a corrupted object so the stage that made it can run again.
    pub fn discard_object(&self, output: &str) -> Result<()> {
        let dir = self.object_dir(output);
        if dir.exists() {
            remove_dir_all_forced(&dir)?;
        }
        Ok(())
    }

    pub fn objects(&self) -> Result<Vec<String>> {
        let mut v = Vec::new();
        if let Ok(entries) = fs::read_dir(self.dir.join("objects")) {
            for e in entries.flatten() {
                if let Some(name) = e.file_name().to_str() {
                    v.push(name.to_string());
                }
            }
        }
        v.sort();
        Ok(v)
    }

    pub fn index_entries(&self) -> Vec<IndexEntry> {
        let mut v = Vec::new();
        if let Ok(entries) = fs::read_dir(self.dir.join("index")) {
            for e in entries.flatten() {
                if let Ok(text) = fs::read_to_string(e.path())
                    && let Ok(entry) = serde_json::from_str::<IndexEntry>(&text)
                {
                    v.push(entry);
                }
            }
        }
        v.sort_by(|a, b| a.key.cmp(&b.key));
        v
    }

    pub fn remove_index(&self, key: &str) -> Result<()> {
        let p = self.index_path(key);
        if p.exists() {
            fs::remove_file(p)?;
        }
        Ok(())
    }
}

/// `metrics.json` of an output, flattened to dotted keys; numbers and booleans only.
pub fn read_metrics(dir: &Path) -> Result<BTreeMap<String, f64>> {
    let path = dir.join("metrics.json");
    let mut out = BTreeMap::new();
    if !path.is_file() {
        return Ok(out);
    }
    let text = fs::read_to_string(&path)?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| "the stage wrote a metrics.json that is not valid JSON")?;
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, f64>) {
        use serde_json::Value as J;
        match v {
            J::Number(n) => {
                if let Some(f) = n.as_f64() {
                    out.insert(prefix.to_string(), f);
                }
            }
            J::Bool(b) => {
                out.insert(prefix.to_string(), if *b { 1.0 } else { 0.0 });
            }
            J::Object(m) => {
                for (k, v) in m {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, v, out);
                }
            }
            _ => {}
        }
    }
    walk("", &v, &mut out);
    Ok(out)
}

pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let n = TMP_COUNTER.fetch_add(1, Ordering::SeqCst);
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}.{n}.tmp", std::process::id()));
    {
        let mut f =
            File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
        f.write_all(bytes)
            .and_then(|()| f.sync_all())
            .with_context(|| format!("cannot write {}", tmp.display()))?;
    }
    fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn sync_tree(dir: &Path) -> Result<()> {
    for e in walkdir::WalkDir::new(dir) {
        let e = e?;
        if e.file_type().is_file() {
            File::open(e.path())?.sync_all()?;
        }
    }
    Ok(())
}

fn set_mode(path: &Path, writable: bool, is_dir: bool) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let mode = match (is_dir, writable) {
        (true, true) => 0o755,
        (true, false) => 0o555,
        (false, true) => 0o644,
        (false, false) => 0o444,
    };
    fs::set_permissions(path, fs::Permissions::from_mode(mode))?;
    Ok(())
}

/// Moves a finished temp directory into place as a read-only object. The top directory
/// is made read-only only after the move: moving a directory to another parent rewrites
/// its `..` entry, which needs write permission on it (root skips that check, other
/// users do not).
fn publish(tmp: &Path, target: &Path) -> Result<()> {
    // Children first: a read-only directory cannot have its entries changed.
    for e in walkdir::WalkDir::new(tmp).min_depth(1).contents_first(true) {
        let e = e?;
        set_mode(e.path(), false, e.file_type().is_dir())?;
    }
    fs::rename(tmp, target)
        .with_context(|| format!("cannot move {} to {}", tmp.display(), target.display()))?;
    set_mode(target, false, true)
}

pub fn remove_dir_all_forced(dir: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    for e in walkdir::WalkDir::new(dir).into_iter().flatten() {
        if e.file_type().is_dir() {
            let _ = set_mode(e.path(), true, true);
        }
    }
    fs::remove_dir_all(dir).with_context(|| format!("cannot remove {}", dir.display()))
}

/// A file used only for its lock (and the holder's pid written in it).
fn open_lock_file(path: &Path) -> Result<File> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))
}

/// Exclusive use of a store by one `hwcpipe run` (or `gc`). The OS releases the lock when
/// its holder dies, so a lock left by a killed process is simply taken over.
pub struct WorkspaceLock {
    file: File,
    pub took_over_from: Option<u32>,
}

impl WorkspaceLock {
    pub fn acquire(store: &Store, wait: bool) -> Result<WorkspaceLock> {
        let path = store.dir.join("lock");
        let mut file = open_lock_file(&path)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let holder = read_pid(&mut file);
                let who = holder.map_or("another process".to_string(), |p| format!("pid {p}"));
                if !wait {
                    bail!(
                        "the store {} is in use by {who} (another `hwcpipe run`); wait for it to finish, or pass --wait",
                        store.dir.display()
                    );
                }
                eprintln!(
                    "waiting for {who} to release the store {}",
                    store.dir.display()
                );
                file.lock()?;
            }
            Err(fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("cannot lock {}", path.display()));
            }
        }
        let previous = read_pid(&mut file);
        let took_over_from = previous.filter(|&p| p != std::process::id() && !process_alive(p));
        file.set_len(0)?;
        file.rewind()?;
        writeln!(file, "{}", std::process::id())?;
        file.sync_all()?;
        Ok(WorkspaceLock {
            file,
            took_over_from,
        })
    }
}

impl Drop for WorkspaceLock {
    fn drop(&mut self) {
        // An empty file means "released cleanly"; a pid left behind means a crash.
        let _ = self.file.set_len(0);
    }
}

fn read_pid(file: &mut File) -> Option<u32> {
    let mut s = String::new();
    file.rewind().ok()?;
    file.read_to_string(&mut s).ok()?;
    s.trim().parse().ok()
}

fn process_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}
