//! One-step actor-critic (Sutton & Barto 2nd ed., §13.5), and its form with eligibility
//! traces (§13.6, `actor-critic-traces`), over the R runs of a cohort.
//!
//! At every step: δ = R + γ v̂(S′) − v̂(S), with v̂(S′) = 0 only when the step **terminated**
//! (on truncation by the time limit S′ is not terminal, so the critic bootstraps from it).
//! Critic: one step on ½δ² (a semi-gradient: v̂(S′) is a constant); actor: one step on
//! −δ ln π(A|S) − β H(π(·|S)) with δ held constant (scaled by I, I ← γI, if the textbook
//! switch is on). Both losses share one backward pass.
//!
//! Over R runs, in lockstep: each step is one stacked forward of π over the runs' states,
//! one env step per run, one stacked forward of v̂ over each run's (S, S′), the host-side
//! output gradients of each run ([`output_gradients`]), one backward and one update of
//! every playing run. The losses' gradient with respect to the networks' outputs (the
//! logits of S, and v̂(S), v̂(S′)) is a handful of floats computed on the host; Burn
//! backpropagates it from the surrogate Σ logits·g_π + Σ values·g_v — the gradients of the
//! loss graph [`losses`] bit for bit (tests/lean_update.rs), with a fraction of its ops.
//!
//! With traces (§13.6): z_θ ← γλ_θ z_θ + I ∇ln π(A|S), z_w ← γλ_w z_w + ∇v̂(S) at every step
//! (zero at an episode's start), and each optimiser steps on the gradient −δ z — with SGD
//! exactly the book's θ ← θ + α_θ δ z_θ, w ← w + α_w δ z_w; with Adam, Adam on that
//! direction. The surrogate's output gradients are then those of I ln π(A|S) and v̂(S);
//! the traces live on the host, per run ([`accumulate_traces`]). λ = 0 is one-step
//! actor-critic without its entropy bonus (to rounding).
//!
//! Runs keep their own episodes: a run whose episode ended starts the next one at the next
//! step, or leaves the cohort when it wants no more episodes (or failed). A run that fails
//! mid-step is masked for that step (zero rows and gradients, skipped by the optimiser).

use super::distribution::{Gaussian, PolicyHead, Sampled};
use super::{
    Cohort, CohortRun, EpisodeResult, all_positions, drop_idle, entropy, entropy_upstream,
    log_softmax_backward, log_softmax_host, tensor3, to_host,
};
use crate::diagnostics::{EpisodeAccumulator, StepSums};
use crate::env::Action;
use anyhow::Result;
use burn::tensor::Tensor;
use burn::tensor::activation::log_softmax;

/// A run's episode in progress.
struct Playing {
    obs: Vec<f32>,
    episode: EpisodeResult,
    /// The textbook factor I (γ^t).
    i_factor: f64,
    diagnostics: EpisodeAccumulator,
    /// actor-critic-traces: the run's eligibility traces z_θ and z_w (one vector per
    /// parameter, in module order; empty until the first step), zero at the episode's start.
    traces: [Vec<Vec<f32>>; 2],
}

/// Trains every run of the cohort until none wants another episode.
pub fn train(cohort: &mut Cohort, runs: &mut [impl CohortRun]) -> Result<()> {
    let (obs_dim, actions) = (cohort.obs_dim, cohort.head.outputs());
    let log_std_dim = cohort.head.log_std_param().unwrap_or(0);
    let device = cohort.device.clone();
    let mut positions = all_positions(cohort, runs);
    let mut playing: Vec<Option<Playing>> = positions.iter().map(|_| None).collect();
    loop {
        for (k, &r) in positions.iter().enumerate() {
            let run = &mut runs[r];
            if playing[k].is_none() && run.wants_episode() {
                if let Some(settings) = run.next_episode_settings() {
                    cohort.settings[k] = settings;
                }
                let (env, rngs) = run.env_rngs();
                match env.reset(&mut rngs.env) {
                    Ok(obs) => {
                        playing[k] = Some(Playing {
                            obs,
                            episode: EpisodeResult::default(),
                            i_factor: 1.0,
                            diagnostics: EpisodeAccumulator::default(),
                            traces: Default::default(),
                        })
                    }
                    Err(e) => run.interrupts(e),
                }
            }
        }
        if crate::signal::interrupt_episodes() {
            for (k, &r) in positions.iter().enumerate() {
                if playing[k].take().is_some() {
                    runs[r].interrupted();
                }
            }
        }
        if !drop_idle(cohort, runs, &mut positions, &mut playing, |r, c, i| {
            r.leave(c, i)
        })? {
            return Ok(());
        }
        let r_len = positions.len();

        // A ~ π(·|S): one forward for all runs; the forward that samples is the one the
        // actor loss uses.
        let mut states = vec![0.0f32; r_len * obs_dim];
        for (k, p) in playing.iter().enumerate() {
            if let Some(p) = p {
                states[k * obs_dim..(k + 1) * obs_dim].copy_from_slice(&p.obs);
            }
        }
        let logits = cohort
            .policy
            .forward(tensor3(states, r_len, 1, obs_dim, &device));
        let host_logits = to_host(logits.clone());
        let log_std = cohort.policy.log_std_host();
        let mut steps = Vec::with_capacity(r_len);
        for (k, &r) in positions.iter().enumerate() {
            let run = &mut runs[r];
            let step = playing[k].as_ref().map(|_| {
                let row = &host_logits[k * actions..(k + 1) * actions];
                let (env, rngs) = run.env_rngs();
                let param = &log_std[k * log_std_dim..(k + 1) * log_std_dim];
                let sampled = cohort.head.sample(row, param, &mut rngs.actions)?;
                let step = env.act(&sampled.action)?;
                Ok::<_, anyhow::Error>((sampled, step))
            });
            steps.push(match step {
                Some(Err(e)) => {
                    run.interrupts(e);
                    playing[k] = None;
                    None
                }
                Some(Ok(s)) => Some(s),
                None => None,
            });
        }

        // v̂(S) and v̂(S′) of every run in one forward over the stacked pairs.
        let mut pairs = vec![0.0f32; r_len * 2 * obs_dim];
        for (k, step) in steps.iter().enumerate() {
            if let (Some(p), Some((_, s))) = (&playing[k], step) {
                let at = k * 2 * obs_dim;
                pairs[at..at + obs_dim].copy_from_slice(&p.obs);
                pairs[at + obs_dim..at + 2 * obs_dim].copy_from_slice(&s.observation);
            }
        }
        let values = cohort
            .value
            .forward(tensor3(pairs, r_len, 2, obs_dim, &device));
        let host_values = to_host(values.clone());

        let mut g_logits = vec![0.0f32; r_len * actions];
        let mut g_log_std = vec![0.0f32; r_len * log_std_dim];
        let mut g_values = vec![0.0f32; r_len * 2];
        let mut sums = vec![StepSums::default(); r_len];
        // actor-critic-traces: each run's δ, and its decays γλ_θ, γλ_w.
        let mut traced: Vec<Option<(f32, [f32; 2])>> = vec![None; r_len];
        let stepping: Vec<bool> = steps.iter().map(Option::is_some).collect();
        for (k, step) in steps.iter().enumerate() {
            let (Some(p), Some((a, s))) = (&playing[k], step) else {
                continue;
            };
            let settings = &cohort.settings[k];
            let bootstrap = if s.terminated { 0.0 } else { settings.gamma };
            let actor_weight = if settings.textbook.actor_critic_discount_i {
                p.i_factor
            } else {
                1.0
            };
            let row = &host_logits[k * actions..(k + 1) * actions];
            let param = &log_std[k * log_std_dim..(k + 1) * log_std_dim];
            let transition = Transition {
                values: [host_values[2 * k], host_values[2 * k + 1]],
                reward: s.reward,
                bootstrap,
                actor_weight,
                entropy_coef: settings.entropy_coef,
            };
            let (gl, gs, gv, step_sums) = match (&cohort.head, &a.action) {
                (PolicyHead::Gaussian(g), _) => {
                    gaussian_output_gradients(g, row, param, &a.raw, &transition)
                }
                (PolicyHead::Categorical { .. }, &Action::Discrete(action)) => {
                    let (gl, gv, sums) = output_gradients(row, action, &transition);
                    (gl, Vec::new(), gv, sums)
                }
                (PolicyHead::Categorical { .. }, Action::Box(_)) => {
                    unreachable!("a categorical policy samples discrete actions")
                }
            };
            match settings.traces {
                None => {
                    g_logits[k * actions..(k + 1) * actions].copy_from_slice(&gl);
                    g_log_std[k * log_std_dim..(k + 1) * log_std_dim].copy_from_slice(&gs);
                    g_values[2 * k..2 * k + 2].copy_from_slice(&gv);
                }
                Some((lambda_actor, lambda_critic)) => {
                    // The surrogate's gradient is ∇(I ln π(A|S)) and ∇v̂(S): what the
                    // traces accumulate (the δ-weighted step is taken from them below).
                    let (g, gs) = log_prob_gradients(&cohort.head, row, param, a, actor_weight);
                    g_logits[k * actions..(k + 1) * actions].copy_from_slice(&g);
                    g_log_std[k * log_std_dim..(k + 1) * log_std_dim].copy_from_slice(&gs);
                    g_values[2 * k] = 1.0;
                    let decay = |l: f64| (settings.gamma * l) as f32;
                    traced[k] = Some((-gv[0], [decay(lambda_actor), decay(lambda_critic)]));
                }
            }
            sums[k] = step_sums;
        }
        let loss = (logits * tensor3(g_logits, r_len, 1, actions, &device)).sum()
            + (values * tensor3(g_values, r_len, 2, 1, &device)).sum();
        let log_std_grad = (log_std_dim > 0).then_some(g_log_std);
        if traced.iter().any(Option::is_some) {
            let mut with_traces = |actor: bool, grads: &mut [Vec<f32>]| {
                let net = usize::from(!actor);
                for (k, p) in playing.iter_mut().enumerate() {
                    if let (Some(p), Some((delta, decays))) = (p, traced[k]) {
                        accumulate_traces(&mut p.traces[net], grads, k, r_len, decays[net], delta);
                    }
                }
            };
            cohort.step_networks_with(loss, &stepping, log_std_grad, Some(&mut with_traces));
        } else {
            cohort.step_networks_with(loss, &stepping, log_std_grad, None);
        }

        for (k, step) in steps.into_iter().enumerate() {
            let (Some(mut p), Some((_, s))) = (playing[k].take(), step) else {
                continue;
            };
            p.episode.ret += s.reward;
            p.episode.length += 1;
            let settings = &cohort.settings[k];
            p.i_factor *= settings.gamma;
            p.diagnostics.update(
                &sums[k],
                cohort.actor_opt.last_grad_norm(k),
                cohort.critic_opt.last_grad_norm(k),
            );
            if s.terminated || s.truncated {
                p.episode.diagnostics = p.diagnostics.finish(
                    settings.actor_lr,
                    settings.critic_lr,
                    settings.entropy_coef,
                );
                runs[positions[k]].episode_done(p.episode, cohort, k);
            } else {
                p.obs = s.observation;
                playing[k] = Some(p);
            }
        }
    }
}

/// Sutton & Barto §13.6's trace step of run `run` of a cohort of `runs` on one network:
/// `grads` holds ∇ (of I ln π(A|S), or of v̂(S)) for every run (each parameter's runs in
/// equal consecutive chunks); the run's traces become z ← decay·z + ∇ (decay = γλ), and its
/// chunk of `grads` −δ·z, the gradient whose descent step is the book's θ ← θ + α δ z.
pub fn accumulate_traces(
    traces: &mut Vec<Vec<f32>>,
    grads: &mut [Vec<f32>],
    run: usize,
    runs: usize,
    decay: f32,
    delta: f32,
) {
    if traces.is_empty() {
        *traces = grads.iter().map(|g| vec![0.0; g.len() / runs]).collect();
    }
    for (z, g) in traces.iter_mut().zip(grads.iter_mut()) {
        let chunk = z.len();
        for (z, g) in z.iter_mut().zip(&mut g[run * chunk..(run + 1) * chunk]) {
            *z = decay * *z + *g;
            *g = -delta * *z;
        }
    }
}

/// What one step's losses depend on besides the policy's outputs.
#[derive(Debug, Clone, Copy)]
pub struct Transition {
    /// `[v̂(S), v̂(S′)]`.
    pub values: [f32; 2],
    pub reward: f64,
    /// γ′: γ, or 0 after a termination.
    pub bootstrap: f64,
    /// I (γ^t) with the textbook switch, else 1.
    pub actor_weight: f64,
    pub entropy_coef: f64,
}

/// [`output_gradients`] for a Gaussian policy: the gradients with respect to the outputs of
/// S (μ, and log σ where it is a head), to the run's log σ vector (where it has one) and to
/// `[v̂(S), v̂(S′)]`, from [`Gaussian::gradients`] with q = −I·δ; and the step's diagnostics.
pub fn gaussian_output_gradients(
    g: &Gaussian,
    row: &[f32],
    param: &[f32],
    raw: &[f32],
    t: &Transition,
) -> (Vec<f32>, Vec<f32>, [f32; 2], StepSums) {
    let [v_s, v_next] = t.values;
    let delta = (v_next * t.bootstrap as f32 + t.reward as f32) - v_s;
    let q = (-t.actor_weight) as f32 * delta;
    let (g_mean, g_log_std, entropy, log_prob) =
        g.gradients(row, param, raw, q, t.entropy_coef as f32);
    let action_std = g.mean_std(row, param);
    let (out, vector) = split_log_std(g, g_mean, g_log_std);
    let (delta, entropy) = (f64::from(delta), f64::from(entropy));
    let sums = StepSums {
        steps: 1,
        entropy,
        actor_loss: -t.actor_weight * delta * f64::from(log_prob) - t.entropy_coef * entropy,
        critic_loss: 0.5 * delta * delta,
        abs_td_error: delta.abs(),
        action_std: Some(action_std),
    };
    (out, vector, [-(delta as f32), 0.0], sums)
}

/// A Gaussian's gradients as the surrogate takes them: the outputs' row (∂/∂μ, then ∂/∂log σ
/// where it is a head), and the log σ vector's (where the policy has one; else empty).
pub fn split_log_std(g: &Gaussian, g_mean: Vec<f32>, g_log_std: Vec<f32>) -> (Vec<f32>, Vec<f32>) {
    if g.state_dependent {
        let mut out = g_mean;
        out.extend(g_log_std);
        (out, Vec::new())
    } else {
        (g_mean, g_log_std)
    }
}

/// ∇(w·ln π(A|S)) with respect to the outputs of S and the log σ vector (the traces' term).
fn log_prob_gradients(
    head: &PolicyHead,
    row: &[f32],
    param: &[f32],
    sampled: &Sampled,
    weight: f64,
) -> (Vec<f32>, Vec<f32>) {
    match (head, &sampled.action) {
        (PolicyHead::Gaussian(g), _) => {
            let (g_mean, g_log_std, _, _) =
                g.gradients(row, param, &sampled.raw, weight as f32, 0.0);
            split_log_std(g, g_mean, g_log_std)
        }
        (PolicyHead::Categorical { .. }, &Action::Discrete(a)) => {
            let mut upstream = vec![0.0f32; row.len()];
            upstream[a] = weight as f32;
            let mut g = Vec::with_capacity(row.len());
            log_softmax_backward(row, &upstream, &mut g);
            (g, Vec::new())
        }
        (PolicyHead::Categorical { .. }, Action::Box(_)) => {
            unreachable!("a categorical policy samples discrete actions")
        }
    }
}

/// The critic loss ½δ² and the actor loss −I·δ·ln π(A|S) − β·H(π(·|S)) of one transition,
/// with δ = R + γ′ v̂(S′) − v̂(S): `values` holds `[v̂(S), v̂(S′)]`, `bootstrap` is γ′ (γ, or 0
/// after a termination); v̂(S′) is a constant and δ is a constant in the actor loss. The
/// loss graph, the reference the host-side [`output_gradients`] is checked against.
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

/// The gradient of [`losses`] with respect to the logits of S `[1, actions]` and to
/// `[v̂(S), v̂(S′)]`, computed on the host with the f32 operations Burn's autodiff performs
/// for it, in the same order, so that the result is the same bit for bit:
/// - critic: ∂(½δ²)/∂v̂(S) = −δ, with δ = (v̂(S′)·γ′ + R) − v̂(S); v̂(S′) is a constant (0);
/// - actor: ln π(A|S) has upstream gradient q = −I·δ, plus the entropy bonus's
///   ([`entropy_upstream`]) where β > 0, which [`log_softmax_backward`] takes back to the
///   logits.
///
/// Also returns the step's diagnostics: H(π(·|S)), the two losses and |δ|.
pub fn output_gradients(
    logits: &[f32],
    action: usize,
    transition: &Transition,
) -> (Vec<f32>, [f32; 2], StepSums) {
    let &Transition {
        values: [v_s, v_next],
        reward,
        bootstrap,
        actor_weight,
        entropy_coef,
    } = transition;
    let delta = (v_next * bootstrap as f32 + reward as f32) - v_s;
    let mut upstream = vec![0.0f32; logits.len()];
    upstream[action] = (-actor_weight) as f32 * delta;
    let mut log_probs = Vec::with_capacity(logits.len());
    log_softmax_host(logits, &mut log_probs);
    let entropy = if entropy_coef > 0.0 {
        entropy_upstream(&log_probs, entropy_coef as f32, &mut upstream)
    } else {
        -log_probs.iter().map(|&lp| lp.exp() * lp).sum::<f32>()
    };
    let mut g_logits = Vec::with_capacity(logits.len());
    log_softmax_backward(logits, &upstream, &mut g_logits);
    let g_values = [-delta, 0.0];
    let (delta, entropy) = (f64::from(delta), f64::from(entropy));
    let sums = StepSums {
        steps: 1,
        entropy,
        actor_loss: -actor_weight * delta * f64::from(log_probs[action]) - entropy_coef * entropy,
        critic_loss: 0.5 * delta * delta,
        abs_td_error: delta.abs(),
        action_std: None,
    };
    (g_logits, g_values, sums)
}
