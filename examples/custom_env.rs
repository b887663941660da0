//! Your own environments in Rust, with the whole `pgrl` command line for them.
//!
//! - `corridor` (discrete actions): cells 0..LENGTH, the agent starts in cell 0, the goal is
//!   the last cell (+1, terminated); each step costs 0.01. Actions: 0 left, 1 right; with
//!   probability SLIP the move goes the other way. The observation is the one-hot of the
//!   cell.
//! - `steer` (a box action space): a point on a line starts at x ~ U(−1, 1) and should be
//!   brought to 0 and kept there. The action is a velocity in [−1, 1] (clipped), and
//!   x ← x + 0.1·a; reward −x² − 0.01·a²; never terminated, truncated after 50 steps. The
//!   observation is `[x]`. A Gaussian policy learns it (`examples/steer.json`).
//!
//! - `pair` (multi-discrete actions with a mask): two counters x and y on 0..=4 start at
//!   random (not both at 4) and should both reach 4. Each step moves each counter down,
//!   not at all or up (`MultiDiscrete([3, 3])`: component 0 moves x, component 1 moves y).
//!   A move past either end is illegal: the env's action mask forbids it, and if taken
//!   anyway (`"action_mask": "off"`) it ends the episode (terminated) with reward −1.
//!   Each step costs 0.1; reaching (4, 4) gives +1 and terminates; truncated after 20
//!   steps. The observation is the one-hot of x followed by the one-hot of y (10 values).
//!   PPO learns it (`examples/pair.json`).
//!
//! ```sh
//! cargo run --release --example custom_env -- train --config examples/corridor.json
//! cargo run --release --example custom_env -- resume checkpoints/corridor-actor-critic --episodes 400
//! cargo run --release --example custom_env -- train --config examples/steer.json
//! cargo run --release --example custom_env -- train --config examples/pair.json
//! ```
//!
//! The `Env` contract (see `pgrl::env::Env`): `reset` starts an episode and draws everything
//! random about it from the `rng` it is given (the run's env stream, which checkpoints
//! save; keep no other source of randomness, or resumed runs will not continue exactly);
//! `step` returns `terminated` for a terminal state of the task (no bootstrapping from it)
//! and `truncated` when the time limit ends the episode (the learners bootstrap from it).

use pgrl::env::{ActionSpace, Env, EnvSpec, InvalidAction, Registry, Step};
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

/// The steering task: the point's position and the step count.
struct Steer {
    x: f64,
    steps: usize,
}

impl Env for Steer {
    fn observation_dim(&self) -> usize {
        1
    }

    /// A box env has no discrete actions…
    fn num_actions(&self) -> usize {
        0
    }

    /// …but a box of one component.
    fn action_space(&self) -> ActionSpace {
        ActionSpace::uniform_box(1, -1.0, 1.0)
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        self.x = rng.random_range(-1.0..1.0);
        self.steps = 0;
        Ok(vec![self.x as f32])
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        pgrl::env::box_env_step(action, &self.action_space())
    }

    fn step_box(&mut self, action: &[f32]) -> anyhow::Result<Step> {
        pgrl::env::check_box_action(action, 1)?;
        let a = f64::from(action[0].clamp(-1.0, 1.0));
        self.x += 0.1 * a;
        self.steps += 1;
        Ok(Step {
            observation: vec![self.x as f32],
            reward: -self.x * self.x - 0.01 * a * a,
            terminated: false,
            truncated: self.steps >= 50,
        })
    }

    fn max_episode_steps(&self) -> usize {
        50
    }
}

/// The pair of counters: where each is, and the step count.
struct Pair {
    at: [usize; 2],
    steps: usize,
}

/// The top of each counter (and its goal).
const TOP: usize = 4;

impl Pair {
    fn observation(&self) -> Vec<f32> {
        let mut obs = vec![0.0; 2 * (TOP + 1)];
        obs[self.at[0]] = 1.0;
        obs[TOP + 1 + self.at[1]] = 1.0;
        obs
    }
}

impl Env for Pair {
    fn observation_dim(&self) -> usize {
        2 * (TOP + 1)
    }

    fn num_actions(&self) -> usize {
        0
    }

    fn action_space(&self) -> ActionSpace {
        ActionSpace::MultiDiscrete(vec![3, 3])
    }

    /// Down (0), stay (1), up (2) for each counter; the moves past an end are not allowed.
    fn action_mask(&self) -> Option<Vec<bool>> {
        let moves = |x: usize| [x > 0, true, x < TOP];
        Some([moves(self.at[0]), moves(self.at[1])].concat())
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        loop {
            self.at = [rng.random_range(0..=TOP), rng.random_range(0..=TOP)];
            if self.at != [TOP, TOP] {
                break;
            }
        }
        self.steps = 0;
        Ok(self.observation())
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        anyhow::bail!("a discrete action {action} given to an env with multi-discrete actions")
    }

    fn step_multi(&mut self, action: &[usize]) -> anyhow::Result<Step> {
        pgrl::env::check_multi_action(action, &[3, 3])?;
        self.steps += 1;
        let mut illegal = false;
        for (x, &a) in self.at.iter_mut().zip(action) {
            match (a, *x) {
                (0, 0) | (2, TOP) => illegal = true,
                (0, _) => *x -= 1,
                (2, _) => *x += 1,
                _ => {}
            }
        }
        let done = self.at == [TOP, TOP];
        Ok(Step {
            observation: self.observation(),
            reward: if illegal {
                -1.0
            } else if done {
                1.0
            } else {
                -0.1
            },
            terminated: illegal || done,
            truncated: self.steps >= 20,
        })
    }

    fn max_episode_steps(&self) -> usize {
        20
    }
}

fn main() {
    let corridor = EnvSpec::new("corridor", "Slippery corridor", |options| {
        Ok(Box::new(Corridor::new(
            options.max_episode_steps.unwrap_or(MAX_STEPS),
        )))
    });
    let steer = EnvSpec::new("steer", "Steer a point to 0", |_| {
        Ok(Box::new(Steer { x: 0.0, steps: 0 }))
    });
    let pair = EnvSpec::new("pair", "Two counters to the top", |_| {
        Ok(Box::new(Pair {
            at: [0, 0],
            steps: 0,
        }))
    });
    pgrl::cli::main_with(Registry::builtin().with(corridor).with(steer).with(pair))
}
