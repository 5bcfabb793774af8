//! Robot descriptions: our own H1 models and the real Unitree URDFs load with the DoF
//! counts and total masses published for them; kinematics and robot.toml checks.

mod common;

use std::path::{Path, PathBuf};

use hwcpipe::robot::model::KinematicModel;
use hwcpipe::robot::spec;
use nalgebra::Isometry3;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn real_unitree_urdfs_load_with_published_dof_and_mass() {
    // (file, movable joints, total mass in kg) as listed in data/unitree/README.md.
    let cases = [
        ("h1/unitree_ros/urdf/h1.urdf", 19, 59.338),
        ("h1/unitree_rl_gym/urdf/h1.urdf", 10, 51.650),
        ("g1/unitree_ros/g1_29dof_rev_1_0.urdf", 29, 33.341),
        ("g1/unitree_ros/g1_23dof_rev_1_0.urdf", 23, 32.107),
        ("g1/unitree_rl_gym/g1_12dof.urdf", 12, 32.107),
        ("g1/unitree_rl_gym/g1_23dof.urdf", 23, 34.134),
        ("g1/unitree_rl_gym/g1_29dof.urdf", 29, 35.115),
    ];
    for (file, dof, mass) in cases {
        let m = KinematicModel::from_urdf_file(&common::unitree_data(file))
            .unwrap_or_else(|e| panic!("{file}: {e:#}"));
        assert_eq!(m.dof_count(), dof, "{file}");
        assert!(
            (m.total_mass() - mass).abs() < 1.5e-3,
            "{file}: {} kg",
            m.total_mass()
        );
    }
}

/// Our model and Unitree's: same joints, same kinematics and CoM in a bent pose.
fn same_kinematics(ours: &KinematicModel, theirs: &KinematicModel, mass: f64) {
    assert_eq!(ours.dof_names(), theirs.dof_names());
    assert!(
        (ours.total_mass() - mass).abs() < 1e-3,
        "{}",
        ours.total_mass()
    );
    let q: Vec<f64> = (0..ours.dof_count())
        .map(|i| 0.1 * ((i % 5) as f64 - 2.0))
        .collect();
    let a = ours.forward(&q, &Isometry3::identity());
    let b = theirs.forward(&q, &Isometry3::identity());
    let mut shared = 0;
    for (i, l) in ours.links.iter().enumerate() {
        if let Some(j) = theirs.link(&l.name) {
            let d = (a[i].translation.vector - b[j].translation.vector).norm();
            let r = a[i].rotation.angle_to(&b[j].rotation);
            assert!(d < 1e-6 && r < 1e-6, "{}: {d} m, {r} rad apart", l.name);
            shared += 1;
        }
    }
    assert!(shared >= ours.dof_count());
    let (ca, cb) = (ours.com(&a), theirs.com(&b));
    assert!((ca - cb).norm() < 1e-4, "CoM {ca} vs {cb}");
    // Only primitives: the simulator never needs a mesh.
    for l in &ours.links {
        for c in &l.collisions {
            assert!(
                !matches!(c.shape, hwcpipe::robot::model::Shape::Mesh { .. }),
                "{}",
                l.name
            );
        }
    }
}

#[test]
fn our_g1_matches_the_published_figures() {
    let ours = spec::load(&root(), "g1").expect("robots/g1");
    let theirs = KinematicModel::from_urdf_file(&common::unitree_data(
        "g1/unitree_ros/g1_23dof_rev_1_0.urdf",
    ))
    .expect("unitree g1");
    same_kinematics(&ours.model, &theirs, 32.107);
    let ctl = ours.control.expect("control");
    assert_eq!((ctl.keypoints.len(), ctl.feet.len()), (12, 2));
    let lower = spec::load(&root(), "g1_lower").expect("robots/g1_lower");
    assert_eq!(lower.model.dof_count(), 12);
    let gym =
        KinematicModel::from_urdf_file(&common::unitree_data("g1/unitree_rl_gym/g1_12dof.urdf"))
            .expect("g1_12dof");
    assert_eq!(lower.model.dof_names(), gym.dof_names());
}

#[test]
fn our_h1_matches_the_published_figures() {
    let ours = spec::load(&root(), "h1").expect("robots/h1");
    let theirs =
        KinematicModel::from_urdf_file(&common::unitree_data("h1/unitree_ros/urdf/h1.urdf"))
            .expect("unitree h1");
    same_kinematics(&ours.model, &theirs, 59.338);
    let ctl = ours.control.expect("control settings");
    assert_eq!(ctl.keypoints.len(), 12);
    assert_eq!(ctl.feet.len(), 2);
    let knee = ours
        .model
        .dof_names()
        .iter()
        .position(|n| *n == "left_knee_joint")
        .expect("knee");
    assert_eq!(
        (
            ctl.pd.stiffness[knee],
            ctl.pd.damping[knee],
            ctl.pd.torque_limit[knee]
        ),
        (300.0, 6.0, 255.0)
    );
    assert_eq!(ctl.default_q[knee], 0.3);
    assert_eq!(ctl.control_hz, 100.0);
}

#[test]
fn h1_lower_locks_the_upper_body() {
    let r = spec::load(&root(), "h1_lower").expect("robots/h1_lower");
    assert_eq!(r.model.dof_count(), 10);
    assert!(
        r.model
            .dof_names()
            .iter()
            .all(|n| n.contains("hip") || n.contains("knee") || n.contains("ankle"))
    );
    assert!((r.model.total_mass() - 59.338).abs() < 1e-6);
}

#[test]
fn robot_show_prints_text_and_json() {
    let ws = common::Ws::new();
    let out = std::process::Command::new(common::bin())
        .current_dir(root())
        .args(["robot", "show", "h1", "--json"])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["dof"], 19);
    assert_eq!(v["joints"][3]["stiffness"], 300.0);
    assert_eq!(v["control"]["keypoints"].as_array().map(Vec::len), Some(12));
    let standing = v["standing_height_m"].as_f64().expect("height");
    let nominal = v["control"]["nominal_base_height"]
        .as_f64()
        .expect("nominal");
    assert!((standing - nominal).abs() < 0.01, "{standing} vs {nominal}");
    // A bare URDF and an unknown name.
    let r = ws.hw(&[
        "robot",
        "show",
        common::unitree_data("g1/unitree_ros/g1_23dof_rev_1_0.urdf")
            .to_str()
            .expect("utf8"),
    ]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains("dof       23"), "{}", r.stdout);
    let r = ws.hw(&["robot", "show", "h7"]);
    assert_ne!(r.code, 0);
    assert!(r.stderr.contains("robot `h7` not found"), "{}", r.stderr);
}

fn write_robot(dir: &Path, toml: &str) {
    std::fs::create_dir_all(dir.join("robots/x")).expect("mkdir");
    std::fs::copy(
        root().join("robots/h1/h1.urdf"),
        dir.join("robots/x/h1.urdf"),
    )
    .expect("copy");
    std::fs::write(dir.join("robots/x/robot.toml"), toml).expect("write");
}

#[test]
fn bad_robot_toml_names_line_and_key() {
    let base = std::fs::read_to_string(root().join("robots/h1/robot.toml")).expect("toml");
    let ws = common::Ws::new();
    let cases = [
        (
            base.replace("left_knee_joint = 0.3", "left_kne_joint = 0.3"),
            "default_angles.left_kne_joint",
            "not a movable joint",
        ),
        (
            base.replace("match = \"elbow\"", "match = \"elbw\""),
            "pd",
            "no [[pd]] rule matches joint `left_elbow_joint`",
        ),
        (
            base.replace("control_hz = 100", "control_hz = \"fast\""),
            "robot.control_hz",
            "invalid type",
        ),
        (
            base.replace(
                "link = \"right_elbow_link\"\noffset",
                "link = \"right_elbo_link\"\noffset",
            ),
            "keypoints[11].link",
            "not a link",
        ),
        (
            base.replace("physics_hz = 200", "physics_hz = 250"),
            "robot.physics_hz",
            "whole multiple",
        ),
        (
            base.replacen("stiffness = 200.0", "stiffness = nan", 1),
            "pd[0].stiffness",
            "NaN is not a finite number",
        ),
        (
            base.replacen("stiffness = 200.0", "stiffness = -5.0", 1),
            "pd[0].stiffness",
            "must be a number >= 0",
        ),
    ];
    for (text, key, msg) in cases {
        write_robot(ws.root(), &text);
        let r = ws.hw(&["robot", "show", "x"]);
        assert_eq!(r.code, 2, "{key}: {}", r.stderr);
        assert!(
            r.stderr.contains(&format!(": {key}: ")) && r.stderr.contains(msg),
            "{key}:\n{}",
            r.stderr
        );
        assert!(r.stderr.contains("robot.toml:"), "{}", r.stderr);
    }
}

/// URDF joints that cannot be simulated are refused by `robot show` (and so before any
/// rollout or stage), naming the file and the joint: swapped limits used to pass here and
/// panic later inside the physics.
#[test]
fn bad_urdf_joints_are_refused_naming_file_and_joint() {
    let toml = std::fs::read_to_string(root().join("robots/h1/robot.toml")).expect("toml");
    let urdf = std::fs::read_to_string(root().join("robots/h1/h1.urdf")).expect("urdf");
    let knee = r#"<limit lower="-0.26" upper="2.05" effort="300" velocity="14"/>"#;
    assert!(urdf.contains(knee));
    let knee_joint = r#"<joint name="left_knee_joint" type="revolute">"#;
    let cases = [
        (
            urdf.replacen(
                knee,
                r#"<limit lower="2.05" upper="-0.26" effort="300" velocity="14"/>"#,
                1,
            ),
            "joint `left_knee_joint`: limit lower 2.05 and upper -0.26",
        ),
        (
            urdf.replacen(
                knee,
                r#"<limit lower="-0.26" upper="2.05" effort="-300" velocity="14"/>"#,
                1,
            ),
            "joint `left_knee_joint`: limit effort -300 must be a number >= 0",
        ),
        (
            urdf.replacen(
                r#"<joint name="right_knee_joint" type="revolute">"#,
                knee_joint,
                1,
            ),
            "joint `left_knee_joint` is defined twice",
        ),
    ];
    let ws = common::Ws::new();
    for (text, msg) in cases {
        write_robot(ws.root(), &toml);
        std::fs::write(ws.path("robots/x/h1.urdf"), text).expect("write");
        let r = ws.hw(&["robot", "show", "x"]);
        assert_eq!(r.code, 2, "{msg}: {}", r.stderr);
        assert!(r.stderr.contains(msg), "{msg}:\n{}", r.stderr);
        assert!(r.stderr.contains("h1.urdf"), "{}", r.stderr);
        assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    }
}

#[test]
fn a_robot_reusing_another_urdf_hashes_that_urdf_too() {
    // robots/h1_lower uses ../h1/h1.urdf: a robot input's key must cover that file, which
    // lies outside the robot's own directory; h1's URDF is already inside robots/h1.
    let companions = hwcpipe::robot::spec::urdf_companions(&root().join("robots/h1_lower"));
    let names: Vec<String> = companions
        .iter()
        .filter_map(|c| c.file_name().map(|s| s.to_string_lossy().into_owned()))
        .collect();
    assert_eq!(names, ["h1.urdf"]);
    assert!(hwcpipe::robot::spec::urdf_companions(&root().join("robots/h1")).is_empty());
}
