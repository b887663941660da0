//! Statistics across seeded runs: point estimates with bootstrap confidence intervals, the
//! probability of improvement, tests of a difference, and how many seeds a comparison
//! needs.
//!
//! What and why (Agarwal et al., "Deep RL at the Edge of the Statistical Precipice", 2021;
//! Colas et al., "How Many Random Seeds?", 2018): a handful of runs gives a noisy mean, so
//! every figure comes with a 95 % percentile-bootstrap interval, and the interquartile
//! mean (IQM, the mean of the middle half of the runs) sits beside the mean as a figure
//! that one outlying seed does not move much. The definitions follow rliable's, so that
//! `scripts/check_stats_rliable.py` can compare the two:
//! - IQM = `scipy.stats.trim_mean(x, 0.25)`: ⌊n/4⌋ scores cut from each end.
//! - optimality gap = `optimum − mean(min(x, optimum))`.
//! - probability of improvement P(X > Y) = (#{x > y} + ½ #{x = y}) / (n·m) over all pairs
//!   (the Mann–Whitney U statistic over n·m); its interval resamples X and Y independently.
//! - percentile interval: the 2.5 % and 97.5 % quantiles of the bootstrap replicates, with
//!   numpy's default (linear) interpolation.
//!
//! With one env per experiment, rliable's stratified bootstrap (runs resampled within each
//! task) is the plain bootstrap over runs. Resampling is done on counts: the scores are
//! sorted once, and a replicate draws how often each sorted score appears, so the mean,
//! median and IQM of a replicate cost O(n) without sorting it (10,000 replicates of 10,000
//! runs take a fraction of a second). Replicates come from a ChaCha8 stream of the caller's
//! seed: the same inputs give the same intervals bit for bit.

use crate::rng::PgrlRng;
use rand::RngExt;

/// Confidence level of every interval, and the probability left in each tail (2.5 %,
/// written exactly rather than computed as (1 − 0.95)/2, which rounds above 0.025).
pub const CONFIDENCE: f64 = 0.95;
const TAIL: f64 = 0.025;
/// Significance level of the tests and the power analysis.
pub const ALPHA: f64 = 0.05;
/// Power the seed-count analysis asks for.
pub const POWER: f64 = 0.8;

/// The arithmetic mean (NaN of nothing).
pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Sample standard deviation (n − 1 in the denominator; NaN below two values).
pub fn sample_std(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return f64::NAN;
    }
    let m = mean(x);
    (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
}

fn sorted(x: &[f64]) -> Vec<f64> {
    let mut v = x.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

/// The median (the mean of the two middle values of an even count).
pub fn median(x: &[f64]) -> f64 {
    let v = sorted(x);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// How many scores the IQM cuts from each end: ⌊n/4⌋, as `scipy.stats.trim_mean(x, 0.25)`.
fn iqm_cut(n: usize) -> usize {
    n / 4
}

/// The interquartile mean: the mean of the scores left after cutting ⌊n/4⌋ from each end.
pub fn iqm(x: &[f64]) -> f64 {
    let v = sorted(x);
    let cut = iqm_cut(v.len());
    mean(&v[cut..v.len() - cut])
}

/// How far the scores fall short of `optimum` on average (scores above it count as it).
pub fn optimality_gap(x: &[f64], optimum: f64) -> f64 {
    optimum - x.iter().map(|&v| v.min(optimum)).sum::<f64>() / x.len() as f64
}

/// The `q`-quantile of sorted values with linear interpolation between order statistics
/// (numpy's default method).
pub fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let pos = q * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(v.len() - 1);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// The percentile interval of bootstrap replicates (sorted here).
pub fn percentile_interval(mut replicates: Vec<f64>) -> [f64; 2] {
    replicates.sort_by(f64::total_cmp);
    [
        quantile_sorted(&replicates, TAIL),
        quantile_sorted(&replicates, 1.0 - TAIL),
    ]
}

/// A point estimate and its interval (`None` where the data cannot give one, e.g. one run).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub ci: Option<[f64; 2]>,
}

/// "[lo, hi]" with two decimals, "–" without an interval (reports' tables).
pub fn format_ci(ci: Option<[f64; 2]>) -> String {
    ci.map_or("–".to_string(), |[lo, hi]| format!("[{lo:.2}, {hi:.2}]"))
}

/// "v [lo, hi]", "v" without an interval, "–" without a value (reports' tables).
pub fn format_value_ci(value: Option<f64>, ci: Option<[f64; 2]>) -> String {
    match (value, ci) {
        (Some(v), Some(_)) => format!("{v:.2} {}", format_ci(ci)),
        (Some(v), None) => format!("{v:.2}"),
        (None, _) => "–".to_string(),
    }
}

/// A bootstrap replicate as counts over the sorted scores: `counts[i]` copies of
/// `sorted[i]`, `n` in all.
fn draw_counts(n: usize, rng: &mut PgrlRng, counts: &mut [u32]) {
    counts.iter_mut().for_each(|c| *c = 0);
    for _ in 0..n {
        counts[rng.random_range(0..n)] += 1;
    }
}

/// The sum of the order statistics `from..to` (0-based, of the replicate) of a replicate.
fn sum_of_ranks(sorted: &[f64], counts: &[u32], from: usize, to: usize) -> f64 {
    let mut sum = 0.0;
    let mut at = 0usize;
    for (&x, &c) in sorted.iter().zip(counts) {
        let (lo, hi) = (at, at + c as usize);
        let overlap = hi.min(to).saturating_sub(lo.max(from));
        sum += x * overlap as f64;
        at = hi;
        if at >= to {
            break;
        }
    }
    sum
}

/// What one pass over a replicate's counts gives: the sum of its scores, its median, the
/// sum of its order statistics `cut..n−cut` (the IQM's), and the sum of `clipped` (the
/// scores capped at the optimum; empty without one).
struct Replicate {
    sum: f64,
    median: f64,
    middle_sum: f64,
    clipped_sum: f64,
}

fn replicate(sorted: &[f64], clipped: &[f64], counts: &[u32], cut: usize) -> Replicate {
    let n: usize = counts.iter().map(|&c| c as usize).sum();
    let (lo_rank, hi_rank) = ((n - 1) / 2, n / 2);
    let (mut sum, mut middle_sum, mut clipped_sum) = (0.0, 0.0, 0.0);
    let (mut lo_value, mut hi_value) = (f64::NAN, f64::NAN);
    let mut at = 0usize;
    for (i, (&x, &c)) in sorted.iter().zip(counts).enumerate() {
        if c == 0 {
            continue;
        }
        let (lo, hi) = (at, at + c as usize);
        sum += x * f64::from(c);
        if let Some(&y) = clipped.get(i) {
            clipped_sum += y * f64::from(c);
        }
        let overlap = hi.min(n - cut).saturating_sub(lo.max(cut));
        middle_sum += x * overlap as f64;
        if (lo..hi).contains(&lo_rank) {
            lo_value = x;
        }
        if (lo..hi).contains(&hi_rank) {
            hi_value = x;
        }
        at = hi;
    }
    let median = if lo_rank == hi_rank {
        lo_value
    } else {
        0.5 * (lo_value + hi_value)
    };
    Replicate {
        sum,
        median,
        middle_sum,
        clipped_sum,
    }
}

/// The mean, median, IQM and (with an optimum) optimality gap of scores, each with its
/// bootstrap interval over `reps` replicates drawn from `rng` (no interval below two
/// scores: a single run says nothing about the spread).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figures {
    pub mean: Estimate,
    pub median: Estimate,
    pub iqm: Estimate,
    pub optimality_gap: Option<Estimate>,
}

pub fn summarize(scores: &[f64], optimum: Option<f64>, reps: usize, rng: &mut PgrlRng) -> Figures {
    assert!(!scores.is_empty(), "summarize needs at least one score");
    let n = scores.len();
    let v = sorted(scores);
    let mut intervals: Option<[Vec<f64>; 4]> = None;
    if n >= 2 && reps > 0 {
        let mut reps_of: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(reps));
        let mut counts = vec![0u32; n];
        let cut = iqm_cut(n);
        let clipped: Vec<f64> = optimum.map_or_else(Vec::new, |o| {
            v.iter().map(|&x| x.min(o)).collect::<Vec<f64>>()
        });
        for _ in 0..reps {
            draw_counts(n, rng, &mut counts);
            let r = replicate(&v, &clipped, &counts, cut);
            reps_of[0].push(r.sum / n as f64);
            reps_of[1].push(r.median);
            reps_of[2].push(r.middle_sum / (n - 2 * cut) as f64);
            if let Some(o) = optimum {
                reps_of[3].push(o - r.clipped_sum / n as f64);
            }
        }
        intervals = Some(reps_of);
    }
    let mut intervals =
        intervals.map(|r| r.map(|reps| (!reps.is_empty()).then(|| percentile_interval(reps))));
    let mut take = |i: usize| intervals.as_mut().and_then(|r| r[i].take());
    Figures {
        mean: Estimate {
            value: mean(scores),
            ci: take(0),
        },
        median: Estimate {
            value: median(scores),
            ci: take(1),
        },
        iqm: Estimate {
            value: iqm(scores),
            ci: take(2),
        },
        optimality_gap: optimum.map(|o| Estimate {
            value: optimality_gap(scores, o),
            ci: take(3),
        }),
    }
}

/// The bootstrap interval of the mean alone (for curves and reports).
pub fn mean_interval(scores: &[f64], reps: usize, rng: &mut PgrlRng) -> Option<[f64; 2]> {
    let n = scores.len();
    if n < 2 || reps == 0 {
        return None;
    }
    let v = sorted(scores);
    let mut counts = vec![0u32; n];
    let replicates = (0..reps)
        .map(|_| {
            draw_counts(n, rng, &mut counts);
            sum_of_ranks(&v, &counts, 0, n) / n as f64
        })
        .collect();
    Some(percentile_interval(replicates))
}

/// The bootstrap interval of the IQM alone (for curves).
pub fn iqm_interval(scores: &[f64], reps: usize, rng: &mut PgrlRng) -> Option<[f64; 2]> {
    let n = scores.len();
    if n < 2 || reps == 0 {
        return None;
    }
    let v = sorted(scores);
    let cut = iqm_cut(n);
    let mut counts = vec![0u32; n];
    let replicates = (0..reps)
        .map(|_| {
            draw_counts(n, rng, &mut counts);
            sum_of_ranks(&v, &counts, cut, n - cut) / (n - 2 * cut) as f64
        })
        .collect();
    Some(percentile_interval(replicates))
}

/// The line an interval curve draws: the mean or the IQM across runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Center {
    Mean,
    Iqm,
}

/// A curve across runs with its bootstrap band: `columns[t]` holds every run's value at
/// point t (runs that did not reach t are absent). Returns the center and the band's lower
/// and upper edges per point; where fewer than two runs reach a point the band is the
/// center itself.
pub fn curve_with_interval(
    columns: &[Vec<f64>],
    center: Center,
    reps: usize,
    rng: &mut PgrlRng,
) -> [Vec<f64>; 3] {
    let mut out: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(columns.len()));
    for column in columns {
        let (value, ci) = match center {
            Center::Mean => (mean(column), mean_interval(column, reps, rng)),
            Center::Iqm => (iqm(column), iqm_interval(column, reps, rng)),
        };
        let [lo, hi] = ci.unwrap_or([value, value]);
        out[0].push(value);
        out[1].push(lo);
        out[2].push(hi);
    }
    out
}

/// P(X > Y) of replicates given as counts over sorted x and sorted y.
fn improvement_of_counts(x: &[f64], cx: &[u32], y: &[f64], cy: &[u32]) -> f64 {
    // For each x_i: the weight of y below it and equal to it, by one merge.
    let (n, m): (u32, u32) = (cx.iter().sum(), cy.iter().sum());
    let (mut j, mut below) = (0usize, 0u64);
    let mut wins = 0.0f64;
    for (&xi, &ci) in x.iter().zip(cx) {
        while j < y.len() && y[j] < xi {
            below += u64::from(cy[j]);
            j += 1;
        }
        let mut equal = 0u64;
        let mut k = j;
        while k < y.len() && y[k] == xi {
            equal += u64::from(cy[k]);
            k += 1;
        }
        wins += f64::from(ci) * (below as f64 + 0.5 * equal as f64);
    }
    wins / (f64::from(n) * f64::from(m))
}

/// The probability of improvement P(X > Y) (ties count half), with its bootstrap interval
/// (X and Y resampled independently; none unless both have two or more scores).
pub fn probability_of_improvement(
    x: &[f64],
    y: &[f64],
    reps: usize,
    rng: &mut PgrlRng,
) -> Estimate {
    let (xs, ys) = (sorted(x), sorted(y));
    let value = improvement_of_counts(&xs, &vec![1; xs.len()], &ys, &vec![1; ys.len()]);
    let ci = (xs.len() >= 2 && ys.len() >= 2 && reps > 0).then(|| {
        let (mut cx, mut cy) = (vec![0u32; xs.len()], vec![0u32; ys.len()]);
        let replicates = (0..reps)
            .map(|_| {
                draw_counts(xs.len(), rng, &mut cx);
                draw_counts(ys.len(), rng, &mut cy);
                improvement_of_counts(&xs, &cx, &ys, &cy)
            })
            .collect();
        percentile_interval(replicates)
    });
    Estimate { value, ci }
}

/// The exact two-sided sign test of paired differences: zeros are dropped; p = the
/// probability under Binomial(n, ½) of a split at least as uneven as the one observed.
pub fn sign_test(differences: &[f64]) -> f64 {
    let plus = differences.iter().filter(|&&d| d > 0.0).count();
    let minus = differences.iter().filter(|&&d| d < 0.0).count();
    let n = plus + minus;
    if n == 0 {
        return 1.0;
    }
    let k = plus.min(minus);
    // Σ_{i ≤ k} C(n, i) / 2^n: exactly in f64 while the binomial coefficients are integers
    // below 2^53 (n ≤ 1000 keeps every term finite; exact for n ≤ 56), else in logs.
    let tail = if n <= 1000 {
        let mut c = 1.0f64;
        let mut sum = 0.0f64;
        for i in 0..=k {
            sum += c;
            c = c * (n - i) as f64 / (i + 1) as f64;
        }
        sum * 0.5f64.powi(n as i32)
    } else {
        let ln_half_n = n as f64 * 0.5f64.ln();
        (0..=k).map(|i| (ln_choose(n, i) + ln_half_n).exp()).sum()
    };
    (2.0 * tail).min(1.0)
}

fn ln_choose(n: usize, k: usize) -> f64 {
    ln_gamma(n as f64 + 1.0) - ln_gamma(k as f64 + 1.0) - ln_gamma((n - k) as f64 + 1.0)
}

/// Welch's unequal-variance t-test of mean(x) = mean(y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Welch {
    pub t: f64,
    /// The Welch–Satterthwaite degrees of freedom.
    pub df: f64,
    /// Two-sided p-value.
    pub p_value: f64,
}

/// Welch's t-test; `None` below two scores on either side. Both samples constant: p = 1
/// if the means are equal, else 0 (the difference is certain).
pub fn welch_t_test(x: &[f64], y: &[f64]) -> Option<Welch> {
    if x.len() < 2 || y.len() < 2 {
        return None;
    }
    let (nx, ny) = (x.len() as f64, y.len() as f64);
    let (vx, vy) = (sample_std(x).powi(2) / nx, sample_std(y).powi(2) / ny);
    let diff = mean(x) - mean(y);
    let se = (vx + vy).sqrt();
    if se == 0.0 {
        let p_value = if diff == 0.0 { 1.0 } else { 0.0 };
        return Some(Welch {
            t: if diff == 0.0 {
                0.0
            } else {
                diff.signum() * f64::INFINITY
            },
            df: nx + ny - 2.0,
            p_value,
        });
    }
    let df = (vx + vy).powi(2) / (vx * vx / (nx - 1.0) + vy * vy / (ny - 1.0));
    let t = diff / se;
    Some(Welch {
        t,
        df,
        p_value: 2.0 * student_t_sf(t.abs(), df),
    })
}

/// How many runs each of two configs needs for a two-sided Welch t-test at level
/// [`ALPHA`] to detect a difference `delta` in the mean with power [`POWER`], given the
/// two configs' standard deviations (equal numbers of runs; at least 2). The power of n
/// runs each uses the Welch degrees of freedom and the shifted central t in place of the
/// noncentral one — `P(T > t_crit − λ) + P(T < −t_crit − λ)`, λ = δ / √((σ_a² + σ_b²)/n)
/// — which is within one run of the exact (noncentral) figure for the sizes reported here.
/// `None` if more than `max` runs would be needed. The power grows with n: up to 64 runs
/// each n is tried in turn, beyond that the first n is found by doubling and bisection (a
/// tiny `delta` needing millions of runs took seconds run by run).
pub fn runs_needed(delta: f64, std_a: f64, std_b: f64, max: usize) -> Option<usize> {
    let var = std_a * std_a + std_b * std_b;
    if var == 0.0 {
        return Some(2);
    }
    let enough = |n: usize| {
        let nf = n as f64;
        let df = var * var * (nf - 1.0) / (std_a.powi(4) + std_b.powi(4));
        let lambda = delta.abs() / (var / nf).sqrt();
        let crit = student_t_quantile(1.0 - ALPHA / 2.0, df);
        let power = student_t_sf(crit - lambda, df) + student_t_sf(crit + lambda, df);
        power >= POWER
    };
    first_enough(max, enough)
}

/// The first n in 2..=`max` for which `enough` holds, `enough` growing with n (false, then
/// true). Up to 64 each n is tried in turn; beyond, the first n is found by doubling and
/// bisection, so at most 63 + 2·log2(`max`) calls.
fn first_enough(max: usize, mut enough: impl FnMut(usize) -> bool) -> Option<usize> {
    const LINEAR: usize = 64;
    if let Some(n) = (2..=max.min(LINEAR)).find(|&n| enough(n)) {
        return Some(n);
    }
    // Not enough at LINEAR: the first n above it that is, within max.
    let (mut lo, mut hi) = (LINEAR, LINEAR);
    loop {
        if hi >= max {
            if max <= LINEAR || !enough(max) {
                return None;
            }
            hi = max;
            break;
        }
        hi = hi.saturating_mul(2).min(max);
        if enough(hi) {
            break;
        }
        lo = hi;
    }
    // enough(hi), not enough(lo).
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if enough(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi)
}

/// P(T > t) for Student's t with `df` degrees of freedom.
pub fn student_t_sf(t: f64, df: f64) -> f64 {
    if t.is_infinite() {
        return if t > 0.0 { 0.0 } else { 1.0 };
    }
    let x = df / (df + t * t);
    let tail = 0.5 * regularized_incomplete_beta(0.5 * df, 0.5, x);
    if t >= 0.0 { tail } else { 1.0 - tail }
}

/// The `p`-quantile of Student's t (bisection on the survival function: monotone, exact to
/// the last bits that matter here).
pub fn student_t_quantile(p: f64, df: f64) -> f64 {
    let (mut lo, mut hi) = (-1e3, 1e3);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if 1.0 - student_t_sf(mid, df) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, n = 9; relative error ~1e-15).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const COEF: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x)Γ(1−x) = π / sin(πx).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = COEF[0];
    let t = x + G + 0.5;
    for (i, &c) in COEF.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The regularised incomplete beta function I_x(a, b), by its continued fraction (modified
/// Lentz), on the side where it converges fast.
pub fn regularized_incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        ln_front.exp() * beta_fraction(a, b, x) / a
    } else {
        1.0 - ln_front.exp() * beta_fraction(b, a, 1.0 - x) / b
    }
}

/// Below this, a Lentz denominator counts as zero and is replaced by it.
const TINY: f64 = 1e-300;

/// One step of the modified Lentz method with partial numerator `aa`: updates C and D and
/// returns the factor C·D the fraction's value is multiplied by.
fn lentz_step(aa: f64, c: &mut f64, d: &mut f64) -> f64 {
    *d = 1.0 + aa * *d;
    if d.abs() < TINY {
        *d = TINY;
    }
    *c = 1.0 + aa / *c;
    if c.abs() < TINY {
        *c = TINY;
    }
    *d = 1.0 / *d;
    *c * *d
}

fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    const EPS: f64 = 1e-16;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=10_000 {
        let m = m as f64;
        let m2 = 2.0 * m;
        // The even and the odd term of the fraction, each one Lentz step.
        h *= lentz_step(m * (b - m) * x / ((qam + m2) * (a + m2)), &mut c, &mut d);
        let del = lentz_step(
            -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2)),
            &mut c,
            &mut d,
        );
        h *= del;
        if (del - 1.0).abs() < EPS {
            break;
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    #[test]
    fn iqm_of_four_and_of_seven() {
        // n = 4: one cut from each end -> mean of the middle two.
        assert_eq!(iqm(&[10.0, 1.0, 3.0, 2.0]), 2.5);
        // n = 7: ⌊7/4⌋ = 1 cut from each end -> mean of 2, 3, 4, 5, 6.
        assert_eq!(iqm(&[7.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), 4.0);
        // n = 3: nothing cut.
        assert_eq!(iqm(&[1.0, 2.0, 6.0]), 3.0);
        // n = 8: two cut from each end -> mean of 4, 5, 6, 7.
        assert_eq!(iqm(&[8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 100.0]), 5.5);
    }

    #[test]
    fn median_mean_and_gap() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(mean(&[1.0, 2.0, 6.0]), 3.0);
        // Scores above the optimum count as the optimum.
        // Scores above the optimum count as it: 500 − mean(500, 400, 500, 300) = 75.
        assert_eq!(optimality_gap(&[500.0, 400.0, 600.0, 300.0], 500.0), 75.0);
        assert!(close(
            sample_std(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]),
            2.138_089_935_299_395,
            1e-15
        ));
    }

    #[test]
    fn quantiles_interpolate_as_numpy() {
        // np.percentile([1, 2, 3, 4], [2.5, 97.5]) = [1.075, 3.925]
        let v = [1.0, 2.0, 3.0, 4.0];
        assert!(close(quantile_sorted(&v, 0.025), 1.075, 1e-15));
        assert!(close(quantile_sorted(&v, 0.975), 3.925, 1e-15));
        assert_eq!(
            percentile_interval(vec![4.0, 3.0, 2.0, 1.0]),
            [quantile_sorted(&v, 0.025), quantile_sorted(&v, 0.975)]
        );
    }

    #[test]
    fn probability_of_improvement_counts_ties_half() {
        let mut rng = stream(0, 0);
        // x > y in 3 of 4 pairs... x = {2, 3}, y = {1, 3}: pairs (2,1) win, (2,3) loss,
        // (3,1) win, (3,3) tie -> (2 + 0.5) / 4.
        let p = probability_of_improvement(&[2.0, 3.0], &[1.0, 3.0], 100, &mut rng);
        assert_eq!(p.value, 0.625);
        let ci = p.ci.expect("two runs each give an interval");
        assert!(ci[0] <= p.value && p.value <= ci[1]);
        // Identical samples: exactly one half.
        assert_eq!(
            probability_of_improvement(&[1.0, 2.0, 3.0], &[3.0, 1.0, 2.0], 10, &mut rng).value,
            0.5
        );
        // One run on a side: no interval.
        assert_eq!(
            probability_of_improvement(&[1.0], &[0.0, 2.0], 10, &mut rng).ci,
            None
        );
    }

    #[test]
    fn sign_test_is_exact() {
        // 8 positive, 2 negative, 1 zero: n = 10, k = 2:
        // 2 · (C(10,0) + C(10,1) + C(10,2)) / 2^10 = 2 · 56 / 1024 = 0.109375.
        let d = [1.0, 2.0, 3.0, 1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -2.0, 0.0];
        assert!(close(sign_test(&d), 0.109_375, 1e-12));
        // All positive, n = 5: 2 / 32.
        assert!(close(sign_test(&[1.0; 5]), 0.0625, 1e-12));
        // Balanced: p = 1 (capped).
        assert_eq!(sign_test(&[1.0, -1.0]), 1.0);
        assert_eq!(sign_test(&[0.0, 0.0]), 1.0);
    }

    #[test]
    fn welch_matches_hand_computation() {
        // x: mean 2, s² = 1, n = 3; y: mean 5, s² = 10/3, n = 4.
        // se² = 1/3 + 5/6 = 7/6, t = −3 / √(7/6) = −2.777460...
        // df = (7/6)² / ((1/3)²/2 + (5/6)²/3) = (49/36) / (31/108) = 147/31 = 4.741935...
        let w = welch_t_test(&[1.0, 2.0, 3.0], &[3.0, 4.0, 6.0, 7.0]).unwrap();
        assert!(close(w.t, -3.0 / (7.0f64 / 6.0).sqrt(), 1e-14), "{}", w.t);
        assert!(close(w.df, 147.0 / 31.0, 1e-14), "{}", w.df);
        // scipy.stats.ttest_ind([1,2,3], [3,4,6,7], equal_var=False).pvalue
        assert!(
            close(w.p_value, 0.041_347_366_354_518_24, 1e-9),
            "{}",
            w.p_value
        );
        assert_eq!(welch_t_test(&[1.0], &[1.0, 2.0]), None);
        assert_eq!(welch_t_test(&[1.0, 1.0], &[1.0, 1.0]).unwrap().p_value, 1.0);
        assert_eq!(welch_t_test(&[1.0, 1.0], &[2.0, 2.0]).unwrap().p_value, 0.0);
    }

    #[test]
    fn student_t_against_known_values() {
        // scipy.stats.t.sf(2.0, 10) and t.ppf(0.975, 10), t.ppf(0.975, 1)
        assert!(close(
            student_t_sf(2.0, 10.0),
            0.036_694_017_385_370_16,
            1e-10
        ));
        assert!(close(
            student_t_quantile(0.975, 10.0),
            2.228_138_851_986_273_5,
            1e-10
        ));
        assert!(close(
            student_t_quantile(0.975, 1.0),
            12.706_204_736_174_698,
            1e-9
        ));
        assert!(close(
            student_t_sf(-1.0, 3.0),
            1.0 - 0.195_501_109_477_885_3,
            1e-10
        ));
        assert!(close(
            ln_gamma(0.5),
            std::f64::consts::PI.sqrt().ln(),
            1e-14
        ));
        assert!(close(ln_gamma(10.0), (362_880.0f64).ln(), 1e-14));
    }

    #[test]
    fn runs_needed_grows_with_noise() {
        // σ = 1 each, δ = 1: the textbook answer is 17 per group (noncentral t: 16.7).
        let n = runs_needed(1.0, 1.0, 1.0, 10_000).unwrap();
        assert!((16..=18).contains(&n), "{n}");
        assert!(runs_needed(1.0, 2.0, 2.0, 10_000).unwrap() > n);
        assert_eq!(runs_needed(1.0, 0.0, 0.0, 10), Some(2));
        assert_eq!(runs_needed(1e-6, 1.0, 1.0, 100), None);
    }

    /// The search finds the first n a run-by-run scan would, in few calls (a tiny power
    /// difference, needing millions of runs, once took 11 s of `pgrl compare` run by run).
    #[test]
    fn the_runs_needed_search_is_the_scan_in_few_calls() {
        for max in [1, 2, 10, 64, 65, 100, 1000, 10_000_000] {
            for first in [
                2,
                3,
                63,
                64,
                65,
                66,
                127,
                128,
                129,
                999,
                1000,
                5_000_000,
                usize::MAX,
            ] {
                let mut calls = 0;
                let found = first_enough(max, |n| {
                    calls += 1;
                    n >= first
                });
                let scan = (2..=max).find(|&n| n >= first);
                assert_eq!(found, scan, "max {max}, first {first}");
                let bound = 63 + 2 * (usize::BITS - max.leading_zeros()) as usize;
                assert!(calls <= bound, "max {max}, first {first}: {calls} calls");
            }
        }
    }

    #[test]
    fn bootstrap_intervals_bracket_and_repeat() {
        let scores = [1.0, 5.0, 2.0, 8.0, 3.0, 9.0, 4.0];
        let a = summarize(&scores, Some(8.0), 2000, &mut stream(7, 0));
        let b = summarize(&scores, Some(8.0), 2000, &mut stream(7, 0));
        assert_eq!(a, b, "the same seed gives the same intervals");
        for e in [a.mean, a.median, a.iqm, a.optimality_gap.unwrap()] {
            let [lo, hi] = e.ci.unwrap();
            assert!(lo <= e.value && e.value <= hi, "{e:?}");
            assert!(lo < hi);
        }
        // A replicate's statistics from counts equal those of the materialised replicate.
        let mut rng = stream(3, 0);
        let v = sorted(&scores);
        let mut counts = vec![0u32; v.len()];
        for _ in 0..200 {
            draw_counts(v.len(), &mut rng, &mut counts);
            let sample: Vec<f64> = v
                .iter()
                .zip(&counts)
                .flat_map(|(&x, &c)| std::iter::repeat_n(x, c as usize))
                .collect();
            let n = v.len();
            let clipped: Vec<f64> = v.iter().map(|&x| x.min(5.0)).collect();
            let r = replicate(&v, &clipped, &counts, n / 4);
            assert!(close(r.sum / n as f64, mean(&sample), 1e-14));
            assert!(close(
                r.middle_sum / (n - 2 * (n / 4)) as f64,
                iqm(&sample),
                1e-14
            ));
            assert_eq!(r.median, median(&sample));
            assert!(close(
                5.0 - r.clipped_sum / n as f64,
                optimality_gap(&sample, 5.0),
                1e-14
            ));
            assert!(close(
                sum_of_ranks(&v, &counts, 0, n) / n as f64,
                mean(&sample),
                1e-14
            ));
        }
        // An even count: the median is the mean of the two middle order statistics.
        let v = [1.0, 2.0, 3.0, 4.0];
        let r = replicate(&v, &[], &[0, 2, 0, 2], 1);
        assert_eq!((r.median, r.middle_sum / 2.0), (3.0, 3.0));
        // One score: estimates, no interval.
        let one = summarize(&[3.0], None, 100, &mut rng);
        assert_eq!((one.mean.value, one.mean.ci), (3.0, None));
    }
}
