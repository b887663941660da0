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
mod report;
pub mod space;
mod spec;
mod trials;

pub use report::{TrialResult, TuneReport, report};
pub use spec::{
    Aggregate, BEST_CONFIG_FILE, Metric, Objective, PrunerSpec, RESULTS_FILE, SPEC_FILE,
    TABLE_FILE, Tune, TuneFile, is_tune_dir, load, prepare, trial_dir,
};
pub use trials::{Notice, TuneOutcome, run};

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
