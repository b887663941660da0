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
    Agent, AgentSettings, EpisodeResult, entropy, log_softmax_backward, policy_logits,
    sample_action, tensor1, tensor2, to_host,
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

/// An episode as it is generated: S_t, A_t and R_{t+1} of every step.
#[derive(Debug, Default, Clone)]
pub struct Rollout {
    pub states: Vec<f32>,
    pub actions: Vec<usize>,
    pub rewards: Vec<f64>,
}

impl Rollout {
    pub fn push(&mut self, state: &[f32], action: usize, reward: f64) {
        self.states.extend_from_slice(state);
        self.actions.push(action);
        self.rewards.push(reward);
    }

    /// The update's batch — G_t = R_{t+1} + γ G_{t+1} backwards from G_T = `bootstrap`
    /// (0 after a termination, v̂(S_T) after a truncation), actor weights γ^t or 1 — and
    /// the episode's result.
    pub fn finish(self, bootstrap: f64, s: &AgentSettings) -> (EpisodeBatch, EpisodeResult) {
        let episode = EpisodeResult {
            ret: self.rewards.iter().sum(),
            length: self.actions.len(),
        };
        let mut g = bootstrap;
        let mut returns = vec![0.0f32; self.actions.len()];
        for t in (0..self.actions.len()).rev() {
            g = self.rewards[t] + s.gamma * g;
            returns[t] = g as f32;
        }
        let actor_weights = (0..self.actions.len())
            .map(|t| {
                if s.textbook.reinforce_gamma_t {
                    s.gamma.powi(t as i32) as f32
                } else {
                    1.0
                }
            })
            .collect();
        let batch = EpisodeBatch {
            states: self.states,
            actions: self.actions,
            returns,
            actor_weights,
        };
        (batch, episode)
    }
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
    let mut rollout = Rollout::default();
    let mut obs = env.reset(&mut rngs.env);
    let truncated_at = loop {
        let a = sample_action(&policy_logits(&policy, &obs, &plain), &mut rngs.actions)?;
        let step = env.step(a)?;
        rollout.push(&obs, a, step.reward);
        obs = step.observation;
        if step.terminated {
            break None;
        }
        if step.truncated {
            break Some(obs);
        }
    };

    // 2. The returns, bootstrapped from v̂(S_T) if the time limit truncated the episode.
    let bootstrap = match truncated_at {
        Some(last) => to_host(
            agent
                .value
                .valid()
                .values(tensor2(last, 1, agent.obs_dim, &plain)),
        )[0] as f64,
        None => 0.0,
    };
    let (batch, episode) = rollout.finish(bootstrap, &s);

    // 3. Both losses, one backward (they share no parameters), one step per optimiser.
    //    Without entropy bonus, the losses' gradient with respect to the networks' outputs
    //    is computed on the host and backpropagated from the surrogate Σ logits·g_π +
    //    Σ values·g_v: the same gradients bit for bit as the graph `losses` builds, with a
    //    fraction of its ops (see actor_critic.rs).
    let loss = if s.entropy_coef > 0.0 {
        let (critic_loss, actor_loss) = losses(
            &agent.policy,
            &agent.value,
            &batch,
            s.entropy_coef,
            &agent.device,
        );
        let loss = critic_loss + actor_loss;
        check_loss(to_host(loss.clone())[0])?;
        loss
    } else {
        let t_len = batch.actions.len();
        let states = tensor2(batch.states.clone(), t_len, agent.obs_dim, &agent.device);
        let logits = agent.policy.logits(states.clone());
        let values = agent.value.values(states);
        let (g_logits, g_values, loss_value) =
            output_gradients(&to_host(logits.clone()), &to_host(values.clone()), &batch);
        check_loss(loss_value)?;
        let g_logits = tensor2(g_logits, t_len, agent.num_actions, &agent.device);
        (logits * g_logits).sum() + (values * tensor1(g_values, &agent.device)).sum()
    };
    agent.step_networks(loss);
    Ok(episode)
}

/// A non-finite loss means the networks diverged: stop the run rather than train on NaN.
pub fn check_loss(loss: f32) -> Result<()> {
    if !loss.is_finite() {
        bail!("the loss became {loss} (learning rate too high?)");
    }
    Ok(())
}

/// The gradient of [`losses`] (without entropy bonus) with respect to the logits `[T,
/// actions]` and the values `[T]` of the episode's states, computed on the host with the
/// f32 operations Burn's autodiff performs for it, in the same order (so the same bits):
/// - critic: ∂(½Σδ_t²)/∂v̂(S_t) = −δ_t, with δ_t = G_t − v̂(S_t);
/// - actor: ln π(·|S_t) has upstream gradient (−δ_t)·w_t·[a = A_t], which
///   [`log_softmax_backward`] takes back to the logits.
///
/// Also returns the loss itself (in f32, summed in order), for the divergence check.
pub fn output_gradients(
    logits: &[f32],
    values: &[f32],
    batch: &EpisodeBatch,
) -> (Vec<f32>, Vec<f32>, f32) {
    let num_actions = logits.len() / values.len();
    let mut g_logits = Vec::with_capacity(logits.len());
    let mut g_values = Vec::with_capacity(values.len());
    let mut upstream = vec![0.0f32; num_actions];
    let (mut critic, mut actor) = (0.0f32, 0.0f32);
    for (t, row) in logits.chunks_exact(num_actions).enumerate() {
        let delta = batch.returns[t] - values[t];
        let action = batch.actions[t];
        for (a, u) in upstream.iter_mut().enumerate() {
            let w = if a == action {
                batch.actor_weights[t]
            } else {
                0.0
            };
            *u = -delta * w;
        }
        log_softmax_backward(row, &upstream, &mut g_logits);
        g_values.push(-delta);

        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let log_total = row.iter().map(|&l| (l - max).exp()).sum::<f32>().ln();
        let log_prob = (row[action] - max) - log_total;
        critic += delta * delta;
        actor += delta * (log_prob * batch.actor_weights[t]);
    }
    (g_logits, g_values, critic * 0.5 - actor)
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
