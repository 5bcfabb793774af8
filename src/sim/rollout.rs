//! Scripted rollouts on the locomotion env batch: the `stand` (PD to the default pose)
//! and `zero` (no joint torque) controllers, optional random pushes, on any terrain.
//!
//! The batch is deterministic for any thread count (see `env::vec_env`), and statistics
//! are reduced in env order.

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Point3};
use serde::Serialize;

use super::terrain::Terrain;
use super::world::{Drive, SimOptions};
use crate::env::config::{Disturbances, DisturbedBodies, EnvConfig};
use crate::env::locomotion::{EnvFrame, EnvShared};
use crate::env::vec_env::VecEnv;
use crate::robot::spec::Robot;

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Controller {
    Stand,
    /// PD to the default pose with the walking gains: what a policy that outputs zero does.
    Hold,
    Zero,
    /// A trained policy: a PPO checkpoint directory (`state.json`, `weights.safetensors`,
    /// `optimizer.bpk`), acting deterministically on the env's actor observation.
    Policy(std::path::PathBuf),
}

impl std::str::FromStr for Controller {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "stand" => Ok(Controller::Stand),
            "hold" => Ok(Controller::Hold),
            "zero" => Ok(Controller::Zero),
            other if std::path::Path::new(other).join("state.json").is_file() => {
                Ok(Controller::Policy(other.into()))
            }
            // A train_policy output: its policy/ directory.
            other
                if std::path::Path::new(other)
                    .join("policy/state.json")
                    .is_file() =>
            {
                Ok(Controller::Policy(
                    std::path::Path::new(other).join("policy"),
                ))
            }
            other => bail!(
                "unknown controller `{other}` (scripted controllers: stand, hold, zero; a train_policy \
                 output; or a policy checkpoint directory holding state.json)"
            ),
        }
    }
}

#[derive(Clone, Debug)]
pub struct RolloutOptions {
    pub envs: usize,
    pub seconds: f64,
    pub seed: u64,
    pub threads: usize,
    /// External force on the base, each component uniform in +- push N, resampled every
    /// second (HWC-LoCo A.4's schedule); 0 for none.
    pub push_n: f64,
    pub sim: SimOptions,
    pub terrain: Terrain,
    /// The env settings; commands are zero for scripted controllers.
    pub env: EnvConfig,
    /// Record env 0 to this MCAP file (robot skeleton, joint states, base force).
    pub record: Option<std::path::PathBuf>,
}

#[derive(Clone, Debug, Serialize)]
pub struct RolloutReport {
    pub robot: String,
    pub terrain: String,
    pub envs: usize,
    pub control_steps: u64,
    pub physics_steps: u64,
    /// Envs that fell at least once (termination contact, tilt or height).
    pub fell_fraction: f64,
    /// Base height above the terrain.
    pub base_height_min: f64,
    pub base_height_mean: f64,
    pub base_height_max: f64,
    pub mean_speed_mps: f64,
    /// ZMP feasibility phi (eq. 12) over all envs and steps before an env's first fall.
    pub zmp_phi_mean: f64,
    pub zmp_phi_max: f64,
    /// Mean total vertical ground force on the feet, as a fraction of the robot's weight.
    pub foot_force_over_weight: f64,
    pub nan_resets: u64,
    pub state_hash: String,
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

/// Runs a controller on `opts.envs` envs for `opts.seconds`.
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
    let mut cfg = opts.env.clone();
    // Scripted controllers stand: zero commands; a policy follows the env's commands.
    // No timeout inside the run either way.
    if !matches!(controller, Controller::Policy(_)) {
        cfg.commands.vx = [0.0, 0.0];
        cfg.commands.vy = [0.0, 0.0];
        cfg.commands.wz = [0.0, 0.0];
    }
    cfg.episode_s = cfg.episode_s.max(opts.seconds + 1.0);
    if opts.push_n > 0.0 {
        cfg.disturbances = Disturbances {
            enabled: true,
            force_n: opts.push_n,
            torque_nm: 0.0,
            hz: 1.0,
            bodies: DisturbedBodies::Base,
        };
    }
    let (drive, gains) = match &controller {
        Controller::Zero => (Drive::Limp, None),
        Controller::Stand => (Drive::Pd, ctl.stand_gains.clone()),
        Controller::Policy(_) | Controller::Hold => (Drive::Pd, None),
    };
    let shared = EnvShared::new(
        robot.clone(),
        opts.terrain.clone(),
        cfg,
        opts.sim.clone(),
        drive,
        gains,
    )?;
    let mut batch = VecEnv::new(shared, opts.envs, opts.seed, opts.threads)?;
    let policy = match &controller {
        Controller::Policy(dir) => {
            let p = crate::learn::checkpoint::load(dir)?;
            let (a, d) = (batch.shared.actor_dim, batch.shared.dofs());
            if p.obs_norm.dim() != a || p.act_dim != d {
                bail!(
                    "{}: the policy takes {} observations and gives {} actions; robot {} in this env \
                     gives {a} and takes {d}",
                    dir.display(),
                    p.obs_norm.dim(),
                    p.act_dim,
                    robot.name
                );
            }
            Some(p)
        }
        _ => None,
    };
    let mut actions = vec![0.0f32; opts.envs * batch.shared.dofs()];
    let mut fell = vec![false; opts.envs];
    let (mut h_min, mut h_max, mut h_sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
    let (mut speed_sum, mut force_sum) = (0.0, 0.0);
    let (mut phi_sum, mut phi_max, mut phi_n) = (0.0, 0.0f64, 0u64);
    let mut frames = Vec::new();
    for t in 0..steps {
        if let Some(p) = &policy {
            actions = p.act_deterministic(&batch.actor_obs);
        }
        batch.step(&actions)?;
        for (k, info) in batch.infos.iter().enumerate() {
            if info.nan {
                fell[k] = true;
                continue;
            }
            if !fell[k] && t > 0 {
                phi_sum += info.phi;
                phi_max = phi_max.max(info.phi);
                phi_n += 1;
            }
            fell[k] |= info.fell;
            h_min = h_min.min(info.base_height);
            h_max = h_max.max(info.base_height);
            h_sum += info.base_height;
            speed_sum += info.speed;
            force_sum += info.foot_force_over_weight;
        }
        if opts.record.is_some() {
            frames.push(batch.envs[0].frame());
        }
    }
    if let Some(path) = &opts.record {
        record(path, robot, &opts.terrain, ctl.control_hz, &frames, None)?;
    }
    let samples = (steps * opts.envs as u64).max(1) as f64;
    Ok(RolloutReport {
        robot: robot.name.clone(),
        terrain: opts.terrain.name.clone(),
        envs: opts.envs,
        control_steps: steps,
        // Every env takes every physics step, resets included.
        physics_steps: steps * opts.envs as u64 * batch.envs[0].world().control_substeps() as u64,
        fell_fraction: fell.iter().filter(|f| **f).count() as f64 / opts.envs as f64,
        base_height_min: h_min,
        base_height_mean: h_sum / samples,
        base_height_max: h_max,
        mean_speed_mps: speed_sum / samples,
        zmp_phi_mean: phi_sum / phi_n.max(1) as f64,
        zmp_phi_max: phi_max,
        foot_force_over_weight: force_sum / samples,
        nan_resets: batch.envs.iter().map(|e| e.nan_resets).sum(),
        state_hash: batch.state_hash(),
    })
}

/// Env 0 as MCAP that Foxglove opens: the robot as a skeleton and the terrain around it
/// (`foxglove.SceneUpdate`), the base frame (`foxglove.FrameTransforms`), and joint states,
/// commands, foot contacts and the ZMP on JSON channels; with `active`, the name of the
/// policy acting at each frame on `/controller/active_policy`.
pub fn record(
    path: &std::path::Path,
    robot: &Robot,
    terrain: &Terrain,
    hz: f64,
    frames: &[EnvFrame],
    active: Option<&[String]>,
) -> Result<()> {
    use crate::record::{Recorder, scene};
    use serde_json::json;
    let m = &robot.model;
    let mut rec = Recorder::create(path)?;
    let scene_ch = rec.channel("/robot/scene", scene::SCENE_UPDATE, &scene::scene_schema())?;
    let terrain_ch = rec.channel(
        "/terrain/scene",
        scene::SCENE_UPDATE,
        &scene::scene_schema(),
    )?;
    let tf_ch = rec.channel(
        "/tf",
        scene::FRAME_TRANSFORMS,
        &scene::frame_transforms_schema(),
    )?;
    let array = json!({"type": "array", "items": {"type": "number"}});
    let state_ch = rec.channel(
        "/robot/joint_states",
        "hwcpipe.JointStates",
        &json!({"type": "object", "properties": {
            "names": {"type": "array", "items": {"type": "string"}}, "position": array}}),
    )?;
    let cmd_ch = rec.channel(
        "/robot/command",
        "hwcpipe.Command",
        &json!({"type": "object", "properties": {
            "vx": {"type": "number"}, "vy": {"type": "number"}, "wz": {"type": "number"}}}),
    )?;
    let contact_ch = rec.channel(
        "/robot/contacts",
        "hwcpipe.Contacts",
        &json!({"type": "object", "properties": {
            "feet": {"type": "array"}, "base_force": array}}),
    )?;
    let zmp_ch = rec.channel(
        "/robot/zmp",
        "hwcpipe.Zmp",
        &json!({"type": "object", "properties": {
            "phi": {"type": "number"}, "offset_x": {"type": "number"}, "offset_y": {"type": "number"}}}),
    )?;
    let active_ch = match active {
        Some(_) => Some(rec.channel(
            "/controller/active_policy",
            "hwcpipe.ActivePolicy",
            &json!({"type": "object", "properties": {"policy": {"type": "string"}}}),
        )?),
        None => None,
    };
    if let Some(first) = frames.first() {
        let c = first.base.translation.vector;
        if terrain.grid.is_some() {
            rec.write(
                terrain_ch,
                0,
                &scene::update(vec![scene::terrain_patch(
                    "terrain",
                    (c.x, c.y),
                    3.0,
                    0.1,
                    |x, y| terrain.height_at(x, y),
                )]),
            )?;
        }
    }
    let names = m.dof_names();
    let foot_names: Vec<String> = robot
        .control
        .iter()
        .flat_map(|c| c.feet.iter().map(|&f| m.links[f].name.clone()))
        .collect();
    for (k, f) in frames.iter().enumerate() {
        let t = (k as f64 / hz * 1e9) as u64;
        let lp = m.forward(&f.q, &f.base);
        let segments = scene::link_segments(m, &lp);
        let soles: Vec<[f64; 3]> = f.feet.iter().map(|(p, _)| [p.x, p.y, p.z]).collect();
        rec.write(
            scene_ch,
            t,
            &scene::update(vec![scene::skeleton(
                "robot",
                t,
                &segments,
                &soles,
                (0.2, 0.5, 1.0),
            )]),
        )?;
        rec.write(tf_ch, t, &scene::transform(t, "base", &f.base))?;
        rec.write(state_ch, t, &json!({"names": names, "position": f.q}))?;
        rec.write(
            cmd_ch,
            t,
            &json!({"vx": f.command[0], "vy": f.command[1], "wz": f.command[2]}),
        )?;
        let feet: Vec<serde_json::Value> = f
            .feet
            .iter()
            .zip(&foot_names)
            .map(|((p, force), name)| {
                json!({"link": name, "position": [p.x, p.y, p.z], "force": [force.x, force.y, force.z],
                       "in_contact": force.z > crate::sim::zmp::CONTACT_FORCE_N})
            })
            .collect();
        let bf = f.base_force;
        rec.write(
            contact_ch,
            t,
            &json!({"feet": feet, "base_force": [bf.x, bf.y, bf.z]}),
        )?;
        rec.write(
            zmp_ch,
            t,
            &json!({"phi": f.phi, "offset_x": f.zmp_offset[0], "offset_y": f.zmp_offset[1]}),
        )?;
        if let (Some(ch), Some(names)) = (active_ch, active)
            && let Some(name) = names.get(k)
        {
            rec.write(ch, t, &json!({ "policy": name }))?;
        }
    }
    rec.finish()
}
