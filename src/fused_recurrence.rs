//! An LSTM's or a GRU's recurrence over a whole sequence as one Burn operation with its own
//! backward pass: the gates' input part x·W_x + b_x of every step comes in as one tensor
//! (one matmul over the sequence, outside), and the steps run here on host buffers.
//!
//! Why: stepping the cell with Burn's operations cost about 25 operations per step, each
//! forward and backward, and a recurrent PPO update was almost all per-operation overhead
//! (docs/performance.md, "Recurrent networks"). Here a step is one small matrix product
//! (`gemm`, the crate Burn's flex device multiplies with) and one pass over the gates; the
//! backward pass keeps the activated gates instead of recomputing them, and the weight
//! gradient is one product over the whole sequence.
//!
//! The equations are PyTorch's (and Burn's `Lstm`/`Gru`'s), gates side by side — LSTM:
//! input, forget, cell, output; GRU: reset, update, new — with gh = h·W_h + b_h:
//! - LSTM: i, f, o = σ(gx + gh), g = tanh(gx + gh), c' = f·c + i·g, h' = o·tanh(c');
//! - GRU: r, z = σ(gx + gh), n = tanh(gx_n + r·gh_n), h' = (1 − z)·n + z·h.
//!
//! σ(x) = 1 / (1 + e^{−x}) and tanh(x) = 1 − 2 / (e^{2x} + 1) take `exp` eight lanes at a
//! time ([`crate::expf`]); both saturate to their limits, and their slopes come from their
//! values (σ(1 − σ), 1 − tanh²), so no input makes a gradient NaN. The bits differ from the
//! per-step composition ([`crate::recurrent::Memory::unroll_composed`], kept as the
//! reference): tests/recurrent.rs checks values and gradients against it, against Burn's own
//! `Lstm`/`Gru` and against finite differences. Runs of a cohort never mix (each has its
//! own loop), so a cohort keeps each run's bits.

// burn-ndarray is deprecated in Burn 0.22 but is still one of pgrl's two devices.
#![allow(deprecated)]

use crate::expf::exp_in_place;
use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::{
    Backend, Dispatch, Flex, NdArray, TensorMetadata, backend_extension, tensor::FloatTensor,
};
use burn::tensor::{Shape, Tensor, TensorData};
use std::sync::Arc;
use std::task::{Context, Poll, Waker};

/// The Burn operation. `gx` `[R, T·N, G·H]` (each step's x·W_x + b_x, step-major: row t·N + i
/// is env i at step t), `w_h` `[R, H, G·H]`, `b_h` `[R, 1, G·H]`, `state` `[R, N, S]` (h, then
/// an LSTM's c), `keep` `[R, T·N, 1]` (0 where an env's state is zeroed before that step, 1
/// elsewhere; applied from the second step on; no gradient). Returns the state after each
/// step, `[R, T·N, S]`.
#[backend_extension(NdArray, Flex, Autodiff)]
pub trait FusedRecurrence: Backend {
    fn recurrence(
        gx: FloatTensor<Self>,
        w_h: FloatTensor<Self>,
        b_h: FloatTensor<Self>,
        state: FloatTensor<Self>,
        keep: FloatTensor<Self>,
        lstm: bool,
    ) -> FloatTensor<Self>;
}

/// The states after each step of a sequence (see [`FusedRecurrence`]).
pub fn recurrence(
    gx: Tensor<3>,
    w_h: Tensor<3>,
    b_h: Tensor<3>,
    state: Tensor<3>,
    keep: Tensor<3>,
    lstm: bool,
) -> Tensor<3> {
    Tensor::from_dispatch(<Dispatch as FusedRecurrence>::recurrence(
        gx.into_dispatch(),
        w_h.into_dispatch(),
        b_h.into_dispatch(),
        state.into_dispatch(),
        keep.into_dispatch(),
        lstm,
    ))
}

/// The sizes of one call.
#[derive(Clone, Copy, Debug)]
struct Dims {
    runs: usize,
    /// T.
    steps: usize,
    /// N.
    envs: usize,
    /// H.
    hidden: usize,
    lstm: bool,
}

impl Dims {
    fn gates(&self) -> usize {
        if self.lstm { 4 } else { 3 }
    }

    /// G·H.
    fn width(&self) -> usize {
        self.gates() * self.hidden
    }

    /// S: h, then an LSTM's c.
    fn state(&self) -> usize {
        if self.lstm {
            2 * self.hidden
        } else {
            self.hidden
        }
    }

    fn rows(&self) -> usize {
        self.steps * self.envs
    }

    /// (T·N, G·H, S, H, N), the sizes the loops index by.
    fn sizes(&self) -> (usize, usize, usize, usize, usize) {
        (
            self.rows(),
            self.width(),
            self.state(),
            self.hidden,
            self.envs,
        )
    }
}

/// The inputs on the host.
struct Inputs {
    gx: Vec<f32>,
    w: Vec<f32>,
    b: Vec<f32>,
    state: Vec<f32>,
    keep: Vec<f32>,
}

/// What the forward pass keeps for the backward pass (all runs, run-major).
#[derive(Debug)]
struct Saved {
    dims: Dims,
    /// `[R, H, G·H]`.
    w: Vec<f32>,
    /// `[R, T·N]`.
    keep: Vec<f32>,
    /// The activated gates, `[R, T·N, G·H]` (LSTM i, f, g, o; GRU r, z, n).
    gates: Vec<f32>,
    /// LSTM: tanh(c') `[R, T·N, H]`; GRU: gh_n = h·W_hn + b_hn, `[R, T·N, H]`.
    extra: Vec<f32>,
    /// The state each step starts from (after the reset), `[R, T·N, S]`.
    prev: Vec<f32>,
}

/// A CPU device's future, which is ready when made.
fn ready<F: Future>(future: F) -> F::Output {
    let mut future = std::pin::pin!(future);
    match future
        .as_mut()
        .poll(&mut Context::from_waker(Waker::noop()))
    {
        Poll::Ready(value) => value,
        Poll::Pending => unreachable!("pgrl's CPU devices read tensors synchronously"),
    }
}

fn host<B: Backend>(t: FloatTensor<B>) -> Vec<f32> {
    ready(B::float_into_data(t))
        .expect("a CPU tensor reads")
        .try_into_vec::<f32>()
        .expect("pgrl tensors are float32")
}

fn device_tensor<B: Backend>(
    values: Vec<f32>,
    dims: [usize; 3],
    device: &B::Device,
) -> FloatTensor<B> {
    B::float_from_data(TensorData::new(values, Shape::new(dims)), device)
}

impl Inputs {
    fn read<B: Backend>(
        gx: FloatTensor<B>,
        w_h: FloatTensor<B>,
        b_h: FloatTensor<B>,
        state: FloatTensor<B>,
        keep: FloatTensor<B>,
        lstm: bool,
    ) -> (Self, Dims) {
        let [runs, rows, _] = dims3(&gx.shape());
        let [_, envs, _] = dims3(&state.shape());
        let [_, hidden, _] = dims3(&w_h.shape());
        let dims = Dims {
            runs,
            steps: rows / envs.max(1),
            envs,
            hidden,
            lstm,
        };
        let inputs = Self {
            gx: host::<B>(gx),
            w: host::<B>(w_h),
            b: host::<B>(b_h),
            state: host::<B>(state),
            keep: host::<B>(keep),
        };
        (inputs, dims)
    }
}

fn dims3(shape: &Shape) -> [usize; 3] {
    [shape[0], shape[1], shape[2]]
}

/// The forward pass on the device's tensors: the output, and what the backward pass needs.
fn forward<B: Backend>(
    gx: FloatTensor<B>,
    w_h: FloatTensor<B>,
    b_h: FloatTensor<B>,
    state: FloatTensor<B>,
    keep: FloatTensor<B>,
    lstm: bool,
) -> (FloatTensor<B>, Saved) {
    let device = gx.device();
    let (inputs, dims) = Inputs::read::<B>(gx, w_h, b_h, state, keep, lstm);
    let (out, saved) = forward_host(inputs, dims);
    let shape = [dims.runs, dims.rows(), dims.state()];
    (device_tensor::<B>(out, shape, &device), saved)
}

/// dst = (accumulate ? dst : 0) + lhs·rhs, an m×k by k×n product with the given (row,
/// column) strides, on one thread.
#[allow(clippy::too_many_arguments)]
fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    dst_rs: usize,
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
    accumulate: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(dst.len() >= (m - 1) * dst_rs + n);
    if k > 0 {
        assert!(lhs.len() > (m - 1) * lhs_rs + (k - 1) * lhs_cs);
        assert!(rhs.len() > (k - 1) * rhs_rs + (n - 1) * rhs_cs);
    }
    // SAFETY: the asserts keep every index gemm reads or writes inside the slices.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// σ of every element, in place.
fn sigmoid_in_place(xs: &mut [f32]) {
    xs.iter_mut().for_each(|x| *x = -*x);
    exp_in_place(xs);
    xs.iter_mut().for_each(|e| *e = 1.0 / (1.0 + *e));
}

/// tanh of every element, in place.
fn tanh_in_place(xs: &mut [f32]) {
    xs.iter_mut().for_each(|x| *x *= 2.0);
    exp_in_place(xs);
    xs.iter_mut().for_each(|e| *e = 1.0 - 2.0 / (*e + 1.0));
}

fn forward_host(inputs: Inputs, dims: Dims) -> (Vec<f32>, Saved) {
    let (rows, gw, s, hw, n) = dims.sizes();
    let mut out = vec![0.0f32; dims.runs * rows * s];
    let mut gates = vec![0.0f32; dims.runs * rows * gw];
    let mut extra = vec![0.0f32; dims.runs * rows * hw];
    let mut prev = vec![0.0f32; dims.runs * rows * s];
    let mut gh = vec![0.0f32; n * gw];
    for r in 0..dims.runs {
        let w = &inputs.w[r * hw * gw..(r + 1) * hw * gw];
        let b = &inputs.b[r * gw..(r + 1) * gw];
        let mut state = inputs.state[r * n * s..(r + 1) * n * s].to_vec();
        for t in 0..dims.steps {
            let row0 = r * rows + t * n;
            if t > 0 {
                for (i, env) in state.chunks_exact_mut(s).enumerate() {
                    let k = inputs.keep[row0 + i];
                    env.iter_mut().for_each(|v| *v *= k);
                }
            }
            prev[row0 * s..(row0 + n) * s].copy_from_slice(&state);
            for row in gh.chunks_exact_mut(gw) {
                row.copy_from_slice(b);
            }
            matmul((n, gw, hw), &mut gh, gw, &state, (s, 1), w, (gw, 1), true);
            let g = &mut gates[row0 * gw..(row0 + n) * gw];
            let gx = &inputs.gx[row0 * gw..(row0 + n) * gw];
            let ex = &mut extra[row0 * hw..(row0 + n) * hw];
            if dims.lstm {
                g.iter_mut()
                    .zip(gx.iter().zip(&gh))
                    .for_each(|(g, (x, h))| *g = x + h);
                for env in g.chunks_exact_mut(gw) {
                    let (sig, cell) = env.split_at_mut(2 * hw);
                    let (cell, out_gate) = cell.split_at_mut(hw);
                    sigmoid_in_place(sig);
                    tanh_in_place(cell);
                    sigmoid_in_place(out_gate);
                }
                for i in 0..n {
                    let env = &g[i * gw..(i + 1) * gw];
                    let st = &mut state[i * s..(i + 1) * s];
                    let (h, c) = st.split_at_mut(hw);
                    for j in 0..hw {
                        c[j] = env[hw + j] * c[j] + env[j] * env[2 * hw + j];
                    }
                    ex[i * hw..(i + 1) * hw].copy_from_slice(c);
                    tanh_in_place(&mut ex[i * hw..(i + 1) * hw]);
                    for j in 0..hw {
                        h[j] = env[3 * hw + j] * ex[i * hw + j];
                    }
                }
            } else {
                for i in 0..n {
                    let (env, x, h) = (
                        &mut g[i * gw..(i + 1) * gw],
                        &gx[i * gw..(i + 1) * gw],
                        &gh[i * gw..(i + 1) * gw],
                    );
                    for j in 0..2 * hw {
                        env[j] = x[j] + h[j];
                    }
                    sigmoid_in_place(&mut env[..2 * hw]);
                    ex[i * hw..(i + 1) * hw].copy_from_slice(&h[2 * hw..]);
                    for j in 0..hw {
                        env[2 * hw + j] = x[2 * hw + j] + env[j] * h[2 * hw + j];
                    }
                    tanh_in_place(&mut env[2 * hw..]);
                    let st = &mut state[i * s..(i + 1) * s];
                    for j in 0..hw {
                        let (z, cand) = (env[hw + j], env[2 * hw + j]);
                        st[j] = (1.0 - z) * cand + z * st[j];
                    }
                }
            }
            out[row0 * s..(row0 + n) * s].copy_from_slice(&state);
        }
    }
    let keep = inputs.keep;
    let saved = Saved {
        dims,
        w: inputs.w,
        keep,
        gates,
        extra,
        prev,
    };
    (out, saved)
}

/// The gradients of [`forward_host`]'s inputs.
struct Grads {
    gx: Vec<f32>,
    w: Vec<f32>,
    b: Vec<f32>,
    state: Vec<f32>,
}

/// Backpropagation through the sequence, last step first, from the gradient of the output.
fn backward_host(saved: &Saved, d_out: &[f32]) -> Grads {
    let dims = saved.dims;
    let (rows, gw, s, hw, n) = dims.sizes();
    let mut d_gx = vec![0.0f32; dims.runs * rows * gw];
    let mut d_w = vec![0.0f32; dims.runs * hw * gw];
    let mut d_b = vec![0.0f32; dims.runs * gw];
    let mut d_state = vec![0.0f32; dims.runs * n * s];
    // The gradient of h·W_h + b_h, which differs from gx's in a GRU's new gate.
    let mut d_gh = vec![0.0f32; rows * gw];
    for r in 0..dims.runs {
        let w = &saved.w[r * hw * gw..(r + 1) * hw * gw];
        let mut carry = vec![0.0f32; n * s];
        let mut d_prev = vec![0.0f32; n * s];
        let mut ds = vec![0.0f32; n * s];
        for t in (0..dims.steps).rev() {
            let row0 = r * rows + t * n;
            let local = t * n;
            for ((d, a), b) in ds
                .iter_mut()
                .zip(&d_out[row0 * s..(row0 + n) * s])
                .zip(&carry)
            {
                *d = a + b;
            }
            let g = &saved.gates[row0 * gw..(row0 + n) * gw];
            let ex = &saved.extra[row0 * hw..(row0 + n) * hw];
            let prev = &saved.prev[row0 * s..(row0 + n) * s];
            let dx = &mut d_gx[row0 * gw..(row0 + n) * gw];
            let dh_rows = &mut d_gh[local * gw..(local + n) * gw];
            for i in 0..n {
                let (g, ex, prev) = (
                    &g[i * gw..(i + 1) * gw],
                    &ex[i * hw..(i + 1) * hw],
                    &prev[i * s..(i + 1) * s],
                );
                let (dx, dgh) = (
                    &mut dx[i * gw..(i + 1) * gw],
                    &mut dh_rows[i * gw..(i + 1) * gw],
                );
                let (ds, dp) = (&ds[i * s..(i + 1) * s], &mut d_prev[i * s..(i + 1) * s]);
                if dims.lstm {
                    for j in 0..hw {
                        let (ig, fg, cg, og) = (g[j], g[hw + j], g[2 * hw + j], g[3 * hw + j]);
                        let tc = ex[j];
                        let dh = ds[j];
                        let dc = ds[hw + j] + dh * og * (1.0 - tc * tc);
                        dx[j] = dc * cg * ig * (1.0 - ig);
                        dx[hw + j] = dc * prev[hw + j] * fg * (1.0 - fg);
                        dx[2 * hw + j] = dc * ig * (1.0 - cg * cg);
                        dx[3 * hw + j] = dh * tc * og * (1.0 - og);
                        dp[hw + j] = dc * fg;
                        dp[j] = 0.0;
                    }
                    dgh.copy_from_slice(dx);
                } else {
                    for j in 0..hw {
                        let (rg, zg, ng) = (g[j], g[hw + j], g[2 * hw + j]);
                        let dh = ds[j];
                        let dn = dh * (1.0 - zg) * (1.0 - ng * ng);
                        let dz = dh * (prev[j] - ng) * zg * (1.0 - zg);
                        let dr = dn * ex[j] * rg * (1.0 - rg);
                        dx[j] = dr;
                        dx[hw + j] = dz;
                        dx[2 * hw + j] = dn;
                        dgh[j] = dr;
                        dgh[hw + j] = dz;
                        dgh[2 * hw + j] = dn * rg;
                        dp[j] = dh * zg;
                    }
                }
            }
            // dh_prev += d(gh)·W_hᵀ.
            matmul(
                (n, hw, gw),
                &mut d_prev,
                s,
                dh_rows,
                (gw, 1),
                w,
                (1, gw),
                true,
            );
            if t > 0 {
                for i in 0..n {
                    let k = saved.keep[row0 + i];
                    for v in 0..s {
                        carry[i * s + v] = d_prev[i * s + v] * k;
                    }
                }
            } else {
                d_state[r * n * s..(r + 1) * n * s].copy_from_slice(&d_prev);
            }
        }
        // dW_h = Σ_t h_prevᵀ·d(gh), one product over the whole sequence.
        let prev = &saved.prev[r * rows * s..(r + 1) * rows * s];
        matmul(
            (hw, gw, rows),
            &mut d_w[r * hw * gw..(r + 1) * hw * gw],
            gw,
            prev,
            (1, s),
            &d_gh,
            (gw, 1),
            false,
        );
        let db = &mut d_b[r * gw..(r + 1) * gw];
        for row in d_gh.chunks_exact(gw) {
            db.iter_mut().zip(row).for_each(|(a, b)| *a += b);
        }
    }
    Grads {
        gx: d_gx,
        w: d_w,
        b: d_b,
        state: d_state,
    }
}

/// The concrete devices run [`forward`] (without keeping anything for a backward pass).
macro_rules! on_the_host {
    ($($device:ty),*) => {$(
        impl FusedRecurrence for $device {
            fn recurrence(
                gx: FloatTensor<Self>,
                w_h: FloatTensor<Self>,
                b_h: FloatTensor<Self>,
                state: FloatTensor<Self>,
                keep: FloatTensor<Self>,
                lstm: bool,
            ) -> FloatTensor<Self> {
                forward::<Self>(gx, w_h, b_h, state, keep, lstm).0
            }
        }
    )*};
}

on_the_host!(NdArray, Flex);

/// The backward pass of the operation; its state is what the forward pass kept.
#[derive(Debug)]
struct RecurrenceBackward;

/// [`Saved`] and the device the gradients go to.
#[derive(Debug, Clone)]
struct BackwardState<D> {
    saved: Arc<Saved>,
    device: D,
}

impl<B: Backend> Backward<B, 4> for RecurrenceBackward {
    type State = BackwardState<B::Device>;

    fn backward(self, ops: Ops<Self::State, 4>, grads: &mut Gradients, _: &mut Checkpointer) {
        let BackwardState { saved, device } = ops.state;
        let dims = saved.dims;
        let d_out = host::<B>(grads.consume::<B>(&ops.node));
        let g = backward_host(&saved, &d_out);
        let [gx, w, b, state] = ops.parents;
        let (gw, hw) = (dims.width(), dims.hidden);
        let parts = [
            (gx, g.gx, [dims.runs, dims.rows(), gw]),
            (w, g.w, [dims.runs, hw, gw]),
            (b, g.b, [dims.runs, 1, gw]),
            (state, g.state, [dims.runs, dims.envs, dims.state()]),
        ];
        for (node, values, shape) in parts {
            if let Some(node) = node {
                grads.register::<B>(node.id, device_tensor::<B>(values, shape, &device));
            }
        }
    }
}

impl<B: Backend, C: CheckpointStrategy> FusedRecurrence for Autodiff<B, C> {
    fn recurrence(
        gx: FloatTensor<Self>,
        w_h: FloatTensor<Self>,
        b_h: FloatTensor<Self>,
        state: FloatTensor<Self>,
        keep: FloatTensor<Self>,
        lstm: bool,
    ) -> FloatTensor<Self> {
        let nodes = [gx.node(), w_h.node(), b_h.node(), state.node()];
        let primitives = (
            gx.into_primitive(),
            w_h.into_primitive(),
            b_h.into_primitive(),
            state.into_primitive(),
            keep.into_primitive(),
        );
        let (gx, w_h, b_h, state, keep) = primitives;
        match RecurrenceBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let device = gx.device();
                let (out, saved) = forward::<B>(gx, w_h, b_h, state, keep, lstm);
                let saved = Arc::new(saved);
                prep.finish(BackwardState { saved, device }, out)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(forward::<B>(gx, w_h, b_h, state, keep, lstm).0)
            }
        }
    }
}
