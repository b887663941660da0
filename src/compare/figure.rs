//! `pgrl compare --plot`: performance profiles and IQM learning curves with bands.

use super::scoring::{
    CompareOptions, Comparison, Input, STREAM_FIGURE, ScoreMetric, compare_keeping,
};
use crate::metrics::RunCurve;
use crate::plot::{Curve, PlotOptions};
use crate::rng::{PgrlRng, stream};
use crate::stats::{self, Center};
use anyhow::Result;
use std::path::Path;

/// Which axis the learning curves of the figure use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    Episodes,
    EnvSteps,
}

/// Points of a curve in the figure (the learning curves are thinned to this many).
pub(super) const CURVE_POINTS: usize = 200;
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

pub(super) fn short_metric(m: ScoreMetric) -> String {
    match m {
        ScoreMetric::Final => "final".to_string(),
        ScoreMetric::Greedy => "greedy".to_string(),
        ScoreMetric::Auc => "auc".to_string(),
        ScoreMetric::ReturnAt(e) => format!("return-at:{e}"),
    }
}

/// Each experiment's performance profile: the fraction of its runs scoring above τ, for τ
/// over the range of all scores, with a bootstrap band (runs resampled).
pub(super) fn profiles(comparison: &Comparison, reps: usize, rng: &mut PgrlRng) -> Vec<Curve> {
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
pub(super) fn episode_columns(runs: &[&RunCurve], smooth: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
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
