//! `hwcpipe robot export --mjcf`: the same robot for MuJoCo (bodies, inertials, colliders,
//! joints and limits, PD actuators, a stand keyframe), checked against the loaded model
//! and, where the Python `mujoco` package is installed, loaded and stepped in MuJoCo
//! (`HWCPIPE_REQUIRE_MUJOCO=1` makes that part mandatory).

mod common;

use std::path::Path;
use std::process::Command;

use hwcpipe::robot::spec;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Every value of attribute `attr` on elements named `tag`.
fn attrs<'a>(xml: &'a str, tag: &str, attr: &str) -> Vec<&'a str> {
    let open = format!("<{tag} ");
    let key = format!(" {attr}=\"");
    xml.lines()
        .filter_map(|l| {
            // The space before the first attribute stays, so every attribute reads " a=".
            let rest = l.trim_start().strip_prefix(&open[..open.len() - 1])?;
            let start = rest.find(&key)? + key.len();
            let end = rest[start..].find('"')?;
            Some(&rest[start..start + end])
        })
        .collect()
}

#[test]
fn the_exported_mjcf_has_the_models_joints_limits_gains_and_mass() {
    let ws = common::Ws::new();
    for name in ["h1", "g1"] {
        let out = ws.path(&format!("{name}.xml"));
        let r = ws.hw(&[
            "--root",
            root().to_str().expect("utf8"),
            "robot",
            "export",
            name,
            "--mjcf",
            out.to_str().expect("utf8"),
        ]);
        assert_eq!(r.code, 0, "{}", r.stderr);
        let xml = std::fs::read_to_string(&out).expect("mjcf written");
        let robot = spec::load(root(), name).expect("robot");
        let m = &robot.model;
        let ctl = robot.control.as_ref().expect("control");
        assert_eq!(xml.matches("<freejoint").count(), 1);
        // One hinge per dof, with the URDF's limits.
        let names = attrs(&xml, "joint", "name");
        let ranges = attrs(&xml, "joint", "range");
        assert_eq!(names.len(), m.dof_count(), "{name}");
        assert_eq!(
            ranges.len(),
            m.dof_count(),
            "{name}: every H1/G1 joint is limited"
        );
        for (jn, range) in names.iter().zip(&ranges) {
            let j = &m.joints[m.joint(jn).expect("joint in the model")];
            let v: Vec<f64> = range.split(' ').map(|s| s.parse().expect("num")).collect();
            assert_eq!(v, [j.lower, j.upper], "{name}/{jn}");
        }
        // Actuators in dof order with the walking gains and torque limits.
        let act = attrs(&xml, "position", "joint");
        let kp = attrs(&xml, "position", "kp");
        let force = attrs(&xml, "position", "forcerange");
        assert_eq!(act, m.dof_names(), "{name}");
        for d in 0..m.dof_count() {
            assert_eq!(kp[d].parse::<f64>().expect("kp"), ctl.pd.stiffness[d]);
            let tau = ctl.pd.torque_limit[d];
            assert_eq!(force[d], format!("{} {tau}", -tau));
        }
        let mass: f64 = attrs(&xml, "inertial", "mass")
            .iter()
            .map(|v| v.parse::<f64>().expect("mass"))
            .sum();
        assert!((mass - m.total_mass()).abs() < 1e-9, "{name}: {mass}");
        mujoco_check(&out, m.dof_count(), m.total_mass());
    }
}

/// Loads the file in MuJoCo, checks its sizes and mass, and steps it from the keyframe.
fn mujoco_check(file: &Path, dofs: usize, mass: f64) {
    let script = r#"
import sys
import numpy as np
import mujoco
m = mujoco.MjModel.from_xml_path(sys.argv[1])
d = mujoco.MjData(m)
mujoco.mj_resetDataKeyframe(m, d, 0)
for _ in range(200):
    mujoco.mj_step(m, d)
print(m.nq, m.nv, m.nu, float(sum(m.body_mass)), bool(np.isfinite(d.qpos).all()))
"#;
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(file)
        .output();
    let required = std::env::var("HWCPIPE_REQUIRE_MUJOCO").is_ok_and(|v| v == "1");
    let out = match out {
        Ok(o) if o.status.success() => o,
        Ok(o) if !required && String::from_utf8_lossy(&o.stderr).contains("No module named") => {
            eprintln!("skipped the MuJoCo load: the Python mujoco package is not installed");
            return;
        }
        Ok(o) => panic!(
            "MuJoCo could not load {}:\n{}",
            file.display(),
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) if !required => {
            eprintln!("skipped the MuJoCo load: no python3 ({e})");
            return;
        }
        Err(e) => panic!("python3: {e}"),
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<&str> = text.split_whitespace().collect();
    assert_eq!(v[0], (7 + dofs).to_string(), "nq: {text}");
    assert_eq!(v[1], (6 + dofs).to_string(), "nv: {text}");
    assert_eq!(v[2], dofs.to_string(), "nu: {text}");
    let m: f64 = v[3].parse().expect("mass");
    assert!((m - mass).abs() < 1e-6 * mass, "mass {m} against {mass}");
    assert_eq!(v[4], "True", "non-finite state after 1 s: {text}");
}
