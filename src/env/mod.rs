//! Episodic environments with a Gymnasium-style interface.
//!
//! Every environment owns its time limit: `truncated` is set on the step that reaches the
//! cap (and on every later step), exactly as Gymnasium's `TimeLimit` wrapper does, and is
//! independent of `terminated`, which marks a terminal state of the MDP. The learners
//! bootstrap on truncation and not on termination.

mod acrobot;
mod cartpole;
pub mod cat_monsters;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use cat_monsters::{CatMonsters, GridAction, GridModel};

use rand::Rng;
use std::fmt;

/// What one call to [`Env::step`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation of the next state (float32, as Gymnasium returns it).
    pub observation: Vec<f32>,
    /// The reward of the transition.
    pub reward: f64,
    /// The next state is terminal in the MDP (no bootstrapping from it).
    pub terminated: bool,
    /// The time limit was reached (the state is not terminal: bootstrap from it).
    pub truncated: bool,
}

/// An action outside `0..num_actions()`: returned by [`Env::step`] instead of panicking,
/// so that a caller (the CLI, a policy with the wrong output size) gets a clear error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InvalidAction {
    pub action: usize,
    pub num_actions: usize,
}

impl fmt::Display for InvalidAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "invalid action {} (the environment has actions 0..{})",
            self.action, self.num_actions
        )
    }
}

impl std::error::Error for InvalidAction {}

/// A Gymnasium-style episodic environment.
///
/// `reset` takes the caller's RNG (a trait object, so that `Box<dyn Env>` works): the
/// initial state — and for stochastic environments the seed of the transition noise — is
/// drawn from it, so one seeded RNG per run makes the whole run reproducible.
pub trait Env: Send {
    /// Length of the observation vector.
    fn observation_dim(&self) -> usize;
    /// Number of discrete actions.
    fn num_actions(&self) -> usize;
    /// Starts a new episode (step counter back to 0) and returns its first observation.
    fn reset(&mut self, rng: &mut dyn Rng) -> Vec<f32>;
    /// Applies `action`; an action outside `0..num_actions()` is an [`InvalidAction`] error
    /// and leaves the environment unchanged.
    fn step(&mut self, action: usize) -> Result<Step, InvalidAction>;
    /// The step cap after which episodes are truncated.
    fn max_episode_steps(&self) -> usize;
}

/// Options an environment can be built with (from a config's `env` section).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EnvOptions {
    /// Override of the step cap (CartPole/Acrobot: 500, Cat-vs-Monsters: 1000).
    pub max_episode_steps: Option<usize>,
}

/// Names accepted by [`make`], in the order they are listed in error messages.
pub const ENV_NAMES: [&str; 3] = ["cartpole", "acrobot", "cat-monsters"];

/// An unknown environment name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownEnv(pub String);

impl fmt::Display for UnknownEnv {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown environment \"{}\" (valid: {})",
            self.0,
            ENV_NAMES.join(", ")
        )
    }
}

impl std::error::Error for UnknownEnv {}

/// Builds an environment by name: `"cartpole"`, `"acrobot"` or `"cat-monsters"`.
pub fn make(name: &str, options: EnvOptions) -> Result<Box<dyn Env>, UnknownEnv> {
    let cap = options.max_episode_steps;
    Ok(match name {
        "cartpole" => Box::new(
            CartPole::new().with_max_episode_steps(cap.unwrap_or(CartPole::MAX_EPISODE_STEPS)),
        ),
        "acrobot" => Box::new(
            Acrobot::new().with_max_episode_steps(cap.unwrap_or(Acrobot::MAX_EPISODE_STEPS)),
        ),
        "cat-monsters" => Box::new(
            CatMonsters::new()
                .with_max_episode_steps(cap.unwrap_or(CatMonsters::MAX_EPISODE_STEPS)),
        ),
        other => return Err(UnknownEnv(other.to_string())),
    })
}

/// Gymnasium's `TimeLimit`: counts steps since reset and reports truncation from the cap on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct TimeLimit {
    pub elapsed: usize,
    pub max: usize,
}

impl TimeLimit {
    pub fn new(max: usize) -> Self {
        Self { elapsed: 0, max }
    }

    /// Counts one step and says whether the episode is truncated after it.
    pub fn tick(&mut self) -> bool {
        self.elapsed += 1;
        self.elapsed >= self.max
    }
}

pub(crate) fn check_action(action: usize, num_actions: usize) -> Result<(), InvalidAction> {
    if action < num_actions {
        Ok(())
    } else {
        Err(InvalidAction {
            action,
            num_actions,
        })
    }
}
