//! A run's record: its counters and learning curve, the one type that a run's
//! `metrics.json` and its checkpoint both hold.

use crate::diagnostics::DiagnosticSeries;
use serde::{Deserialize, Serialize};

/// An env whose episode in progress a resume could not rebuild: it started a fresh episode
/// instead, so the `steps` it had played of the lost one count in the run's env steps but
/// in no episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Unreplayed {
    pub env: usize,
    pub steps: usize,
    /// What the replay did instead.
    pub why: String,
}

/// One run's counters and learning curve: what its `metrics.json` reports and its
/// checkpoint restores (both flatten it, so the keys are the same in both files).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunRecord {
    pub run: usize,
    pub seed: u64,
    /// Undiscounted return of every episode, in order.
    pub returns: Vec<f64>,
    /// Length of every episode.
    pub lengths: Vec<usize>,
    /// Episodes completed (the next episode's index). Checkpoints written before
    /// 2026-12-18 call it `episodes_done`.
    #[serde(alias = "episodes_done")]
    pub episodes: usize,
    pub env_steps: u64,
    /// Wall time spent training the run, summed over resumes.
    pub wall_seconds: f64,
    /// Per-episode diagnostics, one array per name (`diagnostics.rs`).
    #[serde(flatten)]
    pub diagnostics: DiagnosticSeries,
    /// Every env whose episode in progress a resume could not replay, so that the run's
    /// files say where it is not the run an uninterrupted training would have made.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub not_replayed: Vec<NotReplayed>,
}

/// An env a resume could not replay, and the run's env steps at that resume.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct NotReplayed {
    pub env_steps: u64,
    #[serde(flatten)]
    pub lost: Unreplayed,
}

impl RunRecord {
    /// A run before its first episode.
    pub fn new(run: usize, seed: u64) -> Self {
        Self {
            run,
            seed,
            returns: Vec::new(),
            lengths: Vec::new(),
            episodes: 0,
            env_steps: 0,
            wall_seconds: 0.0,
            diagnostics: DiagnosticSeries::default(),
            not_replayed: Vec::new(),
        }
    }

    pub fn steps_per_second(&self) -> f64 {
        self.env_steps as f64 / self.wall_seconds.max(1e-9)
    }
}
