//! `tune.json` and `TUNE.md`: the trials ranked, with their figures.

use super::journal::Journal;
use super::space;
use super::space::Params;
use super::spec::{BEST_CONFIG_FILE, RESULTS_FILE, TABLE_FILE, Tune, trial_dir};
use super::trials::records;
use crate::experiment::wall_time;
use crate::train::{self};
use crate::util::{write_atomic, write_json_atomic};
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One row of `tune.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrialResult {
    pub trial: usize,
    pub dir: String,
    /// complete, pruned, failed, or unfinished.
    pub state: String,
    pub value: Option<f64>,
    /// The last mark a pruned trial reached.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pruned_at: Option<usize>,
    pub params: Params,
    /// The final figures of the trial's `summary.json`.
    #[serde(flatten)]
    pub figures: crate::metrics::FinalFigures,
    pub worst_run: Option<f64>,
    pub wall_seconds: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// `tune.json`: the trials ranked (complete by value, then pruned, failed and unfinished).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TuneReport {
    pub name: String,
    pub description: String,
    pub objective: String,
    pub seeds: String,
    pub trials: Vec<TrialResult>,
}

/// Reads the journal and every trial's files, and ranks the trials.
pub fn report(dir: &Path, tune: &Tune) -> Result<TuneReport> {
    let records = records(&Journal::new(dir).read()?);
    let mut rows = Vec::new();
    for (&trial, r) in &records {
        let Some(params) = r.params.clone() else {
            continue;
        };
        let tdir = trial_dir(dir, trial);
        let (state, value, error) = match &r.finished {
            Some((s, v, e)) => (s.name().to_string(), *v, e.clone()),
            None => ("unfinished".to_string(), None, None),
        };
        let summary = match tune.trial_config(trial, &params) {
            Ok(config) if tdir.join(crate::experiment::CONFIG_FILE).exists() => {
                train::summary_from_files(&tdir, &config)?
            }
            _ => None,
        };
        let finals: Vec<f64> = summary
            .iter()
            .flat_map(|s| s.runs.iter().filter_map(|r| r.final_mean))
            .collect();
        rows.push(TrialResult {
            trial,
            dir: tdir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            pruned_at: (state == "pruned")
                .then(|| r.reported.keys().next_back().copied())
                .flatten(),
            state,
            value,
            params,
            figures: summary
                .as_ref()
                .map(crate::metrics::FinalFigures::of)
                .unwrap_or_default(),
            worst_run: finals.iter().copied().reduce(f64::min),
            wall_seconds: if tdir.exists() {
                wall_time(&tdir)?
            } else {
                None
            },
            error,
        });
    }
    let order = |r: &TrialResult| match r.state.as_str() {
        "complete" => 0,
        "pruned" => 1,
        "failed" => 2,
        _ => 3,
    };
    rows.sort_by(|a, b| {
        order(a)
            .cmp(&order(b))
            .then(b.pruned_at.cmp(&a.pruned_at))
            .then_with(|| {
                b.value
                    .unwrap_or(f64::NEG_INFINITY)
                    .total_cmp(&a.value.unwrap_or(f64::NEG_INFINITY))
            })
            .then(a.trial.cmp(&b.trial))
    });
    let last_seed = tune.base.seed + tune.base.runs.saturating_sub(1) as u64;
    Ok(TuneReport {
        name: tune.name.clone(),
        description: tune.description.clone(),
        objective: tune.objective.describe(),
        seeds: format!("{}..={last_seed}", tune.base.seed),
        trials: rows,
    })
}

impl TuneReport {
    pub fn best(&self) -> Option<&TrialResult> {
        self.trials.first().filter(|t| t.state == "complete")
    }

    pub fn markdown(&self) -> String {
        let mut out = format!("# Tuning study `{}`\n\n", self.name);
        if !self.description.is_empty() {
            out.push_str(&format!("{}\n\n", self.description));
        }
        out.push_str(&format!(
            "Objective: {} (runs on seeds {}). Final = mean ± std over runs of each run's mean return over its last 100 episodes, with the 95 % bootstrap interval of the mean; IQM = the interquartile mean of the same per-run figures, with its interval; worst = the lowest run's. Pruned trials show their value at the mark where the median rule stopped them.\n\n",
            self.objective, self.seeds
        ));
        out.push_str(
            "| rank | trial | value | runs | final mean ± std | 95 % CI | IQM [95 % CI] | worst run | state | wall s | params |\n",
        );
        out.push_str("|---:|---|---:|---:|---:|---:|---:|---:|---|---:|---|\n");
        let f = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.2}"));
        for (rank, t) in self.trials.iter().enumerate() {
            let state = match (&t.state[..], t.pruned_at, &t.error) {
                ("pruned", Some(m), _) => format!("pruned at {m}"),
                ("failed", _, Some(e)) => format!("failed: {e}"),
                (s, _, _) => s.to_string(),
            };
            let [runs, mean, ci, iqm] = t.figures.cells();
            out.push_str(&format!(
                "| {} | {} | {} | {runs} | {mean} | {ci} | {iqm} | {} | {} | {} | `{}` |\n",
                rank + 1,
                t.dir,
                f(t.value),
                f(t.worst_run),
                state,
                t.wall_seconds
                    .map_or("–".to_string(), |w| format!("{w:.0}")),
                space::describe(&t.params),
            ));
        }
        out
    }

    /// Writes `tune.json`, `TUNE.md` and the best trial's config.
    pub fn write(&self, dir: &Path, tune: &Tune) -> Result<()> {
        write_json_atomic(&dir.join(RESULTS_FILE), self)?;
        write_atomic(&dir.join(TABLE_FILE), self.markdown().as_bytes())?;
        if let Some(best) = self.best() {
            let mut config = tune.trial_config(best.trial, &best.params)?;
            config.name = format!("{}-best", tune.name);
            config.description = format!(
                "Found by pgrl tune `{}`: trial {} of {}, {} = {:.2} on seeds {} ({}).",
                tune.name,
                best.trial,
                self.trials.len(),
                self.objective,
                best.value.unwrap_or(f64::NAN),
                self.seeds,
                space::describe(&best.params)
            );
            write_json_atomic(&dir.join(BEST_CONFIG_FILE), &config)?;
        }
        Ok(())
    }
}
