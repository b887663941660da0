//! The arithmetic an update needs: the floating-point operations of its matrix products,
//! counted from the config, so that `pgrl bench` can say how close an update runs to the
//! CPU's peak. Elementwise work (activations, the losses, Adam) is not counted: it is the
//! overhead the rate exposes, not work the algorithm needs in the same measure.

use crate::config::{CellKind, Config, NetworkConfig};

/// Multiply-adds of one row through a network's matrix products, and those of its first
/// product alone (whose input gradient backpropagation skips: the observations are not
/// parameters).
fn row_macs(net: &NetworkConfig, obs_dim: usize, outputs: usize) -> (f64, f64) {
    let mut widths = vec![obs_dim];
    let mut total = 0.0;
    let mut first_macs = None;
    if let Some(cell) = &net.recurrent {
        widths.extend(&cell.before);
        let gates = match cell.kind {
            CellKind::Lstm => 4.0,
            CellKind::Gru => 3.0,
        };
        let before = matrix_macs(&widths);
        let d_in = *widths.last().expect("the cell's input width") as f64;
        let h = cell.hidden as f64;
        // Input and hidden products of every gate.
        total += before + gates * (d_in + h) * h;
        first_macs = Some(match cell.before.first() {
            Some(&w) => obs_dim as f64 * w as f64,
            None => obs_dim as f64 * gates * h,
        });
        widths = vec![cell.hidden];
    }
    widths.extend(&net.hidden);
    widths.push(outputs);
    total += matrix_macs(&widths);
    let first_macs = first_macs.unwrap_or(widths[0] as f64 * widths[1] as f64);
    (total, first_macs)
}

/// Σ d_in·d_out over consecutive widths.
fn matrix_macs(widths: &[usize]) -> f64 {
    widths.windows(2).map(|w| w[0] as f64 * w[1] as f64).sum()
}

/// FLOPs of one row forward (2 per multiply-add) and of one row forward and backward
/// (backward: the weight and input gradients, 4 per multiply-add, less the first product's
/// input gradient).
fn row_flops(net: &NetworkConfig, obs_dim: usize, outputs: usize) -> (f64, f64) {
    let (macs, first) = row_macs(net, obs_dim, outputs);
    (2.0 * macs, 6.0 * macs - 2.0 * first)
}

/// The matrix-product FLOPs of one a2c or ppo update of one run (`None` for the other
/// algorithms, whose updates are a row or an episode at a time): the value forward over the
/// rollout's states and the bootstrap states (GAE), then `epochs` passes of the rollout's
/// rows forward and backward through both networks.
pub fn update_flops(config: &Config, obs_dim: usize, policy_outputs: usize) -> Option<f64> {
    let settings = config.rollout()?;
    let rows = (settings.n_envs * settings.n_steps) as f64;
    let (_, policy_both) = row_flops(&config.policy, obs_dim, policy_outputs);
    let (value_fwd, value_both) = row_flops(&config.value, obs_dim, 1);
    let estimate = value_fwd * (rows + settings.n_envs as f64);
    Some(estimate + settings.epochs as f64 * rows * (policy_both + value_both))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn net(json: &str) -> NetworkConfig {
        serde_json::from_str(json).expect("a network config")
    }

    #[test]
    fn an_mlp_counts_each_product_once_forward_and_twice_backward() {
        // 4 → 64 → 64 → 2: 256 + 4096 + 128 = 4480 multiply-adds.
        let (fwd, both) = row_flops(&net(r#"{"hidden": [64, 64]}"#), 4, 2);
        assert_eq!(fwd, 2.0 * 4480.0);
        assert_eq!(both, 6.0 * 4480.0 - 2.0 * 256.0);
    }

    #[test]
    fn a_cell_counts_its_gates_input_and_hidden_products() {
        // LSTM 2 → 8 (4 gates × (2 + 8) × 8 = 320), then 8 → 16 → 1 (128 + 16).
        let cell = net(r#"{"hidden": [16], "recurrent": {"kind": "lstm", "hidden": 8}}"#);
        let (fwd, both) = row_flops(&cell, 2, 1);
        assert_eq!(fwd, 2.0 * (320.0 + 144.0));
        assert_eq!(both, 6.0 * 464.0 - 2.0 * 2.0 * 32.0);
    }

    #[test]
    fn only_rollout_algorithms_have_an_update_count() {
        let load = |p: &str| Config::load(std::path::Path::new(p)).expect("a shipped config");
        let ppo = load("scripts/bench-configs/cartpole-ppo-16envs.json");
        // 2048 rows: the value forward over 2048 + 16 states, then 4 epochs of both nets.
        let (value_fwd, value_both) = (2.0 * 4416.0, 6.0 * 4416.0 - 2.0 * 256.0);
        let policy_both = 6.0 * 4480.0 - 2.0 * 256.0;
        let want = value_fwd * 2064.0 + 4.0 * 2048.0 * (policy_both + value_both);
        assert_eq!(update_flops(&ppo, 4, 2), Some(want));
        let ac = load("configs/cartpole-actor-critic.json");
        assert_eq!(update_flops(&ac, 4, 2), None);
    }
}
