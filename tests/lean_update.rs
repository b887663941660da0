//! The lean updates (loss gradients w.r.t. the network outputs computed on the host, then
//! backpropagated by Burn from a surrogate) give the same parameter gradients **bit for
//! bit** as backpropagating the loss graphs of `losses` (which tests/gradients.rs checks
//! against finite differences): on both devices, for 2, 3 and 4 actions (every pgrl env),
//! with textbook weights ≠ 1, with and without an entropy bonus, for REINFORCE and
//! one-step actor-critic.

use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use pgrl::algo::reinforce::{self, Trajectory};
use pgrl::algo::{actor_critic, tensor1, tensor2, to_host};
use pgrl::device::DeviceKind;
use pgrl::nets::{PolicyNet, PolicyNetConfig, ValueNet, ValueNetConfig};
use pgrl::rng::stream;
use rand::RngExt;

const OBS: usize = 5;

fn nets(actions: usize, device: &Device) -> (PolicyNet, ValueNet) {
    let mut rng = stream(7, 2);
    let p = PolicyNetConfig::new(OBS, actions, vec![9]).init(device, &mut rng);
    let v = ValueNetConfig::new(OBS, vec![8]).init(device, &mut rng);
    (p, v)
}

/// Every parameter gradient of both networks, as raw bits (so -0.0 ≠ 0.0 would show).
fn grad_bits(loss: Tensor<1>, p: &PolicyNet, v: &ValueNet) -> Vec<Vec<u32>> {
    let mut grads = loss.backward();
    let mut out = Vec::new();
    for mlp in [&p.mlp, &v.mlp] {
        let g = GradientsParams::from_module(&mut grads, mlp);
        for l in &mlp.layers {
            out.push(to_host(g.get::<2>(l.weight.id).unwrap()));
            out.push(to_host(g.get::<1>(l.bias.as_ref().unwrap().id).unwrap()));
        }
    }
    out.into_iter()
        .map(|v| v.into_iter().map(f32::to_bits).collect())
        .collect()
}

fn random_states(rows: usize, seed: u64) -> Vec<f32> {
    let mut rng = stream(seed, 5);
    (0..rows * OBS)
        .map(|_| rng.random_range(-2.0f32..2.0))
        .collect()
}

fn logits_of(p: &PolicyNet, states: &[f32], dev: &Device) -> Tensor<2> {
    p.logits(tensor2(states.to_vec(), states.len() / OBS, OBS, dev))
}

#[test]
fn actor_critic_lean_gradients_equal_the_loss_graph() {
    for kind in [DeviceKind::Ndarray, DeviceKind::Flex] {
        let dev = kind.autodiff();
        for actions in [2, 3, 4] {
            let (p, v) = nets(actions, &dev);
            for (case, (bootstrap, weight, beta)) in [
                (0.99, 1.0, 0.0),
                (0.0, 1.0, 0.0),
                (0.925, 0.6, 0.0),
                (0.99, 1.0, 0.01),
                (0.0, 0.6, 0.3),
                (0.925, 1.0, 0.003),
            ]
            .into_iter()
            .enumerate()
            {
                let s = random_states(2, case as u64 + 10 * actions as u64);
                let action = case % actions;
                let reward = -0.37 + case as f64;

                let (critic, actor) = actor_critic::losses(
                    logits_of(&p, &s[..OBS], &dev),
                    v.values(tensor2(s.clone(), 2, OBS, &dev)),
                    action,
                    reward,
                    bootstrap,
                    weight,
                    beta,
                );
                let (graph_critic, graph_actor) =
                    (to_host(critic.clone())[0], to_host(actor.clone())[0]);
                let reference = grad_bits(critic + actor, &p, &v);

                let logits = logits_of(&p, &s[..OBS], &dev);
                let values = v.values(tensor2(s.clone(), 2, OBS, &dev));
                let host_values = to_host(values.clone());
                let (g_logits, g_values, sums) = actor_critic::output_gradients(
                    &to_host(logits.clone()),
                    action,
                    &actor_critic::Transition {
                        values: [host_values[0], host_values[1]],
                        reward,
                        bootstrap,
                        actor_weight: weight,
                        entropy_coef: beta,
                    },
                );
                let surrogate = (logits * tensor2(g_logits, 1, actions, &dev)).sum()
                    + (values * tensor1(g_values.to_vec(), &dev)).sum();
                assert_eq!(
                    grad_bits(surrogate, &p, &v),
                    reference,
                    "{kind:?}, {actions} actions, case {case} (entropy {beta})"
                );
                // The diagnostics are the graph's losses (in f64 from f32 parts).
                let close =
                    |a: f64, b: f32| (a - b as f64).abs() <= 1e-5 * (b.abs() as f64).max(1.0);
                assert!(
                    close(sums.critic_loss, graph_critic),
                    "{} vs {graph_critic}",
                    sums.critic_loss
                );
                assert!(
                    close(sums.actor_loss, graph_actor),
                    "{} vs {graph_actor}",
                    sums.actor_loss
                );
            }
        }
    }
}

#[test]
fn reinforce_lean_gradients_equal_the_loss_graph() {
    for kind in [DeviceKind::Ndarray, DeviceKind::Flex] {
        let dev = kind.autodiff();
        for (actions, beta) in [
            (2, 0.0),
            (3, 0.0),
            (4, 0.0),
            (2, 0.01),
            (3, 0.3),
            (4, 0.003),
        ] {
            let (p, v) = nets(actions, &dev);
            let t_len = 13;
            let mut rng = stream(actions as u64, 6);
            let batch = Trajectory {
                states: random_states(t_len, actions as u64),
                actions: (0..t_len).map(|t| (t * 7 + 1) % actions).collect(),
                raw: Vec::new(),
                masks: Vec::new(),
                returns: (0..t_len).map(|_| rng.random_range(-5.0f32..5.0)).collect(),
                actor_weights: (0..t_len).map(|t| 0.9f32.powi(t as i32)).collect(),
            };
            let (critic, actor) = reinforce::losses(&p, &v, &batch, beta, &dev);
            let loss_graph = critic + actor;
            let graph_value = to_host(loss_graph.clone())[0];
            let reference = grad_bits(loss_graph, &p, &v);

            let logits = logits_of(&p, &batch.states, &dev);
            let values = v.values(tensor2(batch.states.clone(), t_len, OBS, &dev));
            let g = reinforce::output_gradients(
                &to_host(logits.clone()),
                &to_host(values.clone()),
                &batch,
                beta,
            );
            let loss_value = g.loss;
            let surrogate = (logits * tensor2(g.logits, t_len, actions, &dev)).sum()
                + (values * tensor1(g.values, &dev)).sum();
            assert_eq!(
                grad_bits(surrogate, &p, &v),
                reference,
                "{kind:?}, {actions} actions, entropy {beta}"
            );
            // The host loss (used only to detect divergence) is the graph's to rounding.
            assert!(
                (loss_value - graph_value).abs() <= 1e-5 * graph_value.abs().max(1.0),
                "{loss_value} vs {graph_value}"
            );
        }
    }
}
