//! Your own environment in Rust, with the whole `pgrl` command line for it.
//!
//! A slippery corridor: cells 0..LENGTH, the agent starts in cell 0, the goal is the last
//! cell (+1, terminated); each step costs 0.01. Actions: 0 left, 1 right; with probability
//! SLIP the move goes the other way. The observation is the one-hot of the cell.
//!
//! ```sh
//! cargo run --release --example custom_env -- train --config examples/corridor.json
//! cargo run --release --example custom_env -- resume checkpoints/corridor-actor-critic --episodes 400
//! ```
//!
//! The `Env` contract (see `pgrl::env::Env`): `reset` starts an episode and draws everything
//! random about it from the `rng` it is given (the run's env stream, which checkpoints
//! save; keep no other source of randomness, or resumed runs will not continue exactly);
//! `step` returns `terminated` for a terminal state of the task (no bootstrapping from it)
//! and `truncated` when the time limit ends the episode (the learners bootstrap from it).

use pgrl::env::{Env, EnvSpec, InvalidAction, Registry, Step};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const LENGTH: usize = 8;
const SLIP: f64 = 0.1;
const STEP_COST: f64 = 0.01;
const MAX_STEPS: usize = 100;

/// The corridor: where the agent is, its step count, and the episode's own noise stream.
struct Corridor {
    cell: usize,
    steps: usize,
    max_steps: usize,
    noise: ChaCha8Rng,
}

impl Corridor {
    fn new(max_steps: usize) -> Self {
        Self {
            cell: 0,
            steps: 0,
            max_steps,
            noise: ChaCha8Rng::seed_from_u64(0),
        }
    }

    fn observation(&self) -> Vec<f32> {
        let mut obs = vec![0.0; LENGTH];
        obs[self.cell] = 1.0;
        obs
    }
}

impl Env for Corridor {
    fn observation_dim(&self) -> usize {
        LENGTH
    }

    fn num_actions(&self) -> usize {
        2
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        self.cell = 0;
        self.steps = 0;
        // The episode's noise is seeded from the run's env stream: exact resume.
        self.noise = ChaCha8Rng::seed_from_u64(rng.next_u64());
        Ok(self.observation())
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        if action >= 2 {
            return Err(InvalidAction {
                action,
                num_actions: 2,
            }
            .into());
        }
        let slipped = self.noise.random_bool(SLIP);
        let right = (action == 1) != slipped;
        self.cell = if right {
            (self.cell + 1).min(LENGTH - 1)
        } else {
            self.cell.saturating_sub(1)
        };
        self.steps += 1;
        let terminated = self.cell == LENGTH - 1;
        Ok(Step {
            observation: self.observation(),
            reward: if terminated { 1.0 } else { -STEP_COST },
            terminated,
            truncated: !terminated && self.steps >= self.max_steps,
        })
    }

    fn max_episode_steps(&self) -> usize {
        self.max_steps
    }
}

fn main() {
    let corridor = EnvSpec::new("corridor", "Slippery corridor", |options| {
        Ok(Box::new(Corridor::new(
            options.max_episode_steps.unwrap_or(MAX_STEPS),
        )))
    });
    pgrl::cli::main_with(Registry::builtin().with(corridor))
}
