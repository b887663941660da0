//! Acrobot-v1, as `gymnasium.make("Acrobot-v1")` builds it in Gymnasium 1.4.0
//! (`gymnasium/envs/classic_control/acrobot.py`, "book" dynamics, plus the 500-step
//! `TimeLimit`).
//!
//! Operation order, constant folding and the squares follow the Python source: numpy's
//! `x**2` on a float64 scalar calls the C library's `pow`, which is not always `x * x`, so
//! [`sq`] calls `pow` too (through `black_box`, which stops LLVM from folding it into a
//! multiplication in release builds).

use super::{Env, EnvSpec, Picture, Step, TimeLimit, check_action};
use rand::{Rng, RngExt};
use std::f64::consts::PI;

const DT: f64 = 0.2;
const LINK_LENGTH_1: f64 = 1.0;
const LINK_MASS_1: f64 = 1.0;
const LINK_MASS_2: f64 = 1.0;
/// Position of the centre of mass of link 1.
const LINK_COM_POS_1: f64 = 0.5;
/// Position of the centre of mass of link 2.
const LINK_COM_POS_2: f64 = 0.5;
/// Moment of inertia of both links.
const LINK_MOI: f64 = 1.0;
const MAX_VEL_1: f64 = 4.0 * PI;
const MAX_VEL_2: f64 = 9.0 * PI;
const AVAIL_TORQUE: [f64; 3] = [-1.0, 0.0, 1.0];
/// Half-width of the uniform initial-state distribution.
const RESET_BOUND: f64 = 0.1;

/// The two-link swing-up task. State `[theta1, theta2, dtheta1, dtheta2]` in float64.
#[derive(Debug, Clone)]
pub struct Acrobot {
    state: [f64; 4],
    time: TimeLimit,
}

impl Default for Acrobot {
    fn default() -> Self {
        Self::new()
    }
}

/// `x**2` as numpy computes it for a float64 scalar: the C library's `pow(x, 2.0)`.
#[inline]
fn sq(x: f64) -> f64 {
    x.powf(std::hint::black_box(2.0))
}

/// Gymnasium's `wrap`: repeated subtraction/addition of the range width (not `rem_euclid`,
/// which rounds differently); exactly `±pi` is left alone.
fn wrap(mut x: f64, m: f64, big_m: f64) -> f64 {
    let diff = big_m - m;
    while x > big_m {
        x -= diff;
    }
    while x < m {
        x += diff;
    }
    x
}

/// Gymnasium's `bound`: `min(max(x, m), M)`.
fn bound(x: f64, m: f64, big_m: f64) -> f64 {
    big_m.min(m.max(x))
}

/// Time derivative of `[theta1, theta2, dtheta1, dtheta2]` under torque `a` ("book").
fn dsdt(s: [f64; 4], a: f64) -> [f64; 4] {
    let m1 = LINK_MASS_1;
    let m2 = LINK_MASS_2;
    let l1 = LINK_LENGTH_1;
    let lc1 = LINK_COM_POS_1;
    let lc2 = LINK_COM_POS_2;
    let i1 = LINK_MOI;
    let i2 = LINK_MOI;
    let g = 9.8;
    let [theta1, theta2, dtheta1, dtheta2] = s;
    let d1 = m1 * sq(lc1) + m2 * (sq(l1) + sq(lc2) + 2.0 * l1 * lc2 * theta2.cos()) + i1 + i2;
    let d2 = m2 * (sq(lc2) + l1 * lc2 * theta2.cos()) + i2;
    let phi2 = m2 * lc2 * g * (theta1 + theta2 - PI / 2.0).cos();
    let phi1 = -m2 * l1 * lc2 * sq(dtheta2) * theta2.sin()
        - 2.0 * m2 * l1 * lc2 * dtheta2 * dtheta1 * theta2.sin()
        + (m1 * lc1 + m2 * l1) * g * (theta1 - PI / 2.0).cos()
        + phi2;
    let ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * sq(dtheta1) * theta2.sin() - phi2)
        / (m2 * sq(lc2) + i2 - sq(d2) / d1);
    let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
    [dtheta1, dtheta2, ddtheta1, ddtheta2]
}

/// `y + h * k`, component-wise.
fn axpy(y: [f64; 4], h: f64, k: [f64; 4]) -> [f64; 4] {
    std::array::from_fn(|i| y[i] + h * k[i])
}

/// Gymnasium's `rk4` over `t = [0, dt]`: one classical Runge-Kutta step, torque held fixed.
fn rk4(y0: [f64; 4], a: f64) -> [f64; 4] {
    let dt = DT - 0.0;
    let dt2 = dt / 2.0;
    let k1 = dsdt(y0, a);
    let k2 = dsdt(axpy(y0, dt2, k1), a);
    let k3 = dsdt(axpy(y0, dt2, k2), a);
    let k4 = dsdt(axpy(y0, dt, k3), a);
    std::array::from_fn(|i| y0[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

impl Acrobot {
    /// Gymnasium's registered `max_episode_steps` for Acrobot-v1.
    pub const MAX_EPISODE_STEPS: usize = 500;

    /// An environment at the all-zero state; call [`Env::reset`] to start an episode.
    pub fn new() -> Self {
        Self::with_state([0.0; 4])
    }

    /// Starts an episode from a given state `[theta1, theta2, dtheta1, dtheta2]`, with the
    /// step counter at 0.
    pub fn with_state(state: [f64; 4]) -> Self {
        Self {
            state,
            time: TimeLimit::new(Self::MAX_EPISODE_STEPS),
        }
    }

    /// Replaces the step cap (500 by default).
    pub fn with_max_episode_steps(mut self, max: usize) -> Self {
        self.time.max = max;
        self
    }

    /// The current state `[theta1, theta2, dtheta1, dtheta2]`.
    pub fn state(&self) -> [f64; 4] {
        self.state
    }

    /// `[cos t1, sin t1, cos t2, sin t2, dt1, dt2]`, computed in float64 and rounded.
    /// The observation of the current state, as the env's `step` returns it.
    pub fn observation(&self) -> Vec<f32> {
        let [t1, t2, dt1, dt2] = self.state;
        [t1.cos(), t1.sin(), t2.cos(), t2.sin(), dt1, dt2]
            .iter()
            .map(|&v| v as f32)
            .collect()
    }

    fn terminal(&self) -> bool {
        let [t1, t2, ..] = self.state;
        -t1.cos() - (t2 + t1).cos() > 1.0
    }
}

impl Env for Acrobot {
    fn observation_dim(&self) -> usize {
        6
    }

    fn num_actions(&self) -> usize {
        3
    }

    fn max_episode_steps(&self) -> usize {
        self.time.max
    }

    /// Gymnasium draws the state uniformly in ±0.1 and casts it to float32; after reset the
    /// observation is computed in float32 (numpy keeps the dtype), from the first step on
    /// in float64.
    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        let drawn: [f32; 4] =
            std::array::from_fn(|_| rng.random_range(-RESET_BOUND..RESET_BOUND) as f32);
        self.state = drawn.map(f64::from);
        self.time.elapsed = 0;
        let [t1, t2, dt1, dt2] = drawn;
        Ok(vec![t1.cos(), t1.sin(), t2.cos(), t2.sin(), dt1, dt2])
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        check_action(action, 3)?;
        let mut ns = rk4(self.state, AVAIL_TORQUE[action]);
        ns[0] = wrap(ns[0], -PI, PI);
        ns[1] = wrap(ns[1], -PI, PI);
        ns[2] = bound(ns[2], -MAX_VEL_1, MAX_VEL_1);
        ns[3] = bound(ns[3], -MAX_VEL_2, MAX_VEL_2);
        self.state = ns;
        let terminated = self.terminal();
        let truncated = self.time.tick();
        Ok(Step {
            observation: self.observation(),
            reward: if terminated { 0.0 } else { -1.0 },
            terminated,
            truncated,
        })
    }
}

/// The registry entry (`env::Registry::builtin`).
pub fn spec() -> EnvSpec {
    EnvSpec::new("acrobot", "Acrobot-v1", |options| {
        let cap = options
            .max_episode_steps
            .unwrap_or(Acrobot::MAX_EPISODE_STEPS);
        Ok(Box::new(Acrobot::new().with_max_episode_steps(cap)))
    })
    .drawn_as(Picture::Acrobot)
    .velocity_free(6, &[0, 1, 2, 3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_leaves_pi_alone_and_wraps_beyond() {
        assert_eq!(wrap(PI, -PI, PI), PI);
        assert_eq!(wrap(-PI, -PI, PI), -PI);
        assert_eq!(wrap(PI + 0.5, -PI, PI), PI + 0.5 - 2.0 * PI);
        assert_eq!(wrap(-PI - 0.5, -PI, PI), -PI - 0.5 + 2.0 * PI);
    }

    #[test]
    fn combined_constant_is_folded_like_python() {
        // (m1 * lc1 + m2 * l1) * g is not the literal 14.7.
        let c = (LINK_MASS_1 * LINK_COM_POS_1 + LINK_MASS_2 * LINK_LENGTH_1) * 9.8;
        assert_eq!(c, 14.700000000000001);
    }

    #[test]
    fn invalid_action_is_an_error() {
        let mut env = Acrobot::with_state([0.0; 4]);
        assert!(env.step(3).is_err());
        assert_eq!(env.state(), [0.0; 4]);
    }
}
