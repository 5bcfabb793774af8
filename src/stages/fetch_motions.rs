//! `kind = "fetch_motions"`: the mocap files of a motion set, verified against the
//! manifest's sha256, plus a summary of every clip (frames, duration, root speed).
//!
//! Each file is taken from the workspace's own copy first (`local`, default `data/cmu`, the
//! clips the repository ships), then from the mirror (`mirror` or `HWCPIPE_MOCAP_MIRROR`) or
//! CMU's server for what that copy lacks. Where the files come from is not part of the cache
//! key: the checksums already pin the content.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use schemars::JsonSchema;
use serde::Deserialize;
use serde_json::json;

use crate::core::cancel::Interrupted;
use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::motion::fetch::{
    CMU_BASE_URL, MIRROR_ENV, Source, copy_local_verified, fetch_verified, sha256_hex,
};
use crate::motion::manifest::{self, asf_path};
use crate::motion::skeleton::{Skeleton, mean_root_speed};
use crate::motion::{amc, asf};
use crate::pipeline::stage::{InputDecl, Params, Stage, StageCtx, StageKind};

pub struct FetchMotionsKind;

#[derive(Deserialize, JsonSchema)]
struct FetchParams {
    manifest: String,
    /// The workspace's own copy in CMU's layout, read first (default `data/cmu`).
    local: Option<String>,
    mirror: Option<String>,
    base_url: Option<String>,
    #[serde(default = "default_retries")]
    retries: u32,
    #[serde(default = "default_timeout")]
    timeout_s: f64,
}

fn default_retries() -> u32 {
    3
}

fn default_timeout() -> f64 {
    60.0
}

/// Where the repository keeps the clips it ships.
const DEFAULT_LOCAL: &str = "data/cmu";

struct FetchMotions {
    manifest: String,
    /// `None` when the default folder is absent (a workspace that ships no clips).
    local: Option<PathBuf>,
    mirror: Option<PathBuf>,
    base_url: String,
    retries: u32,
    timeout: Duration,
}

impl StageKind for FetchMotionsKind {
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        generator.subschema_for::<FetchParams>()
    }

    fn name(&self) -> &'static str {
        "fetch_motions"
    }

    fn summary(&self) -> &'static str {
        "downloads (or copies from a mirror) the CMU mocap files of a motion set, checksum-verified"
    }

    fn key_exempt(&self) -> &'static [&'static str] {
        &["local", "mirror", "base_url", "retries", "timeout_s"]
    }

    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>> {
        let p: FetchParams = params.decode()?;
        if !(p.timeout_s > 0.0 && p.timeout_s.is_finite()) {
            return Err(vec![params.error(
                &[Seg::Key("timeout_s".into())],
                "must be a positive number of seconds",
            )]);
        }
        let mirror = p.mirror.map(|m| params.root.join(m));
        if let Some(m) = &mirror
            && !m.is_dir()
        {
            return Err(vec![params.error(
                &[Seg::Key("mirror".into())],
                format!("mirror directory not found: {}", m.display()),
            )]);
        }
        check_manifest(&p.manifest, params)?;
        let local = match p.local {
            Some(l) => {
                let dir = params.root.join(l);
                if !dir.is_dir() {
                    return Err(vec![params.error(
                        &[Seg::Key("local".into())],
                        format!("local copy not found: {}", dir.display()),
                    )]);
                }
                Some(dir)
            }
            None => Some(params.root.join(DEFAULT_LOCAL)).filter(|d| d.is_dir()),
        };
        Ok(Box::new(FetchMotions {
            manifest: p.manifest,
            local,
            mirror,
            base_url: p.base_url.unwrap_or_else(|| CMU_BASE_URL.to_string()),
            retries: p.retries,
            timeout: Duration::from_secs_f64(p.timeout_s),
        }))
    }
}

/// The motion set's manifest, loaded here too so that `--dry-run` reports its mistakes
/// (a bad sha256, a zero frame rate, an empty frame range) at their file and line. A
/// missing file is left to the input's resolution, which names it.
fn check_manifest(spec: &str, params: &Params<'_>) -> Result<(), Vec<Diagnostic>> {
    if spec.starts_with('@') {
        return Ok(());
    }
    let (path, _) = crate::pipeline::config::named_path(params.root, spec, super::MOTION_SET);
    if !path.is_file() {
        return Ok(());
    }
    let shown = crate::pipeline::config::display_path(params.root, &path);
    manifest::load(&path, &shown).map(|_| ()).map_err(|d| d.0)
}

impl FetchMotions {
    fn source(&self) -> Source {
        if let Some(m) = &self.mirror {
            return Source::Mirror(m.clone());
        }
        match std::env::var_os(MIRROR_ENV) {
            Some(m) if !m.is_empty() => Source::Mirror(PathBuf::from(m)),
            _ => Source::Http {
                base: self.base_url.clone(),
                retries: self.retries,
                timeout: self.timeout,
            },
        }
    }
}

impl Stage for FetchMotions {
    fn inputs(&self) -> Vec<InputDecl> {
        vec![InputDecl::param(
            "manifest",
            &self.manifest,
            super::MOTION_SET,
        )]
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let manifest_path = ctx.input("manifest")?;
        let set = manifest::load(manifest_path, &manifest_path.display().to_string())
            .map_err(|d| anyhow!("{d}"))?;
        self.fetch_files(&set, ctx)?;
        let skeletons = parse_skeletons(&set, ctx)?;
        write_summary(&set, &skeletons, ctx)
    }
}

impl FetchMotions {
    /// Every skeleton and clip of the set into the output, each verified. Verified files
    /// land in the checkpoint first, so an interrupted fetch resumes with what it has.
    fn fetch_files(&self, set: &manifest::MotionSet, ctx: &StageCtx<'_>) -> Result<()> {
        let source = self.source();
        tracing::info!(
            "fetching {} clips from {}{}",
            set.clips.len(),
            self.local
                .as_ref()
                .map(|l| format!("{} and, for what it lacks, ", l.display()))
                .unwrap_or_default(),
            source.describe()
        );
        let mut wanted: Vec<(String, String)> = set
            .skeletons
            .iter()
            .filter(|(s, _)| set.clips.iter().any(|c| &c.subject == *s))
            .map(|(s, h)| (asf_path(s), h.clone()))
            .collect();
        wanted.extend(set.clips.iter().map(|c| (c.amc_path(), c.sha256.clone())));
        let total = wanted.len() as u64;
        for (i, (rel, sha)) in wanted.iter().enumerate() {
            if ctx.cancelled() {
                return Err(Interrupted.into());
            }
            ctx.set_progress(i as u64, total, rel);
            let staged = ctx.checkpoint_dir.join(rel);
            let have = std::fs::read(&staged).is_ok_and(|b| &sha256_hex(&b) == sha);
            if !have {
                let pinned = set.pinned_at.get(rel).map(String::as_str);
                let local = self.local.as_deref();
                if !copy_local_verified(local, rel, sha, pinned, &staged)? {
                    fetch_verified(&source, rel, sha, pinned, &staged)?;
                }
            }
            let dest = ctx.out_dir.join(rel);
            if let Some(parent) = dest.parent() {
                std::fs::create_dir_all(parent)?;
            }
            std::fs::copy(&staged, &dest)
                .with_context(|| format!("cannot write {}", dest.display()))?;
        }
        Ok(())
    }
}

/// The skeleton of every subject with a clip: a file that does not parse must fail here,
/// not in training.
fn parse_skeletons(
    set: &manifest::MotionSet,
    ctx: &StageCtx<'_>,
) -> Result<BTreeMap<String, asf::Asf>> {
    let mut skeletons = BTreeMap::new();
    for subject in set.clips.iter().map(|c| c.subject.clone()) {
        if skeletons.contains_key(&subject) {
            continue;
        }
        let rel = asf_path(&subject);
        let text = read_text(&ctx.out_dir.join(&rel))?;
        skeletons.insert(subject, asf::parse(&rel, &text)?);
    }
    Ok(skeletons)
}

/// Parses every clip and writes `motions.json` (one entry per clip) and `metrics.json`
/// (totals and per-label counts and durations).
fn write_summary(
    set: &manifest::MotionSet,
    skeletons: &BTreeMap<String, asf::Asf>,
    ctx: &StageCtx<'_>,
) -> Result<()> {
    let mut clips = Vec::new();
    let mut per_label: BTreeMap<&str, (usize, f64)> = BTreeMap::new();
    let (mut total_frames, mut total_s) = (0usize, 0.0);
    for c in &set.clips {
        let skel = &skeletons[&c.subject];
        let rel = c.amc_path();
        let motion = amc::parse(&rel, &read_text(&ctx.out_dir.join(&rel))?, skel)?;
        let all = motion.frames();
        let [a, b] = c.frames.unwrap_or([0, all]);
        if b > all {
            return Err(anyhow!(
                "{}: frames = [{a}, {b}] but {rel} has {all} frames",
                set.name
            ));
        }
        let poses = Skeleton::new(skel).poses(&motion);
        let used = b - a;
        let duration = used as f64 / set.frame_rate_hz;
        let speed = mean_root_speed(&poses[a..b], set.frame_rate_hz);
        total_frames += used;
        total_s += duration;
        let e = per_label.entry(c.label.as_str()).or_default();
        e.0 += 1;
        e.1 += duration;
        clips.push(json!({
            "name": c.name(), "subject": c.subject, "trial": c.trial,
            "label": c.label.as_str(), "asf": c.asf_path(), "amc": rel,
            "frames_in_file": all, "frames": [a, b], "duration_s": duration,
            "mean_root_speed_mps": speed, "description": c.description,
        }));
    }
    let summary = json!({
        "name": set.name, "frame_rate_hz": set.frame_rate_hz, "clips": clips,
    });
    crate::core::files::write(
        ctx.out_dir.join("motions.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;
    let mut metrics = json!({
        "clips": set.clips.len(), "skeletons": skeletons.len(),
        "frames": total_frames, "duration_s": total_s,
    });
    for (label, (n, s)) in per_label {
        metrics[format!("{label}_clips")] = json!(n);
        metrics[format!("{label}_duration_s")] = json!(s);
    }
    crate::core::files::write(
        ctx.out_dir.join("metrics.json"),
        serde_json::to_string_pretty(&metrics)?,
    )?;
    Ok(())
}

fn read_text(path: &std::path::Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}
