//! A search: its file (base config, space, objective, pruner), the objective's combination
//! of runs, and the study directory's layout (spec, trial directories).

use super::journal::Journal;
use super::space;
use super::space::{Params, Space};
use crate::config::{Budget, Config};
use crate::util::{mean_std, read_json, write_json_atomic};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The resolved study stored in its directory.
pub const SPEC_FILE: &str = "tune-spec.json";
pub const RESULTS_FILE: &str = "tune.json";
pub const TABLE_FILE: &str = "TUNE.md";
/// The best complete trial's config, as a plain config file.
pub const BEST_CONFIG_FILE: &str = "best-config.json";

/// A search file as written by a user (`configs/tune/*.json`).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TuneFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The base config, relative to the search file's directory.
    pub base: PathBuf,
    /// Overrides applied to the base config (`"key=JSON"`, as `--set`).
    #[serde(default)]
    pub set: Vec<String>,
    pub space: Space,
    #[serde(default = "default_trials")]
    pub trials: usize,
    /// Trials proposed (and trained) together.
    #[serde(default = "default_batch")]
    pub batch: usize,
    /// Trials drawn uniformly before TPE takes over.
    #[serde(default = "default_startup")]
    pub startup: usize,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub objective: Objective,
    /// The median pruner (`null`: none).
    #[serde(default = "default_pruner")]
    pub pruner: Option<PrunerSpec>,
}

pub(super) fn default_trials() -> usize {
    20
}
pub(super) fn default_batch() -> usize {
    4
}
pub(super) fn default_startup() -> usize {
    8
}
pub(super) fn default_pruner() -> Option<PrunerSpec> {
    Some(PrunerSpec::default())
}
pub(super) fn default_k() -> f64 {
    1.0
}
pub(super) fn default_greedy_episodes() -> usize {
    100
}
pub(super) fn default_min_trials() -> usize {
    4
}

/// What a trial is worth: a per-run figure, combined over the trial's runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Objective {
    #[serde(default)]
    pub metric: Metric,
    #[serde(default)]
    pub aggregate: Aggregate,
    /// The multiple of the std that `mean-minus-std` subtracts.
    #[serde(default = "default_k")]
    pub k: f64,
    /// Evaluation episodes per run for `greedy`.
    #[serde(default = "default_greedy_episodes")]
    pub greedy_episodes: usize,
}

impl Default for Objective {
    fn default() -> Self {
        Self {
            metric: Metric::default(),
            aggregate: Aggregate::default(),
            k: default_k(),
            greedy_episodes: default_greedy_episodes(),
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Metric {
    /// Each run's mean return over its last 100 training episodes.
    #[default]
    Final,
    /// Each run's saved policy's mean return, acting greedily (on a gridworld its exact
    /// expected return within the step cap).
    Greedy,
    /// Gridworlds only: the fraction of the cells the optimal policy reaches where each
    /// run's greedy policy takes an optimal action (1 = optimal everywhere it matters) —
    /// for near-ties the return hardly sees, such as Cat-vs-Monsters' start cell.
    OptimalCells,
}

/// How the per-run figures combine; `worst`, `mean-minus-std`, `iqm` and `lower-ci` reward
/// configs that hold on every seed rather than on average.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Aggregate {
    #[default]
    Mean,
    Worst,
    MeanMinusStd,
    /// The interquartile mean (the mean of the middle half of the runs): one lucky or
    /// unlucky seed moves it little.
    Iqm,
    /// The lower end of the 95 % bootstrap interval of the mean (10,000 replicates, seed
    /// 0): high only for configs that are good on most seeds, without choosing a k.
    LowerCi,
}

impl Objective {
    /// The objective of per-run figures.
    pub fn combine(&self, per_run: &[f64]) -> f64 {
        let (mean, std) = mean_std(per_run);
        match self.aggregate {
            Aggregate::Mean => mean,
            Aggregate::Worst => per_run.iter().copied().fold(f64::INFINITY, f64::min),
            Aggregate::MeanMinusStd => mean - self.k * std,
            Aggregate::Iqm => crate::stats::iqm(per_run),
            // One run has no interval: its figure is all there is.
            Aggregate::LowerCi => crate::stats::mean_interval(
                per_run,
                crate::metrics::SUMMARY_REPS,
                &mut crate::rng::stream(0, 0),
            )
            .map_or(mean, |[lo, _]| lo),
        }
    }

    pub fn describe(&self) -> String {
        let metric = match self.metric {
            Metric::Final => "final mean (last 100 episodes)".to_string(),
            Metric::Greedy => format!(
                "greedy return (exact on a gridworld, else over {} episodes)",
                self.greedy_episodes
            ),
            Metric::OptimalCells => {
                "fraction of the optimally reached cells where the greedy action is optimal"
                    .to_string()
            }
        };
        match self.aggregate {
            Aggregate::Mean => format!("mean over runs of the {metric}"),
            Aggregate::Worst => format!("worst run's {metric}"),
            Aggregate::MeanMinusStd => {
                format!("mean − {} × std over runs of the {metric}", self.k)
            }
            Aggregate::Iqm => format!("IQM over runs of the {metric}"),
            Aggregate::LowerCi => format!(
                "lower end of the 95 % bootstrap interval of the mean over runs of the {metric}"
            ),
        }
    }
}

/// The median rule as written: marks (episodes; default a quarter, half and three quarters
/// of the way) and how many earlier trials must have reached a mark before it prunes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrunerSpec {
    #[serde(default)]
    pub marks: Vec<usize>,
    #[serde(default = "default_min_trials")]
    pub min_trials: usize,
}

impl Default for PrunerSpec {
    fn default() -> Self {
        Self {
            marks: Vec::new(),
            min_trials: default_min_trials(),
        }
    }
}

/// A study with everything resolved: what `tune-spec.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tune {
    pub name: String,
    pub description: String,
    pub base: Config,
    pub space: Space,
    pub trials: usize,
    pub batch: usize,
    pub startup: usize,
    pub seed: u64,
    pub objective: Objective,
    /// Episode marks where the median rule applies (empty: no pruning).
    pub marks: Vec<usize>,
    pub min_trials: usize,
}

impl Tune {
    /// Reads a search file, resolves its base config (with `extra_sets` after the file's
    /// own `set`) and checks the space against it.
    pub fn from_file(path: &Path, extra_sets: &[String], trials: Option<usize>) -> Result<Self> {
        let (file, base, path) = Config::load_with_base(
            path,
            "search file",
            |f: &TuneFile| (f.base.as_path(), f.set.as_slice()),
            extra_sets,
        )?;
        let context = || format!("invalid search file {}", path.display());
        Self::resolve(file, base, trials)
            .with_context(context)
            .map_err(crate::error::refused)
    }

    fn resolve(file: TuneFile, base: Config, trials: Option<usize>) -> Result<Self> {
        if file.name.trim().is_empty() || file.name.contains(['/', '\\']) {
            bail!("name: must be non-empty and free of path separators");
        }
        if file.space.is_empty() {
            bail!("space: needs at least one parameter");
        }
        for (key, dist) in &file.space {
            dist.validate(key)?;
        }
        let trials = trials.unwrap_or(file.trials);
        if trials == 0 || file.batch == 0 {
            bail!("trials and batch must be at least 1");
        }
        let o = &file.objective;
        if !o.k.is_finite() || o.greedy_episodes == 0 {
            bail!("objective: k must be finite and greedy_episodes at least 1");
        }
        if o.metric == Metric::OptimalCells && base.env.grid_world().is_none() {
            bail!("objective.metric: optimal-cells needs a gridworld env (a tabular task)");
        }
        if o.metric == Metric::OptimalCells && base.has_memory() {
            bail!(
                "objective.metric: optimal-cells needs a policy of the cell alone, not one with memory (policy.recurrent, env.frame_stack)"
            );
        }
        let (marks, min_trials) = match &file.pruner {
            None => (Vec::new(), 0),
            Some(p) => {
                let Budget::Episodes(episodes) = base.budget() else {
                    bail!(
                        "pruner: its marks count episodes; a step budget (env_steps) is tuned without a pruner"
                    );
                };
                let mut marks = if p.marks.is_empty() {
                    (1..4).map(|q| episodes * q / 4).collect()
                } else {
                    p.marks.clone()
                };
                if let Some(m) = marks.iter().find(|&&m| m == 0 || m >= episodes) {
                    bail!("pruner.marks: {m} is not within the {episodes} episodes");
                }
                marks.sort_unstable();
                marks.dedup();
                (marks, p.min_trials.max(1))
            }
        };
        let tune = Self {
            name: file.name,
            description: file.description,
            base,
            space: file.space,
            trials,
            batch: file.batch,
            startup: file.startup,
            seed: file.seed,
            objective: file.objective,
            marks,
            min_trials,
        };
        // Every key must name a config field: try a proposal on the base config.
        let probe = space::propose(&tune.space, &[], tune.seed, 0, 1)?;
        tune.trial_config(0, &probe)?;
        Ok(tune)
    }

    /// Trial `k`'s config.
    pub fn trial_config(&self, k: usize, params: &Params) -> Result<Config> {
        let mut config = self
            .base
            .with_overrides(&space::assignments(params))
            .with_context(|| format!("trial {k} ({})", space::describe(params)))?;
        config.name = format!("{}-t{k:04}", self.name);
        Ok(config)
    }

    pub(super) fn batch_of(&self, trial: usize) -> std::ops::Range<usize> {
        let start = trial / self.batch * self.batch;
        start..(start + self.batch).min(self.trials)
    }

    /// Whether `other` is this study with (at most) another number of trials.
    fn same_study(&self, other: &Tune) -> bool {
        let mut other = other.clone();
        other.trials = self.trials;
        *self == other
    }
}

pub fn trial_dir(dir: &Path, trial: usize) -> PathBuf {
    dir.join(format!("trial-{trial:04}"))
}

/// Whether `dir` is a tuning study.
pub fn is_tune_dir(dir: &Path) -> bool {
    dir.join(SPEC_FILE).exists()
}

/// The study stored in `dir`.
pub fn load(dir: &Path) -> Result<Tune> {
    if !is_tune_dir(dir) {
        bail!(
            "{} is not a pgrl tuning study (no {SPEC_FILE})",
            dir.display()
        );
    }
    read_json(&dir.join(SPEC_FILE))
}

/// Stores the study in `dir`, or checks that the stored one is the same (only the number
/// of trials may change: more trials extend the study).
pub fn prepare(dir: &Path, tune: &Tune) -> Result<()> {
    let spec = dir.join(SPEC_FILE);
    if spec.exists() {
        let stored = load(dir)?;
        if !stored.same_study(tune) {
            bail!(
                "{} holds a different study than this one (the search file, its base config or --set changed); use another --out",
                dir.display()
            );
        }
        if stored.trials == tune.trials {
            return Ok(());
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let _journal = Journal::new(dir).lock()?;
    write_json_atomic(&spec, tune)
}
