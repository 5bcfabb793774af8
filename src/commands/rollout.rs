//! `hwcpipe rollout`: a controller on many envs.

use std::path::{Path, PathBuf};

use anyhow::Result;

use super::workspace::{Workspace, print_json};
use crate::env::config::EnvConfig;
use crate::eval::rollout::{RolloutOptions, RolloutReport};
use crate::sim::world::{Physics, SimOptions};

/// `hwcpipe rollout`'s flags, as the command line gives them.
pub struct RolloutArgs {
    pub robot: String,
    /// A terrain under terrains/ or a path to a terrain TOML.
    pub terrain: String,
    /// Env settings (TOML); None: no noise, no randomization.
    pub env: Option<PathBuf>,
    /// `stand`, `zero`, or a policy checkpoint directory.
    pub controller: String,
    pub seconds: f64,
    pub envs: usize,
    pub seed: u64,
    pub threads: usize,
    /// A continuous random force on the base (N); 0 pushes nothing.
    pub push: f64,
    pub solver_iterations: usize,
    pub pgs_iterations: Option<usize>,
    /// None: the env's `physics` key.
    pub physics: Option<Physics>,
    /// Record env 0 as MCAP.
    pub record: Option<PathBuf>,
    pub json: bool,
}

impl RolloutArgs {
    /// The rollout's options: the terrain built from the rollout's seed (so the same seed
    /// gives the same ground) and the env file read, in that order.
    fn options(&self, root: &Path) -> Result<RolloutOptions> {
        Ok(RolloutOptions {
            envs: self.envs,
            seconds: self.seconds,
            seed: self.seed,
            threads: self.threads,
            push_n: self.push,
            sim: SimOptions::with_iterations(
                self.physics,
                self.solver_iterations,
                self.pgs_iterations,
            ),
            terrain: crate::sim::terrain::load(root, &self.terrain, self.seed)?,
            env: match &self.env {
                Some(p) => Some(EnvConfig::load(p)?),
                None => None,
            },
            record: self.record.clone(),
        })
    }
}

/// `hwcpipe rollout`: a controller on many envs.
pub fn rollout(ws: &Workspace, args: &RolloutArgs) -> Result<i32> {
    let opts = args.options(&ws.root)?;
    let robot = crate::robot::spec::load(&ws.root, &args.robot)?;
    let agent = crate::artifacts::controller::load(&args.controller, None)?;
    let t = std::time::Instant::now();
    let r = crate::eval::rollout::rollout(&robot, agent, &opts)?;
    let secs = t.elapsed().as_secs_f64();
    if args.json {
        print_json(&r)?;
        return Ok(0);
    }
    print_report(&robot.name, &r, secs);
    Ok(0)
}

/// The rollout's figures, one per line, for a reader.
fn print_report(robot: &str, r: &RolloutReport, secs: f64) {
    println!(
        "robot {robot} on {} · {} envs · {} control steps ({} physics steps) in {secs:.1} s",
        r.terrain, r.envs, r.control_steps, r.physics_steps
    );
    println!("fell        {:.1} % of envs", 100.0 * r.fell_fraction);
    println!(
        "base height min {:.3}  mean {:.3}  max {:.3} m",
        r.base_height_min, r.base_height_mean, r.base_height_max
    );
    println!("mean speed  {:.3} m/s", r.mean_speed_mps);
    println!(
        "ZMP phi     mean {:.3}  max {:.3} m (while standing)",
        r.zmp_phi_mean, r.zmp_phi_max
    );
    println!(
        "foot force  {:.2} x body weight (mean)",
        r.foot_force_over_weight
    );
    if r.nan_resets > 0 {
        println!("NaN resets  {}", r.nan_resets);
    }
    println!("state hash  {}", r.state_hash);
}
