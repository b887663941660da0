//! `pgrl train`: train the runs of a config.

use crate::config::Config;
use crate::device::DeviceKind;
use crate::error::Refused;
use crate::experiment::{DirLock, add_wall_time, create_experiment, refuse_foreign};
use crate::signal;
use crate::train::{ExperimentOutcome, TrainOptions, run_experiment};
use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The JSON config to train.
    #[arg(long, short)]
    pub config: PathBuf,
    /// Experiment directory (default: checkpoints/<config name>).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Override the number of runs.
    #[arg(long)]
    pub runs: Option<usize>,
    /// Override the budget: this many episodes per run.
    #[arg(long, conflicts_with = "env_steps")]
    pub episodes: Option<usize>,
    /// Override the budget: this many env steps per run (each run stops at the end of the
    /// first episode at which its env steps reach it).
    #[arg(long)]
    pub env_steps: Option<u64>,
    /// Override the base seed (run k uses seed + k).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the compute device.
    #[arg(long, value_enum)]
    pub device: Option<DeviceKind>,
    /// Train the runs as batched programs (true) or each alone (false); default: the
    /// config's `batched`, else batched where that is faster and exactly the same.
    #[arg(long, value_name = "true|false")]
    pub batched: Option<bool>,
    /// Runs trained at the same time (default: the number of cores).
    #[arg(long, short)]
    pub jobs: Option<usize>,
    /// Override any config field: --set actor_optimizer.lr=1e-3 (value parsed as JSON).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Overwrite an existing experiment in the output directory.
    #[arg(long)]
    pub force: bool,
    /// No progress bars or tables: only the final line (the final mean) and errors.
    #[arg(long, short)]
    pub quiet: bool,
}

/// The config of `pgrl train` after the file, `--set` and the shortcuts.
pub fn resolve_config(args: &TrainArgs) -> Result<Config> {
    let mut sets = args.set.clone();
    if let Some(r) = args.runs {
        sets.push(format!("runs={r}"));
    }
    if let Some(e) = args.episodes {
        sets.push(format!("episodes={e}"));
    }
    if let Some(n) = args.env_steps {
        sets.push(format!("env_steps={n}"));
    }
    if let Some(s) = args.seed {
        sets.push(format!("seed={s}"));
    }
    if let Some(d) = args.device {
        sets.push(format!("device=\"{}\"", d.name()));
    }
    if let Some(b) = args.batched {
        sets.push(format!("batched={b}"));
    }
    let config = Config::load(&args.config)?;
    config
        .with_overrides(&sets)
        .with_context(|| args.config.display().to_string())
}

pub fn run(args: TrainArgs) -> Result<i32> {
    let config = resolve_config(&args)?;
    // A stop from here on ends the work in an orderly way (a child env's start included).
    signal::install_handler(true);
    // A policy distribution that does not fit the env's actions, and networks or a rollout
    // too large for its sizes, are refused before anything is written.
    let shape = config.env.shape()?;
    crate::train::check_size_limits(&config, &shape)?;
    crate::train::check_action_mask(&config, &shape)?;
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("checkpoints").join(&config.name));
    for (is_root, what) in [
        (crate::sweep::is_sweep_dir(&dir), "sweep"),
        (crate::tune::is_tune_dir(&dir), "tuning study"),
    ] {
        if is_root {
            return Err(Refused(format!(
                "{} is a pgrl {what}'s directory, not an experiment's; use another --out",
                dir.display()
            ))
            .into());
        }
    }
    // Before the lock, which would leave its file in a directory that is not pgrl's.
    refuse_foreign(&dir)?;
    let _lock = DirLock::acquire(&dir)?;
    let removed = create_experiment(&dir, &config, args.force)?;
    if !removed.is_empty() {
        let more = removed.len().saturating_sub(6);
        eprintln!(
            "--force: removed {} file(s) pgrl wrote in {}: {}{}",
            removed.len(),
            dir.display(),
            removed[..removed.len() - more].join(", "),
            if more > 0 {
                format!(" and {more} more")
            } else {
                String::new()
            }
        );
    }
    let options = TrainOptions::for_cli(args.jobs, args.quiet);
    if !args.quiet {
        eprintln!(
            "training {} ({} on {}, {} runs x {}, device {}, {} jobs) -> {}",
            config.name,
            config.algorithm.as_str(),
            config.env.label(),
            config.runs,
            config.budget().describe(),
            config.device.name(),
            options.jobs.min(config.runs),
            dir.display()
        );
    }
    let start = std::time::Instant::now();
    let outcome = run_experiment(&dir, &config, &options)?;
    if !outcome.all_already_done() {
        // Wall time over every invocation (wall.json), for reports.
        add_wall_time(&dir, start.elapsed().as_secs_f64())?;
    }
    Ok(report(&dir, &outcome, args.quiet))
}

/// Prints the end-of-training table and returns the exit status: 130 / 143 when a signal
/// stopped runs, 1 when a run failed (the others still finished), else 0.
pub fn report(dir: &Path, outcome: &ExperimentOutcome, quiet: bool) -> i32 {
    let number = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.3}"));
    if let Some(summary) = &outcome.summary {
        if !quiet {
            println!(
                "{:>5} {:>6} {:>9} {:>12} {:>10} {:>11}",
                "run", "seed", "episodes", "final mean", "wall s", "steps/s"
            );
            for r in &summary.runs {
                let status = if r.error.is_some() { "  failed" } else { "" };
                println!(
                    "{:>5} {:>6} {:>9} {:>12} {:>10.1} {:>11.0}{status}",
                    r.run,
                    r.seed,
                    r.episodes,
                    number(r.final_mean),
                    r.wall_seconds,
                    r.steps_per_second
                );
            }
        }
        // The final figure is printed even with -q: it is what the command is for.
        let over = if summary.failed_runs.is_empty() {
            format!("{} runs", summary.final_runs)
        } else {
            format!(
                "the {} runs that did not fail ({} failed)",
                summary.final_runs,
                summary.failed_runs.len()
            )
        };
        match (summary.final_mean, summary.final_std) {
            (Some(m), Some(s)) => println!(
                "final mean (last 100 episodes) over {over}: {m:.3} ± {s:.3}; {} env steps in {:.1} s of run time",
                summary.env_steps, summary.wall_seconds
            ),
            _ => println!("no final mean: no run finished an episode without failing"),
        }
    }
    for f in outcome.failures() {
        eprintln!("error: {}", f.describe());
    }
    if outcome.stopped() {
        eprintln!(
            "stopped: checkpoints written; continue with `pgrl resume {}`",
            dir.display()
        );
        return signal::exit_status();
    }
    if !outcome.failures().is_empty() {
        return 1;
    }
    0
}
