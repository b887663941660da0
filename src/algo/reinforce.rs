//! REINFORCE with baseline (Sutton & Barto 2nd ed., §13.4).
//!
//! The book's pseudocode updates w and θ once per step t of the finished episode. pgrl takes
//! the whole episode as one batch and makes one optimiser step per network on the **sum** of
//! the per-step losses: this is the standard reading (as in most implementations), equal to
//! the T per-step SGD updates except that all T gradients are evaluated at the parameters
//! the episode was generated with — which is also what makes the per-step updates an
//! unbiased Monte Carlo estimate of the policy gradient of *that* policy.
//!
//! If the time limit truncated the episode, the return is bootstrapped from v̂(S_T) (the
//! state is not terminal); after a termination it is not.

use super::{Agent, EpisodeResult, policy_logits, sample_action, tensor1, tensor2, to_host};
use crate::env::Env;
use crate::rng::RunRngs;
use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::activation::log_softmax;

pub fn train_episode(
    agent: &mut Agent,
    env: &mut dyn Env,
    rngs: &mut RunRngs,
) -> Result<EpisodeResult> {
    let (obs_dim, num_actions) = (agent.obs_dim, agent.num_actions);
    let s = agent.settings;

    // 1. Generate an episode S0, A0, R1, …, S_{T-1}, A_{T-1}, R_T following π(·|·, θ),
    //    with the inference copy of the policy (no autodiff graph).
    let policy = agent.inference_policy();
    let plain = policy_device(agent);
    let mut observations: Vec<f32> = Vec::new();
    let mut actions: Vec<usize> = Vec::new();
    let mut rewards: Vec<f64> = Vec::new();
    let mut obs = env.reset(&mut rngs.env);
    let truncated_at = loop {
        let a = sample_action(&policy_logits(&policy, &obs, &plain), &mut rngs.actions)?;
        let step = env.step(a)?;
        observations.extend_from_slice(&obs);
        actions.push(a);
        rewards.push(step.reward);
        obs = step.observation;
        if step.terminated {
            break None;
        }
        if step.truncated {
            break Some(obs);
        }
    };
    let t_len = actions.len();
    let episode = EpisodeResult {
        ret: rewards.iter().sum(),
        length: t_len,
    };

    // 2. Returns G_t = R_{t+1} + γ G_{t+1}, computed backwards (G_T = v̂(S_T) on truncation).
    let mut g = match &truncated_at {
        Some(last) => to_host(
            agent
                .value
                .valid()
                .values(tensor2(last.clone(), 1, obs_dim, &plain)),
        )[0] as f64,
        None => 0.0,
    };
    let mut returns = vec![0.0f32; t_len];
    for t in (0..t_len).rev() {
        g = rewards[t] + s.gamma * g;
        returns[t] = g as f32;
    }

    // 3. δ_t = G_t − v̂(S_t). Critic: minimise Σ ½δ_t². Actor: ascend Σ γ^t? δ_t ∇ln π(A_t|S_t)
    //    with δ_t held constant; the textbook γ^t factor is a config switch.
    let device = &agent.device;
    let states = tensor2(observations, t_len, obs_dim, device);
    let delta = tensor1(returns, device) - agent.value.values(states.clone());
    let critic_loss = delta.clone().square().sum().mul_scalar(0.5);

    let mut weighted_onehot = vec![0.0f32; t_len * num_actions];
    let mut discount = 1.0f64;
    for (t, &a) in actions.iter().enumerate() {
        weighted_onehot[t * num_actions + a] = if s.textbook.reinforce_gamma_t {
            discount as f32
        } else {
            1.0
        };
        discount *= s.gamma;
    }
    let log_probs = log_softmax(agent.policy.logits(states), 1);
    let log_prob_taken = (log_probs.clone() * tensor2(weighted_onehot, t_len, num_actions, device))
        .sum_dim(1)
        .reshape([t_len]);
    let mut actor_loss = (delta.detach() * log_prob_taken).sum().neg();
    if s.entropy_coef > 0.0 {
        let entropy = (log_probs.clone().exp() * log_probs).sum().neg();
        actor_loss = actor_loss - entropy.mul_scalar(s.entropy_coef);
    }
    let loss = critic_loss + actor_loss;
    let loss_value = to_host(loss.clone())[0];
    if !loss_value.is_finite() {
        bail!("the loss became {loss_value} (learning rate too high?)");
    }

    // 4. One backward for both losses (they share no parameters), one step per optimiser.
    let mut grads = loss.backward();
    let actor_grads = GradientsParams::from_module(&mut grads, &agent.policy);
    let critic_grads = GradientsParams::from_module(&mut grads, &agent.value);
    agent.policy = agent
        .actor_opt
        .step(s.actor_lr, agent.policy.clone(), actor_grads);
    agent.value = agent
        .critic_opt
        .step(s.critic_lr, agent.value.clone(), critic_grads);
    Ok(episode)
}

/// The plain device the inference copies live on.
fn policy_device(agent: &Agent) -> burn::tensor::Device {
    agent.device.clone().without_autodiff()
}
