//! The Wasserstein motion prior (HWC-LoCo eq. 7, 9; Table 11): a critic f_d on the
//! discriminator input s^d, trained to score expert motion above policy motion with a
//! gradient penalty on interpolates, and the style reward lambda * f_d(s^d).
//!
//! The penalty needs grad_x f_d(x) inside the loss. Instead of double backward, the input
//! gradient of the MLP is written out with differentiable ops — for
//! f = W_L^T s(z_{L-1}), z_k = W_k^T h_{k-1} + b_k: grad = W_1 diag(s'(z_1)) ... W_L — so
//! one ordinary backward pass reaches the weights through it.

use anyhow::Result;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::activation::{elu, elu_slope};
use super::nn::{Mlp, matrix, train_device, uniform, values};

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DiscriminatorConfig {
    #[schemars(length(min = 1), inner(range(min = 1, max = crate::learn::MAX_WIDTH)))]
    pub hidden: Vec<usize>,
    pub replay_size: usize,
    pub expert_buffer: usize,
    /// Expert samples drawn per update.
    pub expert_fetch: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// beta of eq. (7).
    pub gradient_penalty: f64,
    /// lambda of eq. (9).
    pub reward_scale: f64,
}

impl Default for DiscriminatorConfig {
    /// HWC-LoCo Table 11.
    fn default() -> Self {
        DiscriminatorConfig {
            hidden: vec![1024, 512],
            replay_size: 500_000,
            expert_buffer: 200_000,
            expert_fetch: 512,
            batch_size: 4096,
            learning_rate: 2e-5,
            gradient_penalty: 1.0,
            reward_scale: 1.0,
        }
    }
}

impl DiscriminatorConfig {
    /// Settings out of range, as (key, message); the stage locates them in the file.
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        for (key, v) in [
            ("replay_size", self.replay_size),
            ("expert_buffer", self.expert_buffer),
            ("expert_fetch", self.expert_fetch),
            ("batch_size", self.batch_size),
        ] {
            if v == 0 {
                out.push((key, "must be at least 1".to_string()));
            }
        }
        if self.hidden.contains(&0) {
            out.push(("hidden", "every layer needs at least one unit".to_string()));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            out.push(("learning_rate", "must be a positive number".to_string()));
        }
        for (key, v) in [
            ("gradient_penalty", self.gradient_penalty),
            ("reward_scale", self.reward_scale),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                out.push((key, "must be a number >= 0".to_string()));
            }
        }
        out
    }
}

/// f_d(x) ([N]) and its gradient with respect to x ([N, in]), both differentiable.
pub fn forward_with_input_grad(net: &Mlp, x: Tensor<2>) -> (Tensor<1>, Tensor<2>) {
    let n = net.layers.len();
    let mut h = x;
    let mut slopes = Vec::with_capacity(n);
    for (i, l) in net.layers.iter().enumerate() {
        let z = l.forward(h);
        if i + 1 < n {
            // ELU'(z) from ELU's output, differentiable through it: the penalty's
            // gradient needs ELU''(z) = exp(z) below 0.
            h = elu(z);
            slopes.push(elu_slope(h.clone()));
        } else {
            h = z;
        }
    }
    let out = h.squeeze_dim::<1>(1);
    // Back through the layers: g_{k-1} = (g_k * s'(z_k)) W_k^T.
    let [rows, _] = out.clone().unsqueeze_dim::<2>(1).dims();
    let last = &net.layers[n - 1];
    let w_last = last.weight.val(); // [h, 1]
    let mut g = w_last
        .transpose()
        .expand([rows, last.weight.val().dims()[0]]);
    for k in (0..n - 1).rev() {
        g = g * slopes[k].clone();
        g = g.matmul(net.layers[k].weight.val().transpose());
    }
    (out, g)
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct DiscriminatorStats {
    /// E_expert[f] - E_policy[f]: the Wasserstein estimate.
    pub wasserstein: f64,
    pub gradient_penalty: f64,
    /// Mean ||grad f|| on the interpolates (near 1 when the penalty holds).
    pub grad_norm: f64,
    pub loss: f64,
}

#[derive(Serialize, Deserialize)]
struct DiscriminatorState {
    format: u32,
    config: DiscriminatorConfig,
    dim: usize,
    replay_next: usize,
    rng_seed: [u8; 32],
    rng_stream: u64,
    rng_word_pos: u128,
}

pub struct Discriminator {
    pub cfg: DiscriminatorConfig,
    pub net: Mlp,
    optim: ModuleOptimizer,
    device: Device,
    pub dim: usize,
    /// Policy samples (ring buffer, rows of `dim`).
    replay: Vec<f32>,
    replay_next: usize,
    pub expert: Vec<f32>,
    pub rng: ChaCha8Rng,
    bad_updates: u32,
}

impl Discriminator {
    pub fn new(cfg: DiscriminatorConfig, dim: usize, expert: Vec<f32>, seed: u64) -> Discriminator {
        let device = train_device();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let net = Mlp::new(&mut rng, dim, &cfg.hidden, 1, 1.0, &device)
            .map(&mut super::nn::RenumberIds(0));
        // The expert buffer keeps at most `expert_buffer` rows, spread over the data.
        let rows = expert.len() / dim.max(1);
        let keep = rows.min(cfg.expert_buffer.max(1));
        let expert = if keep < rows {
            (0..keep)
                .flat_map(|i| {
                    let r = i * rows / keep;
                    expert[r * dim..(r + 1) * dim].to_vec()
                })
                .collect()
        } else {
            expert
        };
        Discriminator {
            net,
            optim: AdamConfig::new().with_epsilon(1e-8).init(),
            device,
            dim,
            replay: Vec::new(),
            replay_next: 0,
            expert,
            rng,
            cfg,
            bad_updates: 0,
        }
    }

    /// Writes the critic and its RNG position into `dir`; with `training_state`, also
    /// its Adam state and the replay, which resuming needs (burn's optimizer record is
    /// not byte-stable across processes, so artifacts leave it out). The expert data is
    /// an input and is not copied.
    pub fn save(&self, dir: &std::path::Path, training_state: bool) -> Result<()> {
        std::fs::create_dir_all(dir)?;
        super::checkpoint::save_params(&self.net, &dir.join("weights.safetensors"))?;
        if training_state {
            let opt = dir.join("optimizer.bpk");
            self.optim
                .save(&opt)
                .map_err(|e| anyhow::anyhow!("cannot write {}: {e:?}", opt.display()))?;
            let replay: Vec<u8> = self.replay.iter().flat_map(|v| v.to_le_bytes()).collect();
            crate::core::files::write(dir.join("replay.f32"), replay)?;
        }
        let state = DiscriminatorState {
            format: 1,
            config: self.cfg.clone(),
            dim: self.dim,
            replay_next: self.replay_next,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos(),
        };
        crate::core::files::write(
            dir.join("state.json"),
            serde_json::to_string_pretty(&state)?,
        )?;
        Ok(())
    }

    /// Restores a discriminator written by `save`, with the same expert rows.
    pub fn load(dir: &std::path::Path, expert: Vec<f32>) -> Result<Discriminator> {
        let path = dir.join("state.json");
        let state: DiscriminatorState = serde_json::from_str(
            &std::fs::read_to_string(&path)
                .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?,
        )
        .map_err(|e| anyhow::anyhow!("{}: not a discriminator state: {e}", path.display()))?;
        anyhow::ensure!(state.format == 1, "{}: unknown format", path.display());
        let mut d = Discriminator::new(state.config, state.dim, expert, 0);
        d.net = super::checkpoint::load_params(d.net.clone(), &dir.join("weights.safetensors"))?;
        let opt = dir.join("optimizer.bpk");
        d.optim = AdamConfig::new()
            .with_epsilon(1e-8)
            .init()
            .load(&opt)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e:?}", opt.display()))?;
        let raw = std::fs::read(dir.join("replay.f32"))?;
        d.replay = raw
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        d.replay_next = state.replay_next;
        d.rng = super::nn::rng_at(state.rng_seed, state.rng_stream, state.rng_word_pos);
        Ok(d)
    }

    /// Adds policy samples to the replay.
    pub fn push_policy(&mut self, rows: &[f32]) {
        let cap = self.cfg.replay_size.max(1) * self.dim;
        for r in rows.chunks(self.dim) {
            if self.replay.len() < cap {
                self.replay.extend_from_slice(r);
            } else {
                let at = self.replay_next * self.dim;
                self.replay[at..at + self.dim].copy_from_slice(r);
                self.replay_next = (self.replay_next + 1) % (cap / self.dim);
            }
        }
    }

    fn sample(&mut self, from_expert: bool, n: usize) -> Vec<f32> {
        let src = if from_expert {
            &self.expert
        } else {
            &self.replay
        };
        let rows = src.len() / self.dim;
        let mut out = Vec::with_capacity(n * self.dim);
        for _ in 0..n {
            let r = (self.rng.next_u64() % rows.max(1) as u64) as usize;
            out.extend_from_slice(&src[r * self.dim..(r + 1) * self.dim]);
        }
        out
    }

    /// One critic update: policy and expert batches, the penalty on random interpolates.
    pub fn update(&mut self) -> Result<DiscriminatorStats> {
        anyhow::ensure!(
            !self.replay.is_empty() && !self.expert.is_empty(),
            "the discriminator needs policy and expert samples"
        );
        let n = self.cfg.batch_size.min(self.cfg.expert_fetch.max(1));
        let d = self.dim;
        let p = self.sample(false, n);
        let e = self.sample(true, n);
        let eps: Vec<f32> = (0..n).map(|_| uniform(&mut self.rng) as f32).collect();
        let mut mix = Vec::with_capacity(n * d);
        for (i, w) in eps.iter().enumerate() {
            for j in 0..d {
                let k = i * d + j;
                mix.push(w * e[k] + (1.0 - w) * p[k]);
            }
        }
        let dev = &self.device;
        // One pass over [policy; expert; interpolates]: each weight then enters the graph
        // twice (forward and input gradient), and a sum of two gradient contributions is
        // exact whatever order the backward pass visits them in. Separate passes gave
        // four contributions, whose summation order (and last bits) varied run to run.
        let mut all = p;
        all.extend_from_slice(&e);
        all.extend_from_slice(&mix);
        let (f, g_all) = forward_with_input_grad(&self.net, matrix(all, 3 * n, d, dev));
        let fp = f.clone().slice(0..n).mean();
        let fe = f.slice(n..2 * n).mean();
        let g = g_all.slice([2 * n..3 * n, 0..d]);
        let norms = g.square().sum_dim(1).add_scalar(1e-12).sqrt();
        let gp = (norms.clone() - 1.0).square().mean();
        let loss = fp.clone() - fe.clone() + gp.clone() * self.cfg.gradient_penalty;
        let stats = DiscriminatorStats {
            wasserstein: (values(fe.without_autodiff())[0] - values(fp.without_autodiff())[0])
                as f64,
            gradient_penalty: values(gp.without_autodiff())[0] as f64,
            grad_norm: values(norms.mean().without_autodiff())[0] as f64,
            loss: values(loss.clone().without_autodiff())[0] as f64,
        };
        // Like PPO's NaN guard: a non-finite step is skipped, not applied; the stage fails
        // only if it keeps happening.
        if !stats.loss.is_finite() {
            self.bad_updates += 1;
            tracing::warn!(
                "discriminator: non-finite loss, update skipped ({} in a row)",
                self.bad_updates
            );
            anyhow::ensure!(
                self.bad_updates < 3,
                "the discriminator loss was not finite in 3 updates in a row"
            );
            return Ok(DiscriminatorStats::default());
        }
        self.bad_updates = 0;
        let grads = GradientsParams::from_grads(loss.backward(), &self.net);
        let net = self.net.clone();
        self.net = self.optim.step(self.cfg.learning_rate, net, grads);
        Ok(stats)
    }

    /// The style reward lambda * f_d(s^d) for rows of `dim` (eq. 9 with f_d oriented to
    /// score expert motion high).
    pub fn reward(&self, rows: &[f32]) -> Vec<f32> {
        let n = rows.len() / self.dim.max(1);
        let f = values(
            self.net
                .valid()
                .forward(matrix(rows.to_vec(), n, self.dim, &self.device)),
        );
        f.iter()
            .map(|v| (*v as f64 * self.cfg.reward_scale) as f32)
            .collect()
    }
}
