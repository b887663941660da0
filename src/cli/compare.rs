//! `pgrl compare DIR...`: scores per run, intervals, pairwise verdicts, seeds needed.

use crate::compare::{Axis, CompareOptions, ScoreMetric, compare, figure, inputs};
use crate::error::Refused;
use crate::util::write_atomic;
use anyhow::Result;
use clap::Args;
use clap::builder::TypedValueParser;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Experiment directories (a sweep's or a study's root stands for all its points or
    /// trials).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Names for the experiments, comma-separated, one per experiment [default: the config
    /// names].
    #[arg(long, value_delimiter = ',')]
    pub labels: Option<Vec<String>>,
    /// A run's score: final (mean of its last 100 returns), greedy (its saved policy acting
    /// greedily; exact on gridworlds), auc (mean over all its episodes) or return-at:E (mean
    /// of the 100 returns up to episode E).
    #[arg(long, default_value = "final")]
    pub metric: String,
    /// Bootstrap replicates per interval.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(1..=10_000_000).map(|v| v as usize))]
    pub reps: usize,
    /// Seed of the bootstrap (the same inputs and seed print the same output byte for byte).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also say how many seeds each config (and each pair) would need to detect a
    /// difference of this size in the mean (Welch t-test, α = 0.05, power 0.8).
    #[arg(long)]
    pub power: Option<f64>,
    /// Print one JSON object instead of Markdown.
    #[arg(long)]
    pub json: bool,
    /// Also write the Markdown table to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also draw performance profiles and IQM learning curves with bands (.png or .svg).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// The learning curves' x axis in the figure: episodes or env-steps.
    #[arg(long, default_value = "episodes", value_parser = ["episodes", "env-steps"])]
    pub x: String,
    /// Trailing mean over this many episodes applied to each run's returns in the figure's
    /// learning curves (1: raw).
    #[arg(long, default_value_t = 1)]
    pub smooth: usize,
    /// --metric greedy: evaluation episodes per run (gridworlds are evaluated exactly).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=1_000_000).map(|v| v as usize))]
    pub eval_episodes: usize,
    /// --metric greedy: runs evaluated at a time.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=1024).map(|v| v as usize))]
    pub jobs: usize,
}

pub fn run(args: CompareArgs) -> Result<i32> {
    let metric: ScoreMetric = args
        .metric
        .parse()
        .map_err(|e: String| Refused(format!("--metric: {e}")))?;
    if let Some(path) = &args.plot {
        crate::plot::Format::from_path(path).map_err(|e| Refused(format!("--plot {e:#}")))?;
    }
    let options = CompareOptions {
        metric,
        reps: args.reps,
        seed: args.seed,
        power: args.power,
        eval_episodes: args.eval_episodes,
        jobs: args.jobs,
    };
    let inputs = inputs(&args.dirs, args.labels.as_deref())?;
    let comparison = match &args.plot {
        Some(path) => {
            let axis = if args.x == "env-steps" {
                Axis::EnvSteps
            } else {
                Axis::Episodes
            };
            figure(&inputs, &options, path, axis, args.smooth)?
        }
        None => compare(&inputs, &options)?,
    };
    let markdown = comparison.markdown();
    if let Some(out) = &args.out {
        write_atomic(out, markdown.as_bytes())?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&comparison)?);
    } else {
        print!("{markdown}");
    }
    if let Some(path) = &args.plot {
        eprintln!("wrote {}", path.display());
    }
    Ok(0)
}
