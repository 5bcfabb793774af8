//! `hwcpipe rollout`: any controller (scripted `stand`, `hold`, `zero`, a trained policy
//! or the HWC-LoCo controller) on the locomotion env batch, with optional random pushes,
//! on any terrain.
//!
//! The batch is deterministic for any thread count (see `env::vec_env`), and statistics
//! are reduced in env order.

use anyhow::{Result, bail};
use serde::Serialize;

use super::agent::Agent;
use super::recording::record;
use crate::env::config::{Disturbances, DisturbedBodies, EnvConfig};
use crate::env::locomotion::EnvShared;
use crate::env::vec_env::VecEnv;
use crate::robot::spec::Robot;
use crate::sim::terrain::Terrain;
use crate::sim::world::SimOptions;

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
    /// The env settings; None: the controller's own (a trained policy's training env)
    /// with noise, randomization and disturbances off. Commands are zero for scripted
    /// controllers.
    pub env: Option<EnvConfig>,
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

/// Runs a controller on `opts.envs` envs for `opts.seconds`.
/// The env a rollout runs in: the one given, or the agent's own made quiet (no noise,
/// randomization, disturbances, kicks or random episode starts); scripted controllers
/// get zero commands (a policy follows the env's), no timeout falls inside the run, and
/// `push_n` adds a base disturbance redrawn at 1 Hz.
fn rollout_env(agent: &Agent, opts: &RolloutOptions) -> EnvConfig {
    let mut cfg = match &opts.env {
        Some(env) => env.clone(),
        None => {
            let mut env = agent.env_config().clone();
            env.noise.enabled = false;
            env.randomization.enabled = false;
            env.disturbances.enabled = false;
            env.kicks.interval_s = 0.0;
            env.init.random_episode_start = false;
            env
        }
    };
    if agent.is_scripted() {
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
            duration_s: None,
            bodies: DisturbedBodies::Base,
        };
    }
    cfg
}

pub fn rollout(robot: &Robot, mut agent: Agent, opts: &RolloutOptions) -> Result<RolloutReport> {
    let Some(ctl) = &robot.control else {
        bail!(
            "robot {} has no control settings (robot.toml) to roll out",
            robot.name
        );
    };
    if !(opts.seconds > 0.0 && opts.seconds.is_finite()) || opts.envs == 0 {
        bail!("need at least one env and a positive duration");
    }
    let cfg = rollout_env(&agent, opts);
    let (drive, gains) = agent.drive(ctl);
    let shared = EnvShared::new(
        robot.clone(),
        opts.terrain.clone(),
        cfg,
        opts.sim.clone(),
        drive,
        gains,
    )?;
    agent.check(&shared)?;
    let hz = 1.0 / shared.control_dt();
    let steps = (opts.seconds * hz).round() as u64;
    let mut batch = VecEnv::new(shared, opts.envs, opts.seed, opts.threads)?;
    let mut fell = vec![false; opts.envs];
    let (mut h_min, mut h_max, mut h_sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
    let (mut speed_sum, mut force_sum) = (0.0, 0.0);
    let (mut phi_sum, mut phi_max, mut phi_n) = (0.0, 0.0f64, 0u64);
    let mut frames = Vec::new();
    for t in 0..steps {
        let (actions, _) = agent.act(opts.envs, &batch.actor_obs, &batch.critic_obs)?;
        batch.step(&actions)?;
        agent.observe_step(&batch.infos);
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
        record(path, robot, &opts.terrain, hz, &frames, None)?;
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
