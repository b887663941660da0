//! Experiment configs: JSON read with serde (unknown keys are errors), validated, and
//! overridable from the command line with dotted `key.path=value` assignments.

mod env;
mod network;
mod optimizer;
mod overrides;
mod rollout;

pub use env::{EnvConfig, EnvSource};
pub use network::{
    Activation, CellKind, DistributionKind, LogStdConfig, MAX_ABS_LOG_STD, NetworkConfig,
    RecurrentConfig, Squash,
};
pub use optimizer::{OptimizerConfig, OptimizerKind};
use overrides::describe;
pub use overrides::{differing_keys, set_path};
pub use rollout::{AdvantageConfig, AdvantageKind, NormalizeConfig, RolloutSettings};

use crate::device::DeviceKind;
use crate::error::{Refused, refused};
use anyhow::{Context, Result, bail};
use env::{ENV_KINDS, resolve_env_file};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// REINFORCE with baseline (Sutton & Barto §13.4).
    Reinforce,
    /// One-step actor-critic (Sutton & Barto §13.5).
    ActorCritic,
    /// Actor-critic with eligibility traces (Sutton & Barto §13.6): one-step TD errors,
    /// accumulating traces for actor and critic (`traces`).
    ActorCriticTraces,
    /// Synchronous advantage actor-critic (Mnih et al. 2016, synchronous form): rollouts of
    /// `n_steps` from `n_envs` envs, one update each.
    A2c,
    /// Proximal policy optimisation with the clipped surrogate (Schulman et al. 2017).
    Ppo,
}

impl Algorithm {
    pub fn as_str(self) -> &'static str {
        match self {
            Algorithm::Reinforce => "reinforce",
            Algorithm::ActorCritic => "actor-critic",
            Algorithm::ActorCriticTraces => "actor-critic-traces",
            Algorithm::A2c => "a2c",
            Algorithm::Ppo => "ppo",
        }
    }

    /// Whether it learns from rollouts of `n_steps` × `n_envs` (`algo::rollout`), not from
    /// one env's episodes or steps.
    pub fn uses_rollouts(self) -> bool {
        matches!(self, Algorithm::A2c | Algorithm::Ppo)
    }
}

/// The trace-decay rates of `actor-critic-traces` (`"traces"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TracesConfig {
    /// λ_θ, the actor's trace decay, in [0, 1].
    pub lambda_actor: f64,
    /// λ_w, the critic's trace decay, in [0, 1].
    pub lambda_critic: f64,
}

/// How long each run trains: a number of episodes, or of env steps. Episodes are never cut
/// short, so a run with a step budget stops at the end of the first episode at which its
/// env steps reach the budget (it may overshoot by up to one episode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Budget {
    Episodes(usize),
    EnvSteps(u64),
}

impl Budget {
    /// Whether a run that has played `episodes_done` episodes of `env_steps` env steps in
    /// all has reached the budget.
    pub fn reached(self, episodes_done: usize, env_steps: u64) -> bool {
        match self {
            Budget::Episodes(n) => episodes_done >= n,
            Budget::EnvSteps(n) => env_steps >= n,
        }
    }

    /// Where such a run stands, in the budget's unit (for progress bars).
    pub fn position(self, episodes_done: usize, env_steps: u64) -> u64 {
        match self {
            Budget::Episodes(_) => episodes_done as u64,
            Budget::EnvSteps(_) => env_steps,
        }
    }

    /// The budget in its unit.
    pub fn total(self) -> u64 {
        match self {
            Budget::Episodes(n) => n as u64,
            Budget::EnvSteps(n) => n,
        }
    }

    /// Whether the budget counts env steps.
    pub fn in_steps(self) -> bool {
        matches!(self, Budget::EnvSteps(_))
    }

    /// "200 episodes", "50000 env steps".
    pub fn describe(self) -> String {
        match self {
            Budget::Episodes(n) => format!("{n} episodes"),
            Budget::EnvSteps(n) => format!("{n} env steps"),
        }
    }
}

/// The textbook factors the reference study dropped (both off by default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextbookConfig {
    /// REINFORCE: scale the actor update at step t by γ^t.
    #[serde(default)]
    pub reinforce_gamma_t: bool,
    /// Actor-critic: scale the actor update by I, with I ← γI after every step.
    #[serde(default)]
    pub actor_critic_discount_i: bool,
}

/// Limits that turn an absurd count into a one-line error instead of an allocation abort.
pub const MAX_EPISODES: usize = 100_000_000;
pub const MAX_ENV_STEPS: u64 = 1_000_000_000_000;
pub const MAX_RUNS: usize = 10_000;
pub const MAX_EPISODE_STEPS: usize = 100_000_000;
pub const MAX_LAYER_UNITS: usize = 65_536;
pub const MAX_HIDDEN_WEIGHTS: usize = 100_000_000;
/// Envs one run steps at once (each may be a Python child process).
pub const MAX_ROLLOUT_ENVS: usize = 1024;
/// Transitions one rollout holds (`n_steps × n_envs`).
pub const MAX_ROLLOUT_STEPS: usize = 1 << 20;
/// Bytes of observations and actions one rollout holds (rows × values × 4).
pub const MAX_ROLLOUT_BYTES: u64 = 1 << 30;
/// Weights of one network, every layer counted (the input and output ones included).
pub const MAX_NETWORK_WEIGHTS: u64 = 100_000_000;

/// The weights of an MLP through layers of `widths` units (input first, output last), in
/// checked arithmetic (`None`: past u64).
pub fn network_weights(widths: &[usize]) -> Option<u64> {
    widths.windows(2).try_fold(0u64, |sum, w| {
        (w[0] as u64)
            .checked_mul(w[1] as u64)
            .and_then(|n| n.checked_add(w[1] as u64))
            .and_then(|n| sum.checked_add(n))
    })
}

/// The bytes of a rollout of `rows` transitions, each an observation of `obs_dim` values and
/// an action of `action_values` (4 bytes each), in checked arithmetic.
pub fn rollout_bytes(rows: usize, obs_dim: usize, action_values: usize) -> Option<u64> {
    (obs_dim as u64)
        .checked_add(action_values as u64)
        .and_then(|v| v.checked_mul(rows as u64))
        .and_then(|v| v.checked_mul(4))
}

fn default_runs() -> usize {
    5
}
fn default_checkpoint_every() -> usize {
    100
}

/// A training experiment: everything a run depends on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub name: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub description: String,
    pub env: EnvConfig,
    pub algorithm: Algorithm,
    pub gamma: f64,
    /// Episodes per run; exactly one of `episodes` and `env_steps` is given (the budget,
    /// [`Config::budget`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<usize>,
    /// Env steps per run: a run stops at the end of the first episode at which its env
    /// steps reach this (episodes are never cut short).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_steps: Option<u64>,
    #[serde(default = "default_runs")]
    pub runs: usize,
    /// Run k is seeded with `seed + k`.
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub device: DeviceKind,
    pub policy: NetworkConfig,
    pub value: NetworkConfig,
    pub actor_optimizer: OptimizerConfig,
    pub critic_optimizer: OptimizerConfig,
    #[serde(default)]
    pub textbook: TextbookConfig,
    /// Entropy bonus coefficient on the actor loss (0 = the plain algorithms).
    #[serde(default)]
    pub entropy_coef: f64,
    /// Anneal the entropy bonus linearly from `entropy_coef` to 0 over this many episodes
    /// (explore early, converge to a near-deterministic policy later); unset = constant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub entropy_decay_episodes: Option<usize>,
    /// `entropy_decay_episodes` over env steps (the env steps done when an episode starts).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub entropy_decay_steps: Option<u64>,
    /// Train the runs as batched programs (`true`), each alone (`false`), or (unset)
    /// batched where that is faster and gives the same results bit for bit
    /// (`train::plan_tasks`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batched: Option<bool>,
    /// Write a checkpoint every this many episodes (and always at the end).
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: usize,
    /// actor-critic-traces: the traces' decay rates (required there, refused elsewhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub traces: Option<TracesConfig>,
    /// Envs per run, stepped in lockstep (default 1): reinforce updates on their N episodes,
    /// actor-critic on their N transitions per step, a2c and ppo on their rollouts.
    #[serde(default = "default_n_envs", skip_serializing_if = "is_one_env")]
    pub n_envs: usize,
    /// Steps per env in one rollout (a2c: default 5, ppo: default 128).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_steps: Option<usize>,
    /// How advantages are estimated (a2c: default n-step, ppo: default GAE λ = 0.95).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub advantage: Option<AdvantageConfig>,
    /// PPO: passes over each rollout (default 4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epochs: Option<usize>,
    /// PPO: minibatches per pass (default 4; they must divide `n_steps × n_envs`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minibatches: Option<usize>,
    /// PPO: the ratio's clip range ε (default 0.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip_range: Option<f64>,
    /// PPO: clip v̂ to within this of its value at collection (default: no clipping).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip_range_value: Option<f64>,
    /// Standardise the advantages of each minibatch (ppo: default true, a2c: false).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normalize_advantages: Option<bool>,
    /// Running observation / reward normalisation (a2c and ppo; off by default).
    #[serde(default, skip_serializing_if = "NormalizeConfig::is_off")]
    pub normalize: NormalizeConfig,
}

/// `env.action_mask`: whether masked actions get zero probability.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionMaskUse {
    /// Whenever the env gives a mask.
    #[default]
    Auto,
    /// Never: every action may be sampled (the env refuses or ignores illegal ones).
    Off,
}

impl ActionMaskUse {
    pub fn enabled(self) -> bool {
        self == ActionMaskUse::Auto
    }
}

fn default_n_envs() -> usize {
    1
}
fn is_one_env(n: &usize) -> bool {
    *n == 1
}

impl Config {
    /// A file that names a `base` config and `set` assignments on it (a sweep, a search),
    /// read as [`Config::load`] reads a config (shipped names too, duplicate keys refused)
    /// and parsed as `F`; with its base loaded relative to it and its `set`, then
    /// `extra_sets`, applied; and the path it was read from (a shipped name resolved).
    /// `what` names the kind of file in the messages ("sweep"). Every error is a refusal
    /// (exit 2).
    pub fn load_with_base<F: serde::de::DeserializeOwned>(
        path: &Path,
        what: &str,
        base_and_sets: impl Fn(&F) -> (&Path, &[String]),
        extra_sets: &[String],
    ) -> Result<(F, Config, std::path::PathBuf)> {
        let (path, text) = crate::shipped::read(path)
            .with_context(|| format!("cannot read {what} {}", path.display()))
            .map_err(refused)?;
        crate::util::check_unique_keys(&text)
            .with_context(|| format!("invalid {}", path.display()))
            .map_err(refused)?;
        let file: F = serde_json::from_str(&text)
            .with_context(|| format!("invalid {}", path.display()))
            .map_err(refused)?;
        let context = || format!("invalid {what} {}", path.display());
        let (base, sets) = base_and_sets(&file);
        let base_path = path.parent().unwrap_or(Path::new(".")).join(base);
        let mut all = sets.to_vec();
        all.extend_from_slice(extra_sets);
        let base = Config::load(&base_path)
            .and_then(|c| c.with_overrides(&all))
            .with_context(context)
            .map_err(refused)?;
        Ok((file, base, path))
    }

    /// Reads and validates a config file; errors name the file. A gridworld `env.file` is
    /// read relative to the config file's folder.
    /// A path that is not on disk may name a shipped config (`shipped.rs`).
    pub fn load(path: &Path) -> Result<Self> {
        let (path, text) = crate::shipped::read(path)
            .with_context(|| format!("cannot read config {}", path.display()))
            .map_err(refused)?;
        let path = path.as_path();
        let base = path.parent().unwrap_or_else(|| Path::new("."));
        Self::from_json_str_in(&text, base)
            .with_context(|| format!("invalid config {}", path.display()))
            .map_err(refused)
    }

    /// Parses and validates a config from JSON text (a gridworld file relative to the
    /// working directory).
    pub fn from_json_str(text: &str) -> Result<Self> {
        Self::from_json_str_in(text, Path::new(".")).map_err(refused)
    }

    fn from_json_str_in(text: &str, base: &Path) -> Result<Self> {
        crate::util::check_unique_keys(text)?;
        let de = &mut serde_json::Deserializer::from_str(text);
        let mut value: Value = serde_path_to_error::deserialize(&mut *de).map_err(describe)?;
        de.end()
            .context("trailing data after the config's JSON object")?;
        resolve_env_file(&mut value, base)?;
        Self::from_value(value)
    }

    /// Parses and validates a config from a JSON value.
    pub fn from_value(value: Value) -> Result<Self> {
        let config: Config = serde_path_to_error::deserialize(value)
            .map_err(describe)
            .map_err(refused)?;
        config.validate().map_err(refused)?;
        Ok(config)
    }

    /// The config as a JSON value (for overrides and sweeps).
    pub fn to_value(&self) -> Value {
        serde_json::to_value(self).expect("a config always serialises")
    }

    /// What a checkpoint records of the config it was trained with: everything but the
    /// keys that only say how long, how many, where or how scheduled (a run's results do not
    /// depend on them: `--episodes` extends, more runs add runs).
    pub fn trained_value(&self) -> Value {
        let mut v = self.to_value();
        if let Some(obj) = v.as_object_mut() {
            for key in [
                "name",
                "description",
                "episodes",
                "env_steps",
                "runs",
                "checkpoint_every",
                "batched",
            ] {
                obj.remove(key);
            }
        }
        v
    }

    /// Applies `key.path=value` assignments (value parsed as JSON, else taken as a string).
    /// Assigning `episodes` or `env_steps` replaces the budget (the other key goes); both
    /// in one call are refused.
    pub fn with_overrides(&self, assignments: &[String]) -> Result<Self> {
        self.with_overrides_unrefused(assignments).map_err(refused)
    }

    fn with_overrides_unrefused(&self, assignments: &[String]) -> Result<Self> {
        let mut value = self.to_value();
        let budget_keys: Vec<&str> = assignments
            .iter()
            .filter_map(|a| a.split_once('=').map(|(k, _)| k))
            .filter(|k| matches!(*k, "episodes" | "env_steps"))
            .collect();
        if budget_keys.contains(&"episodes") && budget_keys.contains(&"env_steps") {
            bail!("episodes and env_steps: give one budget, not both");
        }
        if let (Some(key), Some(obj)) = (budget_keys.first(), value.as_object_mut()) {
            obj.remove(if *key == "episodes" {
                "env_steps"
            } else {
                "episodes"
            });
        }
        // Sections an assignment makes on the way (absent from the config).
        let made: Vec<String> = assignments
            .iter()
            .filter_map(|a| {
                a.split_once('=')?
                    .0
                    .split_once('.')
                    .map(|(s, _)| s.to_string())
            })
            .filter(|s| value.get(s).is_none_or(Value::is_null))
            .collect();
        for assignment in assignments {
            let (key, raw) = assignment
                .split_once('=')
                .with_context(|| format!("--set {assignment}: expected KEY=VALUE"))?;
            let parsed = match serde_json::from_str(raw) {
                Ok(v) => v,
                Err(e) if e.to_string().contains("number out of range") => {
                    bail!("--set {assignment}: {raw} is out of range for f64")
                }
                Err(_) => Value::String(raw.to_string()),
            };
            if let Some(kind) = key.strip_prefix("env.").filter(|k| ENV_KINDS.contains(k))
                && let Some(env) = value.get_mut("env").and_then(Value::as_object_mut)
            {
                // Naming another kind of env switches to it: the old kind's keys go.
                for other in ENV_KINDS {
                    env.remove(other);
                }
                if kind != "gymnasium" {
                    env.remove("kwargs");
                    env.remove("observation_keys");
                }
            }
            set_path(&mut value, key, parsed).with_context(|| format!("--set {assignment}"))?;
        }
        // A gridworld file named by an override is read now, relative to the working
        // directory (a file named in a config file is read relative to that file).
        resolve_env_file(&mut value, Path::new("."))?;
        let named = assignments
            .iter()
            .any(|a| a.split_once('=').is_some_and(|(k, _)| k == "name"));
        let mut config = Self::from_value(value).map_err(|e| {
            let msg = format!("{e:#}");
            match made
                .iter()
                .find(|s| msg.starts_with(&format!("{s}: missing field")))
            {
                Some(section) => anyhow::anyhow!(
                    "{msg}: the config has no {section} section, so --set made one with only the keys given; set that field too"
                ),
                None => e,
            }
        })?;
        // Another env makes another experiment: its name (and default directory) follow.
        if !named
            && config.env.label() != self.env.label()
            && let Some(name) = config.name_for_env()
        {
            config.name = name;
        }
        Ok(config)
    }

    /// "<env>-<algorithm>", as the shipped configs are named ("lunarlander-v3-ppo"): the
    /// env's label lower-cased, every run of other characters than letters, digits and `_`
    /// one `-` (a Gymnasium id's `/` and `:` included); `None` for a label with none.
    fn name_for_env(&self) -> Option<String> {
        let mut slug = String::new();
        for c in self.env.label().chars() {
            if c.is_ascii_alphanumeric() || c == '_' {
                slug.push(c.to_ascii_lowercase());
            } else if !slug.is_empty() && !slug.ends_with('-') {
                slug.push('-');
            }
        }
        let slug = slug.trim_end_matches('-');
        (!slug.is_empty()).then(|| format!("{slug}-{}", self.algorithm.as_str()))
    }

    /// The entropy coefficient of the episode that follows `episodes_done` episodes of
    /// `env_steps` env steps in all.
    pub fn entropy_coef_at(&self, episodes_done: usize, env_steps: u64) -> f64 {
        match (self.entropy_decay_episodes, self.entropy_decay_steps) {
            (Some(n), _) => self.entropy_coef * (1.0 - episodes_done as f64 / n as f64).max(0.0),
            (None, Some(n)) => self.entropy_coef * (1.0 - env_steps as f64 / n as f64).max(0.0),
            (None, None) => self.entropy_coef,
        }
    }

    /// How long each run trains (validation makes sure exactly one budget is given).
    pub fn budget(&self) -> Budget {
        match (self.episodes, self.env_steps) {
            (_, Some(n)) => Budget::EnvSteps(n),
            (Some(n), None) => Budget::Episodes(n),
            (None, None) => Budget::Episodes(0),
        }
    }

    /// The seed of run `run`: `seed + run`, refused where that overflows.
    pub fn run_seed(&self, run: usize) -> Result<u64> {
        self.seed.checked_add(run as u64).ok_or_else(|| {
            Refused(format!("seed: {} + run {run} overflows a u64", self.seed)).into()
        })
    }

    /// Whether the policy sees more than the env's current observation (a recurrent
    /// network, or stacked frames): its action is then not a function of one observation.
    pub fn has_memory(&self) -> bool {
        self.policy.recurrent.is_some() || self.env.stacks_frames()
    }

    /// The rollout settings of an a2c or ppo config (`None` for the other algorithms).
    pub fn rollout(&self) -> Option<RolloutSettings> {
        let ppo = match self.algorithm {
            Algorithm::Ppo => true,
            Algorithm::A2c => false,
            _ => return None,
        };
        let advantage = self.advantage.unwrap_or(AdvantageConfig {
            kind: if ppo {
                AdvantageKind::Gae
            } else {
                AdvantageKind::NStep
            },
            lambda: None,
        });
        Some(RolloutSettings {
            n_envs: self.n_envs,
            n_steps: self.n_steps.unwrap_or(if ppo { 128 } else { 5 }),
            lambda: match advantage.kind {
                AdvantageKind::Gae => advantage.lambda.unwrap_or(0.95),
                AdvantageKind::NStep => 1.0,
            },
            epochs: self.epochs.unwrap_or(if ppo { 4 } else { 1 }),
            minibatches: self.minibatches.unwrap_or(if ppo { 4 } else { 1 }),
            clip_range: ppo.then(|| self.clip_range.unwrap_or(0.2)),
            clip_range_value: self.clip_range_value,
            normalize_advantages: self.normalize_advantages.unwrap_or(ppo),
            normalize: self.normalize,
        })
    }

    /// Refuses rollout keys an algorithm does not use, and checks their values.
    fn validate_rollout(&self) -> Result<()> {
        if !(1..=MAX_ROLLOUT_ENVS).contains(&self.n_envs) {
            bail!("n_envs: {} is outside 1..={MAX_ROLLOUT_ENVS}", self.n_envs);
        }
        let Some(r) = self.rollout() else {
            let given = [
                ("n_steps", self.n_steps.is_some()),
                ("advantage", self.advantage.is_some()),
                ("normalize", !self.normalize.is_off()),
            ];
            if let Some((key, _)) = given.iter().find(|(_, g)| *g) {
                bail!(
                    "{key}: only for \"algorithm\": \"a2c\" or \"ppo\" (this config trains {})",
                    self.algorithm.as_str()
                );
            }
            return self.refuse_ppo_keys();
        };
        if self.algorithm != Algorithm::Ppo {
            self.refuse_ppo_keys()?;
        }
        if r.n_steps == 0 {
            bail!("n_steps: must be at least 1");
        }
        match r.n_steps.checked_mul(r.n_envs) {
            Some(rows) if rows <= MAX_ROLLOUT_STEPS => {}
            rows => bail!(
                "n_steps × n_envs: {} × {} = {} is above the limit {MAX_ROLLOUT_STEPS}",
                r.n_steps,
                r.n_envs,
                rows.map_or("more than 2^64".to_string(), |n| n.to_string())
            ),
        }
        if let Some(a) = self.advantage {
            match (a.kind, a.lambda) {
                (AdvantageKind::NStep, Some(_)) => {
                    bail!("advantage.lambda: only for \"kind\": \"gae\" (n-step is λ = 1)")
                }
                (AdvantageKind::Gae, Some(l)) if !(0.0..=1.0).contains(&l) => {
                    bail!("advantage.lambda: {l} is outside [0, 1]")
                }
                _ => {}
            }
        }
        if r.epochs == 0 || r.epochs > 1000 {
            bail!("epochs: {} is outside 1..=1000", r.epochs);
        }
        let batch = r.n_steps * r.n_envs;
        if r.minibatches == 0 || !batch.is_multiple_of(r.minibatches) {
            bail!(
                "minibatches: {} must divide the rollout's n_steps × n_envs = {batch}",
                r.minibatches
            );
        }
        let recurrent = self.policy.recurrent.is_some() || self.value.recurrent.is_some();
        if recurrent && !r.n_envs.is_multiple_of(r.minibatches) {
            bail!(
                "minibatches: recurrent networks learn from whole env sequences, so {} must divide n_envs = {}",
                r.minibatches,
                r.n_envs
            );
        }
        for (key, v) in [
            ("clip_range", r.clip_range),
            ("clip_range_value", r.clip_range_value),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v > 0.0)
            {
                bail!("{key}: {v} must be finite and > 0");
            }
        }
        Ok(())
    }

    /// Refuses (exit 2) networks and rollouts too large for an env of `obs_dim` observation
    /// values whose policy has `policy_outputs` outputs and whose actions have
    /// `action_values` values: every layer is counted, the input one included, and the
    /// rollout in bytes, all in checked arithmetic. Called once the env's shape is known,
    /// before anything is written.
    pub fn check_sizes(
        &self,
        obs_dim: usize,
        policy_outputs: usize,
        action_values: usize,
    ) -> Result<()> {
        for (name, net, outputs) in [
            ("policy", &self.policy, policy_outputs),
            ("value", &self.value, 1),
        ] {
            let mut widths = vec![obs_dim];
            // The layers before a recurrent cell, and the cell: input and hidden weights and
            // biases of every gate.
            let mut memory_weights = Some(0u64);
            if let Some(cell) = &net.recurrent {
                widths.extend(&cell.before);
                let gates: u64 = match cell.kind {
                    CellKind::Lstm => 4,
                    CellKind::Gru => 3,
                };
                let (d_in, h) = (
                    *widths.last().expect("the input width") as u64,
                    cell.hidden as u64,
                );
                memory_weights = network_weights(&widths).and_then(|before| {
                    d_in.checked_add(h)?
                        .checked_add(2)?
                        .checked_mul(h)?
                        .checked_mul(gates)?
                        .checked_add(before)
                });
                widths = vec![cell.hidden];
            }
            widths.extend(&net.hidden);
            widths.push(outputs);
            let weights = network_weights(&widths)
                .zip(memory_weights)
                .and_then(|(a, b)| a.checked_add(b));
            if weights.is_none_or(|w| w > MAX_NETWORK_WEIGHTS) {
                return Err(Refused(format!(
                    "{name}: layers of {widths:?} units (the env's {obs_dim} observation values in, {outputs} out) need {} weights, above the limit {MAX_NETWORK_WEIGHTS}",
                    weights.map_or("more than 2^64".to_string(), |n| n.to_string())
                ))
                .into());
            }
        }
        if let Some(r) = self.rollout() {
            let rows = r.n_steps.saturating_mul(r.n_envs);
            let bytes = rollout_bytes(rows, obs_dim, action_values);
            if bytes.is_none_or(|b| b > MAX_ROLLOUT_BYTES) {
                return Err(Refused(format!(
                    "n_steps × n_envs: a rollout of {} × {} transitions of {obs_dim} observation and {action_values} action values holds {} bytes, above the limit {MAX_ROLLOUT_BYTES}",
                    r.n_steps,
                    r.n_envs,
                    bytes.map_or("more than 2^64".to_string(), |n| n.to_string())
                ))
                .into());
            }
        }
        Ok(())
    }

    /// Refuses a key whose value would change nothing here: a textbook factor on an
    /// algorithm it is not of, an entropy schedule for an `entropy_coef` of 0.
    fn refuse_keys_that_change_nothing(&self) -> Result<()> {
        let a = self.algorithm;
        let unused = [
            (
                "textbook.reinforce_gamma_t",
                self.textbook.reinforce_gamma_t && a != Algorithm::Reinforce,
                "\"reinforce\"",
            ),
            (
                "textbook.actor_critic_discount_i",
                self.textbook.actor_critic_discount_i
                    && !matches!(a, Algorithm::ActorCritic | Algorithm::ActorCriticTraces),
                "\"actor-critic\" or \"actor-critic-traces\"",
            ),
        ];
        if let Some((key, _, only)) = unused.iter().find(|(_, given, _)| *given) {
            bail!(
                "{key}: only for \"algorithm\": {only}; this config trains {}, where it would change nothing",
                a.as_str()
            );
        }
        if self.entropy_coef == 0.0 {
            for (key, given) in [
                (
                    "entropy_decay_episodes",
                    self.entropy_decay_episodes.is_some(),
                ),
                ("entropy_decay_steps", self.entropy_decay_steps.is_some()),
            ] {
                if given {
                    bail!(
                        "{key}: decays entropy_coef, which is 0 here, so it would change nothing (give entropy_coef > 0, or drop {key})"
                    );
                }
            }
        }
        Ok(())
    }

    /// The PPO-only keys are refused for every other algorithm.
    fn refuse_ppo_keys(&self) -> Result<()> {
        let given = [
            ("epochs", self.epochs.is_some()),
            ("minibatches", self.minibatches.is_some()),
            ("clip_range", self.clip_range.is_some()),
            ("clip_range_value", self.clip_range_value.is_some()),
            (
                "normalize_advantages",
                self.normalize_advantages.is_some() && !self.algorithm.uses_rollouts(),
            ),
        ];
        if let Some((key, _)) = given.iter().find(|(_, g)| *g) {
            bail!(
                "{key}: only for \"algorithm\": \"ppo\" (this config trains {})",
                self.algorithm.as_str()
            );
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<()> {
        self.validate_rollout()?;
        self.refuse_keys_that_change_nothing()?;
        match (self.algorithm, self.traces) {
            (Algorithm::ActorCriticTraces, None) => bail!(
                "traces: actor-critic-traces needs {{\"lambda_actor\": λ, \"lambda_critic\": λ}}"
            ),
            (Algorithm::ActorCriticTraces, Some(t)) => {
                for (key, l) in [
                    ("lambda_actor", t.lambda_actor),
                    ("lambda_critic", t.lambda_critic),
                ] {
                    if !(0.0..=1.0).contains(&l) {
                        bail!("traces.{key}: {l} is outside [0, 1]");
                    }
                }
                if self.entropy_coef != 0.0 {
                    bail!(
                        "entropy_coef: actor-critic-traces has no entropy bonus (Sutton & Barto §13.6 traces ∇ln π only)"
                    );
                }
            }
            (_, Some(_)) => bail!(
                "traces: only for \"algorithm\": \"actor-critic-traces\" (this config trains {})",
                self.algorithm.as_str()
            ),
            (_, None) => {}
        }
        match (self.episodes, self.env_steps) {
            (Some(_), Some(_)) => bail!("episodes and env_steps: give one budget, not both"),
            (None, None) => bail!("a budget is missing: give `episodes` or `env_steps`"),
            (Some(0), None) => bail!("episodes: must be at least 1"),
            (None, Some(0)) => bail!("env_steps: must be at least 1"),
            (Some(n), None) if n > MAX_EPISODES => {
                bail!("episodes: {n} is above the limit {MAX_EPISODES}")
            }
            (None, Some(n)) if n > MAX_ENV_STEPS => {
                bail!("env_steps: {n} is above the limit {MAX_ENV_STEPS}")
            }
            _ => {}
        }
        if self.runs > MAX_RUNS {
            bail!("runs: {} is above the limit {MAX_RUNS}", self.runs);
        }
        let last_run = self.runs.max(1) as u64 - 1;
        if self.seed.checked_add(last_run).is_none() {
            bail!(
                "seed: {} + {} runs overflows a u64 (use a seed of at most {})",
                self.seed,
                self.runs,
                u64::MAX - last_run
            );
        }
        if self.name.trim().is_empty() {
            bail!("name: must not be empty");
        }
        if self.name.contains(['/', '\\', '\0']) {
            bail!("name: must not contain a path separator");
        }
        // The default output directory is checkpoints/<name>: `.` or `..` would be another's.
        if matches!(self.name.trim(), "." | "..") {
            bail!("name: {:?} is not a plain file name", self.name);
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            bail!("gamma: {} is outside (0, 1]", self.gamma);
        }
        if self.runs == 0 {
            bail!("runs: must be at least 1");
        }
        for (name, net) in [("policy", &self.policy), ("value", &self.value)] {
            net.validate_distribution(name)?;
            if let Some(cell) = &net.recurrent {
                cell.validate(name)?;
                if let Some(&w) = cell
                    .before
                    .iter()
                    .chain([&cell.hidden])
                    .find(|&&w| w > MAX_LAYER_UNITS)
                {
                    bail!("{name}.recurrent: {w} units is above the limit {MAX_LAYER_UNITS}");
                }
                if self.rollout().is_none() {
                    bail!(
                        "{name}.recurrent: recurrent networks train with \"algorithm\": \"a2c\" or \"ppo\" (this config trains {})",
                        self.algorithm.as_str()
                    );
                }
            }
            let s = net.output_init_scale;
            if !(s.is_finite() && s > 0.0) {
                bail!("{name}.output_init_scale: {s} must be positive and finite");
            }
            if !net.output_init_bias.is_finite() {
                bail!("{name}.output_init_bias: must be finite");
            }
        }
        if self.checkpoint_every == 0 {
            bail!("checkpoint_every: must be at least 1");
        }
        if !(self.entropy_coef.is_finite() && self.entropy_coef >= 0.0) {
            bail!(
                "entropy_coef: {} must be finite and >= 0",
                self.entropy_coef
            );
        }
        if self.entropy_decay_episodes == Some(0) {
            bail!("entropy_decay_episodes: must be at least 1");
        }
        if self.entropy_decay_steps == Some(0) {
            bail!("entropy_decay_steps: must be at least 1");
        }
        if self.entropy_decay_episodes.is_some() && self.entropy_decay_steps.is_some() {
            bail!("entropy_decay_episodes and entropy_decay_steps: give one, not both");
        }
        for (name, net) in [("policy", &self.policy), ("value", &self.value)] {
            if let Some(i) = net.hidden.iter().position(|&h| h == 0) {
                bail!("{name}.hidden[{i}]: a layer needs at least one unit");
            }
            if let Some(i) = net.hidden.iter().position(|&h| h > MAX_LAYER_UNITS) {
                bail!(
                    "{name}.hidden[{i}]: {} units is above the limit {MAX_LAYER_UNITS}",
                    net.hidden[i]
                );
            }
            let weights = net
                .hidden
                .windows(2)
                .try_fold(0usize, |sum, w| w[0].checked_mul(w[1])?.checked_add(sum));
            if weights.is_none_or(|w| w > MAX_HIDDEN_WEIGHTS) {
                bail!(
                    "{name}.hidden: {} weights between hidden layers is above the limit {MAX_HIDDEN_WEIGHTS}",
                    weights.map_or("more than 2^64".to_string(), |n| n.to_string())
                );
            }
        }
        for (name, opt) in [
            ("actor_optimizer", &self.actor_optimizer),
            ("critic_optimizer", &self.critic_optimizer),
        ] {
            if !(opt.lr.is_finite() && opt.lr > 0.0) {
                bail!("{name}.lr: {} must be finite and > 0", opt.lr);
            }
            for (field, beta) in [("beta1", opt.beta1), ("beta2", opt.beta2)] {
                if !(0.0..1.0).contains(&beta) {
                    bail!("{name}.{field}: {beta} is outside [0, 1)");
                }
            }
            if !(opt.epsilon.is_finite() && opt.epsilon > 0.0) {
                bail!("{name}.epsilon: {} must be finite and > 0", opt.epsilon);
            }
            if let Some(c) = opt.max_grad_norm
                && !(c.is_finite() && c > 0.0)
            {
                bail!("{name}.max_grad_norm: {c} must be finite and > 0");
            }
            if opt.lr_warmup_episodes == Some(0) {
                bail!("{name}.lr_warmup_episodes: must be at least 1");
            }
            if opt.lr_decay_episodes == Some(0) {
                bail!("{name}.lr_decay_episodes: must be at least 1");
            }
            if opt.lr_warmup_steps == Some(0) {
                bail!("{name}.lr_warmup_steps: must be at least 1");
            }
            if opt.lr_decay_steps == Some(0) {
                bail!("{name}.lr_decay_steps: must be at least 1");
            }
            for (episodes, steps, what) in [
                (
                    opt.lr_decay_episodes.is_some(),
                    opt.lr_decay_steps.is_some(),
                    "lr_decay",
                ),
                (
                    opt.lr_warmup_episodes.is_some(),
                    opt.lr_warmup_steps.is_some(),
                    "lr_warmup",
                ),
            ] {
                if episodes && steps {
                    bail!("{name}.{what}_episodes and {name}.{what}_steps: give one, not both");
                }
            }
            let decays = opt.lr_decay_episodes.is_some() || opt.lr_decay_steps.is_some();
            match (opt.lr_end, decays) {
                (Some(end), _) if !(end.is_finite() && end >= 0.0) => {
                    bail!("{name}.lr_end: {end} must be finite and >= 0")
                }
                (Some(_), false) => bail!(
                    "{name}.lr_end: needs {name}.lr_decay_episodes (or {name}.lr_decay_steps)"
                ),
                _ => {}
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod size_tests {
    use super::*;

    /// Every product of the size limits is checked: a layer's weights, their sum, a
    /// rollout's values and its bytes.
    #[test]
    fn size_products_that_overflow_are_none() {
        assert_eq!(network_weights(&[4, 16, 2]), Some(4 * 16 + 16 + 16 * 2 + 2));
        assert_eq!(network_weights(&[usize::MAX, 2]), None, "a layer's product");
        assert_eq!(network_weights(&[1 << 32, 1 << 32]), None, "past u64");
        let big = u32::MAX as usize;
        assert!(network_weights(&[big, big]).is_some());
        assert_eq!(network_weights(&[big, big, big]), None, "the sum");
        assert_eq!(rollout_bytes(10, 3, 1), Some(160));
        assert_eq!(rollout_bytes(usize::MAX, 2, 0), None, "rows × values");
        assert_eq!(rollout_bytes(1 << 40, 1 << 22, 0), None, "× 4 bytes");
        assert_eq!(
            rollout_bytes(1, usize::MAX, usize::MAX),
            None,
            "obs + action values"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"{
        "name": "t", "env": {"name": "cat-monsters"}, "algorithm": "reinforce",
        "gamma": 0.925, "episodes": 10,
        "policy": {"hidden": [8]}, "value": {"hidden": [8]},
        "actor_optimizer": {"kind": "adam", "lr": 1e-3},
        "critic_optimizer": {"kind": "sgd", "lr": 1e-2}
    }"#;

    /// A config whose env an override changes is named after its new env (it is another
    /// experiment, whose directory and legends must not carry the old env's name), unless
    /// `name` is set too; an option of the same env keeps the name.
    #[test]
    fn an_override_of_the_env_renames_the_config() {
        let base = Config::from_json_str(MINIMAL).unwrap();
        let name = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            base.with_overrides(&sets).unwrap().name
        };
        assert_eq!(name(&["env.name=\"acrobot\""]), "acrobot-reinforce");
        assert_eq!(
            name(&[
                r#"env={"gymnasium": "my_envs:MinAtar/Breakout-v1"}"#,
                "algorithm=a2c"
            ]),
            "my_envs-minatar-breakout-v1-a2c"
        );
        assert_eq!(
            name(&["env.gymnasium=LunarLander-v3"]),
            "lunarlander-v3-reinforce"
        );
        assert_eq!(name(&["env.name=\"acrobot\"", "name=mine"]), "mine");
        assert_eq!(name(&["env.max_episode_steps=50"]), "t");
        assert_eq!(name(&["gamma=0.9"]), "t");
    }

    /// The scale multiplies every observation of the env, and a wrong length or a zero
    /// factor is refused.
    #[test]
    fn observation_scale_rescales_every_observation() {
        let base = Config::from_json_str(MINIMAL)
            .unwrap()
            .with_overrides(&["env.name=\"acrobot\"".into()])
            .unwrap();
        let scale = [1.0, 2.0, 1.0, 1.0, 0.5, 0.25];
        let scaled = base
            .with_overrides(&[format!("env.observation_scale={scale:?}")])
            .unwrap();
        let (mut plain_env, mut scaled_env) =
            (base.env.make().unwrap(), scaled.env.make().unwrap());
        let mut rngs = (crate::rng::stream(3, 0), crate::rng::stream(3, 0));
        let check = |a: &[f32], b: &[f32]| {
            for ((x, y), s) in a.iter().zip(b).zip(scale) {
                assert_eq!(x * s as f32, *y);
            }
        };
        check(
            &plain_env.reset(&mut rngs.0).unwrap(),
            &scaled_env.reset(&mut rngs.1).unwrap(),
        );
        for a in [0, 2, 1, 2] {
            let (p, q) = (plain_env.step(a).unwrap(), scaled_env.step(a).unwrap());
            check(&p.observation, &q.observation);
            assert_eq!(p.reward, q.reward);
        }
        let short = base
            .with_overrides(&["env.observation_scale=[1, 2]".into()])
            .unwrap();
        let err = short.env.make().err().unwrap().to_string();
        assert!(err.contains("2 factors for observations of 6"), "{err}");
        assert!(
            base.with_overrides(&["env.observation_scale=[1,1,1,1,0,1]".into()])
                .is_err()
        );
    }

    /// `env.goal_velocity` reaches MountainCar (a car that must be faster at the flag
    /// finishes later), and is refused for any other env.
    #[test]
    fn goal_velocity_is_mountaincars_option() {
        let base = Config::from_json_str(MINIMAL)
            .unwrap()
            .with_overrides(&["env.name=\"mountaincar\"".into()])
            .unwrap();
        let strict = base
            .with_overrides(&["env.goal_velocity=0.05".into()])
            .unwrap();
        assert_eq!(strict.env.options().goal_velocity, Some(0.05));
        // Steps until the episode ends when pushing in the direction of the velocity (which
        // reaches the flag in ~120 steps), and whether it terminated.
        let pumped = |config: &Config| {
            let mut env = config.env.make().unwrap();
            let mut obs = env.reset(&mut crate::rng::stream(1, 20)).unwrap();
            for t in 1.. {
                let step = env.step(if obs[1] >= 0.0 { 2 } else { 0 }).unwrap();
                if step.terminated || step.truncated {
                    return (t, step.terminated);
                }
                obs = step.observation;
            }
            unreachable!()
        };
        let (fast, slow) = (pumped(&base), pumped(&strict));
        assert!(fast.1 && fast.0 < slow.0, "{fast:?} {slow:?}");
        let err = strict
            .with_overrides(&["env.name=\"cartpole\"".into()])
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("env.goal_velocity") && err.contains("only for \"name\": \"mountaincar\""),
            "{err}"
        );
    }

    /// `env.g` reaches Pendulum and is refused for any other env (and when not finite);
    /// `env.goal_velocity` also reaches MountainCarContinuous.
    #[test]
    fn g_is_pendulums_option() {
        let base = Config::from_json_str(MINIMAL)
            .unwrap()
            .with_overrides(&["env.name=\"pendulum\"".into()])
            .unwrap();
        let light = base.with_overrides(&["env.g=1.5".into()]).unwrap();
        assert_eq!(light.env.options().g, Some(1.5));
        // From the same start, without torque, weaker gravity changes θ̇ less.
        let speed_change = |config: &Config| {
            let mut env = config.env.make().unwrap();
            let start = env.reset(&mut crate::rng::stream(1, 20)).unwrap();
            (env.step_box(&[0.0]).unwrap().observation[2] - start[2]).abs()
        };
        assert!(speed_change(&light) < speed_change(&base));
        let err = light
            .with_overrides(&["env.name=\"cartpole\"".into()])
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("env.g") && err.contains("only for \"name\": \"pendulum\""),
            "{err}"
        );
        let mcc = Config::from_json_str(MINIMAL)
            .unwrap()
            .with_overrides(&[
                "env.name=\"mountaincar-continuous\"".into(),
                "env.goal_velocity=0.05".into(),
            ])
            .unwrap();
        assert_eq!(mcc.env.options().goal_velocity, Some(0.05));
        mcc.env.make().unwrap();
    }

    #[test]
    fn entropy_bonus_anneals_linearly_to_zero() {
        let c = Config::from_json_str(MINIMAL)
            .unwrap()
            .with_overrides(&["entropy_coef=0.3".into()])
            .unwrap();
        assert_eq!(c.entropy_coef_at(0, 0), 0.3);
        assert_eq!(c.entropy_coef_at(5000, 0), 0.3, "constant without a decay");
        let c = c
            .with_overrides(&["entropy_decay_episodes=100".into()])
            .unwrap();
        assert_eq!(c.entropy_coef_at(0, 0), 0.3);
        assert!((c.entropy_coef_at(25, 0) - 0.225).abs() < 1e-12);
        assert_eq!(c.entropy_coef_at(100, 0), 0.0);
        assert_eq!(c.entropy_coef_at(150, 0), 0.0);
        let err = c
            .with_overrides(&["entropy_decay_episodes=0".into()])
            .unwrap_err();
        assert!(format!("{err:#}").contains("entropy_decay_episodes"));
    }

    #[test]
    fn learning_rates_anneal_linearly_to_their_end() {
        let c = Config::from_json_str(MINIMAL).unwrap();
        assert_eq!(
            c.actor_optimizer.lr_at(10_000, 0),
            1e-3,
            "constant without a decay"
        );
        let c = c
            .with_overrides(&[
                "actor_optimizer.lr_decay_episodes=100".into(),
                "critic_optimizer.lr_decay_episodes=10".into(),
                "critic_optimizer.lr_end=1e-3".into(),
            ])
            .unwrap();
        let (a, v) = (&c.actor_optimizer, &c.critic_optimizer);
        let w = OptimizerConfig {
            lr_warmup_episodes: Some(4),
            ..a.clone()
        };
        assert_eq!(
            w.lr_at(0, 0),
            0.0,
            "the first episode only trains the other network"
        );
        assert_eq!(w.lr_at(2, 0), a.lr_at(2, 0) * 0.5);
        assert_eq!(w.lr_at(4, 0), a.lr_at(4, 0));
        assert_eq!(a.lr_at(0, 0), 1e-3);
        assert!((a.lr_at(25, 0) - 0.75e-3).abs() < 1e-15);
        assert_eq!(a.lr_at(100, 0), 0.0, "to 0 by default");
        assert_eq!(a.lr_at(500, 0), 0.0);
        assert!((v.lr_at(5, 0) - 5.5e-3).abs() < 1e-15);
        assert_eq!(v.lr_at(10, 0), 1e-3);
        for (bad, what) in [
            ("actor_optimizer.lr_decay_episodes=0", "lr_decay_episodes"),
            ("actor_optimizer.lr_end=-1", "lr_end"),
        ] {
            let err = c.with_overrides(&[bad.into()]).unwrap_err();
            assert!(format!("{err:#}").contains(what), "{err:#}");
        }
        let err = Config::from_json_str(MINIMAL)
            .unwrap()
            .with_overrides(&["actor_optimizer.lr_end=1e-4".into()])
            .unwrap_err();
        assert!(format!("{err:#}").contains("needs actor_optimizer.lr_decay_episodes"));
    }

    /// The step forms follow the env steps, not the episodes; unset, nothing changes.
    #[test]
    fn step_schedules_follow_env_steps() {
        let c = Config::from_json_str(MINIMAL).unwrap();
        assert_eq!(c.budget(), Budget::Episodes(10));
        let s = c
            .with_overrides(&[
                "env_steps=5000".into(),
                "actor_optimizer.lr_decay_steps=1000".into(),
                "critic_optimizer.lr_warmup_steps=100".into(),
                "entropy_coef=0.2".into(),
                "entropy_decay_steps=400".into(),
            ])
            .unwrap();
        assert_eq!(s.budget(), Budget::EnvSteps(5000));
        assert_eq!(s.episodes, None, "a step budget replaces the episodes");
        assert!(s.budget().reached(1, 5000) && !s.budget().reached(99, 4999));
        let (a, v) = (&s.actor_optimizer, &s.critic_optimizer);
        assert_eq!(a.lr_at(900, 0), 1e-3);
        assert!((a.lr_at(0, 250) - 0.75e-3).abs() < 1e-15);
        assert_eq!(a.lr_at(0, 2000), 0.0);
        assert_eq!(v.lr_at(7, 0), 0.0);
        assert_eq!(v.lr_at(0, 50), 1e-2 * 0.5);
        assert_eq!(v.lr_at(0, 100), 1e-2);
        assert_eq!(s.entropy_coef_at(50, 100), 0.2 * 0.75);
        assert_eq!(s.entropy_coef_at(0, 400), 0.0);
        let back = s.with_overrides(&["episodes=7".into()]).unwrap();
        assert_eq!(back.budget(), Budget::Episodes(7));
    }

    /// `max_grad_norm` is unset by default (and then not written), and must be finite and
    /// > 0: a one-line error naming the key otherwise.
    #[test]
    fn max_grad_norm_is_positive_and_finite() {
        let c = Config::from_json_str(MINIMAL).unwrap();
        assert_eq!(c.actor_optimizer.max_grad_norm, None);
        assert!(!c.to_value().to_string().contains("max_grad_norm"));
        let d = c
            .with_overrides(&["critic_optimizer.max_grad_norm=0.5".into()])
            .unwrap();
        assert_eq!(d.critic_optimizer.max_grad_norm, Some(0.5));
        for (bad, key) in [
            (
                "actor_optimizer.max_grad_norm=0",
                "actor_optimizer.max_grad_norm",
            ),
            (
                "critic_optimizer.max_grad_norm=-1",
                "critic_optimizer.max_grad_norm",
            ),
        ] {
            let err = format!("{:#}", c.with_overrides(&[bad.into()]).unwrap_err());
            assert!(
                err.contains(key) && err.contains("must be finite and > 0"),
                "{err}"
            );
            assert_eq!(err.lines().count(), 1, "{err}");
        }
        let mut e = c.clone();
        e.actor_optimizer.max_grad_norm = Some(f64::INFINITY);
        let err = e.validate().unwrap_err().to_string();
        assert!(err.contains("actor_optimizer.max_grad_norm: inf"), "{err}");
    }

    #[test]
    fn minimal_config_gets_defaults() {
        let c = Config::from_json_str(MINIMAL).unwrap();
        assert_eq!(c.runs, 5);
        assert_eq!(c.actor_optimizer.epsilon, 1e-8);
        assert_eq!(c.device, DeviceKind::Ndarray);
        assert!(!c.textbook.reinforce_gamma_t);
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let text = MINIMAL.replace("\"gamma\"", "\"gama\": 1, \"gamma\"");
        let err = Config::from_json_str(&text).unwrap_err().to_string();
        assert!(err.contains("unknown field `gama`"), "{err}");
    }

    #[test]
    fn overrides_apply_and_are_checked() {
        let c = Config::from_json_str(MINIMAL).unwrap();
        let d = c
            .with_overrides(&[
                "actor_optimizer.lr=0.5".into(),
                "policy.hidden=[4,4]".into(),
            ])
            .unwrap();
        assert_eq!(d.actor_optimizer.lr, 0.5);
        assert_eq!(d.policy.hidden, vec![4, 4]);
        assert!(c.with_overrides(&["actor_optimizer.lrr=1".into()]).is_err());
        assert!(c.with_overrides(&["nope.lr=1".into()]).is_err());
        assert!(c.with_overrides(&["gamma=1.5".into()]).is_err());
    }

    /// `--set` switches the env to any kind, from any kind: a built-in, a gridworld file
    /// (read relative to the working directory), an inline grid, a Gymnasium id.
    #[test]
    fn set_reaches_into_a_section_left_at_its_default() {
        let ppo = Config::load(Path::new("configs/tuned/cartpole-ppo.json")).unwrap();
        assert!(ppo.to_value().get("normalize").is_none());
        let on = ppo
            .with_overrides(&["normalize.observations=true".into()])
            .unwrap();
        assert!(on.normalize.observations && !on.normalize.rewards);
        for (typo, says) in [
            ("normalise.observations=true", "unknown field `normalise`"),
            ("normalize.observation=true", "unknown field `observation`"),
            ("gamma.x=1", "gamma is not an object"),
        ] {
            let err = format!("{:#}", ppo.with_overrides(&[typo.into()]).unwrap_err());
            assert!(err.contains(says), "{typo}: {err}");
        }
    }

    #[test]
    fn set_switches_the_env_to_every_kind() {
        let is_grid = |c: &Config| matches!(c.env.source(), EnvSource::Grid { .. });
        let cartpole = Config::load(Path::new("configs/cartpole-reinforce.json")).unwrap();
        let grid = cartpole
            .with_overrides(&["env.file=configs/envs/cat-monsters.json".into()])
            .unwrap();
        assert!(is_grid(&grid));
        assert_eq!(grid.env.label(), "cat-monsters");
        let whole = cartpole
            .with_overrides(&[r#"env={"file": "configs/envs/cliffwalking.json"}"#.into()])
            .unwrap();
        assert!(is_grid(&whole), "{:?}", whole.env);
        let back = grid.with_overrides(&["env.name=acrobot".into()]).unwrap();
        assert_eq!(back.env.source(), &EnvSource::Named("acrobot".into()));
        let gym = grid
            .with_overrides(&["env.gymnasium=CartPole-v1".into()])
            .unwrap();
        assert_eq!(
            gym.env.source(),
            &EnvSource::Gymnasium {
                id: "CartPole-v1".into(),
                kwargs: None,
                keys: None
            }
        );
        let off_gym = gym
            .with_overrides(&["env.kwargs={\"sutton_barto_reward\": true}".into()])
            .unwrap()
            .with_overrides(&["env.name=cartpole".into()])
            .unwrap();
        assert_eq!(
            off_gym.env.source(),
            &EnvSource::Named("cartpole".into()),
            "kwargs go with the Gymnasium env"
        );
        // Other env keys are overrides of the env in place.
        let capped = grid
            .with_overrides(&["env.max_episode_steps=50".into()])
            .unwrap();
        assert_eq!(capped.env.source(), grid.env.source());
        let err = cartpole
            .with_overrides(&["env.file=no-such-gridworld.json".into()])
            .unwrap_err();
        assert!(
            format!("{err:#}").contains("cannot read gridworld file"),
            "{err:#}"
        );
    }
}
