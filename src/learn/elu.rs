//! ELU (alpha = 1) as one custom op: a single vectorised pass forward and a single pass
//! backward, in place of burn's composition of five element-wise ops (each allocating
//! its output) whose exp burn-flex evaluates with scalar libm `expf`, twice (the
//! autodiff's exp recomputes its output in the backward pass). ELU was the largest
//! non-matmul cost of a PPO update (`hwcpipe bench learn`).
//!
//! The exp is our own polynomial in plain f32 additions and multiplications (no FMA, no
//! libm), so its bits are the same whatever vector width the CPU offers: artifacts stay
//! reproducible across machines and thread counts.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ActivationOps, FloatTensorOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, backend_extension};
use burn::tensor::{DType, Tensor, TensorData};
use rayon::prelude::*;

/// ELU of `x`, differentiable once (the discriminator's gradient penalty differentiates
/// its explicit input gradient, which uses this op's value, never its second derivative).
pub fn elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as EluBackend>::elu(x.into_dispatch()))
}

/// ELU's slope from its output: 1 where y > 0, y + 1 = exp(x) elsewhere (1 at x = 0).
pub fn elu_slope<const D: usize>(y: Tensor<D>) -> Tensor<D> {
    y.clamp_max(0.0) + 1.0
}

#[backend_extension(Flex, Autodiff)]
pub trait EluBackend: Backend {
    /// y = x for x > 0, exp(x) - 1 otherwise.
    fn elu(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// The input gradient from the output `y` and the output gradient.
    fn elu_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl EluBackend for Flex {
    fn elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        map_f32(&[&x], |[x]| elu_value(x)).unwrap_or_else(|| {
            // Not f32 (never in this project): burn's own ops, same maths.
            let r = Flex::relu(x.clone());
            let neg = Flex::float_sub(x, r.clone());
            Flex::float_add(r, Flex::float_sub_scalar(Flex::float_exp(neg), 1.0.into()))
        })
    }

    fn elu_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        map_f32(&[&y, &grad], |[y, g]| g * slope_value(y)).unwrap_or_else(|| {
            let slope = Flex::float_add_scalar(Flex::float_clamp_max(y, 0.0.into()), 1.0.into());
            Flex::float_mul(grad, slope)
        })
    }
}

impl<B: Backend + EluBackend, C: CheckpointStrategy> EluBackend for Autodiff<B, C> {
    fn elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        /// Keeps the output: the slope is a function of it, so no exp is recomputed.
        #[derive(Debug)]
        struct EluGrad;

        impl<B: Backend + EluBackend> Backward<B, 1> for EluGrad {
            type State = FloatTensor<B>;

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _: &mut Checkpointer,
            ) {
                let y = ops.state;
                unary::<B, _>(ops.parents, ops.node, grads, |grad| {
                    B::elu_backward(y, grad)
                });
            }
        }

        match EluGrad.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let y = B::elu(x.into_primitive());
                prep.finish(y.clone(), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::elu(x.into_primitive())),
        }
    }

    fn elu_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        // Only reached when differentiating a gradient: compose differentiable ops.
        let slope = Self::float_add_scalar(Self::float_clamp_max(y, 0.0.into()), 1.0.into());
        Self::float_mul(grad, slope)
    }
}

#[inline(always)]
fn elu_value(x: f32) -> f32 {
    // Branch-free: for x > 0 the exp term is exp(0) - 1 = 0 exactly.
    x.max(0.0) + (exp_nonpositive(x.min(0.0)) - 1.0)
}

#[inline(always)]
fn slope_value(y: f32) -> f32 {
    y.min(0.0) + 1.0
}

/// exp(x) for x <= 0 to ~1 ulp: x = n ln 2 + r with |r| <= ln 2 / 2 (Cody-Waite, two-part
/// ln 2), exp(r) by its degree-7 Taylor polynomial (truncation < 1e-8 relative), times
/// 2^n built in the exponent bits. Below -87.3 (where 2^n would be subnormal) it returns
/// exp(-87.3) ~ 1e-38, which ELU's `- 1` rounds away. exp(0) is exactly 1.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // 1.5 * 2^23: adding it rounds to the nearest integer (ties to even) with a plain
    // addition, which vectorises on every x86 level.
    const ROUND: f32 = 12_582_912.0;
    const ROUND_BITS: u32 = 0x4B40_0000;
    let x = x.max(-87.3);
    let t = x * LOG2E + ROUND;
    let n = t - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // t's low mantissa bits hold n (its ulp is 1): 2^n from integer ops alone, where a
    // float-to-int cast would be a per-lane saturating conversion.
    let scale = f32::from_bits(t.to_bits().wrapping_sub(ROUND_BITS).wrapping_add(127) << 23);
    p * scale
}

/// Element-wise map over same-shaped contiguous f32 tensors into a new one; `None` when an
/// input is not f32 (the caller falls back to burn's ops). Non-contiguous inputs are made
/// contiguous first. Large tensors are split over the rayon pool in fixed chunks: each
/// element's value does not depend on the split.
fn map_f32<const N: usize>(
    inputs: &[&FlexTensor; N],
    f: impl Fn([f32; N]) -> f32 + Sync,
) -> Option<FlexTensor> {
    if inputs.iter().any(|t| t.dtype() != DType::F32) {
        return None;
    }
    let owned: Vec<FlexTensor> = inputs.iter().map(|t| t.to_contiguous()).collect();
    let slices: Vec<&[f32]> = owned
        .iter()
        .map(|t| t.as_slice::<f32>())
        .collect::<Option<_>>()?;
    let len = slices[0].len();
    if slices.iter().any(|s| s.len() != len) {
        return None;
    }
    let mut out = vec![0.0f32; len];
    const CHUNK: usize = 1 << 15;
    let run = |start: usize, chunk: &mut [f32]| {
        let parts: [&[f32]; N] = std::array::from_fn(|k| &slices[k][start..start + chunk.len()]);
        kernel(chunk, &parts, &f);
    };
    if len > 2 * CHUNK {
        out.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(i, chunk)| run(i * CHUNK, chunk));
    } else {
        run(0, &mut out);
    }
    let shape = inputs[0].layout().shape().clone();
    Some(FlexTensor::from_data(TensorData::new(out, shape)))
}

/// The loop, compiled for AVX-512 where the CPU has it (same bits: no FMA contraction).
fn kernel<const N: usize>(
    out: &mut [f32],
    inputs: &[&[f32]; N],
    f: &(impl Fn([f32; N]) -> f32 + Sync),
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F, checked just above.
        unsafe { kernel_avx512(out, inputs, f) };
        return;
    }
    kernel_plain(out, inputs, f);
}

#[inline(always)]
fn kernel_plain<const N: usize>(
    out: &mut [f32],
    inputs: &[&[f32]; N],
    f: &impl Fn([f32; N]) -> f32,
) {
    for (i, o) in out.iter_mut().enumerate() {
        *o = f(std::array::from_fn(|k| inputs[k][i]));
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel_avx512<const N: usize>(
    out: &mut [f32],
    inputs: &[&[f32]; N],
    f: &impl Fn([f32; N]) -> f32,
) {
    kernel_plain(out, inputs, f);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_libm_to_a_few_ulp() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x <= 0.0 {
            let want = (x as f64).exp();
            let got = exp_nonpositive(x) as f64;
            worst = worst.max(((got - want) / want).abs());
            x += 0.001;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(elu_value(0.0), 0.0);
        assert_eq!(elu_value(2.5), 2.5);
        assert_eq!(elu_value(-200.0), -1.0);
    }
}
