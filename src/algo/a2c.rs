//! Synchronous advantage actor-critic (A2C; Mnih et al. 2016 in SB3's synchronous form),
//! over the R runs of a cohort.
//!
//! Each run collects a rollout of `n_steps` from each of its `n_envs` envs
//! ([`rollout`](super::rollout)); the advantages Â_t are n-step (default) or GAE(λ)
//! ([`advantage`](super::advantage)). One update per rollout, on all its rows:
//! actor: −mean_t Â_t ln π(A_t|S_t) − β mean_t H(π(·|S_t)); critic: ½ mean_t (v̂(S_t) − Ĝ_t)²
//! with Ĝ_t = Â_t + v̂_old(S_t) — each on its own optimiser (the losses share no parameter).

use super::Cohort;
use super::minibatch::{Minibatch, UpdateSums, update_sums};
use super::rollout::Batch;
use crate::config::RolloutSettings;
use crate::rng::PgrlRng;

/// One A2C update of every run with a batch (see the module docs).
pub fn update(
    cohort: &mut Cohort,
    batches: &[Option<Batch>],
    _rngs: &mut [PgrlRng],
    settings: &RolloutSettings,
) -> Vec<UpdateSums> {
    let rows = settings.n_steps * settings.n_envs;
    let all: Vec<Vec<usize>> = batches.iter().map(|_| (0..rows).collect()).collect();
    let mb = Minibatch::gather(cohort, batches, &all, settings.normalize_advantages);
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
    sums
}
