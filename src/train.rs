//! The trainer: trains the seeded runs of one or more experiments, grouped into tasks (runs
//! of one shape trained together as a cohort, see `algo`), on worker processes or threads,
//! checkpointing as it goes; then writes each experiment's `summary.json`. Each run has its
//! own env, RNG streams, optimiser state and files, so that its metrics depend only on its
//! config and seed, not on the tasks or the number of jobs.

use crate::algo::rollout::{RolloutRun, RolloutState};
use crate::algo::{self, Agent, AgentSettings, Cohort, EpisodeResult};
use crate::checkpoint::{self, RunState};
use crate::config::{Algorithm, Budget, Config, OptimizerConfig};
use crate::env::Env;
use crate::experiment::{
    CHECKPOINT_FILE, CONFIG_CHANGES_FILE, METRICS_FILE, SUMMARY_FILE, run_dir,
};
use crate::jobs::{Member, RunOutcome, Task, WorkerJob};
use crate::metrics::{CheckpointMark, FINAL_WINDOW, RunFailure, RunMetrics, Summary};
use crate::progress::{ProgressBoard, RunProgress};
use crate::rng::RunRngs;
use crate::signal;
use crate::util::{read_json, tail_mean, write_json_atomic};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How an experiment is executed.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Tasks trained at the same time.
    pub jobs: usize,
    /// No progress output.
    pub quiet: bool,
    /// Train each run up to this budget (default: the config's `episodes` or `env_steps`).
    pub target: Option<Budget>,
    /// Train only this run (the others are left as they are).
    pub only_run: Option<usize>,
    /// Run parallel jobs as child processes of this `pgrl` binary (`worker.rs`: Burn's
    /// autodiff serialises threads of one process); `None`: as threads of this process.
    pub worker_exe: Option<PathBuf>,
    /// Continue runs whose checkpoint was trained with another config (`resume --force`:
    /// the change is recorded in `config-changes.jsonl`); else such a run is refused.
    pub accept_config_changes: bool,
}

impl TrainOptions {
    /// The options of a `pgrl` subcommand: jobs as worker processes of the running binary.
    /// On Linux that is `/proc/self/exe`, which stays the running executable even when its
    /// file is rebuilt or deleted during a long sweep (workers never mix two builds).
    pub fn for_cli(jobs: Option<usize>, quiet: bool) -> Self {
        let proc_self = Path::new("/proc/self/exe");
        let worker_exe = if proc_self.exists() {
            Some(proc_self.to_path_buf())
        } else {
            std::env::current_exe().ok()
        };
        Self {
            jobs: jobs.unwrap_or_else(default_jobs),
            quiet,
            worker_exe,
            ..Self::default()
        }
    }
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            jobs: default_jobs(),
            quiet: true,
            target: None,
            only_run: None,
            worker_exe: None,
            accept_config_changes: false,
        }
    }
}

/// The number of cores.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The result of training one experiment.
#[derive(Debug, Clone)]
pub struct ExperimentOutcome {
    pub runs: Vec<RunOutcome>,
    pub summary: Option<Summary>,
    /// `summary.json` was missing, unreadable or not the summary of the runs' files, and was rebuilt
    /// although no run trained.
    pub summary_repaired: bool,
}

impl ExperimentOutcome {
    /// A signal stopped runs (checkpointed) or kept them from starting.
    pub fn stopped(&self) -> bool {
        self.runs
            .iter()
            .any(|r| matches!(r, RunOutcome::Stopped(_) | RunOutcome::NotStarted { .. }))
    }
    pub fn failures(&self) -> Vec<&RunFailure> {
        self.runs
            .iter()
            .filter_map(|r| match r {
                RunOutcome::Failed { failure, .. } => Some(failure),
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

/// Trains every run of the experiment in `dir` (created with
/// [`create_experiment`](crate::experiment::create_experiment)) up to the target, resuming
/// each from its checkpoint if it has one.
pub fn run_experiment(
    dir: &Path,
    config: &Config,
    options: &TrainOptions,
) -> Result<ExperimentOutcome> {
    let mut outcomes = run_experiments(&[(config.clone(), dir.to_path_buf())], options)?;
    Ok(outcomes.remove(0))
}

/// Trains several experiments (e.g. the points of a sweep) at once: runs that may share a
/// cohort (see [`plan_tasks`]) share one, across experiments. Returns each experiment's
/// outcome, in order; every run's results are those it gets when its own experiment is
/// trained by itself. After a stop signal no new task starts.
pub fn run_experiments(
    experiments: &[(Config, PathBuf)],
    options: &TrainOptions,
) -> Result<Vec<ExperimentOutcome>> {
    let mut members = Vec::new();
    for (exp, (config, dir)) in experiments.iter().enumerate() {
        preflight(dir, config, options.accept_config_changes)?;
        let runs = match options.only_run {
            Some(k) => vec![k],
            None => (0..config.runs).collect(),
        };
        members.extend(runs.into_iter().map(|run| Member { exp, run }));
    }
    let jobs = options.jobs.max(1);
    let tasks = plan_tasks(experiments, &members, jobs, options.only_run.is_some());
    let board = ProgressBoard::new(options.quiet);
    let labelled = experiments.len() > 1;
    // One process trains one task at a time without contention; several at once only
    // scale in separate processes (`worker.rs`).
    let processes = options
        .worker_exe
        .as_ref()
        .filter(|_| jobs > 1 && tasks.len() > 1);
    let trainer = Trainer {
        experiments,
        target: options.target,
        board: &board,
        labelled,
    };
    let trained = crate::util::parallel_map(&tasks, jobs, |task| {
        if signal::stop_requested() {
            return task
                .members
                .iter()
                .map(|m| (*m, RunOutcome::NotStarted { run: m.run }))
                .collect();
        }
        let trained = match processes {
            Some(exe) => crate::worker::train_in_process(
                exe,
                &WorkerJob {
                    experiments: experiments.to_vec(),
                    target: options.target,
                    labelled,
                    task: task.clone(),
                },
                &board,
            ),
            None => trainer.train(task),
        };
        for (m, outcome) in &trained {
            if let RunOutcome::Failed { failure, .. } = outcome
                && !options.quiet
            {
                let label = trainer.label(*m);
                let line = failure.describe();
                let line = line
                    .strip_prefix(&format!("run {}", m.run))
                    .unwrap_or(&line);
                board.println(&format!("{label}{line}"));
            }
        }
        trained
    });
    let mut outcomes: Vec<Vec<Option<RunOutcome>>> = experiments
        .iter()
        .map(|(c, _)| vec![None; c.runs])
        .collect();
    for (m, outcome) in trained.into_iter().flatten() {
        outcomes[m.exp][m.run] = Some(outcome);
    }
    experiments
        .iter()
        .zip(outcomes)
        .map(|((config, dir), runs)| {
            let failures: Vec<String> = runs
                .iter()
                .flatten()
                .filter_map(|o| match o {
                    RunOutcome::Failed { failure, .. } => Some(failure.describe()),
                    _ => None,
                })
                .collect();
            // Without a summary (a full disk, say) the caller reports only that error: the
            // runs' failures, which `-q` kept off the progress board, come first.
            summarize(dir, config, runs).inspect_err(|_| {
                if options.quiet {
                    for f in &failures {
                        eprintln!("error: {}: {f}", dir.display());
                    }
                }
            })
        })
        .collect()
}

/// Trains a worker process's job in this process, reporting progress on `board`.
pub fn train_job(job: &WorkerJob, board: &ProgressBoard) -> Vec<(Member, RunOutcome)> {
    Trainer {
        experiments: &job.experiments,
        target: job.target,
        board,
        labelled: job.labelled,
    }
    .train(&job.task)
}

/// Groups the runs into tasks. Runs share a cohort where that is both faster and exactly
/// what each computes alone: one-step actor-critic (an update per step, so per-op overhead
/// dominates and a cohort shares it), more runs than jobs, same shapes — split into `jobs`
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
        let gains = group
            .iter()
            .all(|m| config(m).algorithm == Algorithm::ActorCritic);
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

/// A run's envs: one, or a rollout run's `n_envs`.
type Envs = Vec<Box<dyn Env>>;

/// Trains tasks; shared by the worker threads.
struct Trainer<'a> {
    experiments: &'a [(Config, PathBuf)],
    target: Option<Budget>,
    board: &'a ProgressBoard,
    /// Progress labels name the experiment (several experiments at once).
    labelled: bool,
}

impl Trainer<'_> {
    fn label(&self, m: Member) -> String {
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
    fn train(&self, task: &Task) -> Vec<(Member, RunOutcome)> {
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

/// The summary of an experiment's runs, written to `summary.json` when any run trained or
/// the file is missing, unreadable or not the summary of the runs (so that it heals). `None` in
/// `outcomes`: a run not trained now (left alone by a one-run resume), whose saved metrics
/// still belong in the summary.
fn summarize(
    dir: &Path,
    config: &Config,
    outcomes: Vec<Option<RunOutcome>>,
) -> Result<ExperimentOutcome> {
    let mut runs: Vec<RunOutcome> = Vec::with_capacity(config.runs);
    // What the summary is made of: a run that did not start now (a stop came first) is
    // there with what its files hold.
    let mut summarized: Vec<RunOutcome> = Vec::with_capacity(config.runs);
    for (run, outcome) in outcomes.into_iter().enumerate() {
        match outcome {
            Some(RunOutcome::NotStarted { run }) => {
                summarized.extend(saved_outcome(dir, run)?);
                runs.push(RunOutcome::NotStarted { run });
            }
            Some(o) => {
                summarized.push(o.clone());
                runs.push(o);
            }
            None => {
                if let Some(o) = saved_outcome(dir, run)? {
                    summarized.push(o.clone());
                    runs.push(o);
                }
            }
        }
    }
    let summary = summary_of_outcomes(config, &summarized);
    let trained = !runs.iter().all(|r| matches!(r, RunOutcome::AlreadyDone(_)));
    let repaired = !trained && summary_is_stale(dir, &summary);
    if (trained || repaired) && !summarized.is_empty() {
        write_json_atomic(&dir.join(SUMMARY_FILE), &summary)?;
    }
    Ok(ExperimentOutcome {
        runs,
        summary: (!summarized.is_empty()).then_some(summary),
        summary_repaired: repaired && !summarized.is_empty(),
    })
}

/// The summary of an experiment from its runs' files (`None`: no run has any), rebuilding
/// `summary.json` where it is missing, unreadable or not the summary of the runs.
pub fn summary_from_files(dir: &Path, config: &Config) -> Result<Option<Summary>> {
    Ok(summarize(dir, config, vec![None; config.runs])?.summary)
}

/// The summary of an experiment's runs as their files hold them now (`None`: no run has
/// any), writing nothing (for a reader while another process holds the experiment).
pub fn current_summary(dir: &Path, config: &Config) -> Result<Option<Summary>> {
    let mut runs = Vec::new();
    for run in 0..config.runs {
        runs.extend(saved_outcome(dir, run)?);
    }
    Ok((!runs.is_empty()).then(|| summary_of_outcomes(config, &runs)))
}

/// The summary of an experiment's run outcomes (runs without metrics are left out).
fn summary_of_outcomes(config: &Config, outcomes: &[RunOutcome]) -> Summary {
    let runs: Vec<RunMetrics> = outcomes
        .iter()
        .filter_map(|o| o.metrics().cloned())
        .collect();
    let mut summary = Summary::from_runs(
        &config.name,
        &config.env.label(),
        config.algorithm.as_str(),
        &runs,
    );
    summary.failed_runs = outcomes
        .iter()
        .filter_map(|o| match o {
            RunOutcome::Failed { failure, .. } => Some(failure.clone()),
            _ => None,
        })
        .collect();
    summary
}

/// A run's outcome as its files tell it: its metrics (with the error of a run that failed),
/// or its checkpoint's state; `None` if it has neither.
fn saved_outcome(dir: &Path, run: usize) -> Result<Option<RunOutcome>> {
    let rdir = run_dir(dir, run);
    let metrics = match crate::metrics::current_metrics(&rdir) {
        Ok(Some(m)) => m,
        Ok(None) => return Ok(None),
        // An unreadable metrics.json: the checkpoint's record, as before.
        Err(_) if rdir.join(CHECKPOINT_FILE).exists() => RunMetrics::of(
            &checkpoint::load_state(&rdir.join(CHECKPOINT_FILE))?.record,
            None,
        ),
        Err(_) => return Ok(None),
    };
    Ok(Some(match &metrics.error {
        Some(error) => RunOutcome::Failed {
            failure: RunFailure {
                run,
                episode: metrics.record.episodes + 1,
                error: error.clone(),
            },
            metrics: Some(metrics),
        },
        None => RunOutcome::AlreadyDone(metrics),
    }))
}

/// Whether `summary.json` is missing, unreadable, or not the summary of the runs as their
/// files hold them now (`current`): a kill before it was written, or after a run's later
/// checkpoint.
fn summary_is_stale(dir: &Path, current: &Summary) -> bool {
    read_json::<Summary>(&dir.join(SUMMARY_FILE)).map_or(true, |s| s != *current)
}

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

/// Refuses (exit 2) a config whose networks or rollout are too large for its env's `shape`
/// ([`Config::check_sizes`]), and a policy distribution that does not fit its actions.
pub fn check_size_limits(config: &Config, shape: &crate::env::EnvShape) -> Result<()> {
    let head = algo::distribution::PolicyHead::new(&config.policy, &shape.action_space)
        .map_err(crate::error::refused)?;
    let action_values = match &shape.action_space {
        crate::env::ActionSpace::Discrete(_) => 1,
        crate::env::ActionSpace::Box { low, .. } => low.len(),
    };
    config.check_sizes(shape.observation_dim, head.outputs(), action_values)
}

/// Loads every existing checkpoint of the experiment once before any training starts, so
/// that a corrupt checkpoint or one that does not fit the config is one clear error and
/// nothing is touched.
fn preflight(dir: &Path, config: &Config, accept_changes: bool) -> Result<()> {
    let shape = config.env.shape()?;
    check_size_limits(config, &shape)?;
    for run in 0..config.runs {
        let rdir = run_dir(dir, run);
        let ckpt = rdir.join(CHECKPOINT_FILE);
        if ckpt.exists() {
            let state = checkpoint::load_state(&ckpt)?;
            let changed = state
                .config
                .as_ref()
                .map(|trained| crate::config::differing_keys(trained, &config.trained_value()))
                .unwrap_or_default();
            refuse_changes_not_honoured(dir, &state, config, &changed)?;
            let mut agent = Agent::for_shape(config, &shape, 0)?;
            checkpoint::load_into(&ckpt, &mut agent).map_err(|e| {
                let shaping: Vec<&str> = changed
                    .iter()
                    .map(|(k, _, _)| k.as_str())
                    .filter(|k| ["env.", "policy.", "value."].iter().any(|p| k.starts_with(p)))
                    .collect();
                if shaping.is_empty() {
                    e
                } else {
                    crate::error::Refused(format!(
                        "{}: run {run} cannot continue with the edited {}: its checkpoint's networks do not fit the new shapes ({e:#}); restore {}, or start over with `pgrl train --force`",
                        dir.display(),
                        shaping.join(", "),
                        crate::experiment::CONFIG_FILE
                    ))
                    .into()
                }
            })?;
            check_fits(&ckpt, &state, config, run)?;
            check_same_config(dir, &state, &changed, accept_changes)?;
        } else if rdir.join(METRICS_FILE).exists() {
            bail!(
                "{} has metrics but no {CHECKPOINT_FILE}: it cannot be continued (restore the checkpoint, or start over with --force)",
                rdir.display()
            );
        }
    }
    Ok(())
}

/// Refuses a run whose checkpoint was trained with another config than this one (a
/// `config.json` edited by hand between train and resume), naming the keys; with
/// `accept`, records the change instead and lets the run continue with the new values.
fn check_same_config(
    dir: &Path,
    state: &RunState,
    changed: &[(String, serde_json::Value, serde_json::Value)],
    accept: bool,
) -> Result<()> {
    if changed.is_empty() {
        return Ok(());
    }
    let shown: Vec<String> = changed
        .iter()
        .map(|(k, was, now)| format!("{k} ({})", describe_change(was, now)))
        .collect();
    if !accept {
        return Err(crate::error::Refused(format!(
            "{}: {} differs from the config run {}'s checkpoint was trained with: {}; restore it, or `pgrl resume --force` to continue with the new values",
            dir.display(),
            crate::experiment::CONFIG_FILE,
            state.record.run,
            shown.join(", ")
        ))
        .into());
    }
    let record = serde_json::json!({
        "run": state.record.run,
        "episode": state.record.episodes,
        "changed": changed
            .iter()
            .map(|(k, was, now)| (k.clone(), serde_json::json!({"was": was, "now": now})))
            .collect::<serde_json::Map<_, _>>(),
    });
    let path = dir.join(CONFIG_CHANGES_FILE);
    let mut line = record.to_string();
    line.push('\n');
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| std::io::Write::write_all(&mut f, line.as_bytes()))
        .with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!(
        "--force: run {} continues from episode {} with a changed config: {} (recorded in {})",
        state.record.run,
        state.record.episodes,
        shown.join(", "),
        path.display()
    );
    Ok(())
}

/// "trained with 1, now 2", saying "not set" for an absent key (`null` in the diff).
fn describe_change(was: &serde_json::Value, now: &serde_json::Value) -> String {
    let shown = |v: &serde_json::Value| match v {
        serde_json::Value::Null => "not set".to_string(),
        v => v.to_string(),
    };
    match was {
        serde_json::Value::Null => format!("not set when trained, now {}", shown(now)),
        _ => format!("trained with {was}, now {}", shown(now)),
    }
}

/// Why an edit of `key` between train and resume cannot take effect on a run resumed from
/// its checkpoint (`None`: it can; the networks' shapes are checked as the checkpoint
/// loads).
fn not_honoured(key: &str) -> Option<&'static str> {
    let is = |prefix: &str| key == prefix || key.starts_with(&format!("{prefix}."));
    if is("n_envs") {
        Some("the checkpoint holds where each of its envs is in its episode")
    } else if is("env.name") || is("env.file") || is("env.gymnasium") {
        Some("the run was trained on another env")
    } else if is("policy.hidden") || is("value.hidden") || is("policy.distribution") {
        Some("the checkpoint's networks have the trained shapes")
    } else if is("policy.output_init_scale")
        || is("policy.output_init_bias")
        || is("value.output_init_scale")
        || is("value.output_init_bias")
        || is("policy.log_std.init")
    {
        Some(
            "it sets only a fresh network's initial weights, and a resumed run's come from its checkpoint",
        )
    } else if is("normalize") {
        Some("the checkpoint holds the normalisation statistics the run was trained with")
    } else {
        None
    }
}

/// Refuses (exit 2, with or without `--force`) the edits of `config.json` that a resume
/// cannot honour, naming each key and why, before anything is written or recorded; and an
/// `env.max_episode_steps` lowered to or below the steps an env of a rollout run is into
/// its episode (its replay would be cut short).
fn refuse_changes_not_honoured(
    dir: &Path,
    state: &RunState,
    config: &Config,
    changed: &[(String, serde_json::Value, serde_json::Value)],
) -> Result<()> {
    let refused: Vec<String> = changed
        .iter()
        .filter_map(|(k, was, now)| {
            not_honoured(k).map(|why| format!("{k} ({}): {why}", describe_change(was, now)))
        })
        .collect();
    if !refused.is_empty() {
        return Err(crate::error::Refused(format!(
            "{}: run {} cannot continue with an edited {}; restore {}, or start over with `pgrl train --force`",
            dir.display(),
            state.record.run,
            refused.join("; "),
            crate::experiment::CONFIG_FILE
        ))
        .into());
    }
    let cap_changed = changed.iter().any(|(k, _, _)| k == "env.max_episode_steps");
    if let (true, Some(rollout), Some(cap)) = (
        cap_changed,
        &state.rollout,
        config.env.options().max_episode_steps,
    ) && let Some((i, env)) = rollout
        .envs
        .iter()
        .enumerate()
        .find(|(_, e)| e.actions.len() >= cap)
    {
        return Err(crate::error::Refused(format!(
            "{}: env.max_episode_steps: {cap} is at or below the {} steps env {i} of run {} is into its episode, which a resume replays; restore {}, or raise it",
            dir.display(),
            env.actions.len(),
            state.record.run,
            crate::experiment::CONFIG_FILE
        ))
        .into());
    }
    Ok(())
}

/// Refuses a checkpoint that the config does not vouch for: another run's seed, env or
/// algorithm (the network shapes are checked when it loads).
fn check_fits(ckpt: &Path, state: &RunState, config: &Config, run: usize) -> Result<()> {
    let seed = config.run_seed(run)?;
    if state.record.seed != seed || state.record.run != run {
        bail!(
            "checkpoint {} belongs to run {} (seed {}), not run {run} (seed {seed}) of this config",
            ckpt.display(),
            state.record.run,
            state.record.seed
        );
    }
    if let Some(env) = &state.env
        && *env != config.env.label()
    {
        bail!(
            "checkpoint {} was trained on env {env}, not {}",
            ckpt.display(),
            config.env.label()
        );
    }
    if let Some(algorithm) = &state.algorithm
        && algorithm != config.algorithm.as_str()
    {
        bail!(
            "checkpoint {} was trained with {algorithm}, not {}",
            ckpt.display(),
            config.algorithm.as_str()
        );
    }
    Ok(())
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
