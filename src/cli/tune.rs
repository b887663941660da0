//! `pgrl tune`: model-based hyperparameter search (TPE + median pruner), resumable and
//! shared by any number of processes or machines on one directory (`tune/`).

use super::study::{Source, StudyKind};
use crate::shard::{Shard, ShardArg};
use crate::train::TrainOptions;
use crate::tune::{self, Notice, Tune, journal::TrialState, space};
use anyhow::Result;
use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, Args)]
pub struct TuneArgs {
    /// A search file (e.g. configs/tune/acrobot-actor-critic.json), or the directory of a
    /// study to continue.
    pub search: PathBuf,
    /// Total trials of the study (default: the search file's); more extend a study.
    #[arg(long)]
    pub trials: Option<usize>,
    /// Study directory (default: checkpoints/tune/<name>).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Runs trained at the same time, and the most trials this process takes at once
    /// (default: the number of cores).
    #[arg(long, short)]
    pub jobs: Option<usize>,
    /// Take only the trials with index ≡ I (mod N): `I/N`, or `auto` in a Slurm array or
    /// Kubernetes Indexed Job. Without it, a process takes any trial no other one holds.
    #[arg(long)]
    pub shard: Option<ShardArg>,
    /// Train nothing: rank the trials the directory holds.
    #[arg(long)]
    pub report: bool,
    /// Train nothing: write the sbatch scripts of a Slurm array of N tasks for this study.
    #[arg(long, value_name = "N")]
    pub slurm: Option<usize>,
    /// Override a base-config field for every trial (KEY=JSON, repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// No progress bars.
    #[arg(long, short)]
    pub quiet: bool,
}

impl TuneArgs {
    /// Continue the study stored in `dir` (what `pgrl resume DIR` does for a study).
    pub fn continue_dir(dir: &Path, jobs: Option<usize>, quiet: bool) -> Self {
        Self {
            search: dir.to_path_buf(),
            trials: None,
            out: None,
            jobs,
            shard: None,
            report: false,
            slurm: None,
            sets: Vec::new(),
            quiet,
        }
    }
}

pub fn run(args: TuneArgs) -> Result<i32> {
    let (dir, tune) = resolve(&args)?;
    let shard = args.shard.map_or(Ok(Shard::ALL), |s| s.resolve())?;
    if args.report {
        // Without the journal the trials' states are unknown: an empty ranking would
        // overwrite the last good TUNE.md and tune.json.
        let journal = dir.join(tune::journal::JOURNAL_FILE);
        if std::fs::metadata(&journal).map_or(true, |m| m.len() == 0) {
            return Err(crate::error::Refused(format!(
                "{}: no journal ({} is missing or empty), so nothing says how the trials ended; TUNE.md and tune.json left as they are (`pgrl tune {}` rebuilds the journal from the trials)",
                dir.display(),
                journal.display(),
                dir.display()
            ))
            .into());
        }
        return write_report(&dir, &tune);
    }
    tune::prepare(&dir, &tune)?;
    if let Some(tasks) = args.slurm {
        return KIND.write_slurm(&tune.name, &dir, tasks, args.jobs);
    }
    crate::signal::install_handler(true);
    let options = TrainOptions::for_cli(args.jobs, args.quiet);
    eprintln!(
        "tune {}: {} trials in batches of {} ({} runs x {} each; objective: {}) -> {}",
        tune.name,
        tune.trials,
        tune.batch,
        tune.base.runs,
        tune.base.budget().describe(),
        tune.objective.describe(),
        dir.display()
    );
    let outcome = tune::run(
        &dir,
        &tune,
        shard,
        &options,
        Duration::from_millis(500),
        |notice| match notice {
            Notice::Finished {
                trial,
                state,
                value,
                params,
                error,
            } => {
                let what = match (state, value, error) {
                    (TrialState::Failed, _, Some(e)) => format!("failed: {e}"),
                    (s, Some(v), _) => format!("{s:?} {v:.2}").to_lowercase(),
                    (s, None, _) => format!("{s:?}").to_lowercase(),
                };
                eprintln!("[trial {trial}] {what}  {}", space::describe(params));
            }
            Notice::Waiting { trials } => {
                eprintln!(
                    "waiting for trials {trials:?}: held by other processes, or other shards' (the next batch is proposed when this one is finished; a process without --shard takes any free trial)"
                )
            }
        },
    )?;
    if outcome.stopped {
        return Ok(KIND.interrupted(&dir));
    }
    let code = write_report(&dir, &tune)?;
    // A trial that diverges is a result of the search (its region is bad), not a failure of
    // the study: it is ranked as failed and TPE counts it as worse than any complete one.
    if outcome.failed > 0 {
        eprintln!(
            "note: {} trials failed (ranked last in TUNE.md, with their errors)",
            outcome.failed
        );
    }
    Ok(code)
}

/// What a tuning study is to the command line.
const KIND: StudyKind = StudyKind {
    command: "tune",
    noun: "study",
    long_noun: "tuning study",
    spec_file: tune::SPEC_FILE,
    folder: "tune",
    is_dir: tune::is_tune_dir,
    overrides: "--set applies to a search file",
};

/// The study directory and the resolved study, from a search file or a study directory.
fn resolve(args: &TuneArgs) -> Result<(PathBuf, Tune)> {
    match KIND.source(&args.search, args.out.as_deref(), !args.sets.is_empty())? {
        Source::Dir(dir) => {
            let mut tune = tune::load(&dir)?;
            if let Some(n) = args.trials {
                tune.trials = n;
            }
            Ok((dir, tune))
        }
        Source::File(file) => {
            let tune = Tune::from_file(&file, &args.sets, args.trials)?;
            Ok((KIND.dir(args.out.as_deref(), &tune.name), tune))
        }
    }
}

fn write_report(dir: &Path, tune: &Tune) -> Result<i32> {
    let report = tune::report(dir, tune)?;
    report.write(dir, tune)?;
    print!("{}", report.markdown());
    println!(
        "\n(written to {} and {}{})",
        dir.join(tune::RESULTS_FILE).display(),
        dir.join(tune::TABLE_FILE).display(),
        if report.best().is_some() {
            format!(
                "; best config: {}",
                dir.join(tune::BEST_CONFIG_FILE).display()
            )
        } else {
            String::new()
        }
    );
    Ok(0)
}
