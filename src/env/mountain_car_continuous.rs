//! MountainCarContinuous-v0, as `gymnasium.make("MountainCarContinuous-v0")` builds it in
//! Gymnasium 1.4.0 (`gymnasium/envs/classic_control/continuous_mountain_car.py` plus the
//! 999-step `TimeLimit`).
//!
//! The car of [MountainCar](super::mountain_car) with a continuous engine: it must rock
//! back and forth to reach the flag on the right hilltop, and every unit of force costs.
//!
//! - **Actions**: `Box(-1, 1, (1,), float32)`: the force. Outside the box the force is
//!   clipped to it, but the reward's cost is of the action as given (as in Gymnasium).
//! - **Observation**: `Box(2)` of float32, `[position, velocity]`, position in
//!   `[-1.2, 0.6]`, velocity in `[-0.07, 0.07]`; the observation is the state.
//! - **Dynamics**: `velocity += force * 0.0015 - 0.0025 * cos(3 * position)`, clipped to
//!   `±0.07`; `position += velocity`, clipped to `[-1.2, 0.6]`; at the left wall moving
//!   left the velocity becomes 0. The state is then stored as float32.
//! - **Reward**: 100 on the step that reaches the goal, minus `0.1 * action²` on every step.
//! - **Start state**: position uniform in `[-0.6, -0.4)` (one float64 draw from the run's
//!   env RNG in place of Gymnasium's `np_random`), velocity 0; this first state is float64.
//! - **Episode end**: terminated when `position >= 0.45` and `velocity >= goal_velocity`
//!   (0 by default, Gymnasium's `goal_velocity` keyword); truncated after 999 steps.
//!
//! Options (`"env": {"name": "mountaincar-continuous", …}`): `max_episode_steps` (999 by
//! default) and `goal_velocity` (a finite number, 0 by default). Reference line:
//! Gymnasium's `reward_threshold`, 90.
//!
//! numpy's types decide every rounding here (NEP 50), and the Python source mixes three:
//! the state array is float64 after reset and float32 after every step, the in-box force is
//! a float32 scalar, and the clipped force, the speed and position limits are Python
//! floats. A float32 scalar combined with a Python float stays float32 (the Python float
//! is first rounded to float32, comparisons included: `position >= 0.45` compares with
//! `float32(0.45)`), a float64 scalar with anything is float64. [`Num`] carries that type
//! through the step; `tests/envs_vs_gymnasium.rs` replays
//! `tests/fixtures/mountaincar_continuous.json` (`scripts/make_fixtures.py`) bit for bit.

use super::{
    ActionSpace, Env, EnvSpec, Picture, Reference, Step, TimeLimit, box_env_step, check_box_action,
};
use anyhow::bail;
use rand::{Rng, RngExt};
use std::cmp::Ordering;

const MIN_ACTION: f32 = -1.0;
const MAX_ACTION: f32 = 1.0;
const MIN_POSITION: f64 = -1.2;
const MAX_POSITION: f64 = 0.6;
const MAX_SPEED: f64 = 0.07;
/// The flag (0.45 here, 0.5 in MountainCar-v0).
const GOAL_POSITION: f64 = 0.45;
const GOAL_VELOCITY: f64 = 0.0;
const POWER: f64 = 0.0015;
const RESET_LOW: f64 = -0.6;
const RESET_HIGH: f64 = -0.4;
/// Gymnasium's `reward_threshold` for MountainCarContinuous-v0.
pub const REWARD_THRESHOLD: f64 = 90.0;

/// A number with its numpy type: a float32 scalar, a float64 scalar, or a Python float
/// (weakly typed: it takes the other operand's type).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Num {
    F32(f32),
    F64(f64),
    Py(f64),
}

impl Num {
    fn value(self) -> f64 {
        match self {
            Num::F32(x) => x as f64,
            Num::F64(x) | Num::Py(x) => x,
        }
    }

    /// The operands as float32 when the result is float32 (NEP 50), else `None`.
    fn as_f32_pair(self, other: Num) -> Option<(f32, f32)> {
        match (self, other) {
            (Num::F32(a), Num::F32(b)) => Some((a, b)),
            (Num::F32(a), Num::Py(b)) => Some((a, b as f32)),
            (Num::Py(a), Num::F32(b)) => Some((a as f32, b)),
            _ => None,
        }
    }

    fn kind_of(self, other: Num, v: f64) -> Num {
        match (self, other) {
            (Num::Py(_), Num::Py(_)) => Num::Py(v),
            _ => Num::F64(v),
        }
    }

    fn add(self, other: Num) -> Num {
        match self.as_f32_pair(other) {
            Some((a, b)) => Num::F32(a + b),
            None => self.kind_of(other, self.value() + other.value()),
        }
    }

    fn sub(self, other: Num) -> Num {
        match self.as_f32_pair(other) {
            Some((a, b)) => Num::F32(a - b),
            None => self.kind_of(other, self.value() - other.value()),
        }
    }

    fn mul(self, other: Num) -> Num {
        match self.as_f32_pair(other) {
            Some((a, b)) => Num::F32(a * b),
            None => self.kind_of(other, self.value() * other.value()),
        }
    }

    fn cmp(self, other: Num) -> Option<Ordering> {
        match self.as_f32_pair(other) {
            Some((a, b)) => a.partial_cmp(&b),
            None => self.value().partial_cmp(&other.value()),
        }
    }

    fn gt(self, other: Num) -> bool {
        self.cmp(other) == Some(Ordering::Greater)
    }

    fn lt(self, other: Num) -> bool {
        self.cmp(other) == Some(Ordering::Less)
    }

    fn ge(self, other: Num) -> bool {
        matches!(self.cmp(other), Some(Ordering::Greater | Ordering::Equal))
    }

    fn eq(self, other: Num) -> bool {
        self.cmp(other) == Some(Ordering::Equal)
    }
}

/// The continuous mountain-car task. State `[position, velocity]`: float64 right after
/// reset (Gymnasium's `np.array([uniform, 0])`), float32 after a step.
#[derive(Debug, Clone)]
pub struct MountainCarContinuous {
    state: [f64; 2],
    /// The state is a float32 array (it is after every step).
    float32: bool,
    goal_velocity: f64,
    time: TimeLimit,
}

impl Default for MountainCarContinuous {
    fn default() -> Self {
        Self::new()
    }
}

impl MountainCarContinuous {
    /// Gymnasium's registered `max_episode_steps` for MountainCarContinuous-v0.
    pub const MAX_EPISODE_STEPS: usize = 999;
    /// The flag's position.
    pub const GOAL_POSITION: f64 = GOAL_POSITION;

    /// An environment with the car at rest at position 0; call [`Env::reset`] to start an
    /// episode.
    pub fn new() -> Self {
        Self::with_state([0.0; 2])
    }

    /// Starts an episode from a float64 state `[position, velocity]` (as reset leaves it),
    /// with the step counter at 0.
    pub fn with_state(state: [f64; 2]) -> Self {
        Self {
            state,
            float32: false,
            goal_velocity: GOAL_VELOCITY,
            time: TimeLimit::new(Self::MAX_EPISODE_STEPS),
        }
    }

    /// Starts an episode from a float32 state (as every step leaves it).
    pub fn with_state_f32(state: [f32; 2]) -> Self {
        Self {
            float32: true,
            ..Self::with_state(state.map(f64::from))
        }
    }

    /// Replaces the step cap (999 by default).
    pub fn with_max_episode_steps(mut self, max: usize) -> Self {
        self.time.max = max;
        self
    }

    /// Replaces the velocity the car needs at the flag to terminate (0 by default).
    pub fn with_goal_velocity(mut self, goal_velocity: f64) -> Self {
        self.goal_velocity = goal_velocity;
        self
    }

    /// The current state `[position, velocity]` (float32 values after a step).
    pub fn state(&self) -> [f64; 2] {
        self.state
    }

    /// The observation of the current state.
    pub fn observation(&self) -> Vec<f32> {
        self.state.iter().map(|&v| v as f32).collect()
    }
}

impl Env for MountainCarContinuous {
    fn observation_dim(&self) -> usize {
        2
    }

    fn num_actions(&self) -> usize {
        0
    }

    fn action_space(&self) -> ActionSpace {
        ActionSpace::uniform_box(1, MIN_ACTION, MAX_ACTION)
    }

    fn max_episode_steps(&self) -> usize {
        self.time.max
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        self.state = [rng.random_range(RESET_LOW..RESET_HIGH), 0.0];
        self.float32 = false;
        self.time.elapsed = 0;
        Ok(self.observation())
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        box_env_step(action, &self.action_space())
    }

    fn step_box(&mut self, action: &[f32]) -> anyhow::Result<Step> {
        check_box_action(action, 1)?;
        let a = action[0];
        let of_state = |v: f64| {
            if self.float32 {
                Num::F32(v as f32)
            } else {
                Num::F64(v)
            }
        };
        let mut position = of_state(self.state[0]);
        let mut velocity = of_state(self.state[1]);
        // `min(max(action[0], min_action), max_action)`: Python's min/max return one of
        // their arguments, the float32 action or a Python float bound.
        let force = if a < MIN_ACTION {
            Num::Py(MIN_ACTION as f64)
        } else if a > MAX_ACTION {
            Num::Py(MAX_ACTION as f64)
        } else {
            Num::F32(a)
        };
        // `math.cos(3 * position)`: math.cos takes the (widened) value.
        let slope = (Num::Py(3.0).mul(position).value()).cos();
        let pull = Num::Py(0.0025 * slope);
        velocity = velocity.add(force.mul(Num::Py(POWER)).sub(pull));
        let max_speed = Num::Py(MAX_SPEED);
        if velocity.gt(max_speed) {
            velocity = max_speed;
        }
        if velocity.lt(Num::Py(-MAX_SPEED)) {
            velocity = Num::Py(-MAX_SPEED);
        }
        position = position.add(velocity);
        if position.gt(Num::Py(MAX_POSITION)) {
            position = Num::Py(MAX_POSITION);
        }
        if position.lt(Num::Py(MIN_POSITION)) {
            position = Num::Py(MIN_POSITION);
        }
        if position.eq(Num::Py(MIN_POSITION)) && velocity.lt(Num::Py(0.0)) {
            velocity = Num::Py(0.0);
        }
        let terminated =
            position.ge(Num::Py(GOAL_POSITION)) && velocity.ge(Num::Py(self.goal_velocity));
        // `reward -= math.pow(action[0], 2) * 0.1`: the action as given, in float64.
        let cost = (a as f64).powf(std::hint::black_box(2.0)) * 0.1;
        let reward = if terminated { 100.0 } else { 0.0 } - cost;
        // `np.array([position, velocity], dtype=np.float32)`.
        self.state = [
            position.value() as f32 as f64,
            velocity.value() as f32 as f64,
        ];
        self.float32 = true;
        let truncated = self.time.tick();
        Ok(Step {
            observation: self.observation(),
            reward,
            terminated,
            truncated,
        })
    }
}

/// The registry entry (`env::Registry::builtin`).
pub fn spec() -> EnvSpec {
    EnvSpec::new(
        "mountaincar-continuous",
        "MountainCarContinuous-v0",
        |options| {
            let cap = options
                .max_episode_steps
                .unwrap_or(MountainCarContinuous::MAX_EPISODE_STEPS);
            let goal_velocity = options.goal_velocity.unwrap_or(GOAL_VELOCITY);
            if !goal_velocity.is_finite() {
                bail!("env.goal_velocity: {goal_velocity} must be finite");
            }
            Ok(Box::new(
                MountainCarContinuous::new()
                    .with_max_episode_steps(cap)
                    .with_goal_velocity(goal_velocity),
            ))
        },
    )
    .with_references(|_| vec![Reference::solved(REWARD_THRESHOLD)])
    .drawn_as(Picture::MountainCar {
        goal: GOAL_POSITION,
    })
    .velocity_free(2, &[0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_force_is_clipped_but_the_cost_is_of_the_action() {
        let mut a = MountainCarContinuous::with_state_f32([-0.5, 0.01]);
        let mut b = MountainCarContinuous::with_state_f32([-0.5, 0.01]);
        let (sa, sb) = (a.step_box(&[3.0]).unwrap(), b.step_box(&[1.0]).unwrap());
        assert_eq!(sa.observation, sb.observation);
        assert_eq!(sb.reward, -0.1);
        assert!((sa.reward + 0.9).abs() < 1e-12, "{}", sa.reward);
        let mut c = MountainCarContinuous::with_state_f32([-0.5, 0.01]);
        let mut d = MountainCarContinuous::with_state_f32([-0.5, 0.01]);
        assert_eq!(
            c.step_box(&[-2.5]).unwrap().observation,
            d.step_box(&[-1.0]).unwrap().observation
        );
    }

    #[test]
    fn discrete_wrong_length_and_nan_actions_are_errors_that_change_nothing() {
        let mut env = MountainCarContinuous::with_state([-0.5, 0.01]);
        assert_eq!(env.num_actions(), 0);
        assert_eq!(env.action_space(), ActionSpace::uniform_box(1, -1.0, 1.0));
        let err = env.step(1).unwrap_err().to_string();
        assert!(err.contains("discrete action 1"), "{err}");
        let err = env.step_box(&[0.0, 1.0]).unwrap_err().to_string();
        assert!(err.contains("2 components"), "{err}");
        let err = env.step_box(&[f32::NAN]).unwrap_err().to_string();
        assert!(err.contains("NaN"), "{err}");
        assert_eq!(env.state(), [-0.5, 0.01]);
        assert!(!env.float32 && env.time.elapsed == 0);
    }

    #[test]
    fn the_flag_pays_100_and_the_left_wall_stops_the_car() {
        let mut env = MountainCarContinuous::with_state_f32([0.44, 0.02]);
        let step = env.step_box(&[0.0]).unwrap();
        assert!(step.terminated && step.reward == 100.0);
        let mut slow = MountainCarContinuous::with_state_f32([0.44, 0.02]).with_goal_velocity(0.05);
        assert!(!slow.step_box(&[0.0]).unwrap().terminated);
        let mut env = MountainCarContinuous::with_state_f32([-1.19, -0.07]);
        let step = env.step_box(&[-1.0]).unwrap();
        assert_eq!(env.state(), [MIN_POSITION as f32 as f64, 0.0]);
        assert!(!step.terminated && !step.truncated);
    }

    #[test]
    fn reset_draws_a_float64_position_at_rest_and_the_cap_truncates() {
        let mut env = MountainCarContinuous::new().with_max_episode_steps(3);
        let mut rng = crate::rng::stream(7, 20);
        for _ in 0..100 {
            let obs = env.reset(&mut rng).unwrap();
            let [p, v] = env.state();
            assert!((RESET_LOW..RESET_HIGH).contains(&p) && v == 0.0, "{p} {v}");
            assert!(!env.float32);
            assert_eq!(obs, vec![p as f32, 0.0]);
        }
        let flags: Vec<bool> = (0..4)
            .map(|_| env.step_box(&[0.0]).unwrap().truncated)
            .collect();
        assert_eq!(flags, [false, false, true, true]);
        assert!(env.float32);
    }

    #[test]
    fn numpy_promotion() {
        // float32 op Python float: the Python float is rounded to float32 first.
        assert_eq!(Num::F32(0.45).cmp(Num::Py(0.45)), Some(Ordering::Equal));
        assert!(Num::F64(0.45f32 as f64).lt(Num::Py(0.45)));
        assert_eq!(Num::F32(1.0).add(Num::Py(0.1)), Num::F32(1.0 + 0.1f32));
        assert_eq!(
            Num::F64(1.0).add(Num::F32(0.1)),
            Num::F64(1.0 + 0.1f32 as f64)
        );
        assert_eq!(Num::Py(1.0).mul(Num::Py(0.1)), Num::Py(0.1));
    }
}
