//! The algorithms: each is an [`Update`](batch::Update) on one rollout driver
//! ([`rollout`]), which steps R runs × N envs in lockstep and hands the update what it
//! collected ([`batch`]) — SB3's split of `collect_rollouts` from `train`, with every
//! algorithm written once over R runs and N envs, as CleanRL writes PPO once over
//! `num_envs`:
//! - [`reinforce`]: REINFORCE with baseline (Sutton & Barto §13.4), an update per N
//!   finished episodes;
//! - [`actor_critic`]: one-step actor-critic (§13.5) and its form with eligibility traces
//!   (§13.6), an update per step of the N envs;
//! - [`a2c`] and [`ppo`]: an update per rollout of `n_steps` × N, on the advantages of
//!   [`advantage`] ([`minibatch`]: what their updates share).
//!
//! The learner of R runs ([`learner`]), the policies' distributions ([`distribution`]).

pub mod a2c;
pub mod actor_critic;
pub mod advantage;
pub mod batch;
pub mod distribution;
pub mod learner;
pub mod minibatch;
pub mod ppo;
pub mod reinforce;
pub mod rollout;
pub mod settings;

pub use crate::nets::{tensor1, tensor2, tensor3, to_host};
pub use distribution::{
    entropy, entropy_upstream, greedy_action, log_softmax_at, log_softmax_backward,
    log_softmax_host, sample_action, softmax_host,
};
pub use learner::{
    Agent, Cohort, CohortInference, EditGradients, InferencePolicy, optimizer, optimizer_rule,
};
pub use rollout::EpisodeResult;
pub use settings::AgentSettings;

use crate::config::{Algorithm, Config};
use batch::Update;

/// The update of `config`'s algorithm, with its settings resolved from the config.
pub fn update_of(config: &Config) -> Box<dyn Update> {
    match config.algorithm {
        Algorithm::Reinforce => Box::new(reinforce::Reinforce),
        Algorithm::ActorCritic | Algorithm::ActorCriticTraces => {
            Box::new(actor_critic::ActorCritic::default())
        }
        Algorithm::A2c | Algorithm::Ppo => {
            let settings = config.rollout().expect("a2c and ppo have rollout settings");
            match config.algorithm {
                Algorithm::Ppo => Box::new(ppo::Ppo(settings)),
                _ => Box::new(a2c::A2c(settings)),
            }
        }
    }
}
