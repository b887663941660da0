//! Running a study: claiming trials through the journal and their locks, training each batch
//! in stages to its pruning marks, and the median rule.

use super::journal::{Event, Journal, TrialState};
use super::space;
use super::space::{Observation, Params};
use super::spec::{Metric, Objective, Tune, trial_dir};
use crate::config::{Budget, Config};
use crate::experiment::{DirLock, add_wall_time, ensure_experiment};
use crate::shard::Shard;
use crate::train::{self, TrainOptions};
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// One trial as the journal tells it.
#[derive(Debug, Clone, Default)]
pub(super) struct Record {
    pub(super) params: Option<Params>,
    /// Intermediate values by mark (the first report of each: a resumed stage repeats it).
    pub(super) reported: BTreeMap<usize, f64>,
    pub(super) finished: Option<(TrialState, Option<f64>, Option<String>)>,
}

pub(super) fn records(events: &[Event]) -> BTreeMap<usize, Record> {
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
pub(super) struct Held {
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

pub(super) enum Claim {
    Done,
    Wait(Vec<usize>),
    Trials(Vec<Held>),
}

/// Under the journal's lock: proposes the current batch if needed and takes up to
/// `max_trials` of its unfinished trials of this shard that no other process holds.
pub(super) fn claim(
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
pub(super) fn train_held(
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
pub(super) fn per_run_at(
    held: &Held,
    result: &train::ExperimentOutcome,
    target: usize,
) -> Result<Vec<f64>> {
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
pub(super) fn per_run_finals(
    held: &Held,
    summary: Option<crate::metrics::Summary>,
) -> Result<Vec<f64>> {
    let summary = match summary {
        Some(s) => s,
        None => train::summary_from_files(&held.dir, &held.config)?
            .with_context(|| format!("{}: no run has episodes", held.dir.display()))?,
    };
    Ok(summary.runs.iter().filter_map(|r| r.final_mean).collect())
}

pub(super) fn greedy_returns(held: &Held, objective: &Objective, jobs: usize) -> Result<Vec<f64>> {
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
pub(super) fn optimal_cells(held: &Held, jobs: usize) -> Result<Vec<f64>> {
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
pub(super) fn owner() -> String {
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
