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

/// SIGINT to hwcpipe alone, and to its whole process group as a terminal's Ctrl-C sends
/// it: the same graceful stop, exit 130 and resume hint either way (the stage's command
/// runs in a group of its own, so only hwcpipe sees the terminal's signal).
#[test]
fn ctrl_c_stops_gracefully_and_says_how_to_resume() {
    for to_group in [false, true] {
        let ws = counter();
        let child = ws
            .cmd(&["run", "pipelines/counter.toml", "--grace", "5"])
            .process_group(0)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn");
        wait_for("progress >= 2", Duration::from_secs(30), || {
            work_progress(&ws).is_some_and(|p| p >= 2)
        });
        let target = if to_group {
            -(child.id() as i32)
        } else {
            child.id() as i32
        };
        // SAFETY: signalling our own child (or the process group made for it).
        unsafe { libc::kill(target, libc::SIGINT) };
        let out = child.wait_with_output().expect("wait");
        let stderr = String::from_utf8_lossy(&out.stderr);
        let stdout = String::from_utf8_lossy(&out.stdout);
        let how = if to_group { "group" } else { "pid" };
        assert_eq!(
            out.status.code(),
            Some(130),
            "SIGINT to {how}: {stdout}\n{stderr}"
        );
        assert!(
            stdout.contains("interrupted") && stdout.contains("count"),
            "SIGINT to {how}: {stdout}"
        );
        assert!(
            stderr.contains("hwcpipe run pipelines/counter.toml") && stderr.contains("resume"),
            "SIGINT to {how}: {stderr}"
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
    // status tells the truth too.
    let st = ws.hw(&["status", "pipelines/diamond.toml"]);
    assert!(
        st.stdout.contains("b  stale") && st.stdout.contains("is corrupted"),
        "{}",
        st.stdout
    );

    let r = ws.run_ok(&["pipelines/diamond.toml"]);
    assert_eq!(r.status_of("b").as_deref(), Some("ran"), "{}", r.stdout);
    assert_eq!(r.with_status("cached"), ["a", "c", "d"]);
    assert!(
        r.stderr.contains("is corrupted; running `b` again"),
        "{}",
        r.stderr
    );
    assert_eq!(ws.hw(&["verify"]).code, 0);
}

/// `hwcpipe show --json` of a stage of the diamond pipeline.
fn show_diamond_stage(ws: &Ws, stage: &str) -> serde_json::Value {
    let r = ws.hw(&["show", "pipelines/diamond.toml", stage, "--json"]);
    serde_json::from_str(&r.stdout).expect("json")
}

/// A truncated index entry and a deleted object are each named for what they are, by
/// verify, status and run (the index was not checked, and a deleted object was called
/// corrupted).
#[test]
fn a_truncated_index_entry_and_a_deleted_object_are_named_as_such() {
    let ws = diamond();
    ws.run_ok(&["pipelines/diamond.toml"]);
    let show = |stage: &str| show_diamond_stage(&ws, stage);
    let (b, c) = (show("b"), show("c"));
    // Truncate b's index entry.
    let index = ws.path(&format!(
        ".hwcpipe/index/{}.json",
        b["key"].as_str().expect("key")
    ));
    let text = std::fs::read_to_string(&index).expect("index");
    std::fs::write(&index, &text[..text.len() / 2]).expect("truncate");
    // Delete c's object.
    let object = std::path::PathBuf::from(c["path"].as_str().expect("path"));
    for e in walkdir::WalkDir::new(&object).into_iter().flatten() {
        if e.file_type().is_dir() {
            let mut p = std::fs::metadata(e.path()).expect("meta").permissions();
            #[allow(clippy::permissions_set_readonly_false)]
            p.set_readonly(false);
            std::fs::set_permissions(e.path(), p).expect("chmod");
        }
    }
    std::fs::remove_dir_all(&object).expect("delete");

    let v = ws.hw(&["verify"]);
    assert_eq!(v.code, 1);
    assert!(
        v.stderr.contains("corrupted index entry")
            && v.stderr.contains(&index.display().to_string()),
        "{}",
        v.stderr
    );
    assert!(v.stderr.contains("missing object"), "{}", v.stderr);
    assert!(!v.stderr.contains("corrupted object"), "{}", v.stderr);

    let st = ws.hw(&["status", "pipelines/diamond.toml"]).stdout;
    assert!(
        st.contains("index entry in the store is unreadable"),
        "{st}"
    );
    assert!(st.contains("is missing"), "{st}");

    let r = ws.run_ok(&["pipelines/diamond.toml"]);
    assert!(
        r.stderr.contains("index entry for stage `b`"),
        "{}",
        r.stderr
    );
    assert!(
        r.stderr.contains("is missing; running `c` again"),
        "{}",
        r.stderr
    );
    assert_eq!(r.with_status("ran"), ["b", "c"], "{}", r.stdout);
    assert_eq!(ws.hw(&["verify"]).code, 0);
}

/// An index entry edited to name another stage's intact object is caught by verify,
/// status and run, and the run drops only that entry: the other stage's object stays and
/// that stage stays cached (it used to be deleted and recomputed).
#[test]
fn an_index_entry_naming_another_stages_object_is_caught_and_that_object_kept() {
    let ws = diamond();
    ws.run_ok(&["pipelines/diamond.toml"]);
    let show = |stage: &str| show_diamond_stage(&ws, stage);
    let (b, c) = (show("b"), show("c"));
    let index = |v: &serde_json::Value| {
        ws.path(&format!(
            ".hwcpipe/index/{}.json",
            v["key"].as_str().expect("key")
        ))
    };
    // b's entry, with c's output and file list: a well-formed entry, an intact object.
    let mut entry: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(index(&b)).expect("b")).expect("json");
    let theirs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(index(&c)).expect("c")).expect("json");
    entry["output"] = theirs["output"].clone();
    entry["files"] = theirs["files"].clone();
    std::fs::write(
        index(&b),
        serde_json::to_string_pretty(&entry).expect("json"),
    )
    .expect("write");

    let v = ws.hw(&["verify"]);
    assert_eq!(v.code, 1, "{}", v.stdout);
    assert!(
        v.stderr.contains("misfiled index entry")
            && v.stderr.contains(&index(&b).display().to_string()),
        "{}",
        v.stderr
    );
    assert!(!v.stderr.contains("corrupted object"), "{}", v.stderr);
    let st = ws.hw(&["status", "pipelines/diamond.toml"]).stdout;
    assert!(st.contains("not the output its key produced"), "{st}");

    let r = ws.run_ok(&["pipelines/diamond.toml"]);
    assert_eq!(r.with_status("ran"), ["b"], "{}", r.stdout);
    assert_eq!(r.status_of("c").as_deref(), Some("cached"), "{}", r.stdout);
    assert!(
        std::path::Path::new(c["path"].as_str().expect("path")).is_dir(),
        "c's object was deleted"
    );
    assert_eq!(ws.hw(&["verify"]).code, 0);
    assert_eq!(show("b")["output"], b["output"]);
}

/// A checkpoint a stage cannot resume from fails the run with its path and the way out;
/// status says the stage holds a checkpoint (it said "never run"), and `--force` clears it.
#[test]
fn a_damaged_checkpoint_is_named_and_cleared_by_force() {
    let ws = Ws::new();
    let marker = ws.path("first_attempt_done");
    ws.write(
        "pipelines/resume.toml",
        &format!(
            r#"[pipeline]
name = "resume"

[stages.train]
kind = "command"
run = """
state="$HWCPIPE_CHECKPOINT/state"
if [ -f "$state" ] && ! grep -qx ok "$state"; then echo "cannot read $state" >&2; exit 3; fi
if [ ! -e {marker} ]; then touch {marker}; echo garbage > "$state"; exit 1; fi
echo done > out.txt
"""
"#,
            marker = marker.display()
        ),
    );
    let first = ws.hw(&["run", "pipelines/resume.toml"]);
    assert_ne!(first.code, 0, "{}", first.stderr);
    let st = ws.hw(&["status", "pipelines/resume.toml"]).stdout;
    assert!(
        st.contains("resumes from its checkpoint") && st.contains("--force train"),
        "{st}"
    );

    let second = ws.hw(&["run", "pipelines/resume.toml"]);
    assert_ne!(second.code, 0);
    let text = format!("{}{}", second.stdout, second.stderr);
    assert!(
        text.contains("resumed from its checkpoint")
            && text.contains(".hwcpipe/work/")
            && text.contains("hwcpipe run --force train"),
        "{text}"
    );

    let forced = ws.run_ok(&["pipelines/resume.toml", "--force", "train"]);
    assert_eq!(
        forced.status_of("train").as_deref(),
        Some("ran"),
        "{}",
        forced.stdout
    );
    assert!(
        std::fs::read_dir(ws.path(".hwcpipe/work")).map_or(0, |d| d
            .filter(|e| e.as_ref().is_ok_and(|e| e.path().is_dir()))
            .count())
            == 0,
        "the checkpoint is left"
    );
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

/// Everything works for a user who is not root: the store's commit moved a directory it
/// had already made read-only, which only root may do. As root the test drops to
/// `nobody` with setpriv (skipping, with a message, where it cannot).
#[test]
fn a_pipeline_runs_and_reruns_as_an_unprivileged_user() {
    let ws = diamond();
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    let mut cmd = if root {
        let probe = std::process::Command::new("setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups", "true"])
            .output();
        if !probe.is_ok_and(|o| o.status.success()) {
            eprintln!("skipped: running as root and setpriv cannot drop to uid 65534 here");
            return;
        }
        // The binary must be reachable by nobody: a copy in the workspace, all of it theirs.
        std::fs::copy(common::bin(), ws.path("hwcpipe")).expect("copy binary");
        let chown = std::process::Command::new("chown")
            .args(["-R", "65534:65534"])
            .arg(ws.root())
            .status()
            .expect("chown");
        assert!(chown.success());
        let mut c = std::process::Command::new("setpriv");
        c.args(["--reuid=65534", "--regid=65534", "--clear-groups"])
            .arg(ws.path("hwcpipe"));
        c
    } else {
        std::process::Command::new(common::bin())
    };
    cmd.current_dir(ws.root())
        .args(["run", "pipelines/diamond.toml"])
        .env_remove("HWCPIPE_STORE");
    let run = |c: &mut std::process::Command| common::Run::from(c.output().expect("run"));
    let first = run(&mut cmd);
    assert_eq!(
        first.code, 0,
        "unprivileged run failed:\n{}\n{}",
        first.stdout, first.stderr
    );
    assert_eq!(first.with_status("ran"), ["a", "b", "c", "d"]);
    let again = run(&mut cmd);
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert_eq!(again.with_status("cached"), ["a", "b", "c", "d"]);
    // Its objects are read-only, top directory included.
    use std::os::unix::fs::PermissionsExt;
    let objects: Vec<_> = std::fs::read_dir(ws.path(".hwcpipe/objects"))
        .expect("objects")
        .flatten()
        .collect();
    assert_eq!(objects.len(), 4);
    for o in objects {
        let mode = o.metadata().expect("stat").permissions().mode();
        assert_eq!(
            mode & 0o222,
            0,
            "{} is writable ({mode:o})",
            o.path().display()
        );
    }
}

/// The process group a command stage runs in, from its checkpoint's writer lock.
fn stage_group(ws: &Ws) -> Option<i32> {
    std::fs::read_dir(ws.path(".hwcpipe/work"))
        .ok()?
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "writer"))
        .find_map(|e| std::fs::read_to_string(e.path()).ok()?.trim().parse().ok())
}

/// kill -9 of `hwcpipe run` alone (not its process group) at five moments of a
/// checkpointing stage: the stage's processes die with it every time (none writes the
/// checkpoint beside the next run), and the resumed runs end in the lock an uninterrupted
/// run writes.
#[test]
fn kill_9_at_five_moments_leaves_no_stage_process_and_resumes_to_the_same_lock() {
    let ws = counter();
    for target in [1, 3, 5, 6, 8] {
        let mut child = ws
            .cmd(&["run", "pipelines/counter.toml"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn");
        wait_for(
            &format!("progress >= {target}"),
            Duration::from_secs(30),
            || work_progress(&ws).is_some_and(|p| p >= target),
        );
        let group = stage_group(&ws).expect("the stage's writer lock names its group");
        // SAFETY: signalling the hwcpipe process we started.
        unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
        let _ = child.wait();
        // SAFETY: kill(2) with signal 0 only asks whether the group has members.
        wait_for(
            &format!("the stage's process group {group} to die with hwcpipe"),
            Duration::from_secs(3),
            || unsafe { libc::kill(-group, 0) } != 0,
        );
        let saved = work_progress(&ws).expect("checkpoint survives");
        assert!(saved >= target, "saved {saved} < {target}");
    }
    let r = ws.run_ok(&["pipelines/counter.toml"]);
    assert_eq!(
        r.status_of("count").as_deref(),
        Some("resumed"),
        "{}",
        r.stdout
    );
    let straight = counter();
    straight.run_ok(&["pipelines/counter.toml"]);
    assert_eq!(
        ws.read("pipelines/counter.lock"),
        straight.read("pipelines/counter.lock")
    );
}

/// A write refused by the file-size limit (`ulimit -f`, with SIGXFSZ ignored as a shell
/// script may do) is an error naming the file; the store stays intact and the next run
/// without the limit finishes.
#[test]
fn a_file_size_limit_error_names_the_file_and_loses_nothing() {
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "motions"]);
    ws.write(
        "pipelines/fs.toml",
        "[pipeline]\nname = \"fs\"\n\n[stages.motions]\nkind = \"fetch_motions\"\nmanifest = \"cmu_locomotion\"\n",
    );
    let mirror = common::cmu_data();
    let limited = std::process::Command::new("bash")
        .arg("-c")
        // 1,500 KiB: below the largest clip of the set (131_09.amc, 1.8 MB).
        .arg("trap '' XFSZ; ulimit -f 1500; exec \"$0\" run pipelines/fs.toml")
        .arg(common::bin())
        .current_dir(ws.root())
        .env("HWCPIPE_MOCAP_MIRROR", &mirror)
        .env_remove("HWCPIPE_STORE")
        .output()
        .expect("bash");
    let r = common::Run::from(limited);
    assert_eq!(r.code, 1, "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr.contains("cannot write ") && r.stderr.contains(".amc: File too large"),
        "{}",
        r.stderr
    );
    assert_eq!(ws.hw(&["verify"]).code, 0);
    let mut again = ws.cmd(&["run", "pipelines/fs.toml"]);
    again.env("HWCPIPE_MOCAP_MIRROR", &mirror);
    let again = common::Run::from(again.output().expect("run"));
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert_eq!(
        again.status_of("motions").as_deref(),
        Some("resumed"),
        "{}",
        again.stdout
    );
}

/// The pids whose command line contains `token`.
fn processes_with(token: &str) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let pid: u32 = e.file_name().to_str()?.parse().ok()?;
            let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
            let text = String::from_utf8_lossy(&cmdline).replace('\0', " ");
            text.contains(token).then_some(pid)
        })
        .collect()
}

/// A command stage whose program leaves grandchildren: a background sleep and a pipeline.
fn grandchildren(token: &str) -> Ws {
    let ws = Ws::new();
    ws.write(
        "pipelines/g.toml",
        &format!(
            "[stages.a]\nkind = \"command\"\nrun = \"sleep {token}1 & (sleep {token}2 && echo x) | cat; wait\"\n"
        ),
    );
    ws
}

/// kill -9 or SIGTERM of `hwcpipe run` while a command stage's grandchildren run: none
/// of them outlives it (the guard that leads the command's group kills the whole group).
#[test]
fn a_command_stages_grandchildren_end_with_hwcpipe() {
    for (signal, token) in [(libc::SIGKILL, "63.71"), (libc::SIGTERM, "63.72")] {
        let ws = grandchildren(token);
        let mut child = ws
            .cmd(&["run", "pipelines/g.toml"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn");
        wait_for(
            "the grandchildren to start",
            Duration::from_secs(10),
            || processes_with(&format!("sleep {token}")).len() >= 2,
        );
        // SAFETY: signalling the hwcpipe process we started (not its group).
        unsafe { libc::kill(child.id() as i32, signal) };
        let _ = child.wait();
        wait_for(
            &format!("sleep {token}* to end after signal {signal}"),
            Duration::from_secs(5),
            || processes_with(&format!("sleep {token}")).is_empty(),
        );
    }
}

/// A command that leaves a background child finishes when it exits (the child does not
/// hold the stage through its stderr), and the child is gone then: nothing writes into
/// an output after it is committed.
#[test]
fn a_background_child_does_not_hold_a_command_stage() {
    let ws = Ws::new();
    ws.write(
        "pipelines/bg.toml",
        "[stages.a]\nkind = \"command\"\nrun = \"(sleep 63.73 && touch late) & echo started\"\n",
    );
    let t = Instant::now();
    ws.run_ok(&["pipelines/bg.toml"]);
    assert!(
        t.elapsed() < Duration::from_secs(20),
        "the stage waited for its background child"
    );
    assert!(
        processes_with("sleep 63.73").is_empty(),
        "the background child outlived its stage"
    );
}
