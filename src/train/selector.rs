//! The high-level selector (HWC-LoCo 4.3, Algorithm 1): Double DQN over {goal tracking,
//! recovery} with both low-level policies frozen, on the same observation they see, with
//! the reward of eq. (13): r_T minus the switch penalty minus alpha at a termination.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::core::cancel::Interrupted;
use crate::env::locomotion::{EnvShared, StepInfo};
use crate::env::vec_env::VecEnv;
use crate::learn::dqn::{Dqn, DqnConfig};
use crate::learn::ppo::Ppo;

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
    /// Batch steps between checkpoints (rounded up to whole curve rows; 0: none). At each,
    /// as in policy training, every env restarts from a stream of (seed, epoch), so a
    /// resumed run continues bit-identically without any physics state.
    pub checkpoint_every: u64,
}

#[derive(Serialize, Deserialize)]
struct SelectorCheckpoint {
    format: u32,
    step: u64,
    rows: Vec<SelectorRow>,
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

impl SelectorRow {
    /// The row as TensorBoard scalars at its batch step.
    pub fn scalars(&self) -> (u64, Vec<(String, f64)>) {
        let group = |f: &str| match f {
            "epsilon" | "td_loss" => "dqn",
            _ => "rollout",
        };
        (
            self.step,
            crate::record::tfevents::row_scalars(self, &["step"], &group),
        )
    }
}

/// Values the selector reads per env: the actor observation and the previous choice.
pub fn selector_dim(actor_dim: usize) -> usize {
    actor_dim + 1
}

/// The selector's input per env, as the official selector builds it: the actor
/// observation as the goal-tracking policy normalizes it (raw joint velocities after a
/// hard push reach the hundreds and blew up the Q-values), then the previous choice
/// (-1 at an episode's start, else the option's index). With the previous choice in the
/// state, the switch penalty is a function of the state and staying can be learned.
pub fn selector_obs(goal: &Ppo, obs: &[f32], previous: &[Option<usize>]) -> Vec<f32> {
    let mut v = obs.to_vec();
    goal.obs_norm.apply(&mut v);
    let a_dim = v.len() / previous.len().max(1);
    let mut out = Vec::with_capacity(previous.len() * selector_dim(a_dim));
    for (row, p) in v.chunks_exact(a_dim.max(1)).zip(previous) {
        out.extend_from_slice(row);
        out.push(p.map_or(-1.0, |c| c as f32));
    }
    out
}

/// Both low-level actions for a batch, and the per-env pick.
pub fn pick_actions(
    goal: &Ppo,
    recovery: &Ppo,
    obs: &[f32],
    choice: &[usize],
    dofs: usize,
) -> Vec<f32> {
    // The two policies are independent: one each per thread of the stage's pool (each
    // gives the same numbers on any thread).
    let (a, b) = rayon::join(
        || goal.act_deterministic(obs),
        || recovery.act_deterministic(obs),
    );
    let mut out = Vec::with_capacity(a.len());
    for (e, c) in choice.iter().enumerate() {
        let src = if *c == RECOVERY { &b } else { &a };
        out.extend_from_slice(&src[e * dofs..(e + 1) * dofs]);
    }
    out
}

/// Trains the selector, resuming from the newest checkpoint in `checkpoint_dir`.
pub fn train_selector(
    spec: &SelectorSpec,
    goal: &Ppo,
    recovery: &Ppo,
    checkpoint_dir: &Path,
    cancel: &AtomicBool,
    progress: &(dyn Fn(u64, u64, &SelectorRow) + Sync),
) -> Result<(Dqn, Vec<SelectorRow>)> {
    let shared = &spec.shared;
    let (n, a_dim, dofs) = (spec.envs, shared.actor_dim, shared.dofs());
    let mut vec = VecEnv::new(shared.clone(), n, spec.seed, spec.threads)?;
    let every = SELECTOR_ROW_STEPS;
    let ckpt_every = spec.checkpoint_every.div_ceil(every) * every;
    let (mut dqn, mut rows, start) = match super::latest_checkpoint(checkpoint_dir, "selector.json")
    {
        Some((step, dir)) => {
            let path = dir.join("selector.json");
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let c: SelectorCheckpoint = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a selector checkpoint", path.display()))?;
            anyhow::ensure!(
                c.format == 1 && c.step == step,
                "{}: unknown format",
                path.display()
            );
            tracing::info!("resuming the selector from step {step} ({})", dir.display());
            (Dqn::load_training(&dir.join("dqn"))?, c.rows, step)
        }
        None => {
            let mut cfg = spec.dqn.clone();
            cfg.actions = 2;
            let seed = crate::core::seed::derive_seed(spec.seed, "selector");
            (Dqn::new(cfg, selector_dim(a_dim), seed), Vec::new(), 0)
        }
    };
    let mut previous: Vec<Option<usize>> = vec![None; n];
    let mut row = SelectorRow::default();
    let (mut loss_sum, mut loss_n, mut count) = (0.0, 0u64, 0u64);
    let mut restart_due = start > 0;
    for t in start..spec.steps {
        if cancel.load(Ordering::SeqCst) {
            return Err(Interrupted.into());
        }
        if ckpt_every > 0 && t > 0 && t.is_multiple_of(ckpt_every) {
            if !restart_due {
                super::commit_checkpoint(checkpoint_dir, t, |tmp| {
                    dqn.save_training(&tmp.join("dqn"))?;
                    let c = SelectorCheckpoint {
                        format: 1,
                        step: t,
                        rows: rows.clone(),
                    };
                    crate::core::files::write(
                        tmp.join("selector.json"),
                        serde_json::to_string(&c)?,
                    )?;
                    Ok(())
                })?;
            }
            vec.restart(spec.seed, t / ckpt_every, None)?;
            previous = vec![None; n];
            restart_due = false;
        }
        let obs = vec.actor_obs.clone();
        let sobs = selector_obs(goal, &obs, &previous);
        let choice = dqn.select(&sobs, true);
        let actions = pick_actions(goal, recovery, &obs, &choice, dofs);
        vec.step(&actions)?;
        let before = std::mem::take(&mut previous);
        previous = vec
            .infos
            .iter()
            .zip(&choice)
            .map(|(info, c)| (!info.done).then_some(*c))
            .collect();
        let next = selector_obs(goal, &vec.actor_obs, &previous);
        let step = BatchStep {
            infos: &vec.infos,
            sobs: &sobs,
            next: &next,
            choice: &choice,
            before: &before,
        };
        count += store_transitions(&mut dqn, &step, spec.alpha, &mut row);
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

/// One batch step of the selector's MDP: what the envs reported, the selector inputs
/// before and after, the choices made and the choices before them.
struct BatchStep<'a> {
    infos: &'a [StepInfo],
    sobs: &'a [f32],
    next: &'a [f32],
    choice: &'a [usize],
    before: &'a [Option<usize>],
}

/// Stores each env's transition with eq. (13)'s reward (r_T, less alpha at a fall; the
/// replay adds the switch penalty) and adds it to the curve row; returns the env steps.
fn store_transitions(dqn: &mut Dqn, b: &BatchStep<'_>, alpha: f64, row: &mut SelectorRow) -> u64 {
    let d = b.sobs.len() / b.infos.len().max(1);
    for (e, info) in b.infos.iter().enumerate() {
        let fell = info.fell || info.nan;
        let r = info.task_reward - if fell { alpha } else { 0.0 };
        let s = &b.sobs[e * d..(e + 1) * d];
        let s2 = bootstrap_state(info, s, &b.next[e * d..(e + 1) * d]);
        dqn.push(s, b.choice[e], r, b.before[e], s2, fell);
        if info.done {
            dqn.end_episode();
        }
        row.reward += r;
        row.task_reward += info.task_reward;
        row.recovery_fraction += (b.choice[e] == RECOVERY) as u64 as f64;
        row.fall_rate += fell as u64 as f64;
    }
    b.infos.len() as u64
}

/// The state a transition bootstraps from. After a timeout the env has already reset, so
/// `next` is the next episode's first state; the episode did not end in the MDP, so it
/// bootstraps through the state it was in (as PPO's timeout bootstrap does). After a fall
/// nothing is bootstrapped (`done`), and otherwise `next` is the true successor.
fn bootstrap_state<'a>(info: &StepInfo, s: &'a [f32], next: &'a [f32]) -> &'a [f32] {
    if info.timeout && !info.fell { s } else { next }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_timeout_bootstraps_through_its_own_state_not_the_reset_one() {
        let (s, next) = ([1.0f32, 2.0], [9.0f32, 9.0]);
        let mut info = StepInfo::default();
        assert_eq!(bootstrap_state(&info, &s, &next), &next);
        info.done = true;
        info.timeout = true;
        assert_eq!(bootstrap_state(&info, &s, &next), &s);
        info.timeout = false;
        info.fell = true;
        assert_eq!(bootstrap_state(&info, &s, &next), &next);
    }
}
