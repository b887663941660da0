//! tanh as one Burn operation with its own backward pass, computing exactly what the
//! composition 1 − 2 / (e^{2x} + 1) of six Burn operations computes, forward and backward,
//! in one pass over the elements each way instead of six or seven.
//!
//! Why: the composition (kept in [`composed_tanh`], the reference) allocated and walked a
//! tensor per operation, recomputed `exp` in its backward pass, and called the C library's
//! scalar `expf` per element; tanh was most of a PPO update's time
//! (docs/performance.md, "The update at the speed of its arithmetic"). Here the forward pass
//! keeps e^{2x} for the backward pass and takes `exp` eight lanes at a time
//! ([`crate::expf`], the library's bits).
//!
//! Why the bits do not move: every step is the same IEEE f32 operation in the same order as
//! Burn's graph of the composition performs it — forward a = 2x, e = exp(a), b = e + 1,
//! c = 1/b, d = −2c, y = d + 1; backward (Burn's rules for each operation, last first)
//! g·(−2), times −(1/(b·b)), times e, times 2 — except where e^{2x} overflows (x > 44.36),
//! whose gradient the composition's graph made NaN (0·∞) and this makes 0: a run that met
//! such an input used to fail as diverged, so no finished run's figures move.
//! tests/fused_tanh.rs checks values and
//! gradients against the composition bit for bit on both devices. The flex device runs the
//! single pass; ndarray runs the same operations as Burn's own, in order.

// burn-ndarray is deprecated in Burn 0.22 but is still one of pgrl's two devices.
#![allow(deprecated)]

use crate::expf::exp_in_place;
use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::flex::{FlexTensor, Layout};
use burn::backend::{Backend, Dispatch, Flex, NdArray, backend_extension, tensor::FloatTensor};
use burn::tensor::{BoolStore, Bytes, DType, Tensor};

/// The Burn operation: y = 1 − 2 / (e^{2x} + 1), elementwise.
#[backend_extension(NdArray, Flex, Autodiff)]
pub trait FusedTanh: Backend {
    fn fused_tanh(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// tanh of every element, as one operation (see the module docs).
pub fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as FusedTanh>::fused_tanh(x.into_dispatch()))
}

/// The reference: the same function as six Burn operations.
pub fn composed_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let e = x.mul_scalar(2.0).exp().add_scalar(1.0);
    e.recip().mul_scalar(-2.0).add_scalar(1.0)
}

/// What a device computes for the operation: the forward pass with e^{2x} kept for the
/// backward pass, and the backward pass from it. The default bodies are Burn's operations
/// in the composition's order.
pub trait TanhKernels: Backend {
    /// (y, e^{2x}).
    fn tanh_parts(x: FloatTensor<Self>) -> (FloatTensor<Self>, FloatTensor<Self>) {
        composed_parts::<Self>(x)
    }

    /// y alone.
    fn tanh_forward(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::tanh_parts(x).0
    }

    /// dL/dx from dL/dy and e = e^{2x}: Burn's backward rules of the composition, last
    /// operation first (add: g; ×−2: g·−2; recip: g·−(b⁻²) with b⁻² as recip(b·b); add: g;
    /// exp: g·e; ×2: g·2), except where e^{2x} overflowed (x > 44.36): there the composition's
    /// graph gives 0·∞ = NaN, and this gives 0, tanh's slope there in f32.
    fn tanh_grad(grad: FloatTensor<Self>, e: FloatTensor<Self>) -> FloatTensor<Self> {
        composed_grad::<Self>(grad, e)
    }
}

/// The composition's forward pass in Burn's operations: (y, e^{2x}).
fn composed_parts<B: Backend>(x: FloatTensor<B>) -> (FloatTensor<B>, FloatTensor<B>) {
    let e = B::float_exp(B::float_mul_scalar(x, 2f32.into()));
    let b = B::float_add_scalar(e.clone(), 1f32.into());
    let d = B::float_mul_scalar(B::float_recip(b), (-2f32).into());
    (B::float_add_scalar(d, 1f32.into()), e)
}

/// The composition's backward pass in Burn's operations, as its graph runs it.
fn composed_grad<B: Backend>(grad: FloatTensor<B>, e: FloatTensor<B>) -> FloatTensor<B> {
    let g = B::float_mul_scalar(grad, (-2f32).into());
    let b = B::float_add_scalar(e.clone(), 1f32.into());
    let inv_b2 = B::float_recip(B::float_mul(b.clone(), b));
    let g = B::float_mul(g, B::float_neg(inv_b2));
    let out = B::float_mul_scalar(B::float_mul(g, e.clone()), 2f32.into());
    let saturated = B::float_equal_elem(e, f32::INFINITY.into(), BoolStore::Native);
    B::float_mask_fill(out, saturated, 0f32.into())
}

impl TanhKernels for NdArray {}

impl FusedTanh for NdArray {
    fn fused_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::tanh_forward(x)
    }
}

impl FusedTanh for Flex {
    fn fused_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::tanh_forward(x)
    }
}

/// The f32 elements of a flex tensor in row-major order, if it holds f32.
fn flex_f32(t: &FlexTensor) -> Option<std::borrow::Cow<'_, [f32]>> {
    if t.dtype() != DType::F32 {
        return None;
    }
    let layout = t.layout();
    let n = layout.num_elements();
    if layout.is_contiguous() {
        let start = layout.start_offset();
        Some(std::borrow::Cow::Borrowed(
            &t.storage::<f32>()[start..start + n],
        ))
    } else {
        let c = t.to_contiguous();
        Some(std::borrow::Cow::Owned(c.storage::<f32>()[..n].to_vec()))
    }
}

fn flex_from(values: Vec<f32>, like: &FlexTensor) -> FlexTensor {
    let shape = like.layout().shape().clone();
    FlexTensor::new(
        Bytes::from_elems(values),
        Layout::contiguous(shape),
        DType::F32,
    )
}

/// e = e^{2x} for each x.
fn exp_twice(x: &[f32]) -> Vec<f32> {
    let mut e: Vec<f32> = x.iter().map(|&v| v * 2.0).collect();
    exp_in_place(&mut e);
    e
}

/// y = (1/(e + 1))·(−2) + 1, as the composition rounds it.
fn tanh_from_exp(e: f32) -> f32 {
    (1.0 / (e + 1.0)) * -2.0 + 1.0
}

impl TanhKernels for Flex {
    fn tanh_parts(x: FloatTensor<Self>) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let Some(values) = flex_f32(&x) else {
            return composed_parts::<Self>(x);
        };
        let e = exp_twice(&values);
        let y = e.iter().map(|&e| tanh_from_exp(e)).collect();
        (flex_from(y, &x), flex_from(e, &x))
    }

    fn tanh_forward(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let Some(values) = flex_f32(&x) else {
            return Self::tanh_parts(x).0;
        };
        let mut y = exp_twice(&values);
        y.iter_mut().for_each(|v| *v = tanh_from_exp(*v));
        flex_from(y, &x)
    }

    fn tanh_grad(grad: FloatTensor<Self>, e: FloatTensor<Self>) -> FloatTensor<Self> {
        let (Some(g), Some(ev)) = (flex_f32(&grad), flex_f32(&e)) else {
            return composed_grad::<Self>(grad, e);
        };
        let out = g
            .iter()
            .zip(ev.iter())
            .map(|(&g, &e)| {
                let b = e + 1.0;
                let grad = (((g * -2.0) * -(1.0 / (b * b))) * e) * 2.0;
                // A select, not a branch, so that the loop vectorises.
                if e == f32::INFINITY { 0.0 } else { grad }
            })
            .collect();
        flex_from(out, &e)
    }
}

/// The backward pass of the operation; its state is e^{2x}.
#[derive(Debug)]
struct TanhBackward;

impl<B: Backend + TanhKernels> Backward<B, 1> for TanhBackward {
    type State = FloatTensor<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let e = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| B::tanh_grad(grad, e));
    }
}

impl<B: Backend + TanhKernels, C: CheckpointStrategy> FusedTanh for Autodiff<B, C> {
    fn fused_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match TanhBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (y, e) = B::tanh_parts(x.into_primitive());
                prep.finish(e, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::tanh_forward(x.into_primitive())),
        }
    }
}
