//! Retargeting the real CMU clips to our H1 and G1: quality targets on walking clips,
//! outputs Python can load, and identical output hashes for 1 and 2 threads.

mod common;

use std::path::PathBuf;

use common::Ws;

/// A workspace with this repository's robots and motion sets.
fn workspace(robot: &str, labels: &str) -> Ws {
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "motions"]);
    ws.write(
        "pipelines/rt.toml",
        &format!(
            "[stages.motions]\nkind = \"fetch_motions\"\nmanifest = \"cmu_locomotion\"\n\n\
             [stages.expert]\nkind = \"retarget\"\nrobot = \"{robot}\"\nmotions = \"@motions\"\nlabels = {labels}\n"
        ),
    );
    ws
}

fn run(ws: &Ws, threads: &str) -> common::Run {
    common::Run::from(
        ws.cmd(&["run", "pipelines/rt.toml", "--threads", threads])
            .env("HWCPIPE_MOCAP_MIRROR", common::cmu_data())
            .output()
            .expect("run"),
    )
}

fn output_dir(ws: &Ws) -> PathBuf {
    let show = ws.hw(&["show", "pipelines/rt.toml", "expert", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&show.stdout).expect("show json");
    PathBuf::from(v["path"].as_str().expect("path"))
}

fn metrics(ws: &Ws) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(output_dir(ws).join("metrics.json")).expect("metrics"),
    )
    .expect("json")
}

#[test]
fn h1_walking_clips_meet_the_skating_and_penetration_targets_and_threads_do_not_matter() {
    let one = workspace("h1", "[\"walk\"]");
    let r = run(&one, "1");
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    let two = workspace("h1", "[\"walk\"]");
    let r = run(&two, "2");
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        one.read("pipelines/rt.lock"),
        two.read("pipelines/rt.lock"),
        "same bytes for 1 and 2 threads"
    );

    let m = metrics(&one);
    assert_eq!(m["clips"], 15);
    for (clip, q) in m["per_clip"].as_object().expect("per clip") {
        let f = |k: &str| q[k].as_f64().unwrap_or(f64::NAN);
        assert!(
            f("stance_skating_mps") <= 0.10,
            "{clip}: skating {}",
            f("stance_skating_mps")
        );
        assert!(
            f("max_penetration_m") <= 0.01,
            "{clip}: penetration {}",
            f("max_penetration_m")
        );
        // H1's hips are 0.20 m off the midline, a scaled human's about 0.09 m: the
        // keypoint error is dominated by proportions (see the retarget notes). Guard it.
        assert!(
            f("mean_keypoint_error_m") <= 0.13,
            "{clip}: keypoints {}",
            f("mean_keypoint_error_m")
        );
        // Against the shape-fitted human (the robot's segment lengths along the human's
        // directions) the retargeting itself meets the 0.08 m target.
        assert!(
            f("mean_fitted_keypoint_error_m") <= 0.08,
            "{clip}: fitted keypoints {}",
            f("mean_fitted_keypoint_error_m")
        );
        assert!(
            f("frames_at_joint_limit") <= 0.05,
            "{clip}: limits {}",
            f("frames_at_joint_limit")
        );
    }

    // The arrays load as safetensors with the documented names and shapes.
    let dir = output_dir(&one);
    let bytes = std::fs::read(dir.join("clips.safetensors")).expect("safetensors");
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("valid safetensors");
    let dof = st.tensor("35_01.dof_pos").expect("35_01.dof_pos");
    let frames = dof.shape()[0];
    assert_eq!(dof.shape(), [frames, 19]);
    assert_eq!(
        st.tensor("35_01.keypoints_base").expect("kp").shape(),
        [frames, 12, 3]
    );
    assert_eq!(
        st.tensor("35_01.root_quat_xyzw").expect("quat").shape(),
        [frames, 4]
    );
    // 358 frames at 120 Hz resampled to H1's 100 Hz control rate.
    assert_eq!(frames, 298);
    let listing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("clips.json")).expect("clips.json"))
            .expect("json");
    assert_eq!(listing["rate_hz"], 100.0);
    assert_eq!(listing["dof_names"].as_array().map(Vec::len), Some(19));
    // The clip really walks forward at about the human's speed (1.29 m/s, scaled 0.92).
    let root = st.tensor("35_01.root_pos").expect("root");
    let xyz: Vec<f32> = root
        .data()
        .chunks(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let (first, last) = (&xyz[..3], &xyz[xyz.len() - 3..]);
    let dist = ((last[0] - first[0]).powi(2) + (last[1] - first[1]).powi(2)).sqrt();
    let speed = dist / ((frames - 1) as f32 / 100.0);
    assert!((0.9..1.5).contains(&speed), "root speed {speed} m/s");
    let height_mid = xyz[3 * (frames / 2) + 2];
    assert!(
        (0.9..1.1).contains(&height_mid),
        "pelvis height {height_mid}"
    );
}

#[test]
fn g1_walking_clips_meet_all_targets() {
    let ws = workspace("g1", "[\"walk\"]");
    let r = run(&ws, "2");
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    let m = metrics(&ws);
    let walk = &m["walk"];
    assert!(
        walk["mean_keypoint_error_m"].as_f64().unwrap_or(1.0) <= 0.08,
        "{walk}"
    );
    assert!(
        walk["stance_skating_mps"].as_f64().unwrap_or(1.0) <= 0.10,
        "{walk}"
    );
    assert!(
        walk["max_penetration_m"].as_f64().unwrap_or(1.0) <= 0.01,
        "{walk}"
    );
}

#[test]
fn a_bad_label_is_a_located_config_error() {
    let ws = workspace("h1", "[\"dance\"]");
    let r = run(&ws, "1");
    assert_eq!(r.code, 2);
    assert!(
        r.stderr
            .contains("pipelines/rt.toml:9:11: stages.expert.labels[0]: unknown label `dance`"),
        "{}",
        r.stderr
    );
}
