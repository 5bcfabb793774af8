//! Reward terms by name. The config names the terms and weights; this file only says
//! what each term measures (HWC-LoCo A.2 r_T and stand reward, Table 6, and
//! unitree_rl_gym's terms for the NFPO URG tasks).

use std::collections::BTreeMap;

use anyhow::{Result, bail};
use nalgebra::Vector3;

use super::config::Rewards;

/// Per foot, this control step.
#[derive(Clone, Copy, Debug, Default)]
pub struct FootState {
    pub contact: bool,
    /// Sole centre above the terrain (m).
    pub height: f64,
    pub velocity: Vector3<f64>,
}

/// Everything a term may read.
pub struct RewardInput<'a> {
    pub command: [f64; 3],
    /// Base velocities in the base frame.
    pub lin_vel: Vector3<f64>,
    pub ang_vel: Vector3<f64>,
    pub projected_gravity: Vector3<f64>,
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
    /// Hip roll and yaw dofs (`hip_pos`).
    pub hip_dofs: &'a [usize],
    pub sigma_lin: f64,
    pub sigma_ang: f64,
    pub swing_height: f64,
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
    ("dof_pos_limits", |r| {
        r.q.iter()
            .zip(r.q_lower.iter().zip(r.q_upper))
            .filter(|(q, (lo, hi))| **q < **lo || **q > **hi)
            .count() as f64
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
            .map(|f| (f.height - r.swing_height).powi(2))
            .sum()
    }),
    ("contact", |r| {
        r.feet
            .iter()
            .zip(r.leg_phase)
            .filter(|(f, p)| f.contact == (**p < 0.55))
            .count() as f64
    }),
];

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
