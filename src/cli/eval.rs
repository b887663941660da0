//! `pgrl eval`: evaluate saved policies without learning.

use crate::eval::{EvalReport, eval_targets, evaluate_runs};
use crate::experiment::{DirLock, EVAL_FILE, load_experiment_config};
use crate::train::default_jobs;
use crate::util::{mean_std, write_json_atomic};
use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;

/// Episodes per run an evaluation may ask for (each episode's return is kept).
/// Per run; every return is kept (eval.json lists them), so the product over runs is
/// bounded too ([`MAX_EVAL_RETURNS`]), checked before any episode runs.
const MAX_EVAL_EPISODES: usize = 1_000_000;
/// Returns held at once over all evaluated runs (80 MB as f64; eval.json about 2.5 times that).
const MAX_EVAL_RETURNS: usize = 10_000_000;

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Experiment directory (or one of its run-<k> directories).
    pub dir: PathBuf,
    /// Evaluation episodes per run.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Take the most likely action (the arg-max; a Gaussian policy's mean) instead of
    /// sampling from π.
    #[arg(long)]
    pub greedy: bool,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the results as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Runs evaluated at the same time (default: the number of cores).
    #[arg(short, long)]
    pub jobs: Option<usize>,
}

pub fn run(args: EvalArgs) -> Result<i32> {
    if args.episodes == 0 || args.episodes > MAX_EVAL_EPISODES {
        return Err(crate::error::Refused(format!(
            "--episodes: {} is outside 1..={MAX_EVAL_EPISODES}",
            args.episodes
        ))
        .into());
    }
    if !args.dir.exists() {
        return Err(crate::error::Refused(format!("{} does not exist", args.dir.display())).into());
    }
    let (exp_dir, run_dirs) = eval_targets(&args.dir)?;
    let config = load_experiment_config(&exp_dir)?;
    if run_dirs.is_empty() {
        bail!("{} has no run with a checkpoint", exp_dir.display());
    }
    let total = args.episodes.saturating_mul(run_dirs.len());
    if total > MAX_EVAL_RETURNS {
        return Err(crate::error::Refused(format!(
            "--episodes: {} episodes x {} runs is {total} returns, above the limit of {MAX_EVAL_RETURNS} (evaluate fewer episodes or one run)",
            args.episodes,
            run_dirs.len()
        ))
        .into());
    }
    let jobs = args.jobs.unwrap_or_else(default_jobs);
    let results = evaluate_runs(
        &config,
        &run_dirs,
        args.episodes,
        args.greedy,
        args.seed,
        jobs,
    )?;
    // eval.json files are written under the experiment's lock; an experiment another
    // process is training, or a read-only one, still gets its results printed.
    let writable = match DirLock::acquire(&exp_dir) {
        Ok(lock) => Some(lock),
        Err(e) => {
            eprintln!("note: {} not written: {e:#}", EVAL_FILE);
            None
        }
    };
    for (dir, result) in run_dirs.iter().zip(&results) {
        write_if(writable.is_some(), &dir.join(EVAL_FILE), result);
    }
    let (report, solution) = EvalReport::of(&config, results)?;
    if run_dirs.len() > 1 {
        write_if(writable.is_some(), &exp_dir.join(EVAL_FILE), &report);
    }
    drop(writable);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(0);
    }
    let mode = if args.greedy {
        "greedy"
    } else {
        "sampled from π"
    };
    println!(
        "{}: {} episodes per run, actions {mode}, seed {}",
        config.name, args.episodes, args.seed
    );
    println!(
        "{:>5} {:>9} {:>10} {:>9} {:>9} {:>9} {:>9}",
        "run", "trained", "mean", "std", "min", "max", "length"
    );
    for r in &report.runs {
        println!(
            "{:>5} {:>9} {:>10.3} {:>9.3} {:>9.3} {:>9.3} {:>9.1}",
            r.run,
            r.trained_episodes,
            r.mean_return,
            r.std_return,
            r.min_return,
            r.max_return,
            r.mean_length
        );
    }
    let exact: Vec<f64> = report
        .runs
        .iter()
        .filter_map(|r| r.exact_greedy_return)
        .collect();
    if exact.len() == report.runs.len() && !exact.is_empty() {
        let (m, s) = mean_std(&exact);
        let per_run: Vec<String> = exact.iter().map(|v| format!("{v:.4}")).collect();
        let success: Vec<f64> = report
            .runs
            .iter()
            .filter_map(|r| r.exact_greedy_success)
            .collect();
        let success = if success.len() == exact.len() {
            let (sm, _) = mean_std(&success);
            let worst = success.iter().copied().fold(f64::INFINITY, f64::min);
            format!("; success probability {sm:.4} (worst run {worst:.4})")
        } else {
            String::new()
        };
        println!(
            "exact (the greedy policies evaluated over the MDP within the step cap): return {m:.4} ± {s:.4} [{}]{success}",
            per_run.join(", ")
        );
    }
    println!(
        "over {} runs: mean return {:.3} ± {:.3} (std of run means), mean length {:.1}",
        report.runs.len(),
        report.mean_return,
        report.std_of_run_means,
        report.mean_length
    );
    if let (Some(sol), Some(agree), Some(off)) = (
        &solution,
        &report.optimal_cells_agreeing,
        &report.reachable_cells_off,
    ) {
        let policy = &sol.solution().policy;
        let optimal = sol.policy_grid(policy);
        let cells = policy.iter().filter(|p| p.is_some()).count();
        let reachable = sol.reachable_cells().len();
        for ((r, n), off) in report.runs.iter().zip(agree).zip(off) {
            let learned = sol.policy_grid(r.grid_policy.as_deref().unwrap_or(&[]));
            let listed: Vec<String> = off
                .iter()
                .map(|(row, col)| format!("({row},{col})"))
                .collect();
            println!(
                "\nrun {}: greedy policy vs optimal ({n}/{cells} cells agree; optimal in {}/{reachable} \
                 cells the optimal policy reaches{})",
                r.run,
                reachable - off.len(),
                if off.is_empty() {
                    String::new()
                } else {
                    format!(", not in {}", listed.join(" "))
                }
            );
            println!("{:<12}   optimal", "learned");
            for (a, b) in learned.iter().zip(&optimal) {
                println!("{a:<12}   {b}");
            }
        }
    }
    Ok(0)
}

/// Writes `value` to `path` if `writable`; a failure is a note, not an error (the results
/// are printed either way).
fn write_if(writable: bool, path: &std::path::Path, value: &impl serde::Serialize) {
    if writable && let Err(e) = write_json_atomic(path, value) {
        eprintln!("note: {e:#}");
    }
}
