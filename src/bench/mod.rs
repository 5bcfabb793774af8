//! `hwcpipe bench ...`: throughput and latency figures, never asserted by tests.

mod train;

pub use train::{TrainBench, train};

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use rand_chacha::rand_core::SeedableRng;

use anyhow::{Context, Result, bail};
use serde_json::json;

/// Wall time of `hwcpipe run` on a fully cached pipeline of `stages` command stages
/// (layers of five, each stage needing the whole layer above), as a user sees it:
/// a fresh process each time, including start-up, hashing, verification and the lock.
pub fn engine_cached(stages: usize, repeat: usize, json_out: bool) -> Result<i32> {
    let dir = tempfile::tempdir()?;
    let root = dir.path();
    std::fs::create_dir_all(root.join("pipelines"))?;
    std::fs::create_dir_all(root.join("data"))?;
    crate::core::files::write(root.join("data/input.txt"), "bench input\n")?;
    let mut toml = String::from("[pipeline]\nname = \"bench\"\nseed = 1\n");
    for i in 0..stages {
        let layer = i / 5;
        toml.push_str(&format!("\n[stages.s{i:03}]\nkind = \"command\"\n"));
        toml.push_str(&format!(
            "run = \"cat $HWCPIPE_IN_DATA > out.txt; echo {i} >> out.txt; echo '{{\\\"value\\\": {i}}}' > metrics.json\"\n"
        ));
        toml.push_str("inputs = { data = \"data/input.txt\" }\n");
        if layer > 0 {
            let needs: Vec<String> = ((layer - 1) * 5..layer * 5)
                .filter(|j| *j < stages)
                .map(|j| format!("\"s{j:03}\""))
                .collect();
            toml.push_str(&format!("needs = [{}]\n", needs.join(", ")));
        }
    }
    let pipeline = root.join("pipelines/bench.toml");
    crate::core::files::write(&pipeline, toml)?;
    let exe = std::env::current_exe()?;
    let run_once = || -> Result<f64> {
        let t = Instant::now();
        let out = Command::new(&exe)
            .args(["--root"])
            .arg(root)
            .arg("run")
            .arg(&pipeline)
            .output()
            .context("cannot run hwcpipe")?;
        let secs = t.elapsed().as_secs_f64();
        if !out.status.success() {
            bail!(
                "bench pipeline failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        Ok(secs)
    };
    let cold = run_once()?;
    check_all_cached(&exe, root, &pipeline)?;
    let mut times: Vec<f64> = (0..repeat.max(1))
        .map(|_| run_once())
        .collect::<Result<_>>()?;
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    if json_out {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "bench": "engine-cached-run", "stages": stages, "repeat": times.len(),
                "cold_run_s": cold, "cached_min_s": times[0], "cached_median_s": median,
                "cached_mean_s": mean, "cached_max_s": times[times.len() - 1],
            }))?
        );
    } else {
        println!(
            "fully cached `hwcpipe run`, {stages} stages, {} runs:",
            times.len()
        );
        println!(
            "  min {:.1} ms   median {:.1} ms   mean {:.1} ms   max {:.1} ms   (first, uncached run: {:.0} ms)",
            times[0] * 1e3,
            median * 1e3,
            mean * 1e3,
            times[times.len() - 1] * 1e3,
            cold * 1e3
        );
    }
    Ok(0)
}

fn check_all_cached(exe: &Path, root: &Path, pipeline: &Path) -> Result<()> {
    let out = Command::new(exe)
        .arg("--root")
        .arg(root)
        .arg("run")
        .arg(pipeline)
        .output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() || text.lines().any(|l| !l.starts_with("cached")) {
        bail!("the second run was not fully cached:\n{text}");
    }
    Ok(())
}

/// Simulation throughput of the stand controller on `envs` robots for `steps` control
/// steps each.
#[allow(clippy::too_many_arguments)]
pub fn env(
    root: &Path,
    robot: &str,
    terrain: &str,
    envs: usize,
    steps: u64,
    threads: usize,
    bare: bool,
    sim: crate::sim::world::SimOptions,
    json_out: bool,
) -> Result<i32> {
    let physics = sim.physics.unwrap_or_default();
    let (solver_iterations, pgs_iterations) = match physics {
        crate::sim::world::Physics::Rapier => (sim.solver_iterations, sim.pgs_iterations),
        crate::sim::world::Physics::Tree => (1, sim.tree_iterations),
    };
    use crate::eval::rollout::{RolloutOptions, rollout};
    let robot = crate::robot::spec::load(root, robot)?;
    let hz = robot.control.as_ref().map_or(100.0, |c| c.control_hz);
    let opts = RolloutOptions {
        envs,
        seconds: steps as f64 / hz,
        seed: 0,
        threads,
        push_n: 0.0,
        sim,
        terrain: crate::sim::terrain::load(root, terrain, 0)?,
        env: None,
        record: None,
    };
    let t = Instant::now();
    let r = if bare {
        bare_worlds(&robot, &opts)?
    } else {
        rollout(&robot, crate::eval::Agent::stand(), &opts)?
    };
    let secs = t.elapsed().as_secs_f64();
    let env_steps = r.control_steps as f64 * envs as f64 / secs;
    let physics_rate = r.physics_steps as f64 / secs;
    let threads_used = if threads == 0 {
        rayon::current_num_threads()
    } else {
        threads
    };
    if json_out {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "bench": if bare { "physics" } else { "env" }, "physics": physics.name(), "robot": robot.name, "terrain": r.terrain, "envs": envs, "threads": threads_used,
                "solver_iterations": solver_iterations, "pgs_iterations": pgs_iterations, "control_steps": r.control_steps,
                "seconds": secs, "env_steps_per_s": env_steps, "physics_steps_per_s": physics_rate,
                "fell_fraction": r.fell_fraction,
            }))?
        );
    } else {
        println!(
            "{}{} on {} · {} physics · {envs} envs · {threads_used} threads{}: {env_steps:.0} env steps/s, {physics_rate:.0} physics steps/s ({:.0} per thread); fell {:.0} %",
            robot.name,
            if bare { " (bare worlds)" } else { "" },
            r.terrain,
            physics.name(),
            if physics == crate::sim::world::Physics::Rapier {
                format!(" · {solver_iterations}x{pgs_iterations} solver iterations")
            } else {
                format!(" · {pgs_iterations} contact sweeps")
            },
            physics_rate / threads_used as f64,
            100.0 * r.fell_fraction
        );
    }
    Ok(0)
}

/// `opts.envs` worlds of `robot` held by the stand gains at the standing pose for `opts.seconds`,
/// stepped in parallel with nothing else: the simulator's own throughput.
fn bare_worlds(
    robot: &crate::robot::spec::Robot,
    opts: &crate::eval::rollout::RolloutOptions,
) -> Result<crate::eval::rollout::RolloutReport> {
    use crate::sim::world::{Dynamics, RobotWorld};
    use rayon::prelude::*;
    let ctl = robot
        .control
        .as_ref()
        .context("the robot has no control settings")?;
    let q = &ctl.default_q;
    let base = nalgebra::Isometry3::translation(0.0, 0.0, robot.standing_height(q) + 0.002);
    let steps = (opts.seconds * ctl.control_hz).round() as u64;
    let mut worlds = (0..opts.envs)
        .map(|_| {
            RobotWorld::new(
                robot,
                &base,
                q,
                &opts.sim,
                &opts.terrain,
                &Dynamics::default(),
            )
        })
        .collect::<Result<Vec<_>>>()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads)
        .build()?;
    // The scripted stand controller's gains, as `bench env` without --bare.
    let gains = ctl.stand_gains.clone().unwrap_or_else(|| ctl.pd.clone());
    pool.install(|| {
        worlds.par_iter_mut().for_each(|w| {
            w.set_pd(q, &gains.stiffness, &gains.damping, &gains.torque_limit);
            for _ in 0..steps {
                w.step();
            }
        })
    });
    let heights: Vec<f64> = worlds.iter().map(|w| w.base_pose().translation.z).collect();
    let fell = heights
        .iter()
        .filter(|h| **h < 0.5 * ctl.nominal_base_height)
        .count();
    let (lo, hi) = heights
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), h| {
            (a.min(*h), b.max(*h))
        });
    let mean = heights.iter().sum::<f64>() / heights.len().max(1) as f64;
    Ok(crate::eval::rollout::RolloutReport {
        robot: robot.name.clone(),
        terrain: opts.terrain.name.clone(),
        envs: opts.envs,
        control_steps: steps,
        physics_steps: steps * opts.envs as u64 * worlds[0].control_substeps() as u64,
        fell_fraction: fell as f64 / opts.envs as f64,
        base_height_min: lo,
        base_height_mean: mean,
        base_height_max: hi,
        mean_speed_mps: 0.0,
        zmp_phi_mean: 0.0,
        zmp_phi_max: 0.0,
        foot_force_over_weight: 0.0,
        nan_resets: 0,
        state_hash: String::new(),
    })
}

/// PPO update throughput for HWC-LoCo's Table 10 networks (Gaussian, obs 65 -> 19 actions)
/// and NFPO's URG flow (4 couplings x [64], obs 47 -> 12), one minibatch of `batch`
/// samples per update, on 1 and 2 threads; and actor inference latency for 64 observations.
pub fn learn(batch: usize, repeat: usize, only: Option<&str>, json_out: bool) -> Result<i32> {
    let wanted = |name: &str| only.is_none_or(|o| name.contains(o));
    let configs = learn_configs();
    if !configs.iter().any(|c| wanted(c.name)) {
        let names: Vec<&str> = configs.iter().map(|c| c.name).collect();
        bail!(
            "--only {}: no configuration matches (there are {})",
            only.unwrap_or(""),
            names.join(", ")
        );
    }
    let mut rows = Vec::new();
    for config in configs.iter().filter(|c| wanted(c.name)) {
        for threads in [1usize, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?;
            let row = pool.install(|| time_ppo(config, batch, repeat))?;
            rows.push(json!({
                "config": config.name, "threads": threads, "batch": batch,
                "update_s": row.update_s, "samples_per_s": batch as f64 / row.update_s,
                "inference_64_ms": row.inference_64_s * 1e3,
            }));
        }
    }
    if json_out {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print_learn_rows(&rows);
    }
    Ok(0)
}

/// A network `bench learn` times: the actor, the critic's hidden layers and the sizes.
struct LearnConfig {
    name: &'static str,
    policy: crate::learn::policy::PolicySpec,
    critic: Vec<usize>,
    obs: usize,
    actions: usize,
}

/// HWC-LoCo's Table 10 Gaussian policy and NFPO's URG flow.
fn learn_configs() -> [LearnConfig; 2] {
    use crate::learn::policy::{PolicySpec, ScaleBound};
    [
        LearnConfig {
            name: "hwcloco_gaussian_512_256_128",
            policy: PolicySpec::Gaussian {
                hidden: vec![512, 256, 128],
                init_std: 1.0,
            },
            critic: vec![512, 256, 128],
            obs: 65,
            actions: 19,
        },
        LearnConfig {
            name: "nfpo_flow_4x64",
            policy: PolicySpec::Flow {
                layers: 4,
                hidden: vec![64],
                scale_limit: 0.5,
                scale_bound: ScaleBound::Tanh,
            },
            critic: vec![32],
            obs: 47,
            actions: 12,
        },
    ]
}

/// Medians of one configuration on the current thread pool.
struct PpoTimes {
    /// One PPO update of the whole minibatch.
    update_s: f64,
    /// The deterministic actor on 64 observations.
    inference_64_s: f64,
}

/// Times PPO updates (after a warm-up) and actor inference for one configuration.
fn time_ppo(config: &LearnConfig, batch: usize, repeat: usize) -> Result<PpoTimes> {
    use crate::learn::ppo::{Ppo, PpoConfig};
    let cfg = PpoConfig {
        policy: config.policy.clone(),
        critic_hidden: config.critic.clone(),
        epochs: 1,
        minibatches: 1,
        normalize_obs: false,
        ..PpoConfig::default()
    };
    let mut ppo = Ppo::new(cfg, config.obs, config.obs, config.actions, 0)?;
    let r = random_rollout(&mut ppo, batch, config.obs);
    let last = vec![0.0f32; batch];
    ppo.update(&r, &last)?; // warm-up
    let mut times = Vec::with_capacity(repeat);
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        ppo.update(&r, &last)?;
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let update_s = times[times.len() / 2];
    let probe = r.actor_obs[..64 * config.obs].to_vec();
    let mut lat = Vec::with_capacity(100);
    for _ in 0..100 {
        let t = Instant::now();
        let _ = ppo.act_deterministic(&probe);
        lat.push(t.elapsed().as_secs_f64());
    }
    lat.sort_by(f64::total_cmp);
    Ok(PpoTimes {
        update_s,
        inference_64_s: lat[50],
    })
}

/// One step of `batch` envs with random observations and rewards (seeded), the actions,
/// log-probabilities and values the policy gives them: a minibatch to update on.
fn random_rollout(
    ppo: &mut crate::learn::ppo::Ppo,
    batch: usize,
    obs: usize,
) -> crate::learn::ppo::Rollout {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut r = crate::learn::ppo::Rollout {
        envs: batch,
        ..Default::default()
    };
    r.actor_obs = (0..batch * obs)
        .map(|_| crate::learn::nn::normal(&mut rng) as f32)
        .collect();
    r.critic_obs = r.actor_obs.clone();
    let (a, lp) = ppo.act(&r.actor_obs);
    r.actions = a;
    r.log_probs = lp;
    r.values = ppo.values(&r.critic_obs);
    r.rewards = (0..batch)
        .map(|_| crate::learn::nn::normal(&mut rng) as f32)
        .collect();
    r.dones = vec![false; batch];
    r.timeouts = vec![false; batch];
    r
}

/// `bench learn`'s rows for a reader, after the numerics this build uses.
fn print_learn_rows(rows: &[serde_json::Value]) {
    println!("{}", crate::numerics::describe());
    for r in rows {
        println!(
            "{:<30} {} thread(s): {:>9.0} samples/s per PPO minibatch of {}; actor on 64 obs {:.3} ms",
            r["config"].as_str().unwrap_or(""),
            r["threads"],
            r["samples_per_s"].as_f64().unwrap_or(0.0),
            r["batch"],
            r["inference_64_ms"].as_f64().unwrap_or(0.0)
        );
    }
}
