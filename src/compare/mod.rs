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

mod figure;
mod markdown;
mod scoring;

pub use figure::{Axis, CURVE_REPS, figure, step_columns};
pub use scoring::{
    CompareOptions, Comparison, ExperimentStats, FailedRun, Input, Interval, PairStats,
    ScoreMetric, compare, inputs, verdict,
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::RunCurve;
    use crate::stats::Estimate;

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
