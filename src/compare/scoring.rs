//! The scores: each experiment's runs scored and summarised with bootstrap intervals, each
//! pair compared (probability of improvement, paired or Welch tests, a verdict), and how
//! many seeds a difference needs.

use crate::error::Refused;
use crate::experiment::load_experiment_config;
use crate::metrics::{FINAL_WINDOW, RunCurve, final_mean, for_each_run_curve};
use crate::rng::{PgrlRng, stream};
use crate::stats::{self, Estimate};
use crate::util::{mean_std, tail_mean};
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What a run's score is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScoreMetric {
    /// The mean return of the run's last 100 episodes (as `summary.json`'s `final_mean`).
    Final,
    /// The saved policy's greedy return (a gridworld's exact expected return).
    Greedy,
    /// The mean return over all episodes: rewards learning early as well as well.
    Auc,
    /// The mean return of the 100 episodes up to and including episode E.
    ReturnAt(usize),
}

impl std::str::FromStr for ScoreMetric {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "final" => Ok(Self::Final),
            "greedy" => Ok(Self::Greedy),
            "auc" => Ok(Self::Auc),
            _ => match s.strip_prefix("return-at:").map(str::parse::<usize>) {
                Some(Ok(e)) if e > 0 => Ok(Self::ReturnAt(e)),
                _ => Err(format!(
                    "unknown metric {s:?} (valid: final, greedy, auc, return-at:E with E ≥ 1)"
                )),
            },
        }
    }
}

impl ScoreMetric {
    pub fn describe(&self) -> String {
        match self {
            Self::Final => {
                format!("final: each run's mean return over its last {FINAL_WINDOW} episodes")
            }
            Self::Greedy => {
                "greedy: each run's saved policy acting greedily (exact on a gridworld)".to_string()
            }
            Self::Auc => "auc: each run's mean return over all its episodes".to_string(),
            Self::ReturnAt(e) => format!(
                "return-at:{e}: each run's mean return over episodes {}..={e}",
                e.saturating_sub(FINAL_WINDOW - 1).max(1)
            ),
        }
    }
}

/// How to compare.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    pub metric: ScoreMetric,
    /// Bootstrap replicates per interval.
    pub reps: usize,
    /// Seed of the bootstrap streams.
    pub seed: u64,
    /// The difference in the mean the seed count is computed for.
    pub power: Option<f64>,
    /// Greedy evaluation: episodes per run (unused on gridworlds, which are exact) and
    /// threads.
    pub eval_episodes: usize,
    pub jobs: usize,
}

/// One experiment to compare: where it is and what to call it.
#[derive(Debug, Clone)]
pub struct Input {
    pub dir: PathBuf,
    pub label: String,
}

/// The experiments named by `dirs`: each experiment directory as it is, a sweep's root as
/// its points and a study's root as its trials (in order). Labels default to the config
/// names, made unique by the directory name where two are the same.
pub fn inputs(dirs: &[PathBuf], labels: Option<&[String]>) -> Result<Vec<Input>> {
    let mut found = Vec::new();
    for dir in dirs {
        if !dir.is_dir() {
            return Err(Refused(format!("{}: no such directory", dir.display())).into());
        }
        if crate::sweep::is_sweep_dir(dir) {
            let sweep = crate::sweep::load(dir)?;
            found.extend(
                sweep
                    .points
                    .iter()
                    .map(|p| dir.join(&p.name))
                    .filter(|d| d.is_dir()),
            );
        } else if crate::tune::is_tune_dir(dir) {
            let mut trials: Vec<PathBuf> = std::fs::read_dir(dir)
                .with_context(|| format!("cannot list {}", dir.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.is_dir()
                        && p.file_name()
                            .is_some_and(|n| n.to_string_lossy().starts_with("trial-"))
                })
                .collect();
            trials.sort();
            found.extend(trials);
        } else {
            found.push(dir.clone());
        }
    }
    if let Some(labels) = labels
        && labels.len() != found.len()
    {
        return Err(Refused(format!(
            "--labels: {} label(s) for {} experiment(s)",
            labels.len(),
            found.len()
        ))
        .into());
    }
    let mut names = Vec::with_capacity(found.len());
    for (k, dir) in found.iter().enumerate() {
        let name = match labels {
            Some(l) => l[k].clone(),
            None => match load_experiment_config(dir) {
                Ok(c) => c.name,
                Err(_) => dir_name(dir),
            },
        };
        names.push(name);
    }
    if labels.is_none() {
        let dup: Vec<bool> = names
            .iter()
            .map(|n| names.iter().filter(|m| *m == n).count() > 1)
            .collect();
        for (k, dir) in found.iter().enumerate() {
            if dup[k] {
                names[k] = format!("{} ({})", names[k], dir.display());
            }
        }
    }
    Ok(found
        .into_iter()
        .zip(names)
        .map(|(dir, label)| Input { dir, label })
        .collect())
}

pub(super) fn dir_name(dir: &Path) -> String {
    dir.file_name().map_or_else(
        || dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// An estimate as JSON: `{"value", "ci": [lo, hi] | null}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interval {
    pub value: f64,
    pub ci: Option<[f64; 2]>,
}

impl From<Estimate> for Interval {
    fn from(e: Estimate) -> Self {
        Self {
            value: e.value,
            ci: e.ci,
        }
    }
}

/// A run that has no score: it failed (its networks diverged, its env failed).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailedRun {
    pub run: usize,
    pub seed: u64,
    pub error: String,
}

/// One experiment's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExperimentStats {
    pub name: String,
    pub dir: String,
    /// Runs with a score.
    pub runs: usize,
    pub seeds: Vec<u64>,
    /// Per-run score, in the order of `seeds`.
    pub scores: Vec<f64>,
    /// Runs without a score (not in the statistics; counted here).
    pub failed_runs: Vec<FailedRun>,
    pub mean: Interval,
    pub median: Interval,
    pub iqm: Interval,
    /// Population standard deviation over runs (as every pgrl table's ± std).
    pub std: f64,
    pub worst: f64,
    /// The best return known to be reachable (the env's reference line), if any.
    pub optimum: Option<f64>,
    pub optimality_gap: Option<Interval>,
    /// Episodes the runs trained (fewest and most).
    pub episodes: [usize; 2],
    /// With `--power Δ`: the runs this config and one like it would each need for a
    /// difference Δ in the mean (null: more than 10,000, or one run: no spread to go on).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub runs_needed: Option<Option<usize>>,
}

/// One pair's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairStats {
    pub a: String,
    pub b: String,
    /// P(a > b): the chance that a run of `a` scores above a run of `b` (ties count half).
    pub probability_of_improvement: Interval,
    /// Whether the runs were paired by seed (both trained the same seeds).
    pub paired: bool,
    /// Mean of a − b (by seed when paired), with its bootstrap interval.
    pub mean_difference: Interval,
    /// "sign" (paired) or "welch".
    pub test: String,
    /// The test's two-sided p-value (null: too few runs for it).
    pub p_value: Option<f64>,
    pub verdict: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub runs_needed: Option<Option<usize>>,
}

/// The whole comparison (what `--json` prints).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    pub metric: String,
    pub reps: usize,
    pub seed: u64,
    pub confidence: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub power_delta: Option<f64>,
    pub experiments: Vec<ExperimentStats>,
    pub pairs: Vec<PairStats>,
    /// What the reader must know: failed runs, unequal budgets, single runs.
    pub notes: Vec<String>,
}

/// Bootstrap stream numbers. Every experiment resamples with the stream `summary.json`
/// uses (stream 0), so at seed 0 and 10,000 replicates their intervals are the same
/// figures; each pair has its own stream, and the figure another.
pub(super) const STREAM_EXPERIMENT: u64 = 0;
pub(super) const STREAM_PAIR: u64 = 1 << 32;
pub(super) const STREAM_FIGURE: u64 = 2 << 32;

/// Most runs the seed count looks for.
pub(super) const MAX_RUNS_NEEDED: usize = 10_000;

/// An experiment's runs, each scored (or failed).
pub(super) struct Scored {
    input: Input,
    optimum: Option<f64>,
    /// (seed, score) of the runs with a score, by run number.
    scored: Vec<(u64, f64)>,
    failed: Vec<FailedRun>,
    episodes: [usize; 2],
    /// Runs that have not failed and are short of the budget (stopped, not yet resumed).
    short: usize,
    /// Its config's budget, env (label) and env section.
    budget: crate::config::Budget,
    env: String,
    env_section: serde_json::Value,
    /// Per-run curves, kept only for the figure.
    curves: Vec<RunCurve>,
}

pub(super) fn score_runs(
    input: &Input,
    options: &CompareOptions,
    keep_curves: bool,
) -> Result<Scored> {
    let dir = &input.dir;
    let config = load_experiment_config(dir).map_err(|e| Refused(format!("{e:#}")))?;
    let mut greedy = BTreeMap::new();
    if options.metric == ScoreMetric::Greedy {
        let run_dirs = crate::eval::run_dirs_with_checkpoints(dir)?;
        let results = crate::eval::evaluate_runs(
            &config,
            &run_dirs,
            options.eval_episodes,
            true,
            0,
            options.jobs,
        )?;
        greedy = results
            .iter()
            .map(|r| (r.run, r.exact_greedy_return.unwrap_or(r.mean_return)))
            .collect();
    }
    let mut scored = Vec::new();
    let mut failed = Vec::new();
    let mut episodes = [usize::MAX, 0];
    let budget = config.budget();
    let mut short = 0;
    let mut curves = Vec::new();
    // One run in memory at a time unless the figure needs the curves.
    for_each_run_curve(dir, |r| {
        episodes = [
            episodes[0].min(r.returns.len()),
            episodes[1].max(r.returns.len()),
        ];
        if r.error.is_none() && !budget.reached(r.returns.len(), r.env_steps) {
            short += 1;
        }
        let score = match options.metric {
            _ if r.error.is_some() => None,
            ScoreMetric::Final => final_mean(&r.returns),
            ScoreMetric::Auc => (!r.returns.is_empty()).then(|| mean_std(&r.returns).0),
            ScoreMetric::ReturnAt(e) => {
                if r.returns.len() < e {
                    return Err(Refused(format!(
                        "--metric return-at:{e}: run {} of {} has only {} episodes",
                        r.run,
                        dir.display(),
                        r.returns.len()
                    ))
                    .into());
                }
                Some(tail_mean(&r.returns[..e], FINAL_WINDOW))
            }
            ScoreMetric::Greedy => greedy.get(&r.run).copied(),
        };
        let failure = |error: String| FailedRun {
            run: r.run,
            seed: r.seed,
            error,
        };
        match (&r.error, score) {
            (Some(e), _) => failed.push(failure(e.clone())),
            (None, Some(s)) if s.is_finite() => scored.push((r.seed, s)),
            (None, Some(s)) => failed.push(failure(format!("non-finite score {s}"))),
            (None, None) => failed.push(failure(
                "no score (no episodes, or no checkpoint to evaluate)".to_string(),
            )),
        }
        if keep_curves {
            curves.push(r);
        }
        Ok(())
    })?;
    if episodes[1] == 0 {
        return Err(Refused(format!("{}: no run has episodes", dir.display())).into());
    }
    let optimum = config
        .env
        .references()
        .iter()
        .map(|r| r.value)
        .reduce(f64::max);
    Ok(Scored {
        input: input.clone(),
        optimum,
        scored,
        failed,
        episodes,
        short,
        budget,
        env: config.env.label(),
        env_section: serde_json::to_value(&config.env).unwrap_or_default(),
        curves,
    })
}

/// Compares the experiments of `inputs` (scored, figures, pairs, notes).
pub fn compare(inputs: &[Input], options: &CompareOptions) -> Result<Comparison> {
    Ok(compare_keeping(inputs, options, false)?.0)
}

pub(super) fn compare_keeping(
    inputs: &[Input],
    options: &CompareOptions,
    keep_curves: bool,
) -> Result<(Comparison, Vec<Vec<RunCurve>>)> {
    if inputs.is_empty() {
        bail!("nothing to compare");
    }
    if let Some(delta) = options.power
        && !(delta.is_finite() && delta > 0.0)
    {
        return Err(Refused(format!(
            "--power: the difference must be a positive number, not {delta}"
        ))
        .into());
    }
    let mut scored = Vec::with_capacity(inputs.len());
    for input in inputs {
        scored.push(score_runs(input, options, keep_curves)?);
    }
    let mut notes = Vec::new();
    let mut experiments = Vec::with_capacity(scored.len());
    for s in &scored {
        let name = &s.input.label;
        for f in &s.failed {
            notes.push(format!(
                "{name}: run {} (seed {}) has no score and is left out of the statistics: {}",
                f.run, f.seed, f.error
            ));
        }
        if s.scored.is_empty() {
            return Err(Refused(format!(
                "{}: no run has a score (every run failed)",
                s.input.dir.display()
            ))
            .into());
        }
        if s.scored.len() == 1 {
            notes.push(format!("{name}: one run only, so no confidence interval"));
        }
        // Counts past the budget differ between finished runs (a step budget ends at an
        // episode's end, a rollout run's episode budget at a rollout's): only a run short
        // of it is unfinished (a failed one is noted above).
        if s.short > 0 {
            notes.push(format!(
                "{name}: {} of its runs stopped short of its budget of {} (`pgrl resume {}` continues them)",
                s.short,
                s.budget.describe(),
                s.input.dir.display()
            ));
        }
        let scores: Vec<f64> = s.scored.iter().map(|&(_, v)| v).collect();
        let mut rng = stream(options.seed, STREAM_EXPERIMENT);
        let summary = stats::summarize(&scores, s.optimum, options.reps, &mut rng);
        let std = mean_std(&scores).1;
        experiments.push(ExperimentStats {
            name: name.clone(),
            dir: s.input.dir.display().to_string(),
            runs: scores.len(),
            seeds: s.scored.iter().map(|&(seed, _)| seed).collect(),
            worst: scores.iter().copied().fold(f64::INFINITY, f64::min),
            scores,
            failed_runs: s.failed.clone(),
            mean: summary.mean.into(),
            median: summary.median.into(),
            iqm: summary.iqm.into(),
            std,
            optimum: s.optimum,
            optimality_gap: summary.optimality_gap.map(Into::into),
            episodes: s.episodes,
            runs_needed: options.power.map(|delta| {
                let sd = stats::sample_std(&experiments_scores(s));
                sd.is_finite()
                    .then(|| stats::runs_needed(delta, sd, sd, MAX_RUNS_NEEDED))
                    .flatten()
            }),
        });
    }
    notes.extend(setting_notes(&scored));
    let budgets: Vec<usize> = scored.iter().map(|s| s.episodes[1]).collect();
    let episode_budgets = scored
        .iter()
        .all(|s| matches!(s.budget, crate::config::Budget::Episodes(_)));
    if episode_budgets
        && budgets.iter().any(|&b| b != budgets[0])
        && options.metric != ScoreMetric::Greedy
    {
        notes.push(format!(
            "the experiments trained different numbers of episodes ({}): their scores are over different budgets",
            experiments
                .iter()
                .zip(&budgets)
                .map(|(e, b)| format!("{} {b}", e.name))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let mut pairs = Vec::new();
    let mut index = 0u64;
    for i in 0..scored.len() {
        for j in i + 1..scored.len() {
            let mut rng = stream(options.seed, STREAM_PAIR + index);
            index += 1;
            pairs.push(pair(&scored[i], &scored[j], options, &mut rng));
        }
    }
    let comparison = Comparison {
        metric: options.metric.describe(),
        reps: options.reps,
        seed: options.seed,
        confidence: stats::CONFIDENCE,
        power_delta: options.power,
        experiments,
        pairs,
        notes,
    };
    let curves = scored.into_iter().map(|s| s.curves).collect();
    Ok((comparison, curves))
}

/// Notes on what the experiments differ in beyond their algorithms and hyperparameters:
/// the env (its settings and spaces with it), and a budget of another size or kind.
pub(super) fn setting_notes(scored: &[Scored]) -> Vec<String> {
    let mut notes = Vec::new();
    let listed = |f: &dyn Fn(&Scored) -> String| {
        scored
            .iter()
            .map(|s| format!("{} {}", s.input.label, f(s)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let first = &scored[0];
    if scored.iter().any(|s| s.env != first.env) {
        notes.push(format!(
            "the experiments trained on different envs ({}): their returns are on different scales and their verdicts compare the envs as much as the configs",
            listed(&|s| s.env.clone())
        ));
    } else if scored.iter().any(|s| s.env_section != first.env_section) {
        notes.push(format!(
            "the experiments' env settings differ ({}): their spaces, step caps or dynamics may not be the same",
            listed(&|s| s.env_section.to_string())
        ));
    }
    if scored.iter().any(|s| s.budget != first.budget)
        && !scored
            .iter()
            .all(|s| matches!(s.budget, crate::config::Budget::Episodes(_)))
    {
        notes.push(format!(
            "the experiments have different budgets ({}): their scores are over different amounts of training",
            listed(&|s| s.budget.describe())
        ));
    }
    notes
}

pub(super) fn experiments_scores(s: &Scored) -> Vec<f64> {
    s.scored.iter().map(|&(_, v)| v).collect()
}

pub(super) fn pair(
    a: &Scored,
    b: &Scored,
    options: &CompareOptions,
    rng: &mut PgrlRng,
) -> PairStats {
    let (xa, xb) = (experiments_scores(a), experiments_scores(b));
    let poi = stats::probability_of_improvement(&xa, &xb, options.reps, rng);
    // Paired when both trained the same seeds (failed runs included); the differences are
    // over the seeds both scored.
    let all_seeds = |s: &Scored| {
        let mut v: Vec<u64> = s
            .scored
            .iter()
            .map(|&(seed, _)| seed)
            .chain(s.failed.iter().map(|f| f.seed))
            .collect();
        v.sort_unstable();
        v
    };
    let paired = all_seeds(a) == all_seeds(b);
    let (mean_difference, test, p_value) = if paired {
        let by_seed: BTreeMap<u64, f64> = b.scored.iter().copied().collect();
        let diffs: Vec<f64> = a
            .scored
            .iter()
            .filter_map(|&(seed, va)| by_seed.get(&seed).map(|&vb| va - vb))
            .collect();
        let value = stats::mean(&diffs);
        let ci = stats::mean_interval(&diffs, options.reps, rng);
        (
            Interval { value, ci },
            "sign",
            (!diffs.is_empty()).then(|| stats::sign_test(&diffs)),
        )
    } else {
        let value = stats::mean(&xa) - stats::mean(&xb);
        (
            Interval {
                value,
                ci: difference_interval(&xa, &xb, options.reps, rng),
            },
            "welch",
            stats::welch_t_test(&xa, &xb).map(|w| w.p_value),
        )
    };
    let verdict = verdict(&a.input.label, &b.input.label, &poi);
    let runs_needed = options.power.map(|delta| {
        let (sa, sb) = (stats::sample_std(&xa), stats::sample_std(&xb));
        (sa.is_finite() && sb.is_finite())
            .then(|| stats::runs_needed(delta, sa, sb, MAX_RUNS_NEEDED))
            .flatten()
    });
    PairStats {
        a: a.input.label.clone(),
        b: b.input.label.clone(),
        probability_of_improvement: poi.into(),
        paired,
        mean_difference,
        test: test.to_string(),
        p_value,
        verdict,
        runs_needed,
    }
}

/// The bootstrap interval of mean(x) − mean(y), x and y resampled independently.
pub(super) fn difference_interval(
    x: &[f64],
    y: &[f64],
    reps: usize,
    rng: &mut PgrlRng,
) -> Option<[f64; 2]> {
    if x.len() < 2 || y.len() < 2 || reps == 0 {
        return None;
    }
    use rand::RngExt;
    let mut replicates = Vec::with_capacity(reps);
    for _ in 0..reps {
        let mx: f64 = (0..x.len())
            .map(|_| x[rng.random_range(0..x.len())])
            .sum::<f64>()
            / x.len() as f64;
        let my: f64 = (0..y.len())
            .map(|_| y[rng.random_range(0..y.len())])
            .sum::<f64>()
            / y.len() as f64;
        replicates.push(mx - my);
    }
    Some(stats::percentile_interval(replicates))
}

/// "a better than b: P(a>b) = 0.81 [0.66, 0.93]", or the other way round, or not
/// distinguishable: decided by whether the interval of P(a > b) excludes ½.
pub fn verdict(a: &str, b: &str, poi: &Estimate) -> String {
    let Some([lo, hi]) = poi.ci else {
        return format!(
            "{a} vs {b}: P({a}>{b}) = {:.2}, no interval (one run on a side): cannot tell",
            poi.value
        );
    };
    let level = format!("{:.0} %", stats::CONFIDENCE * 100.0);
    if lo > 0.5 {
        format!(
            "{a} better than {b}: P({a}>{b}) = {:.2} [{lo:.2}, {hi:.2}]",
            poi.value
        )
    } else if hi < 0.5 {
        format!(
            "{b} better than {a}: P({b}>{a}) = {:.2} [{:.2}, {:.2}]",
            1.0 - poi.value,
            1.0 - hi,
            1.0 - lo
        )
    } else {
        format!(
            "{a} and {b} not distinguishable at {level}: P({a}>{b}) = {:.2} [{lo:.2}, {hi:.2}]",
            poi.value
        )
    }
}
