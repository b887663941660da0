//! The `pgrl` command line: one module per subcommand. `main.rs` only parses and maps
//! errors to one line and an exit code.

pub mod bench;
pub mod compare;
pub mod configs;
pub mod eval;
pub mod export;
pub mod plot;
pub mod render;
pub mod reproduce;
pub mod resume;
pub mod solve;
pub mod study;
pub mod sweep;
pub mod train;
pub mod tune;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "pgrl",
    version,
    about = "Policy-gradient RL on Burn: REINFORCE, actor-critic (one-step, traces), A2C and PPO",
    after_help = crate::error::EXIT_CODES_HELP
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
    /// Write a run's policy as an ONNX model (observation in, action, π's parameters and v̂
    /// out), as `eval --greedy` plays it.
    Export(export::ExportArgs),
    /// Measure env, rollout and training throughput (single-threaded).
    Bench(bench::BenchArgs),
    /// List the configs, gridworlds and sweeps shipped in the binary.
    Configs(configs::ConfigsArgs),
    /// Solve a tabular task exactly (value iteration + exact policy evaluation).
    Solve(solve::SolveArgs),
    /// Compare experiments across seeds: IQM and bootstrap intervals, P(A > B), tests, seeds
    /// needed.
    Compare(compare::CompareArgs),
    /// Plot learning curves (mean ± std over runs) of experiments to PNG or SVG.
    Plot(plot::PlotArgs),
    /// Animate a run's saved policy playing episodes, as a GIF.
    Render(render::RenderArgs),
    /// Train every point of a hyperparameter grid (resumable, shardable) and rank them.
    Sweep(sweep::SweepArgs),
    /// Search hyperparameters with TPE and a median pruner (resumable, shardable).
    Tune(tune::TuneArgs),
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
        Command::Export(args) => export::run(args),
        Command::Solve(args) => solve::run(args),
        Command::Configs(args) => configs::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Tune(args) => tune::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Compare(args) => compare::run(args),
        Command::Render(args) => render::run(args),
        Command::Worker => crate::worker::serve(crate::train::train_job),
    }
}

/// The whole `pgrl` command line for a program that adds its own environments: parses the
/// arguments, runs the command with `registry` (e.g. `Registry::builtin().with(...)`), and
/// exits with one line on error (the statuses of `error.rs`). `pgrl`'s own `main`
/// is `main_with(Registry::builtin())`.
pub fn main_with(registry: crate::env::Registry) -> ! {
    // A bug must still end in one readable line, not a backtrace.
    std::panic::set_hook(Box::new(|info| {
        eprintln!("pgrl: internal error: {info}");
    }));
    // Like other command-line tools, end quietly when the reader of stdout goes away
    // (`pgrl configs | head`) instead of panicking on the broken pipe.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    if let Err(e) = crate::env::install_registry(registry) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => std::process::exit(code),
        Err(e) if e.chain().any(|c| c.is::<crate::signal::Stopped>()) => {
            eprintln!("stopped: {e:#}");
            std::process::exit(crate::signal::exit_status());
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(crate::error::exit_code(&e));
        }
    }
}
