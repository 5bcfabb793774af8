//! A `train_policy` output: the PPO checkpoint (`policy/`), the actor as ONNX
//! (`actor.onnx`), the env it was trained in (`env.toml`: observations and actions are
//! only meaningful in it), the motion prior's critic (`discriminator/`, with one) and the
//! learning curves (`curves.csv`; as TensorBoard events, `events.out.tfevents.curves`).

use std::path::Path;

use anyhow::{Context, Result, anyhow};

use crate::env::config::EnvConfig;
use crate::learn::discriminator::Discriminator;
use crate::learn::ppo::Ppo;
use crate::train::curves::CurveRow;

/// What a trained policy needs to act again: the learner and its env.
pub struct TrainedPolicy {
    pub ppo: Ppo,
    pub env: EnvConfig,
}

/// The files an acting policy needs, the ones [`copy_runtime`] copies.
/// What acting needs, in Rust (the first three) and outside it (the ONNX actor, which a
/// controller's copies carry too, for the MuJoCo check of the whole controller).
const RUNTIME_FILES: [&str; 4] = [
    "policy/state.json",
    "policy/weights.safetensors",
    "env.toml",
    "actor.onnx",
];

pub fn write(
    out: &Path,
    ppo: &Ppo,
    env: &EnvConfig,
    discriminator: Option<&Discriminator>,
    curves: &[CurveRow],
) -> Result<()> {
    crate::learn::checkpoint::save_policy(ppo, &out.join("policy"))?;
    crate::learn::onnx::export_actor(ppo, &out.join("actor.onnx"))?;
    if let Some(d) = discriminator {
        d.save(&out.join("discriminator"), false)?;
    }
    crate::core::files::write(
        out.join("env.toml"),
        toml::to_string(env).context("env.toml")?,
    )?;
    crate::train::curves::write_csv(&out.join("curves.csv"), curves)?;
    crate::train::curves::write_tfevents(out, curves)
}

/// Whether `dir` looks like a `train_policy` output.
pub fn is_trained_policy(dir: &Path) -> bool {
    dir.join("policy").join("state.json").is_file()
}

pub fn read(dir: &Path) -> Result<TrainedPolicy> {
    let ppo = crate::learn::checkpoint::load(&dir.join("policy"))?;
    let env_path = dir.join("env.toml");
    let env = EnvConfig::load(&env_path).map_err(|e| anyhow!("{}: {e}", env_path.display()))?;
    Ok(TrainedPolicy { ppo, env })
}

/// Copies what acting needs (no optimizer state, curves or ONNX) into `to`, as the
/// controller artifact embeds its two policies.
pub fn copy_runtime(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to.join("policy"))?;
    for f in RUNTIME_FILES {
        std::fs::copy(from.join(f), to.join(f))
            .map_err(|e| anyhow!("cannot copy {}: {e}", from.join(f).display()))?;
    }
    Ok(())
}
