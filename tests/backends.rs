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

/// The largest height and pitch differences over the first `steps` control steps.
fn worst_gap(a: &[(f64, f64)], b: &[(f64, f64)], steps: usize) -> (f64, f64) {
    a.iter()
        .zip(b)
        .take(steps)
        .fold((0.0f64, 0.0f64), |(h, p), (x, y)| {
            (h.max((x.0 - y.0).abs()), p.max((x.1 - y.1).abs()))
        })
}

/// A case: robot, drive, push, the control steps compared, height and pitch tolerances.
type Case = (
    &'static str,
    &'static str,
    Drive,
    Vector3<f64>,
    usize,
    f64,
    f64,
);

#[test]
fn tree_and_rapier_agree_on_standing_pushes_and_collapsing() {
    let none = Vector3::zeros();
    let cases: [Case; 6] = [
        // Standing: the whole 2 s.
        ("h1", "stand", Drive::Pd, none, 200, 0.01, 0.05),
        ("g1", "stand", Drive::Pd, none, 200, 0.01, 0.05),
        // HWC-LoCo's 200 N on H1's base for 0.1 s: both recover; rapier's PD (inside its
        // f32 solver, four passes) sways back later and further, hence the pitch band.
        (
            "h1",
            "200 N forward push",
            Drive::Pd,
            Vector3::new(200.0, 0.0, 0.0),
            200,
            0.015,
            0.15,
        ),
        (
            "h1",
            "200 N side push",
            Drive::Pd,
            Vector3::new(0.0, 200.0, 0.0),
            200,
            0.015,
            0.15,
        ),
        // Limp (the `zero` controller): the collapse until the knees reach the ground
        // (0.35 s); after that which way a crumpling body folds is a bifurcation, and only
        // where it ends up (on the ground) is compared.
        ("h1", "zero (limp)", Drive::Limp, none, 35, 0.04, 0.05),
        ("g1", "zero (limp)", Drive::Limp, none, 35, 0.04, 0.05),
    ];
    let mut failures = Vec::new();
    for (name, case, drive, push, steps, th, tp) in cases {
        let robot = spec::load(&root(), name).expect("robot");
        let tree = trajectory(&robot, Physics::Tree, drive, push);
        let rapier = trajectory(&robot, Physics::Rapier, drive, push);
        let (dh, dp) = worst_gap(&tree, &rapier, steps);
        eprintln!(
            "{name} {case}: over {steps} steps heights differ by up to {dh:.4} m, pitches by {dp:.4} rad"
        );
        if dh >= th || dp >= tp {
            failures.push(format!(
                "{name} {case}: heights differ by {dh:.4} m (tolerance {th}), pitches by {dp:.4} rad (tolerance {tp})"
            ));
        }
        let standing = tree[0].0;
        for (sim, t) in [("tree", &tree), ("rapier", &rapier)] {
            let end = t[t.len() - 1].0;
            let up = end > 0.95 * standing;
            if up != (drive == Drive::Pd) {
                failures.push(format!(
                    "{name} {case}: {sim} ends at {end:.3} m (standing {standing:.3})"
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
