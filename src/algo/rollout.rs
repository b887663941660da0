//! The one rollout driver of every algorithm: R runs × N envs per run stepped in lockstep,
//! one stacked policy forward per step, until the algorithm's [`Horizon`] — `n_steps`
//! (a2c, ppo), one step (actor-critic) or one whole episode of every env (reinforce) —
//! then the algorithm's [`Update`] on each run's [`Batch`]: SB3's split of
//! `collect_rollouts` from `train`.
//!
//! Each run has N envs, each on its own random stream (env i of seed s: `rng::env_stream`;
//! env 0's is the run's env stream, so one env is what a one-env run always had), and
//! samples every action from its one action stream, envs in order. An env whose episode
//! ends is reset at once; with [`Horizon::Steps`] it plays on, with the episodic horizons
//! it waits until its run wants another episode (and the run's settings then follow their
//! schedules). Between updates a run's state is its [`RolloutState`]: what a checkpoint
//! saves. Where an env is in its episode is saved as the env's random stream before the
//! episode's reset and the actions since; resuming replays them, which rebuilds every env
//! that is deterministic given its reset's randomness without saving the env itself — so a
//! run resumes exactly in the middle of its episodes. An env the replay does not rebuild
//! (it ends the episode early, or reaches another observation than the one saved) starts a
//! fresh episode instead, and the run records it ([`Unreplayed`]): a resume never fails
//! for it.
//!
//! A stop lets the collection in progress finish and update (a checkpoint follows); if it
//! is still running after `signal::EPISODE_GRACE`, it is dropped and the run stays at its
//! last checkpoint.

use super::batch::{Batch, EnvLearning, Horizon, RunParts, Update};
use super::distribution::mask_logits;
use super::learner::Cohort;
use super::settings::AgentSettings;
use crate::config::{Config, NormalizeConfig};
use crate::diagnostics::EpisodeDiagnostics;
use crate::env::{Action, Env, act_each};
use crate::normalize::{RewardScaler, RunningMeanStd};
use crate::record::Unreplayed;
use crate::rng::{PgrlRng, RunRngs, env_stream};
use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

/// The outcome of one training episode.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EpisodeResult {
    /// Undiscounted return (sum of rewards), the figure every report uses.
    pub ret: f64,
    /// Number of steps.
    pub length: usize,
    pub diagnostics: EpisodeDiagnostics,
}

/// Where one env of a run is in its episode: its random stream as it was before the
/// episode's reset, and the actions taken since; with recurrent networks, their states
/// (replaying the actions cannot rebuild them: the networks that made them have learnt
/// since).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvProgress {
    pub episode_rng: PgrlRng,
    #[serde(with = "crate::replay")]
    pub actions: Vec<Action>,
    /// The recurrent policy's state and the recurrent value's, before the env's next step
    /// (empty: zeros, or no memory).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub policy_memory: Vec<f32>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub value_memory: Vec<f32>,
    /// [`observation_hash`] of the env's observation after `actions`, which a replay must
    /// reach (absent in checkpoints written before it was saved, and between episodes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observation: Option<u64>,
}

/// The bits of an observation, hashed: what tells a replay that reached it from one that
/// did not, in 8 bytes of the checkpoint.
pub fn observation_hash(obs: &[f32]) -> u64 {
    let bytes: Vec<u8> = obs.iter().flat_map(|v| v.to_bits().to_le_bytes()).collect();
    crate::util::fnv1a(&bytes)
}

/// What a run keeps between updates (saved in its checkpoints).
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
    /// The last update's diagnostics: an a2c or ppo episode records those of the update
    /// before it ended.
    pub last: EpisodeDiagnostics,
    /// What the algorithm keeps of each env's episode (actor-critic), where any is not
    /// fresh (a checkpoint between two steps of an episode).
    #[serde(default, skip_serializing_if = "all_fresh")]
    pub learning: Vec<EnvLearning>,
}

fn all_fresh(learning: &[EnvLearning]) -> bool {
    learning.iter().all(EnvLearning::is_fresh)
}

impl RolloutState {
    /// Run `seed` of `config` before its first update.
    pub fn new(seed: u64, config: &Config, obs_dim: usize) -> Self {
        Self::with_env_streams(
            (0..config.n_envs).map(|i| env_stream(seed, i)).collect(),
            config,
            obs_dim,
        )
    }

    /// A one-env run whose env is between episodes with random stream `env_rng` (what a
    /// reinforce or actor-critic checkpoint written before the driver was one held).
    pub fn between_episodes(env_rng: PgrlRng, config: &Config, obs_dim: usize) -> Self {
        let mut state = Self::with_env_streams(vec![env_rng], config, obs_dim);
        state.started = true;
        state
    }

    fn with_env_streams(streams: Vec<PgrlRng>, config: &Config, obs_dim: usize) -> Self {
        let rollout = config.rollout();
        let normalize = rollout.map_or(NormalizeConfig::default(), |r| r.normalize);
        let clip_range = rollout.and_then(|r| r.clip_range);
        Self {
            envs: streams
                .into_iter()
                .map(|episode_rng| EnvProgress {
                    episode_rng,
                    actions: Vec::new(),
                    policy_memory: Vec::new(),
                    value_memory: Vec::new(),
                    observation: None,
                })
                .collect(),
            started: false,
            observation_stats: normalize.observations.then(|| RunningMeanStd::new(obs_dim)),
            reward_scaler: normalize.rewards.then(RewardScaler::default),
            updates: 0,
            // Before the first update: zeros in every series the algorithm records (the
            // first rollout's first step sets the entropy and σ of the initial policy).
            last: EpisodeDiagnostics {
                approx_kl: clip_range.map(|_| 0.0),
                clip_fraction: clip_range.map(|_| 0.0),
                explained_variance: rollout.map(|_| 0.0),
                action_std: config.policy.is_gaussian().then_some(0.0),
                ..EpisodeDiagnostics::default()
            },
            learning: Vec::new(),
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

/// A run of a cohort as the driver sees it; the trainer and the benchmark implement it.
pub trait RolloutRun {
    /// The run's envs, random streams and rollout state.
    fn parts(&mut self) -> (&mut [Box<dyn Env>], &mut RunRngs, &mut RolloutState);
    /// Whether the run wants to go on besides the `in_flight` episodes its envs are in:
    /// another rollout (a2c, ppo: `in_flight` is 0), or another episode (else it leaves the
    /// cohort once its envs' episodes are over).
    fn wants(&self, in_flight: usize) -> bool;
    /// The settings of its next update (schedules follow its episodes and env steps).
    fn settings(&self) -> AgentSettings;
    /// Records a finished episode (no checkpoint: the run may be mid-rollout).
    fn episode_done(&mut self, episode: EpisodeResult);
    /// Records an update after `steps` env steps; run `index` of `cohort` holds its
    /// networks, and its state is between updates (to checkpoint).
    fn rollout_done(&mut self, steps: u64, cohort: &Cohort, index: usize);
    /// The run failed (its networks diverged, or an env failed): it wants no more.
    fn failed(&mut self, error: anyhow::Error);
    /// A resume could not rebuild an env's episode in progress, which starts afresh (a run
    /// that never resumes need not say).
    fn not_replayed(&mut self, _lost: Unreplayed) {}
    /// A stop interrupted the run's collection (`signal::interrupt_episodes`), which is
    /// dropped: the run leaves the cohort at its last checkpoint, since its networks or
    /// random streams are mid-way. [`RolloutRun::leave`] follows.
    fn interrupted(&mut self) {}
    /// Whether an error is a stop's doing (an env call a stop cut short), not the run's
    /// failure.
    fn interrupts(&mut self, error: anyhow::Error) {
        if error.is::<crate::signal::Stopped>() {
            self.interrupted();
        } else {
            self.failed(error);
        }
    }
    /// The run leaves the cohort for good (done, stopped or failed); run `index` of
    /// `cohort` holds its final networks (to checkpoint).
    fn leave(&mut self, cohort: &Cohort, index: usize);
}

/// `row` (a state's logits) with the actions `mask` does not allow set to
/// [`super::distribution::MASKED_LOGIT`].
fn masked_logits(row: &[f32], mask: &[bool]) -> Vec<f32> {
    let mut row = row.to_vec();
    mask_logits(&mut row, mask);
    row
}

/// One env of a run.
struct LiveEnv {
    rng: PgrlRng,
    /// The observation as the env gave it.
    obs: Vec<f32>,
    ret: f64,
    length: usize,
    /// G ← γG + R over the episode (reward scaling).
    discounted: f64,
    /// In an episode (always, with [`Horizon::Steps`]).
    playing: bool,
}

/// Rebuilds a run's envs where its state says they are (see the module docs); `lost` gets
/// each env that replay could not rebuild, which starts a fresh episode.
fn restore(
    envs: &mut [Box<dyn Env>],
    state: &mut RolloutState,
    gamma: f64,
    horizon: Horizon,
    state_sizes: [usize; 2],
    lost: &mut Vec<Unreplayed>,
) -> Result<Vec<LiveEnv>> {
    if envs.len() != state.envs.len() {
        bail!(
            "the run's checkpoint holds {} envs, its config has n_envs {}",
            state.envs.len(),
            envs.len()
        );
    }
    for progress in &mut state.envs {
        for (memory, size) in [&mut progress.policy_memory, &mut progress.value_memory]
            .into_iter()
            .zip(state_sizes)
        {
            if memory.is_empty() {
                *memory = vec![0.0; size];
            } else if memory.len() != size {
                bail!(
                    "the run's checkpoint holds recurrent states of {} values, its networks have {size}",
                    memory.len()
                );
            }
        }
    }
    let mut live = Vec::with_capacity(envs.len());
    for (i, (env, progress)) in envs.iter_mut().zip(&mut state.envs).enumerate() {
        let mut rng = progress.episode_rng.clone();
        let mut e = LiveEnv {
            obs: env.reset(&mut rng)?,
            rng,
            ret: 0.0,
            length: 0,
            discounted: 0.0,
            playing: !horizon.episodic() || !progress.actions.is_empty(),
        };
        if let Some(why) = replay(env.as_mut(), progress, &mut e, gamma)? {
            // As if the episode had ended: the next reset on the env's stream.
            lost.push(Unreplayed {
                env: i,
                steps: progress.actions.len(),
                why,
            });
            (progress.episode_rng, progress.observation) = (e.rng.clone(), None);
            progress.actions.clear();
            // Recurrent states start afresh with the episode.
            progress.policy_memory.fill(0.0);
            progress.value_memory.fill(0.0);
            e.obs = env.reset(&mut e.rng)?;
            (e.ret, e.length, e.discounted) = (0.0, 0, 0.0);
            e.playing = !horizon.episodic();
            if let Some(learning) = state.learning.get_mut(i) {
                *learning = EnvLearning::default();
            }
        }
        live.push(e);
    }
    if !state.started {
        if let Some(stats) = &mut state.observation_stats {
            stats.update(&live.iter().flat_map(|e| e.obs.clone()).collect::<Vec<_>>());
        }
        state.started = true;
    }
    if horizon == Horizon::Step {
        state.learning.resize(envs.len(), EnvLearning::default());
    }
    Ok(live)
}

/// Replays `progress`'s actions on the env just reset into `e`; `Some(why)` where the env
/// does not come back to where the run left it.
fn replay(
    env: &mut dyn Env,
    progress: &EnvProgress,
    e: &mut LiveEnv,
    gamma: f64,
) -> Result<Option<String>> {
    let n = progress.actions.len();
    for a in &progress.actions {
        let step = match env.act(a) {
            Ok(step) => step,
            Err(error) if error.is::<crate::signal::Stopped>() => return Err(error),
            Err(error) => {
                return Ok(Some(format!(
                    "step {} of {n} failed: {error:#}",
                    e.length + 1
                )));
            }
        };
        if step.terminated || step.truncated {
            return Ok(Some(format!(
                "the env ended the episode at step {} of {n}",
                e.length + 1
            )));
        }
        e.ret += step.reward;
        e.length += 1;
        e.discounted = e.discounted * gamma + step.reward;
        e.obs = step.observation;
    }
    if progress
        .observation
        .is_some_and(|saved| saved != observation_hash(&e.obs))
    {
        return Ok(Some(format!(
            "after {n} steps the env was not where the run had left it (another observation)"
        )));
    }
    Ok(None)
}

/// Hands the runs without envs to play (`None` in `live`) their final networks and removes
/// them from the cohort, since a run that stays in it still costs its share of every
/// stacked op. `positions[k]` is the index in `runs` of the cohort's run k. Returns false
/// once no run is left.
fn drop_idle<R: RolloutRun, P>(
    cohort: &mut Cohort,
    runs: &mut [R],
    positions: &mut Vec<usize>,
    live: &mut Vec<Option<P>>,
) -> Result<bool> {
    let keep: Vec<bool> = live.iter().map(Option::is_some).collect();
    if keep.iter().all(|&k| k) {
        return Ok(true);
    }
    for (k, &r) in positions.iter().enumerate() {
        if !keep[k] {
            runs[r].leave(cohort, k);
        }
    }
    let mut k = 0;
    positions.retain(|_| (keep[k], k += 1).0);
    live.retain(Option::is_some);
    if positions.is_empty() {
        return Ok(false);
    }
    cohort.retain(&keep)?;
    Ok(true)
}

/// Trains every run of the cohort with `update` until none wants to go on.
pub fn train(
    cohort: &mut Cohort,
    runs: &mut [impl RolloutRun],
    update: &mut dyn Update,
) -> Result<()> {
    assert_eq!(
        runs.len(),
        cohort.runs(),
        "one RolloutRun per run of the cohort"
    );
    let horizon = update.horizon();
    let (obs_dim, outputs) = (cohort.obs_dim, cohort.head.outputs());
    let log_std_dim = cohort.head.log_std_param().unwrap_or(0);
    let plain = cohort.device.clone().without_autodiff();
    let n_envs = runs.first_mut().map_or(1, |r| r.parts().0.len());
    let state_sizes = cohort.state_sizes();
    let policy_state = state_sizes[0];
    let mut positions: Vec<usize> = (0..runs.len()).collect();
    let mut live: Vec<Option<Vec<LiveEnv>>> = Vec::with_capacity(runs.len());
    for (k, run) in runs.iter_mut().enumerate() {
        let gamma = cohort.settings[k].gamma;
        let (envs, _, state) = run.parts();
        let mut lost = Vec::new();
        let restored = restore(envs, state, gamma, horizon, state_sizes, &mut lost);
        lost.into_iter().for_each(|l| run.not_replayed(l));
        live.push(restored.map_or_else(
            |e| {
                run.interrupts(e);
                None
            },
            Some,
        ));
    }
    loop {
        // 0. Which runs go on, which envs start an episode, and the runs' settings.
        for (k, &r) in positions.iter().enumerate() {
            let (Some(envs), run) = (&mut live[k], &mut runs[r]) else {
                continue;
            };
            if !horizon.episodic() {
                if run.wants(0) {
                    cohort.settings[k] = run.settings();
                } else {
                    live[k] = None;
                }
                continue;
            }
            let mut in_flight = envs.iter().filter(|e| e.playing).count();
            let mut started = false;
            for e in envs.iter_mut().filter(|e| !e.playing) {
                if !run.wants(in_flight) {
                    break;
                }
                (e.playing, started) = (true, true);
                in_flight += 1;
            }
            if started {
                cohort.settings[k] = run.settings();
            }
            if in_flight == 0 {
                live[k] = None;
            }
        }
        if !drop_idle(cohort, runs, &mut positions, &mut live)? {
            return Ok(());
        }
        let r_len = positions.len();

        // 1. Collect up to the horizon: one stacked policy forward per step.
        let inference = update.inference(cohort);
        let log_std = cohort.policy.log_std_host();
        let mut batches: Vec<Option<Batch>> = (0..r_len).map(|_| Some(Batch::default())).collect();
        // Recurrent networks: each env's states at the collection's start.
        for (batch, &r) in batches.iter_mut().flatten().zip(&positions) {
            let (_, _, state) = runs[r].parts();
            for e in &state.envs {
                batch.policy_memory.extend_from_slice(&e.policy_memory);
                batch.value_memory.extend_from_slice(&e.value_memory);
            }
        }
        // Per run, the episodes that ended (env, result), in the order they ended.
        let mut finished: Vec<Vec<(usize, EpisodeResult)>> = vec![Vec::new(); r_len];
        // This step's final observations, for the normalisation statistics.
        let mut observed = Vec::with_capacity(n_envs * obs_dim);
        let mut t = 0;
        loop {
            let stepping = |live: &Vec<Option<Vec<LiveEnv>>>| {
                live.iter().flatten().flatten().any(|e| e.playing)
            };
            let done = match horizon {
                Horizon::Steps(n) => t == n,
                Horizon::Step => t == 1,
                Horizon::Episode => !stepping(&live),
            };
            if done {
                break;
            }
            t += 1;
            if crate::signal::interrupt_episodes() {
                for (k, &r) in positions.iter().enumerate() {
                    if live[k]
                        .as_ref()
                        .is_some_and(|envs| envs.iter().any(|e| e.playing))
                    {
                        runs[r].interrupted();
                        live[k] = None;
                        batches[k] = None;
                    }
                }
                if !stepping(&live) {
                    break;
                }
                continue;
            }
            let mut input = vec![0.0f32; r_len * n_envs * obs_dim];
            for (k, &r) in positions.iter().enumerate() {
                let (Some(envs), Some(batch)) = (&live[k], &mut batches[k]) else {
                    continue;
                };
                let (_, _, state) = runs[r].parts();
                for (i, e) in envs.iter().enumerate().filter(|(_, e)| e.playing) {
                    let seen = &mut input[(k * n_envs + i) * obs_dim..][..obs_dim];
                    state.observe_into(&e.obs, seen);
                    batch.states.extend_from_slice(seen);
                }
            }
            // A recurrent policy's states: every env's (zeros where it is not playing),
            // stepped by the forward, kept for the envs that play.
            let mut memory = vec![0.0f32; r_len * n_envs * policy_state];
            if policy_state > 0 {
                for (k, &r) in positions.iter().enumerate() {
                    let (_, _, state) = runs[r].parts();
                    for (i, e) in state.envs.iter().enumerate() {
                        let at = (k * n_envs + i) * policy_state;
                        memory[at..at + policy_state].copy_from_slice(&e.policy_memory);
                    }
                }
            }
            let logits = match &inference {
                Some(policy) => policy.logits(input, r_len, n_envs, obs_dim, &plain, &mut memory),
                None => update.act(cohort, input, n_envs),
            };
            if policy_state > 0 {
                for (k, &r) in positions.iter().enumerate() {
                    let Some(envs) = &live[k] else { continue };
                    let (_, _, state) = runs[r].parts();
                    for (i, e) in state
                        .envs
                        .iter_mut()
                        .enumerate()
                        .filter(|(i, _)| envs[*i].playing)
                    {
                        let at = (k * n_envs + i) * policy_state;
                        e.policy_memory
                            .copy_from_slice(&memory[at..at + policy_state]);
                    }
                }
            }
            for (k, &r) in positions.iter().enumerate() {
                let (Some(envs), Some(batch)) = (&mut live[k], &mut batches[k]) else {
                    continue;
                };
                let gamma = cohort.settings[k].gamma;
                let run = &mut runs[r];
                let stepped = (|| -> Result<()> {
                    let (env_set, rngs, state) = run.parts();
                    let run_log_std = &log_std[k * log_std_dim..(k + 1) * log_std_dim];
                    let rows = &logits[k * n_envs * outputs..(k + 1) * n_envs * outputs];
                    if t == 1 && state.updates == 0 && !horizon.episodic() {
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
                    for (i, _) in envs.iter().enumerate().filter(|(_, e)| e.playing) {
                        let mut row = &rows[i * outputs..(i + 1) * outputs];
                        let mask = env_set[i].action_mask();
                        let masked_row;
                        if let Some(mask) = &mask {
                            masked_row = masked_logits(row, mask);
                            row = &masked_row;
                        }
                        match cohort.head.sample(row, run_log_std, &mut rngs.actions) {
                            Ok(sampled) => samples.push((i, sampled, mask)),
                            Err(e) => {
                                sample_error = Some(e);
                                break;
                            }
                        }
                    }
                    let actions: Vec<(usize, &Action)> =
                        samples.iter().map(|(i, s, _)| (*i, &s.action)).collect();
                    let steps = act_each(env_set, &actions);
                    let first = batch.rows();
                    for ((i, sampled, mask), step) in samples.into_iter().zip(steps) {
                        let step = step?;
                        let e = &mut envs[i];
                        e.ret += step.reward;
                        e.length += 1;
                        e.discounted = e.discounted * gamma + step.reward;
                        match &sampled.action {
                            Action::Discrete(a) => batch.actions.push(*a),
                            Action::MultiDiscrete(a) => batch.actions.extend_from_slice(a),
                            Action::Box(_) => batch.raw.extend_from_slice(&sampled.raw),
                        }
                        batch.push_mask(mask.as_deref(), outputs);
                        batch.log_probs.push(sampled.log_prob);
                        batch.rewards.push(step.reward);
                        batch.terminated.push(step.terminated);
                        batch.envs.push(i);
                        let ended = step.terminated || step.truncated;
                        batch.ended.push(ended);
                        if horizon == Horizon::Step {
                            let at = batch.next_states.len();
                            batch.next_states.resize(at + obs_dim, 0.0);
                            state.observe_into(&step.observation, &mut batch.next_states[at..]);
                        }
                        if ended {
                            finished[k].push((
                                i,
                                EpisodeResult {
                                    ret: e.ret,
                                    length: e.length,
                                    diagnostics: state.last,
                                },
                            ));
                            if !step.terminated {
                                batch.truncated.push((batch.rows() - 1, step.observation));
                            }
                            state.envs[i].episode_rng = e.rng.clone();
                            state.envs[i].actions.clear();
                            state.envs[i].policy_memory.fill(0.0);
                            e.obs = env_set[i].reset(&mut e.rng)?;
                            (e.ret, e.length) = (0.0, 0);
                            e.playing = !horizon.episodic();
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
                    if let Some(scaler) = &mut state.reward_scaler {
                        scaler.update(&envs.iter().map(|e| e.discounted).collect::<Vec<_>>());
                        for reward in &mut batch.rewards[first..] {
                            *reward = scaler.scale(*reward);
                        }
                    }
                    for row in first..batch.rows() {
                        if batch.ended[row] {
                            envs[batch.envs[row]].discounted = 0.0;
                        }
                    }
                    if let Some(stats) = &mut state.observation_stats {
                        observed.clear();
                        envs.iter().for_each(|e| observed.extend_from_slice(&e.obs));
                        stats.update(&observed);
                        for (_, obs) in batch.truncated.iter_mut().filter(|(row, _)| *row >= first)
                        {
                            stats.normalize(obs);
                        }
                    }
                    Ok(())
                })();
                if !horizon.episodic() {
                    for (_, episode) in finished[k].drain(..) {
                        run.episode_done(episode);
                    }
                }
                if let Err(e) = stepped {
                    run.interrupts(e);
                    live[k] = None;
                    batches[k] = None;
                }
            }
        }

        // 2. The algorithm's update of every run that completed its collection.
        for (k, &r) in positions.iter().enumerate() {
            let (Some(envs), Some(batch)) = (&live[k], &mut batches[k]) else {
                continue;
            };
            let (_, _, state) = runs[r].parts();
            // Where a resume's replay of each episode in progress must arrive.
            for (progress, e) in state.envs.iter_mut().zip(envs) {
                progress.observation =
                    (!progress.actions.is_empty()).then(|| observation_hash(&e.obs));
            }
            if matches!(horizon, Horizon::Steps(_)) {
                batch.last_states = vec![0.0; n_envs * obs_dim];
                for (e, seen) in envs.iter().zip(batch.last_states.chunks_exact_mut(obs_dim)) {
                    state.observe_into(&e.obs, seen);
                }
            }
        }
        if batches.iter().all(Option::is_none) {
            continue;
        }
        let mut parts: Vec<RunParts> = positions
            .iter()
            .map(|&r| {
                let (_, rngs, state) = runs[r].parts();
                RunParts {
                    rng: rngs.actions.clone(),
                    learning: std::mem::take(&mut state.learning),
                }
            })
            .collect();
        let reports = update.update(cohort, &mut batches, &mut parts);
        for (((k, &r), report), part) in positions.iter().enumerate().zip(reports).zip(parts) {
            let run = &mut runs[r];
            let (_, rngs, state) = run.parts();
            rngs.actions = part.rng;
            state.learning = part.learning;
            let Some(batch) = &batches[k] else {
                continue;
            };
            // The recurrent value's states after the rollout (its update computed them).
            let size = state_sizes[1];
            for (e, after) in state
                .envs
                .iter_mut()
                .zip(batch.value_memory_after.chunks_exact(size.max(1)))
            {
                e.value_memory.copy_from_slice(after);
            }
            let report = match report {
                Ok(report) => report,
                Err(e) => {
                    run.failed(e);
                    live[k] = None;
                    continue;
                }
            };
            let (_, _, state) = run.parts();
            state.updates += 1;
            if let Some(last) = report.last {
                state.last = last;
            }
            let mut ended = Vec::with_capacity(finished[k].len());
            for (i, mut episode) in finished[k].drain(..) {
                if let Some(Some(diagnostics)) = report.ended.get(i) {
                    episode.diagnostics = *diagnostics;
                }
                if let Some(learning) = state.learning.get_mut(i) {
                    *learning = EnvLearning::default();
                }
                ended.push(episode);
            }
            for episode in ended {
                run.episode_done(episode);
            }
            run.rollout_done(batch.rows() as u64, cohort, k);
        }
    }
}
