//! Networks on burn's flex CPU backend, and the small conversions between our `Vec<f32>`
//! buffers and burn tensors.
//!
//! Weights are initialised from our own ChaCha stream (PyTorch's default uniform
//! +-1/sqrt(fan_in)) rather than burn's device RNG, so a seed alone fixes a network.

use burn::module::{Module, Param};
use burn::nn::Linear;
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
