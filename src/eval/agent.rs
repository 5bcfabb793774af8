//! What acts in an evaluation: a scripted controller, a trained policy, or (with the
//! selector) the hierarchical controller switching between two policies.

use anyhow::{Result, bail};

use crate::env::config::EnvConfig;
use crate::env::locomotion::{EnvShared, StepInfo};
use crate::learn::dqn::Dqn;
use crate::learn::ppo::Ppo;
use crate::robot::spec::{Control, PdGains};
use crate::sim::world::Drive;
use crate::train::selector::{RECOVERY, pick_actions, selector_dim, selector_obs};

pub enum Agent {
    /// PD to the standing pose with the robot's stand gains.
    Stand { env: EnvConfig, dofs: usize },
    /// PD to the default pose with the walking gains: what a policy that outputs zero does.
    Hold { env: EnvConfig, dofs: usize },
    /// No joint torque.
    Zero { env: EnvConfig, dofs: usize },
    /// A trained policy, acting deterministically, in the env it was trained in.
    Policy { ppo: Box<Ppo>, env: EnvConfig },
    /// HWC-LoCo: the selector picks, every step, which policy acts (in the
    /// goal-tracking policy's env), seeing its own previous choice per env.
    Hierarchical {
        selector: Box<Dqn>,
        goal: Box<Ppo>,
        recovery: Box<Ppo>,
        env: EnvConfig,
        dofs: usize,
        previous: Vec<Option<usize>>,
    },
}

impl Agent {
    /// The scripted controllers, each in a quiet env (they read no observations).
    pub fn stand() -> Agent {
        Agent::Stand {
            env: EnvConfig::nominal(),
            dofs: 0,
        }
    }

    pub fn hold() -> Agent {
        Agent::Hold {
            env: EnvConfig::nominal(),
            dofs: 0,
        }
    }

    pub fn zero() -> Agent {
        Agent::Zero {
            env: EnvConfig::nominal(),
            dofs: 0,
        }
    }

    pub fn env_config(&self) -> &EnvConfig {
        match self {
            Agent::Stand { env, .. }
            | Agent::Hold { env, .. }
            | Agent::Zero { env, .. }
            | Agent::Policy { env, .. }
            | Agent::Hierarchical { env, .. } => env,
        }
    }

    /// How the joints are driven, and the gains when not the robot's walking gains.
    pub fn drive(&self, ctl: &Control) -> (Drive, Option<PdGains>) {
        match self {
            Agent::Stand { .. } => (Drive::Pd, ctl.stand_gains.clone()),
            Agent::Zero { .. } => (Drive::Limp, None),
            Agent::Hold { .. } | Agent::Policy { .. } | Agent::Hierarchical { .. } => {
                (Drive::Pd, None)
            }
        }
    }

    /// A scripted controller: it reads no observations and follows no command.
    pub fn is_scripted(&self) -> bool {
        matches!(
            self,
            Agent::Stand { .. } | Agent::Hold { .. } | Agent::Zero { .. }
        )
    }

    /// Checks the agent's sizes against the env it is about to act in.
    pub fn check(&mut self, shared: &EnvShared) -> Result<()> {
        match self {
            Agent::Stand { dofs, .. } | Agent::Hold { dofs, .. } | Agent::Zero { dofs, .. } => {
                *dofs = shared.dofs();
                Ok(())
            }
            Agent::Policy { ppo, .. } => fits(ppo, shared),
            Agent::Hierarchical {
                selector,
                goal,
                recovery,
                dofs,
                previous,
                ..
            } => {
                // A new batch: no env has a previous choice yet.
                previous.clear();
                fits(goal, shared)?;
                fits(recovery, shared)?;
                if selector.obs_dim() != selector_dim(shared.actor_dim) {
                    bail!(
                        "the selector takes {} values; this env gives {} observations and \
                         the previous choice, {} (a selector trained before it saw its \
                         previous choice must be retrained)",
                        selector.obs_dim(),
                        shared.actor_dim,
                        selector_dim(shared.actor_dim)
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
            Agent::Stand { dofs, .. } | Agent::Hold { dofs, .. } | Agent::Zero { dofs, .. } => {
                Ok((vec![0.0; envs * *dofs], Vec::new()))
            }
            Agent::Policy { ppo, .. } => Ok((ppo.act_deterministic(actor_obs), Vec::new())),
            Agent::Hierarchical {
                selector,
                goal,
                recovery,
                dofs,
                previous,
                ..
            } => {
                previous.resize(envs, None);
                let choice = selector.select(&selector_obs(goal, actor_obs, previous), false);
                let actions = pick_actions(goal, recovery, actor_obs, &choice, *dofs);
                for (p, c) in previous.iter_mut().zip(&choice) {
                    *p = Some(*c);
                }
                Ok((actions, choice.iter().map(|c| *c == RECOVERY).collect()))
            }
        }
    }

    /// After a batch step: an env whose episode ended starts the next with no previous
    /// choice, as in the selector's training.
    pub fn observe_step(&mut self, infos: &[StepInfo]) {
        if let Agent::Hierarchical { previous, .. } = self {
            for (p, info) in previous.iter_mut().zip(infos) {
                if info.done {
                    *p = None;
                }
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
            Agent::Hold { .. } => "hold".into(),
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
