//! `pgrl export`: a run's policy as an ONNX model (`export.rs`), and optionally what the
//! policy computes at the observations its greedy episodes visit, for
//! `scripts/check_onnx.py` to check the file against.

use crate::env::ActionSpace;
use crate::error::Refused;
use crate::export::{model, samples};
use crate::policy::{Policy, resolve_run};
use crate::util::{write_atomic, write_json_atomic};
use anyhow::Result;
use clap::Args;
use std::path::{Path, PathBuf};

/// Observations `--samples` records.
pub const SAMPLE_OBSERVATIONS: usize = 10_000;

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Experiment directory (or one of its run-<k> directories).
    pub dir: PathBuf,
    /// The run to export (default: the lowest-numbered run with a checkpoint).
    #[arg(long)]
    pub run: Option<usize>,
    /// The ONNX file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write, as JSON, the policy's actions, distribution parameters and v̂ at 10,000
    /// observations its greedy episodes visit (and at every gridworld cell), for
    /// `scripts/check_onnx.py OUT SAMPLES`.
    #[arg(long)]
    pub samples: Option<PathBuf>,
    /// Seed of those greedy episodes (as `pgrl eval --seed`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Refuses a path that cannot be written before any work: a directory, a missing parent,
/// or a parent that does not take a new file.
fn check_writable(flag: &str, path: &Path) -> Result<()> {
    let refuse = |why: String| -> Result<()> { Err(Refused(format!("{flag}: {why}")).into()) };
    if path.is_dir() {
        return refuse(format!("{} is a directory", path.display()));
    }
    let Some(name) = path.file_name() else {
        return refuse(format!("{} has no file name", path.display()));
    };
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        return refuse(format!("directory {} does not exist", parent.display()));
    }
    let probe = parent.join(format!(
        ".{}.probe-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    match std::fs::File::create(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => refuse(format!("cannot write in {}: {e}", parent.display())),
    }
}

pub fn run(args: ExportArgs) -> Result<i32> {
    check_writable("--out", &args.out)?;
    if let Some(path) = &args.samples {
        check_writable("--samples", path)?;
    }
    resolve_run(&args.dir, args.run)?;
    let policy = Policy::load_run(&args.dir, args.run)?;
    if let ActionSpace::MultiDiscrete(nvec) = policy.action_space() {
        return Err(Refused(format!(
            "{}: the run's actions are multi-discrete {nvec:?}; pgrl export writes policies over Discrete or Box actions only (pgrl::Policy acts on them)",
            args.dir.display()
        ))
        .into());
    }
    let onnx = model(&policy);
    let bytes = onnx.encode();
    write_atomic(&args.out, &bytes)?;
    let outputs: Vec<&str> = onnx.graph.outputs.iter().map(|o| o.name.as_str()).collect();
    println!(
        "{}: {} run {} ({} episodes of training), {} over {}: {} nodes, {} bytes; input observation [batch, {}], outputs {}",
        args.out.display(),
        policy.config().name,
        policy.run(),
        policy.trained_episodes(),
        policy.agent().settings.algorithm.as_str(),
        policy.action_space().describe(),
        onnx.graph.nodes.len(),
        bytes.len(),
        policy.observation_dim(),
        outputs.join(", ")
    );
    if let Some(path) = &args.samples {
        let s = samples(&policy, SAMPLE_OBSERVATIONS, args.seed)?;
        write_json_atomic(path, &s)?;
        println!(
            "{}: {} observations of {} greedy episodes (seed {}){}",
            path.display(),
            s.visited.observations.len(),
            s.episodes,
            args.seed,
            s.grid_cells.as_ref().map_or(String::new(), |g| format!(
                ", and {} gridworld cells",
                g.observations.len()
            ))
        );
    }
    Ok(0)
}
