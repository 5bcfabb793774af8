//! Crashes, interrupts, corruption and concurrency: nothing computed is lost or corrupted.

mod common;

use std::os::unix::process::CommandExt;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{Ws, diamond};

/// A stage that counts to 10 in steps, saving its progress in $HWCPIPE_CHECKPOINT after
/// each one, and whose output depends only on the final count (so resumed == straight).
const COUNTER: &str = r#"
[pipeline]
name = "counter"

[stages.prep]
kind = "command"
run = "echo ready > prep.txt"

[stages.count]
kind = "command"
needs = ["prep"]
run = """
i=$(cat "$HWCPIPE_CHECKPOINT/progress" 2>/dev/null || echo 0)
echo "starting at $i" >&2
echo "$i" > "$HWCPIPE_CHECKPOINT/started_at_$i"
while [ "$i" -lt 10 ]; do
  sleep 0.15
  i=$((i + 1))
  echo "$i" > "$HWCPIPE_CHECKPOINT/progress.tmp" && mv "$HWCPIPE_CHECKPOINT/progress.tmp" "$HWCPIPE_CHECKPOINT/progress"
done
echo "count=$i" > count.txt
echo '{"count": 10}' > metrics.json
"""

[stages.after]
kind = "command"
run = "cat $HWCPIPE_IN_C > after.txt"
inputs = { c = "@count/count.txt" }
"#;

fn counter() -> Ws {
    let ws = Ws::new();
    ws.write("pipelines/counter.toml", COUNTER);
    ws
}

fn work_progress(ws: &Ws) -> Option<u32> {
    let work = ws.path(".hwcpipe/work");
    for e in std::fs::read_dir(work).ok()?.flatten() {
        if let Ok(s) = std::fs::read_to_string(e.path().join("progress")) {
            return s.trim().parse().ok();
        }
    }
    None
}

fn wait_for(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn kill_9_mid_stage_then_resume_gives_the_same_lock() {
    let ws = counter();
    let mut child = ws
        .cmd(&["run", "pipelines/counter.toml"])
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    wait_for("progress >= 3", Duration::from_secs(30), || {
        work_progress(&ws).is_some_and(|p| p >= 3)
    });
    // SAFETY: signalling the process group we just created.
    unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
    let _ = child.wait();
    let saved = work_progress(&ws).expect("checkpoint survives the crash");
    assert!((3..10).contains(&saved), "saved {saved}");

    let r = ws.run_ok(&["pipelines/counter.toml"]);
    assert_eq!(
        r.status_of("prep").as_deref(),
        Some("cached"),
        "{}",
        r.stdout
    );
    assert_eq!(
        r.status_of("count").as_deref(),
        Some("resumed"),
        "{}",
        r.stdout
    );
    assert_eq!(r.status_of("after").as_deref(), Some("ran"));
    // It really continued: the log shows where it started, and the checkpoint is gone.
    let logs = std::fs::read_dir(ws.path(".hwcpipe/logs")).expect("logs");
    let log: String = logs
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("count-"))
        .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
        .collect();
    assert!(log.contains("resuming from checkpoint"), "{log}");
    assert!(log.contains(&format!("starting at {saved}\n")), "{log}");
    assert!(
        std::fs::read_dir(ws.path(".hwcpipe/work"))
            .expect("work")
            .next()
            .is_none()
    );
    assert!(
        std::fs::read_dir(ws.path(".hwcpipe/tmp"))
            .expect("tmp")
            .next()
            .is_none()
    );

    let straight = counter();
    straight.run_ok(&["pipelines/counter.toml"]);
    assert_eq!(
        ws.read("pipelines/counter.lock"),
        straight.read("pipelines/counter.lock")
    );
    assert_eq!(ws.hw(&["verify"]).code, 0);
}

#[test]
fn ctrl_c_stops_gracefully_and_says_how_to_resume() {
    let ws = counter();
    let child = ws
        .cmd(&["run", "pipelines/counter.toml", "--grace", "5"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    wait_for("progress >= 2", Duration::from_secs(30), || {
        work_progress(&ws).is_some_and(|p| p >= 2)
    });
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(130), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("interrupted") && stdout.contains("count"),
        "{stdout}"
    );
    assert!(
        stderr.contains("hwcpipe run pipelines/counter.toml") && stderr.contains("resume"),
        "{stderr}"
    );
    assert!(work_progress(&ws).is_some(), "checkpoint kept");
    let r = ws.run_ok(&["pipelines/counter.toml"]);
    assert_eq!(
        r.status_of("count").as_deref(),
        Some("resumed"),
        "{}",
        r.stdout
    );
}

#[test]
fn a_flipped_byte_is_found_by_verify_and_recomputed_by_run() {
    let ws = diamond();
    ws.run_ok(&["pipelines/diamond.toml"]);
    assert_eq!(ws.hw(&["verify"]).code, 0);
    let show = ws.hw(&["show", "pipelines/diamond.toml", "b", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&show.stdout).expect("json");
    let object = v["output"].as_str().expect("output").to_string();
    let file = std::path::Path::new(v["path"].as_str().expect("path")).join("b.txt");
    let mut perms = std::fs::metadata(&file).expect("meta").permissions();
    #[allow(clippy::permissions_set_readonly_false)]
    perms.set_readonly(false);
    std::fs::set_permissions(&file, perms).expect("chmod");
    let mut bytes = std::fs::read(&file).expect("read");
    bytes[0] ^= 0x01;
    std::fs::write(&file, bytes).expect("write");

    let bad = ws.hw(&["verify"]);
    assert_eq!(bad.code, 1);
    assert!(bad.stderr.contains(&object), "{}", bad.stderr);

    let r = ws.run_ok(&["pipelines/diamond.toml"]);
    assert_eq!(r.status_of("b").as_deref(), Some("ran"), "{}", r.stdout);
    assert_eq!(r.with_status("cached"), ["a", "c", "d"]);
    assert_eq!(ws.hw(&["verify"]).code, 0);
}

#[test]
fn a_second_run_on_the_same_store_refuses_with_the_holders_pid() {
    let ws = counter();
    let mut first = ws
        .cmd(&["run", "pipelines/counter.toml"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    wait_for(
        "first run to start the stage",
        Duration::from_secs(30),
        || work_progress(&ws).is_some(),
    );
    let second = ws.hw(&["run", "pipelines/counter.toml"]);
    assert_ne!(second.code, 0);
    assert!(
        second.stderr.contains(&format!("pid {}", first.id())),
        "{}",
        second.stderr
    );
    assert!(second.stderr.contains("--wait"), "{}", second.stderr);
    // --wait queues behind it and then finds everything cached.
    let waited = ws.run_ok(&["pipelines/counter.toml", "--wait"]);
    assert!(first.wait().expect("wait").success());
    assert_eq!(
        waited.with_status("cached"),
        ["after", "count", "prep"],
        "{}",
        waited.stdout
    );
    assert_eq!(ws.hw(&["verify"]).code, 0);
}

#[test]
fn a_stale_lock_of_a_dead_process_is_taken_over() {
    let ws = diamond();
    std::fs::create_dir_all(ws.path(".hwcpipe")).expect("mkdir");
    // A pid that cannot be running: above the kernel's pid_max default.
    ws.write(".hwcpipe/lock", "4194999\n");
    let r = ws.run_ok(&["pipelines/diamond.toml"]);
    assert_eq!(r.with_status("ran").len(), 4);
}

#[test]
fn independent_stages_overlap_with_two_jobs() {
    let ws = Ws::new();
    let stage = |id: &str| {
        format!(
            "[stages.{id}]\nkind = \"command\"\nrun = \"date +%s.%N > start; sleep 1; date +%s.%N > end\"\nparams = {{ id = \"{id}\" }}\n\n"
        )
    };
    ws.write(
        "pipelines/par.toml",
        &format!("{}{}", stage("x"), stage("y")),
    );
    ws.run_ok(&["pipelines/par.toml", "--jobs", "2"]);
    let read = |id: &str, f: &str| -> f64 {
        let show = ws.hw(&["show", "pipelines/par.toml", id, "--json"]);
        let v: serde_json::Value = serde_json::from_str(&show.stdout).expect("json");
        let p = std::path::Path::new(v["path"].as_str().expect("path")).join(f);
        std::fs::read_to_string(p)
            .expect("read")
            .trim()
            .parse()
            .expect("float")
    };
    let (xs, xe, ys, ye) = (
        read("x", "start"),
        read("x", "end"),
        read("y", "start"),
        read("y", "end"),
    );
    assert!(
        xs < ye && ys < xe,
        "intervals [{xs},{xe}] and [{ys},{ye}] do not overlap"
    );
}
