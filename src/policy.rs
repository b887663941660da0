//! A trained policy for use outside training: [`Policy::load`] reads a run's checkpoint
//! and [`Policy::act`] gives the action `pgrl eval --greedy` takes for an observation, bit
//! for bit (the same functions compute it: the run's `observation_scale`, its saved
//! observation normalisation, the network on the run's device, the arg-max or the
//! Gaussian's mean squashed or clipped to the box); [`Policy::act_sampled`] draws from π
//! as `pgrl eval` without `--greedy` does. `pgrl export` writes the same computation as an
//! ONNX graph (`export.rs`).
//!
//! Observations are the env's own (what [`Policy::make_env`]'s env returns, before
//! `observation_scale`). pgrl has no frame stacking and no recurrent policy, so a policy is
//! a function of one observation.

use crate::algo::distribution::PolicyHead;
use crate::algo::{Agent, InferencePolicy, greedy_action, tensor2, to_host};
use crate::config::Config;
use crate::env::{Action, ActionSpace, Env};
use crate::error::Refused;
use crate::experiment::{CHECKPOINT_FILE, CONFIG_FILE, existing_runs, load_experiment_config};
use crate::nets::InferenceMlp;
use crate::rng::PgrlRng;
use anyhow::{Result, bail};
use burn::tensor::Device;
use std::path::{Path, PathBuf};

/// A run's trained policy and value network, loaded from its checkpoint.
pub struct Policy {
    config: Config,
    agent: Agent,
    inference: InferencePolicy,
    value: InferenceMlp,
    /// The device the networks run on, without autodiff (the run's own kind).
    device: Device,
    observation_dim: usize,
    action_space: ActionSpace,
    /// `env.observation_scale` as the env wrapper applies it (f32 factors).
    scale: Option<Vec<f32>>,
    run: usize,
    trained_episodes: usize,
    run_dir: PathBuf,
}

/// What the policy computes for one observation.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// The greedy action ([`Policy::act`]'s).
    pub action: Action,
    pub distribution: Distribution,
    /// The value network's v̂(s).
    pub value: f32,
}

/// The parameters of π(·|s).
#[derive(Debug, Clone, PartialEq)]
pub enum Distribution {
    Categorical {
        logits: Vec<f32>,
    },
    /// The mean before any squash or clip, and log σ after its clamp.
    Gaussian {
        mean: Vec<f32>,
        log_std: Vec<f32>,
    },
}

/// The run directory `dir` names: one of an experiment's `run-<k>` directories, or the
/// experiment itself, whose run `run` (default: its lowest-numbered run with a
/// checkpoint) is taken. Returns the experiment directory and the run directory; a
/// directory with no trained run and a `--run` without a checkpoint are refusals.
pub fn resolve_run(dir: &Path, run: Option<usize>) -> Result<(PathBuf, PathBuf)> {
    if !dir.is_dir() {
        return Err(Refused(format!("{} is not a directory", dir.display())).into());
    }
    let (exp_dir, runs) = crate::eval::eval_targets(dir).map_err(crate::error::refused)?;
    let numbered: Vec<(usize, PathBuf)> = if runs.len() == 1 && runs[0] == dir {
        let k = run_number(dir).expect("a run directory's name has its number");
        let trained = dir.join(CHECKPOINT_FILE).exists();
        trained
            .then(|| (k, dir.to_path_buf()))
            .into_iter()
            .collect()
    } else {
        existing_runs(&exp_dir)?
            .into_iter()
            .filter(|(_, p)| p.join(CHECKPOINT_FILE).exists())
            .collect()
    };
    let Some(first) = numbered.first() else {
        return Err(Refused(format!(
            "{} has no trained run (no run-<k>/{CHECKPOINT_FILE})",
            dir.display()
        ))
        .into());
    };
    let chosen = match run {
        None => first.1.clone(),
        Some(k) => match numbered.iter().find(|(n, _)| *n == k) {
            Some((_, p)) => p.clone(),
            None => {
                let have: Vec<String> = numbered.iter().map(|(n, _)| n.to_string()).collect();
                return Err(Refused(format!(
                    "--run {k}: {} has no run {k} with a checkpoint (runs: {})",
                    dir.display(),
                    have.join(", ")
                ))
                .into());
            }
        },
    };
    if !exp_dir.join(CONFIG_FILE).exists() {
        return Err(Refused(format!(
            "{} has no {CONFIG_FILE} (not a pgrl experiment)",
            exp_dir.display()
        ))
        .into());
    }
    Ok((exp_dir, chosen))
}

fn run_number(dir: &Path) -> Option<usize> {
    dir.file_name()?
        .to_str()?
        .strip_prefix("run-")?
        .parse()
        .ok()
}

impl Policy {
    /// The policy of a run: `dir` is a run's `run-<k>` directory, or an experiment
    /// directory (its lowest-numbered run with a checkpoint: run 0 of a finished
    /// experiment).
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        Self::load_run(dir, None)
    }

    /// The policy of run `run` of the experiment in `dir` (`None`: as [`Policy::load`]).
    pub fn load_run(dir: impl AsRef<Path>, run: Option<usize>) -> Result<Self> {
        let (exp_dir, run_dir) = resolve_run(dir.as_ref(), run)?;
        let config = load_experiment_config(&exp_dir)?;
        let shape = config.env.shape()?;
        // Any seed: the checkpoint replaces the initial weights.
        let mut agent = Agent::for_shape(&config, &shape, 0)?;
        let state = crate::checkpoint::load_into(&run_dir.join(CHECKPOINT_FILE), &mut agent)?;
        if config.has_memory() {
            return Err(crate::error::Refused(format!(
                "{}: the run's policy remembers its episode (a recurrent network or env.frame_stack); pgrl::Policy and pgrl export act on one observation at a time and take memoryless policies only",
                run_dir.display()
            ))
            .into());
        }
        let scale = config
            .env
            .observation_scale()
            .map(|s| s.iter().map(|&x| x as f32).collect());
        Ok(Self {
            inference: agent.inference_policy(),
            value: InferenceMlp::new(&agent.value.mlp),
            device: agent.device.clone().without_autodiff(),
            observation_dim: shape.observation_dim,
            action_space: shape.action_space,
            scale,
            run: state.record.run,
            trained_episodes: state.record.episodes,
            run_dir,
            agent,
            config,
        })
    }

    /// The greedy action for `observation` (the env's own): the arg-max of the logits, or
    /// a Gaussian's mean squashed or clipped onto the box, as `pgrl eval --greedy` plays.
    pub fn act(&self, observation: &[f32]) -> Result<Action> {
        let seen = self.scaled(observation)?;
        Ok(self
            .inference
            .head
            .greedy(&self.inference.logits(&seen, &mut Vec::new(), &self.device)))
    }

    /// [`Policy::act`] among the actions `mask` allows (the env's action mask: one flag
    /// per discrete action, or per action of each component in turn).
    pub fn act_masked(&self, observation: &[f32], mask: &[bool]) -> Result<Action> {
        let seen = self.scaled(observation)?;
        crate::env::check_mask(mask, &self.action_space).map_err(|why| anyhow::anyhow!("{why}"))?;
        let mut row = self.inference.logits(&seen, &mut Vec::new(), &self.device);
        crate::algo::distribution::mask_logits(&mut row, mask);
        Ok(self.inference.head.greedy(&row))
    }

    /// An action drawn from π(·|observation) with `rng` (as `pgrl eval` without
    /// `--greedy`: the same draws from the same generator give the same actions).
    pub fn act_sampled(&self, observation: &[f32], rng: &mut PgrlRng) -> Result<Action> {
        let seen = self.scaled(observation)?;
        self.inference
            .act(&seen, &mut Vec::new(), None, false, rng, &self.device)
    }

    /// The greedy action, π's parameters and v̂ for `observation` (what the exported ONNX
    /// graph outputs).
    pub fn evaluate(&self, observation: &[f32]) -> Result<Evaluation> {
        let mut seen = self.scaled(observation)?;
        let row = self.inference.logits(&seen, &mut Vec::new(), &self.device);
        let action = self.inference.head.greedy(&row);
        let distribution = match &self.inference.head {
            PolicyHead::Categorical { .. } | PolicyHead::MultiCategorical { .. } => {
                Distribution::Categorical { logits: row }
            }
            PolicyHead::Gaussian(g) => Distribution::Gaussian {
                log_std: g.log_std_of(&row, &self.inference.log_std),
                mean: row[..g.dim].to_vec(),
            },
        };
        if let Some(stats) = &self.inference.observation_stats {
            stats.normalize(&mut seen);
        }
        let n = seen.len();
        let value = to_host(self.value.forward(tensor2(seen, 1, n, &self.device)))[0];
        Ok(Evaluation {
            action,
            distribution,
            value,
        })
    }

    /// The greedy action of a categorical policy as an index (`None` for a Gaussian or
    /// multi-discrete one).
    pub fn greedy_index(&self, observation: &[f32]) -> Result<Option<usize>> {
        let seen = self.scaled(observation)?;
        Ok(match self.inference.head {
            PolicyHead::Categorical { .. } => Some(greedy_action(&self.inference.logits(
                &seen,
                &mut Vec::new(),
                &self.device,
            ))),
            _ => None,
        })
    }

    /// A new env of the run's config, as its observations come before `observation_scale`
    /// (the observations [`Policy::act`] takes).
    pub fn make_env(&self) -> Result<Box<dyn Env>> {
        (self.config.env.spec().make)(self.config.env.options())
    }

    /// The observation as the networks' env wrapper gives it (`observation_scale`
    /// applied), after checking its length.
    fn scaled(&self, observation: &[f32]) -> Result<Vec<f32>> {
        if observation.len() != self.observation_dim {
            bail!(
                "an observation of {} components, and the policy takes {}",
                observation.len(),
                self.observation_dim
            );
        }
        let mut seen = observation.to_vec();
        if let Some(scale) = &self.scale {
            for (x, s) in seen.iter_mut().zip(scale) {
                *x *= s;
            }
        }
        Ok(seen)
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The run's networks, as its checkpoint holds them.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    pub fn observation_dim(&self) -> usize {
        self.observation_dim
    }

    pub fn action_space(&self) -> &ActionSpace {
        &self.action_space
    }

    /// The factors of `env.observation_scale`, if the run has them.
    pub fn observation_scale(&self) -> Option<&[f32]> {
        self.scale.as_deref()
    }

    /// The run's number in its experiment.
    pub fn run(&self) -> usize {
        self.run
    }

    /// Episodes of training the policy had.
    pub fn trained_episodes(&self) -> usize {
        self.trained_episodes
    }

    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }
}
