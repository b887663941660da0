//! The trainer: trains the seeded runs of one or more experiments, grouped into tasks (runs
//! of one shape trained together as a cohort, see `algo`), on worker processes or threads,
//! checkpointing as it goes; then writes each experiment's `summary.json`. Each run has its
//! own env, RNG streams, optimiser state and files, so that its metrics depend only on its
//! config and seed, not on the tasks or the number of jobs.
//!
//! Here: the options and the running of experiments and worker jobs. [`plan`]: which runs
//! share a cohort. [`preflight`]: the checks before anything is written. [`slots`]: the
//! trainer of a task and its run slots on the rollout driver. [`tracker`]: one run's
//! checkpoint and derived files. [`summary`]: an experiment's outcome and `summary.json`.

mod plan;
mod preflight;
mod slots;
mod summary;
mod tracker;

use crate::config::{Budget, Config};
use crate::jobs::{Member, RunOutcome, Task, WorkerJob};
use crate::progress::ProgressBoard;
use crate::signal;
use anyhow::Result;
use std::path::{Path, PathBuf};

pub use plan::plan_tasks;
pub use preflight::{check_action_mask, check_size_limits};
use slots::Trainer;
use summary::summarize;
pub use summary::{ExperimentOutcome, current_summary, summary_from_files};
pub use tracker::{Opened, RunTracker};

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
        preflight::preflight(dir, config, options.accept_config_changes)?;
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
    // The machine's cores over the runs training at once: what `env.workers` may spread a
    // run's Gymnasium envs over when it is unset.
    let at_once = jobs.min(tasks.len()).max(1);
    let cores_per_run = |task: &Task| (default_jobs() / (at_once * task.members.len())).max(1);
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
                    cores_per_run: cores_per_run(task),
                },
                &board,
            ),
            None => {
                crate::env::gymnasium::set_cores_per_run(cores_per_run(task));
                trainer.train(task)
            }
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
    crate::env::gymnasium::set_cores_per_run(job.cores_per_run);
    Trainer {
        experiments: &job.experiments,
        target: job.target,
        board,
        labelled: job.labelled,
    }
    .train(&job.task)
}
