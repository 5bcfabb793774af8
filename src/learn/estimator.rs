//! The VAE estimator of HWC-LoCo 4.3 (DreamWaQ style): from the observation history it
//! predicts the explicit privileged features e_t (base velocity, ZMP features) and a
//! latent z_t whose posterior is pulled towards a learnable prior p(z | o_t) (instead of
//! N(0, I)); a decoder reconstructs the next observation from (e_t, z_t). ZMP features
//! reach the policy through a Fourier (frequency) encoding.

use anyhow::Result;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use super::nn::{Mlp, matrix, train_device, values};
use super::policy::noise;

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    #[schemars(length(min = 1), inner(range(min = 1, max = crate::learn::MAX_WIDTH)))]
    pub hidden: Vec<usize>,
    /// Latent size (the official code: 16).
    pub latent: usize,
    pub kl_weight: f64,
    /// Frequency bands of the ZMP encoding.
    pub fourier_bands: usize,
    /// Weight of the estimator's loss beside PPO's (they share one optimizer; the
    /// estimator's outputs reach the actor detached, so neither loss moves the other's
    /// weights).
    pub loss_coef: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            hidden: vec![256, 128],
            latent: 16,
            kl_weight: 1.0,
            fourier_bands: 4,
            loss_coef: 1.0,
        }
    }
}

/// Most Fourier bands (2^k pi x beyond k = 16 is far below the features' resolution).
pub const MAX_FOURIER_BANDS: usize = 16;

impl EstimatorConfig {
    /// What is wrong with these settings, by key, for located config errors.
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        if self.latent == 0 {
            out.push(("latent", "need at least one latent dimension".to_string()));
        }
        if self.hidden.contains(&0) {
            out.push(("hidden", "every layer needs at least one unit".to_string()));
        }
        if self.fourier_bands > MAX_FOURIER_BANDS {
            out.push((
                "fourier_bands",
                format!("at most {MAX_FOURIER_BANDS} bands"),
            ));
        }
        for (key, v) in [("kl_weight", self.kl_weight), ("loss_coef", self.loss_coef)] {
            if !(v.is_finite() && v >= 0.0) {
                out.push((key, "must be finite and non-negative".to_string()));
            }
        }
        out
    }
}

/// Which privileged (critic) columns are the explicit features e_t, for an estimator
/// inside a policy: the env's layout decides them.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, Eq)]
pub struct EstimatorTargets {
    /// Critic-observation columns estimated, in order.
    pub columns: Vec<usize>,
    /// `columns[encoded_from..]` are ZMP features: they reach the policy Fourier-encoded.
    pub encoded_from: usize,
    /// Values per observation frame (the actor observation is a history of frames,
    /// current first): the prior reads the current frame, the decoder predicts the next.
    pub frame: usize,
}

impl EstimatorTargets {
    /// Size of what the estimator adds to the actor's input.
    pub fn feature_dim(&self, cfg: &EstimatorConfig) -> usize {
        let enc = self.columns.len() - self.encoded_from.min(self.columns.len());
        self.columns.len() - enc + 2 * cfg.fourier_bands * enc + cfg.latent
    }
}

/// Angle of band k for value v: 2^k pi v. `fourier_encode` lays them out value-major,
/// band-minor, all sines first, then all cosines.
pub fn band_frequency(k: usize) -> f32 {
    2f32.powi(k.min(MAX_FOURIER_BANDS) as i32) * std::f32::consts::PI
}

/// [sin(2^k pi x_i) for i, k ; cos(2^k pi x_i) for i, k].
pub fn fourier_encode(x: &[f32], bands: usize) -> Vec<f32> {
    let angles: Vec<f32> = x
        .iter()
        .flat_map(|v| (0..bands).map(move |k| band_frequency(k) * v))
        .collect();
    angles
        .iter()
        .map(|a| a.sin())
        .chain(angles.iter().map(|a| a.cos()))
        .collect()
}

#[derive(Module, Debug)]
pub struct EstimatorNet {
    pub encoder: Mlp,
    pub prior: Mlp,
    pub decoder: Mlp,
}

/// The estimator's loss on a batch, and its parts as numbers.
pub struct EstimatorLoss {
    pub loss: Tensor<1>,
    pub stats: EstimatorStats,
}

impl EstimatorNet {
    pub fn new(
        cfg: &EstimatorConfig,
        history_dim: usize,
        obs_dim: usize,
        explicit_dim: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> EstimatorNet {
        let l = cfg.latent;
        EstimatorNet {
            encoder: Mlp::new(
                rng,
                history_dim,
                &cfg.hidden,
                explicit_dim + 2 * l,
                1.0,
                device,
            ),
            prior: Mlp::new(rng, obs_dim, &[64], 2 * l, 0.1, device),
            decoder: Mlp::new(rng, explicit_dim + l, &cfg.hidden, obs_dim, 1.0, device),
        }
    }

    /// Explicit estimates and the latent mean for a batch of histories.
    pub fn estimate(&self, history: Tensor<2>, explicit_dim: usize) -> (Tensor<2>, Tensor<2>) {
        let enc = self.encoder.forward(history);
        let [_, w] = enc.dims();
        let l = (w - explicit_dim) / 2;
        (
            enc.clone().narrow(1, 0, explicit_dim),
            enc.narrow(1, explicit_dim, l),
        )
    }

    /// What the policy reads: [plain estimates, Fourier-encoded ZMP estimates, latent
    /// mean] (the layout of `EstimatorTargets::feature_dim`).
    pub fn policy_features(
        &self,
        history: Tensor<2>,
        targets: &EstimatorTargets,
        bands: usize,
    ) -> Tensor<2> {
        let e = targets.columns.len();
        let (est, mu) = self.estimate(history, e);
        let [n, _] = est.dims();
        let split = targets.encoded_from.min(e);
        let mut parts = vec![est.clone().narrow(1, 0, split)];
        if split < e && bands > 0 {
            let m = e - split;
            let freq: Vec<f32> = (0..bands).map(band_frequency).collect();
            let freq =
                Tensor::<1>::from_floats(freq.as_slice(), &est.device()).reshape([1, 1, bands]);
            let angles =
                (est.narrow(1, split, m).reshape([n, m, 1]) * freq).reshape([n, m * bands]);
            parts.push(angles.clone().sin());
            parts.push(angles.cos());
        }
        parts.push(mu);
        Tensor::cat(parts, 1)
    }

    /// Explicit MSE + next-frame reconstruction MSE (rows whose `next_mask` is 0 have no
    /// next frame) + kl_weight * KL(posterior || learnable prior).
    #[allow(clippy::too_many_arguments)]
    pub fn loss(
        &self,
        cfg: &EstimatorConfig,
        history: Tensor<2>,
        obs: Tensor<2>,
        next_obs: Tensor<2>,
        next_mask: Tensor<1>,
        explicit: Tensor<2>,
        eps: Tensor<2>,
        weight: f64,
        recon_rows: Option<f32>,
    ) -> EstimatorLoss {
        let [n, e] = explicit.dims();
        let [_, od] = obs.dims();
        let l = cfg.latent;
        let enc = self.encoder.forward(history);
        let e_hat = enc.clone().narrow(1, 0, e);
        let mu = enc.clone().narrow(1, e, l);
        let logvar = enc.narrow(1, e + l, l).clamp(-8.0, 8.0);
        let prior = self.prior.forward(obs);
        let p_mu = prior.clone().narrow(1, 0, l);
        let p_logvar = prior.narrow(1, l, l).clamp(-8.0, 8.0);
        let z = mu.clone() + (logvar.clone() * 0.5).exp() * eps;
        let recon = self.decoder.forward(Tensor::cat(vec![e_hat.clone(), z], 1));
        let explicit_mse = (e_hat - explicit).square().mean();
        let per_row = (recon - next_obs).square().sum_dim(1).reshape([n]);
        let rows = recon_rows.unwrap_or_else(|| values(next_mask.clone().sum())[0].max(1.0));
        let recon_mse = (per_row * next_mask).sum() / (rows * od as f32);
        // KL(N(mu, var) || N(p_mu, p_var)) per dim, summed, averaged over the batch.
        let kl = ((p_logvar.clone() - logvar.clone())
            + (logvar.exp() + (mu - p_mu).square()) / p_logvar.exp()
            - 1.0)
            .sum_dim(1)
            .mean()
            * 0.5;
        // A slice of a larger batch (`weight` its share, `recon_rows` the batch's rows with a
        // next frame) gives its part of the batch's loss: the parts sum to the whole.
        let means = explicit_mse.clone() + kl.clone() * cfg.kl_weight;
        let means = if weight != 1.0 { means * weight } else { means };
        let loss = means + recon_mse.clone();
        EstimatorLoss {
            loss,
            stats: EstimatorStats {
                explicit_mse: values(explicit_mse.without_autodiff())[0] as f64,
                reconstruction_mse: values(recon_mse.without_autodiff())[0] as f64,
                kl: values(kl.without_autodiff())[0] as f64,
            },
        }
    }
}

/// A stand-alone estimator with its own optimizer (the learning-core check; inside a
/// policy the estimator lives in `ActorCritic` and trains with PPO).
pub struct Estimator {
    pub cfg: EstimatorConfig,
    pub net: EstimatorNet,
    optim: ModuleOptimizer,
    device: Device,
    pub rng: ChaCha8Rng,
    learning_rate: f64,
    history_dim: usize,
    obs_dim: usize,
    explicit_dim: usize,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct EstimatorStats {
    pub explicit_mse: f64,
    pub reconstruction_mse: f64,
    pub kl: f64,
}

impl Estimator {
    pub fn new(
        cfg: EstimatorConfig,
        learning_rate: f64,
        history_dim: usize,
        obs_dim: usize,
        explicit_dim: usize,
        seed: u64,
    ) -> Estimator {
        let device = train_device();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let net = EstimatorNet::new(&cfg, history_dim, obs_dim, explicit_dim, &mut rng, &device)
            .map(&mut super::nn::RenumberIds(0));
        Estimator {
            net,
            optim: AdamConfig::new().with_epsilon(1e-8).init(),
            device,
            rng,
            learning_rate,
            history_dim,
            obs_dim,
            explicit_dim,
            cfg,
        }
    }

    /// One step on a batch: histories, current observations, next observations and the
    /// true explicit features (all row-major).
    pub fn update(
        &mut self,
        history: &[f32],
        obs: &[f32],
        next_obs: &[f32],
        explicit: &[f32],
    ) -> Result<EstimatorStats> {
        let n = history.len() / self.history_dim;
        let (e, od) = (self.explicit_dim, self.obs_dim);
        let dev = &self.device;
        let eps = noise(&mut self.rng, n, self.cfg.latent, dev);
        let out = self.net.loss(
            &self.cfg,
            matrix(history.to_vec(), n, self.history_dim, dev),
            matrix(obs.to_vec(), n, od, dev),
            matrix(next_obs.to_vec(), n, od, dev),
            Tensor::ones([n], dev),
            matrix(explicit.to_vec(), n, e, dev),
            eps,
            1.0,
            None,
        );
        anyhow::ensure!(
            out.stats.explicit_mse.is_finite() && out.stats.kl.is_finite(),
            "the estimator loss is not finite"
        );
        let grads = GradientsParams::from_grads(out.loss.backward(), &self.net);
        let net = self.net.clone();
        self.net = self.optim.step(self.learning_rate, net, grads);
        Ok(out.stats)
    }

    /// Estimated explicit features and the latent mean for a batch of histories.
    pub fn estimate(&self, history: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = history.len() / self.history_dim;
        let (est, mu) = self.net.valid().estimate(
            matrix(history.to_vec(), n, self.history_dim, &self.device),
            self.explicit_dim,
        );
        (values(est), values(mu))
    }
}
