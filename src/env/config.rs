//! The locomotion task's settings. Every default is the paper's number (HWC-LoCo A.2,
//! A.4, Tables 6-9), or legged_gym's where the paper is silent; a pipeline or `--env`
//! file overrides any of them by key.

use serde::{Deserialize, Serialize};

// The reward settings live beside the terms they weight; this path keeps naming them.
pub use super::reward::{Rewards, SwingPoint};

/// Which observation and reward layout the env produces.
#[derive(
    Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// HWC-LoCo A.2: [w, roll, pitch, q - q0, qd, a_prev, g] + command (65 + 3 on H1,
    /// 77 + 3 on G1); the critic adds privileged terms and terrain heights.
    #[default]
    Hwcloco,
    /// NFPO A.11.1 / A.11.2 (unitree_rl_gym): [w, g, command, q - q0, qd, a_prev, sin, cos
    /// of the gait phase] (41 on h1_lower, 47 on g1_lower); the critic adds the base
    /// linear velocity (44 / 50).
    Urg,
}

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    pub profile: Profile,
    /// The simulator: `tree` (this project's tree dynamics) or `rapier`.
    pub physics: crate::sim::world::Physics,
    /// Policy rate (Hz), overriding robot.toml's `control_hz` (unitree_rl_gym: 50 Hz, its
    /// 5 ms physics step with decimation 4). The robot's `physics_hz` must be a whole
    /// multiple of it.
    pub control_hz: Option<f64>,
    /// PD gains overriding robot.toml's `[[pd]]` ones, matched by joint-name substring
    /// as there (torque limits stay the robot's).
    pub gains: Vec<GainRule>,
    /// Episode length (s); reaching it is a timeout, not a termination.
    pub episode_s: f64,
    /// Frames of proprioception in the actor's history, the current one included.
    pub history: usize,
    /// The HWC-LoCo frame ends with sin and cos of the gait phase (`rewards.gait_period`),
    /// as the official code's humanoid configs and the URG frame have it (+2 per frame).
    pub gait_clock: bool,
    /// Actions are clipped to +- this before scaling.
    pub action_clip: f64,
    pub obs_scales: ObsScales,
    pub commands: Commands,
    pub rewards: Rewards,
    pub noise: Noise,
    pub randomization: Randomization,
    pub disturbances: Disturbances,
    pub init: Init,
    pub terminations: Terminations,
    pub curriculum: Curriculum,
    pub height_samples: HeightSamples,
    /// legged_gym's `push_robots`: the base's horizontal velocity is set at random.
    pub kicks: Kicks,
    /// A phase-driven stepping motion the actions are added to.
    pub reference_gait: ReferenceGait,
}

/// One PD gain override (`[[env.gains]]`).
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GainRule {
    /// Applies to every dof whose joint name contains this.
    #[serde(rename = "match")]
    pub pattern: String,
    pub stiffness: f64,
    pub damping: f64,
}

/// legged_gym's `push_robots`: every `interval_s` of an episode the base's horizontal
/// velocity is replaced by one uniform in +- `max_speed` per axis (off at 0).
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Kicks {
    pub interval_s: f64,
    pub max_speed: f64,
    /// Where positive, the base's angular velocity (world frame) is replaced as well, by
    /// one uniform in +- this per axis (rad/s): HWC-LoCo's `max_push_ang_vel`, 0.5 for
    /// goal tracking and 1.0 for recovery (h1_command_config.py). Left out of a written
    /// env.toml at 0.
    #[schemars(range(min = 0))]
    #[serde(skip_serializing_if = "is_zero")]
    pub max_ang_speed: f64,
}

impl Default for Kicks {
    fn default() -> Self {
        Kicks {
            interval_s: 0.0,
            max_speed: 1.5,
            max_ang_speed: 0.0,
        }
    }
}

/// A reference stepping motion (Humanoid-Gym's `ref_dof_pos`, used as `use_ref_actions`):
/// while a leg's gait phase is in swing (from the stance fraction to 1), its hip pitch
/// flexes by `amplitude * sin(pi s)` (s: swing progress), its knee by twice that and its
/// ankle pitch back by the same, so the sole lifts level; at a zero command stance legs
/// keep the default pose. The PD target is the default pose plus this plus the scaled action. The
/// legs' phases are the gait clock's (`rewards.gait_period`, half a period apart).
/// `stride`, `side_stride` and `turn` make the reference step with the command (forward,
/// sideways, turning); at a zero command it marches in place, as Humanoid-Gym's does, so
/// that a walker and a stander share one rhythm.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ReferenceGait {
    pub enabled: bool,
    /// Hip pitch flexion at mid-swing (rad). Humanoid-Gym's `target_joint_pos_scale` is
    /// 0.17 for its smaller robot; on H1 that lifts the sole 7 mm, 0.3 lifts it ~3 cm.
    pub amplitude: f64,
    /// Share of the period a leg stands (the URG `contact` reward's 0.55).
    pub stance: f64,
    /// Sagittal hip swing per m/s of commanded v_x (rad s/m): a stance leg's hip pitch
    /// moves from `stride * v_x` forward to as far back (the ankle keeping the sole
    /// level), and swings forward again in the air, so the reference walks at the
    /// command rather than marching in place. 0 marches.
    pub stride: f64,
    /// Hip roll swing per m/s of commanded v_y (rad s/m), the same sweep sideways: a
    /// stance leg's hip roll moves from `side_stride * v_y` to as far the other way.
    /// The leg's geometry is the sagittal one, so `stride` is the natural value.
    /// (Left out of a written env.toml while 0, so configs from before it read the same.)
    #[serde(skip_serializing_if = "is_zero")]
    pub side_stride: f64,
    /// Hip yaw swing per rad/s of commanded w_z (s): a stance leg's hip yaw moves from
    /// `turn * w_z` to as far the other way, so the pelvis turns `2 turn w_z` per step.
    /// Half the stance time (`stance * gait_period / 2`) turns the reference at w_z.
    #[serde(skip_serializing_if = "is_zero")]
    pub turn: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for ReferenceGait {
    fn default() -> Self {
        ReferenceGait {
            enabled: false,
            amplitude: 0.3,
            stance: 0.55,
            stride: 0.0,
            side_stride: 0.0,
            turn: 0.0,
        }
    }
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            profile: Profile::Hwcloco,
            physics: crate::sim::world::Physics::default(),
            control_hz: None,
            gains: Vec::new(),
            episode_s: 20.0,
            history: 5,
            gait_clock: false,
            action_clip: 100.0,
            obs_scales: ObsScales::default(),
            commands: Commands::default(),
            rewards: Rewards::hwcloco(),
            noise: Noise::default(),
            randomization: Randomization::default(),
            disturbances: Disturbances::default(),
            init: Init::default(),
            terminations: Terminations::default(),
            curriculum: Curriculum::default(),
            height_samples: HeightSamples::default(),
            kicks: Kicks::default(),
            reference_gait: ReferenceGait::default(),
        }
    }
}

/// A value out of range: its key path and the message.
type Problem = (Vec<String>, String);

/// The problems one group of checks finds.
#[derive(Default)]
struct Checks(Vec<Problem>);

impl Checks {
    /// Records `msg` at `key` unless `ok`.
    fn need(&mut self, ok: bool, key: &[&str], msg: &str) {
        if !ok {
            self.0
                .push((key.iter().map(|k| k.to_string()).collect(), msg.to_string()));
        }
    }
}

/// A positive, finite number.
fn pos(v: f64) -> bool {
    v > 0.0 && v.is_finite()
}

/// A range [low, high] of finite numbers with low <= high.
fn ordered(r: [f64; 2]) -> bool {
    r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]
}

impl EnvConfig {
    /// The NFPO URG task as unitree_rl_gym runs it for `robot` (its H1 and G1 configs
    /// differ in a few reward scales and the PD gains; other robots get G1's): 50 Hz
    /// control, its rewards, noise, commands (+-1 m/s, heading mode), domain
    /// randomization (friction and base mass only), kicks every 5 s, reset ranges and
    /// its random initial episode lengths. The numbers are in `presets/urg.toml`.
    pub fn urg(robot: &str) -> EnvConfig {
        // The preset's weights are the task's whole table, not additions to HWC-LoCo's.
        super::presets::URG.decode_over(
            &["env", super::presets::urg_robot(robot)],
            &[],
            &EnvConfig::default(),
            &["rewards.weights"],
        )
    }

    /// Reads an env file (the keys of this struct at the top level); errors name the
    /// file, line and key.
    pub fn load(path: &std::path::Path) -> anyhow::Result<EnvConfig> {
        let (cfg, doc): (EnvConfig, crate::core::value::Document) =
            crate::core::value::Document::load(path)?;
        let errors: Vec<_> = cfg
            .problems()
            .into_iter()
            .map(|(key, msg)| {
                let key: Vec<&str> = key.iter().map(String::as_str).collect();
                doc.error_at(&key, msg)
            })
            .collect();
        if errors.is_empty() {
            Ok(cfg)
        } else {
            Err(crate::core::diag::Diagnostics(errors).into())
        }
    }

    /// Values out of range, as (key path, message).
    pub fn problems(&self) -> Vec<(Vec<String>, String)> {
        // In this order, so a config with several problems lists them as it always has.
        [
            self.reward_weight_problems(),
            self.episode_problems(),
            self.kick_problems(),
            self.gait_problems(),
            self.start_problems(),
            self.command_problems(),
            self.tracking_problems(),
            self.randomization_problems(),
            self.disturbance_problems(),
            self.extreme_start_problems(),
            self.height_sample_problems(),
        ]
        .into_iter()
        .flatten()
        .collect()
    }

    /// `rewards.weights`: every name a term, every weight a number.
    fn reward_weight_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        for (name, msg) in super::reward::weight_problems(&self.rewards.weights) {
            c.need(false, &["rewards", "weights", name.as_str()], &msg);
        }
        c.0
    }

    /// The episode, the observation history, the action clip, the control rate and the
    /// gain rules.
    fn episode_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        c.need(
            pos(self.episode_s),
            &["episode_s"],
            "must be a positive duration (s)",
        );
        c.need(
            self.history >= 1,
            &["history"],
            "must be at least 1 (the current frame)",
        );
        c.need(pos(self.action_clip), &["action_clip"], "must be positive");
        c.need(
            self.control_hz.is_none_or(pos),
            &["control_hz"],
            "must be a positive rate (Hz)",
        );
        c.need(
            self.gains.iter().all(|g| {
                g.stiffness >= 0.0 && g.damping >= 0.0 && (g.stiffness + g.damping).is_finite()
            }),
            &["gains"],
            "stiffness and damping must be finite and >= 0",
        );
        c.0
    }

    /// `kicks`: a period and a speed, both >= 0.
    fn kick_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        c.need(
            self.kicks.interval_s >= 0.0 && self.kicks.interval_s.is_finite(),
            &["kicks", "interval_s"],
            "must be >= 0 (s; 0 is off)",
        );
        c.need(
            self.kicks.max_speed >= 0.0 && self.kicks.max_speed.is_finite(),
            &["kicks", "max_speed"],
            "must be >= 0 (m/s)",
        );
        c.0
    }

    /// The gait: the reference gait's shape, and the period and contact force the gait
    /// terms and the clock read.
    fn gait_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        let rg = &self.reference_gait;
        c.need(
            rg.amplitude.is_finite() && rg.amplitude.abs() <= 1.0,
            &["reference_gait", "amplitude"],
            "must be a hip angle within +-1 rad",
        );
        c.need(
            rg.stride.is_finite() && rg.stride.abs() <= 2.0,
            &["reference_gait", "stride"],
            "must be within +-2 rad s/m",
        );
        c.need(
            rg.side_stride.is_finite() && rg.side_stride.abs() <= 2.0,
            &["reference_gait", "side_stride"],
            "must be within +-2 rad s/m",
        );
        c.need(
            rg.turn.is_finite() && rg.turn.abs() <= 2.0,
            &["reference_gait", "turn"],
            "must be within +-2 s",
        );
        c.need(
            (0.0..1.0).contains(&rg.stance),
            &["reference_gait", "stance"],
            "a share of the period in [0, 1)",
        );
        c.need(
            pos(self.rewards.gait_period),
            &["rewards", "gait_period"],
            "must be positive (s)",
        );
        c.need(
            self.rewards.foot_contact_force >= 0.0,
            &["rewards", "foot_contact_force"],
            "must be >= 0 (N)",
        );
        c.0
    }

    /// Normal starts: the posture scale and the base velocity.
    fn start_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        c.need(
            ordered(self.init.dof_pos_scale) && self.init.dof_pos_scale[0] >= 0.0,
            &["init", "dof_pos_scale"],
            "a range is [low, high] with 0 <= low <= high",
        );
        c.need(
            self.init.base_velocity >= 0.0 && self.init.base_velocity.is_finite(),
            &["init", "base_velocity"],
            "must be >= 0",
        );
        c.0
    }

    /// `commands`: ranges and rates.
    fn command_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        for (k, r) in [
            ("vx", self.commands.vx),
            ("vy", self.commands.vy),
            ("wz", self.commands.wz),
        ] {
            c.need(
                ordered(r),
                &["commands", k],
                "a range is [low, high] with low <= high",
            );
        }
        c.need(
            pos(self.commands.resample_s),
            &["commands", "resample_s"],
            "must be positive (s)",
        );
        c.need(
            pos(self.commands.malicious_hz),
            &["commands", "malicious_hz"],
            "must be positive (Hz)",
        );
        let cc = &self.commands.curriculum;
        if cc.enabled {
            for (k, start, full) in [
                ("start_vx", cc.start_vx, self.commands.vx),
                ("start_vy", cc.start_vy, self.commands.vy),
                ("start_wz", cc.start_wz, self.commands.wz),
            ] {
                c.need(
                    ordered(start) && start[0] >= full[0] && start[1] <= full[1],
                    &["commands", "curriculum", k],
                    "a start range is [low, high] within the command's own range",
                );
            }
            c.need(
                cc.step > 0.0 && cc.step <= 1.0,
                &["commands", "curriculum", "step"],
                "must be in (0, 1]",
            );
        }
        for (k, v) in [
            ("heading_share", self.commands.heading_share),
            ("standing_share", self.commands.standing_share),
        ] {
            c.need(
                (0.0..=1.0).contains(&v),
                &["commands", k],
                "a share is within [0, 1]",
            );
        }
        c.0
    }

    /// The tracking terms' widths.
    fn tracking_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        let r = &self.rewards;
        for (k, sigma) in [
            ("sigma_lin", r.sigma_lin),
            ("sigma_ang", r.sigma_ang),
            ("sigma_drift", r.sigma_drift),
        ] {
            c.need(pos(sigma), &["rewards", k], "must be positive");
        }
        c.need(
            pos(self.rewards.drift_window_s),
            &["rewards", "drift_window_s"],
            "must be a positive duration (s)",
        );
        c.0
    }

    /// `randomization`: ordered ranges that keep friction, masses and motors positive.
    fn randomization_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        let dr = &self.randomization;
        for (k, r) in [
            ("friction", dr.friction),
            ("base_mass", dr.base_mass),
            ("motor_strength", dr.motor_strength),
            ("link_mass", dr.link_mass),
            ("kp", dr.kp),
            ("kd", dr.kd),
        ] {
            c.need(
                ordered(r),
                &["randomization", k],
                "a range is [low, high] with low <= high",
            );
        }
        c.need(
            dr.friction[0] >= 0.0
                && dr.link_mass[0] > 0.0
                && dr.motor_strength[0] >= 0.0
                && dr.kp[0] >= 0.0
                && dr.kd[0] >= 0.0,
            &["randomization"],
            "friction, link_mass, motor_strength, kp and kd must stay positive",
        );
        c.need(
            dr.action_delay[0] <= dr.action_delay[1],
            &["randomization", "action_delay"],
            "a range is [low, high] with low <= high",
        );
        c.0
    }

    /// `disturbances`: the rate and how long a draw acts.
    fn disturbance_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        c.need(
            self.disturbances.hz >= 0.0 && self.disturbances.hz.is_finite(),
            &["disturbances", "hz"],
            "must be >= 0 (Hz)",
        );
        c.need(
            self.disturbances
                .duration_s
                .is_none_or(|d| d.is_finite() && d > 0.0),
            &["disturbances", "duration_s"],
            "must be a positive duration (s)",
        );
        c.0
    }

    /// Extreme starts: their probability and the collected share.
    fn extreme_start_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        c.need(
            (0.0..=1.0).contains(&self.init.extreme_probability),
            &["init", "extreme_probability"],
            "a probability lies in [0, 1]",
        );
        c.need(
            (0.0..=1.0).contains(&self.init.from_dataset),
            &["init", "from_dataset"],
            "a share lies in [0, 1]",
        );
        c.0
    }

    /// `height_samples`: the grid spacing.
    fn height_sample_problems(&self) -> Vec<Problem> {
        let mut c = Checks::default();
        c.need(
            self.height_samples.spacing > 0.0,
            &["height_samples", "spacing"],
            "must be positive (m)",
        );
        c.0
    }

    /// The extreme-case uncertainty set of HWC-LoCo 4.2 / A.4 for the recovery policy:
    /// +-200 N / N m on every body at 1 Hz, malicious 5 Hz commands (after half the
    /// curriculum), Table 7 noise, Table 8 randomization, Table 9 extreme starts, and the
    /// stand reward. The paper gives neither the share of extreme starts nor the stand
    /// weight: half of the resets, and -0.5 on the squared distance to the standing pose.
    pub fn uncertainty_set() -> EnvConfig {
        EnvConfig::recovery_of(EnvConfig::default())
    }

    /// `base` (a goal-tracking env: its observations, rewards and action semantics) as the
    /// recovery env of [`EnvConfig::uncertainty_set`]: the perturbations, the extreme
    /// starts and the stand reward added.
    pub fn recovery_of(base: EnvConfig) -> EnvConfig {
        let mut c = base;
        c.disturbances.enabled = true;
        c.noise = Noise::table7();
        c.commands.malicious = true;
        c.init.extreme_probability = 0.5;
        c.rewards.weights.insert("stand".into(), -0.5);
        c
    }

    /// A quiet env for scripted checks: no noise, no randomization, no disturbances.
    pub fn nominal() -> EnvConfig {
        let mut c = EnvConfig::default();
        c.noise.enabled = false;
        c.randomization.enabled = false;
        c.disturbances.enabled = false;
        c
    }
}

/// legged_gym's observation scales.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ObsScales {
    #[schemars(range(min = 0))]
    pub lin_vel: f64,
    #[schemars(range(min = 0))]
    pub ang_vel: f64,
    #[schemars(range(min = 0))]
    pub dof_pos: f64,
    #[schemars(range(min = 0))]
    pub dof_vel: f64,
    /// v_x, v_y, w_z.
    pub command: [f64; 3],
}

impl Default for ObsScales {
    fn default() -> Self {
        ObsScales {
            lin_vel: 2.0,
            ang_vel: 0.25,
            dof_pos: 1.0,
            dof_vel: 0.05,
            command: [2.0, 2.0, 0.25],
        }
    }
}

/// Velocity commands (HWC-LoCo A.2 ranges).
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Commands {
    pub vx: [f64; 2],
    pub vy: [f64; 2],
    pub wz: [f64; 2],
    /// Resampling period (s).
    pub resample_s: f64,
    /// Commands with a planar speed below this are set to zero (legged_gym: 0.2 m/s).
    pub min_speed: f64,
    /// legged_gym's heading mode: a heading in +-pi is drawn instead of w_z, and w_z is
    /// 0.5 x the heading error, clipped to `wz`.
    pub heading: bool,
    /// The share of drawn commands in heading mode, the rest keeping their drawn w_z
    /// (Isaac Lab's `rel_heading_envs`): both a steady heading and turning on the spot.
    #[schemars(range(min = 0, max = 1))]
    #[serde(skip_serializing_if = "is_zero")]
    pub heading_share: f64,
    /// The share of drawn commands that are zero, standing still (Isaac Lab's
    /// `rel_standing_envs`). Both shares are left out of a written env.toml at 0.
    #[schemars(range(min = 0, max = 1))]
    #[serde(skip_serializing_if = "is_zero")]
    pub standing_share: f64,
    /// legged_gym's command curriculum: the drawn ranges start narrow and widen while
    /// the policy tracks them (training only). Left out of a written env.toml when off.
    #[serde(skip_serializing_if = "CommandCurriculum::is_off")]
    pub curriculum: CommandCurriculum,
    /// "Malicious" commands (HWC-LoCo A.4): resampled at `hz` once the terrain curriculum
    /// has passed `after_progress` of its levels.
    pub malicious: bool,
    pub malicious_hz: f64,
    pub malicious_after_progress: f64,
}

impl Default for Commands {
    fn default() -> Self {
        Commands {
            vx: [-0.6, 2.5],
            vy: [-0.6, 0.6],
            wz: [-1.0, 1.0],
            resample_s: 10.0,
            min_speed: 0.2,
            heading: false,
            heading_share: 0.0,
            standing_share: 0.0,
            curriculum: CommandCurriculum::default(),
            malicious: false,
            malicious_hz: 5.0,
            malicious_after_progress: 0.5,
        }
    }
}

/// The command curriculum (legged_gym's `update_command_curriculum`, in two phases):
/// training draws from the `start_*` ranges, and each iteration whose ended episodes
/// tracked at least `threshold` of their command (mean (v . v_cmd) / |v_cmd|^2) moves
/// `step` on. The first unit of progress widens v_x from `start_vx` to `commands.vx`, the
/// second v_y and w_z from theirs to `commands.vy` and `commands.wz`. The progress is a
/// function of the training curves, so a resumed run picks it up where it was.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CommandCurriculum {
    pub enabled: bool,
    pub start_vx: [f64; 2],
    pub start_vy: [f64; 2],
    pub start_wz: [f64; 2],
    /// Progress per iteration that passes (1 is a whole phase).
    #[schemars(range(min = 0, max = 1))]
    pub step: f64,
    #[schemars(range(min = 0))]
    pub threshold: f64,
}

impl Default for CommandCurriculum {
    fn default() -> Self {
        CommandCurriculum {
            enabled: false,
            start_vx: [0.0, 1.0],
            start_vy: [0.0, 0.0],
            start_wz: [0.0, 0.0],
            step: 0.05,
            threshold: 0.8,
        }
    }
}

impl CommandCurriculum {
    fn is_off(&self) -> bool {
        !self.enabled
    }

    /// The progress after one more iteration that tracked `tracking` (None: no episode
    /// with a moving command ended), within [0, 2].
    pub fn advance(&self, progress: f64, tracking: Option<f64>) -> f64 {
        match tracking {
            Some(t) if t >= self.threshold => (progress + self.step).min(2.0),
            _ => progress,
        }
    }

    /// The v_x, v_y and w_z ranges drawn at `progress`, between the start ranges and
    /// the full ones of `full`.
    pub fn ranges(&self, full: &Commands, progress: f64) -> [[f64; 2]; 3] {
        let lerp = |a: [f64; 2], b: [f64; 2], f: f64| {
            let f = f.clamp(0.0, 1.0);
            [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]
        };
        [
            lerp(self.start_vx, full.vx, progress),
            lerp(self.start_vy, full.vy, progress - 1.0),
            lerp(self.start_wz, full.wz, progress - 1.0),
        ]
    }
}

/// Proprioception noise: uniform in +- the value, added to the actor's observation;
/// `pd_gains` scales kp and kd by 1 + U(-v, v) at every control step. The default is the
/// learning env's (the official HWC-LoCo code; the paper gives none): Table 7's
/// "hardware magnification" levels belong to the uncertainty set (`Noise::table7`).
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Noise {
    pub enabled: bool,
    /// Multiplies every level (legged_gym's `noise_level`).
    #[schemars(range(min = 0))]
    pub scale: f64,
    #[schemars(range(min = 0))]
    pub dof_pos: f64,
    #[schemars(range(min = 0))]
    pub dof_vel: f64,
    #[schemars(range(min = 0))]
    pub ang_vel: f64,
    /// Roll and pitch (rad).
    #[schemars(range(min = 0))]
    pub imu: f64,
    #[schemars(range(min = 0))]
    pub gravity: f64,
    #[schemars(range(min = 0))]
    pub pd_gains: f64,
}

impl Default for Noise {
    fn default() -> Self {
        Noise {
            enabled: true,
            scale: 1.0,
            dof_pos: 0.02,
            dof_vel: 0.20,
            ang_vel: 0.50,
            imu: 0.20,
            gravity: 0.10,
            pd_gains: 0.0,
        }
    }
}

impl Noise {
    /// HWC-LoCo Table 7: the uncertainty set's high-intensity sensor and PD-gain noise
    /// (`presets/hwcloco.toml`).
    pub fn table7() -> Noise {
        super::presets::HWCLOCO.decode_over(
            &["uncertainty_set"],
            &["noise"],
            &Noise::default(),
            &[],
        )
    }

    /// unitree_rl_gym's levels (the NFPO URG tasks), in raw units (`presets/urg.toml`).
    pub fn unitree_rl_gym() -> Noise {
        super::presets::URG.decode_over(&["env"], &["noise"], &Noise::default(), &[])
    }
}

/// Domain randomization (HWC-LoCo Table 8), drawn at every reset.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Randomization {
    pub enabled: bool,
    pub friction: [f64; 2],
    /// Added to the base (kg).
    pub base_mass: [f64; 2],
    /// Base CoM shift, uniform in +- this per axis (m).
    pub base_com: f64,
    /// Factor on the PD torque, per joint.
    pub motor_strength: [f64; 2],
    /// Control steps between a policy's action and its effect (inclusive range).
    pub action_delay: [usize; 2],
    /// Factor on every link's mass.
    pub link_mass: [f64; 2],
    /// Added to each gravity component, uniform in +- this (m/s^2).
    pub gravity: f64,
    /// Factors on each joint's Kp and Kd, drawn per joint (HWC-LoCo's official code:
    /// [0.9, 1.1] each); [1, 1] draws nothing. Left out of a written env.toml at [1, 1].
    #[serde(skip_serializing_if = "is_unit_range")]
    pub kp: [f64; 2],
    #[serde(skip_serializing_if = "is_unit_range")]
    pub kd: [f64; 2],
}

fn is_unit_range(r: &[f64; 2]) -> bool {
    *r == [1.0, 1.0]
}

impl Default for Randomization {
    fn default() -> Self {
        Randomization {
            enabled: true,
            friction: [0.6, 2.0],
            base_mass: [-1.0, 5.0],
            base_com: 0.07,
            motor_strength: [0.8, 1.2],
            action_delay: [0, 5],
            link_mass: [0.7, 1.3],
            gravity: 0.1,
            kp: [1.0, 1.0],
            kd: [1.0, 1.0],
        }
    }
}

impl Randomization {
    /// On, with every range at the nominal value (the dynamics of randomization off), for
    /// changing one part alone.
    pub fn nominal() -> Randomization {
        Randomization {
            enabled: true,
            friction: [1.0, 1.0],
            base_mass: [0.0, 0.0],
            base_com: 0.0,
            motor_strength: [1.0, 1.0],
            action_delay: [0, 0],
            link_mass: [1.0, 1.0],
            gravity: 0.0,
            kp: [1.0, 1.0],
            kd: [1.0, 1.0],
        }
    }
}

/// External forces and torques (HWC-LoCo A.4), each component uniform in +- the limit,
/// resampled at `hz`: on the base, or on every body with the limit scaled by the body's
/// share of the robot's mass (the paper's "multi-scale"; full limits on every link made
/// light links diverge).
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Disturbances {
    pub enabled: bool,
    #[schemars(range(min = 0))]
    pub force_n: f64,
    #[schemars(range(min = 0))]
    pub torque_nm: f64,
    /// Draws per second.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub hz: f64,
    /// How long each draw acts (s), from the start of its period; none: the whole period
    /// (A.4). Short draws are impulses like Table 3's pushes.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub duration_s: Option<f64>,
    /// `all` bodies or only the `base`.
    pub bodies: DisturbedBodies,
}

#[derive(
    Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum DisturbedBodies {
    #[default]
    All,
    Base,
}

impl Default for Disturbances {
    fn default() -> Self {
        Disturbances {
            enabled: false,
            force_n: 200.0,
            torque_nm: 200.0,
            hz: 1.0,
            duration_s: None,
            bodies: DisturbedBodies::All,
        }
    }
}

/// Initial states. A normal reset stands the robot in its default pose on its tile; with
/// probability `extreme_probability` it starts from Table 9's ranges instead.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Init {
    /// Yaw of a normal reset, uniform in +- this (rad).
    pub yaw: f64,
    /// Offset from the tile centre, uniform in +- this per axis (m).
    pub position: f64,
    pub extreme_probability: f64,
    /// Of the extreme resets, the share that starts from a collected state (the
    /// `uncertainty_set` stage's dataset, when the env has one) rather than Table 9's
    /// ranges. The paper uses both and gives no share.
    pub from_dataset: f64,
    pub extreme: ExtremeInit,
    /// A normal reset's joint positions are the default pose times a factor uniform in
    /// this range, per joint (legged_gym: [0.5, 1.5]).
    pub dof_pos_scale: [f64; 2],
    /// A normal reset's base linear and angular velocity, uniform in +- this per axis
    /// (legged_gym: 0.5 m/s, rad/s).
    pub base_velocity: f64,
    /// legged_gym's `init_at_random_ep_len`: when a batch starts (or restarts at a
    /// checkpoint), each env's episode clock starts at a random point of the episode, so
    /// timeouts and gait phases spread over the batch.
    pub random_episode_start: bool,
}

impl Default for Init {
    fn default() -> Self {
        Init {
            yaw: std::f64::consts::PI,
            position: 1.0,
            extreme_probability: 0.0,
            from_dataset: 0.5,
            extreme: ExtremeInit::default(),
            dof_pos_scale: [1.0, 1.0],
            base_velocity: 0.0,
            random_episode_start: false,
        }
    }
}

/// HWC-LoCo Table 9.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ExtremeInit {
    pub lin_vel_x: [f64; 2],
    pub lin_vel_y: [f64; 2],
    pub lin_vel_z: [f64; 2],
    pub ang_vel: [f64; 2],
    /// Factor on the default joint positions.
    pub dof_pos: [f64; 2],
    pub dof_vel: [f64; 2],
    pub pitch: [f64; 2],
    pub yaw: [f64; 2],
    pub position: [f64; 2],
}

impl Default for ExtremeInit {
    fn default() -> Self {
        ExtremeInit {
            lin_vel_x: [-1.0, 2.5],
            lin_vel_y: [-1.0, 1.0],
            lin_vel_z: [-0.4, 0.4],
            ang_vel: [-1.0, 1.0],
            dof_pos: [0.2, 1.8],
            dof_vel: [-0.2, 0.2],
            pitch: [-0.25, 0.25],
            yaw: [-0.4, 0.4],
            position: [-2.0, 2.0],
        }
    }
}

/// When an episode ends early.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Terminations {
    /// Contact of a robot.toml `[termination]` link with the ground above this force (N).
    #[schemars(range(min = 0))]
    pub contact_force: f64,
    /// |roll| and |pitch| limits (rad; unitree_rl_gym's 0.8 and 1.0).
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_roll: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_pitch: f64,
    /// Base height above the terrain below this fraction of nominal.
    #[schemars(range(min = 0, max = 1))]
    pub min_height_fraction: f64,
}

impl Default for Terminations {
    fn default() -> Self {
        Terminations {
            contact_force: 1.0,
            max_roll: 0.8,
            max_pitch: 1.0,
            min_height_fraction: 0.5,
        }
    }
}

/// Terrain curriculum (HWC-LoCo A.2): a level up when the episode reached `up` of what
/// its command asked (see `rule`), down below `down`; beyond the last level, a random one.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Curriculum {
    pub enabled: bool,
    #[schemars(range(min = 0, max = 1))]
    pub up: f64,
    #[schemars(range(min = 0, max = 1))]
    pub down: f64,
    /// Envs start on a level in [0, this].
    pub max_init_level: usize,
    /// What `up` and `down` are fractions of. Left out of a written env.toml at its
    /// default.
    #[serde(skip_serializing_if = "CurriculumRule::is_tracking")]
    pub rule: CurriculumRule,
}

/// How the curriculum judges an episode.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum CurriculumRule {
    /// The episode's mean (v . v_cmd) / |v_cmd|^2 over the steps it lived: an early fall
    /// after a few good steps can still move up.
    #[default]
    Tracking,
    /// The official code's: the distance from the spawn point at the episode's end, as a
    /// fraction of |v_cmd| times the full episode length (legged_gym's
    /// `_update_terrain_curriculum`, up 0.5 and down 0.2 there), so a fall moves down.
    Distance,
}

impl CurriculumRule {
    fn is_tracking(&self) -> bool {
        *self == CurriculumRule::Tracking
    }
}

impl Default for Curriculum {
    fn default() -> Self {
        Curriculum {
            enabled: true,
            up: 0.7,
            down: 0.4,
            max_init_level: 5,
            rule: CurriculumRule::Tracking,
        }
    }
}

/// Terrain heights around the base for the privileged observation (legged_gym's
/// 17 x 11 points, 0.1 m apart).
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct HeightSamples {
    pub x: [f64; 2],
    pub y: [f64; 2],
    pub spacing: f64,
}

impl Default for HeightSamples {
    fn default() -> Self {
        HeightSamples {
            x: [-0.8, 0.8],
            y: [-0.5, 0.5],
            spacing: 0.1,
        }
    }
}

impl HeightSamples {
    /// The sample offsets in the base's yaw frame.
    pub fn points(&self) -> Vec<(f64, f64)> {
        let axis = |r: [f64; 2]| -> Vec<f64> {
            if self.spacing <= 0.0 || r[1] < r[0] {
                return Vec::new();
            }
            let n = ((r[1] - r[0]) / self.spacing + 1e-9).floor() as usize + 1;
            (0..n).map(|i| r[0] + i as f64 * self.spacing).collect()
        };
        let (xs, ys) = (axis(self.x), axis(self.y));
        xs.iter()
            .flat_map(|x| ys.iter().map(move |y| (*x, *y)))
            .collect()
    }
}
