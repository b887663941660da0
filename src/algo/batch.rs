//! The interface between collecting and learning (SB3's split of `collect_rollouts` from
//! `train`): what the rollout driver ([`rollout`](super::rollout)) hands an algorithm's
//! update ([`Batch`]), what the update hands back ([`RunReport`]), and the [`Update`] every
//! algorithm implements. Neither side imports the other: both import this.

use super::learner::Cohort;
use super::learner::CohortInference;
use crate::diagnostics::{EpisodeAccumulator, EpisodeDiagnostics};
use crate::rng::PgrlRng;
use anyhow::Result;
use burn::module::Module;
use serde::{Deserialize, Serialize};

/// How much the driver collects before each update.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Horizon {
    /// `n` steps of every env (a2c, ppo): an env whose episode ends is reset at once and
    /// plays on, so episodes run across rollouts.
    Steps(usize),
    /// One step of every env in an episode (actor-critic: an update per step).
    Step,
    /// One whole episode of every env (reinforce: an update per N episodes).
    Episode,
}

impl Horizon {
    /// Whether an env starts an episode only when its run wants another one (and the
    /// run's settings follow their schedules episode by episode), rather than playing on.
    pub fn episodic(self) -> bool {
        !matches!(self, Horizon::Steps(_))
    }
}

/// One run's collected steps, as an update takes them. With [`Horizon::Steps`] they are
/// `n_steps × n_envs` rows in step-major order (row t·N + i is env i's step t); with the
/// episodic horizons a row per step of each env that was in an episode, step-major, and
/// `envs` says whose.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// S_t as the networks saw it, `[rows, obs_dim]`.
    pub states: Vec<f32>,
    /// A categorical policy's actions (empty for a Gaussian): one per row, or K per row for
    /// a multi-discrete one.
    pub actions: Vec<usize>,
    /// The action mask of each row's state, `[rows, outputs]`, where the env gave one
    /// (empty where none did): what sampling used, and what the update's ln π uses.
    pub masks: Vec<bool>,
    /// A Gaussian policy's samples u (before clipping or squashing), `[rows, d]` (empty for
    /// a categorical).
    pub raw: Vec<f32>,
    /// ln π_old(A_t|S_t) at collection.
    pub log_probs: Vec<f32>,
    /// R_{t+1} (scaled where the run scales rewards).
    pub rewards: Vec<f64>,
    pub terminated: Vec<bool>,
    /// Terminated or truncated.
    pub ended: Vec<bool>,
    /// The env of each row.
    pub envs: Vec<usize>,
    /// Rows whose episode the time limit truncated, with the final observation as seen.
    pub truncated: Vec<(usize, Vec<f32>)>,
    /// [`Horizon::Step`]: S′ of each row as seen (the final observation where the episode
    /// ended); empty otherwise.
    pub next_states: Vec<f32>,
    /// [`Horizon::Steps`]: the state of every env after the rollout, as seen,
    /// `[n_envs, obs_dim]`; empty otherwise.
    pub last_states: Vec<f32>,
    /// v̂_old(S_t), the advantages Â_t and the value targets Â_t + v̂_old(S_t) (a2c and ppo
    /// fill them: `advantage::estimate`).
    pub values: Vec<f32>,
    pub advantages: Vec<f32>,
    pub targets: Vec<f32>,
    /// Recurrent networks: each env's state at the rollout's start, `[n_envs, S]`, of the
    /// policy and of the value (empty without memory).
    pub policy_memory: Vec<f32>,
    pub value_memory: Vec<f32>,
    /// A recurrent value's state of each env after the rollout (`advantage::estimate`
    /// fills it): where the next rollout starts.
    pub value_memory_after: Vec<f32>,
}

impl Batch {
    pub fn rows(&self) -> usize {
        self.rewards.len()
    }

    /// Records the action mask of the row being added (`rows()` rows are in): all allowed
    /// where the env gave none, once any row has one.
    pub fn push_mask(&mut self, mask: Option<&[bool]>, width: usize) {
        match mask {
            Some(mask) => {
                if self.masks.is_empty() {
                    self.masks.resize(self.rows() * width, true);
                }
                self.masks.extend_from_slice(mask);
            }
            None if !self.masks.is_empty() => self.masks.resize(self.masks.len() + width, true),
            None => {}
        }
    }

    /// The mask of row `row`, if the batch has masks.
    pub fn mask_of(&self, row: usize, width: usize) -> Option<&[bool]> {
        (!self.masks.is_empty()).then(|| &self.masks[row * width..(row + 1) * width])
    }

    /// The rows of env `env`, in order.
    pub fn rows_of(&self, env: usize) -> impl Iterator<Item = usize> + '_ {
        (0..self.rows()).filter(move |&r| self.envs[r] == env)
    }
}

/// What an algorithm keeps of one env's episode between its steps (actor-critic: the
/// textbook factor, the episode's diagnostics so far and the eligibility traces), saved in
/// checkpoints; the driver makes it fresh when the env's episode ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvLearning {
    /// The textbook factor I = γ^t of the env's next step.
    pub i_factor: f64,
    pub diagnostics: EpisodeAccumulator,
    /// actor-critic-traces: z_θ and z_w (one vector per parameter, in module order; empty
    /// until the episode's first step).
    pub traces: [Vec<Vec<f32>>; 2],
}

impl Default for EnvLearning {
    fn default() -> Self {
        Self {
            i_factor: 1.0,
            diagnostics: EpisodeAccumulator::default(),
            traces: Default::default(),
        }
    }
}

impl EnvLearning {
    pub fn is_fresh(&self) -> bool {
        *self == Self::default()
    }
}

/// A run as an update sees it besides its batch: the random stream its minibatch shuffles
/// draw from (its action stream) and what the algorithm keeps per env.
#[derive(Debug, Clone)]
pub struct RunParts {
    pub rng: PgrlRng,
    pub learning: Vec<EnvLearning>,
}

/// What an update reports of one run.
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    /// Per env: the diagnostics of the episode the batch ended there, where the algorithm
    /// gives each episode its own (reinforce, actor-critic).
    pub ended: Vec<Option<EpisodeDiagnostics>>,
    /// The update's diagnostics, which episodes ending during the next rollout record
    /// (a2c, ppo).
    pub last: Option<EpisodeDiagnostics>,
}

/// An algorithm, as the driver runs it: how much to collect, and the update.
pub trait Update {
    fn horizon(&self) -> Horizon;

    /// The copy of the policies the driver samples from during a collection (made once
    /// per collection): the stacked networks without autodiff by default. `None`: the
    /// algorithm's own [`Update::act`] gives the outputs.
    fn inference(&self, cohort: &Cohort) -> Option<CohortInference> {
        Some(match &cohort.policy.memory {
            Some(_) => cohort.inference_policy(),
            None => CohortInference::Many(cohort.policy.mlp.valid()),
        })
    }

    /// The policy's outputs `[runs, envs, outputs]` for `input` `[runs, envs, obs_dim]`,
    /// where [`Update::inference`] is `None` (actor-critic: the forward that samples is the
    /// one its loss uses).
    fn act(&mut self, cohort: &Cohort, input: Vec<f32>, envs: usize) -> Vec<f32> {
        let _ = (cohort, input, envs);
        unreachable!("an algorithm without an inference copy acts itself")
    }

    /// One update of the cohort on its runs' batches (`None`: a run that failed during the
    /// collection, left out); per run, its report or why it failed.
    fn update(
        &mut self,
        cohort: &mut Cohort,
        batches: &mut [Option<Batch>],
        runs: &mut [RunParts],
    ) -> Vec<Result<RunReport>>;
}
