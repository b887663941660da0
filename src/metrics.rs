//! `metrics.json` (one run) and `summary.json` (all runs of an experiment).

use crate::diagnostics::NAMES;
use crate::record::RunRecord;
use crate::util::{mean_std, tail_mean};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The window of the "final" figure: the mean return of the last 100 episodes.
pub const FINAL_WINDOW: usize = 100;

/// Bootstrap replicates of the intervals in `summary.json` and the reports built on it.
pub const SUMMARY_REPS: usize = 10_000;

/// A run's `run-<k>/metrics.json`: its record, its final figure and how it ended.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunMetrics {
    #[serde(flatten)]
    pub record: RunRecord,
    /// Mean return of the last 100 episodes (none before the first episode).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_mean: Option<f64>,
    /// Set when the run stopped on an error (e.g. the networks diverged).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// A failed run's last good checkpoint (the one a resume continues from), so that a
    /// later checkpoint shows these metrics stale ([`metrics_are_current`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_checkpoint: Option<CheckpointMark>,
}

/// What tells one checkpoint of a run from another: its counters and its wall time (set
/// afresh at every save, so no two saves of a run share it).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct CheckpointMark {
    pub episodes: usize,
    pub env_steps: u64,
    pub wall_seconds: f64,
}

impl CheckpointMark {
    pub fn of(record: &RunRecord) -> Self {
        Self {
            episodes: record.episodes,
            env_steps: record.env_steps,
            wall_seconds: record.wall_seconds,
        }
    }
}

/// Whether a run's `metrics.json` belongs to its checkpoint's `record`. A run's save
/// writes the checkpoint first and `metrics.json` last, so a kill between the two leaves
/// metrics that do not: those without an error must hold the checkpoint's record (same
/// counters, wall time and returns), a failed run's must name the checkpoint as its last
/// good one (metrics from before that field: at least the checkpoint's episodes).
pub fn metrics_are_current(metrics: &RunMetrics, record: &RunRecord) -> bool {
    let m = &metrics.record;
    match (&metrics.error, &metrics.last_checkpoint) {
        (None, _) => {
            CheckpointMark::of(m) == CheckpointMark::of(record) && m.returns == record.returns
        }
        (Some(_), Some(mark)) => *mark == CheckpointMark::of(record),
        (Some(_), None) => m.episodes >= record.episodes,
    }
}

/// A run's metrics as its files hold them now: `metrics.json` where it belongs to the
/// run's checkpoint (or there is no checkpoint), else the checkpoint's record (a kill
/// between the two writes of a save); `None` with neither file. Reads only.
pub fn current_metrics(rdir: &std::path::Path) -> anyhow::Result<Option<RunMetrics>> {
    use crate::experiment::{CHECKPOINT_FILE, METRICS_FILE};
    let path = rdir.join(METRICS_FILE);
    let ckpt = rdir.join(CHECKPOINT_FILE);
    let saved: Option<RunMetrics> = if path.exists() {
        Some(crate::util::read_json(&path)?)
    } else {
        None
    };
    if !ckpt.exists() {
        return Ok(saved);
    }
    let state = match (crate::checkpoint::load_state(&ckpt), &saved) {
        (Ok(state), _) => state,
        // An unreadable checkpoint cannot say; its metrics are all there is.
        (Err(_), Some(_)) => return Ok(saved),
        (Err(e), None) => return Err(e),
    };
    Ok(Some(match saved {
        Some(m) if metrics_are_current(&m, &state.record) => m,
        _ => RunMetrics::of(&state.record, None),
    }))
}

/// The mean of the last [`FINAL_WINDOW`] returns, `None` without any.
pub fn final_mean(returns: &[f64]) -> Option<f64> {
    (!returns.is_empty()).then(|| tail_mean(returns, FINAL_WINDOW))
}

impl RunMetrics {
    /// The metrics of a run with this record (and, if it failed, its error).
    pub fn of(record: &RunRecord, error: Option<String>) -> Self {
        Self {
            record: record.clone(),
            final_mean: final_mean(&record.returns),
            error,
            last_checkpoint: None,
        }
    }
}

/// Why a run failed, and where.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunFailure {
    pub run: usize,
    /// The episode (1-based) that failed; 0 when the run failed before training (e.g. an
    /// unreadable checkpoint) or its worker process died.
    pub episode: usize,
    pub error: String,
}

impl RunFailure {
    /// "run 2 failed in episode 17: why".
    pub fn describe(&self) -> String {
        if self.episode > 0 {
            format!(
                "run {} failed in episode {}: {}",
                self.run, self.episode, self.error
            )
        } else {
            format!("run {} failed: {}", self.run, self.error)
        }
    }
}

/// Per-run line of `summary.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunSummary {
    pub run: usize,
    pub seed: u64,
    pub episodes: usize,
    /// Mean return of the run's last 100 episodes (none without episodes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_mean: Option<f64>,
    pub env_steps: u64,
    pub wall_seconds: f64,
    pub steps_per_second: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// What `summary.json` says of the spread of the per-run final figures beyond ± std, and
/// what every report row that shows them carries (flattened: the same keys everywhere).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct FinalIntervals {
    /// The 95 % bootstrap interval of the mean of the per-run figures ([`SUMMARY_REPS`]
    /// replicates, seed 0: the same runs give the same interval); none below two runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_mean_ci: Option<[f64; 2]>,
    /// The interquartile mean of the per-run figures (the mean of their middle half), and
    /// its 95 % bootstrap interval.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_iqm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_iqm_ci: Option<[f64; 2]>,
}

impl FinalIntervals {
    /// The two table cells: the mean's interval "[lo, hi]" and "IQM [lo, hi]" ("–" where
    /// absent).
    pub fn cells(&self) -> (String, String) {
        (
            crate::stats::format_ci(self.final_mean_ci),
            crate::stats::format_value_ci(self.final_iqm, self.final_iqm_ci),
        )
    }
}

/// The final figures of a summary as a report row carries them (`sweep.json`,
/// `tune.json`; flattened, so the keys are `summary.json`'s).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct FinalFigures {
    /// Mean over the runs that did not fail of each run's mean return over its last 100
    /// episodes, and their population std.
    pub final_mean: Option<f64>,
    pub final_std: Option<f64>,
    /// The 95 % bootstrap interval of `final_mean`, the IQM of the per-run figures and its
    /// interval.
    #[serde(flatten)]
    pub intervals: FinalIntervals,
    /// How many runs they are over.
    #[serde(default)]
    pub final_runs: usize,
}

impl FinalFigures {
    pub fn of(summary: &Summary) -> Self {
        Self {
            final_mean: summary.final_mean,
            final_std: summary.final_std,
            intervals: summary.intervals,
            final_runs: summary.final_runs,
        }
    }

    /// A table's cells: runs, "mean ± std" (– without), the mean's interval, the IQM with
    /// its interval.
    pub fn cells(&self) -> [String; 4] {
        let (ci, iqm) = self.intervals.cells();
        let mean = match (self.final_mean, self.final_std) {
            (Some(m), Some(s)) => format!("{m:.2} ± {s:.2}"),
            _ => "–".to_string(),
        };
        [self.final_runs.to_string(), mean, ci, iqm]
    }
}

/// A curve's per-episode mean and population std across runs.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct MeanStd {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// `summary.json`: the mean learning curve over runs and the final figures.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub name: String,
    pub env: String,
    pub algorithm: String,
    pub runs: Vec<RunSummary>,
    /// Per-episode mean return across runs (over the runs that reached that episode).
    pub mean_returns: Vec<f64>,
    /// Per-episode population standard deviation across runs.
    pub std_returns: Vec<f64>,
    /// Mean over the runs that did not fail (and have episodes) of each run's mean return
    /// over its last 100 episodes; `final_runs` says how many runs that is. None: no such
    /// run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_mean: Option<f64>,
    /// Population standard deviation of those per-run figures.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_std: Option<f64>,
    /// The number of runs `final_mean` is over.
    #[serde(default)]
    pub final_runs: usize,
    /// The intervals of the final figures (`final_mean_ci`, `final_iqm`, `final_iqm_ci`).
    #[serde(flatten)]
    pub intervals: FinalIntervals,
    /// Runs that failed: which episode, and why. They are in `runs` and the curves up to
    /// their failure, but not in `final_mean`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub failed_runs: Vec<RunFailure>,
    /// Per diagnostic (`diagnostics::NAMES`): the per-episode mean and population std
    /// across the runs that recorded that episode.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub diagnostics: BTreeMap<String, MeanStd>,
    /// Total wall time of the runs (summed) and env steps per second overall.
    pub wall_seconds: f64,
    pub env_steps: u64,
}

impl Summary {
    /// The summary of runs' metrics; `final_mean` is over the runs without an error.
    pub fn from_runs(name: &str, env: &str, algorithm: &str, runs: &[RunMetrics]) -> Self {
        let longest = runs
            .iter()
            .map(|r| r.record.returns.len())
            .max()
            .unwrap_or(0);
        let mut mean_returns = Vec::with_capacity(longest);
        let mut std_returns = Vec::with_capacity(longest);
        for e in 0..longest {
            let at: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.record.returns.get(e).copied())
                .collect();
            let (m, s) = mean_std(&at);
            mean_returns.push(m);
            std_returns.push(s);
        }
        let mut diagnostics = BTreeMap::new();
        for name in NAMES {
            let recorded = runs.iter().any(|r| {
                r.record
                    .diagnostics
                    .get(name)
                    .is_some_and(|s| !s.is_empty())
            });
            if !recorded {
                // A diagnostic of another algorithm.
                continue;
            }
            let longest = runs
                .iter()
                .map(|r| r.record.diagnostics.first_episode + r.record.diagnostics.len())
                .max()
                .unwrap_or(0);
            let mut curve = MeanStd::default();
            for e in 0..longest {
                let at: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| r.record.diagnostics.at(name, e))
                    .collect();
                let (m, s) = if at.is_empty() {
                    (0.0, 0.0)
                } else {
                    mean_std(&at)
                };
                curve.mean.push(m);
                curve.std.push(s);
            }
            if longest > 0 {
                diagnostics.insert(name.to_string(), curve);
            }
        }
        let finals: Vec<f64> = runs
            .iter()
            .filter(|r| r.error.is_none())
            .filter_map(|r| r.final_mean)
            .collect();
        let (final_mean, final_std) = if finals.is_empty() {
            (None, None)
        } else {
            let (m, s) = mean_std(&finals);
            (Some(m), Some(s))
        };
        let figures = (!finals.is_empty()).then(|| {
            crate::stats::summarize(&finals, None, SUMMARY_REPS, &mut crate::rng::stream(0, 0))
        });
        Self {
            name: name.to_string(),
            env: env.to_string(),
            algorithm: algorithm.to_string(),
            runs: runs
                .iter()
                .map(|r| RunSummary {
                    run: r.record.run,
                    seed: r.record.seed,
                    episodes: r.record.episodes,
                    final_mean: r.final_mean,
                    env_steps: r.record.env_steps,
                    wall_seconds: r.record.wall_seconds,
                    steps_per_second: r.record.steps_per_second(),
                    error: r.error.clone(),
                })
                .collect(),
            mean_returns,
            std_returns,
            final_mean,
            final_std,
            final_runs: finals.len(),
            intervals: FinalIntervals {
                final_mean_ci: figures.and_then(|f| f.mean.ci),
                final_iqm: figures.map(|f| f.iqm.value),
                final_iqm_ci: figures.and_then(|f| f.iqm.ci),
            },
            failed_runs: runs
                .iter()
                .filter_map(|r| {
                    Some(RunFailure {
                        run: r.record.run,
                        episode: r.record.episodes + 1,
                        error: r.error.clone()?,
                    })
                })
                .collect(),
            diagnostics,
            wall_seconds: runs.iter().map(|r| r.record.wall_seconds).sum(),
            env_steps: runs.iter().map(|r| r.record.env_steps).sum(),
        }
    }
}

/// The part of a run's record that comparisons and interval curves read: its seed, its
/// learning curve and whether it failed (read from `metrics.json`, else from the run's
/// checkpoint; the diagnostics are skipped).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RunCurve {
    pub run: usize,
    pub seed: u64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
    /// Env steps trained (a rollout run's count the steps of its episodes in progress too).
    #[serde(default)]
    pub env_steps: u64,
    #[serde(default)]
    pub error: Option<String>,
}

/// The curves of every run of an experiment directory that has episodes or a checkpoint,
/// by run number; errors name the file.
pub fn load_run_curves(dir: &std::path::Path) -> anyhow::Result<Vec<RunCurve>> {
    let mut curves = Vec::new();
    for_each_run_curve(dir, |c| {
        curves.push(c);
        Ok(())
    })?;
    Ok(curves)
}

/// Hands `f` the curve of each run of an experiment directory in turn (by run number), so
/// that a caller that keeps only a figure per run holds one run in memory at a time.
pub fn for_each_run_curve(
    dir: &std::path::Path,
    mut f: impl FnMut(RunCurve) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    for (run, rdir) in crate::experiment::existing_runs(dir)? {
        if let Some(m) = current_metrics(&rdir)? {
            f(RunCurve {
                run,
                seed: m.record.seed,
                returns: m.record.returns,
                lengths: m.record.lengths,
                env_steps: m.record.env_steps,
                error: m.error,
            })?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::RunState;
    use crate::config::Config;
    use serde_json::Value;
    use std::path::Path;

    /// The checkpoint's state and `metrics.json` write the run's record under the same keys
    /// and values, and the state reads back equal.
    #[test]
    fn the_state_and_the_metrics_share_the_record() {
        let config = Config::load(Path::new("configs/cartpole-reinforce.json")).unwrap();
        let mut state = RunState::fresh(&config, 2, 7, None);
        state.record.returns = vec![9.0, 0.1 + 0.2];
        state.record.lengths = vec![9, 12];
        state.record.episodes = 2;
        state.record.diagnostics.entropy = vec![0.69, 0.5];
        let as_state = serde_json::to_value(&state).unwrap();
        let as_metrics = serde_json::to_value(RunMetrics::of(&state.record, None)).unwrap();
        let record = serde_json::to_value(&state.record).unwrap();
        for (key, value) in record.as_object().unwrap() {
            assert_eq!(as_state.get(key), Some(value), "{key}");
            assert_eq!(as_metrics.get(key), Some(value), "{key}");
        }
        assert_eq!(as_state.get("diagnostics"), None, "flattened, not nested");
        assert_eq!(
            as_metrics["final_mean"],
            Value::from((9.0 + (0.1 + 0.2)) / 2.0)
        );
        let back: RunState = serde_json::from_value(as_state).unwrap();
        assert_eq!(back, state);
    }
}
