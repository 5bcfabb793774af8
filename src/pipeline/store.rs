//! The content-addressed store (`.hwcpipe/` by default).
//!
//! ```text
//! objects/<output hash>/...   committed stage outputs, read-only
//! index/<key>.json            cache key -> output hash, file list, metrics, manifest
//! made/<output hash>/<key>    which keys produced an object (checked against the index)
//! work/<key>/                 checkpoint directories of unfinished stages
//! tmp/                        outputs being written (renamed into objects/ on success)
//! logs/<stage>-<key>.log      full stage logs
//! lock                        workspace lock (pid of the running `hwcpipe run`)
//! ```
//! An object only becomes visible by an atomic rename of a complete directory, so a
//! crash never leaves a half-written object behind. An index entry is trusted only when
//! its key hashes its manifest and `made/` records that key producing its object, so an
//! entry edited or copied to point at another stage's object is found, and only the entry
//! is dropped: an object is deleted only when its own content no longer hashes to its name.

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

/// What is wrong with an index entry or the object it names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Problem {
    /// No such object directory.
    Missing,
    /// The object's content no longer hashes to its name.
    Corrupted,
    /// The object is intact, but the entry does not describe it as its key made it: the
    /// key does not hash the entry's manifest, `made/` records other keys producing it,
    /// or the entry's file list is not the object's.
    Misfiled,
}

impl Problem {
    pub fn describe(self) -> &'static str {
        match self {
            Problem::Missing => "missing",
            Problem::Corrupted => "corrupted",
            Problem::Misfiled => "not the output its key produced (a misfiled index entry)",
        }
    }
}

impl Store {
    pub fn open(dir: PathBuf) -> Result<Store> {
        for sub in ["objects", "index", "made", "work", "tmp", "logs"] {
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

    /// The index file of a key.
    pub fn index_file(&self, key: &str) -> PathBuf {
        self.dir.join("index").join(format!("{key}.json"))
    }

    pub fn lookup(&self, key: &str) -> Option<IndexEntry> {
        let text = fs::read_to_string(self.index_file(key)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// True when the entry is sound and its object intact.
    pub fn verify_object(&self, entry: &IndexEntry) -> bool {
        self.object_problem(entry).is_none()
    }

    /// What is wrong with an entry or its object, if anything.
    pub fn object_problem(&self, entry: &IndexEntry) -> Option<Problem> {
        let dir = self.object_dir(&entry.output);
        if !dir.is_dir() {
            return Some(Problem::Missing);
        }
        let files = match list_tree(&dir, false) {
            Ok(files) if tree_hash(&files) == entry.output => files,
            _ => return Some(Problem::Corrupted),
        };
        let sound = files == entry.files
            && super::hash::key_of(&entry.manifest) == entry.key
            && self.made_by(&entry.output, &entry.key) != Some(false);
        (!sound).then_some(Problem::Misfiled)
    }

    /// Whether the object's content still hashes to its name.
    pub fn intact(&self, output: &str) -> bool {
        list_tree(&self.object_dir(output), false).is_ok_and(|f| tree_hash(&f) == output)
    }

    /// Whether `made/` records `key` producing `output`; `None` when it records nothing
    /// for that object (one committed by an hwcpipe that kept no record).
    pub fn made_by(&self, output: &str, key: &str) -> Option<bool> {
        let dir = self.dir.join("made").join(output);
        dir.is_dir().then(|| dir.join(key).is_file())
    }

    fn record_made(&self, output: &str, key: &str) -> Result<()> {
        let dir = self.dir.join("made").join(output);
        fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        File::create(dir.join(key))
            .with_context(|| format!("cannot write {}", dir.join(key).display()))?;
        Ok(())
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
        self.index_file(key).exists()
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
        fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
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
            // Another key made the same output: keep it if it is intact.
            if self.intact(&output) {
                remove_dir_all_forced(tmp)?;
            } else {
                remove_dir_all_forced(&target)?;
                publish(tmp, &target)?;
            }
        } else {
            publish(tmp, &target)?;
        }
        self.record_made(&output, key)?;
        write_atomic(
            &self.index_file(key),
            serde_json::to_string_pretty(&entry)?.as_bytes(),
        )?;
        Ok(entry)
    }

    /// Removes an object (a corrupted one, so the stage that made it can run again, or
    /// one gc collects) and its record of who made it.
    pub fn discard_object(&self, output: &str) -> Result<()> {
        let dir = self.object_dir(output);
        if dir.exists() {
            remove_dir_all_forced(&dir)?;
        }
        let made = self.dir.join("made").join(output);
        if made.exists() {
            fs::remove_dir_all(&made)
                .with_context(|| format!("cannot remove {}", made.display()))?;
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
        let p = self.index_file(key);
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
    let written = File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    if let Err(e) = written {
        // A full disk leaves no half-written file behind.
        let _ = fs::remove_file(&tmp);
        return Err(e).with_context(|| format!("cannot write {}", path.display()));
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
                file.lock()
                    .with_context(|| format!("cannot lock {}", path.display()))?;
            }
            Err(fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("cannot lock {}", path.display()));
            }
        }
        let previous = read_pid(&mut file);
        let took_over_from = previous.filter(|&p| p != std::process::id() && !process_alive(p));
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .and_then(|()| file.sync_all())
            .with_context(|| format!("cannot write the store's lock {}", path.display()))?;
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
