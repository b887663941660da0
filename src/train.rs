//! The trainer: runs the seeded runs of an experiment on worker threads, each run alone
//! with its own env, agent and RNGs (so its metrics depend only on the config and its
//! seed), checkpointing as it goes; then writes `summary.json`.

use crate::algo::Agent;
use crate::checkpoint::{self, CHECKPOINT_FILE, RunState};
use crate::config::Config;
use crate::env::{self, Env};
use crate::metrics::{FINAL_WINDOW, RunMetrics, Summary};
use crate::progress::ProgressBoard;
use crate::rng::RunRngs;
use crate::util::{tail_mean, write_json_atomic};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

pub const CONFIG_FILE: &str = "config.json";
pub const SUMMARY_FILE: &str = "summary.json";
pub const METRICS_FILE: &str = "metrics.json";

/// Set by the first Ctrl-C / SIGTERM: runs stop after their current episode.
pub static STOP: AtomicBool = AtomicBool::new(false);

/// How an experiment is executed.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Runs trained at the same time (threads).
    pub jobs: usize,
    /// No progress output.
    pub quiet: bool,
    /// Train each run up to this many episodes (default: the config's `episodes`).
    pub target_episodes: Option<usize>,
    /// Train only this run (the others are left as they are).
    pub only_run: Option<usize>,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            jobs: default_jobs(),
            quiet: true,
            target_episodes: None,
            only_run: None,
        }
    }
}

/// The number of cores.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// What became of one run.
#[derive(Debug, Clone)]
pub enum RunOutcome {
    /// Reached the target.
    Finished(RunMetrics),
    /// Stopped by a signal after a complete episode (checkpoint written).
    Stopped(RunMetrics),
    /// Was already at the target: nothing changed.
    AlreadyDone(RunMetrics),
    /// Failed (e.g. diverged); its last good checkpoint is kept.
    Failed { run: usize, message: String },
}

/// The result of [`run_experiment`].
#[derive(Debug, Clone)]
pub struct ExperimentOutcome {
    pub runs: Vec<RunOutcome>,
    pub summary: Option<Summary>,
}

impl ExperimentOutcome {
    pub fn stopped(&self) -> bool {
        self.runs
            .iter()
            .any(|r| matches!(r, RunOutcome::Stopped(_)))
    }
    pub fn failures(&self) -> Vec<(usize, &str)> {
        self.runs
            .iter()
            .filter_map(|r| match r {
                RunOutcome::Failed { run, message } => Some((*run, message.as_str())),
                _ => None,
            })
            .collect()
    }
    pub fn all_already_done(&self) -> bool {
        self.runs
            .iter()
            .all(|r| matches!(r, RunOutcome::AlreadyDone(_)))
    }
}

pub fn run_dir(dir: &Path, run: usize) -> PathBuf {
    dir.join(format!("run-{run}"))
}

/// Prepares a new experiment directory: refuses to overwrite an existing experiment unless
/// `force` (then its old runs and summary are removed), and writes the resolved config.
pub fn create_experiment(dir: &Path, config: &Config, force: bool) -> Result<()> {
    if dir.join(CONFIG_FILE).exists() {
        if !force {
            bail!(
                "{} already holds an experiment (use --force to overwrite it, or `pgrl resume {}` to continue it)",
                dir.display(),
                dir.display()
            );
        }
        for entry in
            std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?
        {
            let path = entry?.path();
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default();
            if name.starts_with("run-") && path.is_dir() {
                std::fs::remove_dir_all(&path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
            } else if [
                SUMMARY_FILE,
                CONFIG_FILE,
                "eval.json",
                crate::sweep::WALL_FILE,
            ]
            .contains(&name.as_str())
            {
                std::fs::remove_file(&path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
            }
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    write_json_atomic(&dir.join(CONFIG_FILE), config)
}

/// Reads the config of an experiment directory.
pub fn load_experiment_config(dir: &Path) -> Result<Config> {
    let path = dir.join(CONFIG_FILE);
    if !path.exists() {
        bail!(
            "{} is not a pgrl experiment (no {CONFIG_FILE})",
            dir.display()
        );
    }
    Config::load(&path)
}

/// Trains every run of the experiment in `dir` (created with [`create_experiment`]) up to
/// the target, resuming each from its checkpoint if it has one.
pub fn run_experiment(
    dir: &Path,
    config: &Config,
    options: &TrainOptions,
) -> Result<ExperimentOutcome> {
    let target = options.target_episodes.unwrap_or(config.episodes);
    preflight(dir, config)?;
    let board = ProgressBoard::new(options.quiet);
    let selected: Vec<usize> = match options.only_run {
        Some(k) => vec![k],
        None => (0..config.runs).collect(),
    };
    let next = AtomicUsize::new(0);
    let outcomes: Mutex<Vec<Option<RunOutcome>>> = Mutex::new(vec![None; config.runs]);
    let jobs = options.jobs.clamp(1, selected.len());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                while let Some(&run) = selected.get(next.fetch_add(1, Ordering::SeqCst)) {
                    let outcome = train_run(dir, config, run, target, &board).unwrap_or_else(|e| {
                        RunOutcome::Failed {
                            run,
                            message: format!("{e:#}"),
                        }
                    });
                    if let RunOutcome::Failed { message, .. } = &outcome
                        && !options.quiet
                    {
                        board.println(&format!("run {run} failed: {message}"));
                    }
                    outcomes.lock().expect("no poisoned lock")[run] = Some(outcome);
                }
            });
        }
    });
    let mut runs: Vec<RunOutcome> = Vec::with_capacity(config.runs);
    for (run, outcome) in outcomes
        .into_inner()
        .expect("no poisoned lock")
        .into_iter()
        .enumerate()
    {
        match outcome {
            Some(o) => runs.push(o),
            // A run left alone (`only_run`): its metrics still belong in the summary.
            None => {
                let ckpt = run_dir(dir, run).join(CHECKPOINT_FILE);
                if ckpt.exists() {
                    let state = checkpoint::load_state(&ckpt)?;
                    runs.push(RunOutcome::AlreadyDone(RunMetrics::from_state(
                        &state, None,
                    )));
                }
            }
        }
    }
    let metrics: Vec<RunMetrics> = runs
        .iter()
        .filter_map(|r| match r {
            RunOutcome::Finished(m) | RunOutcome::Stopped(m) | RunOutcome::AlreadyDone(m) => {
                Some(m.clone())
            }
            RunOutcome::Failed { .. } => None,
        })
        .collect();
    let summary = if metrics.is_empty() {
        None
    } else {
        let summary = Summary::from_runs(
            &config.name,
            config.env.name.as_str(),
            config.algorithm.as_str(),
            &metrics,
        );
        if !runs.iter().all(|r| matches!(r, RunOutcome::AlreadyDone(_))) {
            write_json_atomic(&dir.join(SUMMARY_FILE), &summary)?;
        }
        Some(summary)
    };
    Ok(ExperimentOutcome { runs, summary })
}

/// Loads every existing checkpoint of the experiment once before any training starts, so
/// that a corrupt checkpoint or one that does not fit the config is one clear error and
/// nothing is touched.
fn preflight(dir: &Path, config: &Config) -> Result<()> {
    let env = make_env(config)?;
    for run in 0..config.runs {
        let ckpt = run_dir(dir, run).join(CHECKPOINT_FILE);
        if ckpt.exists() {
            let mut agent = Agent::new(config, env.observation_dim(), env.num_actions(), 0);
            checkpoint::load_into(&ckpt, &mut agent)?;
        }
    }
    Ok(())
}

/// Builds the env of a config.
pub fn make_env(config: &Config) -> Result<Box<dyn Env>> {
    Ok(env::make(config.env.name.as_str(), config.env.options())?)
}

/// Trains one run up to `target` episodes, from its checkpoint if there is one.
fn train_run(
    dir: &Path,
    config: &Config,
    run: usize,
    target: usize,
    board: &ProgressBoard,
) -> Result<RunOutcome> {
    let seed = config.seed.wrapping_add(run as u64);
    let rdir = run_dir(dir, run);
    std::fs::create_dir_all(&rdir).with_context(|| format!("cannot create {}", rdir.display()))?;
    let ckpt = rdir.join(CHECKPOINT_FILE);
    let mut env = make_env(config)?;
    let mut agent = Agent::new(config, env.observation_dim(), env.num_actions(), seed);
    let mut state = if ckpt.exists() {
        let state = checkpoint::load_into(&ckpt, &mut agent)?;
        if state.seed != seed || state.run != run {
            bail!(
                "checkpoint {} belongs to run {} (seed {}), not run {run} (seed {seed})",
                ckpt.display(),
                state.run,
                state.seed
            );
        }
        state
    } else {
        RunState {
            run,
            seed,
            episodes_done: 0,
            env_steps: 0,
            wall_seconds: 0.0,
            rngs: RunRngs::new(seed),
            returns: Vec::new(),
            lengths: Vec::new(),
            policy_hidden: config.policy.hidden.clone(),
            value_hidden: config.value.hidden.clone(),
        }
    };
    if state.episodes_done >= target {
        return Ok(RunOutcome::AlreadyDone(RunMetrics::from_state(
            &state, None,
        )));
    }
    let mut progress = board.run(format!("run {run}"), state.episodes_done, target);
    let started = Instant::now();
    let wall_before = state.wall_seconds;
    let steps_before = state.env_steps;
    let mut saved_at = state.episodes_done;
    let save = |state: &mut RunState, agent: &Agent| -> Result<()> {
        state.wall_seconds = wall_before + started.elapsed().as_secs_f64();
        checkpoint::save(&ckpt, agent, state)?;
        write_json_atomic(
            &rdir.join(METRICS_FILE),
            &RunMetrics::from_state(state, None),
        )
    };
    if !ckpt.exists() {
        // Episode 0: the initial weights, so a run always has a checkpoint to fall back to.
        save(&mut state, &agent)?;
    }
    while state.episodes_done < target {
        if STOP.load(Ordering::SeqCst) {
            if saved_at != state.episodes_done {
                save(&mut state, &agent)?;
            }
            progress.finish();
            return Ok(RunOutcome::Stopped(RunMetrics::from_state(&state, None)));
        }
        agent.settings.entropy_coef = config.entropy_coef_at(state.episodes_done);
        let episode = agent
            .train_episode(env.as_mut(), &mut state.rngs)
            .with_context(|| {
                format!(
                    "diverged in episode {} (last good checkpoint kept: episode {saved_at})",
                    state.episodes_done + 1
                )
            })?;
        state.returns.push(episode.ret);
        state.lengths.push(episode.length);
        state.episodes_done += 1;
        state.env_steps += episode.length as u64;
        if state.episodes_done % config.checkpoint_every == 0 || state.episodes_done == target {
            save(&mut state, &agent)?;
            saved_at = state.episodes_done;
        }
        let rate =
            (state.env_steps - steps_before) as f64 / started.elapsed().as_secs_f64().max(1e-9);
        progress.update(
            state.episodes_done,
            tail_mean(&state.returns, FINAL_WINDOW),
            rate,
        );
    }
    progress.finish();
    Ok(RunOutcome::Finished(RunMetrics::from_state(&state, None)))
}
