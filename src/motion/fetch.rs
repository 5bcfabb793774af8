//! Getting mocap files: from the workspace's own copy, a local mirror directory or over
//! HTTP, always verified against the sha256 pinned in the manifest before anything is kept.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};

/// CMU's own server; files live at `<base>/subjects/NN/NN_MM.amc`.
pub const CMU_BASE_URL: &str = "http://mocap.cs.cmu.edu";
pub const MIRROR_ENV: &str = "HWCPIPE_MOCAP_MIRROR";

#[derive(Clone, Debug)]
pub enum Source {
    /// A directory laid out like CMU's site (`subjects/NN/...`).
    Mirror(PathBuf),
    Http {
        base: String,
        retries: u32,
        timeout: Duration,
    },
}

impl Source {
    pub fn describe(&self) -> String {
        match self {
            Source::Mirror(p) => format!("mirror {}", p.display()),
            Source::Http { base, .. } => base.clone(),
        }
    }
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Fetches `rel` (e.g. `subjects/35/35_01.amc`), checks its sha256 and writes it to `dest`.
/// `pinned_at` (`manifest:line`) says where that sha256 comes from, for a mismatch.
pub fn fetch_verified(
    source: &Source,
    rel: &str,
    sha256: &str,
    pinned_at: Option<&str>,
    dest: &Path,
) -> Result<()> {
    let bytes = match source {
        Source::Mirror(dir) => {
            let p = dir.join(rel);
            std::fs::read(&p).with_context(|| {
                format!(
                    "{rel}: cannot read {} (is the mirror laid out as subjects/NN/NN.asf?)",
                    p.display()
                )
            })?
        }
        Source::Http {
            base,
            retries,
            timeout,
        } => http_get(base, rel, *retries, *timeout, sha256)?,
    };
    if let Some((got, pinned)) = mismatch(&bytes, sha256, pinned_at) {
        bail!(
            "{rel}: checksum mismatch from {}: expected sha256 {sha256}{pinned}, got {got}",
            source.describe()
        );
    }
    write_verified(dest, &bytes)
}

/// `(actual sha256, " (pinned at ...)")` when `bytes` are not the pinned content.
fn mismatch(bytes: &[u8], sha256: &str, pinned_at: Option<&str>) -> Option<(String, String)> {
    let got = sha256_hex(bytes);
    (got != sha256).then(|| {
        let pinned = pinned_at
            .map(|at| format!(" (pinned at {at})"))
            .unwrap_or_default();
        (got, pinned)
    })
}

fn write_verified(dest: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = dest.parent() {
        std::fs::create_dir_all(parent)?;
    }
    crate::core::files::write(dest, bytes)?;
    Ok(())
}

/// Copies `rel` from the workspace's own copy `local` to `dest` when that copy has it, after
/// checking its sha256; `false` when there is no copy or no such file (the caller fetches it).
/// A file there with other content is an error: the repository's data was changed.
pub fn copy_local_verified(
    local: Option<&Path>,
    rel: &str,
    sha256: &str,
    pinned_at: Option<&str>,
    dest: &Path,
) -> Result<bool> {
    let Some(dir) = local else {
        return Ok(false);
    };
    let p = dir.join(rel);
    if !p.is_file() {
        return Ok(false);
    }
    let bytes = std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?;
    if let Some((got, pinned)) = mismatch(&bytes, sha256, pinned_at) {
        bail!(
            "{}: sha256 {got}, but the manifest pins {sha256}{pinned}. Restore the file \
             (git checkout) or delete it to download it.",
            p.display()
        );
    }
    write_verified(dest, &bytes)?;
    Ok(true)
}

/// GET with retries on transport errors, server errors and corrupted transfers; a 404 or
/// other client error fails at once.
fn http_get(
    base: &str,
    rel: &str,
    retries: u32,
    timeout: Duration,
    sha256: &str,
) -> Result<Vec<u8>> {
    let url = format!("{}/{rel}", base.trim_end_matches('/'));
    if !url.starts_with("http://") {
        // Built without TLS (no C toolchain dependencies); CMU serves plain HTTP.
        bail!(
            "{rel}: `{base}` is not an http:// URL; this build downloads over plain HTTP (as CMU serves it). For other sources, copy the files and set {MIRROR_ENV}."
        );
    }
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(timeout))
        .build()
        .into();
    let mut last = String::new();
    for attempt in 0..=retries {
        if attempt > 0 {
            std::thread::sleep(Duration::from_millis(200 * (1 << attempt.min(5))));
        }
        match agent.get(&url).call() {
            Ok(mut resp) => {
                let mut bytes = Vec::new();
                match resp
                    .body_mut()
                    .as_reader()
                    .take(1 << 30)
                    .read_to_end(&mut bytes)
                {
                    Ok(_) if sha256_hex(&bytes) == sha256 || attempt == retries => {
                        return Ok(bytes);
                    }
                    Ok(_) => last = "checksum mismatch".into(),
                    Err(e) => last = format!("transfer failed: {e}"),
                }
            }
            Err(ureq::Error::StatusCode(code)) if (400..500).contains(&code) => {
                bail!("{rel}: {url} answered HTTP {code}");
            }
            Err(e) => last = e.to_string(),
        }
        tracing::warn!("{url}: attempt {} failed: {last}", attempt + 1);
    }
    bail!(
        "{rel}: cannot download {url} after {} attempts ({last}).\n\
         Without network access, point hwcpipe at a local copy laid out like CMU's site \
         (subjects/NN/NN.asf, subjects/NN/NN_MM.amc): set {MIRROR_ENV}=/path/to/cmu, \
         or the stage's `mirror` parameter.",
        retries + 1
    )
}
