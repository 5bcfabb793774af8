//! `kind = "evaluate"`: controllers side by side on terrains x command speeds and under
//! impulse pushes while standing (HWC-LoCo Tables 2 and 3), several evaluation seeds.
//!
//! Outputs: `metrics.json` (`<controller>.<terrain>_<speed>.<metric>` and
//! `<controller>.push_<direction>.success_rate`, means and `_std` over seeds),
//! `tables.md`, `tables.csv`, and `recordings/<controller>_<scenario>.mcap` (env 0 of the
//! first seed, with the active policy on its own channel) with the same episode as a
//! `.csv` timeline (the switch timeline of Figure 8); a selector's alpha goes in the
//! metrics as `<controller>.selector_alpha`.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Result, bail};
use schemars::JsonSchema;
use serde::Deserialize;

use crate::artifacts::controller;
use crate::core::cancel::Interrupted;
use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::eval::tables::{self, Cell};
use crate::eval::{
    self, EvalOptions, Perturbation, PushKind, PushSpec, Scenario, ScenarioResult, Speed,
};
use crate::motion::features::ExpertSet;
use crate::pipeline::stage::{InputDecl, InputKind, Params, Stage, StageCtx, StageKind};
use crate::robot::spec;
use crate::sim::terrain::{self, Terrain};

pub struct EvaluateKind;

#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct EvalParams {
    robot: String,
    /// Label -> `stand`, `hold`, `zero`, `@stage` (a trained policy or controller) or
    /// the path of one exported with `hwcpipe export` (e.g. `models/quickstart/hwcloco`),
    /// so that a new evaluation scores a committed controller without retraining it.
    controllers: BTreeMap<String, String>,
    /// A `retarget` output, for human-likeness.
    #[serde(default)]
    expert: Option<String>,
    #[serde(default = "default_envs")]
    #[schemars(range(min = 1, max = crate::env::MAX_ENVS))]
    envs: usize,
    #[serde(default = "default_seconds")]
    seconds: f64,
    #[serde(default = "default_seeds")]
    seeds: usize,
    #[serde(default = "default_terrains")]
    terrains: Vec<String>,
    #[serde(default = "default_speeds")]
    speeds: Vec<Speed>,
    #[serde(default = "default_pushes")]
    pushes: Vec<PushKind>,
    #[serde(default)]
    push: PushSpec,
    /// The robot changed from the one the policy trained on (one control step of latency,
    /// every body 15 % lighter or heavier, motors at 0.8), each walked at the forward
    /// speed on `push_terrain`.
    #[serde(default)]
    perturbations: Vec<Perturbation>,
    /// At a straight command (the forward speed and the perturbed walks), steer as
    /// legged_gym's heading mode does: w_z = 0.5 x the error from the start heading,
    /// within +- 0.5 rad/s, so that a straight command stays straight.
    #[serde(default)]
    hold_heading: bool,
    /// `as_trained`: each controller's own domain randomization, drawn per episode;
    /// `nominal`: the robot as described (randomization off), so that the perturbed walks
    /// change one thing each.
    #[serde(default)]
    dynamics: eval::Dynamics,
    /// Where the pushes and the perturbed walks happen.
    #[serde(default = "default_push_terrain")]
    push_terrain: String,
    #[serde(default = "default_record")]
    record: bool,
}

fn default_envs() -> usize {
    32
}
fn default_seconds() -> f64 {
    12.0
}
fn default_seeds() -> usize {
    3
}
fn default_terrains() -> Vec<String> {
    ["flat", "obstacles", "slopes", "stairs"]
        .map(String::from)
        .to_vec()
}
fn default_speeds() -> Vec<Speed> {
    vec![Speed::Low, Speed::High]
}
fn default_pushes() -> Vec<PushKind> {
    vec![
        PushKind::Front,
        PushKind::Back,
        PushKind::Side,
        PushKind::Spin,
    ]
}
fn default_push_terrain() -> String {
    "flat".into()
}
fn default_record() -> bool {
    true
}

struct EvaluateStage {
    p: EvalParams,
}

impl StageKind for EvaluateKind {
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        generator.subschema_for::<EvalParams>()
    }

    fn name(&self) -> &'static str {
        "evaluate"
    }

    fn summary(&self) -> &'static str {
        "evaluates controllers on terrains x speeds and under pushes: success, tracking, human-likeness"
    }

    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>> {
        let p: EvalParams = params.decode()?;
        let mut errors = Vec::new();
        let mut need = |ok: bool, key: &str, msg: &str| {
            if !ok {
                errors.push(params.error(&[Seg::Key(key.into())], msg));
            }
        };
        need(
            !p.controllers.is_empty(),
            "controllers",
            "name at least one controller",
        );
        need(p.envs >= 1, "envs", "need at least one env");
        need(p.seeds >= 1, "seeds", "need at least one seed");
        need(
            (!p.terrains.is_empty() && !p.speeds.is_empty())
                || !p.pushes.is_empty()
                || !p.perturbations.is_empty(),
            "terrains",
            "no scenario to evaluate: name a terrain and a speed, a push or a perturbation",
        );
        need(
            p.seconds > 0.0 && p.seconds.is_finite(),
            "seconds",
            "must be a positive duration (s)",
        );
        let ps = &p.push;
        need(
            [
                ps.force_n,
                ps.torque_nm,
                ps.duration_s,
                ps.every_s,
                ps.first_s,
            ]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
                && ps.duration_s > 0.0,
            "push",
            "push magnitudes and times must be finite and non-negative, the duration positive",
        );
        for (label, spec) in &p.controllers {
            if spec.is_empty() {
                errors.push(params.error(
                    &[Seg::Key("controllers".into()), Seg::Key(label.clone())],
                    format!(
                        "empty controller ({}, @stage of a trained policy or controller, or \
                         the path of an exported one)",
                        controller::SCRIPTED.join(", ")
                    ),
                ));
            }
            if !label
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                errors.push(params.error(
                    &[Seg::Key("controllers".into()), Seg::Key(label.clone())],
                    "labels are letters, digits, `_` and `-` (they name files and metrics)",
                ));
            }
        }
        if !errors.is_empty() {
            return Err(errors);
        }
        Ok(Box::new(EvaluateStage { p }))
    }
}

/// A scripted controller (no input); anything else is a stage output or a path.
fn is_scripted(spec: &str) -> bool {
    controller::SCRIPTED.contains(&spec)
}

impl EvaluateStage {
    fn terrain_names(&self) -> Vec<String> {
        let mut v = self.p.terrains.clone();
        let on_push_terrain = !self.p.pushes.is_empty() || !self.p.perturbations.is_empty();
        if on_push_terrain && !v.contains(&self.p.push_terrain) {
            v.push(self.p.push_terrain.clone());
        }
        v
    }
}

impl Stage for EvaluateStage {
    fn inputs(&self) -> Vec<InputDecl> {
        let mut v = vec![InputDecl::param("robot", &self.p.robot, super::ROBOT)];
        for (i, t) in self.terrain_names().iter().enumerate() {
            let key = if i < self.p.terrains.len() {
                vec![Seg::Key("terrains".into()), Seg::Index(i)]
            } else {
                vec![Seg::Key("push_terrain".into())]
            };
            v.push(InputDecl {
                name: format!("terrain_{t}"),
                spec: t.clone(),
                key,
                kind: super::TERRAIN,
                from: &[],
            });
        }
        for (label, spec) in &self.p.controllers {
            if !is_scripted(spec) {
                v.push(InputDecl {
                    name: format!("controller_{label}"),
                    spec: spec.clone(),
                    key: vec![Seg::Key("controllers".into()), Seg::Key(label.clone())],
                    kind: InputKind::Path,
                    from: &["train_policy", "train_selector"],
                });
            }
        }
        if let Some(e) = &self.p.expert {
            v.push(InputDecl::param("expert", e, InputKind::Path).from(&["retarget"]));
        }
        v
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let p = &self.p;
        let robot = spec::load_robot_input(ctx.input("robot")?)?;
        if robot.control.is_none() {
            bail!("robot {} has no control settings", robot.name);
        }
        let expert = match &p.expert {
            Some(_) => Some(crate::artifacts::expert_clips::read(
                ctx.input("expert")?,
                &robot,
            )?),
            None => None,
        };
        let terrains = self.terrains(ctx)?;
        let scenarios = self.scenarios(&terrains);
        let rec_dir = ctx.out_dir.join("recordings");
        if p.record {
            std::fs::create_dir_all(&rec_dir)?;
        }
        let episodes = Episodes {
            robot: &robot,
            expert: expert.as_ref(),
            scenarios: &scenarios,
            rec_dir: &rec_dir,
        };
        let cells = self.run_cells(ctx, &episodes)?;
        let out = &ctx.out_dir;
        let mut metrics = tables::metrics(&cells);
        self.add_selector_alpha(ctx, &mut metrics)?;
        crate::core::files::write(
            out.join("metrics.json"),
            serde_json::to_string_pretty(&metrics)?,
        )?;
        crate::core::files::write(out.join("tables.md"), tables::markdown(&cells))?;
        tables::write_csv(&out.join("tables.csv"), &cells)?;
        Ok(())
    }
}

/// What every episode of the stage shares.
struct Episodes<'a> {
    robot: &'a spec::Robot,
    /// The expert clips human-likeness compares against.
    expert: Option<&'a ExpertSet>,
    /// The terrain scenarios (terrain x speed), then the pushes.
    scenarios: &'a [Scenario],
    rec_dir: &'a Path,
}

/// Episodes run so far, of all the stage runs, for the progress bar.
struct Progress {
    done: u64,
    total: u64,
}

impl EvaluateStage {
    /// Every terrain the scenarios stand on, built with a seed of its own.
    fn terrains(&self, ctx: &StageCtx<'_>) -> Result<BTreeMap<String, Terrain>> {
        let mut terrains: BTreeMap<String, Terrain> = BTreeMap::new();
        for t in self.terrain_names() {
            let file = terrain::load_file(ctx.input(&format!("terrain_{t}"))?)?;
            let seed = crate::core::seed::derive_seed(ctx.seed, &format!("terrain/{t}"));
            terrains.insert(t.clone(), Terrain::build(&file, seed)?);
        }
        Ok(terrains)
    }

    /// Each terrain at each speed (HWC-LoCo Table 2), then each perturbation walking and
    /// each push while standing on the push terrain (Table 3).
    fn scenarios(&self, terrains: &BTreeMap<String, Terrain>) -> Vec<Scenario> {
        let p = &self.p;
        let mut scenarios = Vec::new();
        for t in &p.terrains {
            for s in &p.speeds {
                scenarios.push(Scenario {
                    name: format!("{t}_{}", s.name()),
                    terrain: terrains[t].clone(),
                    speed: *s,
                    push: None,
                    perturbation: None,
                });
            }
        }
        for d in &p.perturbations {
            scenarios.push(Scenario {
                name: format!("{}_forward_{}", p.push_terrain, d.name()),
                terrain: terrains[&p.push_terrain].clone(),
                speed: Speed::Forward,
                push: None,
                perturbation: Some(*d),
            });
        }
        for k in &p.pushes {
            scenarios.push(Scenario {
                name: format!("push_{}", k.name()),
                terrain: terrains[&p.push_terrain].clone(),
                speed: Speed::Stand,
                push: Some((*k, p.push.clone())),
                perturbation: None,
            });
        }
        scenarios
    }

    /// Every controller on every scenario over the seeds: one table cell per pair.
    fn run_cells(&self, ctx: &StageCtx<'_>, ep: &Episodes<'_>) -> Result<Vec<Cell>> {
        let p = &self.p;
        let mut progress = Progress {
            done: 0,
            total: (p.controllers.len() * ep.scenarios.len() * p.seeds) as u64,
        };
        let mut cells = Vec::new();
        for (label, spec) in &p.controllers {
            let path = if !is_scripted(spec) {
                Some(ctx.input(&format!("controller_{label}"))?)
            } else {
                None
            };
            let mut agent = controller::load(spec, path)?;
            for (si, sc) in ep.scenarios.iter().enumerate() {
                let seeds = self.run_seeds(ctx, ep, (label, &mut agent), si, &mut progress)?;
                cells.push(Cell {
                    controller: label.clone(),
                    scenario: sc.name.clone(),
                    is_push: sc.push.is_some(),
                    seeds,
                });
            }
        }
        Ok(cells)
    }

    /// One controller on scenario `si`, once per evaluation seed.
    fn run_seeds(
        &self,
        ctx: &StageCtx<'_>,
        ep: &Episodes<'_>,
        (label, agent): (&str, &mut eval::Agent),
        si: usize,
        progress: &mut Progress,
    ) -> Result<Vec<ScenarioResult>> {
        let p = &self.p;
        let sc = &ep.scenarios[si];
        let mut seeds = Vec::new();
        for s in 0..p.seeds {
            if ctx.cancelled() {
                return Err(Interrupted.into());
            }
            // The same envs and commands for every controller.
            let seed = crate::core::seed::derive_seed(ctx.seed, &format!("{}/{s}", sc.name));
            // Recordings: the first terrain scenario and the first push, seed 0.
            let record = p.record
                && s == 0
                && (si == 0 || (sc.push.is_some() && ep.scenarios[si - 1].push.is_none()));
            let opts = EvalOptions {
                envs: p.envs,
                seconds: p.seconds,
                seed,
                threads: ctx.threads,
                record,
                hold_heading: p.hold_heading,
                dynamics: p.dynamics,
            };
            let (r, rec) = eval::run_scenario(ep.robot, agent, sc, &opts, ep.expert)?;
            if let Some(rec) = rec {
                save_recording(ep, &format!("{label}_{}", sc.name), sc, &rec)?;
            }
            ctx.log(&format!(
                "{label} {} seed {s}: success {:.3}, r_T {:.3}, vx error {:.3}",
                sc.name, r.success_rate, r.task_reward, r.vx_abs_error
            ));
            seeds.push(r);
            progress.done += 1;
            ctx.set_progress(
                progress.done,
                progress.total,
                &format!("{label} {}", sc.name),
            );
        }
        Ok(seeds)
    }

    /// The selector's alpha beside its numbers (HWC-LoCo Figure 2 plots against it).
    fn add_selector_alpha(
        &self,
        ctx: &StageCtx<'_>,
        metrics: &mut serde_json::Value,
    ) -> Result<()> {
        for (label, spec) in &self.p.controllers {
            if is_scripted(spec) {
                continue;
            }
            let file = ctx
                .input(&format!("controller_{label}"))?
                .join("controller.json");
            if let Ok(text) = std::fs::read_to_string(&file)
                && let Ok(c) = serde_json::from_str::<serde_json::Value>(&text)
                && let Some(a) = c["alpha"].as_f64()
                && let Some(m) = metrics.get_mut(label)
            {
                m["selector_alpha"] = serde_json::json!(a);
            }
        }
        Ok(())
    }
}

/// A recorded episode as `<name>.csv` (its timeline) and `<name>.mcap` (for Foxglove,
/// the active policy on its own channel).
fn save_recording(
    ep: &Episodes<'_>,
    name: &str,
    sc: &Scenario,
    rec: &eval::Recording,
) -> Result<()> {
    write_timeline(&ep.rec_dir.join(format!("{name}.csv")), rec)?;
    crate::eval::recording::record(
        &ep.rec_dir.join(format!("{name}.mcap")),
        ep.robot,
        &sc.terrain,
        rec.hz,
        &rec.frames,
        Some(&rec.active),
    )
}

/// A recorded episode as a table (the switch timeline of HWC-LoCo Figure 8): time, the
/// acting policy, roll, pitch, base height and ZMP phi per control step.
fn write_timeline(path: &std::path::Path, rec: &eval::Recording) -> Result<()> {
    let hz = rec.hz;
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(["t_s", "active", "roll", "pitch", "base_z", "zmp_phi"])?;
    for (k, (f, a)) in rec.frames.iter().zip(&rec.active).enumerate() {
        let (roll, pitch, _) = f.base.rotation.euler_angles();
        w.write_record([
            format!("{}", k as f64 / hz),
            a.clone(),
            format!("{roll}"),
            format!("{pitch}"),
            format!("{}", f.base.translation.z),
            format!("{}", f.phi),
        ])?;
    }
    w.flush()?;
    Ok(())
}
