//! `pgrl compare`: whether one config beats another, across seeds, with intervals.
//!
//! Each experiment (an experiment directory, or every point of a sweep / trial of a study
//! given by its root) gives one score per run — its final (last-100) mean, its saved
//! policy's greedy return, the mean over all its episodes (AUC) or its last-100 mean at a
//! given episode. For each experiment: mean, median, IQM and (where an optimum is known)
//! optimality gap with 95 % bootstrap intervals (`stats`). For each pair: the probability
//! of improvement with its interval; when both trained the same seeds, the paired
//! difference by seed and the exact sign test, otherwise Welch's t-test; and a verdict
//! line. Optionally, how many seeds a difference Δ needs, and a figure: performance
//! profiles and IQM learning curves with bands.
//!
//! Everything is deterministic: the bootstrap streams come from `--seed` (and a pair's
//! position on the command line), so the same inputs give the same output byte for byte.

use crate::error::Refused;
use crate::experiment::load_experiment_config;
use crate::metrics::{FINAL_WINDOW, RunCurve, final_mean, for_each_run_curve};
use crate::plot::{Curve, PlotOptions};
use crate::rng::{PgrlRng, stream};
use crate::stats::{self, Center, Estimate};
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

fn dir_name(dir: &Path) -> String {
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
const STREAM_EXPERIMENT: u64 = 0;
const STREAM_PAIR: u64 = 1 << 32;
const STREAM_FIGURE: u64 = 2 << 32;

/// Most runs the seed count looks for.
const MAX_RUNS_NEEDED: usize = 10_000;

/// An experiment's runs, each scored (or failed).
struct Scored {
    input: Input,
    optimum: Option<f64>,
    /// (seed, score) of the runs with a score, by run number.
    scored: Vec<(u64, f64)>,
    failed: Vec<FailedRun>,
    episodes: [usize; 2],
    /// The fewest and most env steps of its runs.
    env_steps: [u64; 2],
    /// Its config's budget, env (label) and env section.
    budget: crate::config::Budget,
    env: String,
    env_section: serde_json::Value,
    /// Per-run curves, kept only for the figure.
    curves: Vec<RunCurve>,
}

fn score_runs(input: &Input, options: &CompareOptions, keep_curves: bool) -> Result<Scored> {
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
    let mut env_steps = [u64::MAX, 0];
    let mut curves = Vec::new();
    // One run in memory at a time unless the figure needs the curves.
    for_each_run_curve(dir, |r| {
        episodes = [
            episodes[0].min(r.returns.len()),
            episodes[1].max(r.returns.len()),
        ];
        env_steps = [env_steps[0].min(r.env_steps), env_steps[1].max(r.env_steps)];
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
        env_steps,
        budget: config.budget(),
        env: config.env.label(),
        env_section: serde_json::to_value(&config.env).unwrap_or_default(),
        curves,
    })
}

/// Compares the experiments of `inputs` (scored, figures, pairs, notes).
pub fn compare(inputs: &[Input], options: &CompareOptions) -> Result<Comparison> {
    Ok(compare_keeping(inputs, options, false)?.0)
}

fn compare_keeping(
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
        // A step budget ends each run at the end of an episode: episode counts differ.
        match s.budget {
            crate::config::Budget::Episodes(_) if s.episodes[0] != s.episodes[1] => {
                notes.push(format!(
                    "{name}: its runs trained {} to {} episodes (unfinished runs?)",
                    s.episodes[0], s.episodes[1]
                ));
            }
            crate::config::Budget::EnvSteps(n) if s.env_steps[0] < n => {
                notes.push(format!(
                    "{name}: its runs trained {} to {} of {n} env steps (unfinished runs?)",
                    s.env_steps[0], s.env_steps[1]
                ));
            }
            _ => {}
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
fn setting_notes(scored: &[Scored]) -> Vec<String> {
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

fn experiments_scores(s: &Scored) -> Vec<f64> {
    s.scored.iter().map(|&(_, v)| v).collect()
}

fn pair(a: &Scored, b: &Scored, options: &CompareOptions, rng: &mut PgrlRng) -> PairStats {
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
fn difference_interval(x: &[f64], y: &[f64], reps: usize, rng: &mut PgrlRng) -> Option<[f64; 2]> {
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

/// A figure with a value and interval: "12.34 [10.00, 14.00]" (or just the value).
fn fmt_interval(i: &Interval) -> String {
    match i.ci {
        Some([lo, hi]) => format!("{:.2} [{lo:.2}, {hi:.2}]", i.value),
        None => format!("{:.2}", i.value),
    }
}

fn fmt_p(p: Option<f64>) -> String {
    match p {
        None => "–".to_string(),
        Some(p) if p < 1e-4 => format!("{p:.1e}"),
        Some(p) => format!("{p:.4}"),
    }
}

fn fmt_needed(n: Option<Option<usize>>) -> String {
    match n {
        None => String::new(),
        Some(None) => format!("> {MAX_RUNS_NEEDED} (or no spread)"),
        Some(Some(n)) => n.to_string(),
    }
}

impl Comparison {
    /// The comparison as Markdown (what `pgrl compare` prints).
    pub fn markdown(&self) -> String {
        let mut out = String::from("# Comparison\n\n");
        out.push_str(&format!(
            "Score: {}. Intervals: {:.0} % percentile bootstrap over runs ({} replicates, seed {}). IQM = the mean of the middle half of the runs' scores; std = population std over runs.\n\n",
            self.metric,
            self.confidence * 100.0,
            self.reps,
            self.seed
        ));
        let gap = self.experiments.iter().any(|e| e.optimality_gap.is_some());
        out.push_str("| experiment | runs | mean [95 % CI] | median [95 % CI] | IQM [95 % CI] | std | worst |");
        out.push_str(if gap {
            " optimality gap [95 % CI] |\n"
        } else {
            "\n"
        });
        out.push_str("|---|---:|---:|---:|---:|---:|---:|");
        out.push_str(if gap { "---:|\n" } else { "\n" });
        for e in &self.experiments {
            let failed = if e.failed_runs.is_empty() {
                String::new()
            } else {
                format!(" (+{} failed)", e.failed_runs.len())
            };
            out.push_str(&format!(
                "| {} | {}{failed} | {} | {} | {} | {:.2} | {:.2} |",
                e.name,
                e.runs,
                fmt_interval(&e.mean),
                fmt_interval(&e.median),
                fmt_interval(&e.iqm),
                e.std,
                e.worst
            ));
            if gap {
                out.push_str(&match &e.optimality_gap {
                    Some(g) => format!(
                        " {} (optimum {:.2}) |\n",
                        fmt_interval(g),
                        e.optimum.unwrap_or(f64::NAN)
                    ),
                    None => " – |\n".to_string(),
                });
            } else {
                out.push('\n');
            }
        }
        if !self.pairs.is_empty() {
            out.push_str("\n## Pairs\n\n");
            for p in &self.pairs {
                let test = if p.paired {
                    format!(
                        "paired by seed: mean difference {}, exact sign test p = {}",
                        fmt_interval(&p.mean_difference),
                        fmt_p(p.p_value)
                    )
                } else {
                    format!(
                        "different seeds: mean difference {}, Welch t-test p = {}",
                        fmt_interval(&p.mean_difference),
                        fmt_p(p.p_value)
                    )
                };
                out.push_str(&format!("- {}; {test}\n", p.verdict));
            }
        }
        if let Some(delta) = self.power_delta {
            out.push_str(&format!(
                "\n## Seeds needed\n\nRuns each config would need for a two-sided Welch t-test (α = {}) to detect a difference of {delta} in the mean with power {}, from the observed sample std (per config: against a config with the same spread).\n\n| config or pair | runs needed (each) |\n|---|---:|\n",
                stats::ALPHA,
                stats::POWER
            ));
            for e in &self.experiments {
                out.push_str(&format!("| {} | {} |\n", e.name, fmt_needed(e.runs_needed)));
            }
            for p in &self.pairs {
                out.push_str(&format!(
                    "| {} vs {} | {} |\n",
                    p.a,
                    p.b,
                    fmt_needed(p.runs_needed)
                ));
            }
        }
        if !self.notes.is_empty() {
            out.push_str("\nNotes:\n");
            for n in &self.notes {
                out.push_str(&format!("- {n}\n"));
            }
        }
        out
    }
}

/// Which axis the learning curves of the figure use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    Episodes,
    EnvSteps,
}

/// Points of a curve in the figure (the learning curves are thinned to this many).
const CURVE_POINTS: usize = 200;
/// Bootstrap replicates per point of a curve band (fewer than the table's: 200 points).
pub const CURVE_REPS: usize = 1000;

/// `pgrl compare --plot`: the performance profiles (left) and the IQM learning curves with
/// bands (right) of the experiments, side by side in one PNG or SVG.
pub fn figure(
    inputs: &[Input],
    options: &CompareOptions,
    out: &Path,
    axis: Axis,
    smooth: usize,
) -> Result<Comparison> {
    let (comparison, curves) = compare_keeping(inputs, options, true)?;
    let mut rng = stream(options.seed, STREAM_FIGURE);
    let reps = options.reps.min(CURVE_REPS);
    let profiles = profiles(&comparison, reps, &mut rng);
    let mut learning = Vec::with_capacity(curves.len());
    for (e, runs) in comparison.experiments.iter().zip(&curves) {
        let runs: Vec<&RunCurve> = runs.iter().filter(|r| r.error.is_none()).collect();
        let (x, columns) = match axis {
            Axis::Episodes => episode_columns(&runs, smooth),
            Axis::EnvSteps => step_columns(&runs, smooth),
        };
        let [center, lo, hi] = stats::curve_with_interval(&columns, Center::Iqm, reps, &mut rng);
        learning.push(Curve {
            label: e.name.clone(),
            env: String::new(),
            algorithm: String::new(),
            title: String::new(),
            references: e
                .optimum
                .map(|v| crate::env::Reference {
                    value: v,
                    label: format!("optimum {v:.2}"),
                })
                .into_iter()
                .collect(),
            runs: runs.len(),
            std: vec![0.0; center.len()],
            mean: center,
            x,
            band: Some((lo, hi)),
        });
    }
    let left = PlotOptions {
        out: out.to_path_buf(),
        smooth: 1,
        title: Some("Performance profile".to_string()),
        y_label: "fraction of runs with score > τ".to_string(),
        x_label: format!("τ ({})", short_metric(options.metric)),
        band_note: Some(format!(
            "shaded: {:.0} % bootstrap band",
            stats::CONFIDENCE * 100.0
        )),
        width: crate::plot::DEFAULT_WIDTH,
        height: crate::plot::DEFAULT_HEIGHT,
    };
    let right = PlotOptions {
        title: Some("IQM learning curves".to_string()),
        y_label: if smooth > 1 {
            format!("return (trailing mean over {smooth} episodes per run)")
        } else {
            "return (undiscounted)".to_string()
        },
        x_label: match axis {
            Axis::Episodes => "episode".to_string(),
            Axis::EnvSteps => "env steps".to_string(),
        },
        band_note: Some(format!(
            "shaded: {:.0} % bootstrap CI of the IQM",
            stats::CONFIDENCE * 100.0
        )),
        ..left.clone()
    };
    crate::plot::plot_panels(&[(profiles, left), (learning, right)], out)?;
    Ok(comparison)
}

fn short_metric(m: ScoreMetric) -> String {
    match m {
        ScoreMetric::Final => "final".to_string(),
        ScoreMetric::Greedy => "greedy".to_string(),
        ScoreMetric::Auc => "auc".to_string(),
        ScoreMetric::ReturnAt(e) => format!("return-at:{e}"),
    }
}

/// Each experiment's performance profile: the fraction of its runs scoring above τ, for τ
/// over the range of all scores, with a bootstrap band (runs resampled).
fn profiles(comparison: &Comparison, reps: usize, rng: &mut PgrlRng) -> Vec<Curve> {
    let all: Vec<f64> = comparison
        .experiments
        .iter()
        .flat_map(|e| e.scores.iter().copied())
        .collect();
    let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = if hi > lo { hi - lo } else { 1.0 };
    let taus: Vec<f64> = (0..=CURVE_POINTS)
        .map(|k| lo - 0.02 * span + 1.04 * span * k as f64 / CURVE_POINTS as f64)
        .collect();
    comparison
        .experiments
        .iter()
        .map(|e| {
            let mut sorted = e.scores.clone();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len();
            let above = |v: &[f64], tau: f64| {
                v.iter().filter(|&&s| s > tau).count() as f64 / v.len() as f64
            };
            let center: Vec<f64> = taus.iter().map(|&t| above(&sorted, t)).collect();
            let mut band = (center.clone(), center.clone());
            if n >= 2 && reps > 0 {
                use rand::RngExt;
                let mut per_tau: Vec<Vec<f64>> = vec![Vec::with_capacity(reps); taus.len()];
                let mut sample = vec![0.0; n];
                for _ in 0..reps {
                    for s in sample.iter_mut() {
                        *s = sorted[rng.random_range(0..n)];
                    }
                    for (k, &t) in taus.iter().enumerate() {
                        per_tau[k].push(above(&sample, t));
                    }
                }
                let intervals: Vec<[f64; 2]> = per_tau
                    .into_iter()
                    .map(stats::percentile_interval)
                    .collect();
                band = (
                    intervals.iter().map(|i| i[0]).collect(),
                    intervals.iter().map(|i| i[1]).collect(),
                );
            }
            Curve {
                label: e.name.clone(),
                env: String::new(),
                algorithm: String::new(),
                title: String::new(),
                references: Vec::new(),
                runs: n,
                std: vec![0.0; center.len()],
                mean: center,
                x: taus.clone(),
                band: Some(band),
            }
        })
        .collect()
}

/// Per episode (thinned to at most [`CURVE_POINTS`] points): every run's (smoothed) return
/// at that episode, over the runs that reached it.
fn episode_columns(runs: &[&RunCurve], smooth: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let curves: Vec<Vec<f64>> = runs
        .iter()
        .map(|r| crate::plot::smooth(&r.returns, smooth))
        .collect();
    let longest = curves.iter().map(Vec::len).max().unwrap_or(0);
    let every = longest.div_ceil(CURVE_POINTS).max(1);
    let mut x = Vec::new();
    let mut columns = Vec::new();
    let mut e = every - 1;
    while e < longest {
        x.push((e + 1) as f64);
        columns.push(curves.iter().filter_map(|c| c.get(e).copied()).collect());
        e += every;
    }
    (x, columns)
}

/// Per env-step count (at most [`CURVE_POINTS`] points up to the fewest steps any run
/// took): every run's (smoothed) return of the last episode it finished by then, from the
/// point on where every run has finished one.
pub fn step_columns(runs: &[&RunCurve], smooth: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let ends: Vec<Vec<u64>> = runs
        .iter()
        .map(|r| {
            r.lengths
                .iter()
                .scan(0u64, |total, &l| {
                    *total += l as u64;
                    Some(*total)
                })
                .collect()
        })
        .collect();
    let curves: Vec<Vec<f64>> = runs
        .iter()
        .map(|r| crate::plot::smooth(&r.returns, smooth))
        .collect();
    let first = ends
        .iter()
        .filter_map(|e| e.first().copied())
        .max()
        .unwrap_or(0);
    let last = ends
        .iter()
        .filter_map(|e| e.last().copied())
        .min()
        .unwrap_or(0);
    let mut x = Vec::new();
    let mut columns = Vec::new();
    if last < first || last == 0 {
        return (x, columns);
    }
    for k in 0..=CURVE_POINTS {
        let step = first + (last - first) * k as u64 / CURVE_POINTS as u64;
        x.push(step as f64);
        columns.push(
            ends.iter()
                .zip(&curves)
                .filter_map(|(e, c)| {
                    let done = e.partition_point(|&t| t <= step);
                    done.checked_sub(1).and_then(|i| c.get(i).copied())
                })
                .collect(),
        );
    }
    (x, columns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metric_parses() {
        assert_eq!("final".parse(), Ok(ScoreMetric::Final));
        assert_eq!("return-at:500".parse(), Ok(ScoreMetric::ReturnAt(500)));
        assert!("return-at:0".parse::<ScoreMetric>().is_err());
        assert!("best".parse::<ScoreMetric>().is_err());
    }

    #[test]
    fn verdicts_follow_the_interval() {
        let e = |value, lo, hi| Estimate {
            value,
            ci: Some([lo, hi]),
        };
        assert_eq!(
            verdict("a", "b", &e(0.81, 0.66, 0.93)),
            "a better than b: P(a>b) = 0.81 [0.66, 0.93]"
        );
        assert_eq!(
            verdict("a", "b", &e(0.2, 0.1, 0.3)),
            "b better than a: P(b>a) = 0.80 [0.70, 0.90]"
        );
        assert!(verdict("a", "b", &e(0.55, 0.3, 0.8)).contains("not distinguishable at 95 %"));
        assert!(
            verdict(
                "a",
                "b",
                &Estimate {
                    value: 1.0,
                    ci: None
                }
            )
            .contains("cannot tell")
        );
    }

    #[test]
    fn step_columns_take_the_last_finished_episode() {
        let r = RunCurve {
            run: 0,
            seed: 0,
            returns: vec![1.0, 2.0, 3.0],
            lengths: vec![10, 10, 10],
            env_steps: 30,
            error: None,
        };
        let (x, cols) = step_columns(&[&r, &r], 1);
        assert_eq!(x.first(), Some(&10.0));
        assert_eq!(x.last(), Some(&30.0));
        assert_eq!(cols[0], vec![1.0, 1.0]);
        assert_eq!(cols.last().unwrap(), &vec![3.0, 3.0]);
    }
}
