//! The simulation of our robots on both physics backends (tree, the default, and
//! rapier): standing, collapsing, pushes, determinism.

mod common;

use std::path::PathBuf;

use hwcpipe::eval::Agent;
use hwcpipe::eval::rollout::{RolloutOptions, rollout};
use hwcpipe::robot::spec;
use hwcpipe::sim::world::{Physics, SimOptions};

const BACKENDS: [Physics; 2] = [Physics::Tree, Physics::Rapier];

fn on(physics: Physics, o: RolloutOptions) -> RolloutOptions {
    RolloutOptions {
        sim: SimOptions {
            physics: Some(physics),
            ..o.sim
        },
        ..o
    }
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn opts(envs: usize, seconds: f64, push_n: f64, threads: usize) -> RolloutOptions {
    RolloutOptions {
        envs,
        seconds,
        seed: 3,
        threads,
        push_n,
        sim: SimOptions::default(),
        terrain: hwcpipe::sim::terrain::Terrain::flat(),
        env: None,
        record: None,
    }
}

#[test]
fn h1_and_g1_stand_for_ten_seconds_at_their_nominal_height() {
    for (name, physics) in ["h1", "g1"]
        .into_iter()
        .flat_map(|n| BACKENDS.map(|p| (n, p)))
    {
        let robot = spec::load(&root(), name).expect("robot");
        let nominal = robot.control.as_ref().expect("control").nominal_base_height;
        let r =
            rollout(&robot, Agent::stand(), &on(physics, opts(8, 10.0, 0.0, 0))).expect("rollout");
        let name = format!("{name} on {}", physics.name());
        assert_eq!(r.fell_fraction, 0.0, "{name}: {r:?}");
        assert_eq!(r.nan_resets, 0, "{name}");
        assert!(
            (r.base_height_min - nominal).abs() < 0.05,
            "{name}: min {} vs {nominal}",
            r.base_height_min
        );
        assert!(
            (r.base_height_max - nominal).abs() < 0.05,
            "{name}: max {} vs {nominal}",
            r.base_height_max
        );
        assert!(
            r.mean_speed_mps < 0.05,
            "{name}: drifting at {} m/s",
            r.mean_speed_mps
        );
    }
}

#[test]
fn without_joint_torque_the_robot_collapses_without_exploding() {
    let robot = spec::load(&root(), "h1").expect("h1");
    let r = rollout(&robot, Agent::zero(), &opts(4, 3.0, 0.0, 0)).expect("rollout");
    // Every env falls and is terminated (and reset) by the env's fall checks.
    assert_eq!(r.fell_fraction, 1.0, "{r:?}");
    assert_eq!(r.nan_resets, 0);
    // A passive drop with the terminations off: the pelvis ends near the ground and
    // never flies up (bounded energy).
    let mut drop = opts(4, 3.0, 0.0, 0);
    let mut env = hwcpipe::env::config::EnvConfig::nominal();
    env.terminations.min_height_fraction = 0.0;
    env.terminations.max_roll = 10.0;
    env.terminations.max_pitch = 10.0;
    env.terminations.contact_force = f64::INFINITY;
    drop.env = Some(env);
    let r = rollout(&robot, Agent::zero(), &drop).expect("rollout");
    assert_eq!(r.nan_resets, 0);
    assert!(r.base_height_min < 0.3, "{r:?}");
    assert!(r.base_height_max < 1.1, "{r:?}");
}

#[test]
fn pushes_of_up_to_200_newtons_topple_some_envs_but_not_all() {
    let robot = spec::load(&root(), "h1").expect("h1");
    let r = rollout(&robot, Agent::stand(), &opts(16, 1.0, 200.0, 0)).expect("rollout");
    assert!(r.fell_fraction > 0.0 && r.fell_fraction < 1.0, "{r:?}");
    // Pushed robots' ZMPs wander further from the support centre than quiet ones'.
    let quiet = rollout(&robot, Agent::stand(), &opts(16, 1.0, 0.0, 0)).expect("quiet");
    assert!(
        r.zmp_phi_mean > quiet.zmp_phi_mean,
        "{} vs {}",
        r.zmp_phi_mean,
        quiet.zmp_phi_mean
    );
}

#[test]
fn results_are_identical_for_one_and_two_threads_and_across_runs() {
    let robot = spec::load(&root(), "h1").expect("h1");
    let mut hashes = Vec::new();
    for physics in BACKENDS {
        let run = |threads: usize, seed: u64| {
            let o = RolloutOptions {
                seed,
                ..on(physics, opts(4, 1.0, 150.0, threads))
            };
            rollout(&robot, Agent::stand(), &o)
                .expect("rollout")
                .state_hash
        };
        let a = run(1, 3);
        assert_eq!(a, run(2, 3), "{}: 1 vs 2 threads", physics.name());
        assert_eq!(a, run(2, 3), "{}: across runs", physics.name());
        assert_ne!(run(2, 4), a, "{}: another seed", physics.name());
        hashes.push(a);
    }
    assert_ne!(
        hashes[0], hashes[1],
        "the backends are different simulators"
    );
}

#[test]
fn rollout_cli_reports_json() {
    let ws = common::Ws::new();
    let r = ws.hw(&[
        "--root",
        root().to_str().expect("utf8"),
        "rollout",
        "--robot",
        "g1_lower",
        "--envs",
        "2",
        "--seconds",
        "0.5",
        "--json",
    ]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(&r.stdout).expect("json");
    assert_eq!(v["envs"], 2);
    assert_eq!(v["control_steps"], 50);
    assert_eq!(v["fell_fraction"], 0.0);
    assert_eq!(v["state_hash"].as_str().map(str::len), Some(64));
    let bad = ws.hw(&[
        "--root",
        root().to_str().expect("utf8"),
        "rollout",
        "--robot",
        "h1",
        "--controller",
        "dance",
    ]);
    assert_ne!(bad.code, 0);
    assert!(
        bad.stderr.contains("unknown controller `dance`"),
        "{}",
        bad.stderr
    );
}

#[test]
fn joint_readout_matches_the_initial_pose_and_the_model() {
    use hwcpipe::sim::world::RobotWorld;
    let robot = spec::load(&root(), "h1").expect("h1");
    let q0: Vec<f64> = (0..19).map(|i| 0.05 * ((i % 4) as f64 - 1.5)).collect();
    let base = nalgebra::Isometry3::translation(0.0, 0.0, 1.2);
    let world = RobotWorld::new(
        &robot,
        &base,
        &q0,
        &SimOptions::default(),
        &hwcpipe::sim::terrain::Terrain::flat(),
        &Default::default(),
    )
    .expect("world");
    let (q, qd) = world.joint_state();
    for (a, b) in q.iter().zip(&q0) {
        assert!((a - b).abs() < 1e-5, "{q:?} vs {q0:?}");
    }
    assert!(qd.iter().all(|v| v.abs() < 1e-9));
    assert!((world.base_pose().translation.z - 1.2).abs() < 1e-6);
}

#[test]
fn a_recorded_rollout_reads_back_with_foxglove_schemas_and_every_channel() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("stairs.mcap");
    let robot = spec::load(&root(), "h1").expect("h1");
    let mut o = opts(2, 0.5, 100.0, 2);
    o.terrain = hwcpipe::sim::terrain::load(&root(), "stairs", 0).expect("stairs");
    o.record = Some(out.clone());
    rollout(&robot, Agent::stand(), &o).expect("rollout");
    let bytes = std::fs::read(&out).expect("mcap written");
    let mut counts = std::collections::BTreeMap::<String, (String, usize)>::new();
    let mut last_time = 0;
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        let schema = m.channel.schema.as_ref().expect("schema").name.clone();
        let e = counts.entry(m.channel.topic.clone()).or_insert((schema, 0));
        e.1 += 1;
        if m.channel.topic == "/robot/zmp" {
            assert!(m.log_time >= last_time, "log times go forward");
            last_time = m.log_time;
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
            assert!(v["phi"].as_f64().expect("phi").is_finite());
        }
    }
    // 50 control steps at 100 Hz: the last one is logged at 0.49 s.
    assert_eq!(last_time, 490_000_000);
    let expect = [
        ("/robot/scene", "foxglove.SceneUpdate", 50),
        ("/terrain/scene", "foxglove.SceneUpdate", 1),
        ("/tf", "foxglove.FrameTransforms", 50),
        ("/robot/joint_states", "hwcpipe.JointStates", 50),
        ("/robot/command", "hwcpipe.Command", 50),
        ("/robot/contacts", "hwcpipe.Contacts", 50),
        ("/robot/zmp", "hwcpipe.Zmp", 50),
    ];
    for (topic, schema, n) in expect {
        let got = counts
            .get(topic)
            .unwrap_or_else(|| panic!("no {topic}: {counts:?}"));
        assert_eq!((got.0.as_str(), got.1), (schema, n), "{topic}");
    }
}

#[test]
fn rollout_drives_the_env_with_a_policy_checkpoint() {
    use hwcpipe::env::config::EnvConfig;
    use hwcpipe::env::locomotion::EnvShared;
    use hwcpipe::learn::ppo::{Ppo, PpoConfig};
    let robot = spec::load(&root(), "h1").expect("h1");
    let shared = EnvShared::new(
        robot,
        hwcpipe::sim::terrain::Terrain::flat(),
        EnvConfig::nominal(),
        SimOptions::default(),
        hwcpipe::sim::world::Drive::Pd,
        None,
    )
    .expect("env");
    // An untrained policy of the env's sizes: its small initial actions keep H1 near
    // its default pose.
    let cfg = PpoConfig {
        critic_hidden: vec![16],
        ..PpoConfig::default()
    };
    let ppo = Ppo::new(cfg, shared.actor_dim, shared.critic_dim, shared.dofs(), 0).expect("ppo");
    let ws = common::Ws::new();
    let dir = ws.root().join("policy");
    hwcpipe::learn::checkpoint::save(&ppo, &dir).expect("save");
    let args = |robot: &str| {
        vec![
            "--root".to_string(),
            root().to_str().expect("utf8").to_string(),
            "rollout".into(),
            "--robot".into(),
            robot.into(),
            "--controller".into(),
            dir.to_str().expect("utf8").into(),
            "--envs".into(),
            "2".into(),
            "--seconds".into(),
            "0.3".into(),
            "--json".into(),
        ]
    };
    let a = args("h1");
    let r = ws.hw(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(&r.stdout).expect("json");
    assert_eq!(v["control_steps"], 30);
    assert_eq!(v["nan_resets"], 0);
    // The same policy on G1 (23 DoF) is refused with both sizes named.
    let g = args("g1");
    let bad = ws.hw(&g.iter().map(String::as_str).collect::<Vec<_>>());
    assert_ne!(bad.code, 0);
    assert!(bad.stderr.contains("gives 19 actions"), "{}", bad.stderr);
}
