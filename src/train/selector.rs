//! The high-level selector (HWC-LoCo 4.3, Algorithm 1): Double DQN over {goal tracking,
//! recovery} with both low-level policies frozen, on the same observation they see, with
//! the reward of eq. (13): r_T minus the switch penalty minus alpha at a termination.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::env::locomotion::EnvShared;
use crate::env::vec_env::VecEnv;
use crate::learn::dqn::{Dqn, DqnConfig};
use crate::learn::ppo::Ppo;
use crate::pipeline::stage::Interrupted;

/// Index of each option in the selector's output.
pub const GOAL_TRACKING: usize = 0;
pub const RECOVERY: usize = 1;

pub struct SelectorSpec {
    pub shared: Arc<EnvShared>,
    pub envs: usize,
    /// Control steps of the whole batch.
    pub steps: u64,
    pub dqn: DqnConfig,
    /// Weight of the termination indicator in eq. (13).
    pub alpha: f64,
    /// Gradient steps per batch step.
    pub updates_per_step: usize,
    pub seed: u64,
    pub threads: usize,
}

/// Batch steps per curve row.
pub const SELECTOR_ROW_STEPS: u64 = 100;

/// One row per `SELECTOR_ROW_STEPS` batch steps.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct SelectorRow {
    pub step: u64,
    /// Mean eq. (13) reward per env step (before the switch penalty).
    pub reward: f64,
    pub task_reward: f64,
    /// Fraction of env steps in which the recovery policy acted.
    pub recovery_fraction: f64,
    /// Falls per env step.
    pub fall_rate: f64,
    pub epsilon: f64,
    pub td_loss: Option<f64>,
}

/// The selector's input: the actor observation as the goal-tracking policy normalizes it
/// (raw joint velocities after a hard push reach the hundreds and blew up the Q-values).
pub fn selector_obs(goal: &Ppo, obs: &[f32]) -> Vec<f32> {
    let mut v = obs.to_vec();
    goal.obs_norm.apply(&mut v);
    v
}

/// Both low-level actions for a batch, and the per-env pick.
pub fn pick_actions(
    goal: &Ppo,
    recovery: &Ppo,
    obs: &[f32],
    choice: &[usize],
    dofs: usize,
) -> Vec<f32> {
    let a = goal.act_deterministic(obs);
    let b = recovery.act_deterministic(obs);
    let mut out = Vec::with_capacity(a.len());
    for (e, c) in choice.iter().enumerate() {
        let src = if *c == RECOVERY { &b } else { &a };
        out.extend_from_slice(&src[e * dofs..(e + 1) * dofs]);
    }
    out
}

pub fn train_selector(
    spec: &SelectorSpec,
    goal: &Ppo,
    recovery: &Ppo,
    cancel: &AtomicBool,
    progress: &(dyn Fn(u64, u64, &SelectorRow) + Sync),
) -> Result<(Dqn, Vec<SelectorRow>)> {
    let shared = &spec.shared;
    let (n, a_dim, dofs) = (spec.envs, shared.actor_dim, shared.dofs());
    let mut vec = VecEnv::new(shared.clone(), n, spec.seed, spec.threads)?;
    let mut cfg = spec.dqn.clone();
    cfg.actions = 2;
    let mut dqn = Dqn::new(
        cfg,
        a_dim,
        crate::pipeline::hash::derive_seed(spec.seed, "selector"),
    );
    let mut previous: Vec<Option<usize>> = vec![None; n];
    let every = SELECTOR_ROW_STEPS;
    let mut rows = Vec::new();
    let mut row = SelectorRow::default();
    let (mut loss_sum, mut loss_n, mut count) = (0.0, 0u64, 0u64);
    for t in 0..spec.steps {
        if cancel.load(Ordering::SeqCst) {
            return Err(Interrupted.into());
        }
        let obs = vec.actor_obs.clone();
        let sobs = selector_obs(goal, &obs);
        let choice = dqn.select(&sobs, true);
        let actions = pick_actions(goal, recovery, &obs, &choice, dofs);
        vec.step(&actions)?;
        let next = selector_obs(goal, &vec.actor_obs);
        for e in 0..n {
            let info = &vec.infos[e];
            let fell = info.fell || info.nan;
            let r = info.task_reward - if fell { spec.alpha } else { 0.0 };
            dqn.push(
                &sobs[e * a_dim..(e + 1) * a_dim],
                choice[e],
                r,
                previous[e],
                &next[e * a_dim..(e + 1) * a_dim],
                fell,
            );
            previous[e] = if info.done { None } else { Some(choice[e]) };
            if info.done {
                dqn.end_episode();
            }
            row.reward += r;
            row.task_reward += info.task_reward;
            row.recovery_fraction += (choice[e] == RECOVERY) as u64 as f64;
            row.fall_rate += fell as u64 as f64;
            count += 1;
        }
        for _ in 0..spec.updates_per_step.max(1) {
            if let Some(l) = dqn.learn()? {
                loss_sum += l;
                loss_n += 1;
            }
        }
        if (t + 1).is_multiple_of(every) || t + 1 == spec.steps {
            let c = count.max(1) as f64;
            row.step = t + 1;
            row.reward /= c;
            row.task_reward /= c;
            row.recovery_fraction /= c;
            row.fall_rate /= c;
            row.epsilon = dqn.epsilon;
            row.td_loss = (loss_n > 0).then(|| loss_sum / loss_n as f64);
            progress(t + 1, spec.steps, &row);
            rows.push(std::mem::take(&mut row));
            (loss_sum, loss_n, count) = (0.0, 0, 0);
        }
    }
    Ok((dqn, rows))
}
