//! REINFORCE with baseline (Sutton & Barto 2nd ed., §13.4).
//!
//! The book's pseudocode updates w and θ once per step t of the finished episode. pgrl takes
//! the whole episode as one batch and makes one optimiser step per network on the **sum** of
//! the per-step losses: this is the standard reading (as in most implementations), equal to
//! the T per-step SGD updates except that all T gradients are evaluated at the parameters
//! the episode was generated with — which is also what keeps each term an unbiased sample
//! of the policy gradient of the policy that generated the episode.
//!
//! If the time limit truncated the episode, the return is bootstrapped from v̂(S_T) (that
//! state is not terminal); after a termination it is not.

use super::{
    Agent, EpisodeResult, entropy, policy_logits, sample_action, tensor1, tensor2, to_host,
};
use crate::env::Env;
use crate::nets::{PolicyNet, ValueNet};
use crate::rng::RunRngs;
use anyhow::{Result, bail};
use burn::module::Module;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor};

/// One finished episode, as the update needs it.
pub struct EpisodeBatch {
    /// S_0 … S_{T-1}, row-major `[T, obs_dim]`.
    pub states: Vec<f32>,
    pub actions: Vec<usize>,
    /// G_0 … G_{T-1}.
    pub returns: Vec<f32>,
    /// Weight of each actor term: γ^t (textbook) or 1.
    pub actor_weights: Vec<f32>,
}

pub fn train_episode(
    agent: &mut Agent,
    env: &mut dyn Env,
    rngs: &mut RunRngs,
) -> Result<EpisodeResult> {
    let s = agent.settings;

    // 1. Generate an episode S0, A0, R1, …, S_{T-1}, A_{T-1}, R_T following π(·|·, θ),
    //    with the inference copy of the policy (no autodiff graph).
    let policy = agent.inference_policy();
    let plain = agent.device.clone().without_autodiff();
    let (mut states, mut actions, mut rewards) = (Vec::new(), Vec::new(), Vec::new());
    let mut obs = env.reset(&mut rngs.env);
    let truncated_at = loop {
        let a = sample_action(&policy_logits(&policy, &obs, &plain), &mut rngs.actions)?;
        let step = env.step(a)?;
        states.extend_from_slice(&obs);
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
    let episode = EpisodeResult {
        ret: rewards.iter().sum(),
        length: actions.len(),
    };

    // 2. G_t = R_{t+1} + γ G_{t+1}, backwards from G_T = 0 (terminated) or v̂(S_T) (truncated).
    let mut g = match truncated_at {
        Some(last) => to_host(
            agent
                .value
                .valid()
                .values(tensor2(last, 1, agent.obs_dim, &plain)),
        )[0] as f64,
        None => 0.0,
    };
    let mut returns = vec![0.0f32; actions.len()];
    for t in (0..actions.len()).rev() {
        g = rewards[t] + s.gamma * g;
        returns[t] = g as f32;
    }
    let actor_weights = (0..actions.len())
        .map(|t| {
            if s.textbook.reinforce_gamma_t {
                s.gamma.powi(t as i32) as f32
            } else {
                1.0
            }
        })
        .collect();
    let batch = EpisodeBatch {
        states,
        actions,
        returns,
        actor_weights,
    };

    // 3. Both losses, one backward (they share no parameters), one step per optimiser.
    let (critic_loss, actor_loss) = losses(
        &agent.policy,
        &agent.value,
        &batch,
        s.entropy_coef,
        &agent.device,
    );
    let loss = critic_loss + actor_loss;
    let loss_value = to_host(loss.clone())[0];
    if !loss_value.is_finite() {
        bail!("the loss became {loss_value} (learning rate too high?)");
    }
    agent.step_networks(loss);
    Ok(episode)
}

/// The critic loss Σ_t ½δ_t² and the actor loss −Σ_t w_t δ_t ln π(A_t|S_t) − β Σ_t H(π(·|S_t)),
/// with δ_t = G_t − v̂(S_t) held constant in the actor loss.
pub fn losses(
    policy: &PolicyNet,
    value: &ValueNet,
    batch: &EpisodeBatch,
    entropy_coef: f64,
    device: &Device,
) -> (Tensor<1>, Tensor<1>) {
    let t_len = batch.actions.len();
    let obs_dim = batch.states.len() / t_len;
    let states = tensor2(batch.states.clone(), t_len, obs_dim, device);
    let delta = tensor1(batch.returns.clone(), device) - value.values(states.clone());
    let critic_loss = delta.clone().square().sum().mul_scalar(0.5);

    let log_probs = log_softmax(policy.logits(states), 1);
    let num_actions = log_probs.dims()[1];
    let mut weighted_onehot = vec![0.0f32; t_len * num_actions];
    for (t, &a) in batch.actions.iter().enumerate() {
        weighted_onehot[t * num_actions + a] = batch.actor_weights[t];
    }
    let log_prob_taken = (log_probs.clone() * tensor2(weighted_onehot, t_len, num_actions, device))
        .sum_dim(1)
        .reshape([t_len]);
    let mut actor_loss = (delta.detach() * log_prob_taken).sum().neg();
    if entropy_coef > 0.0 {
        actor_loss = actor_loss - entropy(log_probs).mul_scalar(entropy_coef);
    }
    (critic_loss, actor_loss)
}
