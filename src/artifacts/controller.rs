//! The HWC-LoCo controller (a `train_selector` output: `controller.json`, the Double-DQN
//! `selector/` and copies of the `goal_tracking/` and `recovery/` policies), and the one
//! loader of every kind of controller.

use std::path::Path;

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::policy;
use crate::env::config::EnvConfig;
use crate::eval::Agent;
use crate::learn::dqn::Dqn;

/// `controller.json` (fields in the file's alphabetical order).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ControllerInfo {
    /// The selector's switching penalty.
    pub alpha: f64,
    /// Always `hwcloco`.
    pub kind: String,
    /// The selector's actions, in order.
    pub options: Vec<String>,
    pub robot: String,
}

/// Writes the controller: the selector, copies of both policies and `controller.json`.
pub fn write(
    out: &Path,
    selector: &Dqn,
    goal_dir: &Path,
    recovery_dir: &Path,
    robot: &str,
    alpha: f64,
) -> Result<()> {
    selector.save(&out.join("selector"))?;
    policy::copy_runtime(goal_dir, &out.join("goal_tracking"))?;
    policy::copy_runtime(recovery_dir, &out.join("recovery"))?;
    // The selector for deployment beside the two actors' ONNX files: it reads the raw
    // observation (the goal-tracking policy's normalizer folded in) and the last choice.
    let goal = policy::read(goal_dir)?.ppo;
    crate::learn::onnx::export_selector(selector, &goal, &out.join("selector.onnx"))?;
    let info = ControllerInfo {
        alpha,
        kind: "hwcloco".into(),
        options: vec!["goal_tracking".into(), "recovery".into()],
        robot: robot.into(),
    };
    crate::core::files::write(
        out.join("controller.json"),
        serde_json::to_string_pretty(&info)?,
    )
}

pub fn is_controller(dir: &Path) -> bool {
    dir.join("controller.json").is_file()
}

/// The scripted controllers, by name.
pub const SCRIPTED: [&str; 3] = ["stand", "hold", "zero"];

/// Loads what `spec` names: a scripted controller (`stand`, `hold`, `zero`), or, at
/// `path` (the resolved `@stage`, or the path itself when None), a `train_selector`
/// output, a `train_policy` output or a bare PPO checkpoint directory (`state.json`;
/// default env settings).
pub fn load(spec: &str, path: Option<&Path>) -> Result<Agent> {
    match (spec, path) {
        ("stand", None) => return Ok(Agent::stand()),
        ("hold", None) => return Ok(Agent::hold()),
        ("zero", None) => return Ok(Agent::zero()),
        _ => {}
    }
    let dir = path.unwrap_or(Path::new(spec));
    if is_controller(dir) {
        let goal = policy::read(&dir.join("goal_tracking"))?;
        let recovery = policy::read(&dir.join("recovery"))?;
        return Ok(Agent::Hierarchical {
            selector: Box::new(Dqn::load(&dir.join("selector"))?),
            goal: Box::new(goal.ppo),
            recovery: Box::new(recovery.ppo),
            env: goal.env,
            dofs: 0,
            previous: Vec::new(),
        });
    }
    if policy::is_trained_policy(dir) {
        let p = policy::read(dir)?;
        return Ok(Agent::Policy {
            ppo: Box::new(p.ppo),
            env: p.env,
        });
    }
    if dir.join("state.json").is_file() {
        return Ok(Agent::Policy {
            ppo: Box::new(crate::learn::checkpoint::load(dir)?),
            env: EnvConfig::default(),
        });
    }
    if path.is_some() || dir.exists() {
        bail!(
            "{}: not a controller (a train_selector output with controller.json, a \
             train_policy output with policy/ and env.toml, or a checkpoint with state.json)",
            dir.display()
        );
    }
    bail!(
        "unknown controller `{spec}` (scripted controllers: {}; a train_selector or \
         train_policy output; or a policy checkpoint directory holding state.json)",
        SCRIPTED.join(", ")
    )
}
