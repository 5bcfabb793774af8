//! ELU (alpha = 1) and tanh as custom ops: one vectorised pass forward and one pass
//! backward (from the saved output), in place of burn's compositions of element-wise ops
//! whose exp and tanh burn-flex evaluates with scalar libm calls, the exp twice (the
//! autodiff's exp recomputes its output in the backward pass). ELU was the largest
//! non-matmul cost of a Gaussian PPO update and tanh (the flow's `l * tanh(s)` bound) of
//! a flow update (`hwcpipe bench learn`).
//!
//! exp and tanh are our own polynomials in plain f32 additions, multiplications and one
//! division (no FMA, no libm), so their bits are the same whatever vector width the CPU
//! offers: artifacts stay reproducible across machines and thread counts.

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
    Tensor::from_dispatch(<Dispatch as ActivationBackend>::elu(x.into_dispatch()))
}

/// ELU's slope from its output: 1 where y > 0, y + 1 = exp(x) elsewhere (1 at x = 0).
pub fn elu_slope<const D: usize>(y: Tensor<D>) -> Tensor<D> {
    y.clamp_max(0.0) + 1.0
}

/// tanh of `x`, differentiable once.
pub fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as ActivationBackend>::tanh(x.into_dispatch()))
}

#[backend_extension(Flex, Autodiff)]
pub trait ActivationBackend: Backend {
    /// y = x for x > 0, exp(x) - 1 otherwise.
    fn elu(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// ELU's input gradient from its output `y` and the output gradient.
    fn elu_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self>;
    fn tanh(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// tanh's input gradient from its output `y`: grad (1 - y^2).
    fn tanh_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl ActivationBackend for Flex {
    fn elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        map_f32(x, None, |x, _| elu_value(x)).unwrap_or_else(|x| {
            // Not f32 (never in this project): burn's own ops, same maths.
            let r = Flex::relu(x.clone());
            let neg = Flex::float_sub(x, r.clone());
            Flex::float_add(r, Flex::float_sub_scalar(Flex::float_exp(neg), 1.0.into()))
        })
    }

    fn elu_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        map_f32(grad, Some(&y), |g, y| g * elu_slope_value(y))
            .unwrap_or_else(|grad| composed_elu_backward::<Flex>(y, grad))
    }

    fn tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        map_f32(x, None, |x, _| tanh_value(x)).unwrap_or_else(Flex::float_tanh)
    }

    fn tanh_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        map_f32(grad, Some(&y), |g, y| g * (1.0 - y * y))
            .unwrap_or_else(|grad| composed_tanh_backward::<Flex>(y, grad))
    }
}

/// Autodiff for an op whose gradient is a function of its output: the output is the saved
/// state, so nothing is recomputed in the backward pass.
macro_rules! from_output_grad {
    ($name:ident, $backward:ident) => {{
        #[derive(Debug)]
        struct $name;

        impl<B: Backend + ActivationBackend> Backward<B, 1> for $name {
            type State = FloatTensor<B>;

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _: &mut Checkpointer,
            ) {
                let y = ops.state;
                unary::<B, _>(ops.parents, ops.node, grads, |grad| B::$backward(y, grad));
            }
        }
        $name
    }};
}

fn tracked<B, C, O>(
    op: O,
    x: FloatTensor<Autodiff<B, C>>,
    forward: fn(FloatTensor<B>) -> FloatTensor<B>,
) -> FloatTensor<Autodiff<B, C>>
where
    B: Backend + ActivationBackend,
    C: CheckpointStrategy,
    O: Backward<B, 1, State = FloatTensor<B>>,
{
    match op.prepare::<C>([x.node()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let y = forward(x.into_primitive());
            prep.finish(y.clone(), y)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(x.into_primitive())),
    }
}

impl<B: Backend + ActivationBackend, C: CheckpointStrategy> ActivationBackend for Autodiff<B, C> {
    fn elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<B, C, _>(from_output_grad!(EluGrad, elu_backward), x, B::elu)
    }

    // The backward ops are only reached when differentiating a gradient: composed of
    // differentiable ops.
    fn elu_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        composed_elu_backward::<Self>(y, grad)
    }

    fn tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<B, C, _>(from_output_grad!(TanhGrad, tanh_backward), x, B::tanh)
    }

    fn tanh_backward(y: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        composed_tanh_backward::<Self>(y, grad)
    }
}

fn composed_elu_backward<B: Backend>(y: FloatTensor<B>, grad: FloatTensor<B>) -> FloatTensor<B> {
    let slope = B::float_add_scalar(B::float_clamp_max(y, 0.0.into()), 1.0.into());
    B::float_mul(grad, slope)
}

fn composed_tanh_backward<B: Backend>(y: FloatTensor<B>, grad: FloatTensor<B>) -> FloatTensor<B> {
    let y2 = B::float_mul(y.clone(), y);
    let slope = B::float_add_scalar(B::float_neg(y2), 1.0.into());
    B::float_mul(grad, slope)
}

#[inline(always)]
fn elu_value(x: f32) -> f32 {
    // Branch-free: for x > 0 the exp term is exp(0) - 1 = 0 exactly.
    x.max(0.0) + expm1_nonpositive(x.min(0.0))
}

#[inline(always)]
fn elu_slope_value(y: f32) -> f32 {
    y.min(0.0) + 1.0
}

/// tanh(x) = sign(x) (-m) / (2 + m) with m = expm1(-2 |x|) in (-1, 0]: no cancellation
/// near 0 (m is computed directly, not as exp - 1), exactly +-1 for large |x|.
#[inline(always)]
fn tanh_value(x: f32) -> f32 {
    let m = expm1_nonpositive(-2.0 * x.abs());
    let t = -m / (2.0 + m);
    t.copysign(x)
}

/// exp(x) - 1 for x <= 0 to a few ulp, relative to the result (so also near 0):
/// x = n ln 2 + r with |r| <= ln 2 / 2 (Cody-Waite, two-part ln 2), exp(r) - 1 by the
/// degree-7 Taylor polynomial without its constant term (truncation < 1e-8 relative),
/// recombined as 2^n (exp(r) - 1) + (2^n - 1), with 2^n built in the exponent bits. Below
/// -87.3 (where 2^n would be subnormal) x is clamped, and the result rounds to -1.
/// 0 maps to 0 exactly.
#[inline(always)]
fn expm1_nonpositive(x: f32) -> f32 {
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
    let q = r
        * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // t's low mantissa bits hold n (its ulp is 1): 2^n from integer ops alone, where a
    // float-to-int cast would be a per-lane saturating conversion.
    let scale = f32::from_bits(t.to_bits().wrapping_sub(ROUND_BITS).wrapping_add(127) << 23);
    scale * q + (scale - 1.0)
}

/// `target[i] = f(target[i], other[i])` over same-shaped f32 tensors, in `target`'s own
/// buffer when nothing else holds it (a fresh layer output, an incoming gradient), else in
/// a copy. Gives the tensor back when it is not f32 or the shapes differ (the caller falls
/// back to burn's ops). Large tensors are split over the rayon pool in fixed chunks; an
/// element's value does not depend on the split.
fn map_f32(
    target: FlexTensor,
    other: Option<&FlexTensor>,
    f: impl Fn(f32, f32) -> f32 + Sync,
) -> Result<FlexTensor, FlexTensor> {
    let is_f32 = |t: &FlexTensor| t.dtype() == DType::F32;
    if !is_f32(&target)
        || other.is_some_and(|o| !is_f32(o) || o.layout().shape() != target.layout().shape())
    {
        return Err(target);
    }
    let other = other.map(FlexTensor::to_contiguous);
    let other: Option<&[f32]> = match &other {
        Some(o) => match o.as_slice::<f32>() {
            Some(s) => Some(s),
            None => return Err(target),
        },
        None => None,
    };
    let len = target.layout().num_elements();
    let whole = |t: &FlexTensor| t.layout().contiguous_offsets() == Some((0, len));
    let mut out = if whole(&target) {
        target
    } else {
        target.to_contiguous()
    };
    if !(whole(&out) && out.try_storage_mut::<f32>().is_some_and(|b| b.len() == len)) {
        // Shared (or a view into a larger buffer): write into a copy.
        let copy = out
            .as_slice::<f32>()
            .map(<[f32]>::to_vec)
            .unwrap_or_default();
        out = FlexTensor::from_data(TensorData::new(copy, out.layout().shape().clone()));
    }
    let Some(buf) = out.try_storage_mut::<f32>() else {
        unreachable!("a fresh or unshared buffer is unique")
    };
    const CHUNK: usize = 1 << 15;
    let run = |start: usize, chunk: &mut [f32]| {
        let other = other.map(|o| &o[start..start + chunk.len()]);
        kernel(chunk, other, &f);
    };
    if len > 2 * CHUNK {
        buf.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(i, chunk)| run(i * CHUNK, chunk));
    } else {
        run(0, buf);
    }
    Ok(out)
}

/// The loop, compiled for the widest SIMD the CPU has. Unlike a reduction it needs no cap
/// in the portable numeric mode (src/numerics.rs): each element is computed alone, without
/// FMA contraction, so AVX-512, AVX2 and SSE2 give the same bits (tests/determinism.rs
/// runs it on an emulated AVX2-only CPU).
fn kernel(out: &mut [f32], other: Option<&[f32]>, f: &(impl Fn(f32, f32) -> f32 + Sync)) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F, checked just above.
        unsafe { kernel_avx512(out, other, f) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { kernel_avx2(out, other, f) };
        return;
    }
    kernel_plain(out, other, f);
}

#[inline(always)]
fn kernel_plain(out: &mut [f32], other: Option<&[f32]>, f: &impl Fn(f32, f32) -> f32) {
    match other {
        Some(other) => {
            for (o, &b) in out.iter_mut().zip(other) {
                *o = f(*o, b);
            }
        }
        None => {
            for o in out.iter_mut() {
                *o = f(*o, 0.0);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel_avx512(out: &mut [f32], other: Option<&[f32]>, f: &impl Fn(f32, f32) -> f32) {
    kernel_plain(out, other, f);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn kernel_avx2(out: &mut [f32], other: Option<&[f32]>, f: &impl Fn(f32, f32) -> f32) {
    kernel_plain(out, other, f);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against f64 libm over the whole domain, at a fine step: errors relative to the
    /// result (so near 0 too; measured 8.5e-8 for expm1, 1.6e-7 for tanh, i.e. 1-2 ulp),
    /// and the exact values at 0 and at large inputs.
    #[test]
    fn expm1_and_tanh_match_libm_to_a_few_ulp() {
        // Worst |ours - f64| / |f64| over [lo, hi], stepping 1e-6 near 0 and 1e-3 elsewhere.
        let worst = |ours: fn(f32) -> f32, exact: fn(f64) -> f64, lo: f32, hi: f32| {
            let (mut worst, mut x) = (0.0f64, lo);
            while x <= hi {
                let want = exact(x as f64);
                if want != 0.0 {
                    worst = worst.max(((ours(x) as f64 - want) / want).abs());
                }
                x += if x.abs() < 0.01 { 1e-6 } else { 1e-3 };
            }
            worst
        };
        let worst_expm1 = worst(expm1_nonpositive, f64::exp_m1, -90.0, 0.0);
        let worst_tanh = worst(tanh_value, f64::tanh, -12.0, 12.0);
        assert!(
            worst_expm1 < 1.5e-7,
            "expm1: worst relative error {worst_expm1}"
        );
        assert!(
            worst_tanh < 2.5e-7,
            "tanh: worst relative error {worst_tanh}"
        );
        assert_eq!(expm1_nonpositive(0.0), 0.0);
        assert_eq!(elu_value(0.0), 0.0);
        assert_eq!(elu_value(2.5), 2.5);
        assert_eq!(elu_value(-200.0), -1.0);
        assert_eq!(tanh_value(0.0), 0.0);
        assert_eq!(tanh_value(30.0), 1.0);
        assert_eq!(tanh_value(-30.0), -1.0);
        assert_eq!(tanh_value(1e-30), 1e-30);
    }
}
