//! CartPole-v1, as `gymnasium.make("CartPole-v1")` builds it in Gymnasium 1.4.0
//! (`gymnasium/envs/classic_control/cartpole.py` plus the 500-step `TimeLimit`).
//!
//! The arithmetic follows the Python source operation for operation (left-to-right
//! evaluation, `np.square` as an exact `x * x`, constants derived the same way), so that a
//! replay of Gymnasium's trajectories is bit-exact; `tests/envs_vs_gymnasium.rs` checks it.

use super::{Env, EnvSpec, Picture, Reference, Step, TimeLimit, check_action};
use rand::{Rng, RngExt};

const GRAVITY: f64 = 9.8;
const MASSCART: f64 = 1.0;
const MASSPOLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASSPOLE + MASSCART;
/// Half the pole's length, as in Gymnasium.
const LENGTH: f64 = 0.5;
const POLEMASS_LENGTH: f64 = MASSPOLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
/// Seconds between state updates.
const TAU: f64 = 0.02;
/// `12 * 2 * math.pi / 360`, evaluated left to right: one ulp below `12f64.to_radians()`.
const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;
/// Half-width of the uniform initial-state distribution.
const RESET_BOUND: f64 = 0.05;

/// The cart-pole balancing task. State `[x, x_dot, theta, theta_dot]` in float64.
#[derive(Debug, Clone)]
pub struct CartPole {
    state: [f64; 4],
    /// Gymnasium's `steps_beyond_terminated`: `None` until the first terminal step.
    steps_beyond_terminated: Option<u64>,
    time: TimeLimit,
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl CartPole {
    /// Gymnasium's registered `max_episode_steps` for CartPole-v1.
    pub const MAX_EPISODE_STEPS: usize = 500;

    /// An environment at the all-zero state; call [`Env::reset`] to start an episode.
    pub fn new() -> Self {
        Self::with_state([0.0; 4])
    }

    /// Starts an episode from a given physical state `[x, x_dot, theta, theta_dot]`, with
    /// the step counter at 0.
    pub fn with_state(state: [f64; 4]) -> Self {
        Self {
            state,
            steps_beyond_terminated: None,
            time: TimeLimit::new(Self::MAX_EPISODE_STEPS),
        }
    }

    /// Replaces the step cap (500 by default).
    pub fn with_max_episode_steps(mut self, max: usize) -> Self {
        self.time.max = max;
        self
    }

    /// The current physical state `[x, x_dot, theta, theta_dot]`.
    pub fn state(&self) -> [f64; 4] {
        self.state
    }

    /// The observation of the current state, as the env's `step` returns it.
    pub fn observation(&self) -> Vec<f32> {
        self.state.iter().map(|&v| v as f32).collect()
    }
}

impl Env for CartPole {
    fn observation_dim(&self) -> usize {
        4
    }

    fn num_actions(&self) -> usize {
        2
    }

    fn max_episode_steps(&self) -> usize {
        self.time.max
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        for v in &mut self.state {
            *v = rng.random_range(-RESET_BOUND..RESET_BOUND);
        }
        self.steps_beyond_terminated = None;
        self.time.elapsed = 0;
        Ok(self.observation())
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        check_action(action, 2)?;
        let [mut x, mut x_dot, mut theta, mut theta_dot] = self.state;
        let force = if action == 1 { FORCE_MAG } else { -FORCE_MAG };
        let costheta = theta.cos();
        let sintheta = theta.sin();
        let temp = (force + POLEMASS_LENGTH * (theta_dot * theta_dot) * sintheta) / TOTAL_MASS;
        let thetaacc = (GRAVITY * sintheta - costheta * temp)
            / (LENGTH * (4.0 / 3.0 - MASSPOLE * (costheta * costheta) / TOTAL_MASS));
        let xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS;
        // Explicit Euler: every update uses the values from before the step.
        x += TAU * x_dot;
        x_dot += TAU * xacc;
        theta += TAU * theta_dot;
        theta_dot += TAU * thetaacc;
        self.state = [x, x_dot, theta, theta_dot];

        // Gymnasium's four strict comparisons, kept as written (a NaN state is not
        // terminal there, whereas `!range.contains` would call it terminal).
        #[allow(clippy::manual_range_contains)]
        let terminated = x < -X_THRESHOLD
            || x > X_THRESHOLD
            || theta < -THETA_THRESHOLD_RADIANS
            || theta > THETA_THRESHOLD_RADIANS;
        let reward = if !terminated {
            1.0
        } else if let Some(n) = self.steps_beyond_terminated.as_mut() {
            // Stepping on after termination: Gymnasium gives 0 and keeps counting until reset.
            *n += 1;
            0.0
        } else {
            self.steps_beyond_terminated = Some(0);
            1.0
        };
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
    EnvSpec::new("cartpole", "CartPole-v1", |options| {
        let cap = options
            .max_episode_steps
            .unwrap_or(CartPole::MAX_EPISODE_STEPS);
        Ok(Box::new(CartPole::new().with_max_episode_steps(cap)))
    })
    .with_references(|options| {
        let cap = options
            .max_episode_steps
            .unwrap_or(CartPole::MAX_EPISODE_STEPS);
        vec![Reference {
            value: cap as f64,
            label: format!("max return {cap}"),
        }]
    })
    .drawn_as(Picture::CartPole)
    .velocity_free(4, &[0, 2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::InvalidAction;

    #[test]
    fn theta_threshold_matches_python_expression() {
        assert_eq!(THETA_THRESHOLD_RADIANS, 0.20943951023931953);
        assert!(THETA_THRESHOLD_RADIANS < 12f64.to_radians());
    }

    #[test]
    fn invalid_action_is_an_error_and_changes_nothing() {
        let mut env = CartPole::with_state([0.1, 0.2, 0.03, 0.04]);
        let err = env.step(2).unwrap_err();
        assert_eq!(
            err.downcast_ref::<InvalidAction>(),
            Some(&InvalidAction {
                action: 2,
                num_actions: 2
            })
        );
        assert_eq!(env.state(), [0.1, 0.2, 0.03, 0.04]);
    }
}
