//! `pgrl sweep`: train every point of a grid, continue an interrupted sweep, run one shard
//! of it, or merge the shards' results into one ranked table.

use super::study::{Source, StudyKind};
use crate::shard::{Shard, ShardArg};
use crate::sweep::{self, Sweep};
use crate::train::TrainOptions;
use anyhow::{Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// A sweep file (e.g. configs/sweeps/cartpole-reinforce.json), or the directory of a
    /// sweep to continue.
    pub sweep: PathBuf,
    /// Sweep directory (default: checkpoints/sweeps/<sweep name>).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Runs trained at the same time within a point (default: the number of cores).
    #[arg(long, short)]
    pub jobs: Option<usize>,
    /// Train only the points with index ≡ I (mod N), e.g. `--shard 0/4` (one machine of four),
    /// or `auto` in a Slurm array or Kubernetes Indexed Job.
    #[arg(long)]
    pub shard: Option<ShardArg>,
    /// Train nothing: rank what the sweep directory holds (merges the shards' points).
    #[arg(long)]
    pub report: bool,
    /// Train nothing: write the sbatch scripts of a Slurm array of N tasks for this sweep.
    #[arg(long, value_name = "N")]
    pub slurm: Option<usize>,
    /// Train nothing: list the grid points.
    #[arg(long)]
    pub list: bool,
    /// Override a base-config field for every point (KEY=JSON, repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Override the runs per point.
    #[arg(long)]
    pub runs: Option<usize>,
    /// Override the episodes per run.
    #[arg(long)]
    pub episodes: Option<usize>,
    /// No progress bars.
    #[arg(long, short)]
    pub quiet: bool,
}

impl SweepArgs {
    /// Continue the sweep stored in `dir` (what `pgrl resume DIR` does for a sweep).
    pub fn continue_dir(dir: &Path, jobs: Option<usize>, quiet: bool) -> Self {
        Self {
            sweep: dir.to_path_buf(),
            out: None,
            jobs,
            shard: None,
            report: false,
            slurm: None,
            list: false,
            sets: Vec::new(),
            runs: None,
            episodes: None,
            quiet,
        }
    }
}

pub fn run(args: SweepArgs) -> Result<i32> {
    let (dir, sweep) = resolve(&args)?;
    let shard = args.shard.map_or(Ok(Shard::ALL), |s| s.resolve())?;
    if args.list {
        for point in &sweep.points {
            println!("{}  {}", point.name, sweep::describe(&point.settings));
        }
        return Ok(0);
    }
    if args.report {
        let stored = sweep::load(&dir)?;
        if stored != sweep {
            bail!(
                "{} holds a different sweep than {}",
                dir.display(),
                args.sweep.display()
            );
        }
        return write_report(&dir, &sweep, None);
    }
    sweep::prepare(&dir, &sweep)?;
    if let Some(tasks) = args.slurm {
        return KIND.write_slurm(&sweep.name, &dir, tasks, args.jobs);
    }
    crate::signal::install_handler(true);
    let options = TrainOptions::for_cli(args.jobs, args.quiet);
    let mine = sweep.shard_points(shard).len();
    if !args.quiet {
        eprintln!(
            "sweep {}: {} of {} points ({} runs x {} each) -> {}",
            sweep.name,
            mine,
            sweep.points.len(),
            sweep.points.first().map_or(0, |p| p.config.runs),
            sweep
                .points
                .first()
                .map_or_else(String::new, |p| p.config.budget().describe()),
            dir.display()
        );
    }
    let mut done = 0;
    let outcome = sweep::run(&dir, &sweep, shard, &options, |point, outcome| {
        done += 1;
        let figure = if outcome.stopped() {
            "interrupted (checkpointed)".to_string()
        } else {
            outcome
                .summary
                .as_ref()
                .and_then(|s| Some(format!("final {:.2} ± {:.2}", s.final_mean?, s.final_std?)))
                .unwrap_or_else(|| "no finished run".into())
        };
        eprintln!(
            "[{done}/{mine}] {} {}: {figure}",
            point.name,
            sweep::describe(&point.settings)
        );
        for f in outcome.failures() {
            eprintln!("  {}", f.describe());
        }
    })?;
    if outcome.stopped {
        return Ok(KIND.interrupted(&dir));
    }
    // A failed run fails the command (the other points and runs still finished).
    let failed = outcome
        .trained
        .iter()
        .any(|(_, o)| !o.failures().is_empty());
    let code = if shard.is_all() {
        write_report(&dir, &sweep, None)
    } else {
        eprintln!(
            "shard {}/{} done; when every shard has finished: pgrl sweep {} --report",
            shard.index,
            shard.count,
            dir.display()
        );
        write_report(&dir, &sweep, Some(shard))
    }?;
    if failed {
        eprintln!("error: runs failed (see above and SWEEP.md)");
        return Ok(1);
    }
    Ok(code)
}

/// What a sweep is to the command line.
const KIND: StudyKind = StudyKind {
    command: "sweep",
    noun: "sweep",
    long_noun: "sweep",
    spec_file: sweep::SPEC_FILE,
    folder: "sweeps",
    is_dir: sweep::is_sweep_dir,
    overrides: "--set/--runs/--episodes apply to a sweep file",
};

/// The sweep directory and the resolved sweep, from a sweep file or a sweep directory.
fn resolve(args: &SweepArgs) -> Result<(PathBuf, Sweep)> {
    let overridden = !args.sets.is_empty() || args.runs.is_some() || args.episodes.is_some();
    match KIND.source(&args.sweep, args.out.as_deref(), overridden)? {
        Source::Dir(dir) => {
            let sweep = sweep::load(&dir)?;
            Ok((dir, sweep))
        }
        Source::File(file) => {
            let mut sets = args.sets.clone();
            if let Some(runs) = args.runs {
                sets.push(format!("runs={runs}"));
            }
            if let Some(episodes) = args.episodes {
                sets.push(format!("episodes={episodes}"));
            }
            let sweep = Sweep::from_file(&file, &sets)?;
            Ok((KIND.dir(args.out.as_deref(), &sweep.name), sweep))
        }
    }
}

/// Ranks the points and prints the table; a full report also goes to `sweep.json` and
/// `SWEEP.md` (a shard only prints its own points).
fn write_report(dir: &Path, sweep: &Sweep, shard: Option<Shard>) -> Result<i32> {
    let mut report = sweep::report(dir, sweep)?;
    match shard {
        None => {
            report.write(dir)?;
            print!("{}", report.markdown());
            println!(
                "\n(written to {} and {})",
                dir.join(sweep::RESULTS_FILE).display(),
                dir.join(sweep::TABLE_FILE).display()
            );
        }
        Some(shard) => {
            let mine: Vec<&str> = sweep
                .shard_points(shard)
                .iter()
                .map(|p| p.name.as_str())
                .collect();
            report.points.retain(|r| mine.contains(&r.name.as_str()));
            print!("{}", report.markdown());
        }
    }
    Ok(0)
}
