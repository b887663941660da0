//! Synchronous advantage actor-critic (A2C; Mnih et al. 2016 in SB3's synchronous form),
//! over the R runs of a cohort.
//!
//! Each run collects a rollout of `n_steps` from each of its `n_envs` envs
//! ([`rollout`](super::rollout)); the advantages Â_t are n-step (default) or GAE(λ)
//! ([`advantage`](super::advantage)). One update per rollout, on all its rows:
//! actor: −mean_t Â_t ln π(A_t|S_t) − β mean_t H(π(·|S_t)); critic: ½ mean_t (v̂(S_t) − Ĝ_t)²
//! with Ĝ_t = Â_t + v̂_old(S_t) — each on its own optimiser (the losses share no parameter).

use super::advantage::estimate;
use super::batch::{Batch, Horizon, RunParts, RunReport, Update};
use super::learner::Cohort;
use super::minibatch::{Minibatch, reports, update_sums};
use crate::config::RolloutSettings;
use anyhow::Result;

/// A2C with its rollout settings.
pub struct A2c(pub RolloutSettings);

impl Update for A2c {
    fn horizon(&self) -> Horizon {
        Horizon::Steps(self.0.n_steps)
    }

    fn update(
        &mut self,
        cohort: &mut Cohort,
        batches: &mut [Option<Batch>],
        _: &mut [RunParts],
    ) -> Vec<Result<RunReport>> {
        let settings = &self.0;
        estimate(cohort, batches, settings.n_envs, settings.lambda);
        let rows = settings.n_steps * settings.n_envs;
        let mb = if cohort.state_sizes() == [0, 0] {
            let all: Vec<Vec<usize>> = batches.iter().map(|_| (0..rows).collect()).collect();
            Minibatch::gather(cohort, batches, &all, settings.normalize_advantages)
        } else {
            let envs: Vec<Vec<usize>> = batches
                .iter()
                .map(|_| (0..settings.n_envs).collect())
                .collect();
            let n = settings.n_envs;
            Minibatch::gather_sequences(cohort, batches, &envs, n, settings.normalize_advantages)
        };
        let out = mb.forward(cohort);
        let actor_loss = (mb.advantages.clone() * out.log_probs).mean_dim(1).neg();
        let critic_loss = mb.value_loss(out.values, None);
        let mut sums = update_sums(batches);
        mb.step(
            cohort,
            actor_loss,
            critic_loss,
            out.entropy,
            out.action_std,
            &mut sums,
        );
        reports(cohort, &sums)
    }
}
