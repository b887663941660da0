//! The `actor_optimizer` and `critic_optimizer` sections.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OptimizerKind {
    Adam,
    Sgd,
}

fn default_beta1() -> f64 {
    0.9
}
fn default_beta2() -> f64 {
    0.999
}
/// PyTorch's default (Burn's own default is 1e-5).
fn default_epsilon() -> f64 {
    1e-8
}

/// One network's optimiser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimizerConfig {
    pub kind: OptimizerKind,
    /// Learning rate (α_θ for the actor, α_w for the critic).
    pub lr: f64,
    /// Adam's β1 (ignored by SGD).
    #[serde(default = "default_beta1")]
    pub beta1: f64,
    /// Adam's β2 (ignored by SGD).
    #[serde(default = "default_beta2")]
    pub beta2: f64,
    /// Adam's ε, PyTorch-compatible default 1e-8 (ignored by SGD).
    #[serde(default = "default_epsilon")]
    pub epsilon: f64,
    /// Anneal the learning rate linearly from `lr` to `lr_end` over this many episodes
    /// (CleanRL's `anneal_lr`, per episode): big steps while learning, small ones once the
    /// policy is good, so that late noisy updates cannot undo it; unset = constant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_decay_episodes: Option<usize>,
    /// The learning rate reached after `lr_decay_episodes` (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_end: Option<f64>,
    /// Ramp the learning rate up linearly from 0 over the first this many episodes (0 in the
    /// first): for the actor, a critic warm-up — while v̂ ≈ 0, δ ≈ r on every step, and
    /// Adam turns a constant-sign gradient into full-size steps that can make the policy
    /// deterministic within one episode. Unset = no ramp.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_warmup_episodes: Option<usize>,
    /// `lr_decay_episodes` over env steps: the decay reaches `lr_end` after this many env
    /// steps (counted when an episode starts: an episode keeps the rate it started with).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_decay_steps: Option<u64>,
    /// `lr_warmup_episodes` over env steps (the env steps done when an episode starts).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_warmup_steps: Option<u64>,
    /// Clip this network's gradient to a global L2 norm of at most this before each step, as
    /// PyTorch's `clip_grad_norm_` (factor min(1, c/(‖g‖ + 1e-6)), per run): one bound per
    /// optimiser, since each network takes its own step (SB3 and CleanRL clip the one
    /// gradient of their joint loss); unset = no clipping.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_grad_norm: Option<f64>,
}

impl OptimizerConfig {
    /// The learning rate of the episode that follows `episodes_done` episodes of
    /// `env_steps` env steps in all.
    pub fn lr_at(&self, episodes_done: usize, env_steps: u64) -> f64 {
        let decay = match (self.lr_decay_episodes, self.lr_decay_steps) {
            (Some(n), _) => Some((episodes_done as f64 / n as f64).min(1.0)),
            (None, Some(n)) => Some((env_steps as f64 / n as f64).min(1.0)),
            (None, None) => None,
        };
        let lr = match decay {
            Some(progress) => {
                let end = self.lr_end.unwrap_or(0.0);
                self.lr * (1.0 - progress) + end * progress
            }
            None => self.lr,
        };
        match (self.lr_warmup_episodes, self.lr_warmup_steps) {
            (Some(n), _) if episodes_done < n => lr * (episodes_done as f64 / n as f64),
            (None, Some(n)) if env_steps < n => lr * (env_steps as f64 / n as f64),
            _ => lr,
        }
    }
}
