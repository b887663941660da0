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
//! Over R runs × N envs ([`rollout`](super::rollout), [`Horizon::Episode`]) it goes in
//! rounds: every env of every run that wants an episode plays one, all in lockstep (one
//! stacked inference forward per step; an env whose episode is over waits with zero rows),
//! then all runs update at once, each on the sum of its N episodes' losses: each run's
//! episodes end to end, padded to the longest run's, the padding rows with zero gradient,
//! and each episode's gradient is [`output_gradients`] on its own rows. The losses' gradient
//! with respect to the networks' outputs is computed on the host and backpropagated by Burn
//! from the surrogate Σ logits·g_π + Σ values·g_v: the gradients of the loss graph
//! [`losses`] bit for bit (tests/lean_update.rs), with a fraction of its ops.

use super::batch::{Batch, Horizon, RunParts, RunReport, Update};
use super::distribution::{Gaussian, PolicyHead};
use super::distribution::{
    entropy, entropy_upstream, log_softmax_backward, log_softmax_host, mask_logits,
};
use super::learner::{Cohort, CohortInference, add_into};
use super::settings::AgentSettings;
use crate::diagnostics::{EpisodeAccumulator, StepSums};
use crate::nets::{PolicyNet, ValueNet};
use crate::nets::{tensor1, tensor2, tensor3, to_host};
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
    /// The action mask of each state, `[T, actions]`, where the env gave masks (else empty).
    pub masks: Vec<bool>,
    /// G_0 … G_{T-1}.
    pub returns: Vec<f32>,
    /// Weight of each actor term: γ^t (textbook) or 1.
    pub actor_weights: Vec<f32>,
}

impl Trajectory {
    /// Env `env`'s episode in `batch`: G_t = R_{t+1} + γ G_{t+1} backwards from G_T =
    /// `bootstrap` (0 after a termination, v̂(S_T) after a truncation), actor weights γ^t
    /// (textbook) or 1.
    pub fn of_env(batch: &Batch, env: usize, bootstrap: f64, s: &AgentSettings) -> Self {
        let rows: Vec<usize> = batch.rows_of(env).collect();
        let obs_dim = batch.states.len() / batch.rows().max(1);
        let dim = batch.raw.len() / batch.rows().max(1);
        let mut g = bootstrap;
        let mut returns = vec![0.0f32; rows.len()];
        for (t, &row) in rows.iter().enumerate().rev() {
            g = batch.rewards[row] + s.gamma * g;
            returns[t] = g as f32;
        }
        let weight = |t: usize| match s.textbook.reinforce_gamma_t {
            true => s.gamma.powi(t as i32) as f32,
            false => 1.0,
        };
        Trajectory {
            states: rows
                .iter()
                .flat_map(|&r| &batch.states[r * obs_dim..(r + 1) * obs_dim])
                .copied()
                .collect(),
            actions: rows
                .iter()
                .filter_map(|&r| batch.actions.get(r))
                .copied()
                .collect(),
            raw: rows
                .iter()
                .flat_map(|&r| &batch.raw[r * dim..(r + 1) * dim])
                .copied()
                .collect(),
            masks: match batch.masks.len() / batch.rows().max(1) {
                0 => Vec::new(),
                width => rows
                    .iter()
                    .flat_map(|&r| &batch.masks[r * width..(r + 1) * width])
                    .copied()
                    .collect(),
            },
            actor_weights: (0..rows.len()).map(weight).collect(),
            returns,
        }
    }
}

/// REINFORCE with baseline: an update per N finished episodes of each run.
pub struct Reinforce;

impl Update for Reinforce {
    fn horizon(&self) -> Horizon {
        Horizon::Episode
    }

    fn inference(&self, cohort: &Cohort) -> Option<CohortInference> {
        Some(cohort.inference_policy())
    }

    /// Both losses of every run's episodes, one backward, one step per optimiser: each
    /// run's episodes end to end, padded to the longest run's, the padding with zero
    /// gradient.
    fn update(
        &mut self,
        cohort: &mut Cohort,
        batches: &mut [Option<Batch>],
        _: &mut [RunParts],
    ) -> Vec<Result<RunReport>> {
        let (r_len, obs_dim, actions) = (cohort.runs(), cohort.obs_dim, cohort.head.outputs());
        let log_std_dim = cohort.head.log_std_param().unwrap_or(0);
        let log_std = cohort.policy.log_std_host();
        let device = cohort.device.clone();
        let episodes: Vec<Vec<(usize, Trajectory)>> = bootstrapped(cohort, batches)
            .iter()
            .zip(batches.iter())
            .enumerate()
            .map(|(k, (finals, batch))| {
                let Some(batch) = batch else {
                    return Vec::new();
                };
                let s = &cohort.settings[k];
                let mut envs: Vec<usize> = batch.envs.clone();
                envs.sort_unstable();
                envs.dedup();
                let of = |i| {
                    (
                        i,
                        Trajectory::of_env(batch, i, finals.get(&i).copied().unwrap_or(0.0), s),
                    )
                };
                envs.into_iter().map(of).collect()
            })
            .collect();
        let len = |k: usize| {
            episodes[k]
                .iter()
                .map(|(_, t)| t.returns.len())
                .sum::<usize>()
        };
        let t_max = (0..r_len).map(len).max().unwrap_or(0);
        let mut states = vec![0.0f32; r_len * t_max * obs_dim];
        for (k, run) in episodes.iter().enumerate() {
            let mut at = k * t_max * obs_dim;
            for (_, t) in run {
                states[at..at + t.states.len()].copy_from_slice(&t.states);
                at += t.states.len();
            }
        }
        let states = tensor3(states, r_len, t_max, obs_dim, &device);
        let logits = cohort.policy.forward(states.clone());
        let values = cohort.value.forward(states);
        let (mut host_logits, host_values) = (to_host(logits.clone()), to_host(values.clone()));
        // Masked actions: their logits as sampling saw them (no gradient reaches them).
        for (k, run) in episodes.iter().enumerate() {
            let mut row = k * t_max;
            for (_, t) in run {
                for mask in t.masks.chunks_exact(actions) {
                    mask_logits(&mut host_logits[row * actions..(row + 1) * actions], mask);
                    row += 1;
                }
            }
        }
        let mut g_logits = vec![0.0f32; r_len * t_max * actions];
        let mut g_log_std = vec![0.0f32; r_len * log_std_dim];
        let mut g_values = vec![0.0f32; r_len * t_max];
        let mut sums: Vec<Result<Vec<(usize, StepSums)>>> = Vec::with_capacity(r_len);
        for (k, run) in episodes.iter().enumerate() {
            let beta = cohort.settings[k].entropy_coef;
            let param = &log_std[k * log_std_dim..(k + 1) * log_std_dim];
            let mut row = k * t_max;
            let mut run_sums = Ok(Vec::with_capacity(run.len()));
            for (i, t) in run {
                let n = t.returns.len();
                let (logits, values) = (
                    &host_logits[row * actions..(row + n) * actions],
                    &host_values[row..row + n],
                );
                let g = match &cohort.head {
                    PolicyHead::Categorical { .. } => output_gradients(logits, values, t, beta),
                    PolicyHead::MultiCategorical { .. } => {
                        unreachable!("Agent::for_shape refuses multi-discrete actions here")
                    }
                    PolicyHead::Gaussian(g) => {
                        gaussian_output_gradients(g, logits, param, values, t, beta)
                    }
                };
                if let Err(e) = check_loss(g.loss) {
                    run_sums = Err(e);
                    break;
                }
                g_logits[row * actions..(row + n) * actions].copy_from_slice(&g.logits);
                add_into(&mut g_log_std[k * log_std_dim..], &g.log_std);
                g_values[row..row + n].copy_from_slice(&g.values);
                if let Ok(s) = &mut run_sums {
                    s.push((*i, g.sums));
                }
                row += n;
            }
            if run_sums.is_err() {
                let rows = k * t_max..(k + 1) * t_max;
                g_logits[rows.start * actions..rows.end * actions].fill(0.0);
                g_values[rows].fill(0.0);
                g_log_std[k * log_std_dim..(k + 1) * log_std_dim].fill(0.0);
            }
            sums.push(run_sums);
        }
        let stepping: Vec<bool> = (0..r_len)
            .map(|k| batches[k].is_some() && sums[k].is_ok())
            .collect();
        let loss = (logits * tensor3(g_logits, r_len, t_max, actions, &device)).sum()
            + (values * tensor3(g_values, r_len, t_max, 1, &device)).sum();
        let log_std_grad = (log_std_dim > 0).then_some(g_log_std);
        cohort.step_networks_with(loss, &stepping, log_std_grad, None);
        sums.into_iter()
            .enumerate()
            .map(|(k, run)| {
                let s = &cohort.settings[k];
                let mut ended = Vec::new();
                for (i, sums) in run? {
                    let mut diagnostics = EpisodeAccumulator::default();
                    diagnostics.update(
                        &sums,
                        cohort.actor_opt.last_grad_norm(k),
                        cohort.critic_opt.last_grad_norm(k),
                    );
                    ended.resize(ended.len().max(i + 1), None);
                    ended[i] = Some(diagnostics.finish(s.actor_lr, s.critic_lr, s.entropy_coef));
                }
                Ok(RunReport { ended, last: None })
            })
            .collect()
    }
}

/// Per run, v̂(S_T) of each env whose episode the time limit truncated (one forward for
/// all runs, only if any was).
fn bootstrapped(
    cohort: &Cohort,
    batches: &[Option<Batch>],
) -> Vec<std::collections::BTreeMap<usize, f64>> {
    let (r_len, obs_dim) = (cohort.runs(), cohort.obs_dim);
    let most = batches
        .iter()
        .flatten()
        .map(|b| b.truncated.len())
        .max()
        .unwrap_or(0);
    if most == 0 {
        return vec![Default::default(); r_len];
    }
    let mut finals = vec![0.0f32; r_len * most * obs_dim];
    for (k, batch) in batches.iter().enumerate() {
        for (j, (_, obs)) in batch.iter().flat_map(|b| &b.truncated).enumerate() {
            let at = (k * most + j) * obs_dim;
            finals[at..at + obs_dim].copy_from_slice(obs);
        }
    }
    let plain = cohort.device.clone().without_autodiff();
    let values = to_host(
        cohort
            .value
            .valid()
            .forward(tensor3(finals, r_len, most, obs_dim, &plain)),
    );
    batches
        .iter()
        .enumerate()
        .map(|(k, batch)| {
            batch
                .iter()
                .flat_map(|b| b.truncated.iter().map(|(row, _)| b.envs[*row]))
                .enumerate()
                .map(|(j, env)| (env, values[k * most + j] as f64))
                .collect()
        })
        .collect()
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
