//! Model-based hyperparameter search (`pgrl tune`). A search file names a base config, a
//! space of config keys to distributions, the objective and a pruner. Trials are proposed
//! in batches of `batch`: the first `startup` uniformly, then by TPE from every trial of the
//! earlier batches. Each trial is an ordinary experiment directory (`trial-NNNN`): trainable,
//! resumable and plottable like any other. The trials of a batch train together (runs with
//! the same network shapes share cohorts), in stages up to each pruning mark, where the
//! median rule stops those below the median of the earlier batches' trials at that mark.
//!
//! Trial k's parameters and its pruning depend only on the seed and on the trials of the
//! batches before k's, which are all finished when k is proposed: the same search file
//! gives the same study whatever the number of processes or machines, and after any
//! interruption. Processes coordinate through the journal (`journal.rs`) and each trial
//! directory's lock, which a process holds while it trains the trial: a trial is never
//! trained by two at once, and one a killed process held is free again at once.

pub mod journal;
pub mod space;

use crate::config::{Budget, Config};
use crate::experiment::{DirLock, add_wall_time, ensure_experiment, wall_time};
use crate::shard::Shard;
use crate::train::{self, TrainOptions};
use crate::util::{mean_std, read_json, write_atomic, write_json_atomic};
use anyhow::{Context, Result, bail};
use journal::{Event, Journal, TrialState};
use serde::{Deserialize, Serialize};
use space::{Observation, Params, Space};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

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

fn default_trials() -> usize {
    20
}
fn default_batch() -> usize {
    4
}
fn default_startup() -> usize {
    8
}
fn default_pruner() -> Option<PrunerSpec> {
    Some(PrunerSpec::default())
}
fn default_k() -> f64 {
    1.0
}
fn default_greedy_episodes() -> usize {
    100
}
fn default_min_trials() -> usize {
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
        let (path, text) = crate::shipped::read(path)
            .with_context(|| format!("cannot read search file {}", path.display()))
            .map_err(crate::error::refused)?;
        let path = path.as_path();
        crate::util::check_unique_keys(&text)
            .with_context(|| format!("invalid {}", path.display()))
            .map_err(crate::error::refused)?;
        let file: TuneFile = serde_json::from_str(&text)
            .with_context(|| format!("invalid {}", path.display()))
            .map_err(crate::error::refused)?;
        let context = || format!("invalid search file {}", path.display());
        let base_path = path.parent().unwrap_or(Path::new(".")).join(&file.base);
        let base = Config::load(&base_path)
            .with_context(context)
            .map_err(crate::error::refused)?;
        let mut sets = file.set.clone();
        sets.extend_from_slice(extra_sets);
        let base = base
            .with_overrides(&sets)
            .with_context(context)
            .map_err(crate::error::refused)?;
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

    fn batch_of(&self, trial: usize) -> std::ops::Range<usize> {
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

/// One trial as the journal tells it.
#[derive(Debug, Clone, Default)]
struct Record {
    params: Option<Params>,
    /// Intermediate values by mark (the first report of each: a resumed stage repeats it).
    reported: BTreeMap<usize, f64>,
    finished: Option<(TrialState, Option<f64>, Option<String>)>,
}

fn records(events: &[Event]) -> BTreeMap<usize, Record> {
    let mut out: BTreeMap<usize, Record> = BTreeMap::new();
    for event in events {
        let r = out.entry(event.trial()).or_default();
        match event {
            Event::Proposed { params, .. } => {
                r.params.get_or_insert_with(|| params.clone());
            }
            Event::Claimed { .. } | Event::Released { .. } => {}
            Event::Reported {
                episodes, value, ..
            } => {
                r.reported.entry(*episodes).or_insert(*value);
            }
            Event::Finished {
                state,
                value,
                error,
                ..
            } => {
                r.finished
                    .get_or_insert_with(|| (*state, *value, error.clone()));
            }
        }
    }
    out
}

/// Something worth telling the user while a study runs.
pub enum Notice<'a> {
    Finished {
        trial: usize,
        state: TrialState,
        value: Option<f64>,
        params: &'a Params,
        error: Option<&'a str>,
    },
    /// Every trial this process may take is done or held by another; waiting for them.
    Waiting { trials: &'a [usize] },
}

/// What one `pgrl tune` invocation did.
#[derive(Debug, Default)]
pub struct TuneOutcome {
    pub trained: usize,
    pub failed: usize,
    /// A signal stopped it (the trials it held are checkpointed and released).
    pub stopped: bool,
}

/// A trial this process holds.
struct Held {
    trial: usize,
    params: Params,
    config: Config,
    dir: PathBuf,
    _lock: DirLock,
}

/// Runs the study in `dir` until all its trials are finished (this process takes those of
/// `shard`), or a signal stops it.
pub fn run(
    dir: &Path,
    tune: &Tune,
    shard: Shard,
    options: &TrainOptions,
    poll: Duration,
    mut notify: impl FnMut(Notice),
) -> Result<TuneOutcome> {
    let journal = Journal::new(dir);
    let me = owner();
    let mut outcome = TuneOutcome::default();
    let mut waiting_for: Vec<usize> = Vec::new();
    loop {
        if crate::signal::stop_requested() {
            outcome.stopped = true;
            return Ok(outcome);
        }
        let claim = claim(
            dir,
            tune,
            &journal,
            shard,
            options.jobs.max(1),
            &me,
            &mut notify,
        )?;
        match claim {
            Claim::Done => return Ok(outcome),
            Claim::Wait(trials) => {
                if trials != waiting_for {
                    notify(Notice::Waiting { trials: &trials });
                    waiting_for = trials;
                }
                std::thread::sleep(poll);
            }
            Claim::Trials(held) => {
                waiting_for.clear();
                train_held(
                    tune,
                    &journal,
                    held,
                    options,
                    &me,
                    &mut outcome,
                    &mut notify,
                )?;
                if outcome.stopped {
                    return Ok(outcome);
                }
            }
        }
    }
}

enum Claim {
    Done,
    Wait(Vec<usize>),
    Trials(Vec<Held>),
}

/// Under the journal's lock: proposes the current batch if needed and takes up to
/// `max_trials` of its unfinished trials of this shard that no other process holds.
fn claim(
    dir: &Path,
    tune: &Tune,
    journal: &Journal,
    shard: Shard,
    max_trials: usize,
    me: &str,
    notify: &mut impl FnMut(Notice),
) -> Result<Claim> {
    let mut locked = journal.lock()?;
    let records = records(&locked.events()?);
    let finished = |k: usize| records.get(&k).is_some_and(|r| r.finished.is_some());
    let Some(first) = (0..tune.trials).find(|&k| !finished(k)) else {
        return Ok(Claim::Done);
    };
    let batch = tune.batch_of(first);
    let mut new_events = Vec::new();
    // Proposals from the batches before this one, all finished, in trial order.
    let history: Vec<Observation> = (0..batch.start)
        .filter_map(|k| {
            let r = records.get(&k)?;
            let (state, value, _) = r.finished.as_ref()?;
            Some(Observation {
                params: r.params.as_ref()?,
                value: (*state == TrialState::Complete).then_some(*value).flatten(),
            })
        })
        .collect();
    let mut proposals = BTreeMap::new();
    for k in batch.clone() {
        let params = match records.get(&k).and_then(|r| r.params.clone()) {
            Some(p) => p,
            None => {
                let p = space::propose(&tune.space, &history, tune.seed, k, tune.startup)?;
                new_events.push(Event::Proposed {
                    trial: k,
                    params: p.clone(),
                });
                p
            }
        };
        proposals.insert(k, params);
    }
    let mut held = Vec::new();
    let mut others = Vec::new();
    for (k, params) in proposals {
        if finished(k) {
            continue;
        }
        // At most `jobs` trials at a time, so that other processes on the directory get the
        // rest of the batch.
        if !shard.owns(k) || held.len() >= max_trials {
            others.push(k);
            continue;
        }
        let config = match tune.trial_config(k, &params) {
            Ok(c) => c,
            Err(e) => {
                let error = format!("{e:#}");
                notify(Notice::Finished {
                    trial: k,
                    state: TrialState::Failed,
                    value: None,
                    params: &params,
                    error: Some(&error),
                });
                new_events.push(Event::Finished {
                    trial: k,
                    state: TrialState::Failed,
                    value: None,
                    error: Some(error),
                });
                continue;
            }
        };
        let tdir = trial_dir(dir, k);
        match DirLock::try_acquire(&tdir)? {
            Ok(lock) => {
                ensure_experiment(&tdir, &config)?;
                new_events.push(Event::Claimed {
                    trial: k,
                    by: me.to_string(),
                });
                held.push(Held {
                    trial: k,
                    params,
                    config,
                    dir: tdir,
                    _lock: lock,
                });
            }
            Err(_) => others.push(k),
        }
    }
    locked.append(&new_events)?;
    Ok(if held.is_empty() {
        Claim::Wait(others)
    } else {
        Claim::Trials(held)
    })
}

/// Trains the held trials of one batch together, stage by stage up to each mark, pruning
/// at the marks and scoring at the end; every decision goes into the journal before the
/// trial's lock is let go.
fn train_held(
    tune: &Tune,
    journal: &Journal,
    mut held: Vec<Held>,
    options: &TrainOptions,
    me: &str,
    outcome: &mut TuneOutcome,
    notify: &mut impl FnMut(Notice),
) -> Result<()> {
    let budget = tune.base.budget();
    let batch_start = tune.batch_of(held[0].trial).start;
    // The marks count episodes (a pruner needs an episode budget, see `Tune`).
    let mut stages: Vec<Budget> = tune.marks.iter().map(|&m| Budget::Episodes(m)).collect();
    stages.push(budget);
    for target in stages {
        if held.is_empty() {
            break;
        }
        let experiments: Vec<(Config, PathBuf)> = held
            .iter()
            .map(|h| (h.config.clone(), h.dir.clone()))
            .collect();
        let stage_options = TrainOptions {
            target: (target != budget).then_some(target),
            ..options.clone()
        };
        let start = Instant::now();
        let results = train::run_experiments(&experiments, &stage_options)?;
        let elapsed = start.elapsed().as_secs_f64();
        for (h, r) in held.iter().zip(&results) {
            if !r.all_already_done() {
                add_wall_time(&h.dir, elapsed)?;
            }
        }
        if results.iter().any(|r| r.stopped()) {
            let released: Vec<Event> = held
                .iter()
                .map(|h| Event::Released {
                    trial: h.trial,
                    by: me.to_string(),
                })
                .collect();
            journal.lock()?.append(&released)?;
            outcome.stopped = true;
            return Ok(());
        }
        let mut locked = journal.lock()?;
        let records = records(&locked.events()?);
        let mut events = Vec::new();
        let mut keep = Vec::new();
        for (h, result) in held.into_iter().zip(results) {
            let ended = if let Some(failure) = result.failures().first() {
                Some((TrialState::Failed, None, Some(failure.describe())))
            } else {
                if let (true, Budget::Episodes(target)) = (target != budget, target) {
                    // The mark's first report is the study's record: a resumed stage (its
                    // runs may be past the mark, stopped in the next stage) reuses it, and a
                    // lost journal is rebuilt from the returns up to the mark, not beyond.
                    let value = match records.get(&h.trial).and_then(|r| r.reported.get(&target)) {
                        Some(&value) => value,
                        None => {
                            let value = tune.objective.combine(&per_run_at(&h, &result, target)?);
                            events.push(Event::Reported {
                                trial: h.trial,
                                episodes: target,
                                value,
                            });
                            value
                        }
                    };
                    let reference: Vec<f64> = (0..batch_start)
                        .filter_map(|k| records.get(&k)?.reported.get(&target).copied())
                        .collect();
                    let prune = reference.len() >= tune.min_trials
                        && value < crate::stats::median(&reference);
                    prune.then_some((TrialState::Pruned, Some(value), None))
                } else {
                    let per_run = match tune.objective.metric {
                        Metric::Final => per_run_finals(&h, result.summary)?,
                        Metric::Greedy => greedy_returns(&h, &tune.objective, options.jobs)?,
                        Metric::OptimalCells => optimal_cells(&h, options.jobs)?,
                    };
                    Some((
                        TrialState::Complete,
                        Some(tune.objective.combine(&per_run)),
                        None,
                    ))
                }
            };
            match ended {
                None => keep.push(h),
                Some((state, value, error)) => {
                    notify(Notice::Finished {
                        trial: h.trial,
                        state,
                        value,
                        params: &h.params,
                        error: error.as_deref(),
                    });
                    outcome.trained += 1;
                    outcome.failed += usize::from(state == TrialState::Failed);
                    events.push(Event::Finished {
                        trial: h.trial,
                        state,
                        value,
                        error,
                    });
                    // `h` and its directory lock go here, before the append below; that is
                    // safe because this process holds the journal's lock until then, and no
                    // other process can claim the trial without reading the journal first.
                }
            }
        }
        locked.append(&events)?;
        drop(locked);
        held = keep;
    }
    Ok(())
}

/// Each run's mean return over the 100 episodes up to the mark `target` (a run resumed
/// after a stop in the next stage holds more).
fn per_run_at(held: &Held, result: &train::ExperimentOutcome, target: usize) -> Result<Vec<f64>> {
    let per_run: Vec<f64> = result
        .runs
        .iter()
        .filter_map(|r| r.metrics())
        .filter_map(|m| {
            crate::metrics::final_mean(&m.record.returns[..target.min(m.record.returns.len())])
        })
        .collect();
    if per_run.is_empty() {
        bail!("{}: no run has episodes", held.dir.display());
    }
    Ok(per_run)
}

/// Each run's mean return over its last 100 episodes, so far.
fn per_run_finals(held: &Held, summary: Option<crate::metrics::Summary>) -> Result<Vec<f64>> {
    let summary = match summary {
        Some(s) => s,
        None => train::summary_from_files(&held.dir, &held.config)?
            .with_context(|| format!("{}: no run has episodes", held.dir.display()))?,
    };
    Ok(summary.runs.iter().filter_map(|r| r.final_mean).collect())
}

fn greedy_returns(held: &Held, objective: &Objective, jobs: usize) -> Result<Vec<f64>> {
    let run_dirs = crate::eval::run_dirs_with_checkpoints(&held.dir)?;
    let results = crate::eval::evaluate_runs(
        &held.config,
        &run_dirs,
        objective.greedy_episodes,
        true,
        0,
        jobs,
    )?;
    // A gridworld's greedy policy is evaluated exactly (no sampling noise in the objective).
    Ok(results
        .iter()
        .map(|r| r.exact_greedy_return.unwrap_or(r.mean_return))
        .collect())
}

/// Each run's fraction of the optimally reached cells where its greedy action is optimal.
fn optimal_cells(held: &Held, jobs: usize) -> Result<Vec<f64>> {
    let world = held
        .config
        .env
        .grid_world()
        .context("objective.metric optimal-cells needs a gridworld env")?;
    let solution = crate::env::grid_solution::solve(world, 1e-12)?;
    let reachable = solution.reachable_cells().len() as f64;
    let run_dirs = crate::eval::run_dirs_with_checkpoints(&held.dir)?;
    let results = crate::eval::evaluate_runs(&held.config, &run_dirs, 1, true, 0, jobs)?;
    Ok(results
        .iter()
        .map(|r| 1.0 - crate::eval::cells_off(&solution, r).len() as f64 / reachable)
        .collect())
}

/// `host pid N`: who claimed a trial (for the journal's record only; the lock is the claim).
fn owner() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most `buf.len()` bytes into the buffer.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let host = if ok {
        let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
        String::from_utf8_lossy(&buf[..end]).into_owned()
    } else {
        "?".to_string()
    };
    format!("{host} pid {}", std::process::id())
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn objectives_combine_runs() {
        let runs = [1.0, 3.0];
        let mut o = Objective::default();
        assert_eq!(o.combine(&runs), 2.0);
        o.aggregate = Aggregate::Worst;
        assert_eq!(o.combine(&runs), 1.0);
        o.aggregate = Aggregate::MeanMinusStd;
        o.k = 2.0;
        assert_eq!(o.combine(&runs), 0.0);
        // IQM of [1, 3, 10, 100]: one cut from each end -> mean of 3 and 10.
        o.aggregate = Aggregate::Iqm;
        assert_eq!(o.combine(&[100.0, 1.0, 10.0, 3.0]), 6.5);
        // The lower end of the mean's interval lies below the mean, above the worst run;
        // one run has no interval and counts as itself.
        o.aggregate = Aggregate::LowerCi;
        let lower = o.combine(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(lower > 1.0 && lower < 3.0, "{lower}");
        assert_eq!(o.combine(&[7.0]), 7.0);
    }
}
