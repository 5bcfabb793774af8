//! Evaluation of controllers on the env batch (HWC-LoCo 5.1, 5.2): per terrain and
//! command speed, the success rate, goal tracking (mean r_T per step, as the paper
//! reports it), velocity errors and human-likeness; under impulse pushes while standing,
//! the stability retention (Table 3).
//!
//! Each env plays one episode of `seconds`; an env that falls is out (its later steps do
//! not count). Every number is reduced in env order, so results do not depend on the
//! thread count.

pub mod agent;
pub mod recording;
pub mod rollout;
pub mod tables;

use anyhow::{Result, bail};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::env::config::{EnvConfig, Randomization};
use crate::env::locomotion::{EnvFrame, EnvShared, StepInfo};
use crate::env::vec_env::VecEnv;
use crate::motion::features::ExpertSet;
use crate::robot::spec::Robot;
use crate::sim::terrain::Terrain;
use crate::sim::world::SimOptions;
pub use agent::Agent;

/// Command ranges of the evaluation (HWC-LoCo 5.1), plus `forward` for walking checks
/// and `stand` for standing still.
#[derive(
    Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq, PartialOrd, Ord, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Speed {
    /// v_x [0, 1], v_y [-0.3, 0.3], w_z [-0.5, 0.5].
    Low,
    /// v_x [1, 2], v_y [-0.6, 0.6], w_z [-1, 1].
    High,
    /// v_x [0.5, 1], no lateral or turning command.
    Forward,
    Stand,
}

impl Speed {
    pub fn ranges(self) -> [[f64; 2]; 3] {
        match self {
            Speed::Low => [[0.0, 1.0], [-0.3, 0.3], [-0.5, 0.5]],
            Speed::High => [[1.0, 2.0], [-0.6, 0.6], [-1.0, 1.0]],
            Speed::Forward => [[0.5, 1.0], [0.0, 0.0], [0.0, 0.0]],
            Speed::Stand => [[0.0, 0.0]; 3],
        }
    }

    /// A command straight ahead: no lateral or turning part.
    pub fn is_straight(self) -> bool {
        let [vx, vy, wz] = self.ranges();
        vx[0] > 0.0 && vy == [0.0, 0.0] && wz == [0.0, 0.0]
    }

    pub fn name(self) -> &'static str {
        match self {
            Speed::Low => "low",
            Speed::High => "high",
            Speed::Forward => "forward",
            Speed::Stand => "stand",
        }
    }
}

/// Impulse directions of Table 3, relative to the robot's heading.
#[derive(
    Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq, PartialOrd, Ord, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum PushKind {
    Front,
    Back,
    Side,
    Spin,
}

impl PushKind {
    pub fn name(self) -> &'static str {
        match self {
            PushKind::Front => "front",
            PushKind::Back => "back",
            PushKind::Side => "side",
            PushKind::Spin => "spin",
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PushSpec {
    pub force_n: f64,
    pub torque_nm: f64,
    /// Each push lasts this long (s) ...
    pub duration_s: f64,
    /// ... the first comes at `first_s`, then one every `every_s` seconds (0: only one).
    pub first_s: f64,
    pub every_s: f64,
}

impl Default for PushSpec {
    /// One impulse of A.4's largest magnitude (200 N / 200 N m) for 0.1 s, 1 s in.
    fn default() -> Self {
        PushSpec {
            force_n: 200.0,
            torque_nm: 200.0,
            duration_s: 0.1,
            first_s: 1.0,
            every_s: 0.0,
        }
    }
}

/// How the evaluated robot differs from the one the policy was trained on: what a real
/// robot, or another model of it, differs by. Each is exact, not drawn, and replaces
/// only its own part of the policy's domain randomization.
#[derive(
    Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq, PartialOrd, Ord, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Perturbation {
    /// One control step more between an action and its effect than the policy trained
    /// with (20 ms at 50 Hz): the latency it has never seen.
    Latency,
    /// Every body 15 % lighter.
    Light,
    /// Every body 15 % heavier.
    Heavy,
    /// The PD torque at 0.8 of nominal (Kp and Kd x 0.8).
    WeakMotors,
}

impl Perturbation {
    pub const ALL: [Perturbation; 4] = [
        Perturbation::Latency,
        Perturbation::Light,
        Perturbation::Heavy,
        Perturbation::WeakMotors,
    ];

    /// In words, for tables.
    pub fn describe(self) -> &'static str {
        match self {
            Perturbation::Latency => "one control step more latency than trained",
            Perturbation::Light => "every body 15 % lighter",
            Perturbation::Heavy => "every body 15 % heavier",
            Perturbation::WeakMotors => "PD torque x 0.8",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Perturbation::Latency => "latency",
            Perturbation::Light => "light",
            Perturbation::Heavy => "heavy",
            Perturbation::WeakMotors => "weak_motors",
        }
    }

    /// The env under this perturbation: the policy's own randomization with this one
    /// part fixed (nominal dynamics where the policy trained without randomization).
    /// `trained_delay` is the most action delay (control steps) the policy trained with.
    pub fn apply(self, cfg: &mut EnvConfig, trained_delay: usize) {
        let dr = &mut cfg.randomization;
        if !dr.enabled {
            *dr = Randomization::nominal();
        }
        match self {
            Perturbation::Latency => dr.action_delay = [trained_delay + 1; 2],
            Perturbation::Light => dr.link_mass = [0.85, 0.85],
            Perturbation::Heavy => dr.link_mass = [1.15, 1.15],
            Perturbation::WeakMotors => dr.motor_strength = [0.8, 0.8],
        }
    }
}

/// One evaluation setting.
#[derive(Clone, Debug)]
pub struct Scenario {
    /// `flat_low`, `push_front`, `flat_forward_latency`, ...
    pub name: String,
    pub terrain: Terrain,
    pub speed: Speed,
    pub push: Option<(PushKind, PushSpec)>,
    pub perturbation: Option<Perturbation>,
}

#[derive(Clone, Debug)]
pub struct EvalOptions {
    pub envs: usize,
    pub seconds: f64,
    pub seed: u64,
    pub threads: usize,
    /// Keep env 0's frames (for a recording).
    pub record: bool,
    /// At a straight command, steer as heading mode does (`HOLD_WZ`).
    pub hold_heading: bool,
    /// The robot's dynamics in every scenario.
    pub dynamics: Dynamics,
}

/// Which robot the scenarios run on.
#[derive(
    Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Dynamics {
    /// The policy's own domain randomization, drawn per episode as in training.
    #[default]
    AsTrained,
    /// The robot as its description has it: randomization off (a perturbation then
    /// changes only its own part).
    Nominal,
}

/// The heading hold's largest w_z command (rad/s): the low-speed range's.
pub const HOLD_WZ: f64 = 0.5;

/// What one scenario gives for one controller and seed.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct ScenarioResult {
    /// Fraction of envs that did not fall within the episode.
    pub success_rate: f64,
    /// Mean r_T per step while up.
    pub task_reward: f64,
    /// Mean |v_x - v_x^c|, |v_y - v_y^c|, |w_z - w_z^c| while up.
    pub vx_abs_error: f64,
    pub vy_abs_error: f64,
    pub wz_abs_error: f64,
    /// Mean squared distance of the robot's s^d to its nearest sampled human frame.
    pub human_likeness_mse: Option<f64>,
    /// ZMP feasibility phi (eq. 12), mean while up.
    pub zmp_phi: f64,
    /// Fraction of steps (while up) the recovery policy acted; none for flat controllers.
    pub recovery_fraction: Option<f64>,
    /// The same over the second after each push began (push scenarios only): whether the
    /// selector hands the robot to the recovery policy when it is pushed.
    pub recovery_fraction_after_push: Option<f64>,
    /// At a straight command (no v_y or w_z): metres off the start heading's line per
    /// 10 m walked along it, over the envs that stayed up and walked 1 m or more.
    pub lateral_drift_per_10m: Option<f64>,
    pub nan_resets: u64,
}

/// Frames of env 0 with the active policy at each step.
pub struct Recording {
    /// Frames per second (the controller's control rate).
    pub hz: f64,
    pub frames: Vec<EnvFrame>,
    pub active: Vec<String>,
}

/// The env the controller runs in for a scenario: its own settings, with the scenario's
/// commands, no curriculum (envs spread over the terrain's levels by index), no random
/// disturbances or malicious commands, normal starts, one episode per env, on the
/// `dynamics` asked for and the scenario's perturbation.
pub fn scenario_env(
    base: &EnvConfig,
    sc: &Scenario,
    seconds: f64,
    dynamics: Dynamics,
) -> EnvConfig {
    let mut cfg = base.clone();
    let dr = &base.randomization;
    let trained_delay = if dr.enabled { dr.action_delay[1] } else { 0 };
    let [vx, vy, wz] = sc.speed.ranges();
    cfg.commands.vx = vx;
    cfg.commands.vy = vy;
    cfg.commands.wz = wz;
    cfg.commands.malicious = false;
    cfg.commands.resample_s = seconds + 1.0;
    cfg.commands.min_speed = 0.0;
    cfg.curriculum.enabled = false;
    cfg.disturbances.enabled = false;
    cfg.init.extreme_probability = 0.0;
    cfg.init.random_episode_start = false;
    cfg.kicks.interval_s = 0.0;
    cfg.commands.heading = false;
    cfg.episode_s = seconds + 1.0;
    if dynamics == Dynamics::Nominal {
        cfg.randomization.enabled = false;
    }
    if let Some(p) = sc.perturbation {
        p.apply(&mut cfg, trained_delay);
    }
    cfg
}

/// Runs `agent` on one scenario.
pub fn run_scenario(
    robot: &Robot,
    agent: &mut Agent,
    sc: &Scenario,
    opts: &EvalOptions,
    expert: Option<&ExpertSet>,
) -> Result<(ScenarioResult, Option<Recording>)> {
    let (mut batch, hz) = scenario_batch(robot, agent, sc, opts)?;
    let steps = (opts.seconds * hz).round() as u64;
    let n = opts.envs;
    let mut tally = Tally::new(n);
    if opts.hold_heading && sc.speed.is_straight() {
        batch.envs.iter_mut().for_each(|e| e.hold_heading(HOLD_WZ));
    }
    let mut drift = sc.speed.is_straight().then(|| Drift::start(&batch));
    let mut feats: Vec<f32> = Vec::new();
    let mut rec = opts.record.then(|| Recording {
        hz,
        frames: Vec::new(),
        active: Vec::new(),
    });
    let mut last_push: Option<u64> = None;
    for t in 0..steps {
        if let Some((kind, p)) = &sc.push
            && push_if_due(&mut batch, *kind, p, t, hz)
        {
            last_push = Some(t);
        }
        let after_push = last_push.is_some_and(|p0| ((t - p0) as f64) < hz);
        let (actions, active) = agent.act(n, &batch.actor_obs, &batch.critic_obs)?;
        batch.step(&actions)?;
        agent.observe_step(&batch.infos);
        tally.add(&batch.infos, &active, after_push);
        if let Some(d) = drift.as_mut() {
            d.track(&batch, &tally.up);
        }
        if expert.is_some() && t % 10 == 9 {
            let rows = batch.motion_features();
            let d = rows.len() / n;
            for (k, alive) in tally.up.iter().enumerate() {
                if *alive {
                    feats.extend_from_slice(&rows[k * d..(k + 1) * d]);
                }
            }
        }
        if let Some(r) = rec.as_mut() {
            r.frames.push(batch.envs[0].frame());
            r.active
                .push(agent.active_name(active.first().copied().unwrap_or(false)));
        }
    }
    let mut result = tally.result(
        agent.is_hierarchical(),
        expert.map(|e| nearest_mse(&feats, e)),
    );
    if sc.push.is_none() {
        result.recovery_fraction_after_push = None;
    }
    result.lateral_drift_per_10m = drift.and_then(|d| d.per_10m(&tally.up));
    Ok((result, rec))
}

/// The scenario's env batch for `agent` (after checking the robot, the options and that
/// the agent fits the env), and its control rate (Hz).
fn scenario_batch(
    robot: &Robot,
    agent: &mut Agent,
    sc: &Scenario,
    opts: &EvalOptions,
) -> Result<(VecEnv, f64)> {
    let Some(ctl) = &robot.control else {
        bail!("robot {} has no control settings", robot.name);
    };
    if opts.envs == 0 || opts.seconds.is_nan() || opts.seconds <= 0.0 {
        bail!("an evaluation needs envs and a positive duration");
    }
    let cfg = scenario_env(agent.env_config(), sc, opts.seconds, opts.dynamics);
    let (drive, gains) = agent.drive(ctl);
    let shared = EnvShared::new(
        robot.clone(),
        sc.terrain.clone(),
        cfg,
        SimOptions::default(),
        drive,
        gains,
    )?;
    agent.check(&shared)?;
    let hz = 1.0 / shared.control_dt();
    let batch = VecEnv::new(shared, opts.envs, opts.seed, opts.threads)?;
    Ok((batch, hz))
}

/// The scenario's pushes: the first at `first_s`, then one every `every_s` (when
/// positive), each along the env's own heading (or about its vertical, for a spin).
/// Returns whether one began at step `t`.
fn push_if_due(batch: &mut VecEnv, kind: PushKind, p: &PushSpec, t: u64, hz: f64) -> bool {
    let push_steps = |s: f64| (s * hz).round().max(1.0) as u64;
    let since = t as i64 - push_steps(p.first_s) as i64;
    let due = since == 0
        || (since > 0 && p.every_s > 0.0 && (since as u64).is_multiple_of(push_steps(p.every_s)));
    if !due {
        return false;
    }
    for e in batch.envs.iter_mut() {
        let yaw = e.world().base_pose().rotation.euler_angles().2;
        let (fwd, left) = (
            Vector3::new(yaw.cos(), yaw.sin(), 0.0),
            Vector3::new(-yaw.sin(), yaw.cos(), 0.0),
        );
        let (f, tq) = match kind {
            PushKind::Front => (fwd * p.force_n, Vector3::zeros()),
            PushKind::Back => (-fwd * p.force_n, Vector3::zeros()),
            PushKind::Side => (left * p.force_n, Vector3::zeros()),
            PushKind::Spin => (Vector3::zeros(), Vector3::z() * p.torque_nm),
        };
        e.push(f, tq, push_steps(p.duration_s));
    }
    true
}

/// The scenario's running sums over the envs still up (an env that falls stops
/// counting).
struct Tally {
    up: Vec<bool>,
    task: f64,
    err: [f64; 3],
    phi: f64,
    count: u64,
    recovery_steps: u64,
    /// Steps (while up) in the second after a push, and the recovery policy's among them.
    after_push: (u64, u64),
    nan: u64,
}

impl Tally {
    fn new(envs: usize) -> Tally {
        Tally {
            up: vec![true; envs],
            task: 0.0,
            err: [0.0; 3],
            phi: 0.0,
            count: 0,
            recovery_steps: 0,
            after_push: (0, 0),
            nan: 0,
        }
    }

    /// One step of every env; `active` says, per env, whether the recovery policy acted,
    /// and `after_push` whether the step is within a second of a push.
    fn add(&mut self, infos: &[StepInfo], active: &[bool], after_push: bool) {
        for (k, info) in infos.iter().enumerate() {
            if !self.up[k] {
                continue;
            }
            if info.fell || info.nan {
                self.up[k] = false;
                self.nan += info.nan as u64;
                continue;
            }
            self.task += info.task_reward;
            for (a, e) in self.err.iter_mut().zip(info.vel_error) {
                *a += e.abs();
            }
            self.phi += info.phi;
            self.count += 1;
            let recovery = active.get(k).is_some_and(|a| *a) as u64;
            self.recovery_steps += recovery;
            if after_push {
                self.after_push.0 += 1;
                self.after_push.1 += recovery;
            }
        }
    }

    /// Means per counted step, the share of envs still up, and the recovery share for a
    /// hierarchical controller.
    fn result(&self, hierarchical: bool, human_likeness_mse: Option<f64>) -> ScenarioResult {
        let c = self.count.max(1) as f64;
        ScenarioResult {
            success_rate: self.up.iter().filter(|u| **u).count() as f64 / self.up.len() as f64,
            task_reward: self.task / c,
            vx_abs_error: self.err[0] / c,
            vy_abs_error: self.err[1] / c,
            wz_abs_error: self.err[2] / c,
            human_likeness_mse,
            zmp_phi: self.phi / c,
            recovery_fraction: hierarchical.then(|| self.recovery_steps as f64 / c),
            recovery_fraction_after_push: (hierarchical && self.after_push.0 > 0)
                .then(|| self.after_push.1 as f64 / self.after_push.0 as f64),
            lateral_drift_per_10m: None,
            nan_resets: self.nan,
        }
    }
}

/// Where each env started and where it was last seen up, for the lateral drift of a
/// straight walk.
struct Drift {
    /// Start position (x, y) and heading (rad) per env.
    start: Vec<([f64; 2], f64)>,
    last: Vec<[f64; 2]>,
}

impl Drift {
    fn start(batch: &VecEnv) -> Drift {
        let start: Vec<([f64; 2], f64)> = batch
            .envs
            .iter()
            .map(|e| {
                let pose = e.world().base_pose();
                let t = pose.translation;
                ([t.x, t.y], pose.rotation.euler_angles().2)
            })
            .collect();
        let last = start.iter().map(|(p, _)| *p).collect();
        Drift { start, last }
    }

    /// After a step: the positions of the envs still up (one that fell was reset, so its
    /// last position before the fall stands).
    fn track(&mut self, batch: &VecEnv, up: &[bool]) {
        for ((last, e), alive) in self.last.iter_mut().zip(&batch.envs).zip(up) {
            if *alive {
                let t = e.world().base_pose().translation;
                *last = [t.x, t.y];
            }
        }
    }

    fn per_10m(&self, up: &[bool]) -> Option<f64> {
        lateral_drift_per_10m(&self.start, &self.last, up)
    }
}

/// Over the envs up at the end that walked 1 m or more along their start heading, the
/// summed |lateral offset| over the summed forward distance, x 10: metres off the line per
/// 10 m walked (a ratio of sums, so that a robot that turned round early does not weigh
/// more than one that walked the whole way).
pub fn lateral_drift_per_10m(
    start: &[([f64; 2], f64)],
    end: &[[f64; 2]],
    up: &[bool],
) -> Option<f64> {
    let (mut off, mut along) = (0.0, 0.0);
    for (((p0, yaw), p1), alive) in start.iter().zip(end).zip(up) {
        let (dx, dy) = (p1[0] - p0[0], p1[1] - p0[1]);
        let forward = dx * yaw.cos() + dy * yaw.sin();
        let lateral = -dx * yaw.sin() + dy * yaw.cos();
        if *alive && forward >= 1.0 {
            off += lateral.abs();
            along += forward;
        }
    }
    (along > 0.0).then(|| 10.0 * off / along)
}

/// Mean over the robot's rows of the squared distance (per value) to the nearest of up to
/// 2048 expert frames drawn evenly from the set.
pub fn nearest_mse(rows: &[f32], expert: &ExpertSet) -> f64 {
    let d = expert.dim;
    let frames = expert.frames();
    if rows.is_empty() || frames == 0 {
        return f64::NAN;
    }
    let take = frames.min(2048);
    let sample: Vec<&[f32]> = (0..take)
        .map(|i| {
            let r = i * frames / take;
            &expert.rows[r * d..(r + 1) * d]
        })
        .collect();
    let mut sum = 0.0;
    let count = rows.len() / d;
    for row in rows.chunks_exact(d) {
        let best = sample
            .iter()
            .map(|s| {
                s.iter()
                    .zip(row)
                    .map(|(a, b)| ((a - b) as f64).powi(2))
                    .sum::<f64>()
            })
            .fold(f64::INFINITY, f64::min);
        sum += best / d as f64;
    }
    sum / count.max(1) as f64
}

/// Mean and (population) standard deviation.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drift_is_the_offset_from_the_start_headings_line_per_10_m() {
        let half_pi = std::f64::consts::FRAC_PI_2;
        // Facing +y, 10 m along it and 0.5 m to its right; facing +x, 4 m and 0.4 m to the
        // left: 0.9 m off in 14 m. A fallen robot and one that stood are left out.
        let start = [
            ([0.0, 0.0], half_pi),
            ([1.0, 1.0], 0.0),
            ([0.0, 0.0], 0.0),
            ([0.0, 0.0], 0.0),
        ];
        let end = [[0.5, 10.0], [5.0, 1.4], [9.0, 3.0], [0.5, 0.0]];
        let d = lateral_drift_per_10m(&start, &end, &[true, true, false, true]).expect("drift");
        assert!((d - 10.0 * 0.9 / 14.0).abs() < 1e-12, "{d}");
        assert_eq!(lateral_drift_per_10m(&start[3..], &end[3..], &[true]), None);
    }

    #[test]
    fn a_perturbation_fixes_its_own_part_and_keeps_the_policys_randomization() {
        let mut cfg = EnvConfig::default();
        cfg.randomization.friction = [0.1, 1.25];
        Perturbation::Latency.apply(&mut cfg, 0);
        assert_eq!(cfg.randomization.action_delay, [1, 1]);
        assert_eq!(cfg.randomization.friction, [0.1, 1.25]);
        let mut off = EnvConfig::default();
        off.randomization.enabled = false;
        Perturbation::Light.apply(&mut off, 0);
        let r = &off.randomization;
        assert!(r.enabled);
        assert_eq!(r.link_mass, [0.85, 0.85]);
        assert_eq!(
            (r.friction, r.action_delay, r.base_mass),
            ([1.0, 1.0], [0, 0], [0.0, 0.0])
        );
        Perturbation::WeakMotors.apply(&mut off, 0);
        assert_eq!(off.randomization.motor_strength, [0.8, 0.8]);
        // On the nominal robot a perturbation is the only change.
        let sc = Scenario {
            name: "flat_forward_heavy".into(),
            terrain: Terrain::flat(),
            speed: Speed::Forward,
            push: None,
            perturbation: Some(Perturbation::Heavy),
        };
        let trained = scenario_env(&cfg, &sc, 12.0, Dynamics::AsTrained).randomization;
        assert_eq!(
            (trained.friction, trained.link_mass),
            ([0.1, 1.25], [1.15, 1.15])
        );
        let nominal = scenario_env(&cfg, &sc, 12.0, Dynamics::Nominal).randomization;
        assert_eq!(
            (nominal.friction, nominal.link_mass),
            ([1.0, 1.0], [1.15, 1.15])
        );
        assert_eq!((nominal.base_mass, nominal.base_com), ([0.0, 0.0], 0.0));
        // Latency is one step past the training's, on the nominal robot too.
        cfg.randomization.action_delay = [1, 1];
        let late = Scenario {
            perturbation: Some(Perturbation::Latency),
            ..sc
        };
        for dynamics in [Dynamics::AsTrained, Dynamics::Nominal] {
            let r = scenario_env(&cfg, &late, 12.0, dynamics).randomization;
            assert_eq!(r.action_delay, [2, 2], "{dynamics:?}");
        }
        assert!(Speed::Forward.is_straight() && !Speed::Low.is_straight());
    }
}
