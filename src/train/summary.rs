//! An experiment's outcome and `summary.json`: the summary of its runs' files, rebuilt where
//! it is missing, unreadable or not the summary of the runs.

use crate::checkpoint::{self};
use crate::config::Config;
use crate::experiment::{CHECKPOINT_FILE, SUMMARY_FILE, run_dir};
use crate::jobs::RunOutcome;
use crate::metrics::{RunFailure, RunMetrics, Summary};
use crate::util::{read_json, write_json_atomic};
use anyhow::Result;
use std::path::Path;

/// The result of training one experiment.
#[derive(Debug, Clone)]
pub struct ExperimentOutcome {
    pub runs: Vec<RunOutcome>,
    pub summary: Option<Summary>,
    /// `summary.json` was missing, unreadable or not the summary of the runs' files, and was rebuilt
    /// although no run trained.
    pub summary_repaired: bool,
}

impl ExperimentOutcome {
    /// A signal stopped runs (checkpointed) or kept them from starting.
    pub fn stopped(&self) -> bool {
        self.runs
            .iter()
            .any(|r| matches!(r, RunOutcome::Stopped(_) | RunOutcome::NotStarted { .. }))
    }
    pub fn failures(&self) -> Vec<&RunFailure> {
        self.runs
            .iter()
            .filter_map(|r| match r {
                RunOutcome::Failed { failure, .. } => Some(failure),
                _ => None,
            })
            .collect()
    }
    pub fn all_already_done(&self) -> bool {
        self.runs
            .iter()
            .all(|r| matches!(r, RunOutcome::AlreadyDone(_)))
    }
}

/// The summary of an experiment's runs, written to `summary.json` when any run trained or
/// the file is missing, unreadable or not the summary of the runs (so that it heals). `None` in
/// `outcomes`: a run not trained now (left alone by a one-run resume), whose saved metrics
/// still belong in the summary.
pub(super) fn summarize(
    dir: &Path,
    config: &Config,
    outcomes: Vec<Option<RunOutcome>>,
) -> Result<ExperimentOutcome> {
    let mut runs: Vec<RunOutcome> = Vec::with_capacity(config.runs);
    // What the summary is made of: a run that did not start now (a stop came first) is
    // there with what its files hold.
    let mut summarized: Vec<RunOutcome> = Vec::with_capacity(config.runs);
    for (run, outcome) in outcomes.into_iter().enumerate() {
        match outcome {
            Some(RunOutcome::NotStarted { run }) => {
                summarized.extend(saved_outcome(dir, run)?);
                runs.push(RunOutcome::NotStarted { run });
            }
            Some(o) => {
                summarized.push(o.clone());
                runs.push(o);
            }
            None => {
                if let Some(o) = saved_outcome(dir, run)? {
                    summarized.push(o.clone());
                    runs.push(o);
                }
            }
        }
    }
    let summary = summary_of_outcomes(config, &summarized);
    let trained = !runs.iter().all(|r| matches!(r, RunOutcome::AlreadyDone(_)));
    let repaired = !trained && summary_is_stale(dir, &summary);
    if (trained || repaired) && !summarized.is_empty() {
        write_json_atomic(&dir.join(SUMMARY_FILE), &summary)?;
    }
    Ok(ExperimentOutcome {
        runs,
        summary: (!summarized.is_empty()).then_some(summary),
        summary_repaired: repaired && !summarized.is_empty(),
    })
}

/// The summary of an experiment from its runs' files (`None`: no run has any), rebuilding
/// `summary.json` where it is missing, unreadable or not the summary of the runs.
pub fn summary_from_files(dir: &Path, config: &Config) -> Result<Option<Summary>> {
    Ok(summarize(dir, config, vec![None; config.runs])?.summary)
}

/// The summary of an experiment's runs as their files hold them now (`None`: no run has
/// any), writing nothing (for a reader while another process holds the experiment).
pub fn current_summary(dir: &Path, config: &Config) -> Result<Option<Summary>> {
    let mut runs = Vec::new();
    for run in 0..config.runs {
        runs.extend(saved_outcome(dir, run)?);
    }
    Ok((!runs.is_empty()).then(|| summary_of_outcomes(config, &runs)))
}

/// The summary of an experiment's run outcomes (runs without metrics are left out).
fn summary_of_outcomes(config: &Config, outcomes: &[RunOutcome]) -> Summary {
    let runs: Vec<RunMetrics> = outcomes
        .iter()
        .filter_map(|o| o.metrics().cloned())
        .collect();
    let mut summary = Summary::from_runs(
        &config.name,
        &config.env.label(),
        config.algorithm.as_str(),
        &runs,
    );
    summary.failed_runs = outcomes
        .iter()
        .filter_map(|o| match o {
            RunOutcome::Failed { failure, .. } => Some(failure.clone()),
            _ => None,
        })
        .collect();
    summary
}

/// A run's outcome as its files tell it: its metrics (with the error of a run that failed),
/// or its checkpoint's state; `None` if it has neither.
fn saved_outcome(dir: &Path, run: usize) -> Result<Option<RunOutcome>> {
    let rdir = run_dir(dir, run);
    let metrics = match crate::metrics::current_metrics(&rdir) {
        Ok(Some(m)) => m,
        Ok(None) => return Ok(None),
        // An unreadable metrics.json: the checkpoint's record, as before.
        Err(_) if rdir.join(CHECKPOINT_FILE).exists() => RunMetrics::of(
            &checkpoint::load_state(&rdir.join(CHECKPOINT_FILE))?.record,
            None,
        ),
        Err(_) => return Ok(None),
    };
    Ok(Some(match &metrics.error {
        Some(error) => RunOutcome::Failed {
            failure: RunFailure {
                run,
                episode: metrics.record.episodes + 1,
                error: error.clone(),
            },
            metrics: Some(metrics),
        },
        None => RunOutcome::AlreadyDone(metrics),
    }))
}

/// Whether `summary.json` is missing, unreadable, or not the summary of the runs as their
/// files hold them now (`current`): a kill before it was written, or after a run's later
/// checkpoint.
fn summary_is_stale(dir: &Path, current: &Summary) -> bool {
    read_json::<Summary>(&dir.join(SUMMARY_FILE)).map_or(true, |s| s != *current)
}
