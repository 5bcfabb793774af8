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

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    pub hidden: Vec<usize>,
    /// Latent size (the official code: 16).
    pub latent: usize,
    pub kl_weight: f64,
    pub learning_rate: f64,
    /// Frequency bands of the ZMP encoding.
    pub fourier_bands: usize,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            hidden: vec![256, 128],
            latent: 16,
            kl_weight: 1.0,
            learning_rate: 1e-3,
            fourier_bands: 4,
        }
    }
}

/// [sin(2^k pi x), cos(2^k pi x)] for k < bands, per value.
pub fn fourier_encode(x: &[f32], bands: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(x.len() * 2 * bands);
    for v in x {
        for k in 0..bands {
            let a = (1u32 << k) as f32 * std::f32::consts::PI * v;
            out.push(a.sin());
            out.push(a.cos());
        }
    }
    out
}

#[derive(Module, Debug)]
pub struct EstimatorNet {
    pub encoder: Mlp,
    pub prior: Mlp,
    pub decoder: Mlp,
}

pub struct Estimator {
    pub cfg: EstimatorConfig,
    pub net: EstimatorNet,
    optim: ModuleOptimizer,
    device: Device,
    pub rng: ChaCha8Rng,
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
        history_dim: usize,
        obs_dim: usize,
        explicit_dim: usize,
        seed: u64,
    ) -> Estimator {
        let device = train_device();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let l = cfg.latent;
        let net = EstimatorNet {
            encoder: Mlp::new(
                &mut rng,
                history_dim,
                &cfg.hidden,
                explicit_dim + 2 * l,
                1.0,
                &device,
            ),
            prior: Mlp::new(&mut rng, obs_dim, &[64], 2 * l, 0.1, &device),
            decoder: Mlp::new(
                &mut rng,
                explicit_dim + l,
                &cfg.hidden,
                obs_dim,
                1.0,
                &device,
            ),
        }
        .map(&mut super::ppo::RenumberIds(0));
        Estimator {
            net,
            optim: AdamConfig::new().with_epsilon(1e-8).init(),
            device,
            rng,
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
        let (e, l, od) = (self.explicit_dim, self.cfg.latent, self.obs_dim);
        let dev = &self.device;
        let enc = self
            .net
            .encoder
            .forward(matrix(history.to_vec(), n, self.history_dim, dev));
        let e_hat = enc.clone().narrow(1, 0, e);
        let mu = enc.clone().narrow(1, e, l);
        let logvar = enc.narrow(1, e + l, l).clamp(-8.0, 8.0);
        let prior = self.net.prior.forward(matrix(obs.to_vec(), n, od, dev));
        let p_mu = prior.clone().narrow(1, 0, l);
        let p_logvar = prior.narrow(1, l, l).clamp(-8.0, 8.0);
        let eps = noise(&mut self.rng, n, l, dev);
        let z = mu.clone() + (logvar.clone() * 0.5).exp() * eps;
        let recon = self
            .net
            .decoder
            .forward(Tensor::cat(vec![e_hat.clone(), z], 1));
        let explicit_mse = (e_hat - matrix(explicit.to_vec(), n, e, dev))
            .square()
            .mean();
        let recon_mse = (recon - matrix(next_obs.to_vec(), n, od, dev))
            .square()
            .mean();
        // KL(N(mu, var) || N(p_mu, p_var)) per dim, summed, averaged over the batch.
        let kl = ((p_logvar.clone() - logvar.clone())
            + (logvar.exp() + (mu - p_mu).square()) / p_logvar.exp()
            - 1.0)
            .sum_dim(1)
            .mean()
            * 0.5;
        let loss = explicit_mse.clone() + recon_mse.clone() + kl.clone() * self.cfg.kl_weight;
        let stats = EstimatorStats {
            explicit_mse: values(explicit_mse.without_autodiff())[0] as f64,
            reconstruction_mse: values(recon_mse.without_autodiff())[0] as f64,
            kl: values(kl.without_autodiff())[0] as f64,
        };
        anyhow::ensure!(
            stats.explicit_mse.is_finite() && stats.kl.is_finite(),
            "the estimator loss is not finite"
        );
        let grads = GradientsParams::from_grads(loss.backward(), &self.net);
        let net = self.net.clone();
        self.net = self.optim.step(self.cfg.learning_rate, net, grads);
        Ok(stats)
    }

    /// Estimated explicit features and the latent mean for a batch of histories.
    pub fn estimate(&self, history: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = history.len() / self.history_dim;
        let (e, l) = (self.explicit_dim, self.cfg.latent);
        let enc = self.net.valid().encoder.forward(matrix(
            history.to_vec(),
            n,
            self.history_dim,
            &self.device,
        ));
        (
            values(enc.clone().narrow(1, 0, e)),
            values(enc.narrow(1, e, l)),
        )
    }
}
