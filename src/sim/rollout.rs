//! Scripted rollouts of many independent robots in parallel: the `stand` (PD to the
//! default pose) and `zero` (no joint torque) controllers, optional random pushes.
//!
//! Each env has its own world and its own ChaCha stream seeded from (seed, env index), and
//! envs are reduced in index order, so results do not depend on the thread count.

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Point3, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use super::world::{Drive, RobotWorld, SimOptions};
use crate::robot::spec::Robot;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Controller {
    Stand,
    Zero,
}

impl std::str::FromStr for Controller {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "stand" => Ok(Controller::Stand),
            "zero" => Ok(Controller::Zero),
            other => bail!("unknown controller `{other}` (scripted controllers: stand, zero)"),
        }
    }
}

#[derive(Clone, Debug)]
pub struct RolloutOptions {
    pub envs: usize,
    pub seconds: f64,
    pub seed: u64,
    pub threads: usize,
    /// Horizontal force on the base, uniform in [0, push] N in a random direction,
    /// resampled every second (HWC-LoCo A.4's schedule).
    pub push_n: f64,
    pub sim: SimOptions,
    /// Record env 0 to this MCAP file (robot skeleton, joint states, base force).
    pub record: Option<std::path::PathBuf>,
}

#[derive(Clone, Debug, Serialize)]
pub struct RolloutReport {
    pub envs: usize,
    pub control_steps: u64,
    pub physics_steps: u64,
    pub fell_fraction: f64,
    pub base_height_min: f64,
    pub base_height_mean: f64,
    pub base_height_max: f64,
    pub mean_speed_mps: f64,
    /// ZMP feasibility phi (eq. 12) over all envs and steps while standing (not fallen).
    pub zmp_phi_mean: f64,
    pub zmp_phi_max: f64,
    /// Mean total vertical ground force on the feet, as a fraction of the robot's weight.
    pub foot_force_over_weight: f64,
    pub nan_resets: u64,
    pub state_hash: String,
}

struct EnvResult {
    fell: bool,
    h_min: f64,
    h_sum: f64,
    h_max: f64,
    samples: u64,
    speed_sum: f64,
    phi_sum: f64,
    phi_max: f64,
    phi_n: u64,
    force_ratio_sum: f64,
    nan_resets: u64,
    physics_steps: u64,
    state: Vec<u8>,
    /// Env 0 when recording: (base pose, joint positions, base force) per control step.
    frames: Vec<(Isometry3<f64>, Vec<f64>, Vector3<f64>)>,
}

/// Root height that puts the lowest sole corner on the ground in pose `q`.
pub fn standing_height(robot: &Robot, q: &[f64]) -> f64 {
    let Some(ctl) = &robot.control else {
        return 1.0;
    };
    let poses = robot.model.forward(q, &Isometry3::identity());
    let lowest = ctl
        .feet
        .iter()
        .flat_map(|&f| ctl.sole_corners().map(|c: Point3<f64>| (poses[f] * c).z))
        .fold(f64::INFINITY, f64::min);
    -lowest
}

fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

pub fn rollout(
    robot: &Robot,
    controller: Controller,
    opts: &RolloutOptions,
) -> Result<RolloutReport> {
    let Some(ctl) = &robot.control else {
        bail!(
            "robot {} has no control settings (robot.toml) to roll out",
            robot.name
        );
    };
    if !(opts.seconds > 0.0 && opts.seconds.is_finite()) || opts.envs == 0 {
        bail!("need at least one env and a positive duration");
    }
    let steps = (opts.seconds * ctl.control_hz).round() as u64;
    let nominal = ctl.nominal_base_height;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads)
        .build()?;
    let results: Vec<Result<EnvResult>> = pool.install(|| {
        (0..opts.envs)
            .into_par_iter()
            .map(|env| run_env(robot, controller, opts, env as u64, steps, nominal))
            .collect()
    });
    let results: Vec<EnvResult> = results.into_iter().collect::<Result<_>>()?;
    let mut hasher = blake3::Hasher::new();
    for r in &results {
        hasher.update(&r.state);
    }
    if let (Some(path), Some(first)) = (&opts.record, results.first()) {
        record(path, robot, ctl.control_hz, &first.frames)?;
    }
    let samples: u64 = results.iter().map(|r| r.samples).sum::<u64>().max(1);
    Ok(RolloutReport {
        envs: opts.envs,
        control_steps: steps,
        physics_steps: results.iter().map(|r| r.physics_steps).sum(),
        fell_fraction: results.iter().filter(|r| r.fell).count() as f64 / opts.envs as f64,
        base_height_min: results
            .iter()
            .map(|r| r.h_min)
            .fold(f64::INFINITY, f64::min),
        base_height_mean: results.iter().map(|r| r.h_sum).sum::<f64>() / samples as f64,
        base_height_max: results
            .iter()
            .map(|r| r.h_max)
            .fold(f64::NEG_INFINITY, f64::max),
        mean_speed_mps: results.iter().map(|r| r.speed_sum).sum::<f64>() / samples as f64,
        zmp_phi_mean: results.iter().map(|r| r.phi_sum).sum::<f64>()
            / results.iter().map(|r| r.phi_n).sum::<u64>().max(1) as f64,
        zmp_phi_max: results.iter().map(|r| r.phi_max).fold(0.0, f64::max),
        foot_force_over_weight: results.iter().map(|r| r.force_ratio_sum).sum::<f64>()
            / samples as f64,
        nan_resets: results.iter().map(|r| r.nan_resets).sum(),
        state_hash: hasher.finalize().to_hex().to_string(),
    })
}

fn run_env(
    robot: &Robot,
    controller: Controller,
    opts: &RolloutOptions,
    env: u64,
    steps: u64,
    nominal: f64,
) -> Result<EnvResult> {
    let Some(ctl) = &robot.control else {
        bail!("no control settings")
    };
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ env.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    // Small joint offsets so envs differ; the root starts with its soles on the ground.
    let q0: Vec<f64> = ctl
        .default_q
        .iter()
        .map(|q| q + 0.02 * (2.0 * uniform(&mut rng) - 1.0))
        .collect();
    let h0 = standing_height(robot, &q0) + 0.002;
    let make = |q: &[f64]| -> Result<RobotWorld> {
        let mut w = RobotWorld::new(robot, h0, q, &opts.sim)?;
        w.set_drive(if controller == Controller::Zero {
            Drive::Limp
        } else {
            Drive::Pd
        });
        if let (Controller::Stand, Some((kp, kd, tau))) = (controller, &ctl.stand_gains) {
            w.set_gains(kp, kd, tau);
        }
        w.set_targets(&ctl.default_q);
        Ok(w)
    };
    let mut world = make(&q0)?;
    let weight = robot.model.total_mass() * super::zmp::GRAVITY;
    let mut zmp = super::zmp::ZmpTracker::default();
    let mut r = EnvResult {
        fell: false,
        h_min: f64::INFINITY,
        h_sum: 0.0,
        h_max: f64::NEG_INFINITY,
        samples: 0,
        speed_sum: 0.0,
        phi_sum: 0.0,
        phi_max: 0.0,
        phi_n: 0,
        force_ratio_sum: 0.0,
        nan_resets: 0,
        physics_steps: 0,
        state: Vec::new(),
        frames: Vec::new(),
    };
    let recording = env == 0 && opts.record.is_some();
    let resample = ctl.control_hz.round().max(1.0) as u64;
    let mut force = Vector3::zeros();
    for t in 0..steps {
        if opts.push_n > 0.0 && t % resample == 0 {
            let angle = std::f64::consts::TAU * uniform(&mut rng);
            let mag = opts.push_n * uniform(&mut rng);
            force = Vector3::new(angle.cos() * mag, angle.sin() * mag, 0.0);
        }
        world.set_base_force(force);
        world.step();
        if world.has_non_finite() {
            // Caught, reported and reset: a NaN never propagates into the statistics.
            tracing::warn!("env {env}: non-finite state at control step {t}; resetting the env");
            r.nan_resets += 1;
            r.physics_steps += world.steps;
            world = make(&ctl.default_q)?;
            continue;
        }
        let base = world.base_pose();
        let h = base.translation.z;
        let up = base.rotation * Vector3::z();
        if h < 0.6 * nominal || up.z < 0.5 {
            r.fell = true;
        }
        if recording {
            r.frames.push((base, world.joint_state().0, force));
        }
        let (com, com_v) = world.com();
        let forces = world.foot_forces();
        let z = zmp.update(
            com,
            com_v,
            world.control_dt(),
            &world.sole_centres(),
            &forces,
        );
        if !r.fell && t > 0 {
            r.phi_sum += z.phi;
            r.phi_max = r.phi_max.max(z.phi);
            r.phi_n += 1;
        }
        r.force_ratio_sum += forces.iter().map(|f| f.z).sum::<f64>() / weight;
        let (v, _) = world.base_velocity();
        r.h_min = r.h_min.min(h);
        r.h_max = r.h_max.max(h);
        r.h_sum += h;
        r.speed_sum += (v.x * v.x + v.y * v.y).sqrt();
        r.samples += 1;
    }
    r.physics_steps += world.steps;
    world.state_bytes(&mut r.state);
    Ok(r)
}

/// Env 0 as MCAP: the robot's links as a skeleton (`foxglove.SceneUpdate`), and its
/// joint positions and the base force on a JSON channel.
fn record(
    path: &std::path::Path,
    robot: &Robot,
    hz: f64,
    frames: &[(Isometry3<f64>, Vec<f64>, Vector3<f64>)],
) -> Result<()> {
    use crate::record::{Recorder, scene};
    let m = &robot.model;
    let mut rec = Recorder::create(path)?;
    let scene_ch = rec.channel("/robot/scene", scene::SCENE_UPDATE, &scene::scene_schema())?;
    let state_ch = rec.channel(
        "/robot/joint_states",
        "hwcpipe.JointStates",
        &serde_json::json!({"type": "object", "properties": {
            "names": {"type": "array"}, "position": {"type": "array"}, "base_force": {"type": "array"}}}),
    )?;
    let names = m.dof_names();
    for (k, (base, q, f)) in frames.iter().enumerate() {
        let t = (k as f64 / hz * 1e9) as u64;
        let lp = m.forward(q, base);
        let p3 = |p: Point3<f64>| [p.x, p.y, p.z];
        let segments = scene::link_segments(m, &lp);
        let feet: Vec<[f64; 3]> = robot
            .control
            .iter()
            .flat_map(|c| c.feet.iter().map(move |&f| (f, c.sole_centre())))
            .map(|(f, c)| p3(lp[f] * c))
            .collect();
        rec.write(
            scene_ch,
            t,
            &scene::update(vec![scene::skeleton(
                "robot",
                t,
                &segments,
                &feet,
                (0.2, 0.5, 1.0),
            )]),
        )?;
        rec.write(
            state_ch,
            t,
            &serde_json::json!({"names": names, "position": q, "base_force": [f.x, f.y, f.z]}),
        )?;
    }
    rec.finish()
}
