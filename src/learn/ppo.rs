//! PPO (clipped surrogate, GAE, clipped value loss, global grad-norm clip, minibatches and
//! epochs, entropy bonus for the Gaussian family, fixed or KL-adaptive learning rate) that
//! drives either policy family; switching family is one line of config.
//!
//! Guarded: a non-finite loss, gradient norm or parameter skips the update and restores
//! the last good weights and optimizer state; repeated trips fail the training clearly.

use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::estimator::{EstimatorConfig, EstimatorNet, EstimatorTargets};
use super::nn::{
    FreshLeaves, Mlp, RenumberIds, add_grads, clip_grad_norm, matrix, normals, params_finite,
    train_device, values, vector,
};
use super::normalizer::Normalizer;
use super::policy::{Actor, Critic, PolicySpec};
use crate::core::permutation::SignedPermutation;
use crate::core::preset::Preset;

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    pub policy: PolicySpec,
    #[schemars(length(min = 1), inner(range(min = 1, max = crate::learn::MAX_WIDTH)))]
    pub critic_hidden: Vec<usize>,
    /// Discount per control step.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub gamma: f64,
    /// GAE's lambda.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub lam: f64,
    /// Passes over each rollout.
    #[schemars(range(min = 1))]
    pub epochs: usize,
    /// Minibatches per pass.
    #[schemars(range(min = 1))]
    pub minibatches: usize,
    /// Each minibatch's gradient is summed over this many equal slices, computed in
    /// parallel where threads allow (the networks' matrices are too small for the matrix
    /// kernels to split). Results depend on it, never on the thread count.
    #[schemars(range(min = 1))]
    pub slices: usize,
    /// PPO's ratio clip epsilon.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub clip: f64,
    pub value_coef: f64,
    /// Gaussian only (the flow has no closed-form entropy; NFPO drops the term).
    pub entropy_coef: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub learning_rate: f64,
    /// `fixed` or `adaptive` (rsl_rl: scale the rate by 1.5 to keep KL near `desired_kl`).
    pub schedule: Schedule,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub desired_kl: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_grad_norm: f64,
    /// Env steps per env per update.
    #[schemars(range(min = 1))]
    pub steps_per_env: usize,
    /// Sampling temperature tau: the flow's base distribution is N(0, tau^2 I), the
    /// Gaussian's std is tau * std (NFPO A.5), in sampling and in the log-probabilities.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub temperature: f64,
    /// Consecutive non-finite updates before training fails.
    pub max_nan_trips: usize,
    pub normalize_obs: bool,
    /// HWC-LoCo A.5: encode each history frame, merge the encodings, and feed the merged
    /// features with the current frame to the actor. None: the actor sees the flat input.
    pub history: Option<HistorySpec>,
    /// HWC-LoCo 4.3: a VAE estimator reads the (normalized) observation history and hands
    /// the actor its estimates of the privileged explicit features (base velocity; ZMP
    /// features, Fourier-encoded) and a latent. None: no estimator.
    pub estimator: Option<EstimatorConfig>,
    /// rsl_rl's mirror loss: this times the mean squared difference between the policy's
    /// deterministic action for the mirrored observation and the mirrored action for the
    /// observation (the target held fixed), so the gait comes out left-right symmetric.
    /// 0 is off; it needs the env's mirror (robot joints named left/right).
    pub mirror_loss: f64,
}

/// The actor's history encoder and merger (HWC-LoCo A.5; the paper gives no sizes).
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HistorySpec {
    /// Frames in the actor input (the current one first).
    #[schemars(range(min = 1))]
    pub frames: usize,
    /// Encoder widths per frame; the last is the encoding size.
    #[schemars(length(min = 1), inner(range(min = 1, max = crate::learn::MAX_WIDTH)))]
    pub encoder: Vec<usize>,
    /// Merger widths; the last is the merged feature size.
    #[schemars(length(min = 1), inner(range(min = 1, max = crate::learn::MAX_WIDTH)))]
    pub merger: Vec<usize>,
}

#[derive(
    Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Schedule {
    Fixed,
    #[default]
    Adaptive,
}

impl Default for PpoConfig {
    /// HWC-LoCo Table 10.
    fn default() -> Self {
        PpoConfig {
            policy: PolicySpec::Gaussian {
                hidden: vec![512, 256, 128],
                init_std: 1.0,
            },
            critic_hidden: vec![512, 256, 128],
            gamma: 0.99,
            lam: 0.95,
            epochs: 5,
            minibatches: 4,
            slices: 2,
            clip: 0.2,
            value_coef: 1.0,
            entropy_coef: 0.005,
            learning_rate: 2e-4,
            schedule: Schedule::Adaptive,
            desired_kl: 0.01,
            max_grad_norm: 1.0,
            steps_per_env: 24,
            temperature: 1.0,
            max_nan_trips: 3,
            normalize_obs: true,
            history: None,
            estimator: None,
            mirror_loss: 0.0,
        }
    }
}

impl PpoConfig {
    /// Settings out of range, as (key, message); the stage locates them in the file.
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out: Vec<(&'static str, String)> = [
            ("epochs", self.epochs),
            ("minibatches", self.minibatches),
            ("slices", self.slices),
            ("steps_per_env", self.steps_per_env),
        ]
        .into_iter()
        .filter(|(_, v)| *v == 0)
        .map(|(k, _)| (k, "must be at least 1".to_string()))
        .collect();
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        for (key, ok, msg) in [
            (
                "learning_rate",
                positive(self.learning_rate),
                "must be a positive number",
            ),
            ("gamma", unit(self.gamma), "a discount lies in [0, 1]"),
            (
                "mirror_loss",
                non_negative(self.mirror_loss),
                "must be >= 0",
            ),
            ("lam", unit(self.lam), "GAE's lambda lies in [0, 1]"),
            ("clip", positive(self.clip), "must be a positive number"),
            (
                "value_coef",
                non_negative(self.value_coef),
                "must be a number >= 0",
            ),
            (
                "entropy_coef",
                non_negative(self.entropy_coef),
                "must be a number >= 0",
            ),
            (
                "desired_kl",
                positive(self.desired_kl),
                "must be a positive number",
            ),
            (
                "max_grad_norm",
                positive(self.max_grad_norm),
                "must be a positive number",
            ),
            (
                "temperature",
                positive(self.temperature),
                "must be a positive number",
            ),
        ] {
            if !ok {
                out.push((key, msg.to_string()));
            }
        }
        out
    }

    /// NFPO Table S1's Unitree RL Gym column: a Gaussian actor [96, 96, 64] (initial std
    /// 0.8, unitree_rl_gym's), a [32] critic, learning rate 5e-4 (`presets/urg.toml`'s
    /// `[ppo]`, over Table 10's defaults; its `policy` replaces the default's whole).
    pub fn urg() -> PpoConfig {
        URG_PRESET.decode_over(&["ppo"], &[], &PpoConfig::default(), &["policy"])
    }

    /// NFPO Table S1 (shared part), with the given policy.
    pub fn nfpo(policy: PolicySpec) -> PpoConfig {
        let is_flow = matches!(policy, PolicySpec::Flow { .. });
        PpoConfig {
            policy,
            entropy_coef: if is_flow { 0.0 } else { 1e-3 },
            learning_rate: 1e-3,
            schedule: if is_flow {
                Schedule::Fixed
            } else {
                Schedule::Adaptive
            },
            ..PpoConfig::default()
        }
    }
}

/// `presets/urg.toml`, whose `[ppo]` table is NFPO's URG column; `env::presets` embeds it
/// too for the env half (the layers keep this module from importing `env`).
const URG_PRESET: Preset = Preset {
    file: "presets/urg.toml",
    text: include_str!("../../presets/urg.toml"),
};

/// Per-frame encoder and the merger over all frames' encodings.
#[derive(Module, Debug)]
pub struct HistoryNet {
    pub encoder: Mlp,
    pub merger: Mlp,
    #[module(skip)]
    pub frames: usize,
}

#[derive(Module, Debug)]
pub struct ActorCritic {
    pub history: Option<HistoryNet>,
    pub estimator: Option<EstimatorNet>,
    pub actor: Actor,
    pub critic: Critic,
}

impl ActorCritic {
    /// The actor's input from the observation alone: itself, or [current frame, merged
    /// history] (the estimator's features, when there is one, are appended by the caller).
    pub fn actor_features(&self, obs: Tensor<2>) -> Tensor<2> {
        let Some(h) = &self.history else {
            return obs;
        };
        let [n, d] = obs.dims();
        let frame = d / h.frames;
        let per_frame = h
            .encoder
            .forward(obs.clone().reshape([n * h.frames, frame]));
        let [_, e] = per_frame.dims();
        let merged = h.merger.forward(per_frame.reshape([n, h.frames * e]));
        Tensor::cat(vec![obs.narrow(1, 0, frame), merged], 1)
    }
}

/// What the estimator learns from in one update (row-major, one row per sample).
struct EstimatorBatch {
    frame: usize,
    explicit_dim: usize,
    current: Vec<f32>,
    next: Vec<f32>,
    next_mask: Vec<f32>,
    explicit: Vec<f32>,
}

/// One rollout: `steps` x `envs`, row-major by step.
#[derive(Clone, Debug, Default)]
pub struct Rollout {
    pub envs: usize,
    pub actor_obs: Vec<f32>,
    pub critic_obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub rewards: Vec<f32>,
    pub dones: Vec<bool>,
    pub timeouts: Vec<bool>,
}

impl Rollout {
    pub fn steps(&self) -> usize {
        self.rewards.len().checked_div(self.envs).unwrap_or(0)
    }
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct UpdateStats {
    pub iteration: u64,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub kl: f64,
    pub learning_rate: f64,
    pub grad_norm: f64,
    pub mean_reward: f64,
    /// The estimator's explicit-feature MSE (when the policy has one).
    pub estimator_mse: Option<f64>,
    pub nan_trips: u64,
    /// This update was skipped by the NaN guard.
    pub skipped: bool,
}

pub struct Ppo {
    pub cfg: PpoConfig,
    pub model: ActorCritic,
    optim: ModuleOptimizer,
    device: Device,
    pub obs_norm: Normalizer,
    pub critic_norm: Normalizer,
    pub rng: ChaCha8Rng,
    pub lr: f64,
    pub iteration: u64,
    pub nan_trips_total: u64,
    consecutive_trips: usize,
    pub act_dim: usize,
    /// What the estimator estimates, when the config has one.
    pub estimator_targets: Option<EstimatorTargets>,
    /// The env's mirror of the actor observation and of the action, for `mirror_loss`
    /// (set by the trainer from the env; not part of a checkpoint).
    pub mirror: Option<(SignedPermutation, SignedPermutation)>,
}

/// The advantages standardized over the batch (mean 0, std 1, in f64).
fn normalized_advantages(adv: &[f32]) -> Vec<f32> {
    let b = adv.len();
    let mean_adv = adv.iter().map(|v| *v as f64).sum::<f64>() / b.max(1) as f64;
    let std_adv = (adv
        .iter()
        .map(|v| (*v as f64 - mean_adv).powi(2))
        .sum::<f64>()
        / b.max(1) as f64)
        .sqrt()
        + 1e-8;
    adv.iter()
        .map(|v| ((*v as f64 - mean_adv) / std_adv) as f32)
        .collect()
}

/// Rows per block when a batch is split for inference: enough for the matrix kernels to
/// run at speed, few enough that 2 to 16 cores share a rollout's 512 envs.
const INFERENCE_ROWS: usize = 64;

/// `f(start, end)` on consecutive row blocks of `0..n`, in parallel, in order.
fn by_row_blocks<T: Send>(n: usize, f: impl Fn(usize, usize) -> T + Sync) -> Vec<T> {
    use rayon::prelude::*;
    let blocks = n.div_ceil(INFERENCE_ROWS).max(1);
    (0..blocks)
        .into_par_iter()
        .map(|k| f(k * INFERENCE_ROWS, ((k + 1) * INFERENCE_ROWS).min(n)))
        .collect()
}

/// The summed minibatch losses of `stats` (and the estimator's MSE, when it trained)
/// as means over the `n_mb` minibatches stepped.
fn average_over_minibatches(stats: &mut UpdateStats, est_mse: f64, n_mb: f64, estimator: bool) {
    if n_mb > 0.0 {
        stats.policy_loss /= n_mb;
        stats.value_loss /= n_mb;
        stats.entropy /= n_mb;
        stats.kl /= n_mb;
        stats.grad_norm /= n_mb;
        if estimator {
            stats.estimator_mse = Some(est_mse / n_mb);
        }
    }
}

/// Adam with PyTorch's epsilon (burn defaults to 1e-5).
fn new_optim() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-8).init()
}

/// An update's inputs, shared by its minibatches: the rollout, its normalized
/// observations, the normalized advantages and the returns, and the estimator's features
/// and training data. `dims` is (actor obs, critic obs, action).
struct UpdateData<'a> {
    r: &'a Rollout,
    obs: Vec<f32>,
    cobs: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    est: Option<Vec<f32>>,
    est_w: usize,
    est_batch: Option<EstimatorBatch>,
    dims: (usize, usize, usize),
    /// Normalized mirrored observations and the action mirror as a matrix (row-major
    /// [A x A]), when the mirror loss is on.
    mirror: Option<(Vec<f32>, Vec<f32>)>,
    /// With an estimator too: its features for the mirrored observations (it reads the
    /// mirrored history), so the loss compares the whole policy with its mirror image.
    est_mirror: Option<Vec<f32>>,
}

/// A gradient and its losses (each already weighted by the slice's share).
struct MinibatchPass {
    grads: GradientsParams,
    loss: f64,
    kl: f64,
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    estimator_mse: f64,
}

/// PPO's loss on the samples `rows` (a slice of a minibatch whose share is `w`) and its
/// gradient: the clipped surrogate, the clipped value loss, the entropy bonus, and the
/// estimator's VAE loss when the policy has one.
#[allow(clippy::too_many_arguments)]
fn slice_pass(
    model: &ActorCritic,
    cfg: &PpoConfig,
    dev: &Device,
    d: &UpdateData,
    rows: &[usize],
    eps: Option<&[f32]>,
    w: f64,
    recon_rows: Option<f32>,
) -> MinibatchPass {
    let m = rows.len();
    let (od, cd, ad) = d.dims;
    let gather = |src: &[f32], dim: usize| -> Vec<f32> {
        let mut v = Vec::with_capacity(m * dim);
        for &i in rows {
            v.extend_from_slice(&src[i * dim..(i + 1) * dim]);
        }
        v
    };
    let pick = |src: &[f32]| -> Vec<f32> { rows.iter().map(|&i| src[i]).collect() };
    let r = d.r;
    let obs = matrix(gather(&d.obs, od), m, od, dev);
    let cobs = matrix(gather(&d.cobs, cd), m, cd, dev);
    let act = matrix(gather(&r.actions, ad), m, ad, dev);
    let old_lp = vector(pick(&r.log_probs), dev);
    let old_v = vector(pick(&r.values), dev);
    let a_t = vector(pick(&d.adv), dev);
    let ret_t = vector(pick(&d.ret), dev);

    let mut feats = model.actor_features(obs.clone());
    if let Some(e) = &d.est {
        feats = Tensor::cat(vec![feats, matrix(gather(e, d.est_w), m, d.est_w, dev)], 1);
    }
    let (lp, ent) = model.actor.log_prob(feats, act, cfg.temperature);
    let log_ratio = lp - old_lp;
    let ratio = log_ratio.clone().exp();
    let s1 = ratio.clone() * a_t.clone();
    let s2 = ratio.clone().clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * a_t;
    let policy_loss = s1.min_pair(s2).mean() * (-1.0);
    let v = model.critic.value(cobs);
    let v_clipped = old_v.clone() + (v.clone() - old_v).clamp(-cfg.clip, cfg.clip);
    let vl = (v - ret_t.clone())
        .square()
        .max_pair((v_clipped - ret_t).square())
        .mean();
    let entropy = ent.mean();
    let mut loss = policy_loss.clone() + vl.clone() * cfg.value_coef;
    if !model.actor.is_flow() && cfg.entropy_coef != 0.0 {
        loss = loss - entropy.clone() * cfg.entropy_coef;
    }
    if let Some((mirrored, p)) = &d.mirror {
        let zero: Tensor<2> = Tensor::zeros([m, ad], dev);
        let with_est = |f: Tensor<2>, est: Option<&Vec<f32>>| match est {
            Some(e) => Tensor::cat(vec![f, matrix(gather(e, d.est_w), m, d.est_w, dev)], 1),
            None => f,
        };
        let own = with_est(model.actor_features(obs.clone()), d.est.as_ref());
        let mu = model.actor.act(own, zero.clone(), 0.0);
        let target = mu.detach().matmul(matrix(p.clone(), ad, ad, dev));
        let mobs = matrix(gather(mirrored, od), m, od, dev);
        let image = with_est(model.actor_features(mobs), d.est_mirror.as_ref());
        let mu_m = model.actor.act(image, zero, 0.0);
        loss = loss + (mu_m - target).square().mean() * cfg.mirror_loss;
    }
    if w != 1.0 {
        loss = loss * w;
    }
    let mut est_mse = 0.0;
    if let (Some(net), Some(e), Some(ec), Some(eps)) = (
        model.estimator.as_ref(),
        d.est_batch.as_ref(),
        cfg.estimator.as_ref(),
        eps,
    ) {
        let (f, x) = (e.frame, e.explicit_dim);
        let out = net.loss(
            ec,
            obs,
            matrix(gather(&e.current, f), m, f, dev),
            matrix(gather(&e.next, f), m, f, dev),
            vector(pick(&e.next_mask), dev),
            matrix(gather(&e.explicit, x), m, x, dev),
            matrix(eps.to_vec(), m, ec.latent, dev),
            w,
            recon_rows,
        );
        est_mse = out.stats.explicit_mse * w;
        loss = loss + out.loss * ec.loss_coef;
    }
    // Approximate KL (k3 estimator), for the adaptive schedule and the logs.
    let kl = values(((ratio - 1.0) - log_ratio).mean().without_autodiff())[0] as f64;
    let loss_v = values(loss.clone().without_autodiff())[0] as f64;
    let gradients = loss.backward();
    let grads = GradientsParams::from_grads(gradients, model);
    let scalar = |t: Tensor<1>| values(t.without_autodiff())[0] as f64 * w;
    MinibatchPass {
        grads,
        loss: loss_v,
        kl: kl * w,
        policy_loss: scalar(policy_loss),
        value_loss: scalar(vl),
        entropy: scalar(entropy),
        estimator_mse: est_mse,
    }
}

impl Ppo {
    /// A fresh learner without an estimator; errors name the config key that does not fit
    /// the sizes.
    pub fn new(
        cfg: PpoConfig,
        obs: usize,
        critic_obs: usize,
        act: usize,
        seed: u64,
    ) -> Result<Ppo> {
        Ppo::with_targets(cfg, obs, critic_obs, act, None, seed)
    }

    /// A fresh learner; `targets` says what `cfg.estimator` estimates (required with it).
    pub fn with_targets(
        cfg: PpoConfig,
        obs: usize,
        critic_obs: usize,
        act: usize,
        targets: Option<EstimatorTargets>,
        seed: u64,
    ) -> Result<Ppo> {
        let targets = match (&cfg.estimator, targets) {
            (None, _) => None,
            (Some(_), None) => {
                bail!("ppo.estimator needs the env's privileged layout (its explicit targets)")
            }
            (Some(_), Some(t)) => {
                if t.frame == 0 || !obs.is_multiple_of(t.frame) || t.frame > obs {
                    bail!(
                        "ppo.estimator: the actor observation ({obs} values) is not a history of {}-value frames",
                        t.frame
                    );
                }
                if t.columns.is_empty() || t.columns.iter().any(|&c| c >= critic_obs) {
                    bail!(
                        "ppo.estimator: explicit columns {:?} outside the critic observation ({critic_obs} values)",
                        t.columns
                    );
                }
                Some(t)
            }
        };
        if let Some(h) = &cfg.history {
            if h.frames == 0 || !obs.is_multiple_of(h.frames) {
                bail!(
                    "history.frames = {}: the actor observation ({obs} values) is not a whole number of frames",
                    h.frames
                );
            }
            if h.encoder.is_empty() || h.merger.is_empty() {
                bail!("history.encoder and history.merger need at least their output size");
            }
        }
        let device = train_device();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (history, actor_in) = match &cfg.history {
            Some(h) => {
                let frame = obs / h.frames;
                let (e_hidden, e_out) = h.encoder.split_at(h.encoder.len() - 1);
                let (m_hidden, m_out) = h.merger.split_at(h.merger.len() - 1);
                let net = HistoryNet {
                    encoder: Mlp::new(&mut rng, frame, e_hidden, e_out[0], 1.0, &device),
                    merger: Mlp::new(
                        &mut rng,
                        h.frames * e_out[0],
                        m_hidden,
                        m_out[0],
                        1.0,
                        &device,
                    ),
                    frames: h.frames,
                };
                (Some(net), frame + m_out[0])
            }
            None => (None, obs),
        };
        let (estimator, actor_in) = match (&cfg.estimator, &targets) {
            (Some(e), Some(t)) => (
                Some(EstimatorNet::new(
                    e,
                    obs,
                    t.frame,
                    t.columns.len(),
                    &mut rng,
                    &device,
                )),
                actor_in + t.feature_dim(e),
            ),
            _ => (None, actor_in),
        };
        let model = ActorCritic {
            history,
            estimator,
            actor: Actor::new(&cfg.policy, actor_in, act, &mut rng, &device),
            critic: Critic::new(critic_obs, &cfg.critic_hidden, &mut rng, &device),
        }
        .map(&mut RenumberIds(0));
        let optim = new_optim();
        Ok(Ppo {
            lr: cfg.learning_rate,
            cfg,
            model,
            optim,
            device,
            obs_norm: Normalizer::new(obs),
            critic_norm: Normalizer::new(critic_obs),
            rng,
            iteration: 0,
            nan_trips_total: 0,
            consecutive_trips: 0,
            act_dim: act,
            estimator_targets: targets,
            mirror: None,
        })
    }

    /// A learner that starts from `from`'s networks and normalizers (fine-tuning): `cfg`'s
    /// settings, a fresh optimizer and iteration count. The networks must be the ones
    /// `cfg` describes, and the env's (actor obs, critic obs, actions) must be `from`'s.
    pub fn warm_start(
        cfg: PpoConfig,
        from: Ppo,
        dims: (usize, usize, usize),
        seed: u64,
    ) -> Result<Ppo> {
        let theirs = (from.obs_norm.dim(), from.critic_norm.dim(), from.act_dim);
        if theirs != dims {
            bail!(
                "the policy takes {} actor / {} critic observations and gives {} actions; this \
                 env has {} / {} and takes {}",
                theirs.0,
                theirs.1,
                theirs.2,
                dims.0,
                dims.1,
                dims.2
            );
        }
        let same = [
            ("ppo.policy", from.cfg.policy.same_networks(&cfg.policy)),
            (
                "ppo.critic_hidden",
                from.cfg.critic_hidden == cfg.critic_hidden,
            ),
            ("ppo.history", from.cfg.history == cfg.history),
            ("ppo.estimator", from.cfg.estimator == cfg.estimator),
        ];
        if let Some((key, _)) = same.iter().find(|(_, ok)| !ok) {
            bail!(
                "{key} differs from the policy's: the networks must be the same to start from it"
            );
        }
        Ok(Ppo {
            lr: cfg.learning_rate,
            cfg,
            optim: new_optim(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            iteration: 0,
            nan_trips_total: 0,
            consecutive_trips: 0,
            mirror: None,
            ..from
        })
    }

    /// The actor's whole input for normalized observations: the observation features and,
    /// with an estimator, its features. `model` is the inference copy, so the estimator's
    /// part carries no gradient (PPO's loss does not train the estimator).
    fn actor_input(&self, model: &ActorCritic, obs: Tensor<2>) -> Tensor<2> {
        let feats = model.actor_features(obs.clone());
        match self.estimator_features(model.estimator.as_ref(), obs) {
            Some(e) => Tensor::cat(vec![feats, e], 1),
            None => feats,
        }
    }

    /// The estimator's part of the actor input (`EstimatorNet::policy_features`).
    fn estimator_features(&self, net: Option<&EstimatorNet>, obs: Tensor<2>) -> Option<Tensor<2>> {
        let (net, t, cfg) = (
            net?,
            self.estimator_targets.as_ref()?,
            self.cfg.estimator.as_ref()?,
        );
        Some(net.policy_features(obs, t, cfg.fourier_bands))
    }

    pub fn optim_save(&self, path: &std::path::Path) -> Result<()> {
        self.optim
            .save(path)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e:?}", path.display()))
    }

    pub fn optim_load(&mut self, path: &std::path::Path) -> Result<()> {
        self.optim = new_optim()
            .load(path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e:?}", path.display()))?;
        Ok(())
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    fn normalized(&self, norm: &Normalizer, obs: &[f32]) -> Vec<f32> {
        let mut v = obs.to_vec();
        if self.cfg.normalize_obs {
            norm.apply(&mut v);
        }
        v
    }

    /// Stochastic actions and their log-probabilities for a batch of actor observations.
    /// The noise is drawn for the whole batch first (one stream, in env order); the
    /// networks then run on row blocks in parallel, which changes no bit: every op acts on
    /// a row alone and a product's sums follow its depth only (`crate::numerics`).
    pub fn act(&mut self, actor_obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let d = self.obs_norm.dim();
        let n = actor_obs.len() / d.max(1);
        let z = super::nn::normals(&mut self.rng, n * self.act_dim);
        let model = self.model.valid();
        let parts = by_row_blocks(n, |a, b| {
            let obs = matrix(
                self.normalized(&self.obs_norm, &actor_obs[a * d..b * d]),
                b - a,
                d,
                &self.device,
            );
            let z = matrix(
                z[a * self.act_dim..b * self.act_dim].to_vec(),
                b - a,
                self.act_dim,
                &self.device,
            );
            let feats = self.actor_input(&model, obs);
            let act = model.actor.act(feats.clone(), z, self.cfg.temperature);
            let a_vals = values(act.clone());
            let (lp, _) = model.actor.log_prob(feats, act, self.cfg.temperature);
            (a_vals, values(lp))
        });
        let (mut actions, mut log_probs) =
            (Vec::with_capacity(n * self.act_dim), Vec::with_capacity(n));
        for (a, lp) in parts {
            actions.extend(a);
            log_probs.extend(lp);
        }
        (actions, log_probs)
    }

    /// Deterministic actions (the Gaussian mean, the flow at z = 0).
    pub fn act_deterministic(&self, actor_obs: &[f32]) -> Vec<f32> {
        let d = self.obs_norm.dim();
        let n = actor_obs.len() / d.max(1);
        let obs = matrix(
            self.normalized(&self.obs_norm, actor_obs),
            n,
            d,
            &self.device,
        );
        let z = Tensor::zeros([n, self.act_dim], &self.device);
        let model = self.model.valid();
        values(model.actor.act(self.actor_input(&model, obs), z, 1.0))
    }

    /// The critic's values of a batch, on row blocks in parallel (as `act`).
    pub fn values(&self, critic_obs: &[f32]) -> Vec<f32> {
        let d = self.critic_norm.dim();
        let n = critic_obs.len() / d.max(1);
        let model = self.model.valid();
        by_row_blocks(n, |a, b| {
            let obs = matrix(
                self.normalized(&self.critic_norm, &critic_obs[a * d..b * d]),
                b - a,
                d,
                &self.device,
            );
            values(model.critic.value(obs))
        })
        .concat()
    }

    /// Folds a rollout's observations into the normalizers. `update` calls it after
    /// optimising: the stored log-probabilities and values were computed with the
    /// statistics of acting time, and re-normalizing with newer ones would show a policy
    /// change (a KL) that no gradient step made, which drove the adaptive rate to its floor.
    fn observe_rollout(&mut self, r: &Rollout) {
        if self.cfg.normalize_obs {
            self.obs_norm.update(&r.actor_obs);
            self.critic_norm.update(&r.critic_obs);
        }
    }

    /// Starts empty normalizers from a first batch of observations (rsl_rl normalizes
    /// even its first observations by their own statistics): without it the first
    /// rollout and update see raw values, which in extreme starts are large enough to
    /// overflow the update.
    pub fn seed_normalizers(&mut self, actor_obs: &[f32], critic_obs: &[f32]) {
        if self.cfg.normalize_obs && self.obs_norm.count == 0.0 {
            self.obs_norm.update(actor_obs);
            self.critic_norm.update(critic_obs);
        }
    }

    /// GAE advantages and returns; timeouts bootstrap through the value of their state.
    pub fn advantages(&self, r: &Rollout, last_values: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (t_max, n) = (r.steps(), r.envs);
        let (g, l) = (self.cfg.gamma, self.cfg.lam);
        let mut adv = vec![0.0f32; t_max * n];
        let mut ret = vec![0.0f32; t_max * n];
        for (e, last) in last_values.iter().enumerate().take(n) {
            let mut next_adv = 0.0f64;
            for t in (0..t_max).rev() {
                let k = t * n + e;
                let v = r.values[k] as f64;
                let next_v = if t + 1 < t_max {
                    r.values[k + n] as f64
                } else {
                    *last as f64
                };
                let mut rew = r.rewards[k] as f64;
                if r.timeouts[k] {
                    rew += g * v;
                }
                let not_done = if r.dones[k] { 0.0 } else { 1.0 };
                let delta = rew + g * next_v * not_done - v;
                next_adv = delta + g * l * not_done * next_adv;
                adv[k] = next_adv as f32;
                ret[k] = (next_adv + v) as f32;
            }
        }
        (adv, ret)
    }

    /// One PPO update on a rollout (whose observations are raw; they are normalized here
    /// with the statistics they were acted on), then the rollout joins the normalizers.
    pub fn update(&mut self, r: &Rollout, last_values: &[f32]) -> Result<UpdateStats> {
        let (adv, ret) = self.advantages(r, last_values);
        let b = adv.len();
        let adv = normalized_advantages(&adv);
        let data = self.update_data(r, adv, ret)?;
        let mut stats = UpdateStats {
            iteration: self.iteration,
            mean_reward: r.rewards.iter().map(|v| *v as f64).sum::<f64>() / b.max(1) as f64,
            ..Default::default()
        };
        // The NaN guard's restore point: the weights and optimizer before this update.
        let last_good = (self.model.clone(), self.optim.into_bytes()?);
        let (est_mse, n_mb) = self.run_epochs(&data, &mut stats, &last_good)?;
        if !stats.skipped && !params_finite(&self.model) {
            self.trip(&mut stats, &last_good)?;
        }
        if !stats.skipped {
            self.consecutive_trips = 0;
        }
        average_over_minibatches(&mut stats, est_mse, n_mb, data.est_batch.is_some());
        stats.learning_rate = self.lr;
        stats.nan_trips = self.nan_trips_total;
        self.observe_rollout(r);
        self.iteration += 1;
        Ok(stats)
    }

    /// The update's inputs: the rollout's observations normalized, the estimator's
    /// features as the rollout acted on them, the estimator's batch and the mirror's.
    fn update_data<'a>(
        &self,
        r: &'a Rollout,
        adv: Vec<f32>,
        ret: Vec<f32>,
    ) -> Result<UpdateData<'a>> {
        let b = adv.len();
        let (od, cd, ad) = (self.obs_norm.dim(), self.critic_norm.dim(), self.act_dim);
        let obs_all = self.normalized(&self.obs_norm, &r.actor_obs);
        let cobs_all = self.normalized(&self.critic_norm, &r.critic_obs);
        // The estimator's features as the rollout acted on them (the estimator trains
        // below, which must not show up as a policy change).
        let est_net = self.model.estimator.as_ref().map(|n| n.valid());
        let est_all = self
            .estimator_features(
                est_net.as_ref(),
                matrix(obs_all.clone(), b, od, &self.device),
            )
            .map(values);
        let est_w = est_all.as_ref().map_or(0, |e| e.len() / b.max(1));
        let est_batch = self.estimator_batch(r, &obs_all);
        let mirror = self.mirror_data(r, od, ad)?;
        let est_mirror = mirror.as_ref().and_then(|(mirrored, _)| {
            self.estimator_features(
                est_net.as_ref(),
                matrix(mirrored.clone(), b, od, &self.device),
            )
            .map(values)
        });
        Ok(UpdateData {
            r,
            obs: obs_all,
            cobs: cobs_all,
            adv,
            ret,
            est: est_all,
            est_w,
            est_batch,
            dims: (od, cd, ad),
            mirror,
            est_mirror,
        })
    }

    /// With the mirror loss on: the rollout's observations mirrored and normalized, and
    /// the action mirror as a matrix; the env's mirror must match the policy's sizes.
    fn mirror_data(
        &self,
        r: &Rollout,
        od: usize,
        ad: usize,
    ) -> Result<Option<(Vec<f32>, Vec<f32>)>> {
        Ok(match &self.mirror {
            Some((om, am)) if self.cfg.mirror_loss > 0.0 => {
                if om.len() != od || am.len() != ad {
                    bail!(
                        "the mirror covers {} observations and {} actions; the policy has {od} and {ad}",
                        om.len(),
                        am.len()
                    );
                }
                let mut p = vec![0.0f32; ad * ad];
                for i in 0..ad {
                    p[i * ad + am.to[i]] = am.sign[i] as f32;
                }
                let mirrored = self.normalized(&self.obs_norm, &om.apply_rows(&r.actor_obs));
                Some((mirrored, p))
            }
            _ if self.cfg.mirror_loss > 0.0 => {
                bail!("ppo.mirror_loss is on but the env gave no mirror")
            }
            _ => None,
        })
    }

    /// `cfg.epochs` passes over the rollout in shuffled minibatches, one optimizer step
    /// each; a non-finite minibatch trips the NaN guard and ends the update. The losses
    /// are summed into `stats`; returns the summed estimator MSE and the minibatches
    /// stepped.
    fn run_epochs(
        &mut self,
        data: &UpdateData,
        stats: &mut UpdateStats,
        last_good: &(ActorCritic, burn::tensor::Bytes),
    ) -> Result<(f64, f64)> {
        let b = data.adv.len();
        let mut est_mse = 0.0;
        let mb = (b / self.cfg.minibatches.max(1)).max(1);
        let mut n_mb = 0.0;
        for _ in 0..self.cfg.epochs {
            let perm = self.shuffled(b);
            for chunk in perm.chunks(mb) {
                // The estimator's reparameterisation noise for the whole minibatch, drawn
                // before the slices split it: the stream does not depend on `slices`.
                let eps = self
                    .cfg
                    .estimator
                    .as_ref()
                    .filter(|_| data.est_batch.is_some())
                    .map(|ec| normals(&mut self.rng, chunk.len() * ec.latent));
                let pass = self.minibatch_pass(data, chunk, eps.as_deref())?;
                let MinibatchPass {
                    mut grads,
                    loss: loss_v,
                    kl,
                    policy_loss,
                    value_loss,
                    entropy,
                    estimator_mse,
                } = pass;
                let grad_norm = clip_grad_norm(&self.model, &mut grads, self.cfg.max_grad_norm);
                if !loss_v.is_finite() || !grad_norm.is_finite() || !kl.is_finite() {
                    self.trip(stats, last_good)?;
                    return Ok((est_mse, n_mb));
                }
                self.adapt_learning_rate(kl);
                // Module clones share their tensors: this moves no weights.
                self.model = self.optim.step(self.lr, self.model.clone(), grads);
                est_mse += estimator_mse;
                stats.policy_loss += policy_loss;
                stats.value_loss += value_loss;
                stats.entropy += entropy;
                stats.kl += kl;
                stats.grad_norm += grad_norm;
                n_mb += 1.0;
            }
        }
        Ok((est_mse, n_mb))
    }

    /// 0..b shuffled by Fisher-Yates from our stream: the same permutation on every
    /// machine.
    fn shuffled(&mut self, b: usize) -> Vec<usize> {
        let mut perm: Vec<usize> = (0..b).collect();
        for i in (1..b).rev() {
            let j = (self.rng.next_u64() % (i as u64 + 1)) as usize;
            perm.swap(i, j);
        }
        perm
    }

    /// The adaptive schedule: the learning rate follows the minibatch's KL towards
    /// `desired_kl`, within [1e-5, 1e-2].
    fn adapt_learning_rate(&mut self, kl: f64) {
        if self.cfg.schedule == Schedule::Adaptive && self.cfg.desired_kl > 0.0 {
            if kl > 2.0 * self.cfg.desired_kl {
                self.lr = (self.lr / 1.5).max(1e-5);
            } else if kl < self.cfg.desired_kl / 2.0 && kl > 0.0 {
                self.lr = (self.lr * 1.5).min(1e-2);
            }
        }
    }

    /// One minibatch's gradient and losses, summed over `cfg.slices` equal slices computed
    /// in parallel (rayon, in the caller's pool). The slices and their order depend only on
    /// `slices`, never on the thread count, so the result is the same on any machine size;
    /// each slice's terms are weighted by its share of the minibatch, so the sum is the
    /// minibatch's mean loss.
    fn minibatch_pass(
        &self,
        d: &UpdateData,
        chunk: &[usize],
        eps: Option<&[f32]>,
    ) -> Result<MinibatchPass> {
        use rayon::prelude::*;
        let m = chunk.len();
        let slices = self.cfg.slices.clamp(1, m.max(1));
        let latent = self.cfg.estimator.as_ref().map_or(0, |e| e.latent);
        // The estimator's next-frame reconstruction averages over the rows that have a
        // next frame: the whole minibatch's count, so the slices add up to its mean.
        let recon_rows = d
            .est_batch
            .as_ref()
            .map(|e| chunk.iter().map(|&i| e.next_mask[i]).sum::<f32>().max(1.0));
        let (cfg, dev) = (&self.cfg, &self.device);
        // One copy of the weights per slice, each its own autodiff leaves (same ids, same
        // values, no data copied): slices sharing leaves would share one autodiff graph,
        // which burn merges and locks across threads (it deadlocked).
        let copies: Vec<ActorCritic> = if slices == 1 {
            vec![self.model.clone()]
        } else {
            (0..slices)
                .map(|_| self.model.clone().map(&mut FreshLeaves))
                .collect()
        };
        let parts: Vec<MinibatchPass> = (0..slices)
            .into_par_iter()
            .map(|k| {
                let model = &copies[k];
                let (a, z) = (k * m / slices, (k + 1) * m / slices);
                let w = (z - a) as f64 / m as f64;
                let eps = eps.map(|e| &e[a * latent..z * latent]);
                slice_pass(model, cfg, dev, d, &chunk[a..z], eps, w, recon_rows)
            })
            .collect();
        let mut total: Option<MinibatchPass> = None;
        for part in parts {
            total = Some(match total {
                None => part,
                Some(mut t) => {
                    add_grads(&self.model, &mut t.grads, part.grads);
                    t.loss += part.loss;
                    t.kl += part.kl;
                    t.policy_loss += part.policy_loss;
                    t.value_loss += part.value_loss;
                    t.entropy += part.entropy;
                    t.estimator_mse += part.estimator_mse;
                    t
                }
            });
        }
        total.ok_or_else(|| anyhow::anyhow!("empty minibatch"))
    }

    /// The estimator's training data from a rollout: per sample the current frame, the
    /// next frame of the same env (mask 0 at a rollout's end or an episode's), and the
    /// explicit targets from the raw privileged observation.
    fn estimator_batch(&self, r: &Rollout, obs_all: &[f32]) -> Option<EstimatorBatch> {
        let t = self.estimator_targets.as_ref()?;
        self.cfg.estimator.as_ref()?;
        let (od, cd, f) = (self.obs_norm.dim(), self.critic_norm.dim(), t.frame);
        let (steps, n) = (r.steps(), r.envs);
        let b = steps * n;
        let mut d = EstimatorBatch {
            frame: f,
            explicit_dim: t.columns.len(),
            current: Vec::with_capacity(b * f),
            next: Vec::with_capacity(b * f),
            next_mask: Vec::with_capacity(b),
            explicit: Vec::with_capacity(b * t.columns.len()),
        };
        for k in 0..b {
            d.current.extend_from_slice(&obs_all[k * od..k * od + f]);
            let has_next = k + n < b && !r.dones[k];
            let j = if has_next { k + n } else { k };
            d.next.extend_from_slice(&obs_all[j * od..j * od + f]);
            d.next_mask.push(if has_next { 1.0 } else { 0.0 });
            d.explicit
                .extend(t.columns.iter().map(|&c| r.critic_obs[k * cd + c]));
        }
        Some(d)
    }

    /// The NaN guard: restore the last good state, count, and fail when it repeats.
    fn trip(
        &mut self,
        stats: &mut UpdateStats,
        last_good: &(ActorCritic, burn::tensor::Bytes),
    ) -> Result<()> {
        self.model = last_good.0.clone();
        self.optim = new_optim()
            .from_bytes(last_good.1.clone())
            .map_err(|e| anyhow::anyhow!("cannot restore the optimizer state: {e:?}"))?;
        stats.skipped = true;
        self.nan_trips_total += 1;
        self.consecutive_trips += 1;
        tracing::warn!(
            "iteration {}: non-finite loss, gradient or weights; update skipped, last good state restored ({} in a row)",
            self.iteration,
            self.consecutive_trips
        );
        if self.consecutive_trips >= self.cfg.max_nan_trips.max(1) {
            bail!(
                "training diverged: {} updates in a row gave non-finite values (iteration {}); \
                 the last good weights are kept — lower the learning rate or bound the flow's scale",
                self.consecutive_trips,
                self.iteration
            );
        }
        Ok(())
    }
}
