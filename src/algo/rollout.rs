//! The rollout driver of the algorithms that learn from fixed-length rollouts (`a2c`,
//! `ppo`): R runs × N envs per run stepped in lockstep for `n_steps`, then the advantages
//! ([`advantage`](super::advantage)), then the algorithm's `update` on each run's batch —
//! SB3's split of `collect_rollouts` from `train`.
//!
//! Each run has N envs, each on its own random stream (env i of seed s: `rng::env_stream`),
//! and samples every action from its one action stream, envs in order; an episode that ends
//! is recorded at once and its env reset, so episodes run on across rollouts. Between
//! updates a run's state is its [`RolloutState`]: what a checkpoint saves. Where an env is
//! in its episode is saved as the env's random stream before the episode's reset and the
//! actions since; resuming replays them, which rebuilds every env (each is deterministic
//! given its reset's randomness) without saving the env itself — so a run resumes exactly
//! in the middle of its episodes, whatever the env (Gymnasium's included).
//!
//! A stop lets the rollout in progress finish and update (a checkpoint follows); if it is
//! still running after `signal::EPISODE_GRACE`, the rollout is dropped and the run stays at
//! its last checkpoint, as an interrupted episode does for the other algorithms.

use super::advantage::{EnvSteps, gae};
use super::minibatch::UpdateSums;
use super::{AgentSettings, Cohort, EpisodeResult, RunEvents, drop_idle};
use super::{tensor3, to_host};
use crate::config::RolloutSettings;
use crate::diagnostics::EpisodeDiagnostics;
use crate::env::{Action, Env, act_all};
use crate::normalize::{RewardScaler, RunningMeanStd};
use crate::rng::{PgrlRng, RunRngs, env_stream};
use anyhow::{Result, bail};
use burn::module::Module;
use serde::{Deserialize, Serialize};

/// Where one env of a run is in its episode: its random stream as it was before the
/// episode's reset, and the actions taken since.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvProgress {
    pub episode_rng: PgrlRng,
    #[serde(with = "crate::replay")]
    pub actions: Vec<Action>,
}

/// What a rollout run keeps between updates (saved in its checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutState {
    pub envs: Vec<EnvProgress>,
    /// The envs' first observations have been counted in `observation_stats` (a run resumed
    /// from its first checkpoint has not reset them yet).
    pub started: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observation_stats: Option<RunningMeanStd>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_scaler: Option<RewardScaler>,
    /// Updates made.
    pub updates: u64,
    /// The last update's diagnostics: an episode records those of the update before it
    /// ended.
    pub last: EpisodeDiagnostics,
}

impl RolloutState {
    /// A run's state before its first rollout (`gaussian`: the policy records `action_std`).
    pub fn new(seed: u64, settings: &RolloutSettings, obs_dim: usize, gaussian: bool) -> Self {
        Self {
            envs: (0..settings.n_envs)
                .map(|i| EnvProgress {
                    episode_rng: env_stream(seed, i),
                    actions: Vec::new(),
                })
                .collect(),
            started: false,
            observation_stats: settings
                .normalize
                .observations
                .then(|| RunningMeanStd::new(obs_dim)),
            reward_scaler: settings.normalize.rewards.then(RewardScaler::default),
            updates: 0,
            // Before the first update: zeros in every series the algorithm records (the
            // first rollout's first step sets the entropy and σ of the initial policy).
            last: EpisodeDiagnostics {
                approx_kl: settings.clip_range.map(|_| 0.0),
                clip_fraction: settings.clip_range.map(|_| 0.0),
                explained_variance: Some(0.0),
                action_std: gaussian.then_some(0.0),
                ..EpisodeDiagnostics::default()
            },
        }
    }

    /// `obs` as the networks see it (normalised with the run's statistics, if it keeps
    /// them), written into `seen`.
    pub fn observe_into(&self, obs: &[f32], seen: &mut [f32]) {
        seen.copy_from_slice(obs);
        if let Some(stats) = &self.observation_stats {
            stats.normalize(seen);
        }
    }
}

/// One run's rollout, as an update takes it: `n_steps × n_envs` rows in step-major order
/// (row t·N + i is env i's step t).
pub struct Batch {
    /// S_t as the networks saw it, `[rows, obs_dim]`.
    pub states: Vec<f32>,
    /// A categorical policy's actions (empty for a Gaussian).
    pub actions: Vec<usize>,
    /// A Gaussian policy's samples u (before clipping or squashing), `[rows, d]` (empty for
    /// a categorical).
    pub raw: Vec<f32>,
    /// ln π_old(A_t|S_t) at collection.
    pub log_probs: Vec<f32>,
    /// v̂_old(S_t) at collection.
    pub values: Vec<f32>,
    pub advantages: Vec<f32>,
    /// The value targets Â_t + v̂_old(S_t).
    pub targets: Vec<f32>,
}

impl Batch {
    pub fn rows(&self) -> usize {
        self.log_probs.len()
    }
}

/// A run of a cohort as the rollout driver sees it; the trainer (and the benchmark)
/// implement it.
pub trait RolloutRun: RunEvents {
    /// The run's envs, random streams and rollout state.
    fn parts(&mut self) -> (&mut [Box<dyn Env>], &mut RunRngs, &mut RolloutState);
    /// Whether the run should collect another rollout (else it leaves the cohort).
    fn wants_rollout(&self) -> bool;
    /// The settings of its next update (schedules follow its episodes and env steps).
    fn settings(&self) -> AgentSettings;
    /// Records a finished episode (no checkpoint: the run is mid-rollout).
    fn episode_done(&mut self, episode: EpisodeResult);
    /// Records a rollout's update of `steps` env steps; run `index` of `cohort` holds its
    /// networks, and its state is between updates (to checkpoint).
    fn rollout_done(&mut self, steps: u64, cohort: &Cohort, index: usize);
}

/// An algorithm's update of the cohort on its runs' batches (`None`: a run that failed
/// during the rollout, left out); `rngs` are the runs' action streams (minibatch shuffles
/// draw from them). Returns each run's update figures.
pub type Update =
    fn(&mut Cohort, &[Option<Batch>], &mut [PgrlRng], &RolloutSettings) -> Vec<UpdateSums>;

/// One env of a run in the middle of its episode.
struct LiveEnv {
    rng: PgrlRng,
    /// The observation as the env gave it.
    obs: Vec<f32>,
    ret: f64,
    length: usize,
    /// G ← γG + R over the episode (reward scaling).
    discounted: f64,
}

/// Rebuilds a run's envs where its state says they are (see the module docs).
fn restore(
    envs: &mut [Box<dyn Env>],
    state: &mut RolloutState,
    gamma: f64,
) -> Result<Vec<LiveEnv>> {
    let mut live = Vec::with_capacity(envs.len());
    for (env, progress) in envs.iter_mut().zip(&state.envs) {
        let mut rng = progress.episode_rng.clone();
        let mut e = LiveEnv {
            obs: env.reset(&mut rng)?,
            rng,
            ret: 0.0,
            length: 0,
            discounted: 0.0,
        };
        for a in &progress.actions {
            let step = env.act(a)?;
            if step.terminated || step.truncated {
                bail!(
                    "the env ended an episode at step {} while its checkpoint was replayed: it is not deterministic given its reset's randomness",
                    e.length + 1
                );
            }
            e.ret += step.reward;
            e.length += 1;
            e.discounted = e.discounted * gamma + step.reward;
            e.obs = step.observation;
        }
        live.push(e);
    }
    if !state.started {
        if let Some(stats) = &mut state.observation_stats {
            stats.update(&live.iter().flat_map(|e| e.obs.clone()).collect::<Vec<_>>());
        }
        state.started = true;
    }
    Ok(live)
}

/// One run's rollout as it is collected.
struct Collecting {
    batch: Batch,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    ended: Vec<bool>,
    /// Rows whose episode the time limit truncated, with the final observation as seen.
    truncated: Vec<(usize, Vec<f32>)>,
}

/// Trains every run of the cohort with `update` until none wants another rollout.
pub fn train(
    cohort: &mut Cohort,
    runs: &mut [impl RolloutRun],
    settings: &RolloutSettings,
    update: Update,
) -> Result<()> {
    let (obs_dim, outputs) = (cohort.obs_dim, cohort.head.outputs());
    let log_std_dim = cohort.head.log_std_param().unwrap_or(0);
    let (n_envs, n_steps) = (settings.n_envs, settings.n_steps);
    let plain = cohort.device.clone().without_autodiff();
    let mut positions: Vec<usize> = (0..runs.len()).collect();
    assert_eq!(
        runs.len(),
        cohort.runs(),
        "one RolloutRun per run of the cohort"
    );
    let mut live: Vec<Option<Vec<LiveEnv>>> = Vec::with_capacity(runs.len());
    for (k, run) in runs.iter_mut().enumerate() {
        let gamma = cohort.settings[k].gamma;
        let (envs, _, state) = run.parts();
        live.push(restore(envs, state, gamma).map_or_else(
            |e| {
                run.interrupts(e);
                None
            },
            Some,
        ));
    }
    loop {
        for (k, &r) in positions.iter().enumerate() {
            if live[k].is_some() && !runs[r].wants_rollout() {
                live[k] = None;
            }
        }
        if !drop_idle(cohort, runs, &mut positions, &mut live, |r, c, i| {
            r.leave(c, i)
        })? {
            return Ok(());
        }
        let r_len = positions.len();
        for (k, &r) in positions.iter().enumerate() {
            cohort.settings[k] = runs[r].settings();
        }

        // 1. n_steps of every env of every run: one stacked policy forward per step.
        let policy = cohort.policy.mlp.valid();
        let log_std = cohort.policy.log_std_host();
        let rows = n_steps * n_envs;
        let mut collecting: Vec<Option<Collecting>> = (0..r_len)
            .map(|_| {
                Some(Collecting {
                    batch: Batch {
                        states: Vec::with_capacity(rows * obs_dim),
                        actions: Vec::with_capacity(rows),
                        raw: Vec::new(),
                        log_probs: Vec::with_capacity(rows),
                        values: Vec::new(),
                        advantages: Vec::new(),
                        targets: Vec::new(),
                    },
                    rewards: Vec::with_capacity(rows),
                    terminated: Vec::with_capacity(rows),
                    ended: Vec::with_capacity(rows),
                    truncated: Vec::new(),
                })
            })
            .collect();
        // This step's final observations, for the normalisation statistics.
        let mut observed = Vec::with_capacity(n_envs * obs_dim);
        for t in 0..n_steps {
            if crate::signal::interrupt_episodes() {
                for (k, &r) in positions.iter().enumerate() {
                    if live[k].take().is_some() {
                        runs[r].interrupted();
                    }
                }
                drop_idle(cohort, runs, &mut positions, &mut live, |r, c, i| {
                    r.leave(c, i)
                })?;
                return Ok(());
            }
            let mut input = vec![0.0f32; r_len * n_envs * obs_dim];
            for (k, &r) in positions.iter().enumerate() {
                let (Some(envs), Some(c)) = (&live[k], &mut collecting[k]) else {
                    continue;
                };
                let (_, _, state) = runs[r].parts();
                for (i, e) in envs.iter().enumerate() {
                    let seen = &mut input[(k * n_envs + i) * obs_dim..][..obs_dim];
                    state.observe_into(&e.obs, seen);
                    c.batch.states.extend_from_slice(seen);
                }
            }
            let logits = to_host(policy.forward(tensor3(input, r_len, n_envs, obs_dim, &plain)));
            for (k, &r) in positions.iter().enumerate() {
                let (Some(envs), Some(c)) = (&mut live[k], &mut collecting[k]) else {
                    continue;
                };
                let gamma = cohort.settings[k].gamma;
                let run = &mut runs[r];
                let mut finished = Vec::new();
                let stepped = (|| -> Result<()> {
                    let (env_set, rngs, state) = run.parts();
                    let run_log_std = &log_std[k * log_std_dim..(k + 1) * log_std_dim];
                    let rows = &logits[k * n_envs * outputs..(k + 1) * n_envs * outputs];
                    if t == 0 && state.updates == 0 {
                        // Before the first update, episodes record the initial policy's
                        // entropy and σ (at the envs' first states), not zeros.
                        let (entropy, std) = cohort.head.spread(rows, run_log_std);
                        state.last.entropy = entropy;
                        state.last.action_std = std;
                    }
                    // Every env's action, then every env's step (envs in child processes
                    // step at the same time), then each step in env order; a failed
                    // sample or step ends the run where it happened, as one by one would.
                    let mut samples = Vec::with_capacity(n_envs);
                    let mut sample_error = None;
                    for i in 0..n_envs {
                        let row =
                            &logits[(k * n_envs + i) * outputs..(k * n_envs + i + 1) * outputs];
                        match cohort.head.sample(row, run_log_std, &mut rngs.actions) {
                            Ok(sampled) => samples.push(sampled),
                            Err(e) => {
                                sample_error = Some(e);
                                break;
                            }
                        }
                    }
                    let actions: Vec<&Action> = samples.iter().map(|s| &s.action).collect();
                    let steps = act_all(&mut env_set[..actions.len()], &actions);
                    for (i, ((e, sampled), step)) in
                        envs.iter_mut().zip(samples).zip(steps).enumerate()
                    {
                        let step = step?;
                        e.ret += step.reward;
                        e.length += 1;
                        e.discounted = e.discounted * gamma + step.reward;
                        match &sampled.action {
                            Action::Discrete(a) => c.batch.actions.push(*a),
                            Action::Box(_) => c.batch.raw.extend_from_slice(&sampled.raw),
                        }
                        c.batch.log_probs.push(sampled.log_prob);
                        c.rewards.push(step.reward);
                        c.terminated.push(step.terminated);
                        let ended = step.terminated || step.truncated;
                        c.ended.push(ended);
                        if ended {
                            finished.push(EpisodeResult {
                                ret: e.ret,
                                length: e.length,
                                diagnostics: state.last,
                            });
                            if !step.terminated {
                                c.truncated
                                    .push((c.batch.log_probs.len() - 1, step.observation));
                            }
                            state.envs[i].episode_rng = e.rng.clone();
                            state.envs[i].actions.clear();
                            e.obs = env_set[i].reset(&mut e.rng)?;
                            (e.ret, e.length) = (0.0, 0);
                        } else {
                            state.envs[i].actions.push(sampled.action);
                            e.obs = step.observation;
                        }
                    }
                    if let Some(e) = sample_error {
                        return Err(e);
                    }
                    // This step's statistics, then what the networks see of its final
                    // observations (SB3's VecNormalize order).
                    let first = c.rewards.len() - n_envs;
                    if let Some(scaler) = &mut state.reward_scaler {
                        scaler.update(&envs.iter().map(|e| e.discounted).collect::<Vec<_>>());
                        for reward in &mut c.rewards[first..] {
                            *reward = scaler.scale(*reward);
                        }
                    }
                    for (i, e) in envs.iter_mut().enumerate() {
                        if c.ended[first + i] {
                            e.discounted = 0.0;
                        }
                    }
                    if let Some(stats) = &mut state.observation_stats {
                        observed.clear();
                        envs.iter().for_each(|e| observed.extend_from_slice(&e.obs));
                        stats.update(&observed);
                        for (row, obs) in c.truncated.iter_mut().filter(|(row, _)| *row >= first) {
                            let _ = row;
                            stats.normalize(obs);
                        }
                    }
                    Ok(())
                })();
                for episode in finished {
                    run.episode_done(episode);
                }
                if let Err(e) = stepped {
                    run.interrupts(e);
                    live[k] = None;
                    collecting[k] = None;
                }
            }
        }

        // 2. v̂_old of every state, of the state after the rollout and of each truncated
        //    episode's final observation (two stacked forwards), then the advantages.
        let value = cohort.value.valid();
        let mut input = vec![0.0f32; r_len * (rows + n_envs) * obs_dim];
        let most_truncated = collecting
            .iter()
            .flatten()
            .map(|c| c.truncated.len())
            .max()
            .unwrap_or(0);
        let mut finals = vec![0.0f32; r_len * most_truncated.max(1) * obs_dim];
        for (k, &r) in positions.iter().enumerate() {
            let (Some(envs), Some(c)) = (&live[k], &collecting[k]) else {
                continue;
            };
            let (_, _, state) = runs[r].parts();
            let at = k * (rows + n_envs) * obs_dim;
            input[at..at + rows * obs_dim].copy_from_slice(&c.batch.states);
            for (i, e) in envs.iter().enumerate() {
                let at = at + (rows + i) * obs_dim;
                state.observe_into(&e.obs, &mut input[at..at + obs_dim]);
            }
            for (j, (_, obs)) in c.truncated.iter().enumerate() {
                let at = (k * most_truncated + j) * obs_dim;
                finals[at..at + obs_dim].copy_from_slice(obs);
            }
        }
        let values = to_host(value.forward(tensor3(input, r_len, rows + n_envs, obs_dim, &plain)));
        let final_values = if most_truncated > 0 {
            to_host(value.forward(tensor3(finals, r_len, most_truncated, obs_dim, &plain)))
        } else {
            Vec::new()
        };
        let mut batches: Vec<Option<Batch>> = Vec::with_capacity(r_len);
        for (k, c) in collecting.into_iter().enumerate() {
            let Some(mut c) = c else {
                batches.push(None);
                continue;
            };
            let v = &values[k * (rows + n_envs)..(k + 1) * (rows + n_envs)];
            let mut next = v[n_envs..].to_vec();
            for (j, (row, _)) in c.truncated.iter().enumerate() {
                next[*row] = final_values[k * most_truncated + j];
            }
            let (mut adv, mut targets) = (vec![0.0f32; rows], vec![0.0f32; rows]);
            let column = |xs: &[f32], i: usize| -> Vec<f32> {
                xs.iter().skip(i).step_by(n_envs).copied().collect()
            };
            for i in 0..n_envs {
                let rewards: Vec<f64> = c.rewards.iter().skip(i).step_by(n_envs).copied().collect();
                let terminated: Vec<bool> = c
                    .terminated
                    .iter()
                    .skip(i)
                    .step_by(n_envs)
                    .copied()
                    .collect();
                let ended: Vec<bool> = c.ended.iter().skip(i).step_by(n_envs).copied().collect();
                let (a, t) = gae(
                    &EnvSteps {
                        rewards: &rewards,
                        values: &column(&v[..rows], i),
                        next_values: &column(&next, i),
                        terminated: &terminated,
                        ended: &ended,
                    },
                    cohort.settings[k].gamma,
                    settings.lambda,
                );
                for step in 0..n_steps {
                    adv[step * n_envs + i] = a[step];
                    targets[step * n_envs + i] = t[step];
                }
            }
            c.batch.values = v[..rows].to_vec();
            c.batch.advantages = adv;
            c.batch.targets = targets;
            batches.push(Some(c.batch));
        }

        // 3. The algorithm's update of every run that completed its rollout.
        let mut rngs: Vec<PgrlRng> = positions
            .iter()
            .map(|&r| runs[r].parts().1.actions.clone())
            .collect();
        let sums = update(cohort, &batches, &mut rngs, settings);
        for (k, &r) in positions.iter().enumerate() {
            if batches[k].is_none() {
                continue;
            }
            let run = &mut runs[r];
            let (_, run_rngs, state) = run.parts();
            run_rngs.actions = rngs[k].clone();
            state.updates += 1;
            state.last = sums[k].finish(&cohort.settings[k]);
            run.rollout_done(rows as u64, cohort, k);
        }
    }
}
