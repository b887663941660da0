//! MountainCar-v0, as `gymnasium.make("MountainCar-v0")` builds it in Gymnasium 1.4.0
//! (`gymnasium/envs/classic_control/mountain_car.py` plus the 200-step `TimeLimit`).
//!
//! An under-powered car sits in a valley between two hills, the track's height being
//! `sin(3x) * 0.45 + 0.55`; it must rock back and forth to build up the momentum that
//! carries it to the flag on the right hilltop.
//!
//! - **Actions**: `Discrete(3)`: 0 accelerate left, 1 do not accelerate, 2 accelerate right.
//! - **Observation**: `Box(2)` of float32, `[position, velocity]`, position in
//!   `[-1.2, 0.6]`, velocity in `[-0.07, 0.07]`.
//! - **Dynamics** (float64, one step): `velocity += (action - 1) * 0.001 +
//!   cos(3 * position) * (-0.0025)`, clipped to `±0.07`; `position += velocity`, clipped
//!   to `[-1.2, 0.6]`; if the car is then at the left wall (`position == -1.2`) moving
//!   left, its velocity becomes 0 (an inelastic collision). There is no wall on the right:
//!   the clip at 0.6 lies beyond the goal.
//! - **Reward**: −1 on every step, the terminal one included.
//! - **Start state**: position uniform in `[-0.6, -0.4)`, velocity 0. The position is one
//!   float64 draw from the run's env RNG (as CartPole and Acrobot draw theirs), in place of
//!   Gymnasium's `np_random`; the fixtures take Gymnasium's drawn states as they are.
//! - **Episode end**: terminated when `position >= 0.5` (the flag) and `velocity >=
//!   goal_velocity` (0 by default, Gymnasium's `goal_velocity` keyword); truncated after
//!   200 steps (`TimeLimit`).
//!
//! Options (`"env": {"name": "mountaincar", …}`): `max_episode_steps` (200 by default) and
//! `goal_velocity` (a finite number, 0 by default). Gymnasium's reset options `low`/`high`
//! are not offered: the start distribution is always the registered one.
//!
//! The arithmetic follows the Python source operation for operation (`math.cos` is the C
//! library's `cos`, `np.clip` is `clamp`, the observation is the float64
//! state rounded to float32), so a replay of Gymnasium's trajectories is bit-exact;
//! `tests/envs_vs_gymnasium.rs` checks it against `tests/fixtures/mountaincar.json`
//! (`scripts/make_fixtures.py`).

use super::{Env, EnvSpec, Picture, Reference, Step, TimeLimit, check_action};
use anyhow::bail;
use rand::{Rng, RngExt};

/// Acceleration per unit of action (`(action - 1) * FORCE`).
const FORCE: f64 = 0.001;
/// Acceleration of the slope's pull, scaled by `cos(3 * position)`.
const GRAVITY: f64 = 0.0025;
const MIN_POSITION: f64 = -1.2;
const MAX_POSITION: f64 = 0.6;
const MAX_SPEED: f64 = 0.07;
/// The flag's position: reaching it (at `goal_velocity` or faster) ends the episode.
const GOAL_POSITION: f64 = 0.5;
/// Gymnasium's default `goal_velocity`.
const GOAL_VELOCITY: f64 = 0.0;
/// The start position is drawn uniformly from `RESET_LOW..RESET_HIGH`.
const RESET_LOW: f64 = -0.6;
const RESET_HIGH: f64 = -0.4;
/// Gymnasium's `reward_threshold` for MountainCar-v0 (the return counted as "solved").
pub const REWARD_THRESHOLD: f64 = -110.0;

/// The mountain-car task. State `[position, velocity]` in float64.
#[derive(Debug, Clone)]
pub struct MountainCar {
    state: [f64; 2],
    goal_velocity: f64,
    time: TimeLimit,
}

impl Default for MountainCar {
    fn default() -> Self {
        Self::new()
    }
}

/// The track's height at `x`, as Gymnasium draws it (`np.sin(3 * xs) * 0.45 + 0.55`).
pub fn height(x: f64) -> f64 {
    (3.0 * x).sin() * 0.45 + 0.55
}

impl MountainCar {
    /// Gymnasium's registered `max_episode_steps` for MountainCar-v0.
    pub const MAX_EPISODE_STEPS: usize = 200;
    /// The track's ends (the observation's position bounds).
    pub const POSITION_RANGE: (f64, f64) = (MIN_POSITION, MAX_POSITION);
    /// The flag's position.
    pub const GOAL_POSITION: f64 = GOAL_POSITION;

    /// An environment with the car at rest at position 0; call [`Env::reset`] to start an
    /// episode.
    pub fn new() -> Self {
        Self::with_state([0.0; 2])
    }

    /// Starts an episode from a given state `[position, velocity]`, with the step counter
    /// at 0.
    pub fn with_state(state: [f64; 2]) -> Self {
        Self {
            state,
            goal_velocity: GOAL_VELOCITY,
            time: TimeLimit::new(Self::MAX_EPISODE_STEPS),
        }
    }

    /// Replaces the step cap (200 by default).
    pub fn with_max_episode_steps(mut self, max: usize) -> Self {
        self.time.max = max;
        self
    }

    /// Replaces the velocity the car needs at the flag to terminate (0 by default;
    /// Gymnasium's `goal_velocity` keyword).
    pub fn with_goal_velocity(mut self, goal_velocity: f64) -> Self {
        self.goal_velocity = goal_velocity;
        self
    }

    /// The current state `[position, velocity]`.
    pub fn state(&self) -> [f64; 2] {
        self.state
    }

    /// The observation of the current state, as the env's `step` returns it.
    pub fn observation(&self) -> Vec<f32> {
        self.state.iter().map(|&v| v as f32).collect()
    }
}

impl Env for MountainCar {
    fn observation_dim(&self) -> usize {
        2
    }

    fn num_actions(&self) -> usize {
        3
    }

    fn max_episode_steps(&self) -> usize {
        self.time.max
    }

    /// Gymnasium draws the position in float64 (`np_random.uniform(-0.6, -0.4)`) and
    /// keeps it so; the observation is that state rounded to float32.
    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        self.state = [rng.random_range(RESET_LOW..RESET_HIGH), 0.0];
        self.time.elapsed = 0;
        Ok(self.observation())
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        check_action(action, 3)?;
        let [mut position, mut velocity] = self.state;
        // `velocity += (action - 1) * force + math.cos(3 * position) * (-gravity)`: the
        // right-hand side is summed first, then added.
        velocity += (action as f64 - 1.0) * FORCE + (3.0 * position).cos() * (-GRAVITY);
        // `np.clip`; `clamp` also keeps a NaN, as numpy does.
        velocity = velocity.clamp(-MAX_SPEED, MAX_SPEED);
        position += velocity;
        position = position.clamp(MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        self.state = [position, velocity];
        let terminated = position >= GOAL_POSITION && velocity >= self.goal_velocity;
        let truncated = self.time.tick();
        Ok(Step {
            observation: self.observation(),
            reward: -1.0,
            terminated,
            truncated,
        })
    }
}

/// The registry entry (`env::Registry::builtin`).
pub fn spec() -> EnvSpec {
    EnvSpec::new("mountaincar", "MountainCar-v0", |options| {
        let cap = options
            .max_episode_steps
            .unwrap_or(MountainCar::MAX_EPISODE_STEPS);
        let goal_velocity = options.goal_velocity.unwrap_or(GOAL_VELOCITY);
        if !goal_velocity.is_finite() {
            bail!("env.goal_velocity: {goal_velocity} must be finite");
        }
        Ok(Box::new(
            MountainCar::new()
                .with_max_episode_steps(cap)
                .with_goal_velocity(goal_velocity),
        ))
    })
    .with_references(|_| vec![Reference::solved(REWARD_THRESHOLD)])
    .drawn_as(Picture::MountainCar {
        goal: GOAL_POSITION,
    })
    .velocity_free(2, &[0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::InvalidAction;

    #[test]
    fn invalid_action_is_an_error_and_changes_nothing() {
        let mut env = MountainCar::with_state([-0.5, 0.01]);
        let err = env.step(3).unwrap_err();
        assert_eq!(
            err.downcast_ref::<InvalidAction>(),
            Some(&InvalidAction {
                action: 3,
                num_actions: 3
            })
        );
        assert_eq!(env.state(), [-0.5, 0.01]);
    }

    #[test]
    fn the_left_wall_stops_the_car() {
        let mut env = MountainCar::with_state([-1.19, -0.07]);
        let step = env.step(0).unwrap();
        assert_eq!(env.state(), [MIN_POSITION, 0.0]);
        assert!(!step.terminated && !step.truncated);
        assert_eq!(step.reward, -1.0);
    }

    #[test]
    fn the_flag_terminates_at_the_goal_velocity() {
        let mut env = MountainCar::with_state([0.49, 0.02]);
        assert!(env.step(2).unwrap().terminated);
        let mut slow = MountainCar::with_state([0.49, 0.02]).with_goal_velocity(0.05);
        assert!(!slow.step(2).unwrap().terminated);
    }

    #[test]
    fn reset_draws_a_position_in_the_valley_at_rest() {
        let mut env = MountainCar::new().with_max_episode_steps(3);
        let mut rng = crate::rng::stream(7, 20);
        for _ in 0..100 {
            let obs = env.reset(&mut rng).unwrap();
            let [p, v] = env.state();
            assert!((RESET_LOW..RESET_HIGH).contains(&p) && v == 0.0, "{p} {v}");
            assert_eq!(obs, vec![p as f32, 0.0]);
        }
        let flags: Vec<bool> = (0..4).map(|_| env.step(1).unwrap().truncated).collect();
        assert_eq!(flags, [false, false, true, true]);
    }
}
