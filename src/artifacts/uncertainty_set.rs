//! An `uncertainty_set` output: `states.safetensors` (tensors `extreme` and `normal`, rows
//! of `env::start_states::columns`), `perturbation.toml` (the env as collected: the model a
//! recovery stage trains under) and `stats.json` (per column and set).

use std::path::Path;

use anyhow::{Context, Result, anyhow};

use crate::env::config::EnvConfig;
use crate::env::start_states::{self, StateTable};

pub fn write(
    out: &Path,
    extreme: &StateTable,
    normal: &StateTable,
    perturbation: &EnvConfig,
    stats: &impl serde::Serialize,
) -> Result<()> {
    start_states::save(
        &out.join("states.safetensors"),
        &[("extreme", extreme), ("normal", normal)],
    )?;
    crate::core::files::write(
        out.join("perturbation.toml"),
        toml::to_string(perturbation).context("perturbation.toml")?,
    )?;
    crate::core::files::write(out.join("stats.json"), serde_json::to_string_pretty(stats)?)
}

/// The perturbation model and the extreme states.
pub fn read(dir: &Path) -> Result<(EnvConfig, StateTable)> {
    let p = dir.join("perturbation.toml");
    let model = EnvConfig::load(&p).map_err(|e| anyhow!("{}: {e}", p.display()))?;
    let states = start_states::load(&dir.join("states.safetensors"), "extreme")?;
    Ok((model, states))
}
