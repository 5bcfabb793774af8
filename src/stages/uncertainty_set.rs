//! `kind = "uncertainty_set"`: the extreme-case uncertainty set of HWC-LoCo 4.2 / A.4 as
//! an artifact. The perturbation model (forces and torques on every body, Table 7 noise
//! on proprioception and PD gains, malicious 5 Hz commands, Table 8 randomization) is
//! `EnvConfig::uncertainty_set` with the stage's `[env]` overrides; the goal-tracking
//! policy runs under it and the states it passes through are split, as in A.4's
//! "Extreme-Case Analysis", into extreme ones (the `pre_fall_s` before a fall, and
//! near-falls: roll or pitch beyond `near_fall` of the termination limits) and normal
//! ones (every `normal_every`-th other state).
//!
//! Outputs: `states.safetensors` (tensors `extreme` and `normal`, rows of
//! `env::start_states::columns`), `perturbation.toml` (the env as collected: the model a
//! recovery stage trains under), `stats.json` (per base column and set: mean, std,
//! percentiles and a shared-bin histogram; A.4 Figures 5 and 6) and `metrics.json`.

use std::collections::VecDeque;

use anyhow::Result;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::artifacts::{controller, uncertainty_set};
use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::env::config::EnvConfig;
use crate::env::locomotion::EnvShared;
use crate::env::start_states::{self, BASE_COLUMNS, StateTable};
use crate::env::vec_env::VecEnv;
use crate::eval::Agent;
use crate::pipeline::stage::{InputDecl, InputKind, Params, Stage, StageCtx, StageKind};
use crate::sim::world::SimOptions;

pub struct UncertaintySetKind;

#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct SetParams {
    robot: String,
    /// A `train_policy` output (the goal-tracking policy that is perturbed).
    policy: String,
    #[serde(default = "default_terrain")]
    terrain: String,
    #[serde(default = "default_envs")]
    #[schemars(range(min = 1, max = crate::env::MAX_ENVS))]
    envs: usize,
    /// Simulated seconds per env.
    #[serde(default = "default_seconds")]
    seconds: f64,
    /// States this long before a fall are extreme.
    #[serde(default = "default_pre_fall")]
    pre_fall_s: f64,
    /// Roll or pitch beyond this share of the termination limit is a near-fall.
    #[serde(default = "default_near_fall")]
    near_fall: f64,
    /// One normal state kept per this many control steps.
    #[serde(default = "default_normal_every")]
    normal_every: u64,
    #[serde(default)]
    #[allow(dead_code)] // decoded over the preset by `decode_over`
    #[schemars(with = "Option<crate::env::config::EnvConfig>")]
    env: Option<toml::Value>,
}

fn default_terrain() -> String {
    "flat".into()
}
fn default_envs() -> usize {
    64
}
fn default_seconds() -> f64 {
    20.0
}
fn default_pre_fall() -> f64 {
    0.5
}
fn default_near_fall() -> f64 {
    0.6
}
fn default_normal_every() -> u64 {
    10
}

/// The perturbation model the states are collected under: the recovery env without
/// its extreme starts (the point is to find where perturbations take a normal start).
fn collection_preset() -> EnvConfig {
    let mut c = EnvConfig::uncertainty_set();
    c.init.extreme_probability = 0.0;
    c
}

struct UncertaintySetStage {
    p: SetParams,
    env: EnvConfig,
}

impl StageKind for UncertaintySetKind {
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        generator.subschema_for::<SetParams>()
    }

    fn name(&self) -> &'static str {
        "uncertainty_set"
    }

    fn summary(&self) -> &'static str {
        "collects the extreme-case uncertainty set: states before falls and near-falls of a policy under the perturbation model"
    }

    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>> {
        let p: SetParams = params.decode()?;
        let env = params.decode_over("env", &collection_preset(), &[]);
        let mut errors = Vec::new();
        let mut need = |ok: bool, key: &str, msg: &str| {
            if !ok {
                errors.push(params.error(&[Seg::Key(key.into())], msg));
            }
        };
        need(p.envs >= 1, "envs", "need at least one env");
        need(
            p.seconds.is_finite() && p.seconds > 0.0,
            "seconds",
            "must be a positive duration (s)",
        );
        need(
            p.pre_fall_s.is_finite() && p.pre_fall_s > 0.0,
            "pre_fall_s",
            "must be a positive duration (s)",
        );
        need(
            p.near_fall > 0.0 && p.near_fall <= 1.0,
            "near_fall",
            "a share of the termination limits lies in (0, 1]",
        );
        need(p.normal_every >= 1, "normal_every", "must be at least 1");
        let env = match env {
            Ok(e) => Some(e),
            Err(e) => {
                errors.extend(e);
                None
            }
        };
        if let Some(e) = &env {
            for (key, msg) in e.problems() {
                let mut k = vec![Seg::Key("env".into())];
                k.extend(key.into_iter().map(Seg::Key));
                errors.push(params.error(&k, msg));
            }
        }
        match env {
            Some(env) if errors.is_empty() => Ok(Box::new(UncertaintySetStage { p, env })),
            _ => Err(errors),
        }
    }
}

impl Stage for UncertaintySetStage {
    fn inputs(&self) -> Vec<InputDecl> {
        vec![
            InputDecl::param("robot", &self.p.robot, super::ROBOT),
            InputDecl::param("terrain", &self.p.terrain, super::TERRAIN),
            InputDecl::param("policy", &self.p.policy, InputKind::Path).from(&["train_policy"]),
        ]
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let (robot, terrain) = super::robot_and_terrain(ctx)?;
        let mut agent = controller::load(&self.p.policy, Some(ctx.input("policy")?))?;
        let env = perturbed(agent.env_config(), &self.env);
        let ctl = robot
            .control
            .clone()
            .ok_or_else(|| anyhow::anyhow!("robot {} has no control settings", robot.name))?;
        let (drive, gains) = agent.drive(&ctl);
        let shared = EnvShared::new(
            robot.clone(),
            terrain,
            env.clone(),
            SimOptions::default(),
            drive,
            gains,
        )?;
        agent.check(&shared)?;
        let c = ctx
            .pool()?
            .install(|| collect(&shared, &mut agent, &self.p, ctx))?;
        let out = &ctx.out_dir;
        let stats = stats(&c);
        uncertainty_set::write(out, &c.extreme, &c.normal, &env, &stats)?;
        let mut metrics = json!({
            "robot": robot.name,
            "envs": self.p.envs,
            "seconds": self.p.seconds,
            "episodes": c.episodes,
            "falls": c.falls,
            "fall_rate": c.falls as f64 / c.episodes.max(1) as f64,
            "falls_per_env_minute": c.falls as f64 / (self.p.envs as f64 * self.p.seconds / 60.0),
            "pre_fall_states": c.pre_fall,
            "near_fall_states": c.near_fall,
            "extreme_states": c.extreme.rows(),
            "normal_states": c.normal.rows(),
            "nan_resets": c.nan,
        });
        for col in &stats.columns {
            for (set, s) in [("extreme", &col.extreme), ("normal", &col.normal)] {
                metrics[format!("{set}.{}.mean", col.name)] = json!(s.mean);
                metrics[format!("{set}.{}.std", col.name)] = json!(s.std);
            }
        }
        crate::core::files::write(
            out.join("metrics.json"),
            serde_json::to_string_pretty(&metrics)?,
        )?;
        ctx.log(&format!(
            "uncertainty set: {} extreme states ({} before falls, {} near-falls), {} normal; \
             {} falls in {} episodes",
            c.extreme.rows(),
            c.pre_fall,
            c.near_fall,
            c.normal.rows(),
            c.falls,
            c.episodes
        ));
        Ok(())
    }
}

/// The policy's own env (observation layout, commands, rewards) under the perturbation
/// model of `model`, with the model's starts and terminations.
pub fn perturbed(policy_env: &EnvConfig, model: &EnvConfig) -> EnvConfig {
    let mut e = policy_env.clone();
    apply_perturbation(&mut e, model);
    e.init = model.init.clone();
    e.terminations = model.terminations.clone();
    e
}

/// The keys of an env that make up a perturbation model.
pub const PERTURBATION_KEYS: [&str; 3] = ["disturbances", "noise", "randomization"];

/// Puts `model`'s perturbations into `env`: disturbances, noise, randomization and the
/// malicious commands.
pub fn apply_perturbation(env: &mut EnvConfig, model: &EnvConfig) {
    env.disturbances = model.disturbances.clone();
    env.noise = model.noise.clone();
    env.randomization = model.randomization.clone();
    env.commands.malicious = model.commands.malicious;
    env.commands.malicious_hz = model.commands.malicious_hz;
    env.commands.malicious_after_progress = model.commands.malicious_after_progress;
}

struct Collected {
    extreme: StateTable,
    normal: StateTable,
    pre_fall: usize,
    near_fall: usize,
    falls: u64,
    episodes: u64,
    nan: u64,
}

/// A state waiting in an env's window: its row, whether it was a near-fall, and the
/// step it was taken at.
struct Pending {
    row: Vec<f32>,
    near: bool,
    step: u64,
}

fn collect(
    shared: &std::sync::Arc<EnvShared>,
    agent: &mut Agent,
    p: &SetParams,
    ctx: &StageCtx<'_>,
) -> Result<Collected> {
    let hz = 1.0 / shared.control_dt();
    let steps = (p.seconds * hz).round().max(1.0) as u64;
    let window = (p.pre_fall_s * hz).round().max(1.0) as usize;
    let cols = start_states::columns(&shared.robot.model.dof_names());
    let mut c = Collected {
        extreme: StateTable::new(cols.clone()),
        normal: StateTable::new(cols),
        pre_fall: 0,
        near_fall: 0,
        falls: 0,
        episodes: 0,
        nan: 0,
    };
    let term = &shared.cfg.terminations;
    let (max_roll, max_pitch) = (p.near_fall * term.max_roll, p.near_fall * term.max_pitch);
    let mut batch = VecEnv::new(shared.clone(), p.envs, ctx.seed, ctx.threads)?;
    let n = batch.len();
    let mut pending: Vec<VecDeque<Pending>> = (0..n).map(|_| VecDeque::new()).collect();
    // A state leaving the window without a fall behind it: extreme if it was a
    // near-fall, otherwise a normal sample on the schedule.
    let settle = |c: &mut Collected, s: Pending| {
        if s.near {
            c.near_fall += 1;
            c.extreme.values.extend(s.row);
        } else if s.step.is_multiple_of(p.normal_every) {
            c.normal.values.extend(s.row);
        }
    };
    for t in 0..steps {
        if ctx.cancel.load(std::sync::atomic::Ordering::SeqCst) {
            return Err(crate::core::cancel::Interrupted.into());
        }
        for (e, env) in batch.envs.iter().enumerate() {
            let st = env.start_state(shared);
            let mut row = Vec::with_capacity(start_states::row_len(st.q.len()));
            st.write_row(&mut row);
            let near = st.roll.abs() > max_roll || st.pitch.abs() > max_pitch;
            pending[e].push_back(Pending { row, near, step: t });
            if pending[e].len() > window
                && let Some(old) = pending[e].pop_front()
            {
                settle(&mut c, old);
            }
        }
        let (actions, _) = agent.act(n, &batch.actor_obs, &batch.critic_obs)?;
        batch.step(&actions)?;
        agent.observe_step(&batch.infos);
        for (e, info) in batch.infos.iter().enumerate() {
            if !info.done {
                continue;
            }
            c.episodes += 1;
            c.nan += info.nan as u64;
            if info.fell && !info.nan {
                c.falls += 1;
                for s in pending[e].drain(..) {
                    c.pre_fall += 1;
                    c.extreme.values.extend(s.row);
                }
            } else {
                for s in pending[e].drain(..) {
                    settle(&mut c, s);
                }
            }
        }
        if (t + 1).is_multiple_of(50) || t + 1 == steps {
            ctx.set_progress(
                t + 1,
                steps,
                &format!("{} falls, {} extreme states", c.falls, c.extreme.rows()),
            );
        }
    }
    // Episodes still running at the end count as episodes; their states settle.
    c.episodes += n as u64;
    for q in pending.iter_mut() {
        for s in q.drain(..) {
            settle(&mut c, s);
        }
    }
    Ok(c)
}

#[derive(Serialize)]
struct Summary {
    mean: f64,
    std: f64,
    p5: f64,
    p50: f64,
    p95: f64,
    /// Counts per bin of the column's shared `bins` edges.
    histogram: Vec<u64>,
}

#[derive(Serialize)]
struct ColumnStats {
    name: String,
    /// Bin edges shared by both sets (so the two histograms overlay).
    bins: Vec<f64>,
    extreme: Summary,
    normal: Summary,
}

#[derive(Serialize)]
struct Stats {
    extreme_rows: usize,
    normal_rows: usize,
    columns: Vec<ColumnStats>,
}

const BINS: usize = 24;

fn summary(mut v: Vec<f64>, edges: &[f64]) -> Summary {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n.max(1) as f64;
    let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n.max(1) as f64).sqrt();
    let pct = |q: f64| {
        if n == 0 {
            f64::NAN
        } else {
            v[((n - 1) as f64 * q).round() as usize]
        }
    };
    let mut histogram = vec![0u64; edges.len().saturating_sub(1)];
    let (lo, hi) = (edges[0], edges[edges.len() - 1]);
    let width = (hi - lo) / histogram.len().max(1) as f64;
    for x in &v {
        let b = if width > 0.0 {
            (((x - lo) / width) as usize).min(histogram.len() - 1)
        } else {
            0
        };
        histogram[b] += 1;
    }
    Summary {
        mean,
        std,
        p5: pct(0.05),
        p50: pct(0.5),
        p95: pct(0.95),
        histogram,
    }
}

/// The base columns' distributions, extreme against normal; joint blocks are summarised
/// by their norms (`|q - q_mean|` would need a reference; `|qd|` is what A.4 plots).
fn stats(c: &Collected) -> Stats {
    let mut columns = Vec::new();
    let mut add = |name: String, ex: Vec<f64>, no: Vec<f64>| {
        let all = ex.iter().chain(&no).copied();
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let (lo, hi) = if lo.is_finite() {
            (lo, hi.max(lo + 1e-9))
        } else {
            (0.0, 1.0)
        };
        let edges: Vec<f64> = (0..=BINS)
            .map(|i| lo + (hi - lo) * i as f64 / BINS as f64)
            .collect();
        columns.push(ColumnStats {
            name,
            extreme: summary(ex, &edges),
            normal: summary(no, &edges),
            bins: edges,
        });
    };
    for (k, name) in BASE_COLUMNS.iter().enumerate() {
        let ex = c.extreme.column(k).map(|v| v as f64).collect();
        let no = c.normal.column(k).map(|v| v as f64).collect();
        add(name.to_string(), ex, no);
    }
    let dofs = (c.extreme.width() - BASE_COLUMNS.len()) / 2;
    let qd_norm = |t: &StateTable| -> Vec<f64> {
        (0..t.rows())
            .map(|i| {
                let r = &t.row(i)[BASE_COLUMNS.len() + dofs..];
                r.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt()
            })
            .collect()
    };
    add(
        "joint_speed".into(),
        qd_norm(&c.extreme),
        qd_norm(&c.normal),
    );
    Stats {
        extreme_rows: c.extreme.rows(),
        normal_rows: c.normal.rows(),
        columns,
    }
}
