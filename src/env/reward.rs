//! Reward terms by name. The config names the terms and weights (`Rewards`, kept here
//! beside the terms so that `config` depends on this file and not the other way round;
//! `env::config` re-exports it); this file says what each term measures (HWC-LoCo A.2
//! r_T and stand reward, Table 6, and unitree_rl_gym's terms for the NFPO URG tasks).

use std::collections::BTreeMap;

use anyhow::{Result, bail};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Reward terms by name with their weights; the terms themselves are in `reward.rs`.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Rewards {
    /// sigma^2 of the linear and angular tracking terms of r_T.
    pub sigma_lin: f64,
    pub sigma_ang: f64,
    /// sigma^2 of `tracking_drift`, and the time constant (s) of the running mean of v_y
    /// and w_z it compares with their commands (two gait periods average out the sway).
    /// Both are left out of a written env.toml at their defaults.
    #[serde(skip_serializing_if = "is_default_sigma_drift")]
    pub sigma_drift: f64,
    #[serde(skip_serializing_if = "is_default_drift_window")]
    pub drift_window_s: f64,
    /// legged_gym multiplies every weight by the control period.
    pub scale_by_dt: bool,
    /// legged_gym's `only_positive_rewards`: the step's total (all but `termination`) is clipped at zero, so
    /// penalties early in training cannot make ending the episode the best strategy (the
    /// papers are silent; legged_gym and unitree_rl_gym default to it).
    pub only_positive: bool,
    /// Target base height above the terrain for `base_height` (m); the robot's nominal
    /// height when absent.
    pub base_height_target: Option<f64>,
    /// Swing-foot height target for `feet_swing_height` (m), of the point `swing_height_of`.
    pub feet_swing_height: f64,
    /// Which point of a swinging foot `feet_swing_height` measures.
    pub swing_height_of: SwingPoint,
    /// A foot is in contact above this ground force (N) for the gait terms and air time.
    pub foot_contact_force: f64,
    /// legged_gym's `feet_air_time`: each touchdown pays its air time minus this (s),
    /// while the command moves.
    pub air_time_target: f64,
    /// `feet_clearance` pays a swing foot lifted this high (m) above where it last stood
    /// (HWC-LoCo's official `target_feet_height`). Left out of a written env.toml at its
    /// default.
    #[serde(skip_serializing_if = "is_default_clearance")]
    pub clearance_target: f64,
    /// Gait period (s) of the URG phase; the two legs are half a period apart.
    pub gait_period: f64,
    /// A joint counts as at its limit beyond this fraction of its range.
    pub soft_dof_limit: f64,
    /// Contacts of non-foot bodies above this force count as collisions (N).
    pub collision_force: f64,
    /// Weight per reward term (`env/reward.rs` names them); a term left out keeps the
    /// preset's weight.
    #[schemars(schema_with = "reward_weights_schema")]
    pub weights: BTreeMap<String, f64>,
}

const SIGMA_DRIFT: f64 = 0.02;
const DRIFT_WINDOW_S: f64 = 1.6;
const CLEARANCE_TARGET: f64 = 0.06;

fn is_default_clearance(v: &f64) -> bool {
    *v == CLEARANCE_TARGET
}

fn is_default_sigma_drift(v: &f64) -> bool {
    *v == SIGMA_DRIFT
}

fn is_default_drift_window(v: &f64) -> bool {
    *v == DRIFT_WINDOW_S
}

/// The weights table: a number per known reward term.
fn reward_weights_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    let names: Vec<&str> = TERMS.iter().map(|(n, _)| *n).collect();
    schemars::json_schema!({
        "type": "object",
        "propertyNames": { "enum": names },
        "additionalProperties": { "type": "number" },
    })
}

impl Default for Rewards {
    fn default() -> Self {
        Rewards::hwcloco()
    }
}

impl Rewards {
    /// r_T (A.2) with alpha_1 = 1, alpha_2 = 0.5, and Table 6's safety and energy terms;
    /// the stand reward is off (the recovery policy turns it on). The weights are in
    /// `presets/hwcloco.toml`.
    pub fn hwcloco() -> Rewards {
        // Only the weights table is decoded: decoding a whole `Rewards` starts from its
        // `Default`, which is this function.
        Rewards {
            weights: super::presets::HWCLOCO.decode_over(
                &["rewards"],
                &["weights"],
                &BTreeMap::new(),
                &[],
            ),
            ..Rewards::unweighted()
        }
    }

    /// The settings every preset starts from, with no term weighted (`Default` is
    /// HWC-LoCo's preset, so the presets cannot start from it).
    fn unweighted() -> Rewards {
        Rewards {
            sigma_lin: 0.25,
            sigma_ang: 0.25,
            sigma_drift: SIGMA_DRIFT,
            drift_window_s: DRIFT_WINDOW_S,
            scale_by_dt: true,
            only_positive: true,
            base_height_target: None,
            feet_swing_height: 0.08,
            swing_height_of: SwingPoint::Sole,
            foot_contact_force: crate::sim::zmp::CONTACT_FORCE_N,
            air_time_target: 0.5,
            clearance_target: CLEARANCE_TARGET,
            gait_period: 0.8,
            soft_dof_limit: 1.0,
            collision_force: 1.0,
            weights: BTreeMap::new(),
        }
    }

    /// unitree_rl_gym's reward scales (the NFPO URG tasks): its H1 config's, or G1's,
    /// which adds torque and joint-velocity penalties and drops the collision one
    /// (`presets/urg.toml`, over HWC-LoCo's settings but with only its own weights).
    pub fn urg(h1: bool) -> Rewards {
        let robot = if h1 { "h1" } else { "g1" };
        super::presets::URG.decode_over(
            &["env", super::presets::urg_robot(robot)],
            &["rewards"],
            &Rewards::hwcloco(),
            &["weights"],
        )
    }
}

/// The point of a foot whose height `feet_swing_height` measures.
#[derive(
    Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum SwingPoint {
    /// The sole's centre.
    #[default]
    Sole,
    /// The foot link's origin (unitree_rl_gym: the ankle, 0.062 m above H1's sole).
    Link,
}

/// Per foot, this control step.
#[derive(Clone, Copy, Debug, Default)]
pub struct FootState {
    pub contact: bool,
    /// Sole centre above the terrain (m).
    pub height: f64,
    /// The foot link's origin above the terrain (m).
    pub link_height: f64,
    pub velocity: Vector3<f64>,
    /// At a touchdown, the time the foot was in the air (s); 0 otherwise.
    pub touchdown_air_time: f64,
    /// The ground force on the foot (N, world frame).
    pub force: Vector3<f64>,
    /// In contact now or at the last step (legged_gym's `contact_filt`).
    pub contact_filtered: bool,
    /// The sole's height above where it last stood (m): 0 in contact, the step's
    /// clearance in the air, on a stair as on flat ground.
    pub lift: f64,
}

/// Everything a term may read.
pub struct RewardInput<'a> {
    pub command: [f64; 3],
    /// Base velocities in the base frame.
    pub lin_vel: Vector3<f64>,
    pub ang_vel: Vector3<f64>,
    pub projected_gravity: Vector3<f64>,
    /// Running means of v_y and w_z (base frame) over `drift_window_s`.
    pub mean_lateral: [f64; 2],
    pub sigma_drift: f64,
    pub base_height: f64,
    pub base_height_target: f64,
    pub q: &'a [f64],
    pub q_default: &'a [f64],
    pub qd: &'a [f64],
    pub qd_prev: &'a [f64],
    pub q_lower: &'a [f64],
    pub q_upper: &'a [f64],
    pub dt: f64,
    pub action: &'a [f64],
    pub action_prev: &'a [f64],
    pub torque: &'a [f64],
    pub collisions: usize,
    pub feet: &'a [FootState],
    /// Per foot: the gait phase in [0, 1) (stance below 0.55).
    pub leg_phase: &'a [f64],
    /// Share of the gait period a leg stands (`reference_gait.stance`).
    pub stance: f64,
    /// The swing foot's lift that `feet_clearance` pays for (m).
    pub clearance_target: f64,
    /// Hip roll and yaw dofs (`hip_pos`).
    pub hip_dofs: &'a [usize],
    pub sigma_lin: f64,
    pub sigma_ang: f64,
    pub swing_height: f64,
    pub swing_height_of: SwingPoint,
    pub air_time_target: f64,
    /// This step ends the episode by a fall (not a timeout).
    pub terminated: bool,
}

type Term = fn(&RewardInput) -> f64;

fn sq(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum()
}

fn diff_sq(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Every known term.
pub const TERMS: &[(&str, Term)] = &[
    ("tracking_lin_vel", |r| {
        let e = (r.command[0] - r.lin_vel.x).powi(2) + (r.command[1] - r.lin_vel.y).powi(2);
        (-e / r.sigma_lin).exp()
    }),
    ("tracking_ang_vel", |r| {
        (-(r.command[2] - r.ang_vel.z).powi(2) / r.sigma_ang).exp()
    }),
    // The step-by-step tracking terms mostly see the gait's sway: a steady yaw rate of
    // 0.06 rad/s (40 degrees in 12 s) costs tracking_ang_vel under 2 %. This one compares
    // the running means, so a walk that drifts off its line pays for it.
    ("tracking_drift", |r| {
        let e =
            (r.command[1] - r.mean_lateral[0]).powi(2) + (r.command[2] - r.mean_lateral[1]).powi(2);
        (-e / r.sigma_drift).exp()
    }),
    ("dof_pos_limits", |r| {
        r.q.iter()
            .zip(r.q_lower.iter().zip(r.q_upper))
            .filter(|(q, (lo, hi))| **q < **lo || **q > **hi)
            .count() as f64
    }),
    // legged_gym's `dof_pos_limits` (unitree_rl_gym's URG tasks): how far (rad) each dof
    // is beyond its soft limit, summed; HWC-LoCo's term above only counts them.
    ("dof_pos_excess", |r| {
        r.q.iter()
            .zip(r.q_lower.iter().zip(r.q_upper))
            .map(|(q, (lo, hi))| (lo - q).max(0.0) + (q - hi).max(0.0))
            .sum()
    }),
    ("dof_acc", |r| {
        r.qd.iter()
            .zip(r.qd_prev)
            .map(|(a, b)| ((a - b) / r.dt).powi(2))
            .sum()
    }),
    ("dof_vel", |r| sq(r.qd)),
    ("action_rate", |r| diff_sq(r.action, r.action_prev)),
    ("torque_norm", |r| sq(r.torque).sqrt()),
    ("torques", |r| sq(r.torque)),
    ("collision", |r| r.collisions as f64),
    ("stand", |r| diff_sq(r.q, r.q_default)),
    ("lin_vel_z", |r| r.lin_vel.z * r.lin_vel.z),
    ("ang_vel_xy", |r| r.ang_vel.x.powi(2) + r.ang_vel.y.powi(2)),
    ("orientation", |r| {
        r.projected_gravity.x.powi(2) + r.projected_gravity.y.powi(2)
    }),
    ("base_height", |r| {
        (r.base_height - r.base_height_target).powi(2)
    }),
    ("alive", |_| 1.0),
    // Paid on the falling step, after the positive clip (legged_gym's `termination`): a
    // fall must cost more than the tracking reward a dive collects on the way down.
    ("termination", |r| if r.terminated { 1.0 } else { 0.0 }),
    ("hip_pos", |r| {
        r.hip_dofs.iter().map(|&d| r.q[d] * r.q[d]).sum()
    }),
    ("contact_no_vel", |r| {
        r.feet
            .iter()
            .filter(|f| f.contact)
            .map(|f| f.velocity.norm_squared())
            .sum()
    }),
    ("feet_swing_height", |r| {
        r.feet
            .iter()
            .filter(|f| !f.contact)
            .map(|f| {
                let h = match r.swing_height_of {
                    SwingPoint::Sole => f.height,
                    SwingPoint::Link => f.link_height,
                };
                (h - r.swing_height).powi(2)
            })
            .sum()
    }),
    // legged_gym's feet_air_time: long steps pay at touchdown, short ones cost; nothing
    // for a standing command, so standing still is not a way to collect it.
    ("feet_air_time", |r| {
        if r.command[0].hypot(r.command[1]) <= 0.1 {
            return 0.0;
        }
        r.feet
            .iter()
            .filter(|f| f.touchdown_air_time > 0.0)
            .map(|f| f.touchdown_air_time - r.air_time_target)
            .sum()
    }),
    ("contact", |r| {
        r.feet
            .iter()
            .zip(r.leg_phase)
            .filter(|(f, p)| f.contact == (**p < 0.55))
            .count() as f64
    }),
    // The terrain terms of HWC-LoCo's official H1 walking task (h1_command.py).
    // feet_clearance: a swing foot whose lift is within 1 cm of the target counts once
    // per step; nothing for a standing command.
    ("feet_clearance", |r| {
        if standing(r) {
            return 0.0;
        }
        r.feet
            .iter()
            .zip(r.leg_phase)
            .filter(|(f, p)| **p >= r.stance && (f.lift - r.clearance_target).abs() < 0.01)
            .count() as f64
    }),
    // feet_contact_number: per foot +1 where contact agrees with the gait's stance (both
    // feet stand for a standing command), -0.3 where not; the mean over the feet.
    ("feet_contact_number", |r| {
        if r.feet.is_empty() {
            return 0.0;
        }
        let all_stand = standing(r);
        let sum: f64 = r
            .feet
            .iter()
            .zip(r.leg_phase)
            .map(|(f, p)| {
                let stance = all_stand || *p < r.stance;
                if f.contact == stance { 1.0 } else { -0.3 }
            })
            .sum();
        sum / r.feet.len() as f64
    }),
    // feet_stumble: a foot pushed sideways four times harder than it is pushed up, as by
    // a stair's riser.
    ("feet_stumble", |r| {
        let stumbles = r
            .feet
            .iter()
            .any(|f| f.force.xy().norm() > 4.0 * f.force.z.abs());
        if stumbles { 1.0 } else { 0.0 }
    }),
    // feet_drag: horizontal speed (|v_x| + |v_y|) of the feet on the ground.
    ("feet_drag", |r| {
        r.feet
            .iter()
            .filter(|f| f.contact_filtered)
            .map(|f| f.velocity.x.abs() + f.velocity.y.abs())
            .sum()
    }),
];

/// A command the official terrain terms treat as standing: |(v_x, v_y)| below 0.1 m/s.
fn standing(r: &RewardInput) -> bool {
    r.command[0].hypot(r.command[1]) < 0.1
}

/// The configured terms, resolved once.
#[derive(Clone, Debug)]
pub struct RewardSet {
    pub names: Vec<String>,
    terms: Vec<Term>,
    weights: Vec<f64>,
    /// Indices of the two r_T terms, when configured.
    lin: Option<usize>,
    ang: Option<usize>,
    /// Index of the termination term, which the positive clip leaves alone.
    termination: Option<usize>,
}

/// What is wrong with reward weights, as (term name, message): a name that is no term, a
/// weight that is not a finite number. The env config checks them on load; `RewardSet`
/// checks them again for configs built in code.
pub fn weight_problems(weights: &BTreeMap<String, f64>) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for (name, w) in weights {
        if !TERMS.iter().any(|(n, _)| n == name) {
            let known: Vec<&str> = TERMS.iter().map(|(n, _)| *n).collect();
            out.push((
                name.clone(),
                format!("unknown reward term (known: {})", known.join(", ")),
            ));
        }
        if !w.is_finite() {
            out.push((name.clone(), "the weight must be a finite number".into()));
        }
    }
    out
}

impl RewardSet {
    pub fn new(cfg: &Rewards) -> Result<RewardSet> {
        let mut set = RewardSet {
            names: Vec::new(),
            terms: Vec::new(),
            weights: Vec::new(),
            lin: None,
            ang: None,
            termination: None,
        };
        if let Some((name, msg)) = weight_problems(&cfg.weights).into_iter().next() {
            bail!("rewards.weights.{name}: {msg}");
        }
        for (name, w) in &cfg.weights {
            let Some((_, f)) = TERMS.iter().find(|(n, _)| n == name) else {
                unreachable!("weight_problems checked every name")
            };
            if *w == 0.0 {
                continue;
            }
            match name.as_str() {
                "tracking_lin_vel" => set.lin = Some(set.names.len()),
                "tracking_ang_vel" => set.ang = Some(set.names.len()),
                "termination" => set.termination = Some(set.names.len()),
                _ => {}
            }
            set.names.push(name.clone());
            set.terms.push(*f);
            set.weights.push(*w);
        }
        if !(cfg.sigma_lin > 0.0 && cfg.sigma_ang > 0.0) {
            bail!("rewards.sigma_lin and rewards.sigma_ang must be positive");
        }
        Ok(set)
    }

    /// Weighted terms into `out` (one per name) and their sum times `scale`, clipped at zero
    /// when `only_positive` except for the termination term; also the task reward r_T
    /// (A.2, unscaled: the figure the paper reports).
    pub fn evaluate(
        &self,
        input: &RewardInput,
        scale: f64,
        only_positive: bool,
        out: &mut [f64],
    ) -> (f64, f64) {
        let mut total = 0.0;
        let mut terminal = 0.0;
        let mut task = 0.0;
        for (k, (f, w)) in self.terms.iter().zip(&self.weights).enumerate() {
            let v = f(input) * w;
            out[k] = v * scale;
            if Some(k) == self.termination {
                terminal += v;
            } else {
                total += v;
            }
            if Some(k) == self.lin || Some(k) == self.ang {
                task += v;
            }
        }
        if only_positive {
            total = total.max(0.0);
        }
        ((total + terminal) * scale, task)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const Z: [f64; 2] = [0.0; 2];

    /// A standing robot with two dofs at zero and no motion: what each test changes.
    fn still<'a>(command: [f64; 3], feet: &'a [FootState], q: &'a [f64; 2]) -> RewardInput<'a> {
        RewardInput {
            command,
            lin_vel: Vector3::zeros(),
            ang_vel: Vector3::zeros(),
            projected_gravity: Vector3::new(0.0, 0.0, -1.0),
            mean_lateral: [0.0; 2],
            sigma_drift: SIGMA_DRIFT,
            base_height: 1.0,
            base_height_target: 1.0,
            q,
            q_default: &Z,
            qd: &Z,
            qd_prev: &Z,
            q_lower: &[-1.0; 2],
            q_upper: &[1.0; 2],
            dt: 0.02,
            action: &Z,
            action_prev: &Z,
            torque: &Z,
            collisions: 0,
            feet,
            leg_phase: &[0.0, 0.5],
            stance: 0.55,
            clearance_target: 0.06,
            hip_dofs: &[],
            sigma_lin: 0.25,
            sigma_ang: 0.25,
            swing_height: 0.08,
            swing_height_of: SwingPoint::Link,
            air_time_target: 0.5,
            terminated: false,
        }
    }

    fn term(name: &str, input: &RewardInput) -> f64 {
        let (_, f) = TERMS.iter().find(|(n, _)| *n == name).expect("term");
        f(input)
    }

    fn eval_term(name: &str, command: [f64; 3], feet: &[FootState], q: [f64; 2]) -> f64 {
        term(name, &still(command, feet, &q))
    }

    #[test]
    fn air_time_pays_long_steps_at_touchdown_and_nothing_for_a_standing_command() {
        let landing = |t: f64| FootState {
            contact: true,
            touchdown_air_time: t,
            ..Default::default()
        };
        let feet = [landing(0.7), landing(0.0)];
        let paid = eval_term("feet_air_time", [0.8, 0.0, 0.0], &feet, [0.0; 2]);
        assert!(
            (paid - 0.2).abs() < 1e-12,
            "0.7 s in the air, target 0.5: {paid}"
        );
        let short = eval_term("feet_air_time", [0.8, 0.0, 0.0], &[landing(0.2)], [0.0; 2]);
        assert!(
            (short + 0.3).abs() < 1e-12,
            "a 0.2 s shuffle costs: {short}"
        );
        assert_eq!(
            eval_term("feet_air_time", [0.05, 0.0, 0.0], &feet, [0.0; 2]),
            0.0
        );
    }

    #[test]
    fn a_steady_turn_costs_tracking_drift_what_tracking_ang_vel_forgives() {
        // Walking straight ahead while the base turns at a steady 0.06 rad/s.
        let feet = [FootState::default(); 2];
        let input = RewardInput {
            lin_vel: Vector3::new(0.8, 0.0, 0.0),
            ang_vel: Vector3::new(0.0, 0.0, 0.06),
            mean_lateral: [0.0, 0.06],
            ..still([0.8, 0.0, 0.0], &feet, &Z)
        };
        let at = |name: &str| term(name, &input);
        let ang = at("tracking_ang_vel");
        let drift = at("tracking_drift");
        assert!(ang > 0.98, "tracking_ang_vel {ang}");
        assert!(drift < 0.9, "tracking_drift {drift}");
    }

    #[test]
    fn the_official_terrain_terms_pay_clearance_phase_agreement_and_cost_stumbles_and_drag() {
        let walk = [0.8, 0.0, 0.0];
        // Leg 0 at phase 0.0 stands, leg 1 at 0.75 swings (stance share 0.55).
        let at = |name: &str, command: [f64; 3], feet: &[FootState]| {
            let input = RewardInput {
                leg_phase: &[0.0, 0.75],
                ..still(command, feet, &[0.0; 2])
            };
            term(name, &input)
        };
        let stand = FootState {
            contact: true,
            contact_filtered: true,
            force: Vector3::new(0.0, 0.0, 400.0),
            ..Default::default()
        };
        let swing = |lift: f64| FootState {
            lift,
            ..Default::default()
        };
        let clearance = |f: FootState, cmd| at("feet_clearance", cmd, &[stand, f]);
        assert_eq!(clearance(swing(0.065), walk), 1.0);
        assert_eq!(clearance(swing(0.03), walk), 0.0, "too low");
        assert_eq!(
            clearance(swing(0.065), [0.05, 0.0, 0.0]),
            0.0,
            "standing command"
        );
        // Agreement: both feet as the phase says, then the swing leg on the ground.
        let agree = at("feet_contact_number", walk, &[stand, swing(0.0)]);
        assert!((agree - 1.0).abs() < 1e-12, "{agree}");
        let shuffle = at("feet_contact_number", walk, &[stand, stand]);
        assert!((shuffle - 0.35).abs() < 1e-12, "(1 - 0.3) / 2: {shuffle}");
        let idle = at("feet_contact_number", [0.0; 3], &[stand, stand]);
        assert!(
            (idle - 1.0).abs() < 1e-12,
            "a standing command stands on both: {idle}"
        );
        // A riser: 300 N sideways on a foot carrying 50 N.
        let riser = FootState {
            force: Vector3::new(300.0, 0.0, 50.0),
            ..stand
        };
        assert_eq!(at("feet_stumble", walk, &[stand, riser]), 1.0);
        assert_eq!(at("feet_stumble", walk, &[stand, swing(0.1)]), 0.0);
        let sliding = FootState {
            velocity: Vector3::new(0.2, -0.1, 0.5),
            ..stand
        };
        let drag = at("feet_drag", walk, &[sliding, swing(0.1)]);
        assert!(
            (drag - 0.3).abs() < 1e-12,
            "|v_x| + |v_y| of the standing foot: {drag}"
        );
    }

    #[test]
    fn swing_height_reads_the_configured_point() {
        let swing = FootState {
            contact: false,
            height: 0.02,
            link_height: 0.08,
            ..Default::default()
        };
        // The link origin is at its 0.08 m target: no cost; the sole would be 6 cm short.
        assert_eq!(
            eval_term("feet_swing_height", [0.0; 3], &[swing], [0.0; 2]),
            0.0
        );
        let low = FootState {
            height: 0.0,
            link_height: 0.06,
            ..swing
        };
        let cost = eval_term("feet_swing_height", [0.0; 3], &[low], [0.0; 2]);
        assert!((cost - 0.02f64.powi(2)).abs() < 1e-15, "{cost}");
    }

    #[test]
    fn limit_terms_count_or_measure_what_lies_beyond_the_limits() {
        // Limits are +-1: one dof 0.2 over, one 0.5 under.
        let q = [1.2, -1.5];
        assert_eq!(eval_term("dof_pos_limits", [0.0; 3], &[], q), 2.0);
        let excess = eval_term("dof_pos_excess", [0.0; 3], &[], q);
        assert!((excess - 0.7).abs() < 1e-12, "{excess}");
        assert_eq!(eval_term("dof_pos_excess", [0.0; 3], &[], [0.9, -0.9]), 0.0);
    }
}
