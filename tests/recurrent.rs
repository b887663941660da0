//! pgrl's recurrent cell against Burn's own `Lstm` and `Gru` (the same weights, the same
//! outputs), the fused recurrence against the same cell stepped with Burn's operations
//! (values and every gradient, through Burn's graph), episode starts inside a sequence
//! against sequences started afresh, and the gradients of a masked sequence against
//! central finite differences.

use burn::module::Param;
use burn::nn::{GruConfig, LstmConfig};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use pgrl::config::{Activation, CellKind, RecurrentConfig};
use pgrl::device::DeviceKind;
use pgrl::nets::{tensor3, to_host};
use pgrl::recurrent::{Memory, Resets, state_tensor};
use pgrl::rng::stream;
use rand::RngExt;

const D: usize = 3;
const H: usize = 5;
const N: usize = 4;
const T: usize = 6;

fn memory(kind: CellKind, device: &Device) -> Memory {
    RecurrentConfig {
        kind,
        hidden: H,
        before: Vec::new(),
    }
    .init(D, Activation::Tanh, device, &mut stream(7, 3))
}

/// `[N, T, D]` inputs (Burn's batch-first layout) and the same step-major `[1, T·N, D]`.
fn inputs(device: &Device) -> (Tensor<3>, Tensor<3>) {
    let mut rng = stream(11, 1);
    let x: Vec<f32> = (0..N * T * D)
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();
    let mut step_major = Vec::with_capacity(x.len());
    for t in 0..T {
        for i in 0..N {
            step_major.extend_from_slice(&x[(i * T + t) * D..(i * T + t + 1) * D]);
        }
    }
    (
        Tensor::from_data(TensorData::new(x, [N, T, D]), device),
        tensor3(step_major, 1, T * N, D, device),
    )
}

/// Columns `k·H..(k+1)·H` of a `[1, rows, G·H]` parameter, as a `[rows, H]` (weight) or
/// `[H]` (bias) Burn parameter.
fn gate(p: &Param<Tensor<3>>, k: usize) -> (Vec<f32>, usize) {
    let [_, rows, cols] = p.val().dims();
    let all = to_host(p.val());
    let mut out = Vec::with_capacity(rows * H);
    for r in 0..rows {
        out.extend_from_slice(&all[r * cols + k * H..r * cols + (k + 1) * H]);
    }
    (out, rows)
}

fn set_linear(linear: &mut burn::nn::Linear, m: &Memory, input: bool, k: usize, device: &Device) {
    let (w, b) = if input {
        (&m.cell.input_weight, &m.cell.input_bias)
    } else {
        (&m.cell.hidden_weight, &m.cell.hidden_bias)
    };
    let (w, rows) = gate(w, k);
    linear.weight = Param::from_data(TensorData::new(w, [rows, H]), device);
    linear.bias = Some(Param::from_data(TensorData::new(gate(b, k).0, [H]), device));
}

/// pgrl's outputs `[N, T, H]` (reordered from step-major) from a zero state.
fn ours(m: &Memory, x: Tensor<3>, resets: Option<&Resets>, device: &Device) -> Vec<f32> {
    let zeros = state_tensor(vec![0.0; N * m.state_size()], 1, N, device);
    let h = to_host(m.unroll(x, zeros, resets, N).hidden);
    let mut out = vec![0.0; N * T * H];
    for t in 0..T {
        for i in 0..N {
            let from = (t * N + i) * H;
            out[(i * T + t) * H..(i * T + t + 1) * H].copy_from_slice(&h[from..from + H]);
        }
    }
    out
}

fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len());
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol, "{what}: element {k}: {x} vs {y}");
    }
}

#[test]
fn the_lstm_cell_computes_what_burns_lstm_computes() {
    let device = DeviceKind::Ndarray.device();
    let m = memory(CellKind::Lstm, &device);
    let mut lstm = LstmConfig::new(D, H, true).init(&device);
    // pgrl's gates side by side: input, forget, cell, output.
    for (k, g) in [
        (0, &mut lstm.input_gate),
        (1, lstm.forget_gate.as_mut().unwrap()),
        (2, &mut lstm.cell_gate),
        (3, &mut lstm.output_gate),
    ] {
        set_linear(&mut g.input_transform, &m, true, k, &device);
        set_linear(&mut g.hidden_transform, &m, false, k, &device);
    }
    let (batch_first, step_major) = inputs(&device);
    let (burn_out, _) = lstm.forward(batch_first, None);
    close(
        &ours(&m, step_major, None, &device),
        &to_host(burn_out),
        1e-6,
        "lstm",
    );
}

#[test]
fn the_gru_cell_computes_what_burns_gru_computes() {
    let device = DeviceKind::Ndarray.device();
    let m = memory(CellKind::Gru, &device);
    let mut gru = GruConfig::new(D, H, true).init(&device);
    // pgrl's gates side by side: reset, update, new (PyTorch's order).
    for (k, g) in [
        (0, &mut gru.reset_gate),
        (1, &mut gru.update_gate),
        (2, &mut gru.new_gate),
    ] {
        set_linear(&mut g.input_transform, &m, true, k, &device);
        set_linear(&mut g.hidden_transform, &m, false, k, &device);
    }
    let (batch_first, step_major) = inputs(&device);
    let burn_out = gru.forward(batch_first, None);
    close(
        &ours(&m, step_major, None, &device),
        &to_host(burn_out),
        1e-6,
        "gru",
    );
}

/// An env whose episode starts at step 3 of a sequence continues exactly as the sequence
/// of its steps from 3 on, started from zeros; the other envs are untouched.
#[test]
fn an_episode_start_inside_a_sequence_zeroes_that_env_only() {
    let device = DeviceKind::Ndarray.device();
    for kind in [CellKind::Lstm, CellKind::Gru] {
        let m = memory(kind, &device);
        let (_, x) = inputs(&device);
        let mut starts = vec![false; T * N];
        starts[3 * N + 1] = true;
        let resets = Resets::new(&[Some(starts)], &device).unwrap();
        let masked = ours(&m, x.clone(), Some(&resets), &device);
        let plain = ours(&m, x.clone(), None, &device);
        // The suffix from zeros: steps 3.. of every env.
        let zeros = state_tensor(vec![0.0; N * m.state_size()], 1, N, &device);
        let suffix = to_host(m.unroll(x.narrow(1, 3 * N, 3 * N), zeros, None, N).hidden);
        for t in 0..T {
            for i in 0..N {
                let got = &masked[(i * T + t) * H..][..H];
                let expected = if i == 1 && t >= 3 {
                    &suffix[((t - 3) * N + i) * H..][..H]
                } else {
                    &plain[(i * T + t) * H..][..H]
                };
                close(got, expected, 0.0, &format!("{kind:?} env {i} step {t}"));
            }
        }
    }
}

/// The gradient of Σ w·h over a sequence with an episode start, for every cell parameter,
/// against central finite differences.
#[test]
fn gradients_through_a_masked_sequence_match_finite_differences() {
    let device = DeviceKind::Ndarray.autodiff();
    for kind in [CellKind::Lstm, CellKind::Gru] {
        let m = memory(kind, &device);
        let (_, x) = inputs(&device);
        let mut starts = vec![false; T * N];
        starts[2 * N] = true;
        starts[4 * N + 3] = true;
        let resets = Resets::new(&[Some(starts)], &device).unwrap();
        let mut rng = stream(5, 5);
        let w: Vec<f32> = (0..T * N * H)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let weights = tensor3(w, 1, T * N, H, &device);
        let loss = |m: &Memory| {
            let zeros = state_tensor(vec![0.0; N * m.state_size()], 1, N, &device);
            (m.unroll(x.clone(), zeros, Some(&resets), N).hidden * weights.clone()).sum()
        };
        let mut grads = loss(&m).backward();
        let grads = GradientsParams::from_module(&mut grads, &m);
        let params = [
            &m.cell.input_weight,
            &m.cell.hidden_weight,
            &m.cell.input_bias,
            &m.cell.hidden_bias,
        ];
        for (p_index, p) in params.iter().enumerate() {
            let grad = to_host(grads.get::<3>(p.id).unwrap());
            let values = to_host(p.val());
            let dims = p.val().dims();
            for k in (0..values.len()).step_by(7) {
                let eps = 1e-2;
                let at = |delta: f32| {
                    let mut v = values.clone();
                    v[k] += delta;
                    let mut moved = m.clone();
                    let param = Param::from_data(TensorData::new(v, dims), &device);
                    match p_index {
                        0 => moved.cell.input_weight = param,
                        1 => moved.cell.hidden_weight = param,
                        2 => moved.cell.input_bias = param,
                        _ => moved.cell.hidden_bias = param,
                    }
                    f64::from(to_host(loss(&moved))[0])
                };
                let numeric = (at(eps) - at(-eps)) / (2.0 * f64::from(eps));
                let analytic = f64::from(grad[k]);
                assert!(
                    (numeric - analytic).abs() <= 2e-3 + 1e-2 * analytic.abs(),
                    "{kind:?} parameter {p_index} element {k}: finite differences {numeric}, Burn {analytic}"
                );
            }
        }
    }
}

/// `runs` memories with a layer of 4 before the cell (run k drawn from stream (k, `key`)),
/// and the same stacked as one cohort.
fn cohort(kind: CellKind, runs: u64, key: u64, device: &Device) -> (Vec<Memory>, Memory) {
    let config = RecurrentConfig {
        kind,
        hidden: H,
        before: vec![4],
    };
    let alone: Vec<Memory> = (0..runs)
        .map(|k| config.init(D, Activation::Tanh, device, &mut stream(k, key)))
        .collect();
    let stacked = Memory::stack(&alone.iter().collect::<Vec<_>>(), device);
    (alone, stacked)
}

/// Three runs' memories stacked compute, run by run, what each computes alone: the same
/// bits, forward and backward, on both devices.
#[test]
fn stacked_memories_compute_each_runs_bits() {
    for device_kind in [DeviceKind::Flex, DeviceKind::Ndarray] {
        let device = device_kind.autodiff();
        for kind in [CellKind::Lstm, CellKind::Gru] {
            let (alone, stacked) = cohort(kind, 3, 3, &device);
            let mut rng = stream(2, 2);
            let x: Vec<f32> = (0..3 * T * N * D)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let mut starts = vec![vec![false; T * N]; 3];
            starts[1][2 * N + 1] = true;
            let flags: Vec<Option<Vec<bool>>> = starts.iter().cloned().map(Some).collect();
            let s = alone[0].state_size();
            let run = |m: &Memory, x: Vec<f32>, flags: &[Option<Vec<bool>>], r: usize| {
                let resets = Resets::new(flags, &device);
                let zeros = state_tensor(vec![0.5; r * N * s], r, N, &device);
                let out = m.unroll(tensor3(x, r, T * N, D, &device), zeros, resets.as_ref(), N);
                let loss = (out.hidden.clone() * out.hidden.clone()).sum();
                let mut grads = loss.backward();
                let g = GradientsParams::from_module(&mut grads, m);
                (
                    to_host(out.hidden),
                    to_host(g.get::<3>(m.cell.hidden_weight.id).unwrap()),
                )
            };
            let (all_h, all_g) = run(&stacked, x.clone(), &flags, 3);
            for k in 0..3 {
                let mine = x[k * T * N * D..(k + 1) * T * N * D].to_vec();
                let (h, g) = run(&alone[k], mine, &flags[k..k + 1], 1);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&all_h[k * h.len()..(k + 1) * h.len()]),
                    bits(&h),
                    "{device_kind:?} {kind:?} run {k} forward"
                );
                assert_eq!(
                    bits(&all_g[k * g.len()..(k + 1) * g.len()]),
                    bits(&g),
                    "{device_kind:?} {kind:?} run {k} gradient"
                );
            }
        }
    }
}

/// The fused recurrence (`Memory::unroll`) against the cell stepped with Burn's own
/// operations (`Memory::unroll_composed`), whose gradients are Burn's graph: the states, and
/// the gradients of every parameter and of the initial state, for both cells on both
/// devices, over a cohort of two runs with episode starts and saturating inputs (|x| up to
/// 60, where σ and tanh are flat: no NaN).
#[test]
fn the_fused_recurrence_matches_burns_graph_of_the_cell() {
    for device_kind in [DeviceKind::Flex, DeviceKind::Ndarray] {
        let device = device_kind.autodiff();
        for kind in [CellKind::Lstm, CellKind::Gru] {
            let (_, m) = cohort(kind, 2, 9, &device);
            let s = m.state_size();
            let mut rng = stream(3, 3);
            let mut x: Vec<f32> = (0..2 * T * N * D)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            x[5] = 60.0;
            x[17] = -60.0;
            let start: Vec<f32> = (0..2 * N * s)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let weights: Vec<f32> = (0..2 * T * N * s)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let mut starts = vec![vec![false; T * N]; 2];
            starts[0][2 * N + 1] = true;
            starts[1][4 * N] = true;
            starts[1][4 * N + 3] = true;
            let flags: Vec<Option<Vec<bool>>> = starts.into_iter().map(Some).collect();
            let resets = Resets::new(&flags, &device).unwrap();
            let run = |fused: bool| {
                let x = tensor3(x.clone(), 2, T * N, D, &device);
                let state = state_tensor(start.clone(), 2, N, &device).require_grad();
                let out = if fused {
                    m.unroll(x, state.clone(), Some(&resets), N)
                } else {
                    m.unroll_composed(x, state.clone(), Some(&resets), N)
                };
                let states = match out.cells {
                    Some(c) => Tensor::cat(vec![out.hidden, c], 2),
                    None => out.hidden,
                };
                let w = tensor3(weights.clone(), 2, T * N, s, &device);
                let loss = (states.clone() * w).sum() + (out.last.clone() * out.last).sum();
                let mut grads = loss.backward();
                let d_state = to_host(state.grad(&grads).unwrap());
                let g = GradientsParams::from_module(&mut grads, &m);
                let mut all = vec![to_host(states), d_state];
                for p in [
                    &m.before[0].weight,
                    &m.before[0].bias,
                    &m.cell.input_weight,
                    &m.cell.hidden_weight,
                    &m.cell.input_bias,
                    &m.cell.hidden_bias,
                ] {
                    all.push(to_host(g.get::<3>(p.id).unwrap()));
                }
                all
            };
            let (fused, composed) = (run(true), run(false));
            let names = [
                "states",
                "d state",
                "d before.w",
                "d before.b",
                "d W_x",
                "d W_h",
                "d b_x",
                "d b_h",
            ];
            for ((a, b), what) in fused.iter().zip(&composed).zip(names) {
                assert_eq!(a.len(), b.len());
                for (k, (x, y)) in a.iter().zip(b).enumerate() {
                    assert!(x.is_finite(), "{device_kind:?} {kind:?} {what} {k}: {x}");
                    assert!(
                        (x - y).abs() <= 1e-5 + 1e-4 * y.abs(),
                        "{device_kind:?} {kind:?} {what} element {k}: fused {x}, Burn's graph {y}"
                    );
                }
            }
        }
    }
}
