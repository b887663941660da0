//! The trainer of tasks and its run slots: each slot is one run of a task, opened from its
//! checkpoint or fresh, that the rollout driver steps and that checkpoints as it goes.

use super::tracker::{Opened, RunTracker};
use crate::algo::rollout::{RolloutRun, RolloutState};
use crate::algo::{self, Agent, AgentSettings, Cohort, EpisodeResult};
use crate::config::{Budget, Config};
use crate::env::Env;
use crate::jobs::{Member, RunOutcome, Task};
use crate::metrics::RunFailure;
use crate::progress::ProgressBoard;
use crate::record::Unreplayed;
use crate::rng::RunRngs;
use anyhow::Result;
use std::path::PathBuf;

/// A run's envs: one, or a rollout run's `n_envs`.
type Envs = Vec<Box<dyn Env>>;

/// Trains tasks; shared by the worker threads.
pub(super) struct Trainer<'a> {
    pub(super) experiments: &'a [(Config, PathBuf)],
    pub(super) target: Option<Budget>,
    pub(super) board: &'a ProgressBoard,
    /// Progress labels name the experiment (several experiments at once).
    pub(super) labelled: bool,
}

impl Trainer<'_> {
    pub(super) fn label(&self, m: Member) -> String {
        if self.labelled {
            format!("{} run {}", self.experiments[m.exp].0.name, m.run)
        } else {
            format!("run {}", m.run)
        }
    }

    fn config(&self, m: Member) -> &Config {
        &self.experiments[m.exp].0
    }

    fn target(&self, m: Member) -> Budget {
        self.target.unwrap_or(self.config(m).budget())
    }

    /// Opens a run: a fresh agent for its config, restored from its checkpoint if any, and
    /// its envs (one, or a rollout run's `n_envs`).
    fn open(&self, m: Member) -> Result<(Agent, Envs, Opened)> {
        let config = self.config(m);
        let envs = config.env.make_many(config.n_envs)?;
        let seed = config.run_seed(m.run)?;
        let mut agent = Agent::for_env(config, envs[0].as_ref(), seed)?;
        let dir = &self.experiments[m.exp].1;
        let opened = RunTracker::open(
            dir,
            config,
            m.run,
            self.target(m),
            self.board,
            self.label(m),
            &mut agent,
        )?;
        Ok((agent, envs, opened))
    }

    /// Trains the runs of a task as one cohort, each up to its own target.
    pub(super) fn train(&self, task: &Task) -> Vec<(Member, RunOutcome)> {
        let mut outcomes = Vec::new();
        let (mut agents, mut slots) = (Vec::new(), Vec::new());
        for &m in &task.members {
            match self.open(m) {
                Ok((agent, envs, Opened::Train(tracker))) => {
                    agents.push(agent);
                    slots.push(Slot {
                        member: m,
                        config: self.config(m).clone(),
                        tracker,
                        envs,
                        failure: None,
                        outcome: None,
                    });
                }
                Ok((_, _, Opened::Done(outcome))) => outcomes.push((m, *outcome)),
                Err(e) => outcomes.push((
                    m,
                    RunOutcome::Failed {
                        failure: RunFailure {
                            run: m.run,
                            episode: 0,
                            error: format!("{e:#}"),
                        },
                        metrics: None,
                    },
                )),
            }
        }
        if slots.is_empty() {
            return outcomes;
        }
        let cohort = Cohort::from_agents(&agents.iter().collect::<Vec<_>>());
        drop(agents);
        let mut update = algo::update_of(self.config(task.members[0]));
        let trained = cohort
            .and_then(|mut cohort| algo::rollout::train(&mut cohort, &mut slots, update.as_mut()));
        let error = trained.err().map(|e| format!("{e:#}"));
        for mut slot in slots {
            let outcome = match (slot.outcome.take(), &error) {
                (Some(outcome), _) => outcome,
                (None, Some(message)) => slot.tracker.failed_outcome(message.clone()),
                (None, None) => unreachable!("every run leaves the cohort before it ends"),
            };
            outcomes.push((slot.member, outcome));
        }
        outcomes
    }
}

/// A run of a cohort, as the algorithms see it.
struct Slot {
    member: Member,
    /// The run's config (for its schedules).
    config: Config,
    tracker: Box<RunTracker>,
    /// One env, or a rollout run's `n_envs`.
    envs: Vec<Box<dyn Env>>,
    /// Why the run wants no more episodes before its target.
    failure: Option<String>,
    /// Set when the run has left the cohort.
    outcome: Option<RunOutcome>,
}

impl RolloutRun for Slot {
    fn parts(&mut self) -> (&mut [Box<dyn Env>], &mut RunRngs, &mut RolloutState) {
        let state = &mut self.tracker.state;
        let rollout = state
            .rollout
            .as_mut()
            .expect("a training run's state has its rollout state");
        (&mut self.envs, &mut state.rngs, rollout)
    }

    fn wants(&self, in_flight: usize) -> bool {
        self.failure.is_none() && self.outcome.is_none() && self.tracker.wants(in_flight)
    }

    fn settings(&self) -> AgentSettings {
        AgentSettings::for_episode(
            &self.config,
            self.tracker.state.record.episodes,
            self.tracker.state.record.env_steps,
        )
    }

    fn episode_done(&mut self, episode: EpisodeResult) {
        self.tracker.record_episode(episode);
    }

    fn rollout_done(&mut self, steps: u64, cohort: &Cohort, index: usize) {
        if self.tracker.record_steps(steps)
            && let Err(e) = self.tracker.save(&cohort.agent(index))
        {
            self.failure = Some(format!("{e:#}"));
        }
    }

    fn failed(&mut self, error: anyhow::Error) {
        self.failure = Some(format!("{error:#}"));
    }

    fn not_replayed(&mut self, lost: Unreplayed) {
        let run = self.member.run;
        self.tracker.warn(&format!(
            "warning: {} run {run}: env {} could not be replayed to where its checkpoint left it ({}); it starts a fresh episode, and the {} steps of the one it was in are in no episode (run-{run}/{} lists it under not_replayed)",
            self.config.name,
            lost.env,
            lost.why,
            lost.steps,
            crate::experiment::METRICS_FILE,
        ));
        let env_steps = self.tracker.state.record.env_steps;
        self.tracker
            .state
            .record
            .not_replayed
            .push(crate::record::NotReplayed { env_steps, lost });
    }

    fn interrupted(&mut self) {
        self.outcome = Some(self.tracker.interrupted_outcome());
    }

    fn leave(&mut self, cohort: &Cohort, index: usize) {
        if self.outcome.is_some() {
            // Interrupted: it stays at its last checkpoint.
            return;
        }
        self.outcome = Some(match self.failure.take() {
            Some(message) => self.tracker.failed_outcome(message),
            None => self
                .tracker
                .finish(&cohort.agent(index))
                .unwrap_or_else(|e| self.tracker.failed_outcome(format!("{e:#}"))),
        });
    }
}
