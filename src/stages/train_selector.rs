//! `kind = "train_selector"`: the Double-DQN selector over a frozen goal-tracking and a
//! frozen recovery policy (HWC-LoCo Algorithm 1, Table 4, eq. 13), trained in the env of
//! one of the two (`env_of`: the goal-tracking policy's by default, or the recovery
//! policy's, the uncertainty set of 4.2) with the stage's own `env` keys over it (the
//! official selector trains under its own kicks: fragment `selector_kicks`).
//!
//! Outputs a controller that `evaluate` and `hwcpipe rollout --controller` load:
//! `controller.json`, `selector/` (Q-network and settings), `goal_tracking/` and
//! `recovery/` (copies of the two policies with their env files), `curves.csv` (the
//! same as TensorBoard events, `events.out.tfevents.curves`; live ones go beside the
//! stage's log) and `metrics.json`.

use anyhow::{Result, anyhow};
use schemars::JsonSchema;
use serde::Deserialize;
use serde_json::json;

use crate::artifacts::{controller, policy};
use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::env::config::EnvConfig;
use crate::learn::dqn::DqnConfig;
use crate::pipeline::stage::{InputDecl, InputKind, Params, Stage, StageCtx, StageKind};
use crate::record::tfevents::{Clock, EventWriter, LiveEvents};
use crate::sim::world::{Drive, SimOptions};
use crate::train::selector::{SELECTOR_ROW_STEPS, SelectorRow, SelectorSpec, train_selector};

pub struct TrainSelectorKind;

#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct SelectorParams {
    robot: String,
    /// `@stage` of a train_policy output, or the path of an exported policy (e.g.
    /// `models/quickstart/goal_tracking`).
    goal_tracking: String,
    /// As `goal_tracking`.
    recovery: String,
    #[serde(default = "default_terrain")]
    terrain: String,
    #[serde(default = "default_envs")]
    #[schemars(range(min = 1, max = crate::env::MAX_ENVS))]
    envs: usize,
    /// Control steps of the batch.
    steps: u64,
    /// eq. (13)'s termination weight (the paper sweeps 0, 20, 50, 200).
    #[serde(default = "default_alpha")]
    alpha: f64,
    #[serde(default = "default_updates")]
    updates_per_step: usize,
    /// Batch steps between checkpoints (an interrupted run resumes from the newest).
    #[serde(default = "default_checkpoint_every")]
    checkpoint_every: u64,
    #[serde(default)]
    #[allow(dead_code)] // decoded against Table 4 by `decode_over`
    #[schemars(with = "Option<DqnConfig>")]
    dqn: Option<toml::Value>,
    /// Whose env the selector trains in.
    #[serde(default)]
    env_of: EnvOf,
    /// Env keys over that policy's env (checked at load against the env's schema).
    #[serde(default)]
    #[schemars(with = "Option<EnvConfig>")]
    env: Option<toml::Value>,
}

/// The goal-tracking policy's env by default, as the official selector trains in a
/// walking env with its own kicks. In the recovery policy's (the uncertainty set's
/// perturbations, half the starts extreme) both policies fare alike on ordinary states;
/// the quickstart's selector trained there used recovery for 44 % of the flat-ground
/// steps. In the goal-tracking env the share depends on the seed (0-100 %:
/// docs/results.md, The selector).
#[derive(Clone, Copy, Debug, Default, Deserialize, JsonSchema, PartialEq)]
#[serde(rename_all = "snake_case")]
enum EnvOf {
    #[default]
    GoalTracking,
    Recovery,
}

fn default_terrain() -> String {
    "flat".into()
}
fn default_envs() -> usize {
    64
}
fn default_alpha() -> f64 {
    50.0
}
fn default_updates() -> usize {
    1
}
fn default_checkpoint_every() -> u64 {
    1000
}

struct TrainSelectorStage {
    p: SelectorParams,
    dqn: DqnConfig,
}

impl StageKind for TrainSelectorKind {
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        generator.subschema_for::<SelectorParams>()
    }

    fn name(&self) -> &'static str {
        "train_selector"
    }

    fn summary(&self) -> &'static str {
        "trains the Double-DQN selector between a goal-tracking and a recovery policy; outputs the controller"
    }

    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>> {
        let p: SelectorParams = params.decode()?;
        let dqn = params.decode_over("dqn", &DqnConfig::default(), &[])?;
        // The env keys are applied at run time, over the chosen policy's env; decoding
        // them over the defaults here reports a bad key with its file and line.
        params.decode_over("env", &EnvConfig::default(), &[])?;
        let mut errors = Vec::new();
        let mut need = |ok: bool, key: &str, msg: &str| {
            if !ok {
                errors.push(params.error(&[Seg::Key(key.into())], msg));
            }
        };
        need(p.envs >= 1, "envs", "need at least one env");
        need(p.steps >= 1, "steps", "need at least one step");

        need(
            p.alpha.is_finite() && p.alpha >= 0.0,
            "alpha",
            "must be finite and non-negative",
        );
        for (key, msg) in dqn.problems() {
            errors.push(params.error(&["dqn", key].map(|s| Seg::Key(s.into())), &msg));
        }
        if !errors.is_empty() {
            return Err(errors);
        }
        Ok(Box::new(TrainSelectorStage { p, dqn }))
    }
}

impl Stage for TrainSelectorStage {
    fn inputs(&self) -> Vec<InputDecl> {
        vec![
            InputDecl::param("robot", &self.p.robot, super::ROBOT),
            InputDecl::param("terrain", &self.p.terrain, super::TERRAIN),
            InputDecl::param("goal_tracking", &self.p.goal_tracking, InputKind::Path)
                .from(&["train_policy"]),
            InputDecl::param("recovery", &self.p.recovery, InputKind::Path).from(&["train_policy"]),
        ]
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let (robot, terrain) = super::robot_and_terrain(ctx)?;
        let (goal_dir, rec_dir) = (ctx.input("goal_tracking")?, ctx.input("recovery")?);
        let policy::TrainedPolicy {
            ppo: goal,
            env: goal_env,
        } = policy::read(goal_dir)?;
        let policy::TrainedPolicy {
            ppo: recovery,
            env: rec_env,
        } = policy::read(rec_dir)?;
        let base = match self.p.env_of {
            EnvOf::GoalTracking => goal_env,
            EnvOf::Recovery => rec_env,
        };
        let env = env_over(&base, self.p.env.as_ref())?;
        if goal.obs_norm.dim() != recovery.obs_norm.dim() || goal.act_dim != recovery.act_dim {
            return Err(anyhow!(
                "the goal-tracking policy ({} obs, {} actions) and the recovery policy ({} obs, {} \
                 actions) do not act on the same env",
                goal.obs_norm.dim(),
                goal.act_dim,
                recovery.obs_norm.dim(),
                recovery.act_dim
            ));
        }
        let shared = crate::env::locomotion::EnvShared::new(
            robot.clone(),
            terrain,
            env,
            SimOptions::default(),
            Drive::Pd,
            None,
        )?;
        let spec = SelectorSpec {
            shared,
            envs: self.p.envs,
            steps: self.p.steps,
            dqn: self.dqn.clone(),
            alpha: self.p.alpha,
            updates_per_step: self.p.updates_per_step,
            seed: ctx.seed,
            threads: ctx.threads,
            checkpoint_every: self.p.checkpoint_every,
        };
        let live = LiveEvents::start(&ctx.log_path.with_extension(""));
        let progress = |done: u64, total: u64, row: &SelectorRow| {
            ctx.set_progress(done, total, "selector");
            let (step, values) = row.scalars();
            live.scalars(step, &values);
            // A line per tenth of the run (and the last) in the stage log.
            let tenth = (total / 10).max(1);
            if done / tenth != done.saturating_sub(SELECTOR_ROW_STEPS) / tenth || done == total {
                ctx.log(&format!(
                    "step {done}/{total}: r_T {:.4}, recovery {:.1} %, falls/step {:.4}, epsilon {:.3}, TD loss {}",
                    row.task_reward,
                    100.0 * row.recovery_fraction,
                    row.fall_rate,
                    row.epsilon,
                    row.td_loss.map_or("-".to_string(), |l| format!("{l:.4}")),
                ));
            }
        };
        let (dqn, rows) = ctx.pool()?.install(|| {
            train_selector(
                &spec,
                &goal,
                &recovery,
                &ctx.checkpoint_dir,
                ctx.cancel,
                &progress,
            )
        })?;
        let out = &ctx.out_dir;
        controller::write(out, &dqn, goal_dir, rec_dir, &robot.name, self.p.alpha)?;
        let mut w = csv::Writer::from_path(out.join("curves.csv"))?;
        for r in &rows {
            w.serialize(r)?;
        }
        w.flush()?;
        let mut events = EventWriter::create(out, "curves", Clock::Zero)?;
        for r in &rows {
            let (step, values) = r.scalars();
            events.scalars(step, &values)?;
        }
        let tail = &rows[rows.len() - (rows.len() / 10).max(1).min(rows.len())..];
        let mean = |f: &dyn Fn(&SelectorRow) -> f64| {
            tail.iter().map(f).sum::<f64>() / tail.len().max(1) as f64
        };
        crate::core::files::write(
            out.join("metrics.json"),
            serde_json::to_string_pretty(&json!({
                "steps": self.p.steps, "envs": self.p.envs, "alpha": self.p.alpha,
                "final_reward": mean(&|r| r.reward),
                "final_task_reward": mean(&|r| r.task_reward),
                "final_recovery_fraction": mean(&|r| r.recovery_fraction),
                "final_fall_rate": mean(&|r| r.fall_rate),
                "final_epsilon": rows.last().map_or(0.0, |r| r.epsilon),
            }))?,
        )?;
        Ok(())
    }
}

/// `over` (a TOML table of env keys) merged into `base`, tables key by key.
fn env_over(base: &EnvConfig, over: Option<&toml::Value>) -> Result<EnvConfig> {
    let Some(over) = over else {
        return Ok(base.clone());
    };
    let mut v = toml::Value::try_from(base)?;
    merge(&mut v, over);
    v.try_into()
        .map_err(|e| anyhow!("the selector's env keys over the policy's env: {e}"))
}

fn merge(into: &mut toml::Value, over: &toml::Value) {
    match (into, over) {
        (toml::Value::Table(a), toml::Value::Table(b)) => {
            for (k, v) in b {
                match a.get_mut(k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        a.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (slot, v) => *slot = v.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_keys_go_over_the_policys_env_table_by_table() {
        let mut base = EnvConfig::default();
        base.kicks.max_speed = 0.7;
        base.episode_s = 20.0;
        let over: toml::Value =
            toml::from_str("episode_s = 50.0\n[kicks]\ninterval_s = 6.0\n").expect("toml");
        let env = env_over(&base, Some(&over)).expect("merge");
        assert_eq!(env.episode_s, 50.0);
        assert_eq!(env.kicks.interval_s, 6.0);
        assert_eq!(
            env.kicks.max_speed, 0.7,
            "a key not given keeps the policy's value"
        );
        let bad: toml::Value = toml::from_str("episode_s = \"long\"").expect("toml");
        assert!(env_over(&base, Some(&bad)).is_err());
    }
}
