//! The pipeline engine end to end: caching, invalidation, status, lock files, diff, gc.

mod common;

use common::{Ws, diamond};

const P: &str = "pipelines/diamond.toml";

#[test]
fn diamond_runs_then_is_fully_cached() {
    let ws = diamond();
    let first = ws.run_ok(&[P]);
    assert_eq!(
        first.with_status("ran"),
        ["a", "b", "c", "d"],
        "{}",
        first.stdout
    );
    assert!(!ws.read("pipelines/diamond.lock").is_empty());

    let second = ws.run_ok(&[P]);
    assert_eq!(
        second.with_status("cached"),
        ["a", "b", "c", "d"],
        "{}",
        second.stdout
    );
    assert_eq!(second.lines().len(), 4);
    // Every line carries the short key.
    for line in second.stdout.lines() {
        let key = line.split_whitespace().nth(2).unwrap_or("");
        assert_eq!(key.len(), 12, "{line}");
    }
}

#[test]
fn changing_a_param_reruns_exactly_that_stage_and_its_descendants() {
    let ws = diamond();
    ws.run_ok(&[P]);
    ws.write(
        "pipelines/diamond.toml",
        &common::DIAMOND.replace("label = \"c\"", "label = \"c2\""),
    );
    let st = ws.hw(&["status", P]);
    assert!(
        st.stdout
            .contains("param `params.label` changed: \"c\" -> \"c2\""),
        "{}",
        st.stdout
    );
    assert!(
        st.stdout.contains("upstream `c` is not up to date"),
        "{}",
        st.stdout
    );

    let r = ws.run_ok(&[P]);
    assert_eq!(r.with_status("cached"), ["a", "b"], "{}", r.stdout);
    assert_eq!(r.with_status("ran"), ["c", "d"], "{}", r.stdout);
}

#[test]
fn editing_an_input_file_reruns_its_readers() {
    let ws = diamond();
    ws.run_ok(&[P]);
    ws.write("data/input.txt", "input v2\n");
    let st = ws.hw(&["status", P]);
    assert!(
        st.stdout.contains("input `data` (data/input.txt) changed"),
        "{}",
        st.stdout
    );
    let r = ws.run_ok(&[P]);
    assert_eq!(r.with_status("ran"), ["a", "b", "c", "d"], "{}", r.stdout);

    // Same content again: everything is already in the store.
    ws.write("data/input.txt", "input v1\n");
    let r = ws.run_ok(&[P]);
    assert_eq!(
        r.with_status("cached"),
        ["a", "b", "c", "d"],
        "{}",
        r.stdout
    );
}

#[test]
fn an_unchanged_upstream_output_stops_invalidation() {
    // c only reads the size of a.txt: a change of a that keeps the size leaves c's output,
    // and so d's key, as they were.
    let ws = diamond();
    ws.run_ok(&[P]);
    ws.write("data/input.txt", "input v3\n");
    let r = ws.run_ok(&[P]);
    assert_eq!(r.with_status("ran"), ["a", "b", "c", "d"]);
    ws.write("data/input.txt", "input v4\n");
    let lock_before = ws.read("pipelines/diamond.lock");
    let r = ws.run_ok(&[P]);
    assert_eq!(r.with_status("ran"), ["a", "b", "c", "d"]);
    let lock_after = ws.read("pipelines/diamond.lock");
    let c_block = |l: &str| {
        l.split("[stages.c]")
            .nth(1)
            .unwrap_or("")
            .split("[stages.d]")
            .next()
            .unwrap_or("")
            .lines()
            .find(|x| x.starts_with("output"))
            .map(str::to_string)
    };
    assert_eq!(
        c_block(&lock_before),
        c_block(&lock_after),
        "c's output must be the same bytes"
    );
}

#[test]
fn status_reports_never_run_and_up_to_date() {
    let ws = diamond();
    let st = ws.hw(&["status", P]);
    assert_eq!(st.stdout.matches("never run").count(), 4, "{}", st.stdout);
    ws.run_ok(&[P]);
    let st = ws.hw(&["status", P, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&st.stdout).expect("json");
    assert!(
        v.as_array()
            .is_some_and(|a| a.len() == 4 && a.iter().all(|s| s["status"] == "up-to-date"))
    );
}

#[test]
fn set_overrides_use_toml_syntax_and_change_keys() {
    let ws = diamond();
    ws.run_ok(&[P]);
    let lock = ws.read("pipelines/diamond.lock");
    let r = ws.run_ok(&[P, "--set", "stages.a.params.scale=3"]);
    assert_eq!(r.with_status("ran"), ["a", "b", "c", "d"], "{}", r.stdout);
    // The lock vouches for the pipeline as written, not for a run with overrides.
    assert_eq!(ws.read("pipelines/diamond.lock"), lock);
    assert!(r.stderr.contains("are not recorded"), "{}", r.stderr);
    let bad = ws.hw(&["run", P, "--set", "stages.a.params.scale=three"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("--set #1:1:"), "{}", bad.stderr);
}

#[test]
fn extends_deep_merges_and_the_child_wins() {
    let ws = diamond();
    ws.write(
        "pipelines/child.toml",
        "[pipeline]\nextends = \"diamond.toml\"\nname = \"child\"\n\n[stages.a.params]\nscale = 5\n",
    );
    ws.run_ok(&["pipelines/child.toml"]);
    let show = ws.hw(&["show", "pipelines/child.toml", "a", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&show.stdout).expect("json");
    let dir = v["path"].as_str().expect("path");
    let a = std::fs::read_to_string(std::path::Path::new(dir).join("a.txt")).expect("a.txt");
    assert_eq!(a, "input v1\n5\n");
    // The child kept the base's inputs and the other stages.
    assert!(ws.read("pipelines/child.lock").contains("[stages.d]"));
}

#[test]
fn two_workspaces_give_byte_identical_lock_files() {
    let (x, y) = (diamond(), diamond());
    x.run_ok(&[P, "--jobs", "1"]);
    y.run_ok(&[P, "--jobs", "4"]);
    let (lx, ly) = (
        x.read("pipelines/diamond.lock"),
        y.read("pipelines/diamond.lock"),
    );
    assert_eq!(lx, ly);
    assert!(
        !lx.contains(&x.root().display().to_string()),
        "no absolute paths in the lock"
    );
    assert!(
        lx.contains("loss = 0.25") && lx.contains("\"eval.ok\" = 1.0"),
        "{lx}"
    );
}

#[test]
fn diff_reports_outputs_and_metric_deltas() {
    let ws = diamond();
    ws.run_ok(&[P]);
    std::fs::copy(ws.path("pipelines/diamond.lock"), ws.path("old.lock")).expect("copy");
    ws.write(
        "pipelines/diamond.toml",
        &common::DIAMOND.replace("0.25", "0.5"),
    );
    ws.run_ok(&[P]);
    let same = ws.hw(&["diff", "old.lock", "old.lock", "--exit-code"]);
    assert_eq!(same.code, 0, "{}", same.stdout);
    let d = ws.hw(&["diff", "old.lock", "pipelines/diamond.lock", "--exit-code"]);
    assert_eq!(d.code, 1, "{}", d.stdout);
    assert!(d.stdout.contains("~ b"), "{}", d.stdout);
    assert!(
        d.stdout.contains("loss: 0.25 -> 0.5  (+0.25)"),
        "{}",
        d.stdout
    );
    assert!(!d.stdout.contains("~ a"), "a did not change:\n{}", d.stdout);
    let j = ws.hw(&["diff", "old.lock", "pipelines/diamond.lock", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&j.stdout).expect("json");
    assert_eq!(v["changed"][0]["stage"], "b");
}

#[test]
fn failing_command_reports_code_stderr_tail_and_log_and_commits_nothing() {
    let ws = diamond();
    ws.write(
        "pipelines/diamond.toml",
        &common::DIAMOND.replace(
            "cat $HWCPIPE_IN_B $HWCPIPE_IN_C > d.txt",
            "echo partial > d.txt; echo 'bad things happened' >&2; exit 3",
        ),
    );
    let r = ws.hw(&["run", P]);
    assert_eq!(r.code, 1);
    assert_eq!(r.status_of("d").as_deref(), Some("failed"));
    assert!(r.stderr.contains("exited with status 3"), "{}", r.stderr);
    assert!(r.stderr.contains("bad things happened"), "{}", r.stderr);
    assert!(r.stderr.contains(".hwcpipe/logs/d-"), "{}", r.stderr);
    // No object holds the partial output; the lock keeps the stages that did finish.
    let objects = std::fs::read_dir(ws.path(".hwcpipe/objects"))
        .expect("objects")
        .count();
    assert_eq!(objects, 3);
    assert!(
        std::fs::read_dir(ws.path(".hwcpipe/tmp"))
            .expect("tmp")
            .next()
            .is_none()
    );
    let lock = ws.read("pipelines/diamond.lock");
    assert!(lock.contains("[stages.c]") && !lock.contains("[stages.d]"));
}

#[test]
fn an_unfinished_run_keeps_the_lock_entries_it_did_not_reproduce() {
    let ws = diamond();
    ws.run_ok(&[P]);
    let full = ws.read("pipelines/diamond.lock");
    let block = |l: &str, id: &str| {
        let start = l.find(&format!("[stages.{id}]")).expect("stage block");
        let rest = &l[start + 1..];
        l[start..start + 1 + rest.find("\n[stages.").unwrap_or(rest.len())].to_string()
    };
    // New input: every stage's key changes, and d now fails.
    ws.write("data/input.txt", "input v2\n");
    ws.write(
        "pipelines/diamond.toml",
        &common::DIAMOND.replace("cat $HWCPIPE_IN_B $HWCPIPE_IN_C > d.txt", "exit 4"),
    );
    let r = ws.hw(&["run", P]);
    assert_eq!(r.code, 1);
    assert_eq!(r.status_of("d").as_deref(), Some("failed"));
    let after = ws.read("pipelines/diamond.lock");
    // The stages that ran are recorded anew; d keeps the entry of the run that produced it.
    assert_ne!(block(&after, "a"), block(&full, "a"));
    assert_ne!(block(&after, "c"), block(&full, "c"));
    assert_eq!(block(&after, "d"), block(&full, "d"), "{after}");
    // A run restricted by --only leaves the other stages' entries alone too.
    ws.write("pipelines/diamond.toml", common::DIAMOND);
    ws.run_ok(&[P, "--only", "b"]);
    assert_eq!(
        block(&ws.read("pipelines/diamond.lock"), "d"),
        block(&full, "d")
    );
    // Once the pipeline runs through, the lock is exactly the new run's.
    ws.run_ok(&[P]);
    let fresh = diamond();
    fresh.write("data/input.txt", "input v2\n");
    fresh.run_ok(&[P]);
    assert_eq!(
        ws.read("pipelines/diamond.lock"),
        fresh.read("pipelines/diamond.lock")
    );
}

#[test]
fn failed_upstream_skips_descendants_but_independent_stages_finish() {
    let ws = diamond();
    ws.write(
        "pipelines/diamond.toml",
        &common::DIAMOND.replace("cat $HWCPIPE_IN_A > b.txt;", "exit 1;"),
    );
    let r = ws.hw(&["run", P]);
    assert_eq!(r.code, 1);
    assert_eq!(r.status_of("b").as_deref(), Some("failed"));
    assert_eq!(r.status_of("c").as_deref(), Some("ran"));
    assert_eq!(r.status_of("d").as_deref(), Some("skipped"));
}

#[test]
fn dry_run_executes_nothing() {
    let ws = diamond();
    let r = ws.run_ok(&[P, "--dry-run"]);
    assert_eq!(r.with_status("would-run"), ["a", "b", "c", "d"]);
    assert!(!ws.path("pipelines/diamond.lock").exists());
    assert!(
        !ws.path(".hwcpipe/index").exists()
            || std::fs::read_dir(ws.path(".hwcpipe/index"))
                .expect("index")
                .next()
                .is_none()
    );
}

#[test]
fn only_and_force_select_stages() {
    let ws = diamond();
    let r = ws.run_ok(&[P, "--only", "b"]);
    assert_eq!(r.with_status("ran"), ["a", "b"]);
    let r = ws.run_ok(&[P, "--force", "a"]);
    assert_eq!(r.with_status("ran"), ["a", "c", "d"], "{}", r.stdout);
    // a's output is deterministic, so its forced re-run leaves b cached.
    assert_eq!(r.with_status("cached"), ["b"]);
    let bad = ws.hw(&["run", P, "--only", "zz"]);
    assert_ne!(bad.code, 0);
    assert!(bad.stderr.contains("no stage named `zz`"), "{}", bad.stderr);
}

#[test]
fn gc_keeps_what_locks_reference() {
    let ws = diamond();
    ws.run_ok(&[P]);
    ws.write("data/input.txt", "input v2\n");
    ws.run_ok(&[P]);
    let before = std::fs::read_dir(ws.path(".hwcpipe/objects"))
        .expect("objects")
        .count();
    let g = ws.hw(&["gc", P]);
    assert_eq!(g.code, 0, "{}", g.stderr);
    let after = std::fs::read_dir(ws.path(".hwcpipe/objects"))
        .expect("objects")
        .count();
    assert!(after < before, "{before} -> {after}");
    let r = ws.run_ok(&[P]);
    assert_eq!(r.with_status("cached"), ["a", "b", "c", "d"]);
    assert_eq!(ws.hw(&["verify"]).code, 0);
}

/// A lock cut at a stage boundary is valid TOML: gc must not take its missing stages'
/// objects for garbage. It refuses, naming them, and deletes only with --yes; a lock of
/// another format version is refused by gc and diff alike.
#[test]
fn gc_refuses_a_truncated_lock_and_every_command_a_foreign_version() {
    let ws = diamond();
    ws.run_ok(&[P]);
    let lock = ws.read("pipelines/diamond.lock");
    let cut = lock.find("[stages.c]").expect("stage c in the lock");
    ws.write("pipelines/diamond.lock", &lock[..cut]);
    for dry in [true, false] {
        let mut args = vec!["gc", P];
        if dry {
            args.push("--dry-run");
        }
        let g = ws.hw(&args);
        assert_ne!(g.code, 0, "{}", g.stdout);
        assert!(
            g.stderr
                .contains("lists 2 of the pipeline's 4 stages (no c, d)"),
            "{}",
            g.stderr
        );
    }
    assert_eq!(
        ws.hw(&["verify"]).code,
        0,
        "the refused gc deleted something"
    );
    let g = ws.hw(&["gc", P, "--yes"]);
    assert_eq!(g.code, 0, "{}", g.stderr);
    assert!(g.stdout.contains("removed 2 objects"), "{}", g.stdout);

    ws.write(
        "pipelines/diamond.lock",
        &lock.replace("version = 1", "version = 99"),
    );
    ws.write("old.lock", &lock);
    for args in [
        vec!["gc", P],
        vec!["diff", "old.lock", "pipelines/diamond.lock"],
    ] {
        let r = ws.hw(&args);
        assert_ne!(r.code, 0, "{args:?}: {}", r.stdout);
        assert!(
            r.stderr
                .contains("lock file version 99; this hwcpipe reads version 1"),
            "{args:?}: {}",
            r.stderr
        );
    }
}

#[test]
fn dag_prints_text_dot_and_json() {
    let ws = diamond();
    let t = ws.hw(&["dag", P]);
    assert!(t.stdout.contains("d  [command] <- b, c"), "{}", t.stdout);
    let d = ws.hw(&["dag", P, "--dot"]);
    assert!(d.stdout.contains("\"a\" -> \"b\";") && d.stdout.starts_with("digraph"));
    let j = ws.hw(&["dag", P, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&j.stdout).expect("json");
    assert_eq!(v["stages"][3]["needs"], serde_json::json!(["b", "c"]));
}

#[test]
fn store_can_be_moved_with_flag_or_env() {
    let ws = diamond();
    let store = ws.path("elsewhere");
    let r = ws.hw(&["--store", store.to_str().expect("utf8"), "run", P]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(store.join("objects").is_dir());
    assert!(!ws.path(".hwcpipe").exists());
    let out = ws
        .cmd(&["run", P])
        .env("HWCPIPE_STORE", &store)
        .output()
        .expect("run");
    assert!(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .all(|l| l.starts_with("cached"))
    );
}

#[test]
fn root_flag_resolves_relative_paths() {
    let ws = diamond();
    let elsewhere = tempfile::tempdir().expect("tmp");
    let out = std::process::Command::new(common::bin())
        .current_dir(elsewhere.path())
        .args(["--root", ws.root().to_str().expect("utf8"), "run", P])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(ws.path(".hwcpipe/objects").is_dir());
}

#[test]
fn command_environment_is_complete() {
    let ws = Ws::new();
    ws.write("scripts/s.sh", "echo script\n");
    ws.write(
        "pipelines/env.toml",
        r#"
[stages.e]
kind = "command"
run = "env | grep ^HWCPIPE_ | sed 's/=.*//' | sort > names.txt; [ \"$PWD\" = \"$HWCPIPE_OUT\" ] && echo same > cwd.txt; echo \"$HWCPIPE_PARAM_RATE $HWCPIPE_PARAM_NAME $HWCPIPE_PARAM_LIST\" > params.txt; bash $HWCPIPE_IN_SCRIPT > s.txt"
inputs = { script = "scripts/s.sh" }
params = { rate = 0.5, name = "x", list = [1, 2] }
"#,
    );
    ws.run_ok(&["pipelines/env.toml"]);
    let show = ws.hw(&["show", "pipelines/env.toml", "e", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&show.stdout).expect("json");
    let dir = std::path::PathBuf::from(v["path"].as_str().expect("path"));
    let names = std::fs::read_to_string(dir.join("names.txt")).expect("names");
    for n in [
        "HWCPIPE_CHECKPOINT",
        "HWCPIPE_IN_SCRIPT",
        "HWCPIPE_OUT",
        "HWCPIPE_PARAM_NAME",
        "HWCPIPE_PARAM_RATE",
        "HWCPIPE_SEED",
    ] {
        assert!(names.lines().any(|l| l == n), "{n} missing in {names}");
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("cwd.txt")).expect("cwd"),
        "same\n"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("params.txt")).expect("p"),
        "0.5 x [1, 2]\n"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("s.txt")).expect("s"),
        "script\n"
    );
    // Committed objects are read-only.
    let meta = std::fs::metadata(dir.join("s.txt")).expect("meta");
    assert!(meta.permissions().readonly());
}
