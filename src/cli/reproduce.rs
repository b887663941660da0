//! `pgrl reproduce`: the reference study's results table, one command.

use crate::device::DeviceKind;
use crate::reproduce::{ReproduceOptions, Variant, reproduce};
use crate::train::TrainOptions;
use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;

/// `--quick`: a smoke test of the whole pipeline in seconds (not a result).
const QUICK_RUNS: usize = 2;
const QUICK_EPISODES: usize = 20;
const QUICK_STEP_CAP: usize = 100;
const QUICK_EVAL_EPISODES: usize = 20;

#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Report directory (one experiment directory per config, REPORT.md, figures).
    #[arg(long, short, default_value = "checkpoints/reproduce")]
    pub out: PathBuf,
    /// Where the study's configs are (and `tuned/` beneath it).
    #[arg(long, default_value = "configs")]
    pub configs: PathBuf,
    /// Also train configs/tuned/*.json and report them beside the study's configs.
    #[arg(long)]
    pub tuned: bool,
    /// Only the tuned configs.
    #[arg(long, conflicts_with = "tuned")]
    pub tuned_only: bool,
    /// Override the runs per config.
    #[arg(long)]
    pub runs: Option<usize>,
    /// Override the episodes per run.
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Override the compute device.
    #[arg(long, value_enum)]
    pub device: Option<DeviceKind>,
    /// Runs trained at the same time (default: the number of cores).
    #[arg(long, short)]
    pub jobs: Option<usize>,
    /// Smoke test: 2 runs × 20 episodes with a 100-step cap, 20 evaluation episodes (checks the pipeline, not the results).
    #[arg(long)]
    pub quick: bool,
    /// Greedy-evaluation episodes per run (default 1000; 20 with --quick).
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Moving-average window of the figures (default: episodes / 50, at least 1).
    #[arg(long)]
    pub smooth: Option<usize>,
    /// Train nothing: evaluate and report what DIR holds (e.g. after an interrupted run).
    #[arg(long)]
    pub report_only: bool,
    /// No progress bars.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(args: ReproduceArgs) -> Result<i32> {
    if args.eval_episodes == Some(0) {
        bail!("--eval-episodes: must be at least 1");
    }
    let mut overrides = Vec::new();
    if args.quick {
        if args.runs.is_some() || args.episodes.is_some() {
            bail!("--quick sets runs and episodes itself; drop --runs/--episodes");
        }
        overrides.push(format!("runs={QUICK_RUNS}"));
        overrides.push(format!("episodes={QUICK_EPISODES}"));
        overrides.push(format!("env.max_episode_steps={QUICK_STEP_CAP}"));
    }
    if let Some(runs) = args.runs {
        overrides.push(format!("runs={runs}"));
    }
    if let Some(episodes) = args.episodes {
        overrides.push(format!("episodes={episodes}"));
    }
    if let Some(device) = args.device {
        overrides.push(format!("device=\"{}\"", device.name()));
    }
    let variants = match (args.tuned, args.tuned_only) {
        (_, true) => vec![Variant::Tuned],
        (true, _) => vec![Variant::Study, Variant::Tuned],
        _ => vec![Variant::Study],
    };
    let episodes_hint = args
        .episodes
        .unwrap_or(if args.quick { QUICK_EPISODES } else { 2000 });
    let options = ReproduceOptions {
        configs: args.configs,
        out: args.out,
        variants,
        overrides,
        train: TrainOptions::for_cli(args.jobs, args.quiet),
        smooth: args.smooth.unwrap_or((episodes_hint / 50).max(1)),
        report_only: args.report_only,
        eval_episodes: args.eval_episodes.unwrap_or(if args.quick {
            QUICK_EVAL_EPISODES
        } else {
            crate::reproduce::EVAL_EPISODES
        }),
    };
    crate::signal::install_handler(true);
    let report = reproduce(&options)?;
    print!("{}", report.markdown(&options));
    println!(
        "(written to {} with the figures beside it)",
        options.out.join("REPORT.md").display()
    );
    if report.interrupted {
        eprintln!("interrupted: checkpoints written; run the same command again to continue");
        return Ok(crate::signal::exit_status());
    }
    Ok(0)
}
