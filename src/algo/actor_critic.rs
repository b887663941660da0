//! One-step actor-critic (Sutton & Barto 2nd ed., §13.5).
//!
//! At every step: δ = R + γ v̂(S′) − v̂(S), with v̂(S′) = 0 only when the step **terminated**
//! (on truncation by the time limit S′ is not terminal, so the critic bootstraps from it).
//! Critic: one step on ½δ² (a semi-gradient: v̂(S′) is a constant); actor: one step on
//! −δ ln π(A|S) with δ held constant (scaled by I, I ← γI, if the textbook switch is on).
//! Both losses share one backward pass.
//!
//! The lean update: the losses' gradient with respect to the two networks' outputs (the
//! logits of S, and v̂(S), v̂(S′)) is a handful of floats, computed on the host by
//! [`output_gradients`]; Burn then backpropagates it through the networks from the
//! surrogate Σ logits·g_π + Σ values·g_v. That replaces ~20 small autodiff ops per step
//! (log-softmax, slicing, the two losses) and their backward steps by 5, with the same
//! gradients bit for bit (tests/lean_update.rs). With an entropy bonus the losses are
//! built as a graph by [`losses`] instead.

use super::{
    Agent, EpisodeResult, entropy, log_softmax_backward, sample_action, tensor1, tensor2, to_host,
};
use crate::env::Env;
use crate::rng::RunRngs;
use anyhow::Result;
use burn::tensor::Tensor;
use burn::tensor::activation::log_softmax;

pub fn train_episode(
    agent: &mut Agent,
    env: &mut dyn Env,
    rngs: &mut RunRngs,
) -> Result<EpisodeResult> {
    let s = agent.settings;
    let (obs_dim, device) = (agent.obs_dim, agent.device.clone());
    let mut obs = env.reset(&mut rngs.env);
    let mut episode = EpisodeResult {
        ret: 0.0,
        length: 0,
    };
    let mut i_factor = 1.0f64;
    loop {
        // A ~ π(·|S, θ): the forward pass that samples is the one the actor loss uses.
        let logits = agent
            .policy
            .logits(tensor2(obs.clone(), 1, obs_dim, &device));
        let host_logits = to_host(logits.clone());
        let a = sample_action(&host_logits, &mut rngs.actions)?;
        let step = env.step(a)?;
        episode.ret += step.reward;
        episode.length += 1;

        // v̂(S) and v̂(S′) in one forward pass over the two stacked states.
        let mut pair = obs;
        pair.extend_from_slice(&step.observation);
        let values = agent.value.values(tensor2(pair, 2, obs_dim, &device));
        let bootstrap = if step.terminated { 0.0 } else { s.gamma };
        let actor_weight = if s.textbook.actor_critic_discount_i {
            i_factor
        } else {
            1.0
        };
        let loss = if s.entropy_coef > 0.0 {
            let (critic_loss, actor_loss) = losses(
                logits,
                values,
                a,
                step.reward,
                bootstrap,
                actor_weight,
                s.entropy_coef,
            );
            critic_loss + actor_loss
        } else {
            let host_values = to_host(values.clone());
            let (g_logits, g_values) = output_gradients(
                &host_logits,
                [host_values[0], host_values[1]],
                a,
                step.reward,
                bootstrap,
                actor_weight,
            );
            let g_logits = tensor2(g_logits, 1, agent.num_actions, &device);
            (logits * g_logits).sum() + (values * tensor1(g_values.to_vec(), &device)).sum()
        };
        agent.step_networks(loss);

        i_factor *= s.gamma;
        if step.terminated || step.truncated {
            return Ok(episode);
        }
        obs = step.observation;
    }
}

/// The critic loss ½δ² and the actor loss −I·δ·ln π(A|S) − β·H(π(·|S)) of one transition,
/// with δ = R + γ′ v̂(S′) − v̂(S): `values` holds `[v̂(S), v̂(S′)]`, `bootstrap` is γ′ (γ, or 0
/// after a termination); v̂(S′) is a constant and δ is a constant in the actor loss.
pub fn losses(
    logits: Tensor<2>,
    values: Tensor<1>,
    action: usize,
    reward: f64,
    bootstrap: f64,
    actor_weight: f64,
    entropy_coef: f64,
) -> (Tensor<1>, Tensor<1>) {
    let v_s = values.clone().narrow(0, 0, 1);
    let target = values
        .narrow(0, 1, 1)
        .detach()
        .mul_scalar(bootstrap)
        .add_scalar(reward);
    let delta = target - v_s;
    let critic_loss = delta.clone().square().sum().mul_scalar(0.5);

    let log_probs = log_softmax(logits, 1);
    let log_prob_taken = log_probs
        .clone()
        .slice([0..1, action..action + 1])
        .reshape([1]);
    let mut actor_loss = (delta.detach() * log_prob_taken)
        .sum()
        .mul_scalar(-actor_weight);
    if entropy_coef > 0.0 {
        actor_loss = actor_loss - entropy(log_probs).mul_scalar(entropy_coef);
    }
    (critic_loss, actor_loss)
}

/// The gradient of [`losses`] (without entropy bonus) with respect to the logits of S
/// `[1, actions]` and to `[v̂(S), v̂(S′)]`, computed on the host with the f32 operations
/// Burn's autodiff performs for it, in the same order, so that the result is the same bit
/// for bit:
/// - critic: ∂(½δ²)/∂v̂(S) = −δ, with δ = (v̂(S′)·γ′ + R) − v̂(S); v̂(S′) is a constant (0);
/// - actor: ln π(A|S) has upstream gradient q = −I·δ, which [`log_softmax_backward`] takes
///   back to the logits.
pub fn output_gradients(
    logits: &[f32],
    values: [f32; 2],
    action: usize,
    reward: f64,
    bootstrap: f64,
    actor_weight: f64,
) -> (Vec<f32>, [f32; 2]) {
    let [v_s, v_next] = values;
    let delta = (v_next * bootstrap as f32 + reward as f32) - v_s;
    let mut upstream = vec![0.0f32; logits.len()];
    upstream[action] = (-actor_weight) as f32 * delta;
    let mut g_logits = Vec::with_capacity(logits.len());
    log_softmax_backward(logits, &upstream, &mut g_logits);
    (g_logits, [-delta, 0.0])
}
