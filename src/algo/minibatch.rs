//! What A2C's and PPO's updates share: the rows of a minibatch of every run of a cohort as
//! tensors `[R, B, ·]`, the networks' outputs on them, one optimiser step on the runs'
//! summed losses, and the update's diagnostics.
//!
//! Each run's loss is a mean over its own B rows; the cohort's loss is their sum, so each
//! run's parameter slice gets exactly its own loss's gradient (no parameter is shared), and
//! the actor's and the critic's optimisers step separately on their own networks' slices.

use super::advantage::episode_starts;
use super::batch::{Batch, RunReport};
use super::distribution::{
    MASKED_LOGIT, PolicyHead, categorical_log_probs, gaussian_entropy, gaussian_log_prob,
    squash_correction,
};
use super::learner::Cohort;
use crate::diagnostics::EpisodeDiagnostics;
use crate::nets::{tensor3, to_host};
use crate::recurrent::{Resets, state_tensor};
use burn::tensor::{Bool, Tensor, TensorData};

/// One minibatch of every run of the cohort (zero rows for a run without a batch).
pub struct Minibatch {
    pub states: Tensor<3>,
    /// The actions taken, `[R, B, ·]`: one-hot rows for a categorical policy, the samples u
    /// for a Gaussian.
    pub taken: Tensor<3>,
    /// ln π_old(A|S), Â (standardised per run where asked), value targets and v̂_old, `[R, B]`.
    pub old_log_probs: Tensor<2>,
    pub advantages: Tensor<2>,
    pub targets: Tensor<2>,
    pub old_values: Tensor<2>,
    /// 1 for a run with a batch, 0 for one without, `[R, 1]`.
    pub mask: Tensor<2>,
    /// Each run's entropy coefficient β, `[R, 1]`.
    pub entropy_coefs: Tensor<2>,
    /// A tanh-squashed Gaussian's change-of-variables term of each row, `[R, B]`.
    pub squash_correction: Option<Tensor<2>>,
    /// The runs that have a batch (their optimisers step).
    pub stepping: Vec<bool>,
    /// Mean |Â| of each run's rows (before standardisation).
    pub abs_advantage: Vec<f64>,
    /// Recurrent networks: the rows are whole env sequences, replayed from these states.
    pub sequences: Option<Sequences>,
    /// The actions each row's mask did not allow, `[R, B, outputs]`, where any run's batch
    /// has masks.
    pub masked: Option<Tensor<3, Bool>>,
}

/// What recurrent networks replay a minibatch of whole env sequences from: M envs of each
/// run, their T steps step-major (row t·M + j).
pub struct Sequences {
    /// The states at the rollout's start, `[R, M, S]`, of the policy and the value (where
    /// each is recurrent).
    pub policy: Option<Tensor<3>>,
    pub value: Option<Tensor<3>>,
    /// Where the envs' episodes start inside the rollout.
    pub resets: Option<Resets>,
    pub envs: usize,
}

/// The networks' outputs on a minibatch, `[R, B]` each.
pub struct Outputs {
    /// ln π(A|S) of the actions taken.
    pub log_probs: Tensor<2>,
    /// H(π(·|S)) of each row.
    pub entropy: Tensor<2>,
    pub values: Tensor<2>,
    /// A Gaussian policy's mean σ (over rows and components) of each run, `[R, 1]`.
    pub action_std: Option<Tensor<2>>,
}

fn rows_of<T: Copy>(xs: &[T], width: usize, rows: &[usize], out: &mut Vec<T>) {
    for &r in rows {
        out.extend_from_slice(&xs[r * width..(r + 1) * width]);
    }
}

impl Minibatch {
    /// Rows `rows[k]` of run k's batch, for every run (the same count B for each).
    pub fn gather(
        cohort: &Cohort,
        batches: &[Option<Batch>],
        rows: &[Vec<usize>],
        normalize_advantages: bool,
    ) -> Self {
        let (r_len, obs_dim) = (cohort.runs(), cohort.obs_dim);
        let width = match &cohort.head {
            PolicyHead::Gaussian(g) => g.dim,
            head => head.outputs(),
        };
        let components = cohort.head.components();
        let per_row = cohort.head.action_width();
        let any_mask = batches.iter().flatten().any(|b| !b.masks.is_empty());
        let b = rows.iter().map(Vec::len).max().unwrap_or(0);
        let mut masked = Vec::with_capacity(if any_mask { r_len * b * width } else { 0 });
        let device = &cohort.device;
        let mut states = Vec::with_capacity(r_len * b * obs_dim);
        let mut taken = vec![0.0f32; r_len * b * width];
        let (mut old_lp, mut adv, mut targets, mut old_v) = (
            Vec::with_capacity(r_len * b),
            Vec::with_capacity(r_len * b),
            Vec::with_capacity(r_len * b),
            Vec::with_capacity(r_len * b),
        );
        let mut abs_advantage = vec![0.0; r_len];
        let squash = cohort.head.gaussian().is_some_and(|g| g.squash);
        let mut corrections = Vec::with_capacity(if squash { r_len * b } else { 0 });
        for (k, batch) in batches.iter().enumerate() {
            if any_mask {
                let at = masked.len();
                masked.resize(at + b * width, false);
                if let Some(batch) = batch.as_ref().filter(|b| !b.masks.is_empty()) {
                    for (j, &r) in rows[k].iter().enumerate() {
                        let row = batch.mask_of(r, width).expect("the batch has masks");
                        for (m, &allowed) in masked[at + j * width..].iter_mut().zip(row) {
                            *m = !allowed;
                        }
                    }
                }
            }
            let Some(batch) = batch else {
                states.resize(states.len() + b * obs_dim, 0.0);
                for column in [&mut old_lp, &mut adv, &mut targets, &mut old_v] {
                    column.resize(column.len() + b, 0.0);
                }
                if squash {
                    corrections.resize(corrections.len() + b, 0.0);
                }
                continue;
            };
            let rows = &rows[k];
            rows_of(&batch.states, obs_dim, rows, &mut states);
            for (j, &r) in rows.iter().enumerate() {
                let at = (k * b + j) * width;
                if batch.raw.is_empty() {
                    let mut offset = at;
                    for (c, &n) in components.iter().enumerate() {
                        taken[offset + batch.actions[r * per_row + c]] = 1.0;
                        offset += n;
                    }
                } else {
                    let raw = &batch.raw[r * width..(r + 1) * width];
                    taken[at..at + width].copy_from_slice(raw);
                    if squash {
                        corrections.push(squash_correction(raw));
                    }
                }
            }
            rows_of(&batch.log_probs, 1, rows, &mut old_lp);
            rows_of(&batch.targets, 1, rows, &mut targets);
            rows_of(&batch.values, 1, rows, &mut old_v);
            let first = adv.len();
            rows_of(&batch.advantages, 1, rows, &mut adv);
            let mine = &mut adv[first..];
            abs_advantage[k] = mine.iter().map(|a| f64::from(a.abs())).sum::<f64>() / b as f64;
            if normalize_advantages {
                standardize(mine);
            }
        }
        let stepping: Vec<bool> = batches.iter().map(Option::is_some).collect();
        let column = |v: Vec<f32>| tensor3(v, r_len, b, 1, device).reshape([r_len, b]);
        let per_run = |v: Vec<f32>| tensor3(v, r_len, 1, 1, device).reshape([r_len, 1]);
        Self {
            states: tensor3(states, r_len, b, obs_dim, device),
            taken: tensor3(taken, r_len, b, width, device),
            old_log_probs: column(old_lp),
            advantages: column(adv),
            targets: column(targets),
            old_values: column(old_v),
            squash_correction: squash.then(|| column(corrections)),
            mask: per_run(stepping.iter().map(|&s| f32::from(u8::from(s))).collect()),
            entropy_coefs: per_run(
                cohort
                    .settings
                    .iter()
                    .map(|s| s.entropy_coef as f32)
                    .collect(),
            ),
            stepping,
            abs_advantage,
            sequences: None,
            masked: any_mask
                .then(|| Tensor::from_data(TensorData::new(masked, [r_len, b, width]), device)),
        }
    }

    /// Envs `envs[k]` of run k's rollout of `n_envs` envs, every step of each, for
    /// recurrent networks (the same count M for each run).
    pub fn gather_sequences(
        cohort: &Cohort,
        batches: &[Option<Batch>],
        envs: &[Vec<usize>],
        n_envs: usize,
        normalize_advantages: bool,
    ) -> Self {
        let steps = batches.iter().flatten().map(Batch::rows).max().unwrap_or(0) / n_envs;
        let rows: Vec<Vec<usize>> = envs
            .iter()
            .map(|e| {
                (0..steps)
                    .flat_map(|t| e.iter().map(move |&i| t * n_envs + i))
                    .collect()
            })
            .collect();
        let mut mb = Self::gather(cohort, batches, &rows, normalize_advantages);
        let m = envs.iter().map(Vec::len).max().unwrap_or(0);
        let device = &cohort.device;
        let [policy_size, value_size] = cohort.state_sizes();
        let states = |size: usize, of: fn(&Batch) -> &Vec<f32>| {
            (size > 0).then(|| {
                let mut values = vec![0.0f32; batches.len() * m * size];
                for (k, b) in batches.iter().enumerate() {
                    let Some(b) = b else { continue };
                    for (j, &i) in envs[k].iter().enumerate() {
                        let at = (k * m + j) * size;
                        values[at..at + size].copy_from_slice(&of(b)[i * size..(i + 1) * size]);
                    }
                }
                state_tensor(values, batches.len(), m, device)
            })
        };
        let starts: Vec<Option<Vec<bool>>> = batches
            .iter()
            .zip(&rows)
            .map(|(b, rows)| {
                b.as_ref().map(|b| {
                    let starts = episode_starts(b, n_envs);
                    rows.iter().map(|&r| starts[r]).collect()
                })
            })
            .collect();
        mb.sequences = Some(Sequences {
            policy: states(policy_size, |b| &b.policy_memory),
            value: states(value_size, |b| &b.value_memory),
            resets: Resets::new(&starts, device),
            envs: m,
        });
        mb
    }

    /// ln π(A|S), H(π(·|S)) and v̂(S) of every row (with the graph).
    pub fn forward(&self, cohort: &Cohort) -> Outputs {
        let seq = self.sequences.as_ref();
        let outputs = match seq.and_then(|s| Some((s, s.policy.clone()?))) {
            Some((s, state)) => {
                let x = self.states.clone();
                cohort
                    .policy
                    .forward_sequence(x, state, s.resets.as_ref(), s.envs)
                    .0
            }
            None => cohort.policy.forward(self.states.clone()),
        };
        let [r, b, _] = outputs.dims();
        let (log_probs, entropy, action_std) = match &cohort.head {
            PolicyHead::Categorical { .. } | PolicyHead::MultiCategorical { .. } => {
                let logits = match &self.masked {
                    Some(masked) => outputs.mask_fill(masked.clone(), MASKED_LOGIT),
                    None => outputs,
                };
                let log_probs = categorical_log_probs(logits, &cohort.head.components());
                let taken = (log_probs.clone() * self.taken.clone()).sum_dim(2);
                let entropy = (log_probs.clone().exp() * log_probs).sum_dim(2).neg();
                (taken.reshape([r, b]), entropy.reshape([r, b]), None)
            }
            PolicyHead::Gaussian(g) => {
                let mean = outputs.clone().narrow(2, 0, g.dim);
                let raw_log_std = match &cohort.policy.log_std {
                    Some(p) => p.val(),
                    None => outputs.narrow(2, g.dim, g.dim),
                };
                let log_std = raw_log_std.clamp(g.log_std_min, g.log_std_max);
                let std = log_std.clone().detach().exp().mean_dim(2).mean_dim(1);
                (
                    gaussian_log_prob(
                        mean,
                        log_std.clone(),
                        self.taken.clone(),
                        self.squash_correction.clone(),
                    ),
                    gaussian_entropy(log_std, b),
                    Some(std.reshape([r, 1])),
                )
            }
        };
        let values = match seq.and_then(|s| Some((s, s.value.clone()?))) {
            Some((s, state)) => {
                let x = self.states.clone();
                cohort
                    .value
                    .forward_sequence(x, state, s.resets.as_ref(), s.envs)
                    .0
            }
            None => cohort.value.forward(self.states.clone()),
        };
        Outputs {
            log_probs,
            entropy,
            values: values.reshape([r, b]),
            action_std,
        }
    }

    /// ½ mean (v̂(S) − target)² of each run, `[R, 1]`; with `clip` (PPO's value clipping)
    /// the larger of that and the loss of v̂ clipped to within `clip` of v̂_old.
    pub fn value_loss(&self, values: Tensor<2>, clip: Option<f64>) -> Tensor<2> {
        let unclipped = (values.clone() - self.targets.clone()).square();
        let squared = match clip {
            None => unclipped,
            Some(c) => {
                let old = self.old_values.clone();
                let clipped = old.clone() + (values - old).clamp(-c, c);
                unclipped.max_pair((clipped - self.targets.clone()).square())
            }
        };
        squared.mean_dim(1).mul_scalar(0.5)
    }

    /// One optimiser step of each run with a batch on Σ_runs (actor + critic loss), both
    /// `[R, 1]` (the actor's without its entropy bonus, which is added here: −β·mean H);
    /// adds the step's figures to `sums`.
    pub fn step(
        &self,
        cohort: &mut Cohort,
        actor_loss: Tensor<2>,
        critic_loss: Tensor<2>,
        entropy: Tensor<2>,
        action_std: Option<Tensor<2>>,
        sums: &mut [UpdateSums],
    ) {
        let action_std = action_std.map(to_host);
        let mean_entropy = entropy.mean_dim(1);
        let actor = actor_loss - mean_entropy.clone() * self.entropy_coefs.clone();
        let host = |t: &Tensor<2>| to_host(t.clone());
        let (a, c, h) = (host(&actor), host(&critic_loss), host(&mean_entropy));
        let loss = ((actor + critic_loss) * self.mask.clone()).sum();
        cohort.step_networks(loss, &self.stepping);
        for (k, s) in sums.iter_mut().enumerate() {
            if !self.stepping[k] {
                continue;
            }
            s.steps += 1;
            s.actor_loss += f64::from(a[k]);
            s.critic_loss += f64::from(c[k]);
            s.entropy += f64::from(h[k]);
            s.abs_advantage += self.abs_advantage[k];
            s.actor_grad_norm += cohort.actor_opt.last_grad_norm(k);
            s.critic_grad_norm += cohort.critic_opt.last_grad_norm(k);
            if let Some(std) = &action_std {
                *s.action_std.get_or_insert(0.0) += f64::from(std[k]);
            }
        }
    }
}

/// 1 − Var(targets − values) / Var(targets) (SB3's `explained_variance`; NaN-free: 0 when
/// the targets do not vary).
pub fn explained_variance(values: &[f32], targets: &[f32]) -> f64 {
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let xs: Vec<f64> = xs.collect();
        let n = xs.len().max(1) as f64;
        let mean = xs.iter().sum::<f64>() / n;
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n
    };
    let of_targets = var(&mut targets.iter().map(|&t| f64::from(t)));
    if of_targets == 0.0 {
        return 0.0;
    }
    let residual = var(&mut targets
        .iter()
        .zip(values)
        .map(|(&t, &v)| f64::from(t) - f64::from(v)));
    1.0 - residual / of_targets
}

/// The summed figures of a fresh update of each run: the explained variance of its batch.
pub fn update_sums(batches: &[Option<Batch>]) -> Vec<UpdateSums> {
    batches
        .iter()
        .map(|b| UpdateSums {
            explained_variance: b
                .as_ref()
                .map_or(0.0, |b| explained_variance(&b.values, &b.targets)),
            ..UpdateSums::default()
        })
        .collect()
}

/// Each run's report: its update's diagnostics, with the rates in force.
pub fn reports(cohort: &Cohort, sums: &[UpdateSums]) -> Vec<anyhow::Result<RunReport>> {
    sums.iter()
        .zip(&cohort.settings)
        .map(|(s, settings)| {
            Ok(RunReport {
                ended: Vec::new(),
                last: Some(s.finish(settings)),
            })
        })
        .collect()
}

/// Standardises values in place: (x − mean) / (std + 1e-8), with the unbiased std
/// (PyTorch's `std()`, as SB3 and CleanRL use it); a single value is only centred.
pub fn standardize(xs: &mut [f32]) {
    let n = xs.len();
    if n == 0 {
        return;
    }
    let mean = xs.iter().map(|&x| f64::from(x)).sum::<f64>() / n as f64;
    let var = if n > 1 {
        xs.iter()
            .map(|&x| (f64::from(x) - mean).powi(2))
            .sum::<f64>()
            / (n - 1) as f64
    } else {
        0.0
    };
    let scale = 1.0 / (var.sqrt() + 1e-8);
    for x in xs {
        *x = ((f64::from(*x) - mean) * scale) as f32;
    }
}

/// One run's update figures, summed over its optimiser steps.
#[derive(Debug, Clone, Copy, Default)]
pub struct UpdateSums {
    pub steps: usize,
    /// PPO's ratio figures (summed per step), where the update has a ratio.
    pub approx_kl: Option<f64>,
    pub clip_fraction: Option<f64>,
    /// Of the update's whole rollout.
    pub explained_variance: f64,
    pub actor_loss: f64,
    pub critic_loss: f64,
    pub entropy: f64,
    pub abs_advantage: f64,
    pub actor_grad_norm: f64,
    pub critic_grad_norm: f64,
    /// A Gaussian policy's mean σ (summed per step).
    pub action_std: Option<f64>,
}

impl UpdateSums {
    /// The update's diagnostics (means over its steps), with the run's rates in force.
    pub fn finish(&self, settings: &super::settings::AgentSettings) -> EpisodeDiagnostics {
        let mean = |v: f64| v / self.steps.max(1) as f64;
        EpisodeDiagnostics {
            entropy: mean(self.entropy),
            actor_loss: mean(self.actor_loss),
            critic_loss: mean(self.critic_loss),
            abs_td_error: mean(self.abs_advantage),
            actor_grad_norm: mean(self.actor_grad_norm),
            critic_grad_norm: mean(self.critic_grad_norm),
            actor_lr: settings.actor_lr,
            critic_lr: settings.critic_lr,
            entropy_coef: settings.entropy_coef,
            approx_kl: self.approx_kl.map(mean),
            clip_fraction: self.clip_fraction.map(mean),
            explained_variance: Some(self.explained_variance),
            action_std: self.action_std.map(mean),
        }
    }
}
