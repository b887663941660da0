//! One run being trained: its state, checkpoint and derived files (logs, `metrics.json`),
//! written in an order a kill cannot make inconsistent, and healed where one did.

use super::preflight::check_fits;
use crate::algo::rollout::RolloutState;
use crate::algo::{Agent, EpisodeResult};
use crate::checkpoint::{self, RunState};
use crate::config::{Budget, Config};
use crate::experiment::{CHECKPOINT_FILE, METRICS_FILE, run_dir};
use crate::jobs::RunOutcome;
use crate::metrics::{CheckpointMark, FINAL_WINDOW, RunFailure, RunMetrics};
use crate::progress::{ProgressBoard, RunProgress};
use crate::signal;
use crate::util::{read_json, tail_mean, write_json_atomic};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A run's logs and `metrics.json` as its checkpoint's `state` makes them, `metrics.json`
/// last (see [`RunTracker::save`]).
fn write_derived_files(rdir: &Path, state: &RunState) -> Result<()> {
    crate::logs::write_run_logs(rdir, state)?;
    write_json_atomic(
        &rdir.join(METRICS_FILE),
        &RunMetrics::of(&state.record, None),
    )
}

/// Rewrites a run's logs and `metrics.json` from its checkpoint's `state` where
/// `metrics.json` is missing or does not belong to it (a kill inside a save); true if it
/// did.
fn heal_run_files(rdir: &Path, state: &RunState) -> Result<bool> {
    let path = rdir.join(METRICS_FILE);
    let current = path.exists()
        && read_json::<RunMetrics>(&path)
            .is_ok_and(|m| crate::metrics::metrics_are_current(&m, &state.record));
    if !current {
        write_derived_files(rdir, state)?;
    }
    Ok(!current)
}

/// One run being trained: its state, checkpoint and metrics files and progress bar.
pub struct RunTracker {
    pub state: RunState,
    target: Budget,
    checkpoint_every: usize,
    rdir: PathBuf,
    ckpt: PathBuf,
    progress: RunProgress,
    started: Instant,
    wall_before: f64,
    steps_before: u64,
    /// Updates per rollout of `n_steps` (a2c, ppo), not per episode or per step.
    per_rollout: bool,
    /// Episodes and env steps in the last checkpoint written.
    saved_at: usize,
    saved_steps: u64,
    /// That checkpoint's mark (a failed run's metrics name it).
    saved_mark: CheckpointMark,
}

/// A run opened for training.
pub enum Opened {
    Train(Box<RunTracker>),
    /// Already at its target: nothing to do.
    Done(Box<RunOutcome>),
}

impl RunTracker {
    /// Opens run `run` of the experiment in `dir`: restores `agent` (fresh for the run's
    /// seed) from the run's checkpoint, or writes the episode-0 checkpoint of the fresh
    /// agent, so that a run always has a checkpoint to fall back to.
    pub fn open(
        dir: &Path,
        config: &Config,
        run: usize,
        target: Budget,
        board: &ProgressBoard,
        label: String,
        agent: &mut Agent,
    ) -> Result<Opened> {
        let seed = config.run_seed(run)?;
        let rdir = run_dir(dir, run);
        std::fs::create_dir_all(&rdir)
            .with_context(|| format!("cannot create {}", rdir.display()))?;
        let ckpt = rdir.join(CHECKPOINT_FILE);
        let resumed = ckpt.exists();
        let state = if resumed {
            let mut state = checkpoint::load_into(&ckpt, agent)?;
            check_fits(&ckpt, &state, config, run)?;
            if state.rollout.is_none() {
                // A reinforce or actor-critic checkpoint written before every algorithm ran
                // on the rollout driver: its one env between episodes, on the env stream.
                state.rollout = Some(RolloutState::between_episodes(
                    state.rngs.env.clone(),
                    config,
                    agent.obs_dim,
                ));
            }
            if heal_run_files(&rdir, &state)? {
                board.println(&format!(
                    "{label}: {METRICS_FILE} did not belong to {CHECKPOINT_FILE} (a kill between their writes); rewritten from the checkpoint"
                ));
            }
            if state.record.diagnostics.is_empty() {
                // A checkpoint from before diagnostics: they start where it left off.
                state.record.diagnostics.first_episode = state.record.episodes;
            }
            state
        } else {
            let rollout = RolloutState::new(seed, config, agent.obs_dim);
            RunState::fresh(config, run, seed, Some(rollout))
        };
        // From now on the checkpoint vouches for this config (preflight checked it).
        let mut state = state;
        state.config = Some(config.trained_value());
        if target.reached(state.record.episodes, state.record.env_steps) {
            return Ok(Opened::Done(Box::new(RunOutcome::AlreadyDone(
                RunMetrics::of(&state.record, None),
            ))));
        }
        let mut tracker = RunTracker {
            progress: board.run(
                label,
                target.position(state.record.episodes, state.record.env_steps),
                target.total(),
                target.in_steps(),
            ),
            started: Instant::now(),
            wall_before: state.record.wall_seconds,
            steps_before: state.record.env_steps,
            saved_at: state.record.episodes,
            saved_steps: state.record.env_steps,
            per_rollout: config.rollout().is_some(),
            saved_mark: CheckpointMark::of(&state.record),
            state,
            target,
            checkpoint_every: config.checkpoint_every,
            rdir,
            ckpt,
        };
        if !resumed {
            tracker.save(agent)?;
        }
        Ok(Opened::Train(Box::new(tracker)))
    }

    /// Whether the run should go on besides the `in_flight` episodes its envs are in: below
    /// its target counting them (a step budget counts the steps done), and no stop signal.
    pub fn wants(&self, in_flight: usize) -> bool {
        let state = &self.state.record;
        !self
            .target
            .reached(state.episodes + in_flight, state.env_steps)
            && !signal::stop_requested()
    }

    /// Whether the run has reached its target.
    fn reached(&self) -> bool {
        self.target
            .reached(self.state.record.episodes, self.state.record.env_steps)
    }

    /// Records a finished episode (its steps are counted by [`RunTracker::record_steps`]).
    pub fn record_episode(&mut self, episode: EpisodeResult) {
        let state = &mut self.state;
        state.record.returns.push(episode.ret);
        state.record.lengths.push(episode.length);
        state.record.diagnostics.push(&episode.diagnostics);
        state.record.episodes += 1;
        self.show_progress();
    }

    /// Records an update's `steps` env steps; true if a checkpoint is due now: every
    /// `checkpoint_every` episodes (at the first update after), and at a rollout run's
    /// target (an episodic run's last checkpoint is written when it leaves, after its
    /// envs' last episodes: [`RunTracker::finish`]). A run that updates per episode or per
    /// step shows its progress per episode, a rollout run per rollout.
    pub fn record_steps(&mut self, steps: u64) -> bool {
        self.state.record.env_steps += steps;
        if self.per_rollout {
            self.show_progress();
        }
        self.state.record.episodes / self.checkpoint_every > self.saved_at / self.checkpoint_every
            || (self.per_rollout && self.reached())
    }

    /// Prints a line about the run above its progress bar.
    pub fn warn(&self, line: &str) {
        self.progress.println(line);
    }

    fn show_progress(&mut self) {
        let state = &self.state;
        let rate = (state.record.env_steps - self.steps_before) as f64
            / self.started.elapsed().as_secs_f64().max(1e-9);
        self.progress.update(
            self.target
                .position(state.record.episodes, state.record.env_steps),
            tail_mean(&state.record.returns, FINAL_WINDOW),
            tail_mean(&state.record.diagnostics.entropy, FINAL_WINDOW),
            rate,
        );
    }

    /// Writes the checkpoint (the run's networks and optimisers are `agent`'s), then the
    /// files derived from it: the logs, and `metrics.json` last. The checkpoint is the
    /// run's truth; `metrics.json` matching it vouches for the logs too, so a kill between
    /// any two of the writes is healed on the next open ([`heal_run_files`]) and never read
    /// ([`current_metrics`](crate::metrics::current_metrics)).
    pub fn save(&mut self, agent: &Agent) -> Result<()> {
        self.state.record.wall_seconds = self.wall_before + self.started.elapsed().as_secs_f64();
        checkpoint::save(&self.ckpt, agent, &self.state)?;
        self.saved_at = self.state.record.episodes;
        self.saved_steps = self.state.record.env_steps;
        self.saved_mark = CheckpointMark::of(&self.state.record);
        write_derived_files(&self.rdir, &self.state)
    }

    /// The outcome of a run whose next episode failed: its metrics so far, with the error,
    /// go to its `metrics.json` (its last good checkpoint stays as it is).
    pub fn failed_outcome(&mut self, error: String) -> RunOutcome {
        self.progress.finish();
        let episode = self.state.record.episodes + 1;
        let error = format!("{error} (last good checkpoint: episode {})", self.saved_at);
        self.state.record.wall_seconds = self.wall_before + self.started.elapsed().as_secs_f64();
        let mut metrics = RunMetrics::of(&self.state.record, Some(error.clone()));
        metrics.last_checkpoint = Some(self.saved_mark);
        let error = match write_json_atomic(&self.rdir.join(METRICS_FILE), &metrics) {
            Ok(()) => error,
            Err(e) => format!("{error}; and {e:#}"),
        };
        RunOutcome::Failed {
            failure: RunFailure {
                run: self.state.record.run,
                episode,
                error,
            },
            metrics: Some(metrics),
        }
    }

    /// The outcome of a run whose episode a stop interrupted: the run as its last
    /// checkpoint holds it (nothing is saved mid-episode; resume plays the episodes since
    /// that checkpoint again, exactly).
    pub fn interrupted_outcome(&mut self) -> RunOutcome {
        self.progress.finish();
        match checkpoint::load_state(&self.ckpt) {
            Ok(state) => RunOutcome::Stopped(RunMetrics::of(&state.record, None)),
            Err(e) => self.failed_outcome(format!("{e:#}")),
        }
    }

    /// Ends the run: at its target, or stopped by a signal (checkpointed first).
    pub fn finish(&mut self, agent: &Agent) -> Result<RunOutcome> {
        let stopped = !self.reached();
        if (self.saved_at, self.saved_steps)
            != (self.state.record.episodes, self.state.record.env_steps)
        {
            self.save(agent)?;
        }
        self.progress.finish();
        let metrics = RunMetrics::of(&self.state.record, None);
        Ok(if stopped {
            RunOutcome::Stopped(metrics)
        } else {
            RunOutcome::Finished(metrics)
        })
    }
}
