//! The `pgrl` command line: one module per subcommand. `main.rs` only parses and maps
//! errors to one line and an exit code.

pub mod bench;
pub mod eval;
pub mod plot;
pub mod reproduce;
pub mod resume;
pub mod solve;
pub mod sweep;
pub mod train;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "pgrl",
    version,
    about = "Policy-gradient RL on Burn: REINFORCE with baseline and one-step actor-critic"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train the runs of a config (in parallel), writing metrics and checkpoints.
    Train(train::TrainArgs),
    /// Continue the unfinished runs of an experiment (or one run) from their checkpoints.
    Resume(resume::ResumeArgs),
    /// Evaluate the saved policies of an experiment (or one run) without learning.
    Eval(eval::EvalArgs),
    /// Measure env, rollout and training throughput (single-threaded).
    Bench(bench::BenchArgs),
    /// Solve a tabular task exactly (value iteration + exact policy evaluation).
    Solve(solve::SolveArgs),
    /// Plot learning curves (mean ± std over runs) of experiments to PNG or SVG.
    Plot(plot::PlotArgs),
    /// Train every point of a hyperparameter grid (resumable, shardable) and rank them.
    Sweep(sweep::SweepArgs),
    /// Train the reference study's six configs (and the tuned ones) and write REPORT.md.
    Reproduce(reproduce::ReproduceArgs),
    /// A parallel job's worker process (started by the other subcommands; `worker.rs`).
    #[command(hide = true)]
    Worker,
}

/// Runs a parsed command; `Ok(code)` is the exit status.
pub fn run(cli: Cli) -> anyhow::Result<i32> {
    match cli.command {
        Command::Train(args) => train::run(args),
        Command::Resume(args) => resume::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Solve(args) => solve::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Worker => crate::worker::serve(),
    }
}

/// Exit status when a signal stopped training (checkpoints written).
pub const EXIT_INTERRUPTED: i32 = 130;

/// Installs the Ctrl-C / SIGTERM handler: the first signal asks the runs to stop after
/// their current episode; a second one exits at once (the last checkpoint stays valid,
/// since checkpoints are written atomically).
/// `verbose`: say so on stderr (a worker process leaves that to its parent).
pub fn install_signal_handler(verbose: bool) {
    let _ = ctrlc::set_handler(move || {
        if crate::train::STOP.swap(true, std::sync::atomic::Ordering::SeqCst) {
            if verbose {
                eprintln!("pgrl: second interrupt, exiting now");
            }
            std::process::exit(EXIT_INTERRUPTED);
        }
        if verbose {
            eprintln!(
                "pgrl: interrupt: finishing the current episodes and writing checkpoints (interrupt again to exit now)"
            );
        }
    });
}
