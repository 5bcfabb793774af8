//! The tree backend's dynamics checked against first principles: the mass matrix against
//! inverse dynamics, the tree factorization against a dense solve, conservation laws of
//! a tumbling robot, resting and sliding contact, joint limits.

use std::path::PathBuf;

use hwcpipe::robot::model::KinematicModel;
use hwcpipe::robot::spec;
use hwcpipe::sim::terrain::Terrain;
use hwcpipe::sim::tree::TreeWorld;
use hwcpipe::sim::world::{Drive, Dynamics, Physics, SimOptions};
use nalgebra::{DMatrix, DVector, Isometry3, Translation3, UnitQuaternion, Vector3};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn no_gravity() -> Dynamics {
    Dynamics {
        gravity_offset: Vector3::new(0.0, 0.0, 9.81),
        ..Dynamics::default()
    }
}

/// `name` limp in the air: tilted, bent and moving, every link off its zero-pose axes.
fn tumbling(name: &str, dynamics: &Dynamics) -> TreeWorld {
    let robot = spec::load(&root(), name).expect("robot");
    let base = Isometry3::from_parts(
        Translation3::new(0.1, -0.2, 2.0),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7),
    );
    let n = robot.model.dof_count();
    let q: Vec<f64> = (0..n).map(|d| ((d as f64) * 0.9).cos() * 0.4).collect();
    let opts = SimOptions {
        physics: Some(Physics::Tree),
        ..SimOptions::default()
    };
    let mut w =
        TreeWorld::new(&robot, &base, &q, &opts, &Terrain::flat(), dynamics).expect("world");
    w.set_drive(Drive::Limp);
    let qd: Vec<f64> = (0..n).map(|d| ((d as f64) * 1.7).sin() * 2.0).collect();
    w.set_velocities(
        Vector3::new(0.4, -0.2, 0.1),
        Vector3::new(0.8, -0.5, 1.1),
        &qd,
    );
    w
}

#[test]
fn the_mass_matrix_equals_inverse_dynamics_column_by_column() {
    for name in ["h1", "g1"] {
        let mut w = tumbling(name, &Dynamics::default());
        w.set_armature(&vec![0.02; w.model().bodies.len() - 1]);
        let m = w.mass_matrix();
        let nv = m.nrows();
        let zero = vec![0.0; nv];
        let bias = w.inverse_dynamics(&zero, true);
        let scale = m.amax();
        for k in 0..nv {
            let mut e = vec![0.0; nv];
            e[k] = 1.0;
            // ID(q, v, e_k) - ID(q, v, 0) = M e_k, velocity and gravity terms cancelling.
            let col = w.inverse_dynamics(&e, true) - &bias;
            let err = (col - m.column(k)).amax();
            assert!(err < 1e-9 * scale, "{name}: column {k} off by {err}");
        }
        assert!(
            (&m - m.transpose()).amax() < 1e-12 * scale,
            "{name}: symmetric"
        );
        assert!(m.clone().cholesky().is_some(), "{name}: positive definite");
    }
}

#[test]
fn the_tree_factorization_solves_like_a_dense_solve() {
    for name in ["h1", "g1"] {
        let mut w = tumbling(name, &Dynamics::default());
        w.set_armature(&vec![0.01; w.model().bodies.len() - 1]);
        let m = w.mass_matrix();
        let nv = m.nrows();
        let b: Vec<f64> = (0..nv).map(|i| ((i as f64) * 0.37).sin() * 10.0).collect();
        let x = w.mass_solve(&b);
        let dense = m
            .clone()
            .lu()
            .solve(&DVector::from_column_slice(&b))
            .expect("invertible");
        let err = (DVector::from_column_slice(&x) - &dense).amax();
        assert!(err < 1e-9 * dense.amax(), "{name}: {err}");
        // And the residual.
        let r = (&m * DVector::from_column_slice(&x) - DVector::from_column_slice(&b)).amax();
        assert!(
            r < 1e-9 * DMatrix::from_column_slice(nv, 1, &b).amax(),
            "{name}: {r}"
        );
    }
}

#[test]
fn a_tumbling_robot_conserves_energy_and_momentum_without_gravity() {
    let mut w = tumbling("h1", &no_gravity());
    let (e0, (p0, l0)) = (w.kinetic_energy(), w.momentum());
    // 1 s of free flight, integrated with RK4 at 0.1 ms: what is left of the error is
    // the dynamics' own (a wrong Coriolis term or inertia shows up at 1e-3 or more).
    for _ in 0..10_000 {
        w.rk4_free_step(1e-4);
    }
    let (e1, (p1, l1)) = (w.kinetic_energy(), w.momentum());
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    assert!(rel(e1, e0) < 1e-6, "energy {e0} -> {e1}");
    assert!((p1 - p0).norm() < 1e-6 * p0.norm(), "momentum {p0} -> {p1}");
    assert!(
        (l1 - l0).norm() < 1e-6 * l0.norm(),
        "angular momentum {l0} -> {l1}"
    );
}

fn block(size: [f64; 3], mass: f64) -> KinematicModel {
    let [x, y, z] = size;
    let i = |a: f64, b: f64| mass * (a * a + b * b) / 12.0;
    KinematicModel::from_urdf_str(&format!(
        r#"<robot name="block"><link name="block">
        <inertial><mass value="{mass}"/><inertia ixx="{}" iyy="{}" izz="{}" ixy="0" ixz="0" iyz="0"/></inertial>
        <collision><geometry><box size="{x} {y} {z}"/></geometry></collision>
        </link></robot>"#,
        i(y, z),
        i(x, z),
        i(x, y)
    ))
    .expect("block urdf")
}

const DT: f64 = 0.005;

#[test]
fn a_box_rests_on_the_plane_with_its_weight_and_little_penetration() {
    let m = block([0.4, 0.3, 0.2], 10.0);
    let base = Isometry3::translation(0.0, 0.0, 0.101);
    let mut w =
        TreeWorld::bare(&m, &base, DT, 1, &Terrain::flat(), &Dynamics::default()).expect("world");
    let mut forces = Vec::new();
    let mut total = 0.0;
    for step in 0..400 {
        w.step();
        if step >= 200 {
            w.contact_forces(&mut forces);
            total += forces[0].z;
        }
    }
    let mean = total / 200.0;
    let weight = 10.0 * 9.81;
    assert!(
        (mean - weight).abs() < 0.01 * weight,
        "normal force {mean} vs weight {weight}"
    );
    let depth = -(w.base_pose().translation.z - 0.1);
    let tolerance = 2e-3;
    assert!(
        depth < tolerance,
        "penetration {depth} m (tolerance {tolerance})"
    );
    let (v, _) = w.base_velocity();
    assert!(v.norm() < 1e-3, "still moving: {v}");
}

/// Distance a block slides in 2 s on ground of friction `mu`, with gravity tilted by
/// `deg` degrees (the same as a slope of that angle).
fn slide(mu: f64, deg: f64) -> f64 {
    let m = block([0.3, 0.3, 0.1], 5.0);
    let a = deg.to_radians();
    let dynamics = Dynamics {
        friction: mu,
        gravity_offset: Vector3::new(9.81 * a.sin(), 0.0, 9.81 - 9.81 * a.cos()),
        ..Dynamics::default()
    };
    let base = Isometry3::translation(0.0, 0.0, 0.05);
    let mut w = TreeWorld::bare(&m, &base, DT, 1, &Terrain::flat(), &dynamics).expect("world");
    for _ in 0..40 {
        w.step();
    }
    let x0 = w.base_pose().translation.x;
    for _ in 0..400 {
        w.step();
    }
    w.base_pose().translation.x - x0
}

#[test]
fn on_a_slope_a_block_slides_iff_the_slope_is_steeper_than_its_friction() {
    for mu in [0.3f64, 0.5, 1.0] {
        let critical = mu.atan().to_degrees();
        let below = slide(mu, critical - 2.0);
        let above = slide(mu, critical + 2.0);
        assert!(
            below.abs() < 0.01,
            "mu {mu}: slid {below} m at {:.1} deg",
            critical - 2.0
        );
        assert!(
            above > 0.1,
            "mu {mu}: slid only {above} m at {:.1} deg",
            critical + 2.0
        );
    }
}

#[test]
fn joint_limits_hold_under_the_full_torque() {
    let robot = spec::load(&root(), "h1").expect("h1");
    let m = &robot.model;
    let ctl = robot.control.as_ref().expect("control");
    let opts = SimOptions {
        physics: Some(Physics::Tree),
        ..SimOptions::default()
    };
    let base = Isometry3::translation(0.0, 0.0, 2.0);
    let n = m.dof_count();
    let mut worst = (0.0f64, String::new());
    // One joint at a time driven a radian past each limit, its motor saturated at the
    // torque limit, the others holding the default pose, floating without gravity.
    for d in 0..n {
        let joint = &m.joints[m.dofs[d]];
        for (side, limit, past) in [("upper", joint.upper, 1.0), ("lower", joint.lower, -1.0)] {
            let mut w = TreeWorld::new(
                &robot,
                &base,
                &ctl.default_q,
                &opts,
                &Terrain::flat(),
                &no_gravity(),
            )
            .expect("world");
            let mut targets = ctl.default_q.clone();
            targets[d] = limit + past;
            let mut kp = ctl.pd.stiffness.clone();
            kp[d] = 1e4;
            w.set_pd(&targets, &kp, &ctl.pd.damping, &ctl.pd.torque_limit);
            for _ in 0..50 {
                w.step();
                let q = w.joint_state().0[d];
                let over = (q - joint.upper).max(joint.lower - q);
                if over > worst.0 {
                    worst = (over, format!("{} {side}", joint.name));
                }
            }
        }
    }
    assert!(
        worst.0 < 0.01,
        "{} passed its limit by {} rad",
        worst.1,
        worst.0
    );
}
