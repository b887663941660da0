//! `pgrl bench`: single-threaded throughput of the environments, of policy rollouts and of
//! training, per env × algorithm at the shipped configs' network sizes; for the rollout
//! algorithms also the update's share of training time and its FLOP rate against the
//! core's measured peak ([`peak`]).

pub mod flops;
pub mod peak;

use crate::algo::batch::{Batch, Horizon, RunParts, RunReport, Update};
use crate::algo::learner::CohortInference;
use crate::algo::rollout::{RolloutRun, RolloutState};
use crate::algo::{Agent, AgentSettings, Cohort, EpisodeResult};
use crate::checkpoint;
use crate::config::Config;
use crate::device::DeviceKind;
use crate::env::{Action, ActionSpace, Env};
use crate::eval::play_episode;
use crate::experiment::{CHECKPOINT_FILE, run_dir};
use crate::rng::stream;
use anyhow::{Result, bail};
use rand::RngExt;
use serde::Serialize;
use std::cell::Cell;
use std::path::Path;
use std::time::Instant;

/// One row of the benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    pub config: String,
    pub device: String,
    /// The env alone, uniformly random actions.
    pub env_steps_per_second: f64,
    /// Rollouts with one policy inference forward per step (no learning).
    pub rollout_steps_per_second: f64,
    /// Training, updates included.
    pub train_steps_per_second: f64,
    /// Per update (per step of the envs for actor-critic, per N episodes for REINFORCE, per
    /// rollout for a2c and ppo): the algorithm's update alone, timed around it, with
    /// actor-critic's policy forward (the one that samples is the one its loss uses).
    pub us_per_update: f64,
    pub mean_episode_length: f64,
    /// The updates' share of training's wall time (the rest is the rollout: envs, policy
    /// forwards, bookkeeping).
    pub update_share: f64,
    /// The update's matrix-product FLOPs per second ([`flops::update_flops`]), in units of
    /// 10⁹; a2c and ppo only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub update_gflops: Option<f64>,
}

/// A uniformly random action (a box's infinite bounds read as ±1).
fn random_action(space: &ActionSpace, rng: &mut crate::rng::PgrlRng) -> Action {
    match space {
        ActionSpace::Discrete(n) => Action::Discrete(rng.random_range(0..*n)),
        ActionSpace::MultiDiscrete(nvec) => {
            Action::MultiDiscrete(nvec.iter().map(|&n| rng.random_range(0..n)).collect())
        }
        ActionSpace::Box { low, high } => Action::Box(
            low.iter()
                .zip(high)
                .map(|(&lo, &hi)| {
                    let (lo, hi) = (lo.max(-1.0), hi.min(1.0));
                    lo + (hi - lo) * rng.random::<f32>()
                })
                .collect(),
        ),
    }
}

/// The agent of run `k`: fresh from the config (seed k), or restored from run k's
/// checkpoint in `trained` (an experiment directory of the same config), so that the
/// rollout and training figures are those of a late stage of training — which can differ
/// from a fresh network's (dead ReLU units, subnormal Adam moments, longer episodes).
fn bench_agent(config: &Config, env: &dyn Env, k: usize, trained: Option<&Path>) -> Result<Agent> {
    let mut agent = Agent::for_env(config, env, k as u64)?;
    if let Some(dir) = trained {
        let path = run_dir(dir, k).join(CHECKPOINT_FILE);
        if !path.exists() {
            bail!(
                "--from: {} has no run {k} checkpoint ({})",
                dir.display(),
                path.display()
            );
        }
        checkpoint::load_into(&path, &mut agent)?;
    }
    Ok(agent)
}

/// Measures one config; `budget_steps` bounds the env steps of each measurement; with
/// `trained`, its run 0 starts from that experiment's checkpoint.
pub fn bench_config(
    config: &Config,
    device: DeviceKind,
    budget_steps: u64,
    trained: Option<&Path>,
) -> Result<BenchRow> {
    let mut config = config.clone();
    config.device = device;
    // The env alone: as registered, without the checks and the observation scaling that
    // training's env adds.
    let mut env = (config.env.spec().make)(config.env.options())?;
    let space = env.action_space();
    let mut rng = stream(1, 0);

    let start = Instant::now();
    let mut steps = 0u64;
    while steps < budget_steps * 20 {
        env.reset(&mut rng)?;
        loop {
            let s = env.act(&random_action(&space, &mut rng))?;
            steps += 1;
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    let env_rate = steps as f64 / start.elapsed().as_secs_f64();

    // Rollouts (eval's episodes, sampling; actions from a stream of their own) and training
    // on the env as training makes it.
    drop(env);
    let mut env = config.env.make()?;
    let agent = bench_agent(&config, env.as_ref(), 0, trained)?;
    let flops_per_update = flops::update_flops(&config, agent.obs_dim, agent.head.outputs());
    let policy = agent.inference_policy();
    let plain = device.device();
    let mut action_rng = stream(1, 1);
    let start = Instant::now();
    let mut steps = 0u64;
    while steps < budget_steps {
        let episode = play_episode(
            env.as_mut(),
            &policy,
            &plain,
            false,
            &mut rng,
            &mut action_rng,
            |_, _| Ok(()),
        )?;
        steps += episode.length as u64;
    }
    let rollout_rate = steps as f64 / start.elapsed().as_secs_f64();

    // Training: a cohort of one run, as `pgrl train` trains a run alone.
    let mut cohort = Cohort::from_agents(&[&agent])?;
    drop(env);
    let mut runs = [BenchRun::new(&config, 0, budget_steps)?];
    let updates_before = UPDATE_SECONDS.with(Cell::get);
    let start = Instant::now();
    train_for(&mut cohort, &config, &mut runs)?;
    let elapsed = start.elapsed().as_secs_f64();
    let update_seconds = UPDATE_SECONDS.with(Cell::get) - updates_before;
    let [run] = runs;
    if let Some(e) = run.error {
        return Err(e);
    }
    let (steps, episodes) = (run.steps, run.episodes);
    let train_rate = steps as f64 / elapsed;
    let us_per_update = 1e6 * update_seconds / run.updates.max(1) as f64;
    let update_gflops = flops_per_update.map(|f| f * run.updates as f64 / update_seconds / 1e9);
    Ok(BenchRow {
        config: config.name.clone(),
        device: device.name().to_string(),
        env_steps_per_second: env_rate,
        rollout_steps_per_second: rollout_rate,
        train_steps_per_second: train_rate,
        us_per_update,
        mean_episode_length: steps as f64 / episodes as f64,
        update_share: update_seconds / elapsed,
        update_gflops,
    })
}

/// Trains the cohort's runs until each has done its budget of env steps. Not inlined, so
/// that a profiler can single it out
/// (`valgrind --tool=callgrind --toggle-collect=pgrl::bench::train_for ...`).
#[inline(never)]
pub fn train_for(cohort: &mut Cohort, config: &Config, runs: &mut [BenchRun]) -> Result<()> {
    let mut timed = Timed(crate::algo::update_of(config));
    crate::algo::rollout::train(cohort, runs, &mut timed)
}

thread_local! {
    /// Seconds this thread has spent in updates ([`Timed`]).
    static UPDATE_SECONDS: Cell<f64> = const { Cell::new(0.0) };
}

/// An algorithm whose updates (and own policy forwards) are timed into [`UPDATE_SECONDS`].
struct Timed(Box<dyn Update>);

impl Timed {
    fn time<T>(f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        UPDATE_SECONDS.with(|s| s.set(s.get() + start.elapsed().as_secs_f64()));
        out
    }
}

impl Update for Timed {
    fn horizon(&self) -> Horizon {
        self.0.horizon()
    }
    fn inference(&self, cohort: &Cohort) -> Option<CohortInference> {
        self.0.inference(cohort)
    }
    fn act(&mut self, cohort: &Cohort, input: Vec<f32>, envs: usize) -> Vec<f32> {
        Self::time(|| self.0.act(cohort, input, envs))
    }
    fn update(
        &mut self,
        cohort: &mut Cohort,
        batches: &mut [Option<Batch>],
        runs: &mut [RunParts],
    ) -> Vec<Result<RunReport>> {
        Self::time(|| self.0.update(cohort, batches, runs))
    }
}

/// Training throughput of a cohort: `runs` runs (seeds 0, 1, …) of `config` trained
/// together on one thread, each run training at least `budget_steps` env steps.
#[derive(Debug, Clone, Serialize)]
pub struct CohortBenchRow {
    pub config: String,
    pub device: String,
    pub runs: usize,
    /// Env steps of all runs together per second.
    pub train_steps_per_second: f64,
    /// Wall time divided by the env steps of the longest run: µs per lockstep step.
    pub us_per_cohort_step: f64,
}

/// A bench run of a cohort: trains until it has done `budget` env steps.
pub struct BenchRun {
    /// The run's `n_envs` envs.
    envs: Vec<Box<dyn crate::env::Env>>,
    rngs: crate::rng::RunRngs,
    state: RolloutState,
    settings: AgentSettings,
    steps: u64,
    episodes: u64,
    updates: u64,
    budget: u64,
    error: Option<anyhow::Error>,
}

impl BenchRun {
    /// Run `seed` of `config` with fresh envs.
    fn new(config: &Config, seed: u64, budget: u64) -> Result<Self> {
        let envs = config.env.make_many(config.n_envs)?;
        let obs_dim = envs[0].observation_dim();
        Ok(Self {
            state: RolloutState::new(seed, config, obs_dim),
            envs,
            rngs: crate::rng::RunRngs::new(seed),
            settings: AgentSettings::for_episode(config, 0, 0),
            steps: 0,
            episodes: 0,
            updates: 0,
            budget,
            error: None,
        })
    }
}

impl RolloutRun for BenchRun {
    fn parts(
        &mut self,
    ) -> (
        &mut [Box<dyn crate::env::Env>],
        &mut crate::rng::RunRngs,
        &mut RolloutState,
    ) {
        (&mut self.envs, &mut self.rngs, &mut self.state)
    }
    fn wants(&self, _: usize) -> bool {
        self.steps < self.budget && self.error.is_none()
    }
    fn settings(&self) -> AgentSettings {
        self.settings
    }
    fn episode_done(&mut self, _: EpisodeResult) {
        self.episodes += 1;
    }
    fn rollout_done(&mut self, steps: u64, _: &Cohort, _: usize) {
        self.steps += steps;
        self.updates += 1;
    }
    fn failed(&mut self, error: anyhow::Error) {
        self.error = Some(error);
    }
    fn interrupted(&mut self) {
        self.error = Some(crate::signal::Stopped.into());
    }
    fn leave(&mut self, _: &Cohort, _: usize) {}
}

/// Measures `runs` runs of `config` trained as one cohort (see [`CohortBenchRow`]), from
/// `trained`'s checkpoints where given.
pub fn bench_cohort(
    config: &Config,
    device: DeviceKind,
    runs: usize,
    budget_steps: u64,
    trained: Option<&Path>,
) -> Result<CohortBenchRow> {
    let mut config = config.clone();
    config.device = device;
    let make = || config.env.make();
    let probe = make()?;
    let agents: Vec<Agent> = (0..runs)
        .map(|k| bench_agent(&config, probe.as_ref(), k, trained))
        .collect::<Result<_>>()?;
    let mut cohort = Cohort::from_agents(&agents.iter().collect::<Vec<_>>())?;
    let mut bench_runs = (0..runs)
        .map(|k| BenchRun::new(&config, k as u64, budget_steps))
        .collect::<Result<Vec<_>>>()?;
    let start = Instant::now();
    train_for(&mut cohort, &config, &mut bench_runs)?;
    if let Some(e) = bench_runs.iter_mut().find_map(|r| r.error.take()) {
        return Err(e);
    }
    let elapsed = start.elapsed().as_secs_f64();
    let total: u64 = bench_runs.iter().map(|r| r.steps).sum();
    let longest = bench_runs.iter().map(|r| r.steps).max().unwrap_or(1);
    Ok(CohortBenchRow {
        config: config.name.clone(),
        device: device.name().to_string(),
        runs,
        train_steps_per_second: total as f64 / elapsed,
        us_per_cohort_step: elapsed * 1e6 / longest as f64,
    })
}
