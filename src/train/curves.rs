//! Training curves: one row per PPO iteration, written as CSV. Only quantities that are a
//! function of the inputs and seed go in (no wall time), so the file hashes stably.

use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::env::locomotion::{EpisodeStats, StepInfo};
use crate::env::vec_env::VecEnv;
use crate::learn::ppo::{Rollout, UpdateStats};
use crate::record::tfevents::{Clock, EventWriter};

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CurveRow {
    pub iteration: u64,
    /// Env steps so far (all envs).
    pub samples: u64,
    /// Mean reward per env step as PPO saw it (env terms, style, constraint).
    pub reward: f64,
    /// Mean task reward r_T per step (A.2; unscaled, at most 1 per term).
    pub task_reward: f64,
    /// Episodes that ended this iteration, and how many of them by a fall.
    pub episodes: u64,
    pub fall_rate: Option<f64>,
    /// Mean length of the episodes that ended (s).
    pub episode_s: Option<f64>,
    /// Mean of (v . v_cmd) / |v_cmd|^2 over those episodes.
    pub tracking_ratio: Option<f64>,
    /// Mean terrain level of the batch.
    pub terrain_level: f64,
    /// Mean lambda * f_d on the policy's motion (before centring).
    pub style_score: Option<f64>,
    /// E_expert f_d - E_policy f_d: the critic's Wasserstein estimate (falls as the policy's
    /// motion approaches the expert's).
    pub wasserstein: Option<f64>,
    pub disc_gradient_penalty: Option<f64>,
    pub disc_grad_norm: Option<f64>,
    pub cost: Option<f64>,
    pub multiplier: Option<f64>,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub kl: f64,
    pub learning_rate: f64,
    pub grad_norm: f64,
    /// The estimator's explicit-feature MSE (base velocity, ZMP features).
    pub estimator_mse: Option<f64>,
    pub nan_trips: u64,
    pub nan_resets: u64,
}

impl CurveRow {
    pub fn new(iteration: u64) -> CurveRow {
        CurveRow {
            iteration,
            ..Default::default()
        }
    }

    pub fn set_update(&mut self, s: &UpdateStats) {
        self.policy_loss = s.policy_loss;
        self.value_loss = s.value_loss;
        self.entropy = s.entropy;
        self.kl = s.kl;
        self.learning_rate = s.learning_rate;
        self.grad_norm = s.grad_norm;
        self.estimator_mse = s.estimator_mse;
        self.nan_trips = s.nan_trips;
    }
}

/// Sums over one rollout.
#[derive(Default)]
pub struct Accumulator {
    task_sum: f64,
    steps: u64,
    episodes: u64,
    falls: u64,
    ep_steps: u64,
    track_sum: f64,
    track_n: u64,
    nan_resets: u64,
}

impl Accumulator {
    pub fn step(&mut self, info: &StepInfo, last: Option<&EpisodeStats>) {
        self.task_sum += info.task_reward;
        self.steps += 1;
        self.nan_resets += info.nan as u64;
        if info.done {
            self.episodes += 1;
            self.falls += info.fell as u64;
            if let Some(ep) = last {
                self.ep_steps += ep.steps;
                if let Some(r) = ep.tracking_ratio {
                    self.track_sum += r;
                    self.track_n += 1;
                }
            }
        }
    }

    pub fn finish(&self, row: &mut CurveRow, ro: &Rollout, vec: &VecEnv, samples: u64) {
        let per = |v: f64, n: u64| (n > 0).then(|| v / n as f64);
        row.samples = samples;
        row.reward =
            ro.rewards.iter().map(|r| *r as f64).sum::<f64>() / ro.rewards.len().max(1) as f64;
        row.task_reward = self.task_sum / self.steps.max(1) as f64;
        row.episodes = self.episodes;
        row.fall_rate = per(self.falls as f64, self.episodes);
        row.episode_s = per(
            self.ep_steps as f64 * vec.shared.control_dt(),
            self.episodes,
        );
        row.tracking_ratio = per(self.track_sum, self.track_n);
        let levels = vec.levels();
        row.terrain_level = levels.iter().sum::<usize>() as f64 / levels.len().max(1) as f64;
        row.nan_resets = self.nan_resets;
    }
}

/// Writes the rows as CSV (empty cells where a value is undefined).
pub fn write_csv(path: &Path, rows: &[CurveRow]) -> Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    for r in rows {
        w.serialize(r)?;
    }
    w.flush()?;
    Ok(())
}

/// The TensorBoard section of a curve column.
fn group_of(field: &str) -> &'static str {
    match field {
        "style_score" | "wasserstein" | "disc_gradient_penalty" | "disc_grad_norm" => {
            "motion_prior"
        }
        "cost" | "multiplier" => "constraint",
        "estimator_mse" => "estimator",
        "policy_loss" | "value_loss" | "entropy" | "kl" | "learning_rate" | "grad_norm"
        | "nan_trips" => "ppo",
        _ => "rollout",
    }
}

/// A row as TensorBoard scalars at its iteration (the CSV's columns, `group/column`).
pub fn scalars(row: &CurveRow) -> (u64, Vec<(String, f64)>) {
    (
        row.iteration,
        crate::record::tfevents::row_scalars(row, &["iteration"], &group_of),
    )
}

/// Writes the rows as a TensorBoard event file in `dir`, with no wall time so the file
/// hashes stably (`tensorboard --logdir` on a stage's output shows its curves).
pub fn write_tfevents(dir: &Path, rows: &[CurveRow]) -> Result<()> {
    let mut w = EventWriter::create(dir, "curves", Clock::Zero)?;
    for row in rows {
        let (step, values) = scalars(row);
        w.scalars(step, &values)?;
    }
    Ok(())
}

/// Reads a curves CSV back (for reports).
pub fn read_csv(path: &Path) -> Result<Vec<CurveRow>> {
    let mut r = csv::Reader::from_path(path)?;
    let mut out = Vec::new();
    for row in r.deserialize() {
        out.push(row?);
    }
    Ok(out)
}
