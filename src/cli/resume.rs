//! `pgrl resume`: continue an experiment's (or one run's) unfinished runs exactly.

use crate::config::Budget;
use crate::error::Refused;
use crate::experiment::{CONFIG_FILE, DirLock, add_wall_time, load_experiment_config};
use crate::signal;
use crate::train::{TrainOptions, run_experiment};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct ResumeArgs {
    /// Experiment directory (or one of its run-<k> directories).
    pub dir: PathBuf,
    /// Train up to this many episodes per run (default: the config's budget).
    #[arg(long, conflicts_with = "env_steps")]
    pub episodes: Option<usize>,
    /// Train up to this many env steps per run: to the end of the first episode at which
    /// its env steps reach it (default: the config's budget).
    #[arg(long)]
    pub env_steps: Option<u64>,
    /// Runs trained at the same time (default: the number of cores).
    #[arg(long, short)]
    pub jobs: Option<usize>,
    /// No progress bars or tables: only the final line (the final mean) and errors.
    #[arg(long, short)]
    pub quiet: bool,
    /// Continue although config.json was changed since the checkpoints were written (with
    /// the new values; recorded in config-changes.jsonl).
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: ResumeArgs) -> Result<i32> {
    // A sweep directory continues the sweep (finished points are kept).
    if crate::sweep::is_sweep_dir(&args.dir) {
        if args.episodes.is_some() || args.env_steps.is_some() {
            return Err(Refused(
                "--episodes/--env-steps do not apply to a sweep (its points' budgets are fixed)"
                    .into(),
            )
            .into());
        }
        return super::sweep::run(super::sweep::SweepArgs::continue_dir(
            &args.dir, args.jobs, args.quiet,
        ));
    }
    // A tuning study continues the study.
    if crate::tune::is_tune_dir(&args.dir) {
        if args.episodes.is_some() || args.env_steps.is_some() {
            return Err(Refused(
                "--episodes/--env-steps do not apply to a tuning study (its trials' budgets are fixed)"
                    .into(),
            )
            .into());
        }
        return super::tune::run(super::tune::TuneArgs::continue_dir(
            &args.dir, args.jobs, args.quiet,
        ));
    }
    // A run directory resumes just that run.
    let (dir, only_run) = match args
        .dir
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_prefix("run-"))
        .and_then(|k| k.parse::<usize>().ok())
    {
        Some(k) if !args.dir.join(CONFIG_FILE).exists() => (
            args.dir.parent().map(PathBuf::from).unwrap_or_default(),
            Some(k),
        ),
        _ => (args.dir.clone(), None),
    };
    let config = load_experiment_config(&dir)?;
    if args.episodes == Some(0) {
        return Err(Refused("--episodes: must be at least 1".into()).into());
    }
    if let Some(n) = args.episodes
        && n > crate::config::MAX_EPISODES
    {
        return Err(Refused(format!(
            "--episodes: {n} is above the limit {}",
            crate::config::MAX_EPISODES
        ))
        .into());
    }
    if args.env_steps == Some(0) {
        return Err(Refused("--env-steps: must be at least 1".into()).into());
    }
    if let Some(n) = args.env_steps
        && n > crate::config::MAX_ENV_STEPS
    {
        return Err(Refused(format!(
            "--env-steps: {n} is above the limit {}",
            crate::config::MAX_ENV_STEPS
        ))
        .into());
    }
    let target = match (args.episodes, args.env_steps) {
        (Some(n), _) => Some(Budget::Episodes(n)),
        (None, Some(n)) => Some(Budget::EnvSteps(n)),
        (None, None) => None,
    };
    if let Some(k) = only_run
        && k >= config.runs
    {
        return Err(Refused(format!(
            "{} has runs 0..{}, not run {k}",
            dir.display(),
            config.runs
        ))
        .into());
    }
    let _lock = DirLock::acquire(&dir)?;
    signal::install_handler(true);
    let options = TrainOptions {
        target,
        only_run,
        accept_config_changes: args.force,
        ..TrainOptions::for_cli(args.jobs, args.quiet)
    };
    let start = std::time::Instant::now();
    let outcome = run_experiment(&dir, &config, &options)?;
    if !outcome.all_already_done() {
        // Wall time over every invocation (wall.json), for reports.
        add_wall_time(&dir, start.elapsed().as_secs_f64())?;
    }
    // Runs left alone by a one-run resume count as already done, so this covers both cases.
    if outcome.all_already_done() && outcome.failures().is_empty() {
        if outcome.summary_repaired {
            println!(
                "{}: summary.json was missing, unreadable or not the summary of the runs' checkpoints: rebuilt from the runs' files",
                dir.display()
            );
        }
        println!(
            "{}: all {} runs have finished {}; nothing to do (pass --episodes N or --env-steps N to train further)",
            dir.display(),
            config.runs,
            target.unwrap_or(config.budget()).describe()
        );
        return Ok(0);
    }
    Ok(super::train::report(&dir, &outcome, args.quiet))
}
