//! Proximal policy optimisation with the clipped surrogate objective (Schulman et al.
//! 2017), over the R runs of a cohort, in CleanRL's and SB3's form.
//!
//! Each run collects a rollout of `n_steps` from each of its `n_envs` envs
//! ([`rollout`](super::rollout)) with GAE(λ) advantages ([`advantage`](super::advantage)).
//! Then `epochs` passes over it, each in `minibatches` minibatches of a fresh shuffle (drawn
//! from the run's action stream). On a minibatch, with r_t = π(A_t|S_t) / π_old(A_t|S_t) and
//! Â_t standardised over the minibatch (`normalize_advantages`, default on):
//! actor: −mean_t min(r_t Â_t, clip(r_t, 1 − ε, 1 + ε) Â_t) − β mean_t H(π(·|S_t));
//! critic: ½ mean_t (v̂(S_t) − Ĝ_t)², or with `clip_range_value` c the larger of that and
//! ½ (v̂_old + clip(v̂ − v̂_old, −c, c) − Ĝ_t)². Each network steps on its own optimiser.

use super::advantage::estimate;
use super::batch::{Batch, Horizon, RunParts, RunReport, Update};
use super::learner::Cohort;
use super::minibatch::{Minibatch, reports, update_sums};
use crate::config::RolloutSettings;
use crate::nets::to_host;
use crate::rng::PgrlRng;
use anyhow::Result;
use rand::RngExt;

/// A uniform shuffle of `0..n` (Fisher–Yates from the back).
pub fn permutation(n: usize, rng: &mut PgrlRng) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.random_range(0..=i);
        p.swap(i, j);
    }
    p
}

/// PPO with its rollout settings.
pub struct Ppo(pub RolloutSettings);

impl Update for Ppo {
    fn horizon(&self) -> Horizon {
        Horizon::Steps(self.0.n_steps)
    }

    fn update(
        &mut self,
        cohort: &mut Cohort,
        batches: &mut [Option<Batch>],
        runs: &mut [RunParts],
    ) -> Vec<Result<RunReport>> {
        estimate(cohort, batches, self.0.n_envs, self.0.lambda);
        let mut rngs: Vec<&mut PgrlRng> = runs.iter_mut().map(|r| &mut r.rng).collect();
        let sums = update(cohort, batches, &mut rngs, &self.0);
        reports(cohort, &sums)
    }
}

/// The PPO update of every run with a batch (see the module docs).
fn update(
    cohort: &mut Cohort,
    batches: &[Option<Batch>],
    rngs: &mut [&mut PgrlRng],
    settings: &RolloutSettings,
) -> Vec<super::minibatch::UpdateSums> {
    let rows = settings.n_steps * settings.n_envs;
    let size = rows / settings.minibatches;
    let clip = settings.clip_range.expect("a ppo config has a clip range");
    let mut sums = update_sums(batches);
    for s in &mut sums {
        (s.approx_kl, s.clip_fraction) = (Some(0.0), Some(0.0));
    }
    // Recurrent networks learn from whole env sequences: a minibatch is M = N / minibatches
    // envs of the rollout, every step of each.
    let sequences = cohort.state_sizes() != [0, 0];
    let (units, per_minibatch) = if sequences {
        (settings.n_envs, settings.n_envs / settings.minibatches)
    } else {
        (rows, size)
    };
    for _ in 0..settings.epochs {
        let orders: Vec<Vec<usize>> = batches
            .iter()
            .zip(rngs.iter_mut())
            .map(|(b, rng)| match b {
                Some(_) => permutation(units, rng),
                None => (0..units).collect(),
            })
            .collect();
        for m in 0..settings.minibatches {
            let picked: Vec<Vec<usize>> = orders
                .iter()
                .map(|o| o[m * per_minibatch..(m + 1) * per_minibatch].to_vec())
                .collect();
            let normalize = settings.normalize_advantages;
            let mb = if sequences {
                Minibatch::gather_sequences(cohort, batches, &picked, settings.n_envs, normalize)
            } else {
                Minibatch::gather(cohort, batches, &picked, normalize)
            };
            let out = mb.forward(cohort);
            let log_ratio = out.log_probs - mb.old_log_probs.clone();
            let host_log_ratio = to_host(log_ratio.clone());
            for (k, s) in sums.iter_mut().enumerate().filter(|(k, _)| mb.stepping[*k]) {
                let rows = &host_log_ratio[k * size..(k + 1) * size];
                let (kl, clipped) = rows.iter().fold((0.0, 0usize), |(kl, n), &lr| {
                    let r = f64::from(lr).exp();
                    (
                        kl + (r - 1.0) - f64::from(lr),
                        n + usize::from((r - 1.0).abs() > clip),
                    )
                });
                *s.approx_kl.as_mut().expect("set above") += kl / size as f64;
                *s.clip_fraction.as_mut().expect("set above") += clipped as f64 / size as f64;
            }
            let ratio = log_ratio.exp();
            let surrogate = mb.advantages.clone() * ratio.clone();
            let clipped = mb.advantages.clone() * ratio.clamp(1.0 - clip, 1.0 + clip);
            let actor_loss = surrogate.min_pair(clipped).mean_dim(1).neg();
            let critic_loss = mb.value_loss(out.values, settings.clip_range_value);
            mb.step(
                cohort,
                actor_loss,
                critic_loss,
                out.entropy,
                out.action_std,
                &mut sums,
            );
        }
    }
    sums
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permutation_is_a_shuffle_of_all_rows() {
        let mut rng = crate::rng::stream(3, 1);
        let p = permutation(100, &mut rng);
        let mut sorted = p.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..100).collect::<Vec<_>>());
        assert_ne!(p, sorted);
    }
}
