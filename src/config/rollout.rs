//! The rollout sections of a2c and ppo configs (`advantage`, `normalize`) and the settings
//! they resolve to.

use serde::{Deserialize, Serialize};

/// How a rollout's advantages are estimated (`"advantage"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdvantageConfig {
    pub kind: AdvantageKind,
    /// GAE's λ (`kind: "gae"` only; default 0.95).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lambda: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AdvantageKind {
    /// Generalised advantage estimation, GAE(λ).
    Gae,
    /// The n-step return to the end of the rollout minus v̂(S_t) (GAE with λ = 1).
    NStep,
}

/// Running normalisation (`"normalize"`, see `normalize.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormalizeConfig {
    #[serde(default)]
    pub observations: bool,
    #[serde(default)]
    pub rewards: bool,
}

impl NormalizeConfig {
    pub fn is_off(&self) -> bool {
        *self == Self::default()
    }
}

/// The rollout settings of an a2c or ppo config, with the defaults filled in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RolloutSettings {
    pub n_envs: usize,
    pub n_steps: usize,
    /// GAE's λ (1 for n-step returns).
    pub lambda: f64,
    pub epochs: usize,
    pub minibatches: usize,
    /// PPO's ε (`None`: A2C, no ratio).
    pub clip_range: Option<f64>,
    pub clip_range_value: Option<f64>,
    pub normalize_advantages: bool,
    pub normalize: NormalizeConfig,
}
