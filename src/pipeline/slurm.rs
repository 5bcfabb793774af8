//! The Slurm executor: each stage that must run becomes a batch job (`sbatch`) that runs
//! `hwcpipe stage-job` on the shared store; the scheduler polls the job's state
//! (`squeue`, then `sacct`, with backoff) and commits the output exactly as the local
//! executor does, so the lock is the same whichever executor made it.
//!
//! The store and the workspace must be on a filesystem every node sees at the same path.
//! A job that fails, is cancelled, hits its time limit or loses its node is a failed stage
//! (with the job id and its log's tail); its checkpoint stays, so the next run resumes it.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};

use super::resources::Resources;
use crate::core::cancel::Interrupted;

/// How jobs are submitted: the command line that runs `hwcpipe` on a node, and policy.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// `hwcpipe` and its global options (`--root`, `--store`), absolute paths.
    pub hwcpipe: Vec<OsString>,
    /// The pipeline file (absolute) and its `--set` overrides.
    pub pipeline: PathBuf,
    pub sets: Vec<String>,
    /// The workspace root: jobs start there.
    pub root: PathBuf,
    /// A failed job is submitted again this many times (it resumes from its checkpoint);
    /// with any, jobs are also submitted `--requeue`, so Slurm requeues them itself when
    /// their node fails or they are preempted.
    pub retries: u32,
    /// The longest wait between two polls of a job's state.
    pub poll_max: Duration,
}

/// One stage's job.
pub struct Job<'a> {
    pub stage: &'a str,
    pub key: &'a str,
    pub short_key: &'a str,
    /// Where the job writes the output (the scheduler commits it).
    pub out_dir: &'a Path,
    pub resources: &'a Resources,
    /// Threads the stage may use (0: the CPUs Slurm gives the job).
    pub threads: usize,
    /// The store, for the job script and its Slurm log.
    pub store: &'a Path,
    /// The stage's log (the job appends to it; the scheduler notes the job id there).
    pub log_path: &'a Path,
}

/// A job's state as Slurm reports it.
#[derive(Clone, Debug, PartialEq)]
enum State {
    /// Pending, running, completing, requeued, suspended...
    Active(String),
    Completed,
    /// Failed, cancelled, timed out, node failure, out of memory...: its Slurm name.
    Ended(String),
    /// Neither squeue nor sacct knows it (yet, or any more).
    Unknown,
}

fn classify(state: &str) -> State {
    // sacct writes "CANCELLED by 0"; squeue writes "CANCELLED".
    let s = state.split_whitespace().next().unwrap_or("");
    match s {
        "" => State::Unknown,
        "COMPLETED" => State::Completed,
        "PENDING" | "RUNNING" | "CONFIGURING" | "COMPLETING" | "REQUEUED" | "REQUEUE_FED"
        | "REQUEUE_HOLD" | "RESIZING" | "SUSPENDED" | "STOPPED" | "SIGNALING" | "STAGE_OUT"
        | "RESV_DEL_HOLD" | "SPECIAL_EXIT" => State::Active(s.to_string()),
        other => State::Ended(other.to_string()),
    }
}

/// Runs one stage as a Slurm job and waits for it. `Err(Interrupted)` when `cancel` was
/// set (the job is cancelled with SIGTERM first, so it checkpoints as a local stage does).
pub fn run_job(job: &Job<'_>, opts: &SlurmOptions, cancel: &AtomicBool) -> Result<()> {
    let mut attempt = 0;
    loop {
        let id = submit(job, opts)?;
        note(
            job.log_path,
            &format!("slurm: submitted as job {id} (attempt {})", attempt + 1),
        );
        tracing::info!("stage {}: Slurm job {id}", job.stage);
        match wait(&id, opts, cancel)? {
            None => return Ok(()),
            Some(state) if cancel.load(Ordering::SeqCst) => {
                note(
                    job.log_path,
                    &format!("slurm: job {id} ended {state} on interrupt"),
                );
                return Err(Interrupted.into());
            }
            Some(state) => {
                let why = match state.as_str() {
                    "CANCELLED" => "was cancelled".to_string(),
                    "TIMEOUT" => "hit its time limit".to_string(),
                    "NODE_FAIL" => "lost its node".to_string(),
                    "OUT_OF_MEMORY" => "ran out of memory".to_string(),
                    "PREEMPTED" => "was preempted".to_string(),
                    _ => format!("ended {state}"),
                };
                note(job.log_path, &format!("slurm: job {id} {why}"));
                if attempt < opts.retries && state != "CANCELLED" {
                    attempt += 1;
                    tracing::warn!(
                        "stage {}: Slurm job {id} {why}; submitting it again ({attempt} of {})",
                        job.stage,
                        opts.retries
                    );
                    continue;
                }
                let log = slurm_log(job, &id);
                let named = if why.contains(&state) {
                    String::new()
                } else {
                    format!(" ({state})")
                };
                bail!(
                    "Slurm job {id} {why}{named}; its checkpoint is kept, so the next run \
                     resumes it. Last lines of {}:\n{}",
                    log.display(),
                    tail(&log, 20)
                );
            }
        }
    }
}

fn note(log: &Path, line: &str) {
    use std::io::Write;
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(log)
    {
        let _ = writeln!(f, "{line}");
    }
}

/// The job's own output file (`--output`), beside the stage's log.
fn slurm_log(job: &Job<'_>, id: &str) -> PathBuf {
    job.store
        .join("logs")
        .join(format!("{}-{}.slurm-{id}.out", job.stage, job.short_key))
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| format!("(cannot read: {e})"));
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Single-quotes `s` for the job script's shell.
fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The sbatch options of `resources`.
pub fn sbatch_options(r: &Resources) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(c) = r.cpus_per_task {
        out.push(format!("--cpus-per-task={c}"));
    }
    if let Some(m) = r.mem_mb {
        out.push(format!("--mem={m}M"));
    }
    if let Some(t) = r.runtime {
        out.push(format!("--time={t}"));
    }
    if let Some(p) = &r.slurm_partition {
        out.push(format!("--partition={p}"));
    }
    if let Some(a) = &r.slurm_account {
        out.push(format!("--account={a}"));
    }
    if let Some(g) = r.gpu {
        out.push(format!("--gpus={g}"));
    }
    if let Some(c) = &r.constraint {
        out.push(format!("--constraint={c}"));
    }
    out
}

/// Writes the job script and submits it; returns the job id.
fn submit(job: &Job<'_>, opts: &SlurmOptions) -> Result<String> {
    let dir = job.store.join("slurm");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let script = dir.join(format!("{}-{}.sh", job.stage, job.short_key));
    let mut argv: Vec<String> = opts
        .hwcpipe
        .iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    argv.extend([
        "stage-job".into(),
        opts.pipeline.to_string_lossy().into_owned(),
        "--stage".into(),
        job.stage.into(),
        "--key".into(),
        job.key.into(),
        "--out".into(),
        job.out_dir.to_string_lossy().into_owned(),
        "--threads".into(),
        job.threads.to_string(),
    ]);
    for s in &opts.sets {
        argv.push("--set".into());
        argv.push(s.clone());
    }
    let line: Vec<String> = argv.iter().map(|a| shell_quote(a)).collect();
    let text = format!(
        "#!/bin/bash\n# hwcpipe stage {} (key {}): written by `hwcpipe run --executor slurm`.\n\
         # exec, so that scancel's SIGTERM reaches hwcpipe, which checkpoints and stops.\n\
         exec {}\n",
        job.stage,
        job.short_key,
        line.join(" ")
    );
    crate::core::files::write(&script, text)?;
    let mut cmd = Command::new("sbatch");
    cmd.arg("--parsable")
        .arg(format!(
            "--job-name=hwcpipe-{}-{}",
            job.stage, job.short_key
        ))
        .arg(format!(
            "--output={}",
            job.store
                .join("logs")
                .join(format!("{}-{}.slurm-%j.out", job.stage, job.short_key))
                .display()
        ))
        .arg(format!("--chdir={}", opts.root.display()))
        .args(sbatch_options(job.resources));
    if opts.retries > 0 {
        cmd.arg("--requeue");
    }
    cmd.arg(&script);
    let out = cmd
        .output()
        .map_err(|e| anyhow!("cannot run sbatch (is Slurm installed here?): {e}"))?;
    if !out.status.success() {
        bail!(
            "sbatch refused stage `{}`: {}",
            job.stage,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    // --parsable prints "<id>" or "<id>;<cluster>".
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch printed no job id: {text:?}");
    }
    Ok(id)
}

/// Polls until the job ends: None when it completed, else the state it ended in. On
/// `cancel`, cancels it (SIGTERM, so it checkpoints) once.
fn wait(id: &str, opts: &SlurmOptions, cancel: &AtomicBool) -> Result<Option<String>> {
    let mut delay = Duration::from_millis(500);
    let mut cancelled = false;
    let mut unknown_since: Option<Instant> = None;
    loop {
        if cancel.load(Ordering::SeqCst) && !cancelled {
            cancelled = true;
            // SIGTERM to the job's processes, SIGKILL after the cluster's KillWait.
            let _ = Command::new("scancel").arg(id).status();
            delay = Duration::from_millis(500);
        }
        match query(id) {
            State::Active(_) => unknown_since = None,
            State::Unknown => {
                // Just submitted jobs may not show yet; one gone from both for long is lost.
                let since = *unknown_since.get_or_insert_with(Instant::now);
                if since.elapsed() > Duration::from_secs(120) {
                    return Ok(Some("VANISHED".into()));
                }
            }
            State::Completed => return Ok(None),
            State::Ended(state) => return Ok(Some(state)),
        }
        std::thread::sleep(delay);
        delay = (delay.mul_f64(1.5)).min(opts.poll_max);
        // Check the interrupt often even at a long poll interval.
        if cancel.load(Ordering::SeqCst) && !cancelled {
            delay = Duration::from_millis(200);
        }
    }
}

/// The job's state: squeue while Slurm keeps the job in memory, else accounting (sacct),
/// else the job completion log (`sacct --completion`, on clusters without slurmdbd).
fn query(id: &str) -> State {
    let run = |args: &[&str], program: &str| -> Option<String> {
        let out = Command::new(program).args(args).output().ok()?;
        out.status.success().then(|| {
            String::from_utf8_lossy(&out.stdout)
                .lines()
                .map(str::trim)
                .rfind(|l| !l.is_empty())
                .unwrap_or("")
                .to_string()
        })
    };
    if let Some(s) = run(&["-h", "-t", "all", "-j", id, "-o", "%T"], "squeue")
        && !s.is_empty()
    {
        return classify(&s);
    }
    for extra in [&[][..], &["--completion"][..]] {
        let mut args = vec!["-n", "-P", "-X", "-j", id, "-o", "State"];
        args.extend_from_slice(extra);
        if let Some(s) = run(&args, "sacct")
            && !s.is_empty()
        {
            return classify(&s);
        }
    }
    State::Unknown
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slurm_states_are_classified() {
        assert_eq!(classify("COMPLETED"), State::Completed);
        assert_eq!(classify("CANCELLED by 0"), State::Ended("CANCELLED".into()));
        assert_eq!(classify("TIMEOUT"), State::Ended("TIMEOUT".into()));
        assert_eq!(classify("NODE_FAIL"), State::Ended("NODE_FAIL".into()));
        assert_eq!(classify("PENDING"), State::Active("PENDING".into()));
        assert_eq!(classify("REQUEUED"), State::Active("REQUEUED".into()));
        assert_eq!(classify(""), State::Unknown);
    }

    #[test]
    fn resources_become_sbatch_options() {
        let r = Resources {
            cpus_per_task: Some(8),
            mem_mb: Some(16000),
            runtime: Some(90),
            slurm_partition: Some("gpu".into()),
            slurm_account: Some("robots".into()),
            gpu: Some(1),
            constraint: Some("avx512".into()),
        };
        assert_eq!(
            sbatch_options(&r),
            [
                "--cpus-per-task=8",
                "--mem=16000M",
                "--time=90",
                "--partition=gpu",
                "--account=robots",
                "--gpus=1",
                "--constraint=avx512"
            ]
        );
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
    }
}
