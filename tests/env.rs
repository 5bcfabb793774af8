//! The locomotion env: observation layouts, determinism under randomization, the NaN
//! guard, extreme initial states, disturbances, the curriculum and reward config errors.

use std::path::PathBuf;
use std::sync::Arc;

use hwcpipe::env::config::{CurriculumRule, EnvConfig, Profile};
use hwcpipe::env::locomotion::EnvShared;
use hwcpipe::env::vec_env::VecEnv;
use hwcpipe::robot::spec;
use hwcpipe::sim::terrain::{self, Terrain};
use hwcpipe::sim::world::{Drive, SimOptions};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn shared(robot: &str, terrain: Terrain, cfg: EnvConfig) -> Arc<EnvShared> {
    let robot = spec::load(&root(), robot).expect("robot");
    EnvShared::new(robot, terrain, cfg, SimOptions::default(), Drive::Pd, None).expect("env")
}

/// Deterministic pseudo-random actions in [-0.5, 0.5] (a stand-in for a policy's noise).
fn actions(step: usize, n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let x = ((i * 7919 + step * 104_729) % 1000) as f32 / 1000.0;
            x - 0.5
        })
        .collect()
}

#[test]
fn observation_sizes_follow_the_papers() {
    // HWC-LoCo A.2: 65 + 3 on H1, 77 + 3 on G1, times the history.
    for (robot, proprio) in [("h1", 68), ("g1", 80)] {
        let s = shared(robot, Terrain::flat(), EnvConfig::default());
        assert_eq!(s.proprio_dim, proprio, "{robot}");
        assert_eq!(s.actor_dim, proprio * 5, "{robot}");
        assert!(
            s.critic_dim > proprio + 150,
            "{robot}: terrain heights in the critic"
        );
    }
    // NFPO A.11: URG-H1 41 / 44, URG-G1 47 / 50.
    for (robot, actor, critic) in [("h1_lower", 41, 44), ("g1_lower", 47, 50)] {
        let s = shared(robot, Terrain::flat(), EnvConfig::urg(robot));
        assert_eq!(s.cfg.profile, Profile::Urg);
        assert_eq!((s.actor_dim, s.critic_dim), (actor, critic), "{robot}");
    }
}

#[test]
fn a_randomized_disturbed_batch_is_identical_for_any_thread_count() {
    let mut cfg = EnvConfig::default();
    cfg.disturbances.enabled = true;
    cfg.disturbances.force_n = 20.0;
    cfg.disturbances.torque_nm = 5.0;
    cfg.init.extreme_probability = 0.5;
    cfg.commands.malicious = true;
    let t = terrain::load(&root(), "curriculum", 1).expect("terrain");
    let run = |threads: usize| {
        let s = shared("h1", t.clone(), cfg.clone());
        let mut b = VecEnv::new(s, 6, 11, threads).expect("batch");
        let mut rewards = Vec::new();
        for k in 0..60 {
            b.step(&actions(k, 6 * 19)).expect("step");
            rewards.extend(b.infos.iter().map(|i| i.reward.to_bits()));
        }
        (
            b.state_hash(),
            rewards,
            b.actor_obs.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        )
    };
    let one = run(1);
    let two = run(2);
    assert_eq!(one.0, two.0, "state hash");
    assert_eq!(one.1, two.1, "rewards");
    assert_eq!(one.2, two.2, "observations");
    assert_eq!(one, run(2), "run to run");
}

#[test]
fn observations_are_finite_and_noise_only_touches_the_actor() {
    let s = shared("h1", Terrain::flat(), EnvConfig::default());
    let mut b = VecEnv::new(s.clone(), 2, 5, 1).expect("batch");
    b.step(&actions(0, 2 * 19)).expect("step");
    assert!(b.actor_obs.iter().all(|v| v.is_finite()));
    assert!(b.critic_obs.iter().all(|v| v.is_finite()));
    // The critic's copy of the current frame is clean; the actor's is noisy (Table 7).
    let p = s.proprio_dim;
    let actor = &b.actor_obs[..p];
    let critic = &b.critic_obs[..p];
    let differ = actor.iter().zip(critic).filter(|(a, c)| a != c).count();
    assert!(differ > p / 2, "{differ} of {p} entries carry noise");
    let quiet = shared("h1", Terrain::flat(), EnvConfig::nominal());
    let mut q = VecEnv::new(quiet.clone(), 1, 5, 1).expect("batch");
    q.step(&actions(0, 19)).expect("step");
    assert_eq!(&q.actor_obs[..p], &q.critic_obs[..p]);
}

#[test]
fn a_nan_action_is_caught_reported_and_the_env_reset() {
    let s = shared("h1", Terrain::flat(), EnvConfig::nominal());
    let mut b = VecEnv::new(s, 2, 1, 2).expect("batch");
    let mut a = vec![0.0f32; 2 * 19];
    a[19..].iter_mut().for_each(|v| *v = f32::NAN);
    b.step(&a).expect("step");
    assert!(b.infos[1].nan, "the NaN was not caught");
    assert!(b.infos[1].done);
    assert_eq!(b.envs[1].nan_resets, 1);
    assert!(!b.infos[0].nan && !b.infos[0].done, "env 0 is untouched");
    assert!(!b.envs[1].world().has_non_finite(), "env 1 was reset");
    assert!(b.actor_obs.iter().all(|v| v.is_finite()));
    assert!(b.critic_obs.iter().all(|v| v.is_finite()));
}

#[test]
fn extreme_initial_states_come_from_table_9() {
    let mut cfg = EnvConfig::nominal();
    cfg.init.extreme_probability = 1.0;
    let s = shared("h1", Terrain::flat(), cfg);
    let mut b = VecEnv::new(s, 16, 2, 2).expect("batch");
    // Rigid-body velocities follow the multibody's after its first step.
    b.step(&vec![0.0; 16 * 19]).expect("step");
    // One 10 ms step of gravity and contact moves them a little (0.15 m/s allowed).
    let mut fast = 0;
    let mut vx = Vec::new();
    for e in &b.envs {
        let (v, _) = e.world().base_velocity();
        assert!(v.x >= -1.15 && v.x <= 2.65, "{v:?}");
        assert!(v.y.abs() <= 1.15, "{v:?}");
        if v.norm() > 0.3 {
            fast += 1;
        }
        vx.push(v.x);
        let (_, pitch, _) = e.world().base_pose().rotation.euler_angles();
        assert!(pitch.abs() <= 0.25 + 1e-6, "pitch {pitch}");
    }
    assert!(fast > 8, "only {fast} of 16 envs start moving");
    let spread =
        vx.iter().cloned().fold(f64::MIN, f64::max) - vx.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread > 1.0, "v_x spread {spread}");
}

#[test]
fn extreme_resets_start_from_collected_states() {
    use hwcpipe::env::start_states::{StartState, StateTable, columns};
    let mut cfg = EnvConfig::nominal();
    cfg.init.extreme_probability = 1.0;
    cfg.init.from_dataset = 1.0;
    let s = shared("h1", Terrain::flat(), cfg);
    let n = s.dofs();
    let mut q = s.q_default.clone();
    q[3] = 0.9; // the left knee, bent
    let state = StartState {
        height: 0.9,
        roll: 0.1,
        pitch: 0.2,
        lin_vel: [1.2, -0.3, 0.0],
        ang_vel: [0.0, 0.5, 0.0],
        q,
        qd: vec![0.0; n],
    };
    let mut t = StateTable::new(columns(&s.robot.model.dof_names()));
    state.write_row(&mut t.values);
    let s = EnvShared::with_start_states(s, t).expect("states");
    let mut b = VecEnv::new(s.clone(), 4, 2, 1).expect("batch");
    for e in &b.envs {
        let got = e.start_state(&s);
        assert!(
            (got.roll - 0.1).abs() < 1e-6 && (got.pitch - 0.2).abs() < 1e-6,
            "{got:?}"
        );
        assert!((got.q[3] - 0.9).abs() < 1e-5, "{:?}", got.q);
    }
    // Rigid-body velocities follow the multibody's after its first step (10 ms of gravity
    // and contact change them a little).
    b.step(&vec![0.0; 4 * n]).expect("step");
    for e in &b.envs {
        let got = e.start_state(&s);
        for (a, b) in got.lin_vel.iter().zip(state.lin_vel) {
            assert!(
                (a - b).abs() < 0.15,
                "base-frame velocity {:?}",
                got.lin_vel
            );
        }
        assert!((got.ang_vel[1] - 0.5).abs() < 0.3, "{:?}", got.ang_vel);
    }
    // A table for another robot is refused.
    let g1 = shared("g1", Terrain::flat(), EnvConfig::nominal());
    let mut t = StateTable::new(columns(&["a"]));
    t.values = vec![0.0; t.width()];
    let err = EnvShared::with_start_states(g1, t).err().expect("refused");
    assert!(format!("{err}").contains("columns"), "{err}");
}

/// H1 on flat ground under the stand gains, which hold the default pose by PD alone.
fn standing_h1(cfg: EnvConfig) -> Arc<EnvShared> {
    let robot = spec::load(&root(), "h1").expect("robot");
    let gains = robot.control.as_ref().and_then(|c| c.stand_gains.clone());
    EnvShared::new(
        robot,
        Terrain::flat(),
        cfg,
        SimOptions::default(),
        Drive::Pd,
        gains,
    )
    .expect("env")
}

#[test]
fn disturbances_on_every_body_topple_more_robots_than_none() {
    // The stand gains hold the default pose indefinitely, so every fall is the pushes'.
    let count_falls = |enabled: bool| {
        let mut cfg = EnvConfig::nominal();
        cfg.commands.vx = [0.0, 0.0];
        cfg.commands.vy = [0.0, 0.0];
        cfg.commands.wz = [0.0, 0.0];
        cfg.disturbances.enabled = enabled;
        let s = standing_h1(cfg);
        let mut b = VecEnv::new(s, 8, 4, 2).expect("batch");
        let zero = vec![0.0f32; 8 * 19];
        let mut fell = [false; 8];
        for _ in 0..400 {
            b.step(&zero).expect("step");
            for (f, i) in fell.iter_mut().zip(&b.infos) {
                *f |= i.fell;
                assert!(!i.nan, "the pushes must not blow the solver up");
            }
        }
        fell.iter().filter(|f| **f).count()
    };
    let quiet = count_falls(false);
    let pushed = count_falls(true);
    assert_eq!(quiet, 0, "the stand gains hold");
    assert!(
        pushed > quiet,
        "{pushed} falls with +-200 N / N m shared by mass vs {quiet} without"
    );
}

#[test]
fn a_disturbance_with_a_duration_acts_for_that_long_and_then_stops() {
    // Same seed, same draws: a held disturbance and a 0.1 s one move the robots alike for
    // the first 0.1 s (10 control steps at 100 Hz) and apart from then on.
    let run = |duration_s: Option<f64>| {
        let mut cfg = EnvConfig::nominal();
        cfg.commands.vx = [0.0, 0.0];
        cfg.disturbances.enabled = true;
        cfg.disturbances.duration_s = duration_s;
        let s = standing_h1(cfg);
        let mut b = VecEnv::new(s, 2, 4, 1).expect("batch");
        let zero = vec![0.0f32; 2 * 19];
        (0..14)
            .map(|_| {
                b.step(&zero).expect("step");
                b.actor_obs.clone()
            })
            .collect::<Vec<_>>()
    };
    let (held, impulse) = (run(None), run(Some(0.1)));
    for t in 0..10 {
        assert_eq!(held[t], impulse[t], "step {t}: the same draw acts on both");
    }
    assert_ne!(held[11], impulse[11], "the impulse has stopped by step 11");
}

#[test]
fn domain_randomization_changes_mass_between_envs() {
    let s = shared("h1", Terrain::flat(), EnvConfig::default());
    let mut b = VecEnv::new(s.clone(), 4, 9, 1).expect("batch");
    // rapier computes body masses at the first step.
    b.step(&vec![0.0; 4 * 19]).expect("step");
    let masses: Vec<f64> = b
        .envs
        .iter()
        .map(|e| e.world().body_masses().iter().sum())
        .collect();
    let nominal = s.robot.model.total_mass();
    assert!(
        masses.iter().all(|m| (m - nominal).abs() > 1e-3),
        "{masses:?} vs {nominal}"
    );
    assert!(masses.windows(2).all(|w| w[0] != w[1]), "{masses:?}");
    assert!(
        masses
            .iter()
            .all(|m| *m > 0.6 * nominal && *m < 1.4 * nominal + 5.0),
        "{masses:?}"
    );
}

#[test]
fn the_curriculum_moves_robots_that_do_not_follow_their_commands_down() {
    let mut cfg = EnvConfig::nominal();
    cfg.episode_s = 0.5;
    cfg.commands.vx = [1.0, 1.5];
    cfg.commands.vy = [0.0, 0.0];
    cfg.commands.wz = [0.0, 0.0];
    cfg.curriculum.max_init_level = 5;
    let t = terrain::load(&root(), "curriculum", 1).expect("terrain");
    let s = shared("h1", t, cfg);
    let mut b = VecEnv::new(s, 8, 3, 2).expect("batch");
    let before: usize = b.envs.iter().map(|e| e.level).sum();
    assert!(before > 0, "all envs start on level 0");
    let zero = vec![0.0f32; 8 * 19];
    let mut episodes = 0;
    for _ in 0..160 {
        b.step(&zero).expect("step");
        episodes += b.infos.iter().filter(|i| i.done).count();
    }
    let after: usize = b.envs.iter().map(|e| e.level).sum();
    assert!(episodes >= 8, "{episodes} episodes ended");
    assert!(after < before, "levels {before} -> {after}");
    assert!(b.curriculum_progress() < 0.5);
}

/// Under the distance rule (the official code's), a robot that stands still where its
/// command asks it to walk moves down, and one with a standing command moves up; under
/// the tracking rule a standing command leaves the level alone.
#[test]
fn the_distance_curriculum_moves_standing_robots_by_what_their_command_asked() {
    let levels_after = |vx: [f64; 2], rule: CurriculumRule| {
        let mut cfg = EnvConfig::nominal();
        cfg.episode_s = 0.5;
        cfg.commands.vx = vx;
        cfg.commands.vy = [0.0, 0.0];
        cfg.commands.wz = [0.0, 0.0];
        cfg.commands.min_speed = 0.0;
        cfg.curriculum.max_init_level = 5;
        cfg.curriculum.rule = rule;
        cfg.curriculum.up = 0.5;
        cfg.curriculum.down = 0.2;
        let t = terrain::load(&root(), "curriculum", 1).expect("terrain");
        let mut b = VecEnv::new(shared("h1", t, cfg), 8, 3, 2).expect("batch");
        let before: usize = b.envs.iter().map(|e| e.level).sum();
        let zero = vec![0.0f32; 8 * 19];
        for _ in 0..60 {
            b.step(&zero).expect("step");
        }
        (before, b.envs.iter().map(|e| e.level).sum::<usize>())
    };
    let (before, after) = levels_after([1.0, 1.5], CurriculumRule::Distance);
    assert!(
        after < before,
        "asked to walk, stood: levels {before} -> {after}"
    );
    let (before, after) = levels_after([0.0, 0.0], CurriculumRule::Distance);
    assert!(
        after > before,
        "asked to stand, stood: levels {before} -> {after}"
    );
    let (before, after) = levels_after([0.0, 0.0], CurriculumRule::Tracking);
    assert_eq!(after, before, "the tracking rule has nothing to judge");
}

#[test]
fn an_unknown_reward_term_is_an_error_that_lists_the_known_ones() {
    let mut cfg = EnvConfig::default();
    cfg.rewards.weights.insert("tracking_lin_vell".into(), 1.0);
    let robot = spec::load(&root(), "h1").expect("h1");
    let err = EnvShared::new(
        robot,
        Terrain::flat(),
        cfg,
        SimOptions::default(),
        Drive::Pd,
        None,
    )
    .err()
    .expect("an error");
    let msg = format!("{err:#}");
    assert!(msg.contains("rewards.weights.tracking_lin_vell"), "{msg}");
    assert!(msg.contains("tracking_lin_vel,"), "{msg}");
}

#[test]
fn an_env_file_with_a_bad_key_names_file_line_and_key() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("env.toml");
    std::fs::write(&p, "episode_s = 10.0\n\n[noise]\ndof_poss = 0.1\n").expect("write");
    let err = EnvConfig::load(&p).expect_err("an error");
    let msg = format!("{err:#}");
    assert!(msg.contains("env.toml:4:1"), "{msg}");
    assert!(msg.contains("noise.dof_poss"), "{msg}");
    std::fs::write(&p, "[commands]\nvx = [0.0, \"fast\"]\n").expect("write");
    let msg = format!("{:#}", EnvConfig::load(&p).expect_err("an error"));
    assert!(
        msg.contains("env.toml:2:") && msg.contains("commands.vx"),
        "{msg}"
    );
}

#[test]
fn an_env_file_with_a_bad_value_names_file_line_and_key() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("env.toml");
    std::fs::write(
        &p,
        "history = 0\n\n[randomization]\nfriction = [2.0, 0.6]\n",
    )
    .expect("write");
    let msg = format!("{:#}", EnvConfig::load(&p).expect_err("an error"));
    assert!(
        msg.contains("env.toml:1:") && msg.contains("history"),
        "{msg}"
    );
    assert!(
        msg.contains("env.toml:4:") && msg.contains("randomization.friction"),
        "{msg}"
    );
}

/// The URG env without its noise, randomization, kicks and spread starts: what the
/// gait tests below isolate one ingredient from.
fn quiet_urg() -> EnvConfig {
    let mut cfg = EnvConfig::urg("h1_lower");
    cfg.noise.enabled = false;
    cfg.randomization.enabled = false;
    cfg.kicks.interval_s = 0.0;
    cfg.init.random_episode_start = false;
    cfg.init.dof_pos_scale = [1.0, 1.0];
    cfg.init.base_velocity = 0.0;
    cfg.commands.heading = false;
    cfg.commands.vx = [0.0, 0.0];
    cfg.commands.vy = [0.0, 0.0];
    cfg.commands.wz = [0.0, 0.0];
    cfg
}

#[test]
fn the_urg_preset_runs_at_unitree_rl_gyms_rate_and_gains() {
    let s = shared("h1_lower", Terrain::flat(), EnvConfig::urg("h1_lower"));
    assert!((s.control_dt() - 0.02).abs() < 1e-12, "50 Hz control");
    let names = s.robot.model.dof_names();
    let (kp, kd) = s.pd_gains();
    for (d, n) in names.iter().enumerate() {
        let want = if n.contains("knee") {
            (200.0, 4.0)
        } else if n.contains("ankle") {
            (40.0, 2.0)
        } else {
            (150.0, 2.0)
        };
        assert_eq!((kp[d], kd[d]), want, "{n}");
    }
    // A world of this env takes 4 physics steps (5 ms) per action.
    let b = VecEnv::new(s, 1, 1, 1).expect("batch");
    assert_eq!(b.envs[0].world().control_substeps(), 4);
}

#[test]
fn the_reference_gait_lifts_each_foot_in_turn_with_zero_actions() {
    // Highest sole per foot over one gait period, and the phase (0..1) it was reached at.
    // Open-loop marching is not balance: it only has to hold for the period.
    let apex = |reference: bool| {
        let mut cfg = quiet_urg();
        cfg.reference_gait.enabled = reference;
        let s = shared("h1_lower", Terrain::flat(), cfg);
        let period = s.cfg.rewards.gait_period;
        let mut b = VecEnv::new(s, 1, 3, 1).expect("batch");
        let zero = vec![0.0f32; 10];
        let mut best = [(0.0f64, 0.0f64); 2];
        for t in 1..=40 {
            b.step(&zero).expect("step");
            assert!(
                !b.infos[0].fell,
                "marching in place must not fall (step {t})"
            );
            let phase = (t as f64 * 0.02 % period) / period;
            for (k, (p, _)) in b.envs[0].world().foot_states().iter().enumerate() {
                if p.z > best[k].0 {
                    best[k] = (p.z, phase);
                }
            }
        }
        best
    };
    let still = apex(false);
    let marching = apex(true);
    for k in 0..2 {
        assert!(
            marching[k].0 > still[k].0 + 0.01,
            "foot {k}: apex {:.3} m with the reference gait vs {:.3} m without",
            marching[k].0,
            still[k].0
        );
    }
    // The left foot swings in the second part of its phase, the right half a period later.
    let swing_mid = 0.55 + 0.45 / 2.0;
    let dist = |a: f64, b: f64| ((a - b).rem_euclid(1.0)).min((b - a).rem_euclid(1.0));
    assert!(
        dist(marching[0].1, swing_mid) < 0.2,
        "left apex at {:.2}",
        marching[0].1
    );
    assert!(
        dist(marching[1].1, swing_mid - 0.5) < 0.2,
        "right apex at {:.2}",
        marching[1].1
    );
}

/// Eight h1_lower robots of `cfg` after `steps` control steps of zero actions.
fn after_zero_actions(cfg: EnvConfig, steps: usize) -> VecEnv {
    let mut b = VecEnv::new(shared("h1_lower", Terrain::flat(), cfg), 8, 5, 1).expect("batch");
    let zero = vec![0.0f32; 8 * 10];
    for _ in 0..steps {
        b.step(&zero).expect("step");
    }
    b
}

#[test]
fn kicks_set_the_base_velocity_and_are_off_by_default() {
    let speed_after = |interval: f64| {
        let mut cfg = quiet_urg();
        cfg.kicks.interval_s = interval;
        // A kick at step 10 (0.2 s); the speed two steps later.
        let b = after_zero_actions(cfg, 12);
        b.infos.iter().map(|i| i.speed).sum::<f64>() / 8.0
    };
    let calm = speed_after(0.0);
    let kicked = speed_after(0.2);
    assert!(calm < 0.1, "no kicks: {calm:.3} m/s");
    assert!(
        kicked > 0.3,
        "kicks up to 1.5 m/s per axis: mean {kicked:.3} m/s"
    );
}

#[test]
fn angular_kicks_spin_the_base_and_are_off_by_default() {
    // The base's yaw rate right after a kick at step 10 (linear part off, so that only
    // the angular one acts; the robot's own sway under zero actions barely yaws).
    let yaw_rate_after = |max_ang_speed: f64| {
        let mut cfg = quiet_urg();
        cfg.kicks.interval_s = 0.2;
        cfg.kicks.max_speed = 0.0;
        cfg.kicks.max_ang_speed = max_ang_speed;
        after_zero_actions(cfg, 11)
            .envs
            .iter()
            .map(|e| e.world().base_velocity().1.z.abs())
            .sum::<f64>()
            / 8.0
    };
    let calm = yaw_rate_after(0.0);
    let spun = yaw_rate_after(1.0);
    assert!(calm < 0.1, "no angular kicks: {calm:.3} rad/s");
    assert!(
        spun > 0.25,
        "kicks up to 1 rad/s per axis: mean |w_z| {spun:.3} rad/s"
    );
}

#[test]
fn randomized_pd_gains_act_on_the_joints() {
    // Robots that fall within 1 s of zero actions: at nominal gains they stand, at 0.3 of
    // Kp and Kd their legs give way.
    let falls = |kp: [f64; 2], kd: [f64; 2]| {
        let mut cfg = quiet_urg();
        cfg.randomization = hwcpipe::env::config::Randomization::nominal();
        cfg.randomization.kp = kp;
        cfg.randomization.kd = kd;
        let s = shared("h1_lower", Terrain::flat(), cfg);
        let mut b = VecEnv::new(s, 4, 5, 1).expect("batch");
        let zero = vec![0.0f32; 4 * 10];
        let mut fell = [false; 4];
        for _ in 0..50 {
            b.step(&zero).expect("step");
            for (f, i) in fell.iter_mut().zip(&b.infos) {
                *f |= i.fell;
            }
        }
        fell.iter().filter(|f| **f).count()
    };
    assert_eq!(falls([1.0; 2], [1.0; 2]), 0, "nominal gains");
    assert_eq!(falls([0.3; 2], [0.3; 2]), 4, "Kp, Kd x 0.3");
}

#[test]
fn random_episode_starts_spread_the_gait_phase_over_the_batch() {
    let phases = |spread: bool| {
        let mut cfg = quiet_urg();
        cfg.init.random_episode_start = spread;
        let s = shared("h1_lower", Terrain::flat(), cfg);
        let dim = s.actor_dim;
        let b = VecEnv::new(s, 16, 2, 1).expect("batch");
        // The URG frame ends with sin and cos of the phase.
        let mut v: Vec<(i64, i64)> = (0..16)
            .map(|k| {
                let o = &b.actor_obs[k * dim..(k + 1) * dim];
                ((o[dim - 2] * 1e4) as i64, (o[dim - 1] * 1e4) as i64)
            })
            .collect();
        v.sort();
        v.dedup();
        v.len()
    };
    assert_eq!(phases(false), 1, "every env starts at phase 0");
    assert!(
        phases(true) >= 12,
        "spread starts: {} distinct phases of 16",
        phases(true)
    );
}

#[test]
fn heading_mode_turns_towards_the_drawn_heading_until_a_command_is_set() {
    let mut cfg = quiet_urg();
    cfg.commands.heading = true;
    cfg.commands.wz = [-1.0, 1.0];
    let s = shared("h1_lower", Terrain::flat(), cfg);
    let mut b = VecEnv::new(s, 16, 9, 1).expect("batch");
    let wz: Vec<f64> = b.envs.iter().map(|e| e.command[2]).collect();
    assert!(wz.iter().all(|w| w.abs() <= 1.0));
    assert!(
        wz.iter().filter(|w| w.abs() > 0.05).count() >= 8,
        "headings in +-pi give turning commands: {wz:?}"
    );
    for e in &mut b.envs {
        e.set_command([0.5, 0.0, 0.0]);
    }
    b.step(&vec![0.0f32; 16 * 10]).expect("step");
    assert!(b.envs.iter().all(|e| e.command == [0.5, 0.0, 0.0]));
}

#[test]
fn the_heading_and_standing_shares_mix_their_commands_into_the_draw() {
    let draw = |heading_share: f64, standing_share: f64| {
        let mut cfg = quiet_urg();
        cfg.commands.vx = [0.5, 1.0];
        cfg.commands.wz = [-1.0, 1.0];
        cfg.commands.heading_share = heading_share;
        cfg.commands.standing_share = standing_share;
        let s = shared("h1_lower", Terrain::flat(), cfg);
        let b = VecEnv::new(s, 64, 9, 1).expect("batch");
        b.envs.iter().map(|e| e.command).collect::<Vec<_>>()
    };
    // A drawn w_z is never exactly at the range's end; half a heading error in +-pi is
    // clipped there whenever the error passes 2 rad, (pi - 2) / pi = 36 % of headings.
    let clipped = |cmds: Vec<[f64; 3]>| cmds.iter().filter(|c| c[2].abs() == 1.0).count();
    let plain = draw(0.0, 0.0);
    assert!(plain.iter().all(|c| c[0] >= 0.5));
    assert_eq!(clipped(plain), 0);
    let all = clipped(draw(1.0, 0.0));
    let half = clipped(draw(0.5, 0.0));
    assert!((12..=36).contains(&all), "{all} of 64 clipped");
    assert!(
        (3..all).contains(&half),
        "{half} of 64 clipped at half the share"
    );
    // Standing: about half the commands are zero, the rest walk.
    let standing = draw(0.0, 0.5).iter().filter(|c| **c == [0.0; 3]).count();
    assert!((16..=48).contains(&standing), "{standing} of 64 stand");
}

#[test]
fn the_command_curriculum_widens_vx_then_the_turns_as_the_policy_tracks() {
    let mut cfg = quiet_urg();
    cfg.commands.vx = [-0.6, 2.5];
    cfg.commands.vy = [-0.6, 0.6];
    cfg.commands.wz = [-1.0, 1.0];
    cfg.commands.min_speed = 0.0;
    let cc = &mut cfg.commands.curriculum;
    cc.enabled = true;
    cc.step = 0.5;
    let cc = cc.clone();
    // It moves only on iterations that tracked well enough, and stops at the end.
    assert_eq!(cc.advance(0.0, Some(0.79)), 0.0);
    assert_eq!(cc.advance(0.0, None), 0.0);
    assert_eq!(cc.advance(0.0, Some(0.8)), 0.5);
    assert_eq!(cc.advance(1.75, Some(0.9)), 2.0);
    assert_eq!(
        cc.ranges(&cfg.commands, 0.0),
        [[0.0, 1.0], [0.0, 0.0], [0.0, 0.0]]
    );
    assert_eq!(
        cc.ranges(&cfg.commands, 0.5),
        [[-0.3, 1.75], [0.0, 0.0], [0.0, 0.0]]
    );
    assert_eq!(
        cc.ranges(&cfg.commands, 1.5),
        [[-0.6, 2.5], [-0.3, 0.3], [-0.5, 0.5]]
    );
    // A batch at the start draws every first command from the start ranges.
    let s = shared("h1_lower", Terrain::flat(), cfg);
    let mut b = VecEnv::new(s, 32, 9, 1).expect("batch");
    b.set_command_progress(0.0);
    b.restart(9, 0, None).expect("restart");
    for e in &b.envs {
        let [vx, vy, wz] = e.command;
        assert!(
            (0.0..=1.0).contains(&vx) && vy == 0.0 && wz == 0.0,
            "{:?}",
            e.command
        );
    }
    b.set_command_progress(2.0);
    b.restart(9, 1, None).expect("restart");
    assert!(
        b.envs
            .iter()
            .any(|e| e.command[0] > 1.0 || e.command[0] < 0.0)
    );
    assert!(b.envs.iter().all(|e| e.command[1] != 0.0));
}

#[test]
fn the_gait_clock_adds_the_phase_to_the_hwcloco_frame() {
    let mut cfg = EnvConfig::nominal();
    cfg.gait_clock = true;
    let s = shared("h1", Terrain::flat(), cfg);
    assert_eq!(s.proprio_dim, 68 + 2);
    assert_eq!(s.actor_dim, 5 * 70);
    let p = s.proprio_dim;
    let mut b = VecEnv::new(s, 1, 1, 1).expect("batch");
    // Phase 0: sin 0, cos 1 at the end of the current frame; a quarter period later, sin 1.
    assert_eq!((b.actor_obs[p - 2], b.actor_obs[p - 1]), (0.0, 1.0));
    for _ in 0..20 {
        b.step(&[0.0f32; 19]).expect("step");
    }
    assert!(
        (b.actor_obs[p - 2] - 1.0).abs() < 1e-6,
        "0.2 s of a 0.8 s period"
    );
}

#[test]
fn mirrors_are_derived_from_the_urdf_and_undo_themselves() {
    use hwcpipe::robot::mirror::{joint_mirror, mirror_name};
    use nalgebra::{Isometry3, Vector3};
    for robot in ["h1", "h1_lower", "g1", "g1_lower"] {
        let r = spec::load(&root(), robot).expect("robot");
        let m = &r.model;
        let jm = joint_mirror(m).expect("mirror");
        // Forward kinematics: the mirrored posture puts each link where its partner's
        // reflection through the x-z plane is.
        let q: Vec<f64> = (0..m.dof_count())
            .map(|i| 0.3 * ((i as f64 * 1.7).sin()))
            .collect();
        let qm = jm.apply(&q);
        assert_eq!(jm.apply(&qm), q, "{robot}: mirroring twice");
        let a = m.forward(&q, &Isometry3::identity());
        let b = m.forward(&qm, &Isometry3::identity());
        let zero = m.forward(&vec![0.0; m.dof_count()], &Isometry3::identity());
        for (l, link) in m.links.iter().enumerate() {
            let partner = m.link(&mirror_name(&link.name)).expect("partner link");
            // A mid-line link off the mid-plane (H1's IMU, 5 mm aside) has no image.
            if partner == l && zero[l].translation.y.abs() > 1e-4 {
                continue;
            }
            let p = a[l].translation.vector;
            let want = Vector3::new(p.x, -p.y, p.z);
            let got = b[partner].translation.vector;
            assert!(
                (got - want).norm() < 1e-3, // the URDFs differ left to right by ~1e-5 m
                "{robot}: {} mirrored to {got:?}, want {want:?}",
                link.name
            );
        }
        // The observation mirror of both layouts, with history, undoes itself too.
        for cfg in [EnvConfig::default(), EnvConfig::urg(robot)] {
            let s = shared(robot, Terrain::flat(), cfg);
            let (om, am) = s.mirror().expect("env mirror");
            assert_eq!((om.len(), am.len()), (s.actor_dim, s.dofs()));
            let x: Vec<f32> = (0..s.actor_dim).map(|i| i as f32 + 1.0).collect();
            assert_eq!(om.apply_rows(&om.apply_rows(&x)), x, "{robot}");
        }
    }
}

#[test]
fn the_mirror_loss_makes_the_policy_left_right_symmetric() {
    use hwcpipe::learn::ppo::PpoConfig;
    use hwcpipe::train::{Hooks, TrainSpec, train};
    use std::sync::atomic::AtomicBool;
    // Mean squared asymmetry of the deterministic policy on the batch's observations:
    // pi(mirror(o)) against mirror(pi(o)).
    let asymmetry = |coef: f64| {
        let s = shared("h1_lower", Terrain::flat(), EnvConfig::urg("h1_lower"));
        let (om, am) = s.mirror().expect("mirror");
        let ppo = PpoConfig {
            mirror_loss: coef,
            steps_per_env: 8,
            ..PpoConfig::urg()
        };
        let dir = tempfile::tempdir().expect("tmp");
        let spec = TrainSpec {
            shared: s.clone(),
            envs: 16,
            iterations: 20,
            checkpoint_every: 100,
            ppo,
            prior: None,
            constraint: None,
            init: None,
            seed: 4,
            threads: 1,
        };
        let cancel = AtomicBool::new(false);
        let hooks = Hooks {
            checkpoint_dir: dir.path(),
            cancel: &cancel,
            progress: &|_, _, _| {},
        };
        let t = train(&spec, &hooks).expect("train");
        let b = VecEnv::new(s, 16, 8, 1).expect("batch");
        let a = t.ppo.act_deterministic(&b.actor_obs);
        let mirrored_then_acted = t.ppo.act_deterministic(&om.apply_rows(&b.actor_obs));
        let acted_then_mirrored = am.apply_rows(&a);
        mirrored_then_acted
            .iter()
            .zip(&acted_then_mirrored)
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum::<f64>()
            / a.len() as f64
    };
    let free = asymmetry(0.0);
    let mirrored = asymmetry(1.0);
    assert!(
        mirrored < 0.25 * free,
        "asymmetry {mirrored:.5} with the mirror loss vs {free:.5} without"
    );
}

#[test]
fn a_warm_started_policy_acts_as_the_one_it_starts_from_and_then_learns_on() {
    use hwcpipe::learn::checkpoint;
    use hwcpipe::learn::policy::PolicySpec;
    use hwcpipe::learn::ppo::{Ppo, PpoConfig};
    use hwcpipe::train::{Hooks, TrainSpec, train};
    use std::sync::atomic::AtomicBool;
    let s = shared("h1_lower", Terrain::flat(), EnvConfig::urg("h1_lower"));
    let ppo = PpoConfig {
        steps_per_env: 8,
        ..PpoConfig::urg()
    };
    let spec = |init: Option<PathBuf>, ppo: PpoConfig| TrainSpec {
        shared: s.clone(),
        envs: 8,
        iterations: 3,
        checkpoint_every: 100,
        ppo,
        prior: None,
        constraint: None,
        init,
        seed: 5,
        threads: 1,
    };
    let cancel = AtomicBool::new(false);
    let run = |spec: &TrainSpec| {
        let dir = tempfile::tempdir().expect("tmp");
        let hooks = Hooks {
            checkpoint_dir: dir.path(),
            cancel: &cancel,
            progress: &|_, _, _| {},
        };
        train(spec, &hooks).expect("train").ppo
    };
    let first = run(&spec(None, ppo.clone()));
    let art = tempfile::tempdir().expect("tmp");
    checkpoint::save_policy(&first, &art.path().join("policy")).expect("save");
    let obs = VecEnv::new(s.clone(), 8, 9, 1).expect("batch").actor_obs;

    // Before any update it is the same policy, with this stage's settings and a fresh count.
    let tuned_cfg = PpoConfig {
        learning_rate: 1e-4,
        ..ppo.clone()
    };
    let from = checkpoint::load(&art.path().join("policy")).expect("load");
    let dims = (s.actor_dim, s.critic_dim, s.dofs());
    let warm = Ppo::warm_start(tuned_cfg.clone(), from, dims, 1).expect("warm start");
    assert_eq!(warm.act_deterministic(&obs), first.act_deterministic(&obs));
    assert_eq!((warm.iteration, warm.lr), (0, 1e-4));

    // Training from it moves it on from there.
    let tuned = run(&spec(Some(art.path().to_path_buf()), tuned_cfg));
    assert_eq!(tuned.iteration, 3);
    assert_ne!(tuned.act_deterministic(&obs), first.act_deterministic(&obs));

    // Other networks, or another env, are refused with the key that differs.
    let other = PpoConfig {
        policy: PolicySpec::Gaussian {
            hidden: vec![16],
            init_std: 0.8,
        },
        ..ppo.clone()
    };
    let from = checkpoint::load(&art.path().join("policy")).expect("load");
    let err = Ppo::warm_start(other, from, dims, 1)
        .err()
        .expect("refused");
    assert!(err.to_string().contains("ppo.policy"), "{err}");
    let from = checkpoint::load(&art.path().join("policy")).expect("load");
    let err = Ppo::warm_start(ppo, from, (dims.0 + 1, dims.1, dims.2), 1)
        .err()
        .expect("refused");
    assert!(err.to_string().contains("this env has"), "{err}");
}

/// A gain rule of the preset, as (kp, kd).
fn gain(cfg: &EnvConfig, pattern: &str) -> Option<(f64, f64)> {
    cfg.gains
        .iter()
        .find(|g| g.pattern == pattern)
        .map(|g| (g.stiffness, g.damping))
}

#[test]
fn the_embedded_presets_carry_their_sources_numbers() {
    use hwcpipe::env::config::{Noise, Rewards, SwingPoint};
    use hwcpipe::learn::policy::PolicySpec;
    use hwcpipe::learn::ppo::PpoConfig;

    // presets/urg.toml, [robots.h1]: h1_config.py's gains and H1-only reward scales.
    let h1 = EnvConfig::urg("h1_lower");
    assert_eq!(gain(&h1, "knee"), Some((200.0, 4.0)));
    assert_eq!(gain(&h1, "torso"), Some((300.0, 6.0)));
    assert_eq!(h1.gains.len(), 6);
    assert_eq!(h1.rewards.base_height_target, Some(1.05));
    assert_eq!(h1.rewards.weights["collision"], -1.0);
    assert_eq!(h1.rewards.weights["torques"], 0.0);
    // [robots.g1]: g1_config.py's, for G1 and every robot not named h1*.
    let g1 = EnvConfig::urg("g1_lower");
    assert_eq!(gain(&g1, "knee"), Some((150.0, 4.0)));
    assert_eq!(gain(&g1, "hip"), Some((100.0, 2.0)));
    assert_eq!(g1.gains.len(), 3);
    assert_eq!(g1.rewards.weights["dof_vel"], -1e-3);
    assert_eq!(g1.rewards.weights["torques"], -1e-5);
    assert_eq!(EnvConfig::urg("other").gains, g1.gains);
    // [env], shared by both: unitree_rl_gym's rate, randomization, kicks; legged_gym's resets.
    for cfg in [&h1, &g1] {
        assert_eq!(cfg.profile, Profile::Urg);
        assert_eq!(cfg.control_hz, Some(50.0));
        assert_eq!(cfg.history, 1);
        assert_eq!(cfg.randomization.friction, [0.1, 1.25]);
        assert_eq!(cfg.randomization.base_mass, [-1.0, 3.0]);
        assert_eq!((cfg.kicks.interval_s, cfg.kicks.max_speed), (5.0, 1.5));
        assert_eq!(cfg.init.dof_pos_scale, [0.5, 1.5]);
        assert!(cfg.init.random_episode_start);
        assert!(cfg.commands.heading);
        // The URG weights are the task's whole table: none of HWC-LoCo's is left over.
        assert!(!cfg.rewards.weights.contains_key("torque_norm"));
        assert_eq!(cfg.rewards.weights["dof_pos_excess"], -5.0);
        assert_eq!(cfg.rewards.weights["contact"], 0.18);
        assert_eq!(cfg.rewards.swing_height_of, SwingPoint::Link);
        assert_eq!(cfg.rewards.soft_dof_limit, 0.9);
        assert!(cfg.problems().is_empty(), "{:?}", cfg.problems());
    }
    assert_eq!(Rewards::urg(true).weights, h1.rewards.weights);
    assert_eq!(Rewards::urg(false).weights, g1.rewards.weights);
    // [env.noise]: unitree_rl_gym's levels, in raw units.
    let n = Noise::unitree_rl_gym();
    assert_eq!(
        (n.dof_pos, n.dof_vel, n.ang_vel, n.gravity),
        (0.01, 1.5, 0.2, 0.05)
    );
    assert_eq!(h1.noise.dof_vel, 1.5);
    // [ppo]: NFPO Table S1's Unitree RL Gym column.
    let ppo = PpoConfig::urg();
    assert_eq!(
        ppo.policy,
        PolicySpec::Gaussian {
            hidden: vec![96, 96, 64],
            init_std: 0.8
        }
    );
    assert_eq!(ppo.critic_hidden, vec![32]);
    assert_eq!(ppo.learning_rate, 5e-4);
    assert_eq!(ppo.entropy_coef, 1e-3);
    assert!(ppo.problems().is_empty());

    // presets/hwcloco.toml: r_T's alphas (A.2), Table 6's terms, Table 7's noise.
    let r = Rewards::hwcloco();
    assert_eq!(r.weights["tracking_lin_vel"], 1.0);
    assert_eq!(r.weights["tracking_ang_vel"], 0.5);
    assert_eq!(r.weights["dof_pos_limits"], -1e2);
    assert_eq!(r.weights["collision"], -10.0);
    assert_eq!(r.weights["stand"], 0.0);
    assert_eq!(r.weights.len(), 9);
    assert_eq!(EnvConfig::default().rewards.weights, r.weights);
    let t7 = Noise::table7();
    assert_eq!((t7.dof_pos, t7.ang_vel, t7.pd_gains), (0.04, 1.00, 0.20));
    assert!(EnvConfig::uncertainty_set().problems().is_empty());
}
