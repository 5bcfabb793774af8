//! The code a stage runs is part of its key: an edit to a science source file, rebuilt,
//! makes exactly the stages whose kind reaches that file stale, and no version is bumped
//! by hand.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::Ws;

fn kinds(bin: &Path) -> serde_json::Value {
    let out = Command::new(bin)
        .args(["kinds", "--json"])
        .output()
        .expect("run kinds");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("json")
}

fn reaches(kind: &serde_json::Value, file: &str) -> bool {
    kind["files"]
        .as_array()
        .expect("files")
        .iter()
        .any(|f| f == file)
}

#[test]
fn every_kind_covers_its_own_file_and_only_the_science_it_imports() {
    let v = kinds(Path::new(common::bin()));
    let by = |name: &str| {
        v.as_array()
            .expect("kinds")
            .iter()
            .find(|k| k["kind"] == name)
            .cloned()
            .expect("kind")
    };
    for k in v.as_array().expect("kinds") {
        let name = k["kind"].as_str().expect("name");
        assert_eq!(k["code"].as_str().map(str::len), Some(64), "{name}");
        assert!(reaches(k, &format!("stages/{name}.rs")), "{name}: {k}");
        // The engine never counts: caching does not change what a stage computes.
        assert!(
            !k["files"].to_string().contains("pipeline/"),
            "{name}: {}",
            k["files"]
        );
    }
    // A command stage runs the user's program: no science in its key.
    assert!(!by("command")["files"].to_string().contains("sim/"));
    for kind in [
        "train_policy",
        "uncertainty_set",
        "train_selector",
        "evaluate",
    ] {
        assert!(reaches(&by(kind), "sim/world.rs"), "{kind}");
        assert!(reaches(&by(kind), "learn/ppo.rs"), "{kind}");
    }
    assert!(!reaches(&by("retarget"), "sim/zmp.rs"));
    assert!(reaches(&by("retarget"), "motion/retarget.rs"));
}

/// Copies every file of `from` into `to`; with `link`, as hard links (a build directory's
/// copy that shares the compiled dependencies and costs no disk), leaving out this
/// package's own outputs and incremental state, which the copy builds anew.
fn copy_tree(from: &Path, to: &Path, link: bool) {
    let ours = |e: &walkdir::DirEntry| {
        let name = e.file_name().to_string_lossy();
        link && (name.starts_with("hwcpipe")
            || name.starts_with("libhwcpipe")
            || name == "incremental")
    };
    for entry in walkdir::WalkDir::new(from)
        .into_iter()
        .filter_entry(|e| !ours(e))
    {
        let entry = entry.expect("walk");
        let rel = entry.path().strip_prefix(from).expect("inside");
        let dest = to.join(rel);
        if entry.file_type().is_dir() {
            std::fs::create_dir_all(&dest).expect("mkdir");
        } else if entry.file_type().is_file()
            && (!link || std::fs::hard_link(entry.path(), &dest).is_err())
        {
            std::fs::copy(entry.path(), &dest).expect("copy");
        }
    }
}

#[test]
#[ignore = "slow: rebuilds a copy of the crate twice (~10 min on 2 cores)"]
fn a_rebuilt_science_edit_makes_only_the_stages_that_run_it_stale() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let bin = PathBuf::from(common::bin());
    // target/<profile>/hwcpipe: the profile directory holds the compiled dependencies.
    let profile_dir = bin.parent().expect("profile dir");
    let profile = profile_dir.file_name().expect("profile").to_owned();
    let scratch = tempfile::tempdir().expect("tempdir");
    let copy = scratch.path().join("hwcpipe");
    for dir in ["src", "vendor", "presets"] {
        copy_tree(&repo.join(dir), &copy.join(dir), false);
    }
    for f in ["build.rs", "Cargo.lock", "Cargo.toml"] {
        std::fs::copy(repo.join(f), copy.join(f)).expect("copy");
    }
    std::fs::create_dir_all(copy.join("tests")).expect("mkdir");
    std::fs::write(copy.join("tests/probe.rs"), "#[test]\nfn probe() {}\n").expect("probe");
    // The edit: a science file only the simulating kinds reach.
    let zmp = copy.join("src/sim/zmp.rs");
    let text = std::fs::read_to_string(&zmp).expect("zmp");
    let edited = format!("{text}\n// an edit that changes no behaviour\n");
    std::fs::write(&zmp, edited).expect("edit");
    // The registry's compiled crates are shared (hard links); the copy's own package and
    // the crates built from its vendor/ get their own names, so nothing shared is rewritten.
    let target = scratch.path().join("target");
    copy_tree(profile_dir, &target.join(&profile), true);
    let status = Command::new(env!("CARGO"))
        .current_dir(&copy)
        .env("CARGO_TARGET_DIR", &target)
        .args([
            "test",
            "--offline",
            "--locked",
            "--no-run",
            "--test",
            "probe",
        ])
        .status()
        .expect("cargo");
    assert!(status.success(), "the scratch copy did not build");
    let rebuilt = target.join(&profile).join("hwcpipe");

    let (before, after) = (kinds(&bin), kinds(&rebuilt));
    let before = before.as_array().expect("kinds");
    let after = after.as_array().expect("kinds");
    assert_eq!(before.len(), after.len());
    for (b, a) in before.iter().zip(after) {
        let name = b["kind"].as_str().expect("name");
        let changed = b["code"] != a["code"];
        assert_eq!(
            changed,
            reaches(b, "sim/zmp.rs"),
            "{name}: code {} -> {}",
            b["code"],
            a["code"]
        );
    }

    // End to end: a pipeline run by the old build is stale after the rebuild exactly where
    // a stage's kind reaches the edited file.
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "terrains"]);
    ws.write(
        "pipelines/p.toml",
        r#"
[stages.note]
kind = "command"
run = "echo hi > note.txt"

[stages.train]
kind = "train_policy"
role = "goal_tracking"
robot = "h1_lower"
terrain = "flat"
preset = "urg"
envs = 2
iterations = 1
ppo = { steps_per_env = 4, policy = { family = "gaussian", hidden = [8] }, critic_hidden = [8] }
"#,
    );
    ws.run_ok(&["pipelines/p.toml"]);
    let out = Command::new(&rebuilt)
        .current_dir(ws.root())
        .args(["status", "pipelines/p.toml"])
        .env_remove("HWCPIPE_STORE")
        .output()
        .expect("status");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = |stage: &str| {
        text.lines()
            .find(|l| l.split_whitespace().next() == Some(stage))
            .unwrap_or_default()
            .to_string()
    };
    assert!(line("note").contains("up-to-date"), "{text}");
    assert!(line("train").contains("stale"), "{text}");
    assert!(
        text.contains("the code of kind train_policy changed"),
        "{text}"
    );
}
