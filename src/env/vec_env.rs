//! N locomotion envs stepped in parallel with rayon.
//!
//! Each env owns its world and its random stream, and results are gathered by env index,
//! so the batch is bit-identical for any thread count; only the batch-wide curriculum
//! progress (which switches malicious commands on) is a reduction, done in index order.

use std::sync::Arc;

use anyhow::Result;
use rayon::prelude::*;

use super::locomotion::{EnvShared, LocoEnv, StepInfo};

pub struct VecEnv {
    pub shared: Arc<EnvShared>,
    pub envs: Vec<LocoEnv>,
    pool: rayon::ThreadPool,
    /// `[envs x actor_dim]` and `[envs x critic_dim]`, row-major, after the last step.
    pub actor_obs: Vec<f32>,
    pub critic_obs: Vec<f32>,
    pub infos: Vec<StepInfo>,
}

impl VecEnv {
    /// `threads = 0` uses one thread per core.
    pub fn new(shared: Arc<EnvShared>, envs: usize, seed: u64, threads: usize) -> Result<VecEnv> {
        fits_in_memory(envs)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        let s = &shared;
        let list: Vec<Result<LocoEnv>> = pool.install(|| {
            (0..envs as u64)
                .into_par_iter()
                .map(|i| LocoEnv::new(s, i, seed))
                .collect()
        });
        let list: Vec<LocoEnv> = list.into_iter().collect::<Result<_>>()?;
        let mut v = VecEnv {
            actor_obs: vec![0.0; envs * shared.actor_dim],
            critic_obs: vec![0.0; envs * shared.critic_dim],
            infos: vec![StepInfo::default(); envs],
            shared,
            envs: list,
            pool,
        };
        v.observe_all();
        Ok(v)
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    fn observe_all(&mut self) {
        let s = &self.shared;
        let (a, c) = (s.actor_dim, s.critic_dim);
        let envs = &mut self.envs;
        let (actor, critic) = (&mut self.actor_obs, &mut self.critic_obs);
        self.pool.install(|| {
            envs.par_iter_mut()
                .zip(actor.par_chunks_mut(a))
                .zip(critic.par_chunks_mut(c))
                .for_each(|((e, ao), co)| e.observe(s, ao, co));
        });
    }

    /// Steps every env with its row of `actions` (`[envs x dofs]`) and refreshes the
    /// observations; envs that finished an episode are already reset.
    pub fn step(&mut self, actions: &[f32]) -> Result<()> {
        let n = self.shared.dofs();
        anyhow::ensure!(
            actions.len() == self.envs.len() * n,
            "{} actions for {} envs x {} dofs",
            actions.len(),
            self.envs.len(),
            n
        );
        self.update_malicious();
        let s = &self.shared;
        let (a, c) = (s.actor_dim, s.critic_dim);
        let envs = &mut self.envs;
        let (actor, critic, infos) = (&mut self.actor_obs, &mut self.critic_obs, &mut self.infos);
        let results: Vec<Result<()>> = self.pool.install(|| {
            envs.par_iter_mut()
                .zip(actions.par_chunks(n))
                .zip(actor.par_chunks_mut(a))
                .zip(critic.par_chunks_mut(c))
                .zip(infos.par_iter_mut())
                .map(|((((e, act), ao), co), info)| {
                    *info = e.step(s, act)?;
                    e.observe(s, ao, co);
                    Ok(())
                })
                .collect()
        });
        results.into_iter().collect()
    }

    /// Restarts every env (see `LocoEnv::restart`) on the given levels.
    pub fn restart(&mut self, seed: u64, epoch: u64, levels: Option<&[usize]>) -> Result<()> {
        if let Some(l) = levels {
            anyhow::ensure!(
                l.len() == self.envs.len(),
                "{} levels for {} envs",
                l.len(),
                self.envs.len()
            );
            for (e, &lv) in self.envs.iter_mut().zip(l) {
                e.level = lv.min(self.shared.terrain.levels.saturating_sub(1));
            }
        }
        let s = &self.shared;
        let envs = &mut self.envs;
        let results: Vec<Result<()>> = self.pool.install(|| {
            envs.par_iter_mut()
                .map(|e| e.restart(s, seed, epoch))
                .collect()
        });
        results.into_iter().collect::<Result<()>>()?;
        self.observe_all();
        Ok(())
    }

    /// The discriminator input s^d of every env, `[envs x dim]` in env order.
    pub fn motion_features(&self) -> Vec<f32> {
        let s = &self.shared;
        let rows: Vec<Vec<f32>> = self.pool.install(|| {
            self.envs
                .par_iter()
                .map(|e| {
                    let mut v = Vec::new();
                    e.motion_features(s, &mut v);
                    v
                })
                .collect()
        });
        rows.concat()
    }

    pub fn levels(&self) -> Vec<usize> {
        self.envs.iter().map(|e| e.level).collect()
    }

    /// Mean terrain level over the batch as a fraction of the last level.
    pub fn curriculum_progress(&self) -> f64 {
        let levels = self.shared.terrain.levels;
        if levels <= 1 || self.envs.is_empty() {
            return 0.0;
        }
        let sum: usize = self.envs.iter().map(|e| e.level).sum();
        sum as f64 / self.envs.len() as f64 / (levels - 1) as f64
    }

    /// The command curriculum at `progress` (see `CommandCurriculum`): every env draws its
    /// next commands from these ranges. Nothing changes where the curriculum is off.
    pub fn set_command_progress(&mut self, progress: f64) {
        let c = &self.shared.cfg.commands;
        if !c.curriculum.enabled {
            return;
        }
        let ranges = c.curriculum.ranges(c, progress);
        for e in &mut self.envs {
            e.command_ranges = Some(ranges);
        }
    }

    fn update_malicious(&mut self) {
        let c = &self.shared.cfg.commands;
        if !c.malicious {
            return;
        }
        // A flat world has no curriculum to pass: malicious commands are on from the start.
        let on = self.shared.terrain.levels <= 1
            || self.curriculum_progress() >= c.malicious_after_progress;
        for e in &mut self.envs {
            e.malicious = on;
        }
    }

    /// blake3 over every env's full physical state, in env order.
    pub fn state_hash(&self) -> String {
        let mut bytes = Vec::new();
        let mut h = blake3::Hasher::new();
        for e in &self.envs {
            bytes.clear();
            e.world().state_bytes(&mut bytes);
            h.update(&bytes);
        }
        h.finalize().to_hex().to_string()
    }
}

/// What one env holds while training, measured (rollout of the 10-DoF H1: ~115 KB per
/// env; the rollout buffers add the rest): an upper estimate for the check below.
const BYTES_PER_ENV: u64 = 150 * 1024;

/// A batch that cannot fit in the memory this machine has free is refused before any
/// of it is allocated (an allocation failure aborts the process with no word of `envs`).
fn fits_in_memory(envs: usize) -> Result<()> {
    let need = envs as u64 * BYTES_PER_ENV;
    let available = std::fs::read_to_string("/proc/meminfo").ok().and_then(|m| {
        m.lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .map(|kb| kb * 1024)
    });
    match available {
        Some(free) if need > free => anyhow::bail!(
            "envs = {envs} needs about {:.1} GB ({} KB per env) and this machine has {:.1} GB \
             available",
            need as f64 / 1e9,
            BYTES_PER_ENV / 1024,
            free as f64 / 1e9
        ),
        _ => Ok(()),
    }
}
