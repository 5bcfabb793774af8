//! Training a locomotion policy on the env batch: PPO (either policy family), with the
//! Wasserstein motion prior of HWC-LoCo eq. (7, 9) trained alternately on retargeted
//! expert clips, an optional Lagrangian cost, and the env's terrain curriculum.
//!
//! Resumable exactly: every `checkpoint_every` iterations the learner, the discriminator,
//! the curves and the envs' terrain levels are saved, and every env is restarted from a
//! stream derived from (seed, epoch). A resumed run therefore needs no physics state to
//! continue bit-identically, and the cut episodes count as timeouts (bootstrapped).

pub mod curves;
pub mod selector;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::core::cancel::Interrupted;
use crate::env::locomotion::EnvShared;
use crate::env::vec_env::VecEnv;
use crate::learn::checkpoint;
use crate::learn::discriminator::{Discriminator, DiscriminatorConfig};
use crate::learn::lagrangian::{Lagrangian, LagrangianConfig};
use crate::learn::ppo::{Ppo, PpoConfig, Rollout};
pub use curves::CurveRow;

/// The motion prior: expert s^d rows and the discriminator's settings.
pub struct MotionPrior {
    pub config: DiscriminatorConfig,
    pub expert: Vec<f32>,
    pub dim: usize,
    /// Discriminator steps after each PPO rollout.
    pub updates_per_iteration: usize,
}

/// What a step costs, for the Lagrangian constraint E[cost] <= limit.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum CostSignal {
    /// The ZMP feasibility phi (eq. 12): distance of the ZMP from the support centre (m).
    ZmpPhi,
}

pub struct Constraint {
    pub signal: CostSignal,
    pub config: LagrangianConfig,
}

pub struct TrainSpec {
    pub shared: Arc<EnvShared>,
    pub envs: usize,
    pub iterations: u64,
    pub checkpoint_every: u64,
    pub ppo: PpoConfig,
    pub prior: Option<MotionPrior>,
    pub constraint: Option<Constraint>,
    /// A trained policy's directory (its `policy/`) to start from instead of fresh networks.
    pub init: Option<std::path::PathBuf>,
    pub seed: u64,
    pub threads: usize,
}

/// Where training keeps its checkpoints and how it reports.
pub struct Hooks<'a> {
    pub checkpoint_dir: &'a Path,
    pub cancel: &'a AtomicBool,
    pub progress: &'a (dyn Fn(u64, u64, &CurveRow) + Sync),
}

pub struct Trained {
    pub ppo: Ppo,
    pub discriminator: Option<Discriminator>,
    pub lagrangian: Option<Lagrangian>,
    pub curves: Vec<CurveRow>,
    /// The iteration a checkpoint was resumed from, if any.
    pub resumed_from: Option<u64>,
    /// Where this run's wall time went (the iterations it ran, not resumed ones).
    pub phases: PhaseTimes,
}

#[derive(Serialize, Deserialize)]
struct TrainerState {
    format: u32,
    iteration: u64,
    levels: Vec<usize>,
    curves: Vec<CurveRow>,
    lagrangian: Option<Lagrangian>,
}

fn checkpoint_name(iteration: u64) -> String {
    format!("iter_{iteration:07}")
}

/// The newest complete checkpoint in `dir` (one holding `marker`: checkpoints are written
/// under a temporary name, then renamed).
pub(crate) fn latest_checkpoint(dir: &Path, marker: &str) -> Option<(u64, PathBuf)> {
    let entries = std::fs::read_dir(dir).ok()?;
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let it = name.strip_prefix("iter_")?.parse::<u64>().ok()?;
            e.path().join(marker).is_file().then(|| (it, e.path()))
        })
        .max_by_key(|(it, _)| *it)
}

/// Writes a checkpoint for `iteration` with `write` into a temporary directory, renames it
/// into place, and removes the older ones (only the newest is needed to resume).
pub(crate) fn commit_checkpoint(
    dir: &Path,
    iteration: u64,
    write: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    let tmp = dir.join("incomplete");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    write(&tmp)?;
    let target = dir.join(checkpoint_name(iteration));
    if target.exists() {
        std::fs::remove_dir_all(&target)?;
    }
    std::fs::rename(&tmp, &target)?;
    for e in std::fs::read_dir(dir)?.filter_map(|e| e.ok()) {
        let p = e.path();
        if p != target && e.file_name().to_string_lossy().starts_with("iter_") {
            std::fs::remove_dir_all(&p).ok();
        }
    }
    Ok(())
}

fn save_checkpoint(
    dir: &Path,
    state: &TrainerState,
    ppo: &Ppo,
    disc: Option<&Discriminator>,
) -> Result<()> {
    commit_checkpoint(dir, state.iteration, |tmp| {
        checkpoint::save(ppo, &tmp.join("policy"))?;
        if let Some(d) = disc {
            d.save(&tmp.join("discriminator"), true)?;
        }
        crate::core::files::write(tmp.join("trainer.json"), serde_json::to_string(state)?)?;
        Ok(())
    })
}

/// Trains, resuming from the newest checkpoint in `hooks.checkpoint_dir` if there is one.
pub fn train(spec: &TrainSpec, hooks: &Hooks<'_>) -> Result<Trained> {
    let shared = &spec.shared;
    let every = spec.checkpoint_every.max(1);
    let mut vec = VecEnv::new(shared.clone(), spec.envs, spec.seed, spec.threads)?;
    let dt_scale = if shared.cfg.rewards.scale_by_dt {
        shared.control_dt()
    } else {
        1.0
    };
    let Learners {
        mut ppo,
        mut disc,
        mut state,
        resumed_from,
    } = match latest_checkpoint(hooks.checkpoint_dir, "trainer.json") {
        Some((it, dir)) => resume(spec, it, &dir)?,
        None => start_fresh(spec, &vec)?,
    };
    if ppo.cfg.mirror_loss > 0.0 {
        ppo.mirror = Some(shared.mirror()?);
    }
    let steps = ppo.cfg.steps_per_env;
    let mut restart_due = true;
    let mut timing = PhaseTimes::default();
    let started = std::time::Instant::now();
    while state.iteration < spec.iterations {
        let it = state.iteration;
        if it.is_multiple_of(every) && !restart_due {
            state.levels = vec.levels();
            save_checkpoint(hooks.checkpoint_dir, &state, &ppo, disc.as_ref())?;
            restart_due = true;
        }
        // Before a restart, which draws the episodes' first commands.
        vec.set_command_progress(command_progress(shared, &state.curves));
        if restart_due {
            vec.restart(spec.seed, it / every, Some(&state.levels))?;
            restart_due = false;
        }
        let mut row = CurveRow::new(it + 1);
        let ends_epoch = (it + 1).is_multiple_of(every);
        let Collected {
            mut ro,
            feats,
            costs,
            acc,
        } = collect_rollout(
            spec,
            hooks,
            (&mut ppo, &mut vec),
            disc.is_some(),
            ends_epoch,
            &mut timing,
        )?;
        let t1 = std::time::Instant::now();
        if let (Some(lag), Some(_)) = (state.lagrangian.as_mut(), spec.constraint.as_ref()) {
            constraint_step(lag, &costs, &mut ro, dt_scale, &mut row);
        }
        if let (Some(d), Some(prior)) = (disc.as_mut(), spec.prior.as_ref()) {
            motion_prior_step(d, prior, &feats, &mut ro, dt_scale, &mut row)?;
        }
        warn_non_finite(it + 1, &ro, shared.actor_dim, shared.critic_dim);
        let t2 = std::time::Instant::now();
        let last_values = ppo.values(&vec.critic_obs);
        let st = ppo.update(&ro, &last_values)?;
        timing.prior_s += (t2 - t1).as_secs_f64();
        timing.update_s += t2.elapsed().as_secs_f64();
        timing.iterations += 1;
        if (it + 1).is_multiple_of(10) {
            timing.log();
        }
        acc.finish(&mut row, &ro, &vec, (it + 1) * (steps * spec.envs) as u64);
        row.set_update(&st);
        (hooks.progress)(it + 1, spec.iterations, &row);
        state.curves.push(row);
        state.iteration += 1;
    }
    Ok(Trained {
        ppo,
        discriminator: disc,
        lagrangian: state.lagrangian,
        curves: state.curves,
        resumed_from,
        phases: PhaseTimes {
            loop_s: started.elapsed().as_secs_f64(),
            ..timing
        },
    })
}

/// The command curriculum's progress after the iterations in `curves` (0 where it is
/// off): a function of the curves, so a resumed run continues it exactly.
pub fn command_progress(shared: &EnvShared, curves: &[CurveRow]) -> f64 {
    let cc = &shared.cfg.commands.curriculum;
    if !cc.enabled {
        return 0.0;
    }
    curves
        .iter()
        .fold(0.0, |p, row| cc.advance(p, row.tracking_ratio))
}

/// What training carries from iteration to iteration.
struct Learners {
    ppo: Ppo,
    disc: Option<Discriminator>,
    state: TrainerState,
    resumed_from: Option<u64>,
}

/// The learners and the trainer state saved in checkpoint `dir`, of iteration `it`.
fn resume(spec: &TrainSpec, it: u64, dir: &Path) -> Result<Learners> {
    let text = std::fs::read_to_string(dir.join("trainer.json"))?;
    let state: TrainerState = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a trainer state", dir.display()))?;
    let ppo = checkpoint::load(&dir.join("policy"))?;
    let disc = match &spec.prior {
        Some(p) => Some(Discriminator::load(
            &dir.join("discriminator"),
            p.expert.clone(),
        )?),
        None => None,
    };
    tracing::info!("resuming from iteration {it} ({})", dir.display());
    Ok(Learners {
        ppo,
        disc,
        state,
        resumed_from: Some(it),
    })
}

/// Fresh learners: PPO warm-started from `spec.init` or new (its normalizers seeded with
/// the batch's first observations), a new discriminator and multiplier where configured,
/// and the envs' starting levels.
fn start_fresh(spec: &TrainSpec, vec: &VecEnv) -> Result<Learners> {
    let shared = &spec.shared;
    let (a_dim, c_dim, n) = (shared.actor_dim, shared.critic_dim, shared.dofs());
    let targets = spec
        .ppo
        .estimator
        .as_ref()
        .map(|_| shared.estimator_targets());
    let ppo = match &spec.init {
        Some(dir) => {
            let from = checkpoint::load(&dir.join("policy"))?;
            Ppo::warm_start(spec.ppo.clone(), from, (a_dim, c_dim, n), spec.seed)
                .with_context(|| format!("init {}", dir.display()))?
        }
        None => {
            let mut ppo = Ppo::with_targets(spec.ppo.clone(), a_dim, c_dim, n, targets, spec.seed)?;
            ppo.seed_normalizers(&vec.actor_obs, &vec.critic_obs);
            ppo
        }
    };
    let disc_seed = crate::core::seed::derive_seed(spec.seed, "discriminator");
    let disc = spec
        .prior
        .as_ref()
        .map(|p| Discriminator::new(p.config.clone(), p.dim, p.expert.clone(), disc_seed));
    let state = TrainerState {
        format: 1,
        iteration: 0,
        levels: vec.levels(),
        curves: Vec::new(),
        lagrangian: spec
            .constraint
            .as_ref()
            .map(|c| Lagrangian::new(c.config.clone())),
    };
    Ok(Learners {
        ppo,
        disc,
        state,
        resumed_from: None,
    })
}

/// One iteration's experience: the rollout, the motion features s^d (when a prior is
/// trained), the per-step costs and the curve statistics.
struct Collected {
    ro: Rollout,
    feats: Vec<f32>,
    costs: Vec<f64>,
    acc: curves::Accumulator,
}

/// Steps every env `steps_per_env` times with the policy, recording what PPO, the
/// constraint and the motion prior need. `ends_epoch`: the envs restart after this
/// iteration, so its last step is cut.
fn collect_rollout(
    spec: &TrainSpec,
    hooks: &Hooks<'_>,
    (ppo, vec): (&mut Ppo, &mut VecEnv),
    with_features: bool,
    ends_epoch: bool,
    timing: &mut PhaseTimes,
) -> Result<Collected> {
    let shared = &spec.shared;
    let (a_dim, c_dim, n) = (shared.actor_dim, shared.critic_dim, shared.dofs());
    let steps = ppo.cfg.steps_per_env;
    let mut ro = Rollout {
        envs: spec.envs,
        actor_obs: Vec::with_capacity(steps * spec.envs * a_dim),
        critic_obs: Vec::with_capacity(steps * spec.envs * c_dim),
        actions: Vec::with_capacity(steps * spec.envs * n),
        log_probs: Vec::with_capacity(steps * spec.envs),
        values: Vec::with_capacity(steps * spec.envs),
        rewards: Vec::with_capacity(steps * spec.envs),
        dones: Vec::with_capacity(steps * spec.envs),
        timeouts: Vec::with_capacity(steps * spec.envs),
    };
    let mut feats = Vec::new();
    let mut costs = Vec::new();
    let mut acc = curves::Accumulator::default();
    for t in 0..steps {
        if hooks.cancel.load(Ordering::SeqCst) {
            return Err(Interrupted.into());
        }
        let t0 = std::time::Instant::now();
        let (actions, log_probs) = ppo.act(&vec.actor_obs);
        ro.values.extend(ppo.values(&vec.critic_obs));
        let t1 = std::time::Instant::now();
        ro.actor_obs.extend_from_slice(&vec.actor_obs);
        ro.critic_obs.extend_from_slice(&vec.critic_obs);
        vec.step(&actions)?;
        timing.act_s += (t1 - t0).as_secs_f64();
        timing.env_s += t1.elapsed().as_secs_f64();
        ro.actions.extend(actions);
        ro.log_probs.extend(log_probs);
        // The last step of an epoch is cut by the restart: a timeout, bootstrapped.
        let cut = t + 1 == steps && ends_epoch;
        for (e, info) in vec.infos.iter().enumerate() {
            ro.rewards.push(info.reward as f32);
            ro.dones.push(info.done || cut);
            ro.timeouts.push(info.timeout || (cut && !info.done));
            costs.push(match spec.constraint.as_ref().map(|c| c.signal) {
                Some(CostSignal::ZmpPhi) => info.phi,
                None => 0.0,
            });
            acc.step(info, vec.envs[e].last_episode.as_ref());
        }
        if with_features {
            feats.extend(vec.motion_features());
        }
    }
    Ok(Collected {
        ro,
        feats,
        costs,
        acc,
    })
}

/// The constraint: r - lambda * c, then lambda follows the batch's mean cost.
fn constraint_step(
    lag: &mut Lagrangian,
    costs: &[f64],
    ro: &mut Rollout,
    dt_scale: f64,
    row: &mut CurveRow,
) {
    for (r, c) in ro.rewards.iter_mut().zip(costs) {
        *r = lag.apply(*r as f64, c * dt_scale) as f32;
    }
    let mean_cost = costs.iter().sum::<f64>() / costs.len().max(1) as f64;
    row.cost = Some(mean_cost);
    row.multiplier = Some(lag.update(mean_cost));
}

/// Wall time per phase of the training loop, for the log and `hwcpipe bench train`
/// (never in an artifact: it is a fact about the machine, not the result).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PhaseTimes {
    pub iterations: u64,
    /// The whole loop: the phases below, the rollout's bookkeeping and the checkpoints.
    pub loop_s: f64,
    /// The policy acting during the rollout: actions, log-probabilities and values.
    pub act_s: f64,
    /// The envs stepping: physics, observations, rewards, resets.
    pub env_s: f64,
    /// The constraint and the motion prior (style reward and discriminator update).
    pub prior_s: f64,
    /// The PPO update (with the estimator's).
    pub update_s: f64,
}

impl PhaseTimes {
    fn log(&self) {
        tracing::info!(
            "time so far: act {:.1} s, envs {:.1} s, prior {:.1} s, PPO update {:.1} s",
            self.act_s,
            self.env_s,
            self.prior_s,
            self.update_s
        );
    }
}

/// Adds the style reward lambda * f_d(s^d) (eq. 9) to the rollout and trains the critic.
///
/// WGAN critic outputs are defined only up to a constant, which drifts as it trains; a
/// raw f_d would add an arbitrary per-step bonus or toll that rewards living or dying.
/// The style reward is therefore centred on the batch's mean, keeping only which motion
/// looks more human.
fn motion_prior_step(
    d: &mut Discriminator,
    prior: &MotionPrior,
    feats: &[f32],
    ro: &mut Rollout,
    dt_scale: f64,
    row: &mut CurveRow,
) -> Result<()> {
    let scores = d.reward(feats);
    let live: Vec<usize> = (0..scores.len()).filter(|&k| !ro.dones[k]).collect();
    let mean = live.iter().map(|&k| scores[k] as f64).sum::<f64>() / live.len().max(1) as f64;
    for &k in &live {
        ro.rewards[k] += ((scores[k] as f64 - mean) * dt_scale) as f32;
    }
    row.style_score = Some(mean);
    let mut rows = Vec::with_capacity(live.len() * prior.dim);
    for &k in &live {
        rows.extend_from_slice(&feats[k * prior.dim..(k + 1) * prior.dim]);
    }
    d.push_policy(&rows);
    let mut w = 0.0;
    let mut gp = 0.0;
    let mut gn = 0.0;
    let u = prior.updates_per_iteration.max(1);
    for _ in 0..u {
        let s = d.update()?;
        w += s.wasserstein;
        gp += s.gradient_penalty;
        gn += s.grad_norm;
    }
    row.wasserstein = Some(w / u as f64);
    row.disc_gradient_penalty = Some(gp / u as f64);
    row.disc_grad_norm = Some(gn / u as f64);
    Ok(())
}

/// Says where a rollout holds non-finite numbers (which observation column, or the
/// reward), so a NaN-guard trip in the update that follows can be traced to its source.
fn warn_non_finite(iteration: u64, ro: &Rollout, a_dim: usize, c_dim: usize) {
    let first_bad = |v: &[f32], d: usize| {
        v.iter()
            .position(|x| !x.is_finite())
            .map(|i| (i % d.max(1), v.iter().filter(|x| !x.is_finite()).count()))
    };
    if let Some((col, n)) = first_bad(&ro.actor_obs, a_dim) {
        tracing::warn!(
            "iteration {iteration}: {n} non-finite actor observations (first in column {col})"
        );
    }
    if let Some((col, n)) = first_bad(&ro.critic_obs, c_dim) {
        tracing::warn!(
            "iteration {iteration}: {n} non-finite critic observations (first in column {col})"
        );
    }
    if let Some((_, n)) = first_bad(&ro.rewards, 1) {
        tracing::warn!("iteration {iteration}: {n} non-finite rewards");
    }
}
