//! `kind = "train_policy"`: PPO on the locomotion env batch (HWC-LoCo 4.1 goal tracking
//! with the motion prior and the terrain curriculum; 4.2 recovery with the ZMP
//! constraint), either policy family, resumable from checkpoints.
//!
//! Outputs: `policy/` (the full training state, which `hwcpipe rollout --controller` and
//! `evaluate` load), `actor.onnx` (deterministic actor, normalizer folded in),
//! `discriminator/` (with a motion prior), `env.toml` (the env as trained), `curves.csv`
//! (one row per iteration; the same as TensorBoard events, `events.out.tfevents.curves`,
//! and live ones beside the stage's log) and `metrics.json`.

use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::env::config::EnvConfig;
use crate::env::locomotion::EnvShared;
use crate::env::start_states::StateTable;
use crate::learn::discriminator::DiscriminatorConfig;
use crate::learn::lagrangian::LagrangianConfig;
use crate::learn::ppo::PpoConfig;
use crate::pipeline::stage::{InputDecl, InputKind, Params, Stage, StageCtx, StageKind};
use crate::record::tfevents::LiveEvents;
use crate::robot::spec::Robot;
use crate::sim::world::{Drive, SimOptions};
use crate::train::{self, Constraint, CostSignal, CurveRow, Hooks, MotionPrior, TrainSpec};

pub struct TrainPolicyKind;

#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    GoalTracking,
    Recovery,
}

/// The env and learner presets a stage starts from before its own overrides.
#[derive(
    Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// HWC-LoCo: A.2 observations and rewards, Table 10 PPO; for `recovery`, the env is
    /// the uncertainty set (`EnvConfig::uncertainty_set`).
    #[default]
    Hwcloco,
    /// NFPO's URG task: unitree_rl_gym rewards and observations, NFPO Table S1 PPO; for
    /// `recovery`, the URG env under the uncertainty set (`EnvConfig::recovery_of`).
    Urg,
}

#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct TrainParams {
    /// `goal_tracking` (4.1) or `recovery` (4.2: the uncertainty set's env, ZMP constraint).
    role: Role,
    /// A robot under robots/.
    robot: String,
    /// A terrain under terrains/ (the curriculum's levels).
    #[serde(default = "default_terrain")]
    terrain: String,
    /// A `retarget` output: the expert clips of the motion prior. None: no prior.
    #[serde(default)]
    expert: Option<String>,
    /// An `uncertainty_set` output: its perturbation model replaces the env's, and its
    /// extreme states seed `init.from_dataset` of the extreme resets.
    #[serde(default)]
    uncertainty: Option<String>,
    /// The settings the tables below start from.
    #[serde(default)]
    preset: Preset,
    /// A `train_policy` output to start from: its networks and normalizers, with a fresh
    /// optimizer and this stage's settings (fine-tuning, e.g. recovery from goal tracking).
    #[serde(default)]
    init: Option<String>,
    /// Parallel envs of the batch.
    #[serde(default = "default_envs")]
    #[schemars(range(min = 1, max = crate::env::MAX_ENVS))]
    envs: usize,
    /// PPO iterations (each `ppo.steps_per_env` steps of every env).
    #[schemars(range(min = 1))]
    iterations: u64,
    /// Iterations between checkpoints (an interrupted run resumes from the newest).
    #[serde(default = "default_checkpoint_every")]
    #[schemars(range(min = 1))]
    checkpoint_every: u64,
    /// Discriminator steps per PPO iteration.
    #[serde(default = "default_disc_updates")]
    discriminator_updates: usize,
    // The four tables below override the preset's settings key by key (decoded against
    // it by `Params::decode_over`; declared here so the keys are known).
    /// Env settings over the preset's (observations, rewards, commands, noise,
    /// randomization, disturbances, initial states, terminations, curriculum).
    #[serde(default)]
    #[schemars(with = "Option<EnvConfig>")]
    env: Option<toml::Value>,
    /// PPO settings over the preset's (Table 10, or NFPO Table S1 with `urg`); a `policy`
    /// table replaces the preset's whole.
    #[serde(default)]
    #[allow(dead_code)]
    #[schemars(with = "Option<PpoConfig>")]
    ppo: Option<toml::Value>,
    /// The motion prior's WGAN-GP critic (with `expert`).
    #[serde(default)]
    #[allow(dead_code)]
    #[schemars(with = "Option<DiscriminatorConfig>")]
    discriminator: Option<toml::Value>,
    /// The ZMP constraint's Lagrange multiplier (eq. 12; on for `recovery`).
    #[serde(default)]
    #[schemars(with = "Option<LagrangianConfig>")]
    constraint: Option<toml::Value>,
}

fn default_terrain() -> String {
    "flat".into()
}
fn default_envs() -> usize {
    64
}
fn default_checkpoint_every() -> u64 {
    50
}
fn default_disc_updates() -> usize {
    1
}

/// HWC-LoCo eq. (12): the recovery policy keeps the ZMP near the support centre.
fn default_constraint() -> LagrangianConfig {
    LagrangianConfig {
        cost_limit: 0.05,
        learning_rate: 0.05,
        max_multiplier: 100.0,
        initial: 0.0,
    }
}

/// The value, or its errors added to `errors`.
fn take<T>(r: Result<T, Vec<Diagnostic>>, errors: &mut Vec<Diagnostic>) -> Option<T> {
    match r {
        Ok(v) => Some(v),
        Err(e) => {
            errors.extend(e);
            None
        }
    }
}

struct TrainPolicyStage {
    role: Role,
    robot: String,
    terrain: String,
    expert: Option<String>,
    uncertainty: Option<String>,
    init: Option<String>,
    envs: usize,
    iterations: u64,
    checkpoint_every: u64,
    discriminator_updates: usize,
    env: EnvConfig,
    ppo: PpoConfig,
    discriminator: DiscriminatorConfig,
    constraint: Option<LagrangianConfig>,
}

impl StageKind for TrainPolicyKind {
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        generator.subschema_for::<TrainParams>()
    }

    fn name(&self) -> &'static str {
        "train_policy"
    }

    fn summary(&self) -> &'static str {
        "trains a locomotion policy with PPO (goal tracking with the motion prior, or recovery under the ZMP constraint)"
    }

    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>> {
        let p: TrainParams = params.decode()?;
        let (env_base, ppo_base) = presets(&p);
        let mut errors = Vec::new();
        let env = params.decode_over("env", &env_base, &[]);
        let ppo = params.decode_over("ppo", &ppo_base, &["policy"]);
        let disc = params.decode_over("discriminator", &DiscriminatorConfig::default(), &[]);
        let constraint = match (p.role, &p.constraint) {
            (Role::Recovery, _) | (_, Some(_)) => {
                Some(params.decode_over("constraint", &default_constraint(), &[]))
            }
            _ => None,
        };
        check_uncertainty_overrides(&p, params, &mut errors);
        check_counts(&p, params, &mut errors);
        let env: Option<EnvConfig> = take(env, &mut errors);
        let ppo: Option<PpoConfig> = take(ppo, &mut errors);
        let disc: Option<DiscriminatorConfig> = take(disc, &mut errors);
        let constraint = constraint.map(|c| take(c, &mut errors));
        check_tables(
            params,
            (env.as_ref(), ppo.as_ref(), disc.as_ref()),
            &mut errors,
        );
        if let Some(ppo) = &ppo {
            check_minibatches(p.envs, ppo, params, &mut errors);
        }
        if let Some(env) = &env {
            check_control_rate(&p.robot, env, params, &mut errors);
        }
        if !errors.is_empty() {
            return Err(errors);
        }
        let (Some(env), Some(ppo), Some(discriminator)) = (env, ppo, disc) else {
            return Err(errors);
        };
        Ok(Box::new(TrainPolicyStage {
            role: p.role,
            robot: p.robot,
            terrain: p.terrain,
            expert: p.expert,
            uncertainty: p.uncertainty,
            init: p.init,
            envs: p.envs,
            iterations: p.iterations,
            checkpoint_every: p.checkpoint_every,
            discriminator_updates: p.discriminator_updates,
            env,
            ppo,
            discriminator,
            constraint: constraint.flatten(),
        }))
    }
}

/// `env.control_hz` must divide the robot's physics rate: checked here, against the
/// robot's files, so that `--dry-run` finds it (a robot that does not load is reported
/// where the inputs are resolved).
fn check_control_rate(
    robot: &str,
    env: &EnvConfig,
    params: &Params<'_>,
    errors: &mut Vec<Diagnostic>,
) {
    let Some(hz) = env.control_hz else {
        return;
    };
    if robot.starts_with('@') {
        return;
    }
    let Some(physics_hz) = crate::robot::spec::physics_hz(params.root, robot) else {
        return;
    };
    if let Err(why) = crate::env::locomotion::check_control_rate(hz, physics_hz, robot) {
        errors.push(params.error(
            &[Seg::Key("env".into()), Seg::Key("control_hz".into())],
            why,
        ));
    }
}

/// The env and PPO settings the stage's own tables override: the preset's, for the role.
fn presets(p: &TrainParams) -> (EnvConfig, PpoConfig) {
    match p.preset {
        Preset::Hwcloco if p.role == Role::Recovery => {
            (EnvConfig::uncertainty_set(), PpoConfig::default())
        }
        Preset::Hwcloco => (EnvConfig::default(), PpoConfig::default()),
        Preset::Urg if p.role == Role::Recovery => (
            EnvConfig::recovery_of(EnvConfig::urg(&p.robot)),
            PpoConfig::urg(),
        ),
        Preset::Urg => (EnvConfig::urg(&p.robot), PpoConfig::urg()),
    }
}

/// With an `uncertainty` input the perturbation model and the malicious commands are that
/// stage's: setting them here too would be silently replaced, so it is an error.
fn check_uncertainty_overrides(p: &TrainParams, params: &Params<'_>, errors: &mut Vec<Diagnostic>) {
    if p.uncertainty.is_some()
        && let Some(t) = p.env.as_ref().and_then(|e| e.as_table())
    {
        let malicious = t
            .get("commands")
            .and_then(|c| c.as_table())
            .is_some_and(|c| c.keys().any(|k| k.starts_with("malicious")));
        for key in crate::stages::uncertainty_set::PERTURBATION_KEYS {
            if t.contains_key(key) {
                errors.push(params.error(
                    &[Seg::Key("env".into()), Seg::Key(key.into())],
                    "the perturbation model comes from `uncertainty`; set it in that stage",
                ));
            }
        }
        if malicious {
            errors.push(params.error(
                &[Seg::Key("env".into()), Seg::Key("commands".into())],
                "malicious commands come from `uncertainty`; set them in that stage",
            ));
        }
    }
}

/// Envs, iterations and the checkpoint interval: at least one each.
fn check_counts(p: &TrainParams, params: &Params<'_>, errors: &mut Vec<Diagnostic>) {
    let mut need = |ok: bool, key: &str, msg: &str| {
        if !ok {
            errors.push(params.error(&[Seg::Key(key.into())], msg));
        }
    };
    need(p.envs >= 1, "envs", "need at least one env");
    need(
        p.iterations >= 1,
        "iterations",
        "need at least one iteration",
    );
    need(
        p.checkpoint_every >= 1,
        "checkpoint_every",
        "must be at least 1",
    );
}

/// Every slice of every minibatch gets at least one sample of the rollout.
fn check_minibatches(
    envs: usize,
    ppo: &PpoConfig,
    params: &Params<'_>,
    errors: &mut Vec<Diagnostic>,
) {
    let samples = envs.saturating_mul(ppo.steps_per_env);
    let rows = ppo.minibatches.saturating_mul(ppo.slices);
    if envs >= 1 && rows > samples {
        // At the slices when the stage wrote them, else at the minibatches.
        let wrote_slices = params
            .value
            .get("ppo")
            .and_then(|p| p.value.get("slices"))
            .is_some();
        let key = if wrote_slices {
            "slices"
        } else {
            "minibatches"
        };
        errors.push(params.error(
            &[Seg::Key("ppo".into()), Seg::Key(key.into())],
            format!(
                "{} minibatches of {} slices need at least {rows} samples per update; \
                 the rollout has envs x ppo.steps_per_env = {envs} x {} = {samples}",
                ppo.minibatches, ppo.slices, ppo.steps_per_env
            ),
        ));
    }
}

/// The decoded env, PPO (with its estimator) and discriminator tables' own checks, each
/// problem at its key under the stage.
fn check_tables(
    params: &Params<'_>,
    (env, ppo, disc): (
        Option<&EnvConfig>,
        Option<&PpoConfig>,
        Option<&DiscriminatorConfig>,
    ),
    errors: &mut Vec<Diagnostic>,
) {
    if let Some(e) = env {
        for (key, msg) in e.problems() {
            let mut k = vec![Seg::Key("env".into())];
            k.extend(key.into_iter().map(Seg::Key));
            errors.push(params.error(&k, msg));
        }
    }
    for (key, msg) in ppo.iter().flat_map(|p| p.problems()) {
        errors.push(params.error(&["ppo", key].map(|s| Seg::Key(s.into())), &msg));
    }
    for (key, msg) in disc.iter().flat_map(|d| d.problems()) {
        let k = ["discriminator", key].map(|s| Seg::Key(s.into()));
        errors.push(params.error(&k, &msg));
    }
    if let Some(est) = ppo.and_then(|p| p.estimator.as_ref()) {
        for (key, msg) in est.problems() {
            let k = ["ppo", "estimator", key].map(|s| Seg::Key(s.into()));
            errors.push(params.error(&k, &msg));
        }
    }
}

impl Stage for TrainPolicyStage {
    fn inputs(&self) -> Vec<InputDecl> {
        let mut v = vec![
            InputDecl::param("robot", &self.robot, super::ROBOT),
            InputDecl::param("terrain", &self.terrain, super::TERRAIN),
        ];
        let upstreams: [(&str, &Option<String>, &'static [&'static str]); 3] = [
            ("expert", &self.expert, &["retarget"]),
            ("uncertainty", &self.uncertainty, &["uncertainty_set"]),
            ("init", &self.init, &["train_policy"]),
        ];
        for (name, spec, from) in upstreams {
            if let Some(s) = spec {
                v.push(InputDecl::param(name, s, InputKind::Path).from(from));
            }
        }
        v
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let (robot, terrain) = super::robot_and_terrain(ctx)?;
        let prior = self.motion_prior(ctx, &robot)?;
        let (env, states) = self.env_and_start_states(ctx)?;
        let mut shared = EnvShared::new(
            robot.clone(),
            terrain,
            env.clone(),
            SimOptions::default(),
            Drive::Pd,
            None,
        )?;
        if let Some(states) = states {
            shared = EnvShared::with_start_states(shared, states)?;
        }
        let spec = TrainSpec {
            shared: shared.clone(),
            envs: self.envs,
            iterations: self.iterations,
            checkpoint_every: self.checkpoint_every,
            ppo: self.ppo.clone(),
            prior,
            constraint: self.constraint.clone().map(|config| Constraint {
                signal: CostSignal::ZmpPhi,
                config,
            }),
            init: match &self.init {
                Some(_) => Some(ctx.input("init")?.to_path_buf()),
                None => None,
            },
            seed: ctx.seed,
            threads: ctx.threads,
        };
        let trained = train_logged(ctx, &spec)?;
        if let Some(it) = trained.resumed_from {
            ctx.log(&format!("resumed from the checkpoint of iteration {it}"));
        }
        let out = &ctx.out_dir;
        crate::artifacts::policy::write(
            out,
            &trained.ppo,
            &env,
            trained.discriminator.as_ref(),
            &trained.curves,
        )?;
        let metrics = metrics(self, &robot.name, &shared, &trained);
        crate::core::files::write(
            out.join("metrics.json"),
            serde_json::to_string_pretty(&metrics)?,
        )?;
        Ok(())
    }
}

impl TrainPolicyStage {
    /// With `expert`: its clips as the discriminator's expert rows.
    fn motion_prior(&self, ctx: &StageCtx<'_>, robot: &Robot) -> Result<Option<MotionPrior>> {
        if self.expert.is_none() {
            return Ok(None);
        }
        let set = crate::artifacts::expert_clips::read(ctx.input("expert")?, robot)?;
        ctx.log(&format!(
            "motion prior: {} clips, {} frames of {} values",
            set.clips,
            set.frames(),
            set.dim
        ));
        Ok(Some(MotionPrior {
            config: self.discriminator.clone(),
            dim: set.dim,
            expert: set.rows,
            updates_per_iteration: self.discriminator_updates,
        }))
    }

    /// The env as trained: with `uncertainty`, under that set's perturbation model and
    /// with its extreme start states.
    fn env_and_start_states(&self, ctx: &StageCtx<'_>) -> Result<(EnvConfig, Option<StateTable>)> {
        let mut env = self.env.clone();
        if self.uncertainty.is_none() {
            return Ok((env, None));
        }
        let (model, states) = crate::artifacts::uncertainty_set::read(ctx.input("uncertainty")?)?;
        crate::stages::uncertainty_set::apply_perturbation(&mut env, &model);
        ctx.log(&format!(
            "uncertainty set: {} extreme start states",
            states.rows()
        ));
        Ok((env, Some(states)))
    }
}

/// Trains on the stage's thread pool, reporting each iteration to the progress bar and
/// live TensorBoard curves, and every tenth to the log.
fn train_logged(ctx: &StageCtx<'_>, spec: &TrainSpec) -> Result<train::Trained> {
    let started = std::time::Instant::now();
    // The log pools the episodes of the last 10 iterations: once a policy stands, few
    // episodes end in any one iteration (the curves keep the per-iteration figures).
    let window = std::sync::Mutex::new(EpisodeWindow::default());
    let window = || {
        window
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    };
    // Live curves for `tensorboard --logdir <store>/logs`, beside the stage's log.
    let live = LiveEvents::start(&ctx.log_path.with_extension(""));
    let progress = |done: u64, total: u64, row: &CurveRow| {
        window().push(row);
        let (step, values) = crate::train::curves::scalars(row);
        live.scalars(step, &values);
        ctx.set_progress(
            done,
            total,
            &format!("reward {:.3} r_T {:.3}", row.reward, row.task_reward),
        );
        if done.is_multiple_of(10) || done == total {
            ctx.log(&format!(
                "iteration {done}/{total}: reward {:.4}, r_T {:.4}, {}, level {:.2}, W {:.3}, \
                 kl {:.4}, {:.0} s",
                row.reward,
                row.task_reward,
                window().take(),
                row.terrain_level,
                row.wasserstein.unwrap_or(f64::NAN),
                row.kl,
                started.elapsed().as_secs_f64()
            ));
        }
    };
    let hooks = Hooks {
        checkpoint_dir: &ctx.checkpoint_dir,
        cancel: ctx.cancel,
        progress: &progress,
    };
    let trained = ctx.pool()?.install(|| train::train(spec, &hooks))?;
    // One machine-readable line for `hwcpipe bench train`, after the human ones.
    ctx.log(&format!(
        "{PHASES_PREFIX}{}",
        serde_json::to_string(&trained.phases)?
    ));
    Ok(trained)
}

/// The stage log's line of phase times (`hwcpipe bench train` reads it).
pub const PHASES_PREFIX: &str = "wall time by phase (s): ";

/// Means over the last tenth of the iterations (at least one).
fn metrics(
    stage: &TrainPolicyStage,
    robot: &str,
    shared: &EnvShared,
    trained: &train::Trained,
) -> serde_json::Value {
    let rows = &trained.curves;
    let tail = &rows[rows.len() - (rows.len() / 10).max(1).min(rows.len())..];
    let mean = |f: &dyn Fn(&CurveRow) -> Option<f64>| {
        let v: Vec<f64> = tail.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let first = |f: &dyn Fn(&CurveRow) -> Option<f64>| rows.iter().find_map(f);
    let mut m = json!({
        "role": stage.role,
        "robot": robot,
        "terrain": shared.terrain.name,
        "policy_family": if trained.ppo.model.actor.is_flow() { "flow" } else { "gaussian" },
        "envs": stage.envs,
        "iterations": rows.len(),
        "samples": rows.last().map_or(0, |r| r.samples),
        "actor_obs": shared.actor_dim,
        "critic_obs": shared.critic_dim,
        "actions": shared.dofs(),
        "final_reward": mean(&|r| Some(r.reward)),
        "final_task_reward": mean(&|r| Some(r.task_reward)),
        "first_task_reward": first(&|r| Some(r.task_reward)),
        "final_episode_s": mean(&|r| r.episode_s),
        "final_fall_rate": mean(&|r| r.fall_rate),
        "final_tracking_ratio": mean(&|r| r.tracking_ratio),
        "final_terrain_level": mean(&|r| Some(r.terrain_level)),
        "final_wasserstein": mean(&|r| r.wasserstein),
        "first_wasserstein": first(&|r| r.wasserstein),
        "final_disc_grad_norm": mean(&|r| r.disc_grad_norm),
        "final_zmp_cost": mean(&|r| r.cost),
        "final_multiplier": mean(&|r| r.multiplier),
        "first_estimator_mse": first(&|r| r.estimator_mse),
        "final_estimator_mse": mean(&|r| r.estimator_mse),
        "nan_trips": trained.ppo.nan_trips_total,
        "nan_resets": rows.iter().map(|r| r.nan_resets).sum::<u64>(),
    });
    // Only where it is on, so that other stages' metrics stay as they were.
    if shared.cfg.commands.curriculum.enabled {
        m["final_command_progress"] = json!(train::command_progress(shared, rows));
    }
    m
}

/// Episodes that ended over the iterations since the log last printed them.
#[derive(Default)]
struct EpisodeWindow {
    iterations: u64,
    episodes: u64,
    falls: f64,
    seconds: f64,
    tracking: f64,
    tracked: u64,
}

impl EpisodeWindow {
    fn push(&mut self, row: &CurveRow) {
        self.iterations += 1;
        let n = row.episodes;
        self.episodes += n;
        self.falls += row.fall_rate.unwrap_or(0.0) * n as f64;
        self.seconds += row.episode_s.unwrap_or(0.0) * n as f64;
        if let Some(t) = row.tracking_ratio {
            self.tracking += t * n as f64;
            self.tracked += n;
        }
    }

    /// The summary for the log, and a fresh window.
    fn take(&mut self) -> String {
        let w = std::mem::take(self);
        if w.episodes == 0 {
            return format!("no episode ended in {} iterations", w.iterations);
        }
        let n = w.episodes as f64;
        let tracking = if w.tracked > 0 {
            format!("{:.2}", w.tracking / w.tracked as f64)
        } else {
            "n/a".into()
        };
        let noun = if w.episodes == 1 {
            "episode"
        } else {
            "episodes"
        };
        format!(
            "{} {noun} ended in {} iterations: {:.2} s, falls {:.2}, tracking {tracking}",
            w.episodes,
            w.iterations,
            w.seconds / n,
            w.falls / n
        )
    }
}
