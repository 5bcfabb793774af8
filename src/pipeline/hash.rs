//! Content hashing: files, directory trees, and canonical encodings of parameters.
//!
//! A directory's hash is a tree hash over (relative path, file hash, size) in sorted
//! order, so it depends on content and names only, never on timestamps or inode order.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

/// One file of a tree: its content hash and size in bytes.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    pub hash: String,
    pub size: u64,
}

/// The files of a directory, keyed by `/`-separated relative path.
pub type FileMap = BTreeMap<String, FileEntry>;

/// Whether a hash gives way to Ctrl-C or SIGTERM: a project input's does (it may be large,
/// and nothing is lost by stopping), a finished output's does not (its stage is done, and
/// stopping would throw the output away).
#[derive(Clone, Copy, PartialEq, Eq)]
enum OnCancel {
    Stop,
    Finish,
}

pub fn hash_file(path: &Path) -> Result<FileEntry> {
    hash_file_with(path, OnCancel::Finish)
}

fn hash_file_with(path: &Path, on_cancel: OnCancel) -> Result<FileEntry> {
    let mut file = File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut hasher = blake3::Hasher::new();
    // In chunks, so that a large input does not hold off Ctrl-C or SIGTERM.
    let mut buf = vec![0u8; 1 << 20];
    let mut size = 0u64;
    loop {
        if on_cancel == OnCancel::Stop && crate::core::cancel::requested() {
            return Err(crate::core::cancel::Interrupted.into());
        }
        let n = match file.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
        };
        hasher.update(&buf[..n]);
        size += n as u64;
    }
    Ok(FileEntry {
        hash: hasher.finalize().to_hex().to_string(),
        size,
    })
}

/// Hashes every regular file below `dir`. Symlinks are followed when `follow_links`
/// (project inputs), and rejected otherwise (stage outputs must be self-contained).
pub fn list_tree(dir: &Path, follow_links: bool) -> Result<FileMap> {
    walk_tree(dir, follow_links, OnCancel::Finish)
}

fn walk_tree(dir: &Path, follow_links: bool, on_cancel: OnCancel) -> Result<FileMap> {
    let mut files = FileMap::new();
    for entry in walkdir::WalkDir::new(dir)
        .follow_links(follow_links)
        .sort_by_file_name()
    {
        let entry = entry.with_context(|| format!("cannot walk {}", dir.display()))?;
        let ft = entry.file_type();
        if ft.is_symlink() {
            bail!(
                "{} is a symbolic link; stage outputs must contain regular files only",
                entry.path().display()
            );
        }
        if !ft.is_file() {
            continue;
        }
        let rel = relative_slash_path(dir, entry.path())?;
        files.insert(rel, hash_file_with(entry.path(), on_cancel)?);
    }
    Ok(files)
}

fn relative_slash_path(base: &Path, path: &Path) -> Result<String> {
    let rel = path.strip_prefix(base)?;
    let mut parts = Vec::new();
    for c in rel.components() {
        match c.as_os_str().to_str() {
            Some(s) => parts.push(s.to_string()),
            None => bail!("{} is not valid UTF-8; rename it", path.display()),
        }
    }
    Ok(parts.join("/"))
}

/// The tree hash of a listing (see the module comment).
pub fn tree_hash(files: &FileMap) -> String {
    let mut h = blake3::Hasher::new();
    h.update(b"hwcpipe-tree-v1\0");
    for (path, entry) in files {
        h.update(&(path.len() as u64).to_le_bytes());
        h.update(path.as_bytes());
        h.update(entry.hash.as_bytes());
        h.update(&entry.size.to_le_bytes());
    }
    h.finalize().to_hex().to_string()
}

/// The content hash of a project input: a file's own hash, or a directory's tree hash.
pub fn hash_path(path: &Path) -> Result<String> {
    let meta =
        std::fs::metadata(path).with_context(|| format!("cannot read {}", path.display()))?;
    if meta.is_dir() {
        Ok(format!(
            "tree:{}",
            tree_hash(&walk_tree(path, true, OnCancel::Stop)?)
        ))
    } else {
        Ok(format!(
            "file:{}",
            hash_file_with(path, OnCancel::Stop)?.hash
        ))
    }
}

/// The part of a tree below `sub`: the file itself, or the files under `sub/`.
pub fn subtree(files: &FileMap, sub: &str) -> Option<String> {
    if let Some(f) = files.get(sub) {
        return Some(format!("file:{}", f.hash));
    }
    let prefix = format!("{}/", sub.trim_end_matches('/'));
    let part: FileMap = files
        .iter()
        .filter_map(|(p, e)| p.strip_prefix(&prefix).map(|r| (r.to_string(), e.clone())))
        .collect();
    (!part.is_empty()).then(|| format!("tree:{}", tree_hash(&part)))
}

/// Canonical JSON: sorted keys, no whitespace, floats in shortest round-trip form (exact),
/// non-finite floats and datetimes tagged so they cannot collide with strings.
pub fn canonical_json(v: &serde_json::Value, out: &mut String) {
    use serde_json::Value as J;
    match v {
        J::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            out.push('{');
            for (i, k) in keys.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&J::String((*k).clone()).to_string());
                out.push(':');
                canonical_json(&map[*k], out);
            }
            out.push('}');
        }
        J::Array(items) => {
            out.push('[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                canonical_json(item, out);
            }
            out.push(']');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// TOML parameters as JSON for manifests, keeping integers and floats distinct.
pub fn toml_to_json(v: &toml::Value) -> serde_json::Value {
    use serde_json::Value as J;
    match v {
        toml::Value::String(s) => J::String(s.clone()),
        toml::Value::Integer(i) => J::from(*i),
        toml::Value::Float(f) => match serde_json::Number::from_f64(*f) {
            Some(n) => J::Number(n),
            None => serde_json::json!({ "$float": f.to_string() }),
        },
        toml::Value::Boolean(b) => J::Bool(*b),
        toml::Value::Datetime(d) => serde_json::json!({ "$datetime": d.to_string() }),
        toml::Value::Array(a) => J::Array(a.iter().map(toml_to_json).collect()),
        toml::Value::Table(t) => J::Object(
            t.iter()
                .map(|(k, v)| (k.clone(), toml_to_json(v)))
                .collect(),
        ),
    }
}

/// The domain of stage keys: a key is the hash of its stage's manifest in it. Bump it to
/// invalidate every key (a change in how keys are computed).
const KEY_DOMAIN: &str = "hwcpipe-key-v1";

/// The cache key of a stage's manifest (what it runs, on what, with which settings).
pub fn key_of(manifest: &serde_json::Value) -> String {
    hash_json(KEY_DOMAIN, manifest)
}

pub fn hash_json(domain: &str, v: &serde_json::Value) -> String {
    let mut s = String::new();
    canonical_json(v, &mut s);
    let mut h = blake3::Hasher::new();
    h.update(domain.as_bytes());
    h.update(b"\0");
    h.update(s.as_bytes());
    h.finalize().to_hex().to_string()
}

pub fn short(hash: &str) -> &str {
    let h = hash.rsplit(':').next().unwrap_or(hash);
    &h[..h.len().min(12)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_json_sorts_and_keeps_number_kinds() {
        let v = serde_json::json!({"b": 1.0, "a": [1, 2.5], "c": {"z": true, "y": null}});
        let mut s = String::new();
        canonical_json(&v, &mut s);
        assert_eq!(s, r#"{"a":[1,2.5],"b":1.0,"c":{"y":null,"z":true}}"#);
    }

    #[test]
    fn tree_hash_depends_on_names_and_content() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir(d.path().join("sub")).unwrap();
        std::fs::write(d.path().join("sub/x"), b"1").unwrap();
        let a = tree_hash(&list_tree(d.path(), false).unwrap());
        std::fs::write(d.path().join("sub/x"), b"2").unwrap();
        let b = tree_hash(&list_tree(d.path(), false).unwrap());
        assert_ne!(a, b);
        let files = list_tree(d.path(), false).unwrap();
        assert!(files.contains_key("sub/x"));
        assert!(subtree(&files, "sub").is_some());
        assert!(subtree(&files, "nope").is_none());
    }
}
