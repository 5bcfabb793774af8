//! The Slurm executor on a real one-node cluster (`scripts/slurm-one-node.sh`, which CI
//! starts; `HWCPIPE_REQUIRE_SLURM=1` makes its absence a failure): command stages and a
//! small training stage run as batch jobs with their resources, the lock equals the local
//! executor's, a job cancelled mid-training is a failed stage naming the job and the next
//! run resumes it from its checkpoint, and a failing job is retried when asked.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::Ws;

/// Whether a cluster answers here (an idle or busy node in `sinfo`).
fn cluster() -> bool {
    let up = Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .is_ok_and(|o| {
            o.status.success()
                && String::from_utf8_lossy(&o.stdout)
                    .lines()
                    .any(|l| ["idle", "mixed", "allocated"].contains(&l.trim()))
        });
    if !up {
        assert!(
            std::env::var_os("HWCPIPE_REQUIRE_SLURM").is_none(),
            "HWCPIPE_REQUIRE_SLURM is set but no Slurm node answers (scripts/slurm-one-node.sh)"
        );
        eprintln!("skipping: no Slurm cluster here (sudo scripts/slurm-one-node.sh starts one)");
    }
    up
}

fn pipeline(iterations: u32) -> String {
    format!(
        r#"
[pipeline]
name = "cluster"
seed = 5
resources = {{ cpus_per_task = 1, mem_mb = 2000 }}

[stages.a]
kind = "command"
run = "echo hello > out.txt"

[stages.b]
kind = "command"
run = "echo world > out.txt"

[stages.c]
kind = "command"
run = "cat $HWCPIPE_IN_A/out.txt $HWCPIPE_IN_B/out.txt > both.txt"
inputs = {{ a = "@a", b = "@b" }}

[stages.motions]
kind = "fetch_motions"
manifest = "cmu_locomotion"

[stages.expert]
kind = "retarget"
robot = "h1"
motions = "@motions"
labels = ["walk"]
record = 0

[stages.train]
kind = "train_policy"
role = "goal_tracking"
robot = "h1"
expert = "@expert"
envs = 16
iterations = {iterations}
checkpoint_every = 1
resources = {{ cpus_per_task = 2, runtime = 30 }}

[stages.train.ppo]
steps_per_env = 12
epochs = 1
minibatches = 1
critic_hidden = [64]
policy = {{ family = "gaussian", hidden = [64], init_std = 0.5 }}
"#
    )
}

fn workspace(iterations: u32) -> Ws {
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "motions", "terrains"]);
    ws.write("pipelines/cluster.toml", &pipeline(iterations));
    ws
}

fn run(ws: &Ws, extra: &[&str]) -> common::Run {
    let mut args = vec!["run", "pipelines/cluster.toml", "--slurm-poll-max", "1"];
    args.extend_from_slice(extra);
    common::Run::from(
        ws.cmd(&args)
            .env("HWCPIPE_MOCAP_MIRROR", common::cmu_data())
            .output()
            .expect("run"),
    )
}

/// The Slurm job ids a stage's log notes, in order.
fn job_ids(ws: &Ws, stage: &str) -> Vec<String> {
    let logs = ws.path(".hwcpipe/logs");
    let mut ids = Vec::new();
    for e in std::fs::read_dir(&logs).expect("logs").flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with(&format!("{stage}-")) && name.ends_with(".log") {
            let text = std::fs::read_to_string(e.path()).expect("log");
            for l in text.lines() {
                if let Some(rest) = l.strip_prefix("slurm: submitted as job ") {
                    ids.push(rest.split_whitespace().next().expect("id").to_string());
                }
            }
        }
    }
    ids
}

/// `squeue`'s fields for a job (`-t all` keeps finished jobs for the cluster's MinJobAge).
fn squeue(id: &str, format: &str) -> String {
    let out = Command::new("squeue")
        .args(["-h", "-t", "all", "-j", id, "-o", format])
        .output()
        .expect("squeue");
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

fn find(dir: &Path, name: &str) -> bool {
    walkdir::WalkDir::new(dir)
        .into_iter()
        .flatten()
        .any(|e| e.file_name() == name)
}

#[test]
#[ignore = "slow: needs a Slurm cluster (sudo scripts/slurm-one-node.sh)"]
fn stages_run_as_slurm_jobs_to_the_local_lock_and_a_cancelled_job_resumes() {
    if !cluster() {
        return;
    }
    // The same pipeline, locally and as Slurm jobs.
    let local = workspace(4);
    let r = run(&local, &[]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    let slurm = workspace(4);
    let r = run(&slurm, &["--executor", "slurm"]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(
        r.with_status("ran"),
        ["a", "b", "c", "expert", "motions", "train"]
    );
    assert_eq!(
        local.read("pipelines/cluster.lock"),
        slurm.read("pipelines/cluster.lock"),
        "the Slurm executor's lock differs from the local one"
    );
    // Every stage was its own job, with its resources (the stage's over the pipeline's).
    for stage in ["a", "b", "c", "motions", "expert", "train"] {
        let ids = job_ids(&slurm, stage);
        assert_eq!(ids.len(), 1, "{stage}: {ids:?}");
        assert_eq!(squeue(&ids[0], "%T"), "COMPLETED", "{stage}");
        assert!(
            squeue(&ids[0], "%j").starts_with(&format!("hwcpipe-{stage}-")),
            "{stage}"
        );
    }
    let train = &job_ids(&slurm, "train")[0];
    assert_eq!(squeue(train, "%C %m %l"), "2 2000M 30:00");
    // (No limit of its own: squeue then shows UNLIMITED or, for a job the backfill
    // scheduler started, the partition's 365 days.)
    assert_eq!(squeue(&job_ids(&slurm, "a")[0], "%C %m"), "1 2000M");

    // A training job cancelled (scancel) once its first checkpoint is written.
    let long = workspace(40);
    let mut child = long
        .cmd(&[
            "run",
            "pipelines/cluster.toml",
            "--executor",
            "slurm",
            "--slurm-poll-max",
            "1",
        ])
        .env("HWCPIPE_MOCAP_MIRROR", common::cmu_data())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let t = Instant::now();
    while !find(&long.path(".hwcpipe/work"), "trainer.json") {
        assert!(
            t.elapsed() < Duration::from_secs(600),
            "no checkpoint appeared"
        );
        if let Ok(Some(status)) = child.try_wait() {
            panic!("the run ended before the training checkpointed: {status}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let id = job_ids(&long, "train").pop().expect("the training job");
    let cancelled = Command::new("scancel").arg(&id).status().expect("scancel");
    assert!(cancelled.success());
    let out = common::Run::from(child.wait_with_output().expect("wait"));
    assert_ne!(out.code, 0, "{}", out.stdout);
    assert_eq!(out.status_of("train").as_deref(), Some("failed"));
    assert!(
        out.stderr
            .contains(&format!("Slurm job {id} was cancelled")),
        "{}",
        out.stderr
    );
    let again = run(&long, &["--executor", "slurm"]);
    assert_eq!(again.code, 0, "{}\n{}", again.stdout, again.stderr);
    assert_eq!(again.status_of("train").as_deref(), Some("resumed"));
    let straight = workspace(40);
    let r = run(&straight, &[]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(
        long.read("pipelines/cluster.lock"),
        straight.read("pipelines/cluster.lock"),
        "the resumed Slurm run and the straight local run differ"
    );
}

#[test]
#[ignore = "slow: needs a Slurm cluster (sudo scripts/slurm-one-node.sh)"]
fn a_failing_job_is_a_failed_stage_with_its_job_and_log_and_is_retried_when_asked() {
    if !cluster() {
        return;
    }
    let ws = Ws::new();
    ws.write(
        "pipelines/cluster.toml",
        r#"
[stages.bad]
kind = "command"
run = "echo about to fail >&2; exit 3"
"#,
    );
    let r = run(&ws, &["--executor", "slurm", "--slurm-retries", "1"]);
    assert_ne!(r.code, 0);
    let ids = job_ids(&ws, "bad");
    assert_eq!(ids.len(), 2, "one retry: {ids:?}");
    let last = &ids[1];
    assert!(
        r.stderr.contains(&format!("Slurm job {last} ended FAILED")),
        "{}",
        r.stderr
    );
    assert!(
        r.stderr.contains("about to fail"),
        "the job's log tail: {}",
        r.stderr
    );
    assert_eq!(squeue(last, "%T"), "FAILED");
}
