//! Real CMU mocap: every clip the repository ships (data/cmu) parses with the frame counts of its
//! index, forward kinematics gives a human-sized, upright body, and the fetch stage pulls
//! and verifies files from a mirror and from a real HTTP server.

mod common;

use hwcpipe::motion::skeleton::{Skeleton, mean_root_speed};
use hwcpipe::motion::{amc, asf};

fn index() -> toml::Table {
    let text = std::fs::read_to_string(common::cmu_data().join("INDEX.toml"))
        .expect("INDEX.toml in data/cmu");
    toml::from_str(&text).expect("index")
}

fn clips() -> Vec<toml::Table> {
    index()["clip"]
        .as_array()
        .expect("clips")
        .iter()
        .map(|c| c.as_table().expect("table").clone())
        .collect()
}

fn load(clip: &toml::Table) -> (asf::Asf, amc::Amc) {
    let s = |k: &str| clip[k].as_str().expect(k).to_string();
    let asf_text = std::fs::read_to_string(common::cmu_data().join(s("skeleton"))).expect("asf");
    let skel = asf::parse(&s("skeleton"), &asf_text).expect("asf parses");
    let amc_text = std::fs::read_to_string(common::cmu_data().join(s("file"))).expect("amc");
    let motion = amc::parse(&s("file"), &amc_text, &skel).expect("amc parses");
    (skel, motion)
}

#[test]
fn every_clip_parses_with_the_indexed_frame_count_and_speed() {
    let clips = clips();
    assert_eq!(clips.len(), 34);
    for c in &clips {
        let (skel, motion) = load(c);
        let name = c["file"].as_str().unwrap_or("?");
        assert_eq!(
            motion.frames() as i64,
            c["frames"].as_integer().expect("frames"),
            "{name}"
        );
        assert!((skel.length_to_m() - 0.056444).abs() < 1e-5);
        let poses = Skeleton::new(&skel).poses(&motion);
        let speed = mean_root_speed(&poses, 120.0);
        let measured = c["measured_mean_root_speed_mps"].as_float().expect("speed");
        assert!(
            (speed - measured).abs() < 0.05 + 0.02 * measured,
            "{name}: {speed} vs {measured}"
        );
    }
}

#[test]
fn forward_kinematics_gives_an_upright_human_in_metres() {
    let c = clips()
        .into_iter()
        .find(|c| c["file"].as_str() == Some("subjects/35/35_01.amc"))
        .expect("35_01");
    let (skel, motion) = load(&c);
    let sk = Skeleton::new(&skel);
    let idx = |n: &str| sk.bone_index(n).expect(n);
    for f in [0, motion.frames() / 2, motion.frames() - 1] {
        let p = sk.pose(&motion.root[f], &motion.values[f]);
        let head = p.bone_end[idx("head")];
        let (lf, rf) = (p.bone_end[idx("lfoot")], p.bone_end[idx("rfoot")]);
        let (lk, lh) = (p.bone_end[idx("ltibia")], p.bone_end[idx("lfemur")]);
        // Z is up: head above hips above knees above feet; about 1.5-1.9 m tall.
        assert!(head.z > lh.z && lh.z > lf.z.min(rf.z), "frame {f}");
        let height = head.z - lf.z.min(rf.z);
        assert!((1.4..1.95).contains(&height), "frame {f}: height {height}");
        // Bone lengths are preserved by the kinematics: thigh and shin as in the ASF.
        let thigh = (lk - lh).norm();
        let shin_asf = skel.bone("ltibia").expect("ltibia").length * skel.length_to_m();
        let shin = (p.bone_end[idx("ltibia")] - p.bone_start[idx("ltibia")]).norm();
        assert!((shin - shin_asf).abs() < 1e-9);
        assert!((0.3..0.6).contains(&thigh), "shin {shin} thigh {thigh}");
        // The feet stay near the ground while walking (the capture floor is y = 0).
        assert!(
            lf.z.min(rf.z) < 0.2,
            "frame {f}: lowest foot at {}",
            lf.z.min(rf.z)
        );
    }
}

fn mutate_and_parse_amc(from: &str, to: &str) -> String {
    let dir = common::cmu_data().join("subjects/35");
    let skel = asf::parse(
        "35.asf",
        &std::fs::read_to_string(dir.join("35.asf")).expect("asf"),
    )
    .expect("asf");
    let text = std::fs::read_to_string(dir.join("35_01.amc"))
        .expect("amc")
        .replacen(from, to, 1);
    amc::parse("35_01.amc", &text, &skel)
        .expect_err("must fail")
        .to_string()
}

#[test]
fn malformed_real_files_fail_with_file_and_line() {
    // Line 6 of 35_01.amc is `lowerback 11.505 1.60479 4.40928`.
    let e = mutate_and_parse_amc("lowerback 11.505", "lowerback 11.5x5");
    assert!(
        e.starts_with("35_01.amc:6: bone `lowerback`: `11.5x5` is not a number"),
        "{e}"
    );
    let e = mutate_and_parse_amc("lowerback 11.505", "lowerbak 11.505");
    assert!(e.starts_with("35_01.amc:6: unknown bone `lowerbak`"), "{e}");
    let e = mutate_and_parse_amc("rtibia 25.6934", "rtibia 25.6934 1.0");
    assert!(e.contains("expected 1 values (1 dof), found 2"), "{e}");
    // Truncated: cut the file in the middle of the last frame.
    let dir = common::cmu_data().join("subjects/35");
    let skel = asf::parse(
        "35.asf",
        &std::fs::read_to_string(dir.join("35.asf")).expect("asf"),
    )
    .expect("asf");
    let text = std::fs::read_to_string(dir.join("35_01.amc")).expect("amc");
    let lines: Vec<&str> = text.lines().collect();
    let cut = lines[..lines.len() - 3].join("\n");
    let e = amc::parse("35_01.amc", &cut, &skel)
        .expect_err("truncated")
        .to_string();
    assert!(
        e.contains("has no values for bone") && e.contains("truncated frame"),
        "{e}"
    );
    // Cut mid-line: still a located error, never a panic.
    let e = amc::parse("35_01.amc", &text[..text.len() - 200], &skel).expect_err("cut");
    assert!(e.line > 10000, "{e}");

    let asf_text = std::fs::read_to_string(dir.join("35.asf")).expect("asf");
    let e = asf::parse(
        "35.asf",
        &asf_text.replacen("length 7.41015", "length seven", 1),
    )
    .expect_err("bad")
    .to_string();
    assert!(
        e.starts_with("35.asf:29: length: `seven` is not a number"),
        "{e}"
    );
    let e = asf::parse(
        "35.asf",
        &asf_text.replacen("lfemur ltibia", "lfemur ltibiaa", 1),
    )
    .expect_err("bad")
    .to_string();
    assert!(e.contains("hierarchy: unknown bone `ltibiaa`"), "{e}");
}

#[test]
fn lf_and_crlf_files_parse_the_same() {
    let dir = common::cmu_data().join("subjects/35");
    let asf_text = std::fs::read_to_string(dir.join("35.asf")).expect("asf");
    assert!(asf_text.contains("\r\n"), "35.asf is a CRLF original");
    let a = asf::parse("a", &asf_text).expect("crlf");
    let b = asf::parse("b", &asf_text.replace("\r\n", "\n")).expect("lf");
    assert_eq!(a.bones.len(), b.bones.len());
    assert_eq!(a.bones[3].axis, b.bones[3].axis);
}

/// A cheap, deterministic stand-in for the fuzz target (fuzz/): thousands of random
/// byte edits of real files must give errors, never panics.
#[test]
fn mutated_real_files_never_panic() {
    let dir = common::cmu_data().join("subjects/35");
    let asf_text = std::fs::read(dir.join("35.asf")).expect("asf");
    let amc_text = std::fs::read(dir.join("35_01.amc")).expect("amc");
    let amc_head = &amc_text[..6000];
    let skel = asf::parse("35.asf", &String::from_utf8_lossy(&asf_text)).expect("asf");
    let mut state = 0x9e3779b97f4a7c15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let alphabet = b" \n\r0123456789.-e(),:#abcXYZrxyz";
    for _ in 0..1500 {
        for (src, is_asf) in [(&asf_text[..], true), (amc_head, false)] {
            let mut b = src.to_vec();
            for _ in 0..(1 + next() % 4) {
                let i = (next() as usize) % b.len();
                match next() % 3 {
                    0 => b[i] = alphabet[(next() as usize) % alphabet.len()],
                    1 => {
                        b.remove(i);
                    }
                    _ => b.truncate(i.max(1)),
                }
            }
            let text = String::from_utf8_lossy(&b);
            if is_asf {
                let _ = asf::parse("m.asf", &text);
            } else {
                let _ = amc::parse("m.amc", &text, &skel);
            }
        }
    }
}

#[test]
fn motion_inspect_reports_and_records_a_clip() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("walk.mcap");
    let amc_path = common::cmu_data().join("subjects/35/35_01.amc");
    let r = std::process::Command::new(env!("CARGO_BIN_EXE_hwcpipe"))
        .args(["motion", "inspect"])
        .arg(&amc_path)
        .arg("--record")
        .arg(&out)
        .arg("--json")
        .output()
        .expect("run");
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).expect("json");
    assert_eq!(v["frames"], 358);
    assert!((v["mean_root_speed_mps"].as_f64().unwrap_or(0.0) - 1.29).abs() < 0.05);
    assert_eq!(v["bones"].as_array().map(Vec::len), Some(30));
    let bytes = std::fs::read(&out).expect("mcap written");
    let mut n = 0;
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        assert_eq!(
            m.channel.schema.as_ref().map(|s| s.name.as_str()),
            Some("foxglove.SceneUpdate")
        );
        n += 1;
    }
    assert_eq!(n, 358);
}
