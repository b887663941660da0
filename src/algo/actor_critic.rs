//! One-step actor-critic (Sutton & Barto 2nd ed., §13.5), and its form with eligibility
//! traces (§13.6, `actor-critic-traces`), over the R runs of a cohort.
//!
//! At every step: δ = R + γ v̂(S′) − v̂(S), with v̂(S′) = 0 only when the step **terminated**
//! (on truncation by the time limit S′ is not terminal, so the critic bootstraps from it).
//! Critic: one step on ½δ² (a semi-gradient: v̂(S′) is a constant); actor: one step on
//! −δ ln π(A|S) − β H(π(·|S)) with δ held constant (scaled by I, I ← γI, if the textbook
//! switch is on). Both losses share one backward pass.
//!
//! Over R runs × N envs, in lockstep ([`rollout`](super::rollout), [`Horizon::Step`]):
//! each step is one stacked forward of π over the envs' states (the driver samples from
//! it), one env step each, one stacked forward of v̂ over each env's (S, S′), the host-side
//! output gradients of each transition ([`output_gradients`]), one backward and one update
//! of every run on the sum of its N transitions' losses. The losses' gradient with respect
//! to the networks' outputs (the logits of S, and v̂(S), v̂(S′)) is a handful of floats
//! computed on the host; Burn backpropagates it from the surrogate Σ logits·g_π +
//! Σ values·g_v — the gradients of the loss graph [`losses`] bit for bit
//! (tests/lean_update.rs), with a fraction of its ops.
//!
//! With traces (§13.6): z_θ ← γλ_θ z_θ + I ∇ln π(A|S), z_w ← γλ_w z_w + ∇v̂(S) at every step
//! (zero at an episode's start), and each optimiser steps on the gradient −δ z — with SGD
//! exactly the book's θ ← θ + α_θ δ z_θ, w ← w + α_w δ z_w; with Adam, Adam on that
//! direction. The surrogate's output gradients are then those of I ln π(A|S) and v̂(S);
//! the traces live on the host, per run ([`accumulate_traces`]). λ = 0 is one-step
//! actor-critic without its entropy bonus (to rounding).
//!
//! Each env keeps its own episode ([`EnvLearning`](super::batch::EnvLearning): I, the
//! episode's diagnostics, the traces): an env whose episode ended starts the next one at
//! the next step, or waits when its run wants no more episodes. A run that fails mid-step
//! is masked for that step (zero rows and gradients, skipped by the optimiser). With traces
//! and N envs each env's trace takes its own gradient ([`step_with_traces`]).

use super::batch::{Batch, Horizon, RunParts, RunReport, Update};
use super::distribution::{Gaussian, PolicyHead, Sampled};
use super::distribution::{
    entropy, entropy_upstream, log_softmax_backward, log_softmax_host, mask_logits,
};
use super::learner::{Cohort, CohortInference, add_into};
use crate::diagnostics::StepSums;
use crate::env::Action;
use crate::nets::{tensor3, to_host};
use anyhow::Result;
use burn::tensor::Tensor;
use burn::tensor::activation::log_softmax;

/// One-step actor-critic, with or without traces (the runs' settings say): an update per
/// step of the N envs.
#[derive(Default)]
pub struct ActorCritic {
    /// The policy's outputs on the step's states, with the graph (the forward that sampled
    /// is the one the actor loss uses), and on the host.
    logits: Option<(Tensor<3>, Vec<f32>)>,
}

impl Update for ActorCritic {
    fn horizon(&self) -> Horizon {
        Horizon::Step
    }

    fn inference(&self, _: &Cohort) -> Option<CohortInference> {
        None
    }

    fn act(&mut self, cohort: &Cohort, input: Vec<f32>, envs: usize) -> Vec<f32> {
        let states = tensor3(input, cohort.runs(), envs, cohort.obs_dim, &cohort.device);
        let logits = cohort.policy.forward(states);
        let host = to_host(logits.clone());
        self.logits = Some((logits, host.clone()));
        host
    }

    /// v̂(S) and v̂(S′) of every env in one forward over the stacked pairs, each
    /// transition's output gradients on the host, one backward, one step of each run.
    fn update(
        &mut self,
        cohort: &mut Cohort,
        batches: &mut [Option<Batch>],
        runs: &mut [RunParts],
    ) -> Vec<Result<RunReport>> {
        let (logits, mut host_logits) = self.logits.take().expect("the step's forward came first");
        let [r_len, n_envs, actions] = logits.dims();
        // Masked actions: their logits as sampling saw them (no gradient reaches them).
        for (k, batch) in batches.iter().enumerate() {
            let Some(b) = batch else { continue };
            for row in 0..b.rows() {
                if let Some(mask) = b.mask_of(row, actions) {
                    let at = k * n_envs + b.envs[row];
                    mask_logits(&mut host_logits[at * actions..(at + 1) * actions], mask);
                }
            }
        }
        let (obs_dim, device) = (cohort.obs_dim, cohort.device.clone());
        let log_std_dim = cohort.head.log_std_param().unwrap_or(0);
        let log_std = cohort.policy.log_std_host();
        let rows = |k: usize| {
            batches[k]
                .iter()
                .flat_map(move |b| (0..b.rows()).map(move |r| (b, r)))
        };
        let mut pairs = vec![0.0f32; r_len * n_envs * 2 * obs_dim];
        for k in 0..r_len {
            for (b, row) in rows(k) {
                let at = (k * n_envs + b.envs[row]) * 2 * obs_dim;
                pairs[at..at + obs_dim].copy_from_slice(&b.states[row * obs_dim..][..obs_dim]);
                pairs[at + obs_dim..at + 2 * obs_dim]
                    .copy_from_slice(&b.next_states[row * obs_dim..][..obs_dim]);
            }
        }
        let values = cohort
            .value
            .forward(tensor3(pairs, r_len, 2 * n_envs, obs_dim, &device));
        let host_values = to_host(values.clone());
        let mut g_logits = vec![0.0f32; r_len * n_envs * actions];
        let mut g_log_std = vec![0.0f32; r_len * log_std_dim];
        let mut g_values = vec![0.0f32; r_len * n_envs * 2];
        let mut sums = vec![Vec::new(); r_len];
        // actor-critic-traces: each run's traced steps, in env order.
        let mut traced: Vec<Vec<Traced>> = vec![Vec::new(); r_len];
        for k in 0..r_len {
            let s = cohort.settings[k];
            let param = &log_std[k * log_std_dim..(k + 1) * log_std_dim];
            for (b, row) in rows(k) {
                let (i, at) = (b.envs[row], k * n_envs + b.envs[row]);
                let actor_weight = match s.textbook.actor_critic_discount_i {
                    true => runs[k].learning[i].i_factor,
                    false => 1.0,
                };
                let t = Transition {
                    values: [host_values[2 * at], host_values[2 * at + 1]],
                    reward: b.rewards[row],
                    bootstrap: if b.terminated[row] { 0.0 } else { s.gamma },
                    actor_weight,
                    entropy_coef: s.entropy_coef,
                };
                let out = &host_logits[at * actions..(at + 1) * actions];
                let sampled = sampled_of(b, row);
                let (gl, gs, gv, step_sums) = match &cohort.head {
                    PolicyHead::Gaussian(g) => {
                        gaussian_output_gradients(g, out, param, &sampled.raw, &t)
                    }
                    PolicyHead::Categorical { .. } => {
                        let (gl, gv, sums) = output_gradients(out, b.actions[row], &t);
                        (gl, Vec::new(), gv, sums)
                    }
                    PolicyHead::MultiCategorical { .. } => {
                        unreachable!("Agent::for_shape refuses multi-discrete actions here")
                    }
                };
                let (gl, gs) = match s.traces {
                    None => {
                        g_values[2 * at..2 * at + 2].copy_from_slice(&gv);
                        (gl, gs)
                    }
                    Some((lambda_actor, lambda_critic)) => {
                        // The surrogate's gradient is ∇(I ln π(A|S)) and ∇v̂(S): what the
                        // traces accumulate (the δ-weighted step is taken from them below).
                        g_values[2 * at] = 1.0;
                        let decay = |l: f64| (s.gamma * l) as f32;
                        let (gl, gs) =
                            log_prob_gradients(&cohort.head, out, param, &sampled, actor_weight);
                        traced[k].push(Traced {
                            env: i,
                            delta: -gv[0],
                            decays: [decay(lambda_actor), decay(lambda_critic)],
                            log_std: gs.clone(),
                        });
                        (gl, gs)
                    }
                };
                g_logits[at * actions..(at + 1) * actions].copy_from_slice(&gl);
                add_into(&mut g_log_std[k * log_std_dim..], &gs);
                sums[k].push((i, b.ended[row], step_sums));
            }
        }
        let stepping: Vec<bool> = batches.iter().map(Option::is_some).collect();
        if traced.iter().any(|t| !t.is_empty()) {
            let outputs = Outputs {
                logits,
                values,
                g_logits,
                g_values,
            };
            step_with_traces(cohort, batches, runs, &traced, outputs, &stepping);
        } else {
            let loss = (logits * tensor3(g_logits, r_len, n_envs, actions, &device)).sum()
                + (values * tensor3(g_values, r_len, 2 * n_envs, 1, &device)).sum();
            let log_std_grad = (log_std_dim > 0).then_some(g_log_std);
            cohort.step_networks_with(loss, &stepping, log_std_grad, None);
        }
        sums.into_iter()
            .enumerate()
            .map(|(k, steps)| {
                let s = &cohort.settings[k];
                let mut ended = vec![None; n_envs];
                for (i, episode_ended, step_sums) in steps {
                    let learning = &mut runs[k].learning[i];
                    learning.diagnostics.update(
                        &step_sums,
                        cohort.actor_opt.last_grad_norm(k),
                        cohort.critic_opt.last_grad_norm(k),
                    );
                    learning.i_factor *= s.gamma;
                    if episode_ended {
                        let d = &learning.diagnostics;
                        ended[i] = Some(d.finish(s.actor_lr, s.critic_lr, s.entropy_coef));
                    }
                }
                Ok(RunReport { ended, last: None })
            })
            .collect()
    }
}

/// One traced step of actor-critic-traces: its env, δ, decays γλ_θ and γλ_w, and the
/// gradient of I ln π(A|S) with respect to the log σ vector (where the policy has one).
#[derive(Debug, Clone)]
struct Traced {
    env: usize,
    delta: f32,
    decays: [f32; 2],
    log_std: Vec<f32>,
}

/// A step's forwards with the graph, `[R, N, outputs]` and `[R, 2N, 1]` (each env's v̂(S),
/// v̂(S′)), and the surrogate's gradients with respect to them.
struct Outputs {
    logits: Tensor<3>,
    values: Tensor<3>,
    g_logits: Vec<f32>,
    g_values: Vec<f32>,
}

/// The step of actor-critic-traces (§13.6): each env's traces z_i ← γλ z_i + ∇_i (of
/// I ln π(A_i|S_i) and of v̂(S_i)), then one optimiser step of each run on Σ_i −δ_i z_i (in
/// env order). Each env's ∇_i needs a backward of its own: every env but the last gets one
/// (on a forward of its own states); the last takes the step's (the full forward, its
/// gradients masked to that env) — so one env is exactly one backward, as it always was.
fn step_with_traces(
    cohort: &mut Cohort,
    batches: &[Option<Batch>],
    runs: &mut [RunParts],
    traced: &[Vec<Traced>],
    out: Outputs,
    stepping: &[bool],
) {
    let [r_len, n_envs, actions] = out.logits.dims();
    let (obs_dim, device) = (cohort.obs_dim, cohort.device.clone());
    let log_std_dim = cohort.head.log_std_param().unwrap_or(0);
    let last = n_envs - 1;
    // What env `env`'s backward takes: its rows of the surrogate's gradients, its log σ's.
    let of_env = |env: usize| {
        let mut g_logits = vec![0.0f32; r_len * actions];
        let mut g_values = vec![0.0f32; r_len * 2];
        let mut g_log_std = vec![0.0f32; r_len * log_std_dim];
        for (k, t) in traced.iter().enumerate() {
            let at = k * n_envs + env;
            g_logits[k * actions..(k + 1) * actions]
                .copy_from_slice(&out.g_logits[at * actions..(at + 1) * actions]);
            g_values[2 * k..2 * k + 2].copy_from_slice(&out.g_values[2 * at..2 * at + 2]);
            if let Some(t) = t.iter().find(|t| t.env == env) {
                g_log_std[k * log_std_dim..(k + 1) * log_std_dim].copy_from_slice(&t.log_std);
            }
        }
        (g_logits, g_values, (log_std_dim > 0).then_some(g_log_std))
    };
    let mut host: Vec<Option<[Vec<Vec<f32>>; 2]>> = vec![None; n_envs];
    for (env, slot) in host.iter_mut().enumerate().take(last) {
        if !traced.iter().flatten().any(|t| t.env == env) {
            continue;
        }
        let mut states = vec![0.0f32; r_len * obs_dim];
        let mut pairs = vec![0.0f32; r_len * 2 * obs_dim];
        for (k, b) in batches.iter().enumerate() {
            let Some(b) = b else { continue };
            for row in b.rows_of(env) {
                let s = &b.states[row * obs_dim..(row + 1) * obs_dim];
                states[k * obs_dim..(k + 1) * obs_dim].copy_from_slice(s);
                pairs[2 * k * obs_dim..(2 * k + 1) * obs_dim].copy_from_slice(s);
                pairs[(2 * k + 1) * obs_dim..(2 * k + 2) * obs_dim]
                    .copy_from_slice(&b.next_states[row * obs_dim..(row + 1) * obs_dim]);
            }
        }
        let (g_logits, g_values, g_log_std) = of_env(env);
        let logits = cohort
            .policy
            .forward(tensor3(states, r_len, 1, obs_dim, &device));
        let values = cohort
            .value
            .forward(tensor3(pairs, r_len, 2, obs_dim, &device));
        let loss = (logits * tensor3(g_logits, r_len, 1, actions, &device)).sum()
            + (values * tensor3(g_values, r_len, 2, 1, &device)).sum();
        *slot = Some(cohort.host_gradients(loss, g_log_std));
    }
    let g_log_std = of_env(last).2;
    let (mut g_logits, mut g_values) = (out.g_logits, out.g_values);
    if n_envs > 1 {
        // The last env's rows only.
        for (at, (l, v)) in g_logits
            .chunks_mut(actions)
            .zip(g_values.chunks_mut(2))
            .enumerate()
        {
            if at % n_envs != last {
                l.fill(0.0);
                v.fill(0.0);
            }
        }
    }
    let loss = (out.logits * tensor3(g_logits, r_len, n_envs, actions, &device)).sum()
        + (out.values * tensor3(g_values, r_len, 2 * n_envs, 1, &device)).sum();
    let mut with_traces = |actor: bool, grads: &mut [Vec<f32>]| {
        let net = usize::from(!actor);
        for (k, (run, steps)) in runs.iter_mut().zip(traced).enumerate() {
            let mut total: Option<Vec<Vec<f32>>> = None;
            for t in steps {
                let z = &mut run.learning[t.env].traces[net];
                let term = match &host[t.env] {
                    None => {
                        accumulate_traces(z, grads, k, r_len, t.decays[net], t.delta);
                        if steps.len() == 1 {
                            continue;
                        }
                        run_chunks(grads, k, r_len)
                    }
                    Some(host) => {
                        let mut g = host[net].clone();
                        accumulate_traces(z, &mut g, k, r_len, t.decays[net], t.delta);
                        run_chunks(&g, k, r_len)
                    }
                };
                match &mut total {
                    None => total = Some(term),
                    Some(sum) => sum.iter_mut().zip(&term).for_each(|(s, x)| add_into(s, x)),
                }
            }
            if let Some(total) = total {
                for (g, chunk) in grads.iter_mut().zip(total) {
                    let n = chunk.len();
                    g[k * n..(k + 1) * n].copy_from_slice(&chunk);
                }
            }
        }
    };
    cohort.step_networks_with(loss, stepping, g_log_std, Some(&mut with_traces));
}

/// Run `run`'s chunk of every parameter's gradient (each parameter's runs in equal
/// consecutive chunks).
fn run_chunks(grads: &[Vec<f32>], run: usize, runs: usize) -> Vec<Vec<f32>> {
    grads
        .iter()
        .map(|g| {
            let n = g.len() / runs;
            g[run * n..(run + 1) * n].to_vec()
        })
        .collect()
}

/// Row `row`'s action as it was sampled (its ln π is not needed here).
fn sampled_of(b: &Batch, row: usize) -> Sampled {
    match b.actions.get(row) {
        Some(&a) => Sampled {
            action: Action::Discrete(a),
            raw: Vec::new(),
            log_prob: 0.0,
        },
        None => {
            let dim = b.raw.len() / b.rows();
            Sampled {
                action: Action::Box(Vec::new()),
                raw: b.raw[row * dim..(row + 1) * dim].to_vec(),
                log_prob: 0.0,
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
        (PolicyHead::Categorical { .. } | PolicyHead::MultiCategorical { .. }, _) => {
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
