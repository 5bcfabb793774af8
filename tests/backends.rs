//! The two physics backends side by side: from the same state under the same drive and
//! loads, the tree backend and rapier must tell the same story.

use std::path::PathBuf;

use hwcpipe::robot::spec::{self, Robot};
use hwcpipe::sim::terrain::Terrain;
use hwcpipe::sim::world::{Drive, Dynamics, Physics, RobotWorld, SimOptions};
use nalgebra::{Isometry3, Vector3};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Base height and pitch at every control step of 2 s, standing up (stand gains) or
/// limp, with `push` (N, world) on the base from 0.5 s to 0.6 s.
fn trajectory(
    robot: &Robot,
    physics: Physics,
    drive: Drive,
    push: Vector3<f64>,
) -> Vec<(f64, f64)> {
    let ctl = robot.control.as_ref().expect("control");
    let q = &ctl.default_q;
    let base = Isometry3::translation(0.0, 0.0, robot.standing_height(q) + 0.002);
    let opts = SimOptions {
        physics: Some(physics),
        ..SimOptions::default()
    };
    let mut w = RobotWorld::new(
        robot,
        &base,
        q,
        &opts,
        &Terrain::flat(),
        &Dynamics::default(),
    )
    .expect("world");
    let gains = ctl.stand_gains.clone().unwrap_or_else(|| ctl.pd.clone());
    w.set_drive(drive);
    w.set_pd(q, &gains.stiffness, &gains.damping, &gains.torque_limit);
    let hz = ctl.control_hz;
    (0..(2.0 * hz) as usize)
        .map(|k| {
            let t = k as f64 / hz;
            let f = if (0.5..0.6).contains(&t) {
                push
            } else {
                Vector3::zeros()
            };
            w.set_wrenches(&[(f, Vector3::zeros())]);
            w.step();
            let pose = w.base_pose();
            (pose.translation.z, pose.rotation.euler_angles().1)
        })
        .collect()
}

fn worst_gap(a: &[(f64, f64)], b: &[(f64, f64)]) -> (f64, f64) {
    a.iter().zip(b).fold((0.0f64, 0.0f64), |(h, p), (x, y)| {
        (h.max((x.0 - y.0).abs()), p.max((x.1 - y.1).abs()))
    })
}

#[test]
fn tree_and_rapier_agree_on_standing_collapsing_and_a_200_n_push() {
    // (case, drive, push, height tolerance m, pitch tolerance rad)
    let cases = [
        ("stand", Drive::Pd, Vector3::zeros(), 0.01, 0.02),
        (
            "stand + 200 N forward push",
            Drive::Pd,
            Vector3::new(200.0, 0.0, 0.0),
            0.03,
            0.05,
        ),
        (
            "stand + 200 N side push",
            Drive::Pd,
            Vector3::new(0.0, 200.0, 0.0),
            0.03,
            0.05,
        ),
        ("zero (limp)", Drive::Limp, Vector3::zeros(), 0.10, 0.35),
    ];
    let mut failures = Vec::new();
    for name in ["h1", "g1"] {
        let robot = spec::load(&root(), name).expect("robot");
        for (case, drive, push, th, tp) in cases {
            let tree = trajectory(&robot, Physics::Tree, drive, push);
            let rapier = trajectory(&robot, Physics::Rapier, drive, push);
            let (dh, dp) = worst_gap(&tree, &rapier);
            eprintln!(
                "{name} {case}: worst gap height {dh:.4} m, pitch {dp:.4} rad; final tree {:?} rapier {:?}",
                tree.last(),
                rapier.last()
            );
            if dh >= th || dp >= tp {
                failures.push(format!(
                    "{name} {case}: heights differ by {dh:.4} m (tolerance {th}), pitches by {dp:.4} rad (tolerance {tp})"
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
