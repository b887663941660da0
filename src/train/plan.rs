//! The plan: which runs train together as a cohort, and which alone.

use crate::config::{Algorithm, Config, OptimizerConfig};
use crate::jobs::{Member, Task};
use std::path::PathBuf;

/// Groups the runs into tasks. Runs share a cohort where that is both faster and exactly
/// what each computes alone: one-step actor-critic (an update per step, so per-op overhead
/// dominates and a cohort shares it), A2C and PPO (stacked updates and policy forwards;
/// docs/performance.md, "Cohorts"), more runs than jobs, same shapes — split into `jobs`
/// cohorts as even as possible. REINFORCE's update is one larger product per episode whose
/// cost grows with the runs and the padding, so its runs train as cohorts of one unless the
/// config says `batched: true` (on flex a padded update rounds differently, so a cohort's
/// REINFORCE runs then depend on each other's episode lengths; docs/performance.md, "Cohorts"). `batched:
/// false` keeps every run alone. Cohorts come first (the longer tasks).
pub fn plan_tasks(
    experiments: &[(Config, PathBuf)],
    members: &[Member],
    jobs: usize,
    one_run: bool,
) -> Vec<Task> {
    let config = |m: &Member| &experiments[m.exp].0;
    let alone = |m: Member| Task { members: vec![m] };
    let mut groups: Vec<(CohortKey, Vec<Member>)> = Vec::new();
    let mut singles = Vec::new();
    for m in members {
        if config(m).batched == Some(false) || one_run {
            singles.push(alone(*m));
            continue;
        }
        let key = CohortKey::of(config(m));
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, group)) => group.push(*m),
            None => groups.push((key, vec![*m])),
        }
    }
    let mut tasks = Vec::new();
    for (_, group) in groups {
        let forced = group.iter().all(|m| config(m).batched == Some(true));
        let gains = group.iter().all(|m| {
            matches!(
                config(m).algorithm,
                Algorithm::ActorCritic | Algorithm::A2c | Algorithm::Ppo
            )
        });
        if !forced && (group.len() <= jobs || !gains) {
            tasks.extend(group.into_iter().map(alone));
            continue;
        }
        // Round-robin, not in chunks: the runs of one grid point tend to last alike (a
        // learning rate that learns makes long episodes), and a cohort costs the sum over
        // its steps of its current size, so each cohort should get its share of long runs.
        let cohorts = jobs.min(group.len());
        let mut split = vec![Vec::new(); cohorts];
        for (i, m) in group.into_iter().enumerate() {
            split[i % cohorts].push(m);
        }
        tasks.extend(split.into_iter().map(|members| Task { members }));
    }
    tasks.extend(singles);
    tasks
}

/// What runs must share to be trained in one cohort: every setting but the per-run ones.
/// The config is taken apart field by field, so a field added to [`Config`] or
/// [`OptimizerConfig`] does not compile here until it is placed on one side.
#[derive(Debug, Clone, PartialEq)]
struct CohortKey(serde_json::Value);

impl CohortKey {
    fn of(config: &Config) -> Self {
        let Config {
            // Per run.
            name: _,
            description: _,
            gamma: _,
            episodes: _,
            env_steps: _,
            runs: _,
            seed: _,
            textbook: _,
            checkpoint_every: _,
            batched: _,
            entropy_coef: _,
            entropy_decay_episodes: _,
            entropy_decay_steps: _,
            // Shared (the optimisers in part).
            env,
            algorithm,
            device,
            policy,
            value,
            actor_optimizer,
            critic_optimizer,
            traces,
            n_envs,
            n_steps,
            advantage,
            epochs,
            minibatches,
            clip_range,
            clip_range_value,
            normalize_advantages,
            normalize,
        } = config;
        let shared = |o: &OptimizerConfig| {
            let OptimizerConfig {
                kind,
                lr_warmup_episodes,
                lr_warmup_steps,
                // Per run.
                lr: _,
                beta1: _,
                beta2: _,
                epsilon: _,
                lr_decay_episodes: _,
                lr_decay_steps: _,
                lr_end: _,
                max_grad_norm: _,
            } = o;
            serde_json::json!([kind, lr_warmup_episodes, lr_warmup_steps])
        };
        Self(serde_json::json!([
            env,
            algorithm,
            device,
            policy,
            value,
            shared(actor_optimizer),
            shared(critic_optimizer),
            traces,
            n_envs,
            n_steps,
            advantage,
            epochs,
            minibatches,
            clip_range,
            clip_range_value,
            normalize_advantages,
            normalize,
        ]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sizes(config: &str, runs: usize, jobs: usize) -> Vec<usize> {
        let config = Config::load(std::path::Path::new(config)).expect("a shipped config");
        let members: Vec<Member> = (0..runs).map(|run| Member { exp: 0, run }).collect();
        let experiments = [(config, PathBuf::new())];
        let mut sizes: Vec<usize> = plan_tasks(&experiments, &members, jobs, false)
            .iter()
            .map(|t| t.members.len())
            .collect();
        sizes.sort_unstable();
        sizes
    }

    #[test]
    fn rollout_and_actor_critic_runs_share_cohorts_when_runs_outnumber_jobs() {
        for config in [
            "configs/tuned/cartpole-ppo.json",
            "configs/tuned/cartpole-a2c.json",
            "configs/cartpole-actor-critic.json",
        ] {
            assert_eq!(sizes(config, 5, 2), [2, 3], "{config}");
            assert_eq!(
                sizes(config, 2, 2),
                [1, 1],
                "{config}: as many jobs as runs"
            );
        }
        assert_eq!(sizes("configs/cartpole-reinforce.json", 5, 2), [1; 5]);
    }
}
