//! What acts in an evaluation: a scripted controller, a trained policy, or (with the
//! selector) the hierarchical controller switching between two policies.

use std::path::Path;

use anyhow::{Result, bail};

use crate::env::config::EnvConfig;
use crate::env::locomotion::EnvShared;
use crate::learn::dqn::Dqn;
use crate::learn::ppo::Ppo;
use crate::robot::spec::Control;
use crate::sim::world::Drive;
use crate::train::selector::{RECOVERY, pick_actions, selector_obs};

type Gains = Option<(Vec<f64>, Vec<f64>, Vec<f64>)>;

pub enum Agent {
    /// PD to the standing pose with the robot's stand gains.
    Stand { env: EnvConfig, dofs: usize },
    /// No joint torque.
    Zero { env: EnvConfig, dofs: usize },
    /// A trained policy, acting deterministically, in the env it was trained in.
    Policy { ppo: Box<Ppo>, env: EnvConfig },
    /// HWC-LoCo: the selector picks, every step, which policy acts (in the
    /// goal-tracking policy's env).
    Hierarchical {
        selector: Box<Dqn>,
        goal: Box<Ppo>,
        recovery: Box<Ppo>,
        env: EnvConfig,
        dofs: usize,
    },
}

impl Agent {
    /// `stand`, `zero`, a `train_policy` output directory (`policy/` + `env.toml`) or a
    /// bare PPO checkpoint directory (`state.json`; default env settings).
    pub fn load(spec: &str, path: Option<&Path>) -> Result<Agent> {
        match (spec, path) {
            // Scripted controllers read no observations: a quiet env.
            ("stand", None) => Ok(Agent::Stand {
                env: EnvConfig::nominal(),
                dofs: 0,
            }),
            ("zero", None) => Ok(Agent::Zero {
                env: EnvConfig::nominal(),
                dofs: 0,
            }),
            (_, Some(dir)) if dir.join("controller.json").is_file() => {
                let (goal, env) =
                    crate::stages::train_policy::load_trained(&dir.join("goal_tracking"))?;
                let (recovery, _) =
                    crate::stages::train_policy::load_trained(&dir.join("recovery"))?;
                Ok(Agent::Hierarchical {
                    selector: Box::new(Dqn::load(&dir.join("selector"))?),
                    goal: Box::new(goal),
                    recovery: Box::new(recovery),
                    env,
                    dofs: 0,
                })
            }
            (_, Some(dir)) if dir.join("policy").join("state.json").is_file() => {
                let (ppo, env) = crate::stages::train_policy::load_trained(dir)?;
                Ok(Agent::Policy {
                    ppo: Box::new(ppo),
                    env,
                })
            }
            (_, Some(dir)) if dir.join("state.json").is_file() => Ok(Agent::Policy {
                ppo: Box::new(crate::learn::checkpoint::load(dir)?),
                env: EnvConfig::default(),
            }),
            (_, Some(dir)) => bail!(
                "{}: not a controller (a train_policy output with policy/ and env.toml, or a \
                 checkpoint with state.json)",
                dir.display()
            ),
            (other, None) => bail!(
                "unknown controller `{other}` (scripted: stand, zero; or `@stage` of a trained policy)"
            ),
        }
    }

    pub fn env_config(&self) -> &EnvConfig {
        match self {
            Agent::Stand { env, .. }
            | Agent::Zero { env, .. }
            | Agent::Policy { env, .. }
            | Agent::Hierarchical { env, .. } => env,
        }
    }

    pub fn drive(&self, ctl: &Control) -> (Drive, Gains) {
        match self {
            Agent::Stand { .. } => (Drive::Pd, ctl.stand_gains.clone()),
            Agent::Zero { .. } => (Drive::Limp, None),
            Agent::Policy { .. } | Agent::Hierarchical { .. } => (Drive::Pd, None),
        }
    }

    /// Checks the agent's sizes against the env it is about to act in.
    pub fn check(&mut self, shared: &EnvShared) -> Result<()> {
        match self {
            Agent::Stand { dofs, .. } | Agent::Zero { dofs, .. } => {
                *dofs = shared.dofs();
                Ok(())
            }
            Agent::Policy { ppo, .. } => fits(ppo, shared),
            Agent::Hierarchical {
                selector,
                goal,
                recovery,
                dofs,
                ..
            } => {
                fits(goal, shared)?;
                fits(recovery, shared)?;
                if selector.obs_dim() != shared.actor_dim {
                    bail!(
                        "the selector takes {} observations; this env gives {}",
                        selector.obs_dim(),
                        shared.actor_dim
                    );
                }
                *dofs = shared.dofs();
                Ok(())
            }
        }
    }

    /// Actions for the batch, and per env whether the recovery policy chose them.
    pub fn act(
        &mut self,
        envs: usize,
        actor_obs: &[f32],
        _critic_obs: &[f32],
    ) -> Result<(Vec<f32>, Vec<bool>)> {
        match self {
            Agent::Stand { dofs, .. } | Agent::Zero { dofs, .. } => {
                Ok((vec![0.0; envs * *dofs], Vec::new()))
            }
            Agent::Policy { ppo, .. } => Ok((ppo.act_deterministic(actor_obs), Vec::new())),
            Agent::Hierarchical {
                selector,
                goal,
                recovery,
                dofs,
                ..
            } => {
                let choice = selector.select(&selector_obs(goal, actor_obs), false);
                let actions = pick_actions(goal, recovery, actor_obs, &choice, *dofs);
                Ok((actions, choice.iter().map(|c| *c == RECOVERY).collect()))
            }
        }
    }

    pub fn is_hierarchical(&self) -> bool {
        matches!(self, Agent::Hierarchical { .. })
    }

    /// The name of the policy acting now, for the recordings' active-policy channel.
    pub fn active_name(&self, recovery: bool) -> String {
        match self {
            Agent::Stand { .. } => "stand".into(),
            Agent::Zero { .. } => "zero".into(),
            Agent::Policy { .. } => "policy".into(),
            Agent::Hierarchical { .. } if recovery => "recovery".into(),
            Agent::Hierarchical { .. } => "goal_tracking".into(),
        }
    }
}

/// Checks a policy's sizes against the env.
fn fits(ppo: &Ppo, shared: &EnvShared) -> Result<()> {
    let (a, d) = (shared.actor_dim, shared.dofs());
    if ppo.obs_norm.dim() != a || ppo.act_dim != d {
        bail!(
            "the policy takes {} observations and gives {} actions; robot {} in this env \
             gives {a} and takes {d}",
            ppo.obs_norm.dim(),
            ppo.act_dim,
            shared.robot.name
        );
    }
    Ok(())
}
