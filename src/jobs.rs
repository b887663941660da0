//! What a worker is given and what it reports back: the types of the pipe protocol between
//! a `pgrl` command and its worker processes (`worker.rs`), and the outcome of a run. No
//! logic lives here, so that every other module may use these types.

use crate::config::Config;
use crate::metrics::{RunFailure, RunMetrics};
use crate::progress::ProgressEvent;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Run `run` of experiment `exp`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Member {
    pub exp: usize,
    pub run: usize,
}

/// What one worker trains at a time: runs of one shape as one cohort (often a cohort of
/// one run).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Task {
    pub members: Vec<Member>,
}

/// One task for a worker process: what it trains and how.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WorkerJob {
    pub experiments: Vec<(Config, PathBuf)>,
    pub target: Option<crate::config::Budget>,
    /// Progress labels name the experiment.
    pub labelled: bool,
    pub task: Task,
    /// The cores each run of the task may use (`env::gymnasium::set_cores_per_run`).
    pub cores_per_run: usize,
}

/// What became of one run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum RunOutcome {
    /// Reached the target.
    Finished(RunMetrics),
    /// Stopped by a signal after a complete episode (checkpoint written).
    Stopped(RunMetrics),
    /// Was already at the target: nothing changed.
    AlreadyDone(RunMetrics),
    /// Failed (e.g. diverged); its last good checkpoint is kept, and its metrics up to it
    /// where there are any.
    Failed {
        failure: RunFailure,
        metrics: Option<RunMetrics>,
    },
    /// Never started: a stop came before its turn.
    NotStarted { run: usize },
}

impl RunOutcome {
    /// The run's metrics, where it has any.
    pub fn metrics(&self) -> Option<&RunMetrics> {
        match self {
            RunOutcome::Finished(m) | RunOutcome::Stopped(m) | RunOutcome::AlreadyDone(m) => {
                Some(m)
            }
            RunOutcome::Failed { metrics, .. } => metrics.as_ref(),
            RunOutcome::NotStarted { .. } => None,
        }
    }
}

/// A line a worker writes on stdout.
#[derive(Debug, Serialize, Deserialize)]
pub enum WorkerMessage {
    Progress(ProgressEvent),
    Outcomes(Vec<(Member, RunOutcome)>),
}
