//! REINFORCE with baseline (Sutton & Barto 2nd ed., §13.4), over the R runs of a cohort.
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
//!
//! Over R runs it goes in rounds: every run that wants an episode plays one, all in
//! lockstep (one stacked inference forward per step; a run whose episode is over waits with
//! zero rows), then all of them update at once: the episodes are padded to the longest,
//! the padding rows get zero gradient, and each run's gradient is [`output_gradients`] on
//! its own rows. The losses' gradient with respect to the networks' outputs is computed on
//! the host and backpropagated by Burn from the surrogate Σ logits·g_π + Σ values·g_v:
//! the gradients of the loss graph [`losses`] bit for bit (tests/lean_update.rs), with a
//! fraction of its ops.

use super::distribution::{Gaussian, PolicyHead, Sampled};
use super::{
    Cohort, CohortRun, EpisodeResult, all_positions, drop_idle, entropy, entropy_upstream,
    log_softmax_backward, log_softmax_host, tensor1, tensor2, tensor3, to_host,
};
use crate::algo::AgentSettings;
use crate::diagnostics::{EpisodeAccumulator, StepSums};
use crate::env::Action;
use crate::nets::{PolicyNet, ValueNet};
use anyhow::{Result, bail};
use burn::module::Module;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor};

/// One finished episode, as the update needs it.
pub struct Trajectory {
    /// S_0 … S_{T-1}, row-major `[T, obs_dim]`.
    pub states: Vec<f32>,
    /// A categorical policy's actions (empty for a Gaussian).
    pub actions: Vec<usize>,
    /// A Gaussian policy's samples u, `[T, d]` (empty for a categorical).
    pub raw: Vec<f32>,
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
    pub raw: Vec<f32>,
    pub rewards: Vec<f64>,
}

impl Rollout {
    pub fn push(&mut self, state: &[f32], sampled: &Sampled, reward: f64) {
        self.states.extend_from_slice(state);
        match &sampled.action {
            Action::Discrete(a) => self.actions.push(*a),
            Action::Box(_) => self.raw.extend_from_slice(&sampled.raw),
        }
        self.rewards.push(reward);
    }

    /// The update's trajectory — G_t = R_{t+1} + γ G_{t+1} backwards from G_T = `bootstrap`
    /// (0 after a termination, v̂(S_T) after a truncation), actor weights γ^t or 1 — and
    /// the episode's result.
    pub fn finish(self, bootstrap: f64, s: &AgentSettings) -> (Trajectory, EpisodeResult) {
        let episode = EpisodeResult {
            ret: self.rewards.iter().sum(),
            length: self.rewards.len(),
            ..EpisodeResult::default()
        };
        let mut g = bootstrap;
        let mut returns = vec![0.0f32; self.rewards.len()];
        for t in (0..self.rewards.len()).rev() {
            g = self.rewards[t] + s.gamma * g;
            returns[t] = g as f32;
        }
        let actor_weights = (0..self.rewards.len())
            .map(|t| {
                if s.textbook.reinforce_gamma_t {
                    s.gamma.powi(t as i32) as f32
                } else {
                    1.0
                }
            })
            .collect();
        let trajectory = Trajectory {
            states: self.states,
            actions: self.actions,
            raw: self.raw,
            returns,
            actor_weights,
        };
        (trajectory, episode)
    }
}

/// A run's episode in the current round.
struct Playing {
    obs: Vec<f32>,
    rollout: Rollout,
    /// `None` while the episode goes on; then whether the time limit truncated it.
    ended: Option<bool>,
}

/// Trains every run of the cohort until none wants another episode.
pub fn train(cohort: &mut Cohort, runs: &mut [impl CohortRun]) -> Result<()> {
    let (obs_dim, actions) = (cohort.obs_dim, cohort.head.outputs());
    let log_std_dim = cohort.head.log_std_param().unwrap_or(0);
    let device = cohort.device.clone();
    let plain = device.clone().without_autodiff();
    let mut positions = all_positions(cohort, runs);
    loop {
        let mut playing: Vec<Option<Playing>> = Vec::with_capacity(positions.len());
        for (k, &r) in positions.iter().enumerate() {
            let run = &mut runs[r];
            let mut start = || -> Result<Option<Playing>> {
                if !run.wants_episode() {
                    return Ok(None);
                }
                if let Some(settings) = run.next_episode_settings() {
                    cohort.settings[k] = settings;
                }
                let (env, rngs) = run.env_rngs();
                Ok(Some(Playing {
                    obs: env.reset(&mut rngs.env)?,
                    rollout: Rollout::default(),
                    ended: None,
                }))
            };
            let p = start().unwrap_or_else(|e| {
                run.interrupts(e);
                None
            });
            playing.push(p);
        }
        if !drop_idle(cohort, runs, &mut positions, &mut playing, |r, c, i| {
            r.leave(c, i)
        })? {
            return Ok(());
        }
        let r_len = positions.len();

        // 1. Generate an episode S0, A0, R1, …, S_{T-1}, A_{T-1}, R_T following π(·|·, θ)
        //    in every playing run, with the inference copy of the policy (no graph).
        let policy = cohort.inference_policy();
        let log_std = cohort.policy.log_std_host();
        while playing.iter().flatten().any(|p| p.ended.is_none()) {
            if crate::signal::interrupt_episodes() {
                for (k, &r) in positions.iter().enumerate() {
                    if playing[k].as_ref().is_some_and(|p| p.ended.is_none()) {
                        runs[r].interrupted();
                        playing[k] = None;
                    }
                }
                break;
            }
            let mut states = vec![0.0f32; r_len * obs_dim];
            for (k, p) in playing.iter().enumerate() {
                if let Some(p) = p.as_ref().filter(|p| p.ended.is_none()) {
                    states[k * obs_dim..(k + 1) * obs_dim].copy_from_slice(&p.obs);
                }
            }
            let logits = policy.logits(states, r_len, obs_dim, &plain);
            for (k, &r) in positions.iter().enumerate() {
                let run = &mut runs[r];
                let Some(p) = playing[k].as_mut().filter(|p| p.ended.is_none()) else {
                    continue;
                };
                let row = &logits[k * actions..(k + 1) * actions];
                let param = &log_std[k * log_std_dim..(k + 1) * log_std_dim];
                let (env, rngs) = run.env_rngs();
                let step = cohort
                    .head
                    .sample(row, param, &mut rngs.actions)
                    .and_then(|a| Ok((env.act(&a.action)?, a)));
                match step {
                    Ok((step, a)) => {
                        p.rollout.push(&p.obs, &a, step.reward);
                        p.obs = step.observation;
                        if step.terminated || step.truncated {
                            p.ended = Some(!step.terminated);
                        }
                    }
                    Err(e) => {
                        run.interrupts(e);
                        playing[k] = None;
                    }
                }
            }
        }

        // 2. The returns, bootstrapped from v̂(S_T) where the time limit truncated the
        //    episode (one forward for all runs).
        let mut last = vec![0.0f32; r_len * obs_dim];
        for (k, p) in playing.iter().enumerate() {
            if let Some(p) = p.as_ref().filter(|p| p.ended == Some(true)) {
                last[k * obs_dim..(k + 1) * obs_dim].copy_from_slice(&p.obs);
            }
        }
        let bootstraps = if playing.iter().flatten().any(|p| p.ended == Some(true)) {
            let value = cohort.value.valid();
            to_host(value.forward(tensor3(last, r_len, 1, obs_dim, &plain)))
        } else {
            vec![0.0; r_len]
        };
        let mut episodes: Vec<Option<(Trajectory, EpisodeResult)>> = playing
            .into_iter()
            .enumerate()
            .map(|(k, p)| {
                p.map(|p| {
                    let bootstrap = if p.ended == Some(true) {
                        bootstraps[k] as f64
                    } else {
                        0.0
                    };
                    p.rollout.finish(bootstrap, &cohort.settings[k])
                })
            })
            .collect();

        // 3. Both losses of every run, one backward (no parameter is shared), one step per
        //    optimiser: the episodes padded to the longest, the padding with zero gradient.
        let t_max = episodes
            .iter()
            .flatten()
            .map(|(t, _)| t.returns.len())
            .max()
            .unwrap_or(0);
        if t_max == 0 {
            continue; // every playing run failed
        }
        let mut states = vec![0.0f32; r_len * t_max * obs_dim];
        for (k, (t, _)) in episodes
            .iter()
            .enumerate()
            .filter_map(|(k, e)| Some((k, e.as_ref()?)))
        {
            let at = k * t_max * obs_dim;
            states[at..at + t.states.len()].copy_from_slice(&t.states);
        }
        let states = tensor3(states, r_len, t_max, obs_dim, &device);
        let logits = cohort.policy.forward(states.clone());
        let values = cohort.value.forward(states);
        let (host_logits, host_values) = (to_host(logits.clone()), to_host(values.clone()));
        let mut g_logits = vec![0.0f32; r_len * t_max * actions];
        let mut g_log_std = vec![0.0f32; r_len * log_std_dim];
        let mut g_values = vec![0.0f32; r_len * t_max];
        let mut sums = vec![StepSums::default(); r_len];
        for (k, &r) in positions.iter().enumerate() {
            let Some((t, _)) = &episodes[k] else {
                continue;
            };
            let t_len = t.returns.len();
            let (rows, vals) = (k * t_max * actions, k * t_max);
            let (logits, values) = (
                &host_logits[rows..rows + t_len * actions],
                &host_values[vals..vals + t_len],
            );
            let entropy_coef = cohort.settings[k].entropy_coef;
            let g = match &cohort.head {
                PolicyHead::Categorical { .. } => output_gradients(logits, values, t, entropy_coef),
                PolicyHead::Gaussian(g) => {
                    let param = &log_std[k * log_std_dim..(k + 1) * log_std_dim];
                    gaussian_output_gradients(g, logits, param, values, t, entropy_coef)
                }
            };
            if let Err(e) = check_loss(g.loss) {
                runs[r].failed(e);
                episodes[k] = None;
                continue;
            }
            g_logits[rows..rows + t_len * actions].copy_from_slice(&g.logits);
            g_log_std[k * log_std_dim..(k + 1) * log_std_dim].copy_from_slice(&g.log_std);
            g_values[vals..vals + t_len].copy_from_slice(&g.values);
            sums[k] = g.sums;
        }
        let stepping: Vec<bool> = episodes.iter().map(Option::is_some).collect();
        let loss = (logits * tensor3(g_logits, r_len, t_max, actions, &device)).sum()
            + (values * tensor3(g_values, r_len, t_max, 1, &device)).sum();
        let log_std_grad = (log_std_dim > 0).then_some(g_log_std);
        cohort.step_networks_with(loss, &stepping, log_std_grad, None);

        for (k, episode) in episodes.into_iter().enumerate() {
            if let Some((_, mut result)) = episode {
                let mut diagnostics = EpisodeAccumulator::default();
                diagnostics.update(
                    &sums[k],
                    cohort.actor_opt.last_grad_norm(k),
                    cohort.critic_opt.last_grad_norm(k),
                );
                let s = &cohort.settings[k];
                result.diagnostics = diagnostics.finish(s.actor_lr, s.critic_lr, s.entropy_coef);
                runs[positions[k]].episode_done(result, cohort, k);
            }
        }
    }
}

/// A non-finite loss means the networks diverged: stop the run rather than train on NaN.
pub fn check_loss(loss: f32) -> Result<()> {
    if !loss.is_finite() {
        bail!("the loss became {loss} (learning rate too high?)");
    }
    Ok(())
}

/// The gradient of an update's losses with respect to the networks' outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputGradients {
    /// With respect to the logits, `[T, actions]`.
    pub logits: Vec<f32>,
    /// With respect to v̂(S_t), `[T]`.
    pub values: Vec<f32>,
    /// With respect to a Gaussian policy's log σ vector (summed over the steps; empty for a
    /// policy without one).
    pub log_std: Vec<f32>,
    /// The loss itself (f32, summed in order), for the divergence check.
    pub loss: f32,
    /// The episode's diagnostics: entropies, losses and |δ| summed over its steps.
    pub sums: StepSums,
}

/// The gradient of [`losses`] with respect to the logits `[T, actions]` and the values `[T]`
/// of the episode's states, computed on the host with the f32 operations Burn's autodiff
/// performs for it, in the same order (so the same bits):
/// - critic: ∂(½Σδ_t²)/∂v̂(S_t) = −δ_t, with δ_t = G_t − v̂(S_t);
/// - actor: ln π(·|S_t) has upstream gradient (−δ_t)·w_t·[a = A_t], plus the entropy
///   bonus's ([`entropy_upstream`]) where β > 0, which [`log_softmax_backward`] takes back
///   to the logits.
pub fn output_gradients(
    logits: &[f32],
    values: &[f32],
    trajectory: &Trajectory,
    entropy_coef: f64,
) -> OutputGradients {
    let num_actions = logits.len() / values.len();
    let beta = entropy_coef as f32;
    let mut g_logits = Vec::with_capacity(logits.len());
    let mut g_values = Vec::with_capacity(values.len());
    let mut upstream = vec![0.0f32; num_actions];
    let mut log_probs = Vec::with_capacity(num_actions);
    let (mut critic, mut actor, mut entropy_total) = (0.0f32, 0.0f32, 0.0f32);
    let mut sums = StepSums::default();
    for (t, row) in logits.chunks_exact(num_actions).enumerate() {
        let delta = trajectory.returns[t] - values[t];
        let action = trajectory.actions[t];
        for (a, u) in upstream.iter_mut().enumerate() {
            let w = if a == action {
                trajectory.actor_weights[t]
            } else {
                0.0
            };
            *u = -delta * w;
        }
        log_probs.clear();
        log_softmax_host(row, &mut log_probs);
        let entropy = if entropy_coef > 0.0 {
            entropy_upstream(&log_probs, beta, &mut upstream)
        } else {
            -log_probs.iter().map(|&lp| lp.exp() * lp).sum::<f32>()
        };
        entropy_total += entropy;
        log_softmax_backward(row, &upstream, &mut g_logits);
        g_values.push(-delta);
        critic += delta * delta;
        actor += delta * (log_probs[action] * trajectory.actor_weights[t]);
        let (d, h) = (f64::from(delta), f64::from(entropy));
        sums.add(&StepSums {
            steps: 1,
            entropy: h,
            actor_loss: -f64::from(trajectory.actor_weights[t]) * d * f64::from(log_probs[action])
                - entropy_coef * h,
            critic_loss: 0.5 * d * d,
            abs_td_error: d.abs(),
            action_std: None,
        });
    }
    OutputGradients {
        logits: g_logits,
        values: g_values,
        log_std: Vec::new(),
        loss: critic * 0.5 - actor - beta * entropy_total,
        sums,
    }
}

/// [`output_gradients`] for a Gaussian policy (`Gaussian::gradients` with q = −w_t δ_t per
/// step): the outputs' rows, the log σ vector's gradient summed over the steps (where the
/// policy has one), the values', the loss and the diagnostics.
pub fn gaussian_output_gradients(
    g: &Gaussian,
    outputs: &[f32],
    param: &[f32],
    values: &[f32],
    trajectory: &Trajectory,
    entropy_coef: f64,
) -> OutputGradients {
    let width = outputs.len() / values.len();
    let beta = entropy_coef as f32;
    let mut out = OutputGradients {
        logits: Vec::with_capacity(outputs.len()),
        values: Vec::with_capacity(values.len()),
        log_std: vec![0.0; param.len()],
        loss: 0.0,
        sums: StepSums::default(),
    };
    let (mut critic, mut actor, mut entropy_total) = (0.0f32, 0.0f32, 0.0f32);
    for (t, row) in outputs.chunks_exact(width).enumerate() {
        let delta = trajectory.returns[t] - values[t];
        let w = trajectory.actor_weights[t];
        let raw = &trajectory.raw[t * g.dim..(t + 1) * g.dim];
        let (g_mean, g_log_std, entropy, log_prob) = g.gradients(row, param, raw, -delta * w, beta);
        let (g_row, g_vector) = super::actor_critic::split_log_std(g, g_mean, g_log_std);
        out.logits.extend(g_row);
        for (sum, x) in out.log_std.iter_mut().zip(g_vector) {
            *sum += x;
        }
        out.values.push(-delta);
        critic += delta * delta;
        actor += delta * (log_prob * w);
        entropy_total += entropy;
        let (d, h) = (f64::from(delta), f64::from(entropy));
        out.sums.add(&StepSums {
            steps: 1,
            entropy: h,
            actor_loss: -f64::from(w) * d * f64::from(log_prob) - entropy_coef * h,
            critic_loss: 0.5 * d * d,
            abs_td_error: d.abs(),
            action_std: Some(g.mean_std(row, param)),
        });
    }
    out.loss = critic * 0.5 - actor - beta * entropy_total;
    out
}

/// The critic loss Σ_t ½δ_t² and the actor loss −Σ_t w_t δ_t ln π(A_t|S_t) − β Σ_t H(π(·|S_t)),
/// with δ_t = G_t − v̂(S_t) held constant in the actor loss: the loss graph, the reference
/// the host-side [`output_gradients`] is checked against.
pub fn losses(
    policy: &PolicyNet,
    value: &ValueNet,
    trajectory: &Trajectory,
    entropy_coef: f64,
    device: &Device,
) -> (Tensor<1>, Tensor<1>) {
    let t_len = trajectory.actions.len();
    let obs_dim = trajectory.states.len() / t_len;
    let states = tensor2(trajectory.states.clone(), t_len, obs_dim, device);
    let delta = tensor1(trajectory.returns.clone(), device) - value.values(states.clone());
    let critic_loss = delta.clone().square().sum().mul_scalar(0.5);

    let log_probs = log_softmax(policy.logits(states), 1);
    let num_actions = log_probs.dims()[1];
    let mut weighted_onehot = vec![0.0f32; t_len * num_actions];
    for (t, &a) in trajectory.actions.iter().enumerate() {
        weighted_onehot[t * num_actions + a] = trajectory.actor_weights[t];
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
