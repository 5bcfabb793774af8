//! `hwcpipe selftest`: small problems that prove a build's learning code learns.
//!
//! - `ppo-control`: a 2D point mass pushed to a random target (dense reward); both
//!   policy families must reach a stated score.
//! - `gridworld`: NFPO 5.3 / Figure 6 — sparse reward at either of two goals placed
//!   symmetrically about the start (training spawns anywhere near it, like FPO's grey
//!   cells); from the start the flow must use both goals and the Gaussian must succeed
//!   (its split over the goals, one-sided in NFPO's figure, is reported, not judged).
//! - `dqn-chain`: Double DQN on a chain MDP (a small reward for stepping left at the
//!   start, a large one at the far right end) must find the optimal return.
//! - `discriminator`: the WGAN-GP critic separates expert from policy samples (two
//!   Gaussians 2.8 apart in W1) and keeps its gradient norm on interpolates near 1.
//! - `estimator`: the VAE estimator recovers a hidden base velocity from a 5-frame history
//!   of readings too noisy to use alone (0.2 m/s error each) to below 0.12 m/s.
//! - `resume-exact`: N updates straight equal N/2 + save + restore + N/2, byte for byte.
//! - `nan-guard`: an unbounded flow (`scale_bound = none`) with a huge learning rate trips
//!   the guard, which restores the last good weights and never writes NaN.

use std::collections::BTreeMap;

use anyhow::{Result, bail};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::Serialize;
use serde_json::{Value, json};

use super::nn::uniform;
use super::policy::{PolicySpec, ScaleBound};
use super::ppo::{Ppo, PpoConfig, Rollout, Schedule};

pub const NAMES: &[&str] = &[
    "ppo-control",
    "gridworld",
    "dqn-chain",
    "discriminator",
    "estimator",
    "resume-exact",
    "nan-guard",
];

#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    pub name: String,
    pub passed: bool,
    pub figures: BTreeMap<String, Value>,
}

/// A batch of simple continuous tasks (`envs` copies).
trait Task {
    fn obs_dim(&self) -> usize;
    fn act_dim(&self) -> usize;
    fn reset(&mut self, env: usize, rng: &mut ChaCha8Rng);
    fn observe(&self, env: usize, out: &mut [f32]);
    /// (reward, done, timeout)
    fn step(&mut self, env: usize, action: &[f32]) -> (f32, bool, bool);
}

/// Point mass: position and velocity in 2D, force actions, reward exp(-|d|^2 / 0.1).
struct PointMass {
    state: Vec<[f64; 6]>,
    t: Vec<usize>,
    horizon: usize,
}

impl PointMass {
    /// `envs` point masses with 50-step episodes, reset from a stream seeded `seed`
    /// (returned, so training continues the same stream).
    fn started(envs: usize, seed: u64) -> (PointMass, ChaCha8Rng) {
        let mut task = PointMass {
            state: vec![[0.0; 6]; envs],
            t: vec![0; envs],
            horizon: 50,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for e in 0..envs {
            task.reset(e, &mut rng);
        }
        (task, rng)
    }
}

impl Task for PointMass {
    fn obs_dim(&self) -> usize {
        4
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn reset(&mut self, env: usize, rng: &mut ChaCha8Rng) {
        let mut u = || 2.0 * uniform(rng) - 1.0;
        self.state[env] = [u(), u(), 0.0, 0.0, u(), u()];
        self.t[env] = 0;
    }
    fn observe(&self, env: usize, out: &mut [f32]) {
        let s = &self.state[env];
        out.copy_from_slice(&[
            (s[0] - s[4]) as f32,
            (s[1] - s[5]) as f32,
            s[2] as f32,
            s[3] as f32,
        ]);
    }
    fn step(&mut self, env: usize, a: &[f32]) -> (f32, bool, bool) {
        let s = &mut self.state[env];
        let dt = 0.1;
        for i in 0..2 {
            let f = (a[i] as f64).clamp(-1.0, 1.0);
            s[2 + i] = 0.9 * s[2 + i] + f * dt * 3.0;
            s[i] += s[2 + i] * dt;
        }
        let d2 = (s[0] - s[4]).powi(2) + (s[1] - s[5]).powi(2);
        self.t[env] += 1;
        let timeout = self.t[env] >= self.horizon;
        ((-d2 / 0.1).exp() as f32, false, timeout)
    }
}

/// Two goals at (+-1, 0), start at the origin; reward 1 on entering a goal (radius 0.3),
/// which ends the episode; steps of at most 0.2 per axis.
struct TwoGoals {
    pos: Vec<[f64; 2]>,
    t: Vec<usize>,
    horizon: usize,
    /// The goal the episode ended in: -1 left, +1 right, 0 none.
    pub last_goal: Vec<i32>,
    /// Training starts anywhere in [-s, s] x [-s/2, s/2] (FPO's grey cells); 0: the origin.
    pub spawn: f64,
}

impl Task for TwoGoals {
    fn obs_dim(&self) -> usize {
        3
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn reset(&mut self, env: usize, rng: &mut ChaCha8Rng) {
        let s = self.spawn;
        self.pos[env] = [
            s * (2.0 * uniform(rng) - 1.0),
            0.5 * s * (2.0 * uniform(rng) - 1.0),
        ];
        self.t[env] = 0;
    }
    fn observe(&self, env: usize, out: &mut [f32]) {
        let p = self.pos[env];
        out.copy_from_slice(&[
            p[0] as f32,
            p[1] as f32,
            self.t[env] as f32 / self.horizon as f32,
        ]);
    }
    fn step(&mut self, env: usize, a: &[f32]) -> (f32, bool, bool) {
        let p = &mut self.pos[env];
        for i in 0..2 {
            p[i] += (a[i] as f64).clamp(-1.0, 1.0) * 0.2;
        }
        self.t[env] += 1;
        for (g, x) in [(-1, -1.0), (1, 1.0)] {
            if ((p[0] - x).powi(2) + p[1].powi(2)).sqrt() < 0.3 {
                self.last_goal[env] = g;
                return (1.0, true, false);
            }
        }
        let timeout = self.t[env] >= self.horizon;
        if timeout {
            self.last_goal[env] = 0;
        }
        (0.0, false, timeout)
    }
}

/// Collects `steps` steps from every env with the current policy.
fn collect(
    ppo: &mut Ppo,
    task: &mut dyn Task,
    envs: usize,
    steps: usize,
    rng: &mut ChaCha8Rng,
) -> Rollout {
    let (od, ad) = (task.obs_dim(), task.act_dim());
    let mut r = Rollout {
        envs,
        ..Default::default()
    };
    let mut obs = vec![0.0f32; envs * od];
    for t in 0..steps {
        for e in 0..envs {
            task.observe(e, &mut obs[e * od..(e + 1) * od]);
        }
        let (act, lp) = ppo.act(&obs);
        let v = ppo.values(&obs);
        r.actor_obs.extend_from_slice(&obs);
        r.critic_obs.extend_from_slice(&obs);
        r.actions.extend_from_slice(&act);
        r.log_probs.extend_from_slice(&lp);
        r.values.extend_from_slice(&v);
        for e in 0..envs {
            let (rew, done, timeout) = task.step(e, &act[e * ad..(e + 1) * ad]);
            r.rewards.push(rew);
            r.dones.push(done || timeout);
            r.timeouts.push(timeout);
            if done || timeout {
                task.reset(e, rng);
            }
        }
        let _ = t;
    }
    r
}

fn train(
    ppo: &mut Ppo,
    task: &mut dyn Task,
    envs: usize,
    iterations: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<f64>> {
    let od = task.obs_dim();
    let mut curve = Vec::new();
    for _ in 0..iterations {
        let r = collect(ppo, task, envs, ppo.cfg.steps_per_env, rng);
        let mut last = vec![0.0f32; envs * od];
        for e in 0..envs {
            task.observe(e, &mut last[e * od..(e + 1) * od]);
        }
        let lv = ppo.values(&last);
        let s = ppo.update(&r, &lv)?;
        curve.push(s.mean_reward);
    }
    Ok(curve)
}

fn small(policy: PolicySpec, lr: f64) -> PpoConfig {
    PpoConfig {
        critic_hidden: vec![64, 64],
        learning_rate: lr,
        steps_per_env: 32,
        ..PpoConfig::nfpo(policy)
    }
}

fn gaussian() -> PolicySpec {
    PolicySpec::Gaussian {
        hidden: vec![64, 64],
        init_std: 1.0,
    }
}

fn flow(bound: ScaleBound) -> PolicySpec {
    PolicySpec::Flow {
        layers: 4,
        hidden: vec![64],
        scale_limit: 0.5,
        scale_bound: bound,
    }
}

/// Mean per-step reward of the deterministic policy over fresh episodes.
fn evaluate_point_mass(ppo: &Ppo, seed: u64) -> f64 {
    let envs = 64;
    let (mut task, _) = PointMass::started(envs, seed);
    let mut obs = vec![0.0f32; envs * 4];
    let mut sum = 0.0;
    for _ in 0..50 {
        for e in 0..envs {
            task.observe(e, &mut obs[e * 4..(e + 1) * 4]);
        }
        let a = ppo.act_deterministic(&obs);
        for e in 0..envs {
            sum += task.step(e, &a[e * 2..(e + 1) * 2]).0 as f64;
        }
    }
    sum / (envs * 50) as f64
}

fn ppo_control() -> Result<Outcome> {
    let mut figures = BTreeMap::new();
    let mut passed = true;
    // A policy that does nothing scores about this; the threshold asks for real control.
    let threshold = 0.45;
    for (name, spec) in [("gaussian", gaussian()), ("flow", flow(ScaleBound::Tanh))] {
        let envs = 64;
        let mut ppo = Ppo::new(small(spec, 1e-3), 4, 4, 2, 1)?;
        let (mut task, mut rng) = PointMass::started(envs, 2);
        let before = evaluate_point_mass(&ppo, 99);
        train(&mut ppo, &mut task, envs, 60, &mut rng)?;
        let after = evaluate_point_mass(&ppo, 99);
        figures.insert(format!("{name}_score_before"), json!(before));
        figures.insert(format!("{name}_score_after"), json!(after));
        passed &= after >= threshold && after > before + 0.1;
    }
    figures.insert("threshold".into(), json!(threshold));
    Ok(Outcome {
        name: "ppo-control".into(),
        passed,
        figures,
    })
}

/// Fractions of 100 stochastic rollouts from the start that end in the left and right goal.
fn goal_fractions(ppo: &mut Ppo) -> (f64, f64) {
    let envs = 100;
    let mut task = TwoGoals {
        pos: vec![[0.0; 2]; envs],
        t: vec![0; envs],
        horizon: 20,
        last_goal: vec![0; envs],
        spawn: 0.0,
    };
    let mut ended = vec![false; envs];
    let mut obs = vec![0.0f32; envs * 3];
    for _ in 0..20 {
        for e in 0..envs {
            task.observe(e, &mut obs[e * 3..(e + 1) * 3]);
        }
        let (a, _) = ppo.act(&obs);
        for e in 0..envs {
            if !ended[e] {
                let (_, done, timeout) = task.step(e, &a[e * 2..(e + 1) * 2]);
                ended[e] = done || timeout;
            }
        }
    }
    let left = task.last_goal.iter().filter(|g| **g == -1).count() as f64 / envs as f64;
    let right = task.last_goal.iter().filter(|g| **g == 1).count() as f64 / envs as f64;
    (left, right)
}

fn gridworld() -> Result<Outcome> {
    let mut figures = BTreeMap::new();
    let mut results = BTreeMap::new();
    for (name, spec) in [("flow", flow(ScaleBound::Tanh)), ("gaussian", gaussian())] {
        let envs = 64;
        let mut cfg = small(spec, 3e-4);
        // Positions start at exactly 0: running normalization would blow the first
        // observations up; the raw ones are already of order 1.
        cfg.normalize_obs = false;
        let iters = 150;
        let mut ppo = Ppo::new(cfg, 3, 3, 2, 3)?;
        let mut task = TwoGoals {
            pos: vec![[0.0; 2]; envs],
            t: vec![0; envs],
            horizon: 20,
            last_goal: vec![0; envs],
            spawn: 0.6,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for e in 0..envs {
            task.reset(e, &mut rng);
        }
        train(&mut ppo, &mut task, envs, iters, &mut rng)?;
        let (l, r) = goal_fractions(&mut ppo);
        figures.insert(format!("{name}_goal_fractions"), json!([l, r]));
        figures.insert(format!("{name}_success_rate"), json!(l + r));
        results.insert(name, (l, r));
    }
    let (fl, fr) = results["flow"];
    let (gl, gr) = results["gaussian"];
    // Passed: the flow reaches both goals, the Gaussian learns the task. How the Gaussian
    // splits over the goals (NFPO's Figure 6 shows it committing to one) is reported in
    // `gaussian_goal_fractions` but not judged: a state-dependent Gaussian mean may split
    // by start position, which is still correct learning (it measured 0.9 / 0.1 here).
    let passed = fl + fr >= 0.8 && fl.min(fr) >= 0.2 && gl + gr >= 0.8;
    Ok(Outcome {
        name: "gridworld".into(),
        passed,
        figures,
    })
}

fn weights(ppo: &Ppo, dir: &std::path::Path) -> Result<Vec<u8>> {
    super::checkpoint::save(ppo, dir)?;
    Ok(std::fs::read(dir.join("weights.safetensors"))?)
}

fn resume_exact() -> Result<Outcome> {
    let tmp = tempfile::tempdir()?;
    let run = |split: Option<usize>| -> Result<Vec<u8>> {
        let envs = 16;
        // With an estimator (its weights share the optimizer and the checkpoint).
        let cfg = PpoConfig {
            estimator: Some(super::estimator::EstimatorConfig {
                hidden: vec![16],
                latent: 2,
                fourier_bands: 2,
                ..Default::default()
            }),
            ..small(flow(ScaleBound::Tanh), 1e-3)
        };
        let targets = super::estimator::EstimatorTargets {
            columns: vec![0, 1],
            encoded_from: 1,
            frame: 4,
        };
        let mut ppo = Ppo::with_targets(cfg, 4, 4, 2, Some(targets), 5)?;
        let (mut task, mut rng) = PointMass::started(envs, 6);
        let total = 6;
        match split {
            None => {
                train(&mut ppo, &mut task, envs, total, &mut rng)?;
            }
            Some(k) => {
                train(&mut ppo, &mut task, envs, k, &mut rng)?;
                let dir = tmp.path().join("ckpt");
                super::checkpoint::save(&ppo, &dir)?;
                drop(ppo);
                // The task's own state and stream continue in memory; the learner restarts.
                let mut restored = super::checkpoint::load(&dir)?;
                train(&mut restored, &mut task, envs, total - k, &mut rng)?;
                ppo = restored;
            }
        }
        weights(&ppo, &tmp.path().join(format!("w{split:?}")))
    };
    let straight = run(None)?;
    let resumed = run(Some(3))?;
    let mut figures = BTreeMap::new();
    figures.insert("weight_bytes".into(), json!(straight.len()));
    figures.insert(
        "straight_blake3".into(),
        json!(blake3::hash(&straight).to_hex().to_string()),
    );
    figures.insert(
        "resumed_blake3".into(),
        json!(blake3::hash(&resumed).to_hex().to_string()),
    );
    Ok(Outcome {
        name: "resume-exact".into(),
        passed: straight == resumed,
        figures,
    })
}

fn nan_guard() -> Result<Outcome> {
    let envs = 16;
    let mut cfg = small(flow(ScaleBound::None), 50.0);
    cfg.schedule = Schedule::Fixed;
    cfg.max_grad_norm = 1e9;
    cfg.max_nan_trips = 1000;
    let mut ppo = Ppo::new(cfg, 4, 4, 2, 7)?;
    let (mut task, mut rng) = PointMass::started(envs, 8);
    let mut trips = 0;
    let mut finite = true;
    for _ in 0..20 {
        let r = collect(&mut ppo, &mut task, envs, 16, &mut rng);
        let lv = vec![0.0f32; envs];
        let s = ppo.update(&r, &lv)?;
        trips = s.nan_trips;
        finite &= super::nn::params_finite(&ppo.model);
    }
    // And the repeat limit fails training clearly.
    let mut strict_cfg = small(flow(ScaleBound::None), 50.0);
    strict_cfg.schedule = Schedule::Fixed;
    strict_cfg.max_grad_norm = 1e9;
    strict_cfg.max_nan_trips = 1;
    let mut strict = Ppo::new(strict_cfg, 4, 4, 2, 7)?;
    let mut failed_clearly = false;
    for _ in 0..20 {
        let r = collect(&mut strict, &mut task, envs, 16, &mut rng);
        if let Err(e) = strict.update(&r, &vec![0.0; envs]) {
            failed_clearly = format!("{e}").contains("training diverged");
            break;
        }
    }
    let mut figures = BTreeMap::new();
    figures.insert("nan_trips".into(), json!(trips));
    figures.insert("weights_finite".into(), json!(finite));
    figures.insert("repeat_fails_clearly".into(), json!(failed_clearly));
    Ok(Outcome {
        name: "nan-guard".into(),
        passed: trips > 0 && finite && failed_clearly,
        figures,
    })
}

/// Chain of `n` states; action 1 moves right, 0 left. Stepping left in state 0 pays 0.05
/// and ends; reaching state n-1 pays 1 and ends. Optimal: always right, return
/// gamma^(n-2).
fn dqn_chain() -> Result<Outcome> {
    use super::dqn::{Dqn, DqnConfig};
    let n = 8;
    let cfg = DqnConfig {
        batch_size: 64,
        learning_rate: 1e-3,
        target_update: 50,
        // The chain needs exploration; the selector's defaults (Table 4) start at 0.1.
        epsilon: 1.0,
        epsilon_decay: 0.99,
        epsilon_min: 0.01,
        switch_penalty: 0.0,
        ..DqnConfig::default()
    };
    let gamma = cfg.gamma;
    let mut dqn = Dqn::new(cfg, n, 9);
    let onehot =
        |s: usize| -> Vec<f32> { (0..n).map(|i| if i == s { 1.0 } else { 0.0 }).collect() };
    let step = |s: usize, a: usize| -> (usize, f64, bool) {
        match (s, a) {
            (0, 0) => (0, 0.05, true),
            (_, 0) => (s - 1, 0.0, false),
            (s, _) if s + 1 == n - 1 => (s + 1, 1.0, true),
            (s, _) => (s + 1, 0.0, false),
        }
    };
    // Long enough for the official selector network (a ReLU after every hidden layer),
    // which needs more of the chain's rare full-length episodes than a shallower one.
    for _episode in 0..600 {
        let mut s = 0;
        for _ in 0..3 * n {
            let a = dqn.select(&onehot(s), true)[0];
            let (s2, r, done) = step(s, a);
            dqn.push(&onehot(s), a, r, None, &onehot(s2), done);
            dqn.learn()?;
            s = s2;
            if done {
                break;
            }
        }
        dqn.end_episode();
    }
    // Greedy return from the start.
    let (mut s, mut ret, mut discount, mut steps) = (0, 0.0, 1.0, 0);
    loop {
        let a = dqn.select(&onehot(s), false)[0];
        let (s2, r, done) = step(s, a);
        ret += discount * r;
        discount *= gamma;
        steps += 1;
        s = s2;
        if done || steps >= 3 * n {
            break;
        }
    }
    let optimal = gamma.powi(n as i32 - 2);
    let mut figures = BTreeMap::new();
    figures.insert("greedy_return".into(), json!(ret));
    figures.insert("optimal_return".into(), json!(optimal));
    figures.insert("greedy_steps".into(), json!(steps));
    figures.insert("updates".into(), json!(dqn.updates));
    Ok(Outcome {
        name: "dqn-chain".into(),
        passed: (ret - optimal).abs() < 1e-9,
        figures,
    })
}

fn discriminator() -> Result<Outcome> {
    use super::discriminator::{Discriminator, DiscriminatorConfig};
    use super::nn::normal;
    let d = 8;
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let draw = |shift: f64, n: usize, rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..n * d).map(|_| (normal(rng) + shift) as f32).collect()
    };
    let expert = draw(0.5, 4096, &mut rng);
    let cfg = DiscriminatorConfig {
        hidden: vec![64, 64],
        batch_size: 256,
        expert_fetch: 256,
        learning_rate: 1e-3,
        gradient_penalty: 10.0,
        ..DiscriminatorConfig::default()
    };
    let mut disc = Discriminator::new(cfg, d, expert, 11);
    disc.push_policy(&draw(-0.5, 4096, &mut rng));
    let mut last = Default::default();
    for _ in 0..300 {
        last = disc.update()?;
    }
    let (e, p) = (draw(0.5, 1000, &mut rng), draw(-0.5, 1000, &mut rng));
    let mean = |v: Vec<f32>| v.iter().map(|x| *x as f64).sum::<f64>() / v.len() as f64;
    let gap = mean(disc.reward(&e)) - mean(disc.reward(&p));
    let mut figures = BTreeMap::new();
    figures.insert("expert_minus_policy".into(), json!(gap));
    figures.insert("true_w1".into(), json!((d as f64).sqrt()));
    figures.insert("interpolate_grad_norm".into(), json!(last.grad_norm));
    figures.insert("gradient_penalty".into(), json!(last.gradient_penalty));
    Ok(Outcome {
        name: "discriminator".into(),
        passed: gap > 1.0 && (last.grad_norm - 1.0).abs() < 0.3,
        figures,
    })
}

fn estimator() -> Result<Outcome> {
    use super::estimator::{Estimator, EstimatorConfig};
    use super::nn::normal;
    let frames = 5;
    // Each frame carries the hidden velocity under heavy sensor noise (sigma 0.25, about
    // 0.2 m/s mean absolute error from one frame); the estimator must pool the history.
    // phi = 0.1 |v_xy| stands in for the ZMP feature.
    let batch = |rng: &mut ChaCha8Rng, n: usize| {
        let (mut hist, mut obs, mut next, mut explicit) = (vec![], vec![], vec![], vec![]);
        for _ in 0..n {
            let v: Vec<f64> = (0..3).map(|_| 2.0 * uniform(rng) - 1.0).collect();
            for k in 0..frames {
                for vi in &v {
                    let x = (vi + 0.25 * normal(rng)) as f32;
                    hist.push(x);
                    if k == 0 {
                        obs.push(x);
                    }
                }
            }
            next.extend(v.iter().map(|vi| (vi + 0.25 * normal(rng)) as f32));
            explicit.extend(v.iter().map(|x| *x as f32));
            explicit.push((0.1 * (v[0] * v[0] + v[1] * v[1]).sqrt()) as f32);
        }
        (hist, obs, next, explicit)
    };
    let cfg = EstimatorConfig {
        hidden: vec![64, 64],
        latent: 4,
        ..EstimatorConfig::default()
    };
    let mut est = Estimator::new(cfg, 1e-3, 3 * frames, 3, 4, 12);
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for _ in 0..600 {
        let (h, o, n, e) = batch(&mut rng, 256);
        est.update(&h, &o, &n, &e)?;
    }
    let (h, _, _, e) = batch(&mut rng, 1000);
    let (pred, _) = est.estimate(&h);
    let mut err = 0.0;
    for i in 0..1000 {
        for j in 0..3 {
            err += (pred[i * 4 + j] - e[i * 4 + j]).abs() as f64;
        }
    }
    let mae = err / 3000.0;
    let mut figures = BTreeMap::new();
    figures.insert("velocity_mae".into(), json!(mae));
    figures.insert("bound".into(), json!(0.12));
    figures.insert(
        "single_frame_mae".into(),
        json!(0.25 * (2.0f64 / std::f64::consts::PI).sqrt()),
    );
    Ok(Outcome {
        name: "estimator".into(),
        passed: mae < 0.12,
        figures,
    })
}

/// Runs one check by name.
pub fn run(name: &str) -> Result<Outcome> {
    match name {
        "ppo-control" => ppo_control(),
        "gridworld" => gridworld(),
        "dqn-chain" => dqn_chain(),
        "discriminator" => discriminator(),
        "estimator" => estimator(),
        "resume-exact" => resume_exact(),
        "nan-guard" => nan_guard(),
        other => bail!("unknown selftest `{other}` (known: {})", NAMES.join(", ")),
    }
}
