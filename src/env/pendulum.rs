//! Pendulum-v1, as `gymnasium.make("Pendulum-v1")` builds it in Gymnasium 1.4.0
//! (`gymnasium/envs/classic_control/pendulum.py` plus the 200-step `TimeLimit`).
//!
//! A pendulum hangs from a fixed pivot; a torque on it must swing it up and hold it
//! upright (θ = 0) with its centre of mass right above the pivot. The motor is too weak to
//! lift it directly from the bottom: it must swing.
//!
//! - **Actions**: `Box(-2, 2, (1,), float32)`: the torque, counter-clockwise positive. An
//!   action outside the box is clipped to it (`np.clip`), as Gymnasium does.
//! - **Observation**: `Box(3)` of float32, `[cos θ, sin θ, θ̇]`, θ̇ in `[-8, 8]`.
//! - **Dynamics** (one step of `dt = 0.05`): `θ̇ += (3g / 2 · sin θ + 3u) · dt`, clipped to
//!   `±8`; then `θ += θ̇ · dt` (semi-implicit Euler; θ itself is not wrapped).
//! - **Reward**: `−(angle_normalize(θ)² + 0.1 θ̇² + 0.001 u²)` of the state before the
//!   step and the clipped torque, in `[−16.2736044, 0]`; `angle_normalize(θ)` is θ brought
//!   into `[−π, π)`.
//! - **Start state**: θ uniform in `[−π, π)`, θ̇ uniform in `[−1, 1)`: two float64 draws
//!   from the run's env RNG (as the other classic-control envs draw theirs), in place of
//!   Gymnasium's `np_random`; the fixtures take Gymnasium's drawn states as they are.
//! - **Episode end**: never terminated; truncated after 200 steps (`TimeLimit`).
//!
//! Options (`"env": {"name": "pendulum", …}`): `max_episode_steps` (200 by default) and
//! `g` (the acceleration of gravity, a finite number, 10 by default: Gymnasium's `g`
//! keyword). Gymnasium's reset options `x_init`/`y_init` are not offered. Gymnasium
//! registers no `reward_threshold` for Pendulum-v1, so the env has no reference line.
//!
//! The arithmetic follows the Python source with numpy's types (NEP 50): the state is
//! float64, but the clipped action `u` is a float32 scalar, and a float32 scalar times a
//! Python float stays float32. So `3.0 * u` and `0.001 * (u**2)` are float32 products
//! (`u**2` being the C library's `powf(u, 2)`), widened to float64 only when added to a
//! float64 term; `θ̇**2` and `angle_normalize(θ)**2` are C `pow(x, 2)` on float64 (not
//! always `x * x`), and `%` is numpy's floored remainder. `tests/envs_vs_gymnasium.rs`
//! replays `tests/fixtures/pendulum.json` (`scripts/make_fixtures.py`) bit for bit.

use super::{ActionSpace, Env, EnvSpec, Picture, Step, TimeLimit, box_env_step, check_box_action};
use anyhow::bail;
use rand::{Rng, RngExt};
use std::f64::consts::PI;

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f32 = 2.0;
const DT: f64 = 0.05;
/// Gymnasium's default `g`.
pub const GRAVITY: f64 = 10.0;
const MASS: f64 = 1.0;
const LENGTH: f64 = 1.0;

/// `x**2` of a numpy float64 scalar: the C library's `pow(x, 2.0)` (`black_box` keeps LLVM
/// from folding it into `x * x`, which differs in rare cases).
#[inline]
fn sq(x: f64) -> f64 {
    x.powf(std::hint::black_box(2.0))
}

/// `x**2` of a numpy float32 scalar: `powf(x, 2.0f)`.
#[inline]
fn sq32(x: f32) -> f32 {
    x.powf(std::hint::black_box(2.0))
}

/// numpy's `%` of float64 scalars: `fmod`, moved into the sign of the divisor (a zero
/// result takes the divisor's sign).
fn np_remainder(a: f64, b: f64) -> f64 {
    let m = a % b;
    if m != 0.0 {
        if (b < 0.0) != (m < 0.0) { m + b } else { m }
    } else {
        0.0f64.copysign(b)
    }
}

/// Gymnasium's `angle_normalize`: `((x + π) % (2π)) − π`.
pub fn angle_normalize(x: f64) -> f64 {
    np_remainder(x + PI, 2.0 * PI) - PI
}

/// The pendulum swing-up task. State `[θ, θ̇]` in float64.
#[derive(Debug, Clone)]
pub struct Pendulum {
    state: [f64; 2],
    g: f64,
    time: TimeLimit,
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new()
    }
}

impl Pendulum {
    /// Gymnasium's registered `max_episode_steps` for Pendulum-v1.
    pub const MAX_EPISODE_STEPS: usize = 200;
    /// The torque bound: actions are clipped to `[-MAX_TORQUE, MAX_TORQUE]`.
    pub const MAX_TORQUE: f32 = MAX_TORQUE;
    /// The angular-velocity bound.
    pub const MAX_SPEED: f64 = MAX_SPEED;

    /// An environment with the pendulum upright at rest; call [`Env::reset`] to start an
    /// episode.
    pub fn new() -> Self {
        Self::with_state([0.0; 2])
    }

    /// Starts an episode from a given state `[θ, θ̇]`, with the step counter at 0.
    pub fn with_state(state: [f64; 2]) -> Self {
        Self {
            state,
            g: GRAVITY,
            time: TimeLimit::new(Self::MAX_EPISODE_STEPS),
        }
    }

    /// Replaces the step cap (200 by default).
    pub fn with_max_episode_steps(mut self, max: usize) -> Self {
        self.time.max = max;
        self
    }

    /// Replaces the acceleration of gravity (10 by default; Gymnasium's `g` keyword).
    pub fn with_g(mut self, g: f64) -> Self {
        self.g = g;
        self
    }

    /// The current state `[θ, θ̇]`.
    pub fn state(&self) -> [f64; 2] {
        self.state
    }

    /// The observation of the current state, `[cos θ, sin θ, θ̇]` in float32.
    pub fn observation(&self) -> Vec<f32> {
        let [th, thdot] = self.state;
        vec![th.cos() as f32, th.sin() as f32, thdot as f32]
    }
}

impl Env for Pendulum {
    fn observation_dim(&self) -> usize {
        3
    }

    fn num_actions(&self) -> usize {
        0
    }

    fn action_space(&self) -> ActionSpace {
        ActionSpace::uniform_box(1, -MAX_TORQUE, MAX_TORQUE)
    }

    fn max_episode_steps(&self) -> usize {
        self.time.max
    }

    /// `np_random.uniform(low=[-π, -1], high=[π, 1])`: θ then θ̇, float64.
    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        let th = rng.random_range(-PI..PI);
        let thdot = rng.random_range(-1.0..1.0);
        self.state = [th, thdot];
        self.time.elapsed = 0;
        Ok(self.observation())
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        box_env_step(action, &self.action_space())
    }

    fn step_box(&mut self, action: &[f32]) -> anyhow::Result<Step> {
        check_box_action(action, 1)?;
        let [th, thdot] = self.state;
        // `u = np.clip(u, -max_torque, max_torque)[0]`: a float32 scalar.
        let u: f32 = action[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        // `angle_normalize(th)**2 + 0.1 * thdot**2 + 0.001 * (u**2)`: the last term is a
        // float32 product (NEP 50), widened when added.
        let costs = sq(angle_normalize(th)) + 0.1 * sq(thdot) + (0.001f32 * sq32(u)) as f64;
        // `3 * g / (2 * l) * np.sin(th) + 3.0 / (m * l**2) * u`: `3.0 * u` is float32.
        let torque_coeff = (3.0 / (MASS * LENGTH * LENGTH)) as f32;
        let accel = 3.0 * self.g / (2.0 * LENGTH) * th.sin() + (torque_coeff * u) as f64;
        let newthdot = (thdot + accel * DT).clamp(-MAX_SPEED, MAX_SPEED);
        let newth = th + newthdot * DT;
        self.state = [newth, newthdot];
        let truncated = self.time.tick();
        Ok(Step {
            observation: self.observation(),
            reward: -costs,
            terminated: false,
            truncated,
        })
    }
}

/// The registry entry (`env::Registry::builtin`).
pub fn spec() -> EnvSpec {
    EnvSpec::new("pendulum", "Pendulum-v1", |options| {
        let cap = options
            .max_episode_steps
            .unwrap_or(Pendulum::MAX_EPISODE_STEPS);
        let g = options.g.unwrap_or(GRAVITY);
        if !g.is_finite() {
            bail!("env.g: {g} must be finite");
        }
        Ok(Box::new(
            Pendulum::new().with_max_episode_steps(cap).with_g(g),
        ))
    })
    .drawn_as(Picture::Pendulum)
    .velocity_free(3, &[0, 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_outside_the_box_are_clipped() {
        for (outside, edge) in [(3.0, 2.0), (2.5, 2.0), (-3.0, -2.0), (f32::INFINITY, 2.0)] {
            let mut a = Pendulum::with_state([1.0, 0.5]);
            let mut b = Pendulum::with_state([1.0, 0.5]);
            assert_eq!(
                a.step_box(&[outside]).unwrap(),
                b.step_box(&[edge]).unwrap()
            );
            assert_eq!(a.state(), b.state());
        }
        // Inside the box the torque matters.
        let mut a = Pendulum::with_state([1.0, 0.5]);
        let mut b = Pendulum::with_state([1.0, 0.5]);
        assert_ne!(a.step_box(&[1.0]).unwrap(), b.step_box(&[2.0]).unwrap());
    }

    #[test]
    fn discrete_wrong_length_and_nan_actions_are_errors_that_change_nothing() {
        let mut env = Pendulum::with_state([0.3, -0.2]);
        assert_eq!(env.num_actions(), 0);
        assert_eq!(env.action_space(), ActionSpace::uniform_box(1, -2.0, 2.0));
        let err = env.step(0).unwrap_err().to_string();
        assert!(err.contains("discrete action 0"), "{err}");
        let err = env.step_box(&[0.0, 1.0]).unwrap_err().to_string();
        assert!(err.contains("2 components"), "{err}");
        assert!(env.step_box(&[]).is_err());
        let err = env.step_box(&[f32::NAN]).unwrap_err().to_string();
        assert!(err.contains("NaN"), "{err}");
        assert_eq!(env.state(), [0.3, -0.2]);
        assert_eq!(env.time.elapsed, 0);
    }

    #[test]
    fn reward_and_speed_limits() {
        // Upright at rest without torque: reward 0 and the state stays.
        let mut env = Pendulum::new();
        let step = env.step_box(&[0.0]).unwrap();
        assert_eq!(step.reward, 0.0);
        assert_eq!(step.observation, vec![1.0, 0.0, 0.0]);
        // The worst reward: hanging down, at full speed, full torque.
        let mut env = Pendulum::with_state([PI, 8.0]);
        let r = env.step_box(&[2.0]).unwrap().reward;
        assert!((r + 16.2736044).abs() < 1e-6, "{r}");
        assert_eq!(env.state()[1], MAX_SPEED);
        assert_eq!(angle_normalize(0.0), 0.0);
        assert_eq!(angle_normalize(PI), -PI);
        assert_eq!(angle_normalize(-PI), -PI);
        assert!((angle_normalize(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn reset_draws_in_range_and_the_cap_truncates() {
        let mut env = Pendulum::new().with_max_episode_steps(3);
        let mut rng = crate::rng::stream(7, 20);
        for _ in 0..200 {
            let obs = env.reset(&mut rng).unwrap();
            let [th, thdot] = env.state();
            assert!((-PI..PI).contains(&th) && (-1.0..1.0).contains(&thdot));
            assert_eq!(obs, env.observation());
        }
        let flags: Vec<(bool, bool)> = (0..4)
            .map(|_| {
                let s = env.step_box(&[0.5]).unwrap();
                (s.terminated, s.truncated)
            })
            .collect();
        assert_eq!(
            flags,
            [(false, false), (false, false), (false, true), (false, true)]
        );
    }

    #[test]
    fn g_changes_the_dynamics() {
        let mut a = Pendulum::with_state([1.0, 0.0]);
        let mut b = Pendulum::with_state([1.0, 0.0]).with_g(9.81);
        a.step_box(&[0.0]).unwrap();
        b.step_box(&[0.0]).unwrap();
        assert!(b.state()[1] < a.state()[1] && b.state()[1] > 0.0);
    }
}
