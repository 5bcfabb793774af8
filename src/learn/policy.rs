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

    /// Log-probability of `act` under the policy at `obs` ([N]), and the entropy ([N];
    /// the Gaussian's closed form, zero for the flow, which has none in closed form).
    pub fn log_prob(&self, obs: Tensor<2>, act: Tensor<2>) -> (Tensor<1>, Tensor<1>) {
        match self {
            Actor::Gaussian(g) => {
                let [n, a] = act.dims();
                let mu = g.mean.forward(obs);
                let log_std = g.log_std.val().unsqueeze_dim::<2>(0);
                let z = (act - mu) / log_std.clone().exp();
                let lp = (z.square() * (-0.5) - log_std.clone() - 0.5 * LN_2PI)
                    .sum_dim(1)
                    .squeeze_dim::<1>(1);
                let ent = (log_std + 0.5 * (LN_2PI + 1.0))
                    .sum_dim(1)
                    .squeeze_dim::<1>(1);
                let ent = ent.expand([n]);
                let _ = a;
                (lp, ent)
            }
            Actor::Flow(f) => {
                let (z, log_det) = f.forward(obs, act);
                let lp = (z.square() * (-0.5) - 0.5 * LN_2PI)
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
