//! The trained controllers committed under models/: every file is the one its lock vouches
//! for (same blake3 hash as the lock's entry for the stage), every acting file of that
//! stage is there and nothing else, the README's picture is the lock's filmstrip, and
//! the committed HWC-LoCo controller walks when a user rolls it out.

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use common::{Ws, repo};
use hwcpipe::commands::{PROVENANCE, Provenance, is_training_record};
use hwcpipe::pipeline::hash::hash_file;

/// Every folder under models/ with a provenance file.
fn exported(dir: &Path, out: &mut Vec<PathBuf>) {
    if dir.join(PROVENANCE).is_file() {
        out.push(dir.to_path_buf());
        return;
    }
    for e in std::fs::read_dir(dir).expect("models/").flatten() {
        if e.path().is_dir() {
            exported(&e.path(), out);
        }
    }
}

/// The files under `dir`, relative to it, with `/` separators.
fn files(dir: &Path, base: &Path, out: &mut BTreeSet<String>) {
    for e in std::fs::read_dir(dir).expect("dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            files(&p, base, out);
        } else {
            let rel = p.strip_prefix(base).expect("under base");
            out.insert(rel.to_string_lossy().replace('\\', "/"));
        }
    }
}

fn lock(rel: &str) -> toml::Value {
    let text = std::fs::read_to_string(repo().join(rel)).expect("lock");
    toml::from_str(&text).expect("lock TOML")
}

#[test]
fn committed_controllers_are_the_ones_their_locks_vouch_for() {
    let mut dirs = Vec::new();
    exported(&repo().join("models"), &mut dirs);
    assert!(
        dirs.len() >= 2,
        "models/ has {} exported controllers",
        dirs.len()
    );
    for dir in dirs {
        let text = std::fs::read_to_string(dir.join(PROVENANCE)).expect("provenance");
        let p: Provenance = toml::from_str(&text).expect("provenance TOML");
        let stage = &lock(&p.lock)["stages"][p.stage.as_str()];
        assert_eq!(
            stage["output"].as_str(),
            Some(p.output.as_str()),
            "{}: the lock's {} output",
            dir.display(),
            p.stage
        );
        let table = stage["files"].as_table().expect("files");
        let want: BTreeSet<String> = table
            .keys()
            .filter(|f| !is_training_record(f))
            .cloned()
            .collect();
        let mut have = BTreeSet::new();
        files(&dir, &dir, &mut have);
        have.remove(PROVENANCE);
        assert_eq!(have, want, "{}: files against the lock", dir.display());
        for f in &want {
            let h = hash_file(&dir.join(f)).expect("hash");
            assert_eq!(
                Some(h.hash.as_str()),
                table[f]["hash"].as_str(),
                "{}/{f} is not the file the lock vouches for",
                dir.display()
            );
        }
    }
}

#[test]
fn the_readme_picture_is_the_quickstart_reports_filmstrip() {
    let l = lock("pipelines/quickstart.lock");
    let want = l["stages"]["report"]["files"]["filmstrip.svg"]["hash"]
        .as_str()
        .expect("the quickstart lock has the report's filmstrip.svg");
    let picture = repo().join("docs/img/quickstart_walk.svg");
    let have = hash_file(&picture).expect("docs/img/quickstart_walk.svg");
    assert_eq!(
        have.hash, want,
        "regenerate the picture from the report stage"
    );
    let readme = std::fs::read_to_string(repo().join("README.md")).expect("README");
    assert!(readme.contains("docs/img/quickstart_walk.svg"));
}

/// Rolls a committed controller out for 12 s on 16 robots and asserts that at most 2
/// fell and that they walked at 0.35 m/s or more (the stand controller: 0.03).
fn assert_walks(robot: &str, controller: &str) {
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "terrains", "models"]);
    let r = ws.hw(&[
        "rollout",
        "--robot",
        robot,
        "--controller",
        controller,
        "--seconds",
        "12",
        "--envs",
        "16",
        "--json",
    ]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(&r.stdout).expect("json");
    let fell = v["fell_fraction"].as_f64().expect("fell_fraction");
    let speed = v["mean_speed_mps"].as_f64().expect("mean_speed_mps");
    assert!(
        fell <= 0.125 && speed >= 0.35,
        "{controller} on {robot}: {fell} of the robots fell, mean speed {speed} m/s"
    );
}

#[test]
fn the_committed_hwcloco_controller_walks() {
    // Measured when committed: none of 16 fell, 0.47 m/s.
    assert_walks("h1_lower", "models/quickstart/hwcloco");
}

#[test]
fn the_committed_g1_controller_walks() {
    // Measured when committed: none of 16 fell, 0.54 m/s (the stand controller: 0.01).
    assert_walks("g1_lower", "models/g1_quickstart/hwcloco");
}
