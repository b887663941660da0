//! One-step actor-critic (Sutton & Barto 2nd ed., §13.5).
//!
//! At every step: δ = R + γ v̂(S′) − v̂(S), with v̂(S′) = 0 only when the step **terminated**
//! (on truncation by the time limit S′ is not terminal, so the critic bootstraps from it).
//! Critic: one step on ½δ² (a semi-gradient: v̂(S′) is a constant); actor: one step on
//! −δ ln π(A|S) with δ held constant (scaled by I, I ← γI, if the textbook switch is on).
//! Both losses share one backward pass.

use super::{Agent, EpisodeResult, entropy, sample_action, tensor2, to_host};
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
        let a = sample_action(&to_host(logits.clone()), &mut rngs.actions)?;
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
        let (critic_loss, actor_loss) = losses(
            logits,
            values,
            a,
            step.reward,
            bootstrap,
            actor_weight,
            s.entropy_coef,
        );

        agent.step_networks(critic_loss + actor_loss);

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
