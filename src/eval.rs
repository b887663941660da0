//! Evaluation of saved policies: N episodes without learning, sampling from π or greedy.
//!
//! [`play_episode`] is the one episode loop of a policy that does not learn: `eval` scores
//! its episodes, `render` draws them and `bench` times them. [`greedy_grid_policy`] is the
//! greedy action in each gridworld cell, which `eval` reports and `render` draws as arrows.
//! Both feed the policy the observations training fed it (`env.observation_scale` applied).

use crate::algo::distribution::mask_logits;
use crate::algo::{Agent, InferencePolicy, greedy_action};
use crate::checkpoint;
use crate::config::{Config, EnvConfig};
use crate::env::{Action, Env, GridWorld};
use crate::experiment::CHECKPOINT_FILE;
use crate::rng::{PgrlRng, stream};
use crate::util::mean_std;
use anyhow::Result;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Stream number of the evaluation RNGs (distinct from the training streams).
const STREAM_EVAL_ENV: u64 = 10;
const STREAM_EVAL_ACTIONS: u64 = 11;

/// The generator of `pgrl eval --seed seed`'s initial states (and env noise).
pub fn eval_env_rng(seed: u64) -> PgrlRng {
    stream(seed, STREAM_EVAL_ENV)
}

/// The generator of `pgrl eval --seed seed`'s sampled actions (unused when greedy).
pub fn eval_action_rng(seed: u64) -> PgrlRng {
    stream(seed, STREAM_EVAL_ACTIONS)
}

/// Results of evaluating one run's policy.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalResult {
    pub run: usize,
    /// Episodes of training the policy had.
    pub trained_episodes: usize,
    pub episodes: usize,
    pub greedy: bool,
    pub seed: u64,
    pub mean_return: f64,
    pub std_return: f64,
    pub min_return: f64,
    pub max_return: f64,
    pub mean_length: f64,
    pub returns: Vec<f64>,
    /// A gridworld: the greedy action per cell (row-major, `None` where the agent does not act).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_policy: Option<Vec<Option<usize>>>,
    /// A gridworld, greedy: that policy's exact expected return within the step cap (the
    /// sampled `mean_return` estimates it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact_greedy_return: Option<f64>,
    /// ... and its exact success probability, where the world has goal cells.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact_greedy_success: Option<f64>,
}

/// One moment of an episode, as [`play_episode`] shows it to its caller: after the reset
/// (`t` = 0) and after each step.
pub struct Moment<'a> {
    /// Steps taken so far.
    pub t: usize,
    /// The observation the policy sees next (as the env gives it: scaled when the env was
    /// made by [`EnvConfig::make`]).
    pub observation: &'a [f32],
    /// Sum of the rewards so far.
    pub return_so_far: f64,
    /// The action that led here (none at the episode's start).
    pub action: Option<&'a Action>,
}

/// An episode's return (sum of rewards) and length (steps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    pub total_return: f64,
    pub length: usize,
}

/// Plays one episode of `policy` on `env` without learning: greedy (arg-max) or sampling
/// from π with `action_rng` (unused when greedy); the initial state is drawn from `env_rng`.
/// `env` should come from [`EnvConfig::make`], the constructor training uses, so that the
/// policy sees what it was trained on (`env.observation_scale` included). `at` sees every
/// [`Moment`], and the env in it (render keeps them as frames, and can ask the env for its
/// picture); an error it returns ends the episode.
pub fn play_episode(
    env: &mut dyn Env,
    policy: &InferencePolicy,
    device: &Device,
    greedy: bool,
    env_rng: &mut PgrlRng,
    action_rng: &mut PgrlRng,
    mut at: impl FnMut(Moment<'_>, &mut dyn Env) -> Result<()>,
) -> Result<Episode> {
    let mut obs = env.reset(env_rng)?;
    let mut state = policy.start();
    let (mut ret, mut len) = (0.0, 0usize);
    at(
        Moment {
            t: 0,
            observation: &obs,
            return_so_far: ret,
            action: None,
        },
        env,
    )?;
    loop {
        let mask = env.action_mask();
        let action = policy.act(
            &obs,
            &mut state,
            mask.as_deref(),
            greedy,
            action_rng,
            device,
        )?;
        let step = env.act(&action)?;
        ret += step.reward;
        len += 1;
        obs = step.observation;
        at(
            Moment {
                t: len,
                observation: &obs,
                return_so_far: ret,
                action: Some(&action),
            },
            env,
        )?;
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(Episode {
        total_return: ret,
        length: len,
    })
}

/// The greedy action of `policy` in every cell of `world` where the agent acts (row-major,
/// `None` elsewhere), from the cell's one-hot observation scaled as `env` scales it.
pub fn greedy_grid_policy(
    env: &EnvConfig,
    world: &GridWorld,
    policy: &InferencePolicy,
    device: &Device,
) -> Vec<Option<usize>> {
    let n = world.num_cells();
    (0..n)
        .map(|i| {
            world.cell_type(i).is_decision().then(|| {
                let mut onehot = vec![0.0f32; n];
                onehot[i] = 1.0;
                env.scale_observation(&mut onehot);
                let mut logits = policy.logits(&onehot, &mut Vec::new(), device);
                if let Some(mask) = world.mask_of(i).filter(|_| env.action_masks()) {
                    mask_logits(&mut logits, &mask);
                }
                greedy_action(&logits)
            })
        })
        .collect()
}

/// Loads the policy of a run directory's checkpoint into an agent built from `config`.
pub fn load_agent(config: &Config, run_dir: &Path) -> Result<(Agent, usize, usize)> {
    load_agent_for(config, config.env.make()?.as_ref(), run_dir)
}

/// [`load_agent`] for `env` (made from `config`: its sizes and action space), which the
/// caller then plays (a Gymnasium env is one child process, not two).
pub fn load_agent_for(
    config: &Config,
    env: &dyn Env,
    run_dir: &Path,
) -> Result<(Agent, usize, usize)> {
    // Any seed: the checkpoint replaces the initial weights.
    let mut agent = Agent::for_env(config, env, 0)?;
    let path = run_dir.join(CHECKPOINT_FILE);
    if !path.exists() {
        anyhow::bail!(
            "no checkpoint in {} (missing {CHECKPOINT_FILE})",
            run_dir.display()
        );
    }
    let state = checkpoint::load_into(&path, &mut agent)?;
    Ok((agent, state.record.run, state.record.episodes))
}

/// Runs `episodes` evaluation episodes of a run's saved policy.
pub fn evaluate_run(
    config: &Config,
    run_dir: &Path,
    episodes: usize,
    greedy: bool,
    seed: u64,
) -> Result<EvalResult> {
    let mut env = config.env.make()?;
    let (agent, run, trained) = load_agent_for(config, env.as_ref(), run_dir)?;
    let policy = agent.inference_policy();
    let device = agent.device.clone().without_autodiff();
    let mut env_rng = eval_env_rng(seed);
    let mut action_rng = eval_action_rng(seed);
    let mut returns = Vec::with_capacity(episodes);
    let mut lengths = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let episode = play_episode(
            env.as_mut(),
            &policy,
            &device,
            greedy,
            &mut env_rng,
            &mut action_rng,
            |_, _| Ok(()),
        )?;
        returns.push(episode.total_return);
        lengths.push(episode.length as f64);
    }
    let (mean_return, std_return) = mean_std(&returns);
    // Any gridworld: the greedy action in every cell where the agent acts.
    let world = grid_world(config);
    let grid_policy = world
        .as_ref()
        .map(|world| greedy_grid_policy(&config.env, world, &policy, &device));
    let exact = match (greedy, &grid_policy, &world) {
        (true, Some(policy), Some(world)) => world.mdp().evaluate_within_limit(policy),
        _ => None,
    };
    Ok(EvalResult {
        exact_greedy_return: exact.map(|(r, _)| r),
        exact_greedy_success: exact.and_then(|(_, s)| s),
        run,
        trained_episodes: trained,
        episodes,
        greedy,
        seed,
        mean_return,
        std_return,
        min_return: returns.iter().copied().fold(f64::INFINITY, f64::min),
        max_return: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        mean_length: mean_std(&lengths).0,
        returns,
        grid_policy,
    })
}

/// [`evaluate_run`] for several runs, `jobs` at a time (threads: evaluation builds no
/// autodiff graph, so threads do not contend), results in the order of `run_dirs`.
pub fn evaluate_runs(
    config: &Config,
    run_dirs: &[std::path::PathBuf],
    episodes: usize,
    greedy: bool,
    seed: u64,
    jobs: usize,
) -> Result<Vec<EvalResult>> {
    crate::util::parallel_map(run_dirs, jobs, |dir| {
        evaluate_run(config, dir, episodes, greedy, seed)
    })
    .into_iter()
    .collect()
}

/// The cells the greedy policy of `result` (evaluated on `solution`'s gridworld) gets wrong,
/// among those the optimal policy reaches: empty iff it is optimal; all of them when the
/// evaluation recorded no grid policy.
pub fn cells_off(
    solution: &crate::env::grid_solution::GridSolution,
    result: &EvalResult,
) -> Vec<(usize, usize)> {
    result.grid_policy.as_ref().map_or_else(
        || solution.reachable_cells(),
        |p| solution.mismatched_cells(p),
    )
}

/// The run directories of an experiment with a checkpoint, by run number. A run directory
/// that holds metrics but no checkpoint is an error (a result that cannot be evaluated is
/// not silently left out).
pub fn run_dirs_with_checkpoints(dir: &Path) -> Result<Vec<std::path::PathBuf>> {
    let mut found = Vec::new();
    for (_, path) in crate::experiment::existing_runs(dir)? {
        if path.join(CHECKPOINT_FILE).exists() {
            found.push(path);
        } else if path.join(crate::experiment::METRICS_FILE).exists() {
            anyhow::bail!(
                "{} has metrics but no {CHECKPOINT_FILE}: its policy cannot be evaluated",
                path.display()
            );
        }
    }
    Ok(found)
}

/// What `pgrl eval DIR` evaluates: DIR is an experiment (all its runs with a checkpoint)
/// or one of its `run-<k>` directories (whose experiment is the parent, `.` for a bare
/// `run-0`). Returns the experiment's directory and the run directories.
pub fn eval_targets(dir: &Path) -> Result<(PathBuf, Vec<PathBuf>)> {
    let is_run_dir = dir
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_prefix("run-"))
        .is_some_and(|k| k.parse::<usize>().is_ok());
    if dir.join(crate::experiment::CONFIG_FILE).exists() || !is_run_dir {
        return Ok((dir.to_path_buf(), run_dirs_with_checkpoints(dir)?));
    }
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, vec![dir.to_path_buf()]))
}

/// An evaluation of several runs: each run's results, their means, and on a gridworld how
/// each greedy policy agrees with the exact optimal one (`eval.json` of the experiment).
#[derive(Debug, Serialize)]
pub struct EvalReport {
    pub runs: Vec<EvalResult>,
    pub mean_return: f64,
    pub std_of_run_means: f64,
    pub mean_length: f64,
    /// A gridworld, per run: the cells where the greedy action is the optimal one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub optimal_cells_agreeing: Option<Vec<usize>>,
    /// A gridworld, per run: the cells the optimal policy reaches from the start where the
    /// greedy action is not optimal (ties allowed) — the report's "cells off".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reachable_cells_off: Option<Vec<Vec<(usize, usize)>>>,
}

impl EvalReport {
    /// The report of `results` (runs of `config`), with the gridworld's exact solution it
    /// was compared with.
    pub fn of(
        config: &Config,
        results: Vec<EvalResult>,
    ) -> Result<(Self, Option<crate::env::grid_solution::GridSolution>)> {
        let means: Vec<f64> = results.iter().map(|r| r.mean_return).collect();
        let (mean_return, std_of_run_means) = mean_std(&means);
        let mean_length = mean_std(&results.iter().map(|r| r.mean_length).collect::<Vec<_>>()).0;
        // No per-cell comparison for a policy with memory (see `grid_world`).
        let solution = match config.env.grid_world().filter(|_| !config.has_memory()) {
            Some(world) => Some(crate::env::grid_solution::solve(world, 1e-12)?),
            None => None,
        };
        let agreeing = solution.as_ref().map(|sol| {
            results
                .iter()
                .map(|r| {
                    r.grid_policy.as_ref().map_or(0, |p| {
                        p.iter()
                            .zip(&sol.solution().policy)
                            .filter(|(a, b)| a.is_some() && a == b)
                            .count()
                    })
                })
                .collect()
        });
        let cells_off = solution
            .as_ref()
            .map(|sol| results.iter().map(|r| cells_off(sol, r)).collect());
        let report = Self {
            runs: results,
            mean_return,
            std_of_run_means,
            mean_length,
            optimal_cells_agreeing: agreeing,
            reachable_cells_off: cells_off,
        };
        Ok((report, solution))
    }
}

/// The config's gridworld with the config's step cap (what its episodes run under), where
/// its policy is a function of the cell (not with memory: a recurrent policy or stacked
/// frames act on the episode so far, and have no action per cell to evaluate exactly).
fn grid_world(config: &Config) -> Option<GridWorld> {
    if config.has_memory() {
        return None;
    }
    let world = config.env.grid_world()?.clone();
    Some(match config.env.options().max_episode_steps {
        Some(cap) => world.with_max_episode_steps(cap),
        None => world,
    })
}
