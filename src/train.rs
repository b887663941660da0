//! The trainer: runs the seeded runs of an experiment on worker threads — each run alone
//! with its own env, agent and RNGs, or several runs as one batched program (`batched`),
//! where each run still has its own env, RNGs, optimiser state and files, so that its
//! metrics depend only on its config and its seed — checkpointing as it goes; then writes
//! `summary.json`.

use crate::algo::{Agent, AgentSettings, EpisodeResult};
use crate::checkpoint::{self, CHECKPOINT_FILE, RunState};
use crate::config::{Algorithm, Config};
use crate::env::{self, Env};
use crate::metrics::{FINAL_WINDOW, RunMetrics, Summary};
use crate::progress::{ProgressBoard, RunProgress};
use crate::rng::RunRngs;
use crate::util::{tail_mean, write_json_atomic};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

pub const CONFIG_FILE: &str = "config.json";
pub const SUMMARY_FILE: &str = "summary.json";
pub const METRICS_FILE: &str = "metrics.json";

/// Set by the first Ctrl-C / SIGTERM: runs stop after their current episode.
pub static STOP: AtomicBool = AtomicBool::new(false);

/// How an experiment is executed.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Runs trained at the same time (threads).
    pub jobs: usize,
    /// No progress output.
    pub quiet: bool,
    /// Train each run up to this many episodes (default: the config's `episodes`).
    pub target_episodes: Option<usize>,
    /// Train only this run (the others are left as they are).
    pub only_run: Option<usize>,
    /// Run parallel jobs as child processes of this `pgrl` binary (`worker.rs`: Burn's
    /// autodiff serialises threads of one process); `None`: as threads of this process.
    pub worker_exe: Option<PathBuf>,
}

impl TrainOptions {
    /// The options of a `pgrl` subcommand: jobs as worker processes of the running binary.
    /// On Linux that is `/proc/self/exe`, which stays the running executable even when its
    /// file is rebuilt or deleted during a long sweep (workers never mix two builds).
    pub fn for_cli(jobs: Option<usize>, quiet: bool) -> Self {
        let proc_self = Path::new("/proc/self/exe");
        let worker_exe = if proc_self.exists() {
            Some(proc_self.to_path_buf())
        } else {
            std::env::current_exe().ok()
        };
        Self {
            jobs: jobs.unwrap_or_else(default_jobs),
            quiet,
            worker_exe,
            ..Self::default()
        }
    }
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            jobs: default_jobs(),
            quiet: true,
            target_episodes: None,
            only_run: None,
            worker_exe: None,
        }
    }
}

/// The number of cores.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// What became of one run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum RunOutcome {
    /// Reached the target.
    Finished(RunMetrics),
    /// Stopped by a signal after a complete episode (checkpoint written).
    Stopped(RunMetrics),
    /// Was already at the target: nothing changed.
    AlreadyDone(RunMetrics),
    /// Failed (e.g. diverged); its last good checkpoint is kept.
    Failed { run: usize, message: String },
}

/// The result of [`run_experiment`].
#[derive(Debug, Clone)]
pub struct ExperimentOutcome {
    pub runs: Vec<RunOutcome>,
    pub summary: Option<Summary>,
}

impl ExperimentOutcome {
    pub fn stopped(&self) -> bool {
        self.runs
            .iter()
            .any(|r| matches!(r, RunOutcome::Stopped(_)))
    }
    pub fn failures(&self) -> Vec<(usize, &str)> {
        self.runs
            .iter()
            .filter_map(|r| match r {
                RunOutcome::Failed { run, message } => Some((*run, message.as_str())),
                _ => None,
            })
            .collect()
    }
    pub fn all_already_done(&self) -> bool {
        self.runs
            .iter()
            .all(|r| matches!(r, RunOutcome::AlreadyDone(_)))
    }
}

pub fn run_dir(dir: &Path, run: usize) -> PathBuf {
    dir.join(format!("run-{run}"))
}

/// Prepares a new experiment directory: refuses to overwrite an existing experiment unless
/// `force` (then its old runs and summary are removed), and writes the resolved config.
pub fn create_experiment(dir: &Path, config: &Config, force: bool) -> Result<()> {
    if dir.join(CONFIG_FILE).exists() {
        if !force {
            bail!(
                "{} already holds an experiment (use --force to overwrite it, or `pgrl resume {}` to continue it)",
                dir.display(),
                dir.display()
            );
        }
        for entry in
            std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?
        {
            let path = entry?.path();
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default();
            if name.starts_with("run-") && path.is_dir() {
                std::fs::remove_dir_all(&path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
            } else if [
                SUMMARY_FILE,
                CONFIG_FILE,
                "eval.json",
                crate::sweep::WALL_FILE,
            ]
            .contains(&name.as_str())
            {
                std::fs::remove_file(&path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
            }
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    write_json_atomic(&dir.join(CONFIG_FILE), config)
}

/// Reads the config of an experiment directory.
pub fn load_experiment_config(dir: &Path) -> Result<Config> {
    let path = dir.join(CONFIG_FILE);
    if !path.exists() {
        bail!(
            "{} is not a pgrl experiment (no {CONFIG_FILE})",
            dir.display()
        );
    }
    Config::load(&path)
}

/// Trains every run of the experiment in `dir` (created with [`create_experiment`]) up to
/// the target, resuming each from its checkpoint if it has one: as one batched program per
/// job where the config allows it (see [`run_experiments_batched`]), else each run alone.
pub fn run_experiment(
    dir: &Path,
    config: &Config,
    options: &TrainOptions,
) -> Result<ExperimentOutcome> {
    let mut outcomes = run_experiments_batched(&[(config.clone(), dir.to_path_buf())], options)?;
    Ok(outcomes.remove(0))
}

/// Trains several experiments (each created with [`create_experiment`]), e.g. the points of
/// a sweep: the runs of experiments that differ only in what each run may set for itself
/// (learning rates, seeds, γ, Adam's β/ε, textbook switches, run and episode counts) share
/// batches — one batched Burn program per job, see `batched` — and every other run trains
/// alone. Whether a config's runs are batched follows its `batched` field (unset: batched
/// when that is faster, i.e. more runs than jobs, and bit-identical to training them alone).
/// Returns each experiment's outcome, in order; every run's results are those it gets when
/// its own experiment is trained by itself.
pub fn run_experiments_batched(
    experiments: &[(Config, PathBuf)],
    options: &TrainOptions,
) -> Result<Vec<ExperimentOutcome>> {
    let mut members = Vec::new();
    for (exp, (config, dir)) in experiments.iter().enumerate() {
        preflight(dir, config)?;
        if let Some(why) = (config.batched == Some(true))
            .then(|| crate::batched::unsupported(config))
            .flatten()
        {
            bail!("{}: batched training does not support {why}", config.name);
        }
        let runs = match options.only_run {
            Some(k) => vec![k],
            None => (0..config.runs).collect(),
        };
        members.extend(runs.into_iter().map(|run| Member { exp, run }));
    }
    let jobs = options.jobs.max(1);
    let tasks = plan_tasks(experiments, &members, jobs, options.only_run.is_some());
    let board = ProgressBoard::new(options.quiet);
    let labelled = experiments.len() > 1;
    // One process trains one task at a time without contention; several at once only
    // scale in separate processes (`worker.rs`).
    let processes = options
        .worker_exe
        .as_ref()
        .filter(|_| jobs > 1 && tasks.len() > 1);
    let trainer = Trainer {
        experiments,
        options,
        board: &board,
        labelled,
    };
    let trained = crate::util::parallel_map(&tasks, jobs, |task| {
        let trained = match processes {
            Some(exe) => crate::worker::train_in_process(
                exe,
                &WorkerJob {
                    experiments: experiments.to_vec(),
                    target_episodes: options.target_episodes,
                    labelled,
                    task: task.clone(),
                },
                &board,
            ),
            None => trainer.train(task),
        };
        for (m, outcome) in &trained {
            if let RunOutcome::Failed { message, .. } = outcome
                && !options.quiet
            {
                board.println(&format!("{} failed: {message}", trainer.label(*m)));
            }
        }
        trained
    });
    let mut outcomes: Vec<Vec<Option<RunOutcome>>> = experiments
        .iter()
        .map(|(c, _)| vec![None; c.runs])
        .collect();
    for (m, outcome) in trained.into_iter().flatten() {
        outcomes[m.exp][m.run] = Some(outcome);
    }
    experiments
        .iter()
        .zip(outcomes)
        .map(|((config, dir), runs)| summarize(dir, config, runs))
        .collect()
}

/// Run `run` of experiment `exp`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Member {
    pub exp: usize,
    pub run: usize,
}

/// What one worker trains at a time.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Task {
    Alone(Member),
    Batch(Vec<Member>),
}

impl Task {
    pub fn members(&self) -> Vec<Member> {
        match self {
            Task::Alone(m) => vec![*m],
            Task::Batch(members) => members.clone(),
        }
    }
}

/// One task for a worker process: what it trains and how.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WorkerJob {
    pub experiments: Vec<(Config, PathBuf)>,
    pub target_episodes: Option<usize>,
    /// Progress labels name the experiment.
    pub labelled: bool,
    pub task: Task,
}

impl WorkerJob {
    /// Trains the job's task in this process, reporting progress on `board`.
    pub fn train(&self, board: &ProgressBoard) -> Vec<(Member, RunOutcome)> {
        let options = TrainOptions {
            jobs: 1,
            quiet: false,
            target_episodes: self.target_episodes,
            only_run: None,
            worker_exe: None,
        };
        Trainer {
            experiments: &self.experiments,
            options: &options,
            board,
            labelled: self.labelled,
        }
        .train(&self.task)
    }
}

/// Groups the runs into tasks: the batchable runs of each shape into `jobs` batches (as
/// even as possible), every other run alone. Batches come first (the longer tasks).
fn plan_tasks(
    experiments: &[(Config, PathBuf)],
    members: &[Member],
    jobs: usize,
    one_run: bool,
) -> Vec<Task> {
    let config = |m: &Member| &experiments[m.exp].0;
    let mut groups: Vec<(BatchKey, Vec<Member>)> = Vec::new();
    let mut alone = Vec::new();
    for m in members {
        let c = config(m);
        let wanted = c.batched != Some(false) && crate::batched::unsupported(c).is_none();
        if !wanted || one_run {
            alone.push(Task::Alone(*m));
            continue;
        }
        let key = BatchKey::of(c);
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, group)) => group.push(*m),
            None => groups.push((key, vec![*m])),
        }
    }
    let mut tasks = Vec::new();
    for (_, group) in groups {
        // Unset `batched` batches only where that is faster (more runs than jobs, an
        // algorithm that gains) and exactly the same computation.
        let auto = group.iter().all(|m| config(m).batched.is_none());
        let gains = group
            .iter()
            .all(|m| crate::batched::auto_batches(config(m)));
        if auto && (group.len() <= jobs || !gains) {
            tasks.extend(group.into_iter().map(Task::Alone));
            continue;
        }
        // Round-robin, not in chunks: the runs of one grid point tend to last alike (a
        // learning rate that learns makes long episodes), and a batch costs the sum over
        // its steps of its current size, so each batch should get its share of long runs.
        let batches = jobs.min(group.len());
        let mut split = vec![Vec::new(); batches];
        for (i, m) in group.into_iter().enumerate() {
            split[i % batches].push(m);
        }
        tasks.extend(split.into_iter().map(Task::Batch));
    }
    tasks.extend(alone);
    tasks
}

/// What runs must share to be trained in one batch: everything but the per-run settings.
#[derive(Debug, Clone, PartialEq)]
struct BatchKey(serde_json::Value);

impl BatchKey {
    fn of(config: &Config) -> Self {
        let mut v = config.to_value();
        let obj = v.as_object_mut().expect("a config is an object");
        for per_run in [
            "name",
            "description",
            "gamma",
            "episodes",
            "runs",
            "seed",
            "textbook",
            "checkpoint_every",
            "batched",
        ] {
            obj.remove(per_run);
        }
        for opt in ["actor_optimizer", "critic_optimizer"] {
            if let Some(o) = obj.get_mut(opt).and_then(|o| o.as_object_mut()) {
                for field in [
                    "lr",
                    "beta1",
                    "beta2",
                    "epsilon",
                    "lr_decay_episodes",
                    "lr_end",
                ] {
                    o.remove(field);
                }
            }
        }
        Self(v)
    }
}

/// Trains tasks; shared by the worker threads.
struct Trainer<'a> {
    experiments: &'a [(Config, PathBuf)],
    options: &'a TrainOptions,
    board: &'a ProgressBoard,
    /// Progress labels name the experiment (several experiments at once).
    labelled: bool,
}

impl Trainer<'_> {
    fn label(&self, m: Member) -> String {
        if self.labelled {
            format!("{} run {}", self.experiments[m.exp].0.name, m.run)
        } else {
            format!("run {}", m.run)
        }
    }

    fn config(&self, m: Member) -> &Config {
        &self.experiments[m.exp].0
    }

    fn target(&self, m: Member) -> usize {
        self.options
            .target_episodes
            .unwrap_or(self.config(m).episodes)
    }

    fn failed(m: Member, e: anyhow::Error) -> RunOutcome {
        RunOutcome::Failed {
            run: m.run,
            message: format!("{e:#}"),
        }
    }

    fn train(&self, task: &Task) -> Vec<(Member, RunOutcome)> {
        match task {
            Task::Alone(m) => {
                vec![(
                    *m,
                    self.train_alone(*m).unwrap_or_else(|e| Self::failed(*m, e)),
                )]
            }
            Task::Batch(members) => self.train_batch(members),
        }
    }

    /// Opens a run: a fresh agent for its config, restored from its checkpoint if any.
    fn open(&self, m: Member) -> Result<(Agent, Box<dyn Env>, Opened)> {
        let config = self.config(m);
        let env = make_env(config)?;
        let seed = config.seed.wrapping_add(m.run as u64);
        let mut agent = Agent::new(config, env.observation_dim(), env.num_actions(), seed);
        let dir = &self.experiments[m.exp].1;
        let opened = RunTracker::open(
            dir,
            config,
            m.run,
            self.target(m),
            self.board,
            self.label(m),
            &mut agent,
        )?;
        Ok((agent, env, opened))
    }

    /// Trains one run alone up to its target, from its checkpoint if there is one.
    fn train_alone(&self, m: Member) -> Result<RunOutcome> {
        let config = self.config(m);
        let (mut agent, mut env, opened) = self.open(m)?;
        let mut tracker = match opened {
            Opened::Done(outcome) => return Ok(outcome),
            Opened::Train(t) => t,
        };
        while tracker.wants_episode() {
            agent.settings = AgentSettings::for_episode(config, tracker.state.episodes_done);
            let episode = agent
                .train_episode(env.as_mut(), &mut tracker.state.rngs)
                .map_err(|e| tracker.diverged(e))?;
            if tracker.record(episode) {
                tracker.save(&agent)?;
            }
        }
        tracker.finish(&agent)
    }

    /// Trains runs of one shape as one batched program, each up to its own target.
    fn train_batch(&self, members: &[Member]) -> Vec<(Member, RunOutcome)> {
        let mut outcomes = Vec::new();
        let (mut agents, mut slots) = (Vec::new(), Vec::new());
        for &m in members {
            match self.open(m) {
                Ok((agent, env, Opened::Train(tracker))) => {
                    agents.push(agent);
                    slots.push(Slot {
                        member: m,
                        config: self.config(m).clone(),
                        tracker,
                        env,
                        failed: None,
                        outcome: None,
                    });
                }
                Ok((_, _, Opened::Done(outcome))) => outcomes.push((m, outcome)),
                Err(e) => outcomes.push((m, Self::failed(m, e))),
            }
        }
        if slots.is_empty() {
            return outcomes;
        }
        let algorithm = self.config(slots[0].member).algorithm;
        let batch = crate::batched::Batch::from_agents(&agents.iter().collect::<Vec<_>>());
        drop(agents);
        let trained = batch.and_then(|mut batch| match algorithm {
            Algorithm::ActorCritic => crate::batched::actor_critic::train(&mut batch, &mut slots),
            Algorithm::Reinforce => crate::batched::reinforce::train(&mut batch, &mut slots),
        });
        let error = trained.err().map(|e| format!("{e:#}"));
        for slot in slots {
            let m = slot.member;
            let outcome = match (slot.outcome, &error) {
                (Some(outcome), _) => outcome,
                (None, Some(message)) => RunOutcome::Failed {
                    run: m.run,
                    message: message.clone(),
                },
                (None, None) => unreachable!("every run leaves the batch before it ends"),
            };
            outcomes.push((m, outcome));
        }
        outcomes
    }
}

/// A run of a batch, as the batched algorithms see it.
struct Slot {
    member: Member,
    /// The run's config (for its learning-rate schedules).
    config: Config,
    tracker: Box<RunTracker>,
    env: Box<dyn Env>,
    /// Why the run wants no more episodes before its target.
    failed: Option<String>,
    /// Set when the run has left the batch.
    outcome: Option<RunOutcome>,
}

impl crate::batched::BatchRun for Slot {
    fn env_rngs(&mut self) -> (&mut dyn Env, &mut RunRngs) {
        (self.env.as_mut(), &mut self.tracker.state.rngs)
    }

    fn wants_episode(&self) -> bool {
        self.failed.is_none() && self.outcome.is_none() && self.tracker.wants_episode()
    }

    fn next_episode_settings(&self) -> Option<AgentSettings> {
        Some(AgentSettings::for_episode(
            &self.config,
            self.tracker.state.episodes_done,
        ))
    }

    fn episode_done(
        &mut self,
        episode: EpisodeResult,
        batch: &crate::batched::Batch,
        index: usize,
    ) {
        if self.tracker.record(episode)
            && let Err(e) = self.tracker.save(&batch.agent(index))
        {
            self.failed = Some(format!("{e:#}"));
        }
    }

    fn diverged(&mut self, error: anyhow::Error) {
        self.failed = Some(format!("{:#}", self.tracker.diverged(error)));
    }

    fn leave(&mut self, batch: &crate::batched::Batch, index: usize) {
        let run = self.member.run;
        self.outcome = Some(match self.failed.take() {
            Some(message) => RunOutcome::Failed { run, message },
            None => self
                .tracker
                .finish(&batch.agent(index))
                .unwrap_or_else(|e| RunOutcome::Failed {
                    run,
                    message: format!("{e:#}"),
                }),
        });
    }
}

/// The summary of an experiment's runs (`None`: a run left alone by a one-run resume,
/// whose saved metrics still belong in the summary); writes `summary.json` if any run
/// trained.
fn summarize(
    dir: &Path,
    config: &Config,
    outcomes: Vec<Option<RunOutcome>>,
) -> Result<ExperimentOutcome> {
    let mut runs: Vec<RunOutcome> = Vec::with_capacity(config.runs);
    for (run, outcome) in outcomes.into_iter().enumerate() {
        match outcome {
            Some(o) => runs.push(o),
            None => {
                let ckpt = run_dir(dir, run).join(CHECKPOINT_FILE);
                if ckpt.exists() {
                    let state = checkpoint::load_state(&ckpt)?;
                    runs.push(RunOutcome::AlreadyDone(RunMetrics::from_state(
                        &state, None,
                    )));
                }
            }
        }
    }
    let metrics: Vec<RunMetrics> = runs
        .iter()
        .filter_map(|r| match r {
            RunOutcome::Finished(m) | RunOutcome::Stopped(m) | RunOutcome::AlreadyDone(m) => {
                Some(m.clone())
            }
            RunOutcome::Failed { .. } => None,
        })
        .collect();
    let summary = if metrics.is_empty() {
        None
    } else {
        let summary = Summary::from_runs(
            &config.name,
            config.env.name.as_str(),
            config.algorithm.as_str(),
            &metrics,
        );
        if !runs.iter().all(|r| matches!(r, RunOutcome::AlreadyDone(_))) {
            write_json_atomic(&dir.join(SUMMARY_FILE), &summary)?;
        }
        Some(summary)
    };
    Ok(ExperimentOutcome { runs, summary })
}

/// Loads every existing checkpoint of the experiment once before any training starts, so
/// that a corrupt checkpoint or one that does not fit the config is one clear error and
/// nothing is touched.
fn preflight(dir: &Path, config: &Config) -> Result<()> {
    let env = make_env(config)?;
    for run in 0..config.runs {
        let ckpt = run_dir(dir, run).join(CHECKPOINT_FILE);
        if ckpt.exists() {
            let mut agent = Agent::new(config, env.observation_dim(), env.num_actions(), 0);
            checkpoint::load_into(&ckpt, &mut agent)?;
        }
    }
    Ok(())
}

/// Builds the env of a config.
pub fn make_env(config: &Config) -> Result<Box<dyn Env>> {
    Ok(env::make(config.env.name.as_str(), config.env.options())?)
}

/// One run being trained: its state, checkpoint and metrics files and progress bar —
/// the bookkeeping the one-run and the batched trainers share.
pub struct RunTracker {
    pub state: RunState,
    target: usize,
    checkpoint_every: usize,
    rdir: PathBuf,
    ckpt: PathBuf,
    progress: RunProgress,
    started: Instant,
    wall_before: f64,
    steps_before: u64,
    /// Episodes in the last checkpoint written.
    saved_at: usize,
}

/// A run opened for training.
pub enum Opened {
    Train(Box<RunTracker>),
    /// Already at its target: nothing to do.
    Done(RunOutcome),
}

impl RunTracker {
    /// Opens run `run` of the experiment in `dir`: restores `agent` (fresh for the run's
    /// seed) from the run's checkpoint, or writes the episode-0 checkpoint of the fresh
    /// agent, so that a run always has a checkpoint to fall back to.
    pub fn open(
        dir: &Path,
        config: &Config,
        run: usize,
        target: usize,
        board: &ProgressBoard,
        label: String,
        agent: &mut Agent,
    ) -> Result<Opened> {
        let seed = config.seed.wrapping_add(run as u64);
        let rdir = run_dir(dir, run);
        std::fs::create_dir_all(&rdir)
            .with_context(|| format!("cannot create {}", rdir.display()))?;
        let ckpt = rdir.join(CHECKPOINT_FILE);
        let resumed = ckpt.exists();
        let state = if resumed {
            let state = checkpoint::load_into(&ckpt, agent)?;
            if state.seed != seed || state.run != run {
                bail!(
                    "checkpoint {} belongs to run {} (seed {}), not run {run} (seed {seed})",
                    ckpt.display(),
                    state.run,
                    state.seed
                );
            }
            state
        } else {
            RunState {
                run,
                seed,
                episodes_done: 0,
                env_steps: 0,
                wall_seconds: 0.0,
                rngs: RunRngs::new(seed),
                returns: Vec::new(),
                lengths: Vec::new(),
                policy_hidden: config.policy.hidden.clone(),
                value_hidden: config.value.hidden.clone(),
            }
        };
        if state.episodes_done >= target {
            return Ok(Opened::Done(RunOutcome::AlreadyDone(
                RunMetrics::from_state(&state, None),
            )));
        }
        let mut tracker = RunTracker {
            progress: board.run(label, state.episodes_done, target),
            started: Instant::now(),
            wall_before: state.wall_seconds,
            steps_before: state.env_steps,
            saved_at: state.episodes_done,
            state,
            target,
            checkpoint_every: config.checkpoint_every,
            rdir,
            ckpt,
        };
        if !resumed {
            tracker.save(agent)?;
        }
        Ok(Opened::Train(Box::new(tracker)))
    }

    /// Whether the run should play another episode: below its target, and no stop signal.
    pub fn wants_episode(&self) -> bool {
        self.state.episodes_done < self.target && !STOP.load(Ordering::SeqCst)
    }

    /// Records a finished episode; true if a checkpoint is due now.
    pub fn record(&mut self, episode: EpisodeResult) -> bool {
        let state = &mut self.state;
        state.returns.push(episode.ret);
        state.lengths.push(episode.length);
        state.episodes_done += 1;
        state.env_steps += episode.length as u64;
        let rate = (state.env_steps - self.steps_before) as f64
            / self.started.elapsed().as_secs_f64().max(1e-9);
        self.progress.update(
            state.episodes_done,
            tail_mean(&state.returns, FINAL_WINDOW),
            rate,
        );
        state.episodes_done.is_multiple_of(self.checkpoint_every)
            || state.episodes_done == self.target
    }

    /// Writes the checkpoint (the run's networks and optimisers are `agent`'s) and metrics.
    pub fn save(&mut self, agent: &Agent) -> Result<()> {
        self.state.wall_seconds = self.wall_before + self.started.elapsed().as_secs_f64();
        checkpoint::save(&self.ckpt, agent, &self.state)?;
        write_json_atomic(
            &self.rdir.join(METRICS_FILE),
            &RunMetrics::from_state(&self.state, None),
        )?;
        self.saved_at = self.state.episodes_done;
        Ok(())
    }

    /// The error of a run whose next episode failed (the networks diverged).
    pub fn diverged(&self, error: anyhow::Error) -> anyhow::Error {
        error.context(format!(
            "diverged in episode {} (last good checkpoint kept: episode {})",
            self.state.episodes_done + 1,
            self.saved_at
        ))
    }

    /// Ends the run: at its target, or stopped by a signal (checkpointed first).
    pub fn finish(&mut self, agent: &Agent) -> Result<RunOutcome> {
        let stopped = self.state.episodes_done < self.target;
        if stopped && self.saved_at != self.state.episodes_done {
            self.save(agent)?;
        }
        self.progress.finish();
        let metrics = RunMetrics::from_state(&self.state, None);
        Ok(if stopped {
            RunOutcome::Stopped(metrics)
        } else {
            RunOutcome::Finished(metrics)
        })
    }
}
