//! Policy families behind one interface: the Gaussian policy of rsl_rl (MLP mean,
//! state-independent log-std) and NFPO's RealNVP flow conditioned on the observation,
//! with its log-scale bounded as `l * tanh(s)` (or the study's other modes).
//!
//! Sampling noise comes from the caller (our own ChaCha streams) so rollouts are
//! reproducible; log-probabilities are exact (the flow's by the change of variables).

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::nn::{Mlp, matrix, vector};

const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// How a coupling layer bounds its log-scale s (NFPO Figure 2's study).
#[derive(
    Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum ScaleBound {
    /// s unchanged (`s_none`: unstable, the NaN guard's test case).
    None,
    /// clip(s, -l, l).
    Clip,
    /// l * tanh(s): NFPO's choice.
    #[default]
    Tanh,
    /// No scale at all, translation only (`no_s`).
    NoScale,
}

/// Which policy family, and its sizes.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(tag = "family", rename_all = "snake_case", deny_unknown_fields)]
pub enum PolicySpec {
    Gaussian {
        #[serde(default = "default_hidden")]
        #[schemars(length(min = 1), inner(range(min = 1, max = crate::learn::MAX_WIDTH)))]
        hidden: Vec<usize>,
        #[serde(default = "default_init_std")]
        #[schemars(extend("exclusiveMinimum" = 0))]
        init_std: f64,
    },
    Flow {
        /// Coupling layers (NFPO: 4).
        #[serde(default = "default_layers")]
        #[schemars(range(min = 1))]
        layers: usize,
        /// Hidden widths of each coupling network (NFPO Table S1: [64] on URG).
        #[serde(default = "default_flow_hidden")]
        #[schemars(length(min = 1), inner(range(min = 1, max = crate::learn::MAX_WIDTH)))]
        hidden: Vec<usize>,
        /// l of the bound (NFPO: 0.5).
        #[serde(default = "default_scale_limit")]
        #[schemars(extend("exclusiveMinimum" = 0))]
        scale_limit: f64,
        #[serde(default)]
        scale_bound: ScaleBound,
    },
}

impl PolicySpec {
    /// Whether both describe the same networks (the Gaussian's initial std only seeds a
    /// fresh policy, so it does not count).
    pub fn same_networks(&self, other: &PolicySpec) -> bool {
        match (self, other) {
            (PolicySpec::Gaussian { hidden: a, .. }, PolicySpec::Gaussian { hidden: b, .. }) => {
                a == b
            }
            (a, b) => a == b,
        }
    }
}

fn default_hidden() -> Vec<usize> {
    vec![512, 256, 128]
}
fn default_init_std() -> f64 {
    1.0
}
fn default_layers() -> usize {
    4
}
fn default_flow_hidden() -> Vec<usize> {
    vec![64]
}
fn default_scale_limit() -> f64 {
    0.5
}

#[derive(Module, Debug)]
pub struct GaussianActor {
    pub mean: Mlp,
    pub log_std: Param<Tensor<1>>,
}

/// One coupling layer: the dims where `mask` is 1 pass through and, with the observation,
/// set the scale and shift of the others.
#[derive(Module, Debug)]
pub struct Coupling {
    pub net: Mlp,
    pub mask: Tensor<1>,
}

#[derive(Module, Debug)]
pub struct FlowActor {
    pub couplings: Vec<Coupling>,
    #[module(skip)]
    pub bound: ScaleBound,
    #[module(skip)]
    pub limit: f64,
}

#[derive(Module, Debug)]
pub enum Actor {
    Gaussian(GaussianActor),
    Flow(FlowActor),
}

impl Actor {
    pub fn new(
        spec: &PolicySpec,
        obs: usize,
        act: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Actor {
        match spec {
            PolicySpec::Gaussian { hidden, init_std } => Actor::Gaussian(GaussianActor {
                mean: Mlp::new(rng, obs, hidden, act, 0.01, device),
                log_std: Param::from_tensor(vector(vec![init_std.ln() as f32; act], device)),
            }),
            PolicySpec::Flow {
                layers,
                hidden,
                scale_limit,
                scale_bound,
            } => {
                let couplings = (0..*layers)
                    .map(|j| {
                        // Alternating odd / even masks.
                        let mask: Vec<f32> = (0..act)
                            .map(|i| if (i + j) % 2 == 0 { 1.0 } else { 0.0 })
                            .collect();
                        Coupling {
                            net: Mlp::new(rng, act + obs, hidden, 2 * act, 0.01, device),
                            mask: vector(mask, device),
                        }
                    })
                    .collect();
                Actor::Flow(FlowActor {
                    couplings,
                    bound: *scale_bound,
                    limit: *scale_limit,
                })
            }
        }
    }

    pub fn is_flow(&self) -> bool {
        matches!(self, Actor::Flow(_))
    }

    /// Log-probability of `act` under the policy at `obs` sampled at temperature `tau`
    /// (the Gaussian's std times tau, the flow's base N(0, tau^2 I): the distribution `act`
    /// draws from), and the entropy ([N]; the Gaussian's closed form, zero for the flow,
    /// which has none in closed form). At tau = 1 no term is added, so the figures are
    /// those of the untempered policy bit for bit.
    pub fn log_prob(&self, obs: Tensor<2>, act: Tensor<2>, tau: f64) -> (Tensor<1>, Tensor<1>) {
        let ln_tau = tau.ln();
        match self {
            Actor::Gaussian(g) => {
                let [n, _] = act.dims();
                let mu = g.mean.forward(obs);
                let mut log_std = g.log_std.val().unsqueeze_dim::<2>(0);
                if tau != 1.0 {
                    log_std = log_std + ln_tau;
                }
                let z = (act - mu) / log_std.clone().exp();
                let lp = (z.square() * (-0.5) - log_std.clone() - 0.5 * LN_2PI)
                    .sum_dim(1)
                    .squeeze_dim::<1>(1);
                let ent = (log_std + 0.5 * (LN_2PI + 1.0))
                    .sum_dim(1)
                    .squeeze_dim::<1>(1);
                (lp, ent.expand([n]))
            }
            Actor::Flow(f) => {
                let (mut z, log_det) = f.forward(obs, act);
                let mut per_dim = -0.5 * LN_2PI;
                if tau != 1.0 {
                    z = z / tau;
                    per_dim -= ln_tau;
                }
                let lp = (z.square() * (-0.5) + per_dim)
                    .sum_dim(1)
                    .squeeze_dim::<1>(1)
                    + log_det;
                let zeros = lp.zeros_like();
                (lp, zeros)
            }
        }
    }

    /// Actions for `obs` from standard normal `noise` ([N, A]) scaled by the temperature:
    /// mean + tau * std * noise, or the flow's inverse of tau * noise. `noise = 0` gives the
    /// deterministic action (NFPO A.5).
    pub fn act(&self, obs: Tensor<2>, noise: Tensor<2>, tau: f64) -> Tensor<2> {
        match self {
            Actor::Gaussian(g) => {
                let mu = g.mean.forward(obs);
                let std = g.log_std.val().exp().unsqueeze_dim::<2>(0);
                mu + noise * std * tau
            }
            Actor::Flow(f) => f.inverse(obs, noise * tau),
        }
    }
}

impl FlowActor {
    fn scale_shift(&self, c: &Coupling, kept: Tensor<2>, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let [_, a] = kept.dims();
        let out = c.net.forward(Tensor::cat(vec![kept, obs], 1));
        let s = out.clone().narrow(1, 0, a);
        let t = out.narrow(1, a, a);
        let l = self.limit;
        let s = match self.bound {
            ScaleBound::None => s,
            ScaleBound::Clip => s.clamp(-l, l),
            ScaleBound::Tanh => super::activation::tanh(s) * l,
            ScaleBound::NoScale => s.zeros_like(),
        };
        let free = (c.mask.clone() * (-1.0) + 1.0).unsqueeze_dim::<2>(0);
        (s * free.clone(), t * free)
    }

    /// a -> z with log |det dz/da| ([N]).
    pub fn forward(&self, obs: Tensor<2>, act: Tensor<2>) -> (Tensor<2>, Tensor<1>) {
        let [n, _] = act.dims();
        let mut x = act;
        let mut log_det: Tensor<1> = Tensor::zeros([n], &x.device());
        for c in &self.couplings {
            let m = c.mask.clone().unsqueeze_dim::<2>(0);
            let kept = x.clone() * m;
            let (s, t) = self.scale_shift(c, kept, obs.clone());
            x = x * s.clone().exp() + t;
            log_det = log_det + s.sum_dim(1).squeeze_dim::<1>(1);
        }
        (x, log_det)
    }

    /// z -> a (the sampling direction).
    pub fn inverse(&self, obs: Tensor<2>, z: Tensor<2>) -> Tensor<2> {
        let mut x = z;
        for c in self.couplings.iter().rev() {
            let m = c.mask.clone().unsqueeze_dim::<2>(0);
            let kept = x.clone() * m;
            let (s, t) = self.scale_shift(c, kept, obs.clone());
            x = (x - t) * (s * (-1.0)).exp();
        }
        x
    }
}

/// The value function.
#[derive(Module, Debug)]
pub struct Critic {
    pub net: Mlp,
}

impl Critic {
    pub fn new(obs: usize, hidden: &[usize], rng: &mut ChaCha8Rng, device: &Device) -> Critic {
        Critic {
            net: Mlp::new(rng, obs, hidden, 1, 1.0, device),
        }
    }

    pub fn value(&self, obs: Tensor<2>) -> Tensor<1> {
        self.net.forward(obs).squeeze_dim::<1>(1)
    }
}

/// Standard normal noise [rows, cols] from our stream.
pub fn noise(rng: &mut ChaCha8Rng, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    matrix(super::nn::normals(rng, rows * cols), rows, cols, device)
}

#[cfg(test)]
mod tests {
    use super::super::nn::{train_device, values};
    use super::*;
    use rand_chacha::rand_core::SeedableRng;

    /// The tempered log-probability is that of the distribution the tempered sampler
    /// draws from: over actions drawn at tau = 1, the mean of pi_tau / pi_1 is 1 (an
    /// importance-sampling identity; its variance is finite for tau < sqrt 2). Leaving
    /// out the base's -ln tau per dim would put it at tau^-A (7.7 for A = 4, tau = 0.6).
    #[test]
    fn tempered_log_probabilities_are_the_tempered_samplers() {
        let device = train_device();
        let (obs_dim, act, n, tau) = (3, 4, 20_000, 0.6);
        let specs = [
            PolicySpec::Gaussian {
                hidden: vec![16],
                init_std: 0.8,
            },
            PolicySpec::Flow {
                layers: 4,
                hidden: vec![16],
                scale_limit: 0.5,
                scale_bound: ScaleBound::Tanh,
            },
        ];
        for spec in &specs {
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let actor = Actor::new(spec, obs_dim, act, &mut rng, &device);
            let obs = noise(&mut rng, n, obs_dim, &device);
            let a = actor.act(obs.clone(), noise(&mut rng, n, act, &device), 1.0);
            let (lp1, _) = actor.log_prob(obs.clone(), a.clone(), 1.0);
            let (lpt, _) = actor.log_prob(obs, a, tau);
            let w: Vec<f32> = values((lpt - lp1).exp());
            let mean = w.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
            assert!(
                (mean - 1.0).abs() < 0.05,
                "{spec:?}: E[pi_tau / pi_1] = {mean}"
            );
        }
    }
}
