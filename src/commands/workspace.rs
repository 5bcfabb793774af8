//! What every command shares: the workspace (root and store), loading a pipeline with its
//! located errors, the exit codes, and JSON output.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

use crate::core::diag::Diagnostics;
use crate::pipeline::config::{self, Pipeline};
use crate::pipeline::graph::Dag;

/// Exit codes: 0 ok, 1 a stage or check failed, 2 bad configuration or usage, 130 interrupted.
pub const EXIT_FAILED: i32 = 1;
pub const EXIT_CONFIG: i32 = 2;
pub const EXIT_INTERRUPTED: i32 = 130;

/// A configuration error already printed in full; carries the exit code.
#[derive(Debug)]
pub struct ConfigError(pub Diagnostics);

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl std::error::Error for ConfigError {}

pub struct Workspace {
    pub root: PathBuf,
    pub store_dir: PathBuf,
}

impl Workspace {
    pub fn new(root: Option<PathBuf>, store: Option<PathBuf>) -> Result<Workspace> {
        let root = match root {
            Some(r) => std::path::absolute(&r)?,
            None => std::env::current_dir()?,
        };
        if !root.is_dir() {
            bail!("--root {}: not a directory", root.display());
        }
        let store_dir = match store {
            Some(s) => std::path::absolute(s)?,
            None => root.join(".hwcpipe"),
        };
        Ok(Workspace { root, store_dir })
    }

    /// A pipeline argument: as given (relative to the current directory), else under the root.
    pub fn pipeline_path(&self, arg: Option<&Path>) -> PathBuf {
        let arg = arg.map_or_else(
            || PathBuf::from("pipelines/quickstart.toml"),
            Path::to_path_buf,
        );
        if arg.is_absolute() || arg.exists() {
            arg
        } else {
            self.root.join(arg)
        }
    }

    pub fn load(&self, pipeline: Option<&Path>, sets: &[String]) -> Result<(Pipeline, Dag)> {
        let file = self.pipeline_path(pipeline);
        let p = config::load(
            &file,
            &config::LoadOptions {
                root: &self.root,
                sets,
                registry: &crate::stages::registry(),
            },
        )
        .map_err(ConfigError)?;
        let dag = Dag::build(&p).map_err(ConfigError)?;
        Ok((p, dag))
    }
}

pub(super) fn print_json(v: &impl serde::Serialize) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}
