//! Networks on burn's flex CPU backend, the small conversions between our `Vec<f32>`
//! buffers and burn tensors, and the gradient helpers every learner shares (norm clipping,
//! accumulation, finiteness, stable parameter ids).
//!
//! Weights are initialised from our own ChaCha stream (PyTorch's default uniform
//! +-1/sqrt(fan_in)) rather than burn's device RNG, so a seed alone fixes a network.

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::Rng;

/// The training device: flex with autodiff.
pub fn train_device() -> Device {
    Device::flex().autodiff()
}

/// A ChaCha8 stream restored at a saved position (seed, stream, word position): it goes on
/// exactly where the saved one was.
pub fn rng_at(seed: [u8; 32], stream: u64, word_pos: u128) -> ChaCha8Rng {
    use rand_chacha::rand_core::SeedableRng;
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(stream);
    rng.set_word_pos(word_pos);
    rng
}

pub fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal draw (Box-Muller), from our stream.
pub fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = uniform(rng).max(1e-300);
    let u2 = uniform(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `n` standard normal draws from our stream.
pub fn normals(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| normal(rng) as f32).collect()
}

pub fn matrix(data: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

pub fn vector(data: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = data.len();
    Tensor::from_data(TensorData::new(data, [n]), device)
}

/// The values of a tensor, row-major.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_default()
}

/// A linear layer `fan_in -> fan_out` with weights uniform in +- gain / sqrt(fan_in).
pub fn linear(
    rng: &mut ChaCha8Rng,
    fan_in: usize,
    fan_out: usize,
    gain: f64,
    device: &Device,
) -> Linear {
    let bound = gain / (fan_in as f64).sqrt();
    let w: Vec<f32> = (0..fan_in * fan_out)
        .map(|_| ((2.0 * uniform(rng) - 1.0) * bound) as f32)
        .collect();
    let b: Vec<f32> = (0..fan_out)
        .map(|_| ((2.0 * uniform(rng) - 1.0) * bound) as f32)
        .collect();
    Linear {
        weight: Param::from_tensor(matrix(w, fan_in, fan_out, device)),
        bias: Some(Param::from_tensor(vector(b, device))),
    }
}

/// A multilayer perceptron with ELU between layers and a linear output.
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

impl Mlp {
    /// `input -> hidden... -> output`; the output layer's weights are scaled by `out_gain`
    /// (small for policy means, so a new policy acts near zero).
    pub fn new(
        rng: &mut ChaCha8Rng,
        input: usize,
        hidden: &[usize],
        output: usize,
        out_gain: f64,
        device: &Device,
    ) -> Mlp {
        let mut sizes = vec![input];
        sizes.extend_from_slice(hidden);
        sizes.push(output);
        let n = sizes.len() - 1;
        let layers = (0..n)
            .map(|i| {
                let gain = if i + 1 == n { out_gain } else { 1.0 };
                linear(rng, sizes[i], sizes[i + 1], gain, device)
            })
            .collect();
        Mlp { layers }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let n = self.layers.len();
        let mut x = x;
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(x);
            if i + 1 < n {
                x = super::activation::elu(x);
            }
        }
        x
    }
}

/// Sums squared gradients of every float parameter.
struct GradNorm<'a> {
    grads: &'a GradientsParams,
    sum: f64,
}

impl ModuleVisitor for GradNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s: Vec<f32> = values(g.square().sum());
            self.sum += s.first().copied().unwrap_or(0.0) as f64;
        }
    }
}

/// Every float parameter's id, in module order.
struct Ids(Vec<(ParamId, usize)>);

impl ModuleVisitor for Ids {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push((param.id, D));
    }
}

/// Whether every parameter is finite.
struct Finite(bool);

impl ModuleVisitor for Finite {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.0 && values(param.val()).iter().any(|v| !v.is_finite()) {
            self.0 = false;
        }
    }
}

fn scale_grads<M: Module>(module: &M, grads: &mut GradientsParams, k: f64) {
    let mut ids = Ids(Vec::new());
    module.visit(&mut ids);
    for (id, d) in ids.0 {
        macro_rules! scale {
            ($d:literal) => {
                if let Some(g) = grads.remove::<$d>(id) {
                    grads.register::<$d>(id, g * k);
                }
            };
        }
        match d {
            1 => scale!(1),
            2 => scale!(2),
            3 => scale!(3),
            _ => scale!(4),
        }
    }
}

/// Numbers every parameter 1, 2, ... in module order: burn draws random ids, but the
/// optimizer's saved moments are keyed by id, so a restored model must get the same ones.
/// Gives parameters ids 1, 2, ... in module order. burn's fresh ids come from a global
/// generator, and Adam's saved state is keyed by id: without this a restored optimizer
/// would match nothing.
pub struct RenumberIds(pub u64);

impl burn::module::ModuleMapper for RenumberIds {
    fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        self.0 += 1;
        param.id = ParamId::from(self.0);
        param
    }
}

/// The global L2 norm of the gradients, and rescales them to `max_norm` when above it.
pub fn clip_grad_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    let mut gn = GradNorm { grads, sum: 0.0 };
    module.visit(&mut gn);
    let norm = gn.sum.sqrt();
    if norm.is_finite() && norm > max_norm {
        scale_grads(module, grads, max_norm / norm);
    }
    norm
}

pub fn params_finite<M: Module>(m: &M) -> bool {
    let mut f = Finite(true);
    m.visit(&mut f);
    f.0
}

/// Detaches every parameter into a new autodiff leaf with the same id and values.
pub struct FreshLeaves;

impl burn::module::ModuleMapper for FreshLeaves {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id;
        Param::initialized(id, param.val().detach().require_grad())
    }
}

/// `into += from`, parameter by parameter.
pub fn add_grads<M: Module>(module: &M, into: &mut GradientsParams, mut from: GradientsParams) {
    let mut ids = Ids(Vec::new());
    module.visit(&mut ids);
    for (id, d) in ids.0 {
        macro_rules! add {
            ($d:literal) => {
                match (into.remove::<$d>(id), from.remove::<$d>(id)) {
                    (Some(a), Some(b)) => into.register::<$d>(id, a + b),
                    (Some(a), None) | (None, Some(a)) => into.register::<$d>(id, a),
                    (None, None) => {}
                }
            };
        }
        match d {
            1 => add!(1),
            2 => add!(2),
            3 => add!(3),
            _ => add!(4),
        }
    }
}
