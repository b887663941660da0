//! The settings an update reads of each run, resolved from its config at each update (its
//! learning rates and entropy bonus follow their schedules).

use crate::config::{Algorithm, Config, TextbookConfig};

/// Hyperparameters an update reads (copied from the config so the algorithms need nothing
/// else).
#[derive(Debug, Clone, Copy)]
pub struct AgentSettings {
    pub algorithm: Algorithm,
    pub gamma: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub textbook: TextbookConfig,
    pub entropy_coef: f64,
    /// actor-critic-traces: (λ_θ, λ_w).
    pub traces: Option<(f64, f64)>,
}

impl AgentSettings {
    /// The settings of the episode that follows `episodes_done` episodes of `env_steps` env
    /// steps in all (learning rates and entropy bonus follow their schedules).
    pub fn for_episode(config: &Config, episodes_done: usize, env_steps: u64) -> Self {
        Self {
            algorithm: config.algorithm,
            gamma: config.gamma,
            actor_lr: config.actor_optimizer.lr_at(episodes_done, env_steps),
            critic_lr: config.critic_optimizer.lr_at(episodes_done, env_steps),
            textbook: config.textbook,
            entropy_coef: config.entropy_coef_at(episodes_done, env_steps),
            traces: config.traces.map(|t| (t.lambda_actor, t.lambda_critic)),
        }
    }
}
