//! A network's memory: layers before a recurrent cell, and the cell — an LSTM or a GRU
//! with PyTorch's (and Burn's `Lstm`/`Gru`'s) equations and gate order — with a leading run
//! dimension on every parameter, as `StackedMlp` has, so that the R runs of a cohort step
//! in one op. (Burn's own `Lstm` and `Gru` have no run dimension and compute each gate with
//! two matmuls of its own; tests/recurrent.rs checks this cell against them.)
//!
//! The state of one env is one host vector: h (GRU), or h then c (LSTM). [`Memory::unroll`]
//! steps a sequence of T steps of N envs laid out step-major (row t·N + i), zeroing an
//! env's state before the steps where its episode starts.

use crate::config::{Activation, CellKind, RecurrentConfig};
use crate::fused_recurrence::recurrence;
use crate::layers::{StackedLinear, activate, tensor3, to_host};
use crate::rng::PgrlRng;
use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};
use rand::RngExt;

/// The recurrent cell of R runs: gates = x·W_x + b_x + h·W_h + b_h, the gates side by side
/// (LSTM: input, forget, cell, output; GRU: reset, update, new).
#[derive(Module, Debug)]
pub struct Cell {
    /// `[R, d_in, G·H]`.
    pub input_weight: Param<Tensor<3>>,
    /// `[R, H, G·H]`.
    pub hidden_weight: Param<Tensor<3>>,
    /// `[R, 1, G·H]` each.
    pub input_bias: Param<Tensor<3>>,
    pub hidden_bias: Param<Tensor<3>>,
    #[module(skip)]
    pub kind: CellKind,
}

/// Layers before the cell (each activated) and the cell, of R runs.
#[derive(Module, Debug)]
pub struct Memory {
    pub before: Vec<StackedLinear>,
    pub cell: Cell,
    #[module(skip)]
    pub activation: Activation,
}

/// Which envs start an episode at which step of a sequence (their state is zeroed first).
/// The mask is applied at every step after the first, starts or not: a graph whose shape
/// followed the data would sum the state's gradient contributions in an order that depends
/// on the other runs of a cohort (and a run would no longer get its bits alone).
pub struct Resets {
    /// `[R, T·N, 1]`: 0 where the row's env starts an episode, 1 elsewhere.
    pub keep: Tensor<3>,
}

impl Resets {
    /// From each run's flags `[T·N]` (row t·N + i: env i starts an episode at step t; none
    /// in the first step); a run without flags keeps every state. `None` without any run.
    pub fn new(starts: &[Option<Vec<bool>>], device: &Device) -> Option<Self> {
        let rows = starts.iter().flatten().map(Vec::len).max()?;
        let mut keep = Vec::with_capacity(starts.len() * rows);
        for s in starts {
            match s {
                Some(s) => keep.extend(s.iter().map(|&start| if start { 0.0 } else { 1.0 })),
                None => keep.resize(keep.len() + rows, 1.0),
            }
        }
        Some(Self {
            keep: tensor3(keep, starts.len(), rows, 1, device),
        })
    }
}

/// What [`Memory::unroll`] returns.
pub struct Unrolled {
    /// h after each step, `[R, T·N, H]`: what the layers after the cell read.
    pub hidden: Tensor<3>,
    /// An LSTM's c after each step, `[R, T·N, H]`.
    pub cells: Option<Tensor<3>>,
    /// The state after the last step, `[R, N, S]`.
    pub last: Tensor<3>,
}

/// Draws `n` values from U(−bound, bound).
fn uniform(n: usize, bound: f32, rng: &mut PgrlRng) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-bound..bound)).collect()
}

fn param3(values: Vec<f32>, dims: [usize; 3], device: &Device) -> Param<Tensor<3>> {
    Param::from_data(TensorData::new(values, dims), device)
}

/// Burn's own: a sigmoid or tanh built from `exp` (as `nets::activate`'s tanh is) gives
/// NaN gradients where a saturated LSTM gate's e^x overflows (0 · ∞).
fn sigmoid<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    burn::tensor::activation::sigmoid(x)
}

fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.tanh()
}

impl CellKind {
    /// Gates side by side.
    fn gates(self) -> usize {
        match self {
            CellKind::Lstm => 4,
            CellKind::Gru => 3,
        }
    }
}

impl RecurrentConfig {
    /// One run's memory reading `d_input` values, with `activation` after each layer before
    /// the cell: each layer U(±1/√fan_in) (`nn.Linear`), every cell parameter U(±1/√H)
    /// (`nn.LSTM`, `nn.GRU`), all from `rng`.
    pub fn init(
        &self,
        d_input: usize,
        activation: Activation,
        device: &Device,
        rng: &mut PgrlRng,
    ) -> Memory {
        let mut d = d_input;
        let before = self
            .before
            .iter()
            .map(|&width| {
                let bound = 1.0 / (d as f32).sqrt();
                let layer = StackedLinear {
                    weight: param3(uniform(d * width, bound, rng), [1, d, width], device),
                    bias: param3(uniform(width, bound, rng), [1, 1, width], device),
                };
                d = width;
                layer
            })
            .collect();
        let (h, g) = (self.hidden, self.kind.gates() * self.hidden);
        let bound = 1.0 / (h as f32).sqrt();
        let cell = Cell {
            input_weight: param3(uniform(d * g, bound, rng), [1, d, g], device),
            hidden_weight: param3(uniform(h * g, bound, rng), [1, h, g], device),
            input_bias: param3(uniform(g, bound, rng), [1, 1, g], device),
            hidden_bias: param3(uniform(g, bound, rng), [1, 1, g], device),
            kind: self.kind,
        };
        Memory {
            before,
            cell,
            activation,
        }
    }
}

/// Every run's values of `params` (same shape `[1, a, b]` or `[R_k, a, b]`), stacked in order.
fn stack_params(params: &[&Param<Tensor<3>>], device: &Device) -> Param<Tensor<3>> {
    let [_, a, b] = params[0].val().dims();
    let mut values = Vec::new();
    let mut runs = 0;
    for p in params {
        runs += p.val().dims()[0];
        values.extend(to_host(p.val()));
    }
    param3(values, [runs, a, b], device)
}

fn unstack_param(p: &Param<Tensor<3>>, run: usize, device: &Device) -> Param<Tensor<3>> {
    let [_, a, b] = p.val().dims();
    let all = to_host(p.val());
    param3(
        all[run * a * b..(run + 1) * a * b].to_vec(),
        [1, a, b],
        device,
    )
}

impl Memory {
    /// The cell's width H.
    pub fn hidden(&self) -> usize {
        self.cell.hidden_weight.val().dims()[1]
    }

    /// Values in one env's state: H, or 2H for an LSTM (h then c).
    pub fn state_size(&self) -> usize {
        match self.cell.kind {
            CellKind::Lstm => 2 * self.hidden(),
            CellKind::Gru => self.hidden(),
        }
    }

    /// Widths of the layers before the cell, and H (to check a checkpoint fits a config).
    pub fn sizes(&self) -> (Vec<usize>, usize) {
        let before = self
            .before
            .iter()
            .map(|l| l.weight.val().dims()[2])
            .collect();
        (before, self.hidden())
    }

    /// The runs' memories (same shapes) as one, in order.
    pub fn stack(memories: &[&Memory], device: &Device) -> Self {
        let first = memories[0];
        let before = (0..first.before.len())
            .map(|i| StackedLinear {
                weight: stack_params(
                    &memories
                        .iter()
                        .map(|m| &m.before[i].weight)
                        .collect::<Vec<_>>(),
                    device,
                ),
                bias: stack_params(
                    &memories
                        .iter()
                        .map(|m| &m.before[i].bias)
                        .collect::<Vec<_>>(),
                    device,
                ),
            })
            .collect();
        let cells: Vec<&Cell> = memories.iter().map(|m| &m.cell).collect();
        let stacked = |get: fn(&Cell) -> &Param<Tensor<3>>| {
            stack_params(&cells.iter().map(|c| get(c)).collect::<Vec<_>>(), device)
        };
        Self {
            before,
            cell: Cell {
                input_weight: stacked(|c| &c.input_weight),
                hidden_weight: stacked(|c| &c.hidden_weight),
                input_bias: stacked(|c| &c.input_bias),
                hidden_bias: stacked(|c| &c.hidden_bias),
                kind: first.cell.kind,
            },
            activation: first.activation,
        }
    }

    /// Run `run`'s memory alone (fresh parameter ids).
    pub fn unstack(&self, run: usize, device: &Device) -> Self {
        let c = &self.cell;
        Self {
            before: self
                .before
                .iter()
                .map(|l| StackedLinear {
                    weight: unstack_param(&l.weight, run, device),
                    bias: unstack_param(&l.bias, run, device),
                })
                .collect(),
            cell: Cell {
                input_weight: unstack_param(&c.input_weight, run, device),
                hidden_weight: unstack_param(&c.hidden_weight, run, device),
                input_bias: unstack_param(&c.input_bias, run, device),
                hidden_bias: unstack_param(&c.hidden_bias, run, device),
                kind: c.kind,
            },
            activation: self.activation,
        }
    }

    /// Steps `x` (`[R, T·N, d_input]`, step-major) from `state` (`[R, N, S]`), zeroing each
    /// env's state before the steps `resets` marks (after the first): the layers before the
    /// cell and the cell's input part x·W_x + b_x as one product over the whole sequence,
    /// then the recurrence as one operation ([`crate::fused_recurrence`]).
    pub fn unroll(
        &self,
        x: Tensor<3>,
        state: Tensor<3>,
        resets: Option<&Resets>,
        n: usize,
    ) -> Unrolled {
        let c = &self.cell;
        let hw = self.hidden();
        let [runs, rows, _] = x.dims();
        let mut x = x;
        for layer in &self.before {
            x = activate(
                self.activation,
                x.matmul(layer.weight.val()) + layer.bias.val(),
            );
        }
        let keep = match resets {
            Some(r) => r.keep.clone(),
            None => Tensor::ones([runs, rows, 1], &x.device()),
        };
        let gx = x.matmul(c.input_weight.val()) + c.input_bias.val();
        let lstm = c.kind == CellKind::Lstm;
        let states = recurrence(
            gx,
            c.hidden_weight.val(),
            c.hidden_bias.val(),
            state,
            keep,
            lstm,
        );
        Unrolled {
            hidden: states.clone().narrow(2, 0, hw),
            cells: lstm.then(|| states.clone().narrow(2, hw, hw)),
            last: states.narrow(1, rows - n, n),
        }
    }

    /// The reference for [`Self::unroll`]: the same function stepped with Burn's own
    /// operations, one step at a time (tests compare the two; Burn's autodiff gives its
    /// gradients). Each step reads its own rows of `x` (a slice of the input, which needs no
    /// gradient): slicing a product of the whole sequence instead costs, in the backward
    /// pass, a zeroed gradient of the whole product per step.
    pub fn unroll_composed(
        &self,
        x: Tensor<3>,
        state: Tensor<3>,
        resets: Option<&Resets>,
        n: usize,
    ) -> Unrolled {
        let c = &self.cell;
        let hw = self.hidden();
        let [_, rows, _] = x.dims();
        let (w_x, b_x) = (c.input_weight.val(), c.input_bias.val());
        let (w_h, b_h) = (c.hidden_weight.val(), c.hidden_bias.val());
        let lstm = c.kind == CellKind::Lstm;
        let mut h = state.clone().narrow(2, 0, hw);
        let mut cell = lstm.then(|| state.narrow(2, hw, hw));
        let steps = rows / n;
        let (mut hs, mut cs) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
        for t in 0..steps {
            if let Some(r) = resets.filter(|_| t > 0) {
                let keep = r.keep.clone().narrow(1, t * n, n);
                h = h * keep.clone();
                cell = cell.map(|c| c * keep);
            }
            let mut x_t = x.clone().narrow(1, t * n, n);
            for layer in &self.before {
                x_t = activate(
                    self.activation,
                    x_t.matmul(layer.weight.val()) + layer.bias.val(),
                );
            }
            let gx = x_t.matmul(w_x.clone()) + b_x.clone();
            let gh = h.clone().matmul(w_h.clone()) + b_h.clone();
            let gate = |g: &Tensor<3>, k: usize, width: usize| g.clone().narrow(2, k * hw, width);
            match cell.take() {
                Some(c_prev) => {
                    let gates = gx + gh;
                    // The three sigmoid gates are not side by side (input, forget, cell,
                    // output): one sigmoid over all four, the cell gate's value unused.
                    let sig = sigmoid(gates.clone());
                    let (i, f, o) = (gate(&sig, 0, hw), gate(&sig, 1, hw), gate(&sig, 3, hw));
                    let g = tanh(gate(&gates, 2, hw));
                    let c_new = f * c_prev + i * g;
                    h = o * tanh(c_new.clone());
                    cs.push(c_new.clone());
                    cell = Some(c_new);
                }
                None => {
                    let rz = sigmoid(gate(&gx, 0, 2 * hw) + gate(&gh, 0, 2 * hw));
                    let (r, z) = (gate(&rz, 0, hw), gate(&rz, 1, hw));
                    let candidate = tanh(gate(&gx, 2, hw) + r * gate(&gh, 2, hw));
                    h = candidate * z.clone().neg().add_scalar(1.0) + z * h;
                }
            }
            hs.push(h.clone());
        }
        let last = match &cell {
            Some(c) => Tensor::cat(vec![h.clone(), c.clone()], 2),
            None => h,
        };
        Unrolled {
            hidden: Tensor::cat(hs, 1),
            cells: lstm.then(|| Tensor::cat(cs, 1)),
            last,
        }
    }
}

/// A `[R, N, S]` state from host values.
pub fn state_tensor(values: Vec<f32>, runs: usize, n: usize, device: &Device) -> Tensor<3> {
    let s = values.len() / (runs * n).max(1);
    tensor3(values, runs, n, s, device)
}
