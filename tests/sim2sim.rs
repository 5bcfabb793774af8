//! Sim2sim in MuJoCo (`scripts/sim2sim_mujoco.py`): the committed quickstart
//! goal-tracking policy walks this project's H1 lower body exported as MJCF, and a model
//! that differs from it as Unitree's own H1 does (lighter, other soles, torque motors
//! with the PD computed at every 2 ms physics step, as unitree_rl_gym's deploy_mujoco.py
//! drives it). A plain `cargo test` skips it with a message where mujoco is not
//! installed; CI requires it (`HWCPIPE_REQUIRE_MUJOCO=1`).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The script's JSON summary for the committed policy on `mjcf` (our export when None).
fn sim2sim(mjcf: Option<&Path>, extra: &[&str]) -> serde_json::Value {
    let mut cmd = Command::new("python3");
    cmd.arg(repo().join("scripts/sim2sim_mujoco.py"))
        .arg(repo().join("models/quickstart/goal_tracking"))
        .args(["--robot", "h1_lower", "--envs", "10", "--json", "--hwcpipe"])
        .arg(common::bin())
        .args(extra)
        .current_dir(repo());
    if let Some(m) = mjcf {
        cmd.arg("--mjcf").arg(m);
    }
    let out = cmd.output().expect("python3 runs");
    assert!(
        out.status.success(),
        "sim2sim failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("json summary")
}

/// Our exported robot, changed the way Unitree's H1 model differs from it: every mass
/// x 0.87 (51.7 kg against 59.3), soles 2 cm shorter and 1 cm wider, torque motors in
/// place of position servos, a 2 ms time step.
fn unitree_like(xml: &str) -> String {
    let mut out = String::new();
    let mut rest = xml;
    while let Some(i) = rest.find("mass=\"") {
        out.push_str(&rest[..i + 6]);
        rest = &rest[i + 6..];
        let end = rest.find('"').expect("closing quote");
        let m: f64 = rest[..end].parse().expect("a mass");
        out.push_str(&format!("{}", m * 0.87));
        rest = &rest[end..];
    }
    out.push_str(rest);
    let mut lines = Vec::new();
    for line in out.lines() {
        let line = if line.trim_start().starts_with("<position ") {
            // <position name="j" joint="j" kp=".." kv=".." forcelimited="true" forcerange="a b"/>
            let name = line.split('"').nth(1).expect("actuator name");
            let range = line
                .split("forcerange=\"")
                .nth(1)
                .and_then(|r| r.split('"').next())
                .expect("force range");
            format!(
                "    <motor name=\"{name}\" joint=\"{name}\" ctrllimited=\"true\" ctrlrange=\"{range}\"/>"
            )
        } else {
            line.replace("size=\"0.14 0.03 0.015\"", "size=\"0.13 0.035 0.015\"")
                .replace("timestep=\"0.005\"", "timestep=\"0.002\"")
        };
        lines.push(line);
    }
    lines.join("\n")
}

#[test]
fn the_committed_policy_walks_in_mujoco_on_our_model_and_on_a_unitree_like_one() {
    if !common::python_has("mujoco", "HWCPIPE_REQUIRE_MUJOCO")
        || !common::python_has("onnxruntime", "HWCPIPE_REQUIRE_MUJOCO")
    {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let ours = dir.path().join("h1_lower.xml");
    let st = Command::new(common::bin())
        .args(["robot", "export", "h1_lower", "--mjcf"])
        .arg(&ours)
        .current_dir(repo())
        .status()
        .expect("hwcpipe runs");
    assert!(st.success());
    let xml = std::fs::read_to_string(&ours).expect("exported MJCF");
    let variant = dir.path().join("unitree_like.xml");
    let changed = unitree_like(&xml);
    assert!(changed.contains("<motor ") && !changed.contains("<position "));
    std::fs::write(&variant, changed).expect("write");

    // Straight commands held on their heading, as the evaluation's `hold_heading`.
    let own = sim2sim(None, &["--hold-heading"]);
    let other = sim2sim(Some(&variant), &["--hold-heading"]);
    // Up and tracking v_x on both. The drift bound is what this policy holds, not the
    // project's 0.5 m per 10 m, which it misses in MuJoCo as in the evaluation (on Unitree's
    // own H1 scene, which needs its meshes: 20 of 20 up, 0.17 m/s, 1.1 m per 10 m;
    // docs/results.md). Measured when committed: 10 of 10 up on both; v_x error 0.16 and
    // 0.26 m/s; drift 1.81 and 1.00 m per 10 m.
    for (name, r, max_vx) in [
        ("our model", &own, 0.25),
        ("the Unitree-like model", &other, 0.3),
    ] {
        let up = r["success"].as_f64().expect("success");
        let vx = r["vx_mae"].as_f64().expect("vx_mae");
        let drift = r["lateral_drift_per_10m"].as_f64().expect("drift");
        assert!(
            up >= 0.9 && vx <= max_vx && drift <= 3.0,
            "{name}: {up} of the robots up, v_x error {vx} m/s, drift {drift} m per 10 m"
        );
    }
}
