//! PPO-Lagrangian's multiplier for a cost with a limit (the ZMP constraint of the
//! recovery policy, HWC-LoCo eq. 10-12): lambda rises while the measured cost exceeds the
//! limit, falls when it is met, stays in [0, cap]; the policy optimises r - lambda * c.
//! Defaults from the official code (anchors): limit 0.004 m, learning rate 1e-2, cap 0.1.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LagrangianConfig {
    pub cost_limit: f64,
    pub learning_rate: f64,
    pub max_multiplier: f64,
    pub initial: f64,
}

impl Default for LagrangianConfig {
    fn default() -> Self {
        LagrangianConfig {
            cost_limit: 0.004,
            learning_rate: 1e-2,
            max_multiplier: 0.1,
            initial: 0.0,
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct Lagrangian {
    pub cfg: LagrangianConfig,
    pub multiplier: f64,
}

impl Lagrangian {
    pub fn new(cfg: LagrangianConfig) -> Lagrangian {
        Lagrangian {
            multiplier: cfg.initial.clamp(0.0, cfg.max_multiplier),
            cfg,
        }
    }

    /// Gradient ascent on lambda with the batch's mean cost; returns the new lambda.
    pub fn update(&mut self, mean_cost: f64) -> f64 {
        if mean_cost.is_finite() {
            self.multiplier = (self.multiplier
                + self.cfg.learning_rate * (mean_cost - self.cfg.cost_limit))
                .clamp(0.0, self.cfg.max_multiplier);
        }
        self.multiplier
    }

    /// The penalised reward.
    pub fn apply(&self, reward: f64, cost: f64) -> f64 {
        reward - self.multiplier * cost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_multiplier_rises_over_the_limit_falls_under_it_and_stays_capped() {
        let mut l = Lagrangian::new(LagrangianConfig {
            learning_rate: 1.0,
            ..Default::default()
        });
        let a = l.update(0.02);
        assert!((a - 0.016).abs() < 1e-12, "{a}");
        for _ in 0..100 {
            l.update(1.0);
        }
        assert_eq!(l.multiplier, 0.1, "capped");
        for _ in 0..100 {
            l.update(0.0);
        }
        assert_eq!(l.multiplier, 0.0, "never negative");
        l.update(f64::NAN);
        assert_eq!(l.multiplier, 0.0, "a NaN cost is ignored");
        l.multiplier = 0.05;
        assert!((l.apply(1.0, 2.0) - 0.9).abs() < 1e-12);
    }
}
