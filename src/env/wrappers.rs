//! Observation wrappers: an env seen through a map of its observations, the same in
//! training, evaluation and rendering (the map is built from the config every time the env
//! is made, so a run's files need nothing beyond its `config.json`).
//!
//! In the order `EnvConfig` applies them: [`SelectObservations`] (`env.hide_velocity`: the
//! components that are not velocities), [`ScaleObservations`] (`env.observation_scale`, on
//! what is left) and [`FrameStack`] (`frame_stack`: the last k observations).

use super::{Action, ActionSpace, Env, Image, Step};
use crate::error::Refused;
use rand::Rng;

/// A map of an env's observations, which may remember the episode so far.
pub trait ObservationMap: Send {
    /// The length of the mapped observation.
    fn dim(&self) -> usize;
    /// The mapped first observation of an episode (a map that remembers forgets here).
    fn reset(&mut self, obs: Vec<f32>) -> Vec<f32>;
    /// The mapped observation of a step.
    fn step(&mut self, obs: Vec<f32>) -> Vec<f32>;
}

/// `inner` seen through `map`: rewards, actions, ends and frames are the inner env's.
pub struct Observations<M> {
    inner: Box<dyn Env>,
    map: M,
}

impl<M: ObservationMap> Observations<M> {
    pub fn new(inner: Box<dyn Env>, map: M) -> Self {
        Self { inner, map }
    }

    fn mapped(&mut self, mut step: Step) -> Step {
        step.observation = self.map.step(std::mem::take(&mut step.observation));
        step
    }
}

impl<M: ObservationMap> Env for Observations<M> {
    fn observation_dim(&self) -> usize {
        self.map.dim()
    }
    fn num_actions(&self) -> usize {
        self.inner.num_actions()
    }
    fn action_space(&self) -> ActionSpace {
        self.inner.action_space()
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        let obs = self.inner.reset(rng)?;
        Ok(self.map.reset(obs))
    }
    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        let step = self.inner.step(action)?;
        Ok(self.mapped(step))
    }
    fn step_box(&mut self, action: &[f32]) -> anyhow::Result<Step> {
        let step = self.inner.step_box(action)?;
        Ok(self.mapped(step))
    }
    fn step_multi(&mut self, action: &[usize]) -> anyhow::Result<Step> {
        let step = self.inner.step_multi(action)?;
        Ok(self.mapped(step))
    }
    fn action_mask(&self) -> Option<Vec<bool>> {
        self.inner.action_mask()
    }
    fn send_action(&mut self, action: &Action) -> anyhow::Result<bool> {
        self.inner.send_action(action)
    }
    fn flush_sent(&mut self) {
        self.inner.flush_sent();
    }
    fn receive_step(&mut self) -> anyhow::Result<Step> {
        let step = self.inner.receive_step()?;
        Ok(self.mapped(step))
    }
    fn frame(&mut self) -> anyhow::Result<Option<Image>> {
        self.inner.frame()
    }
    fn reward_threshold(&self) -> Option<f64> {
        self.inner.reward_threshold()
    }
    fn max_episode_steps(&self) -> usize {
        self.inner.max_episode_steps()
    }
}

/// Multiplies each component by a fixed factor (`env.observation_scale`).
pub struct ScaleObservations {
    scale: Vec<f32>,
}

impl ScaleObservations {
    /// Factors for observations of `dim` components (one each, or the config is refused).
    pub fn new(scale: &[f64], dim: usize) -> anyhow::Result<Self> {
        if scale.len() != dim {
            return Err(Refused(format!(
                "env.observation_scale: {} factors for observations of {dim} components",
                scale.len()
            ))
            .into());
        }
        Ok(Self {
            scale: scale.iter().map(|&s| s as f32).collect(),
        })
    }
}

impl ObservationMap for ScaleObservations {
    fn dim(&self) -> usize {
        self.scale.len()
    }
    fn reset(&mut self, obs: Vec<f32>) -> Vec<f32> {
        self.step(obs)
    }
    fn step(&mut self, mut obs: Vec<f32>) -> Vec<f32> {
        for (x, s) in obs.iter_mut().zip(&self.scale) {
            *x *= s;
        }
        obs
    }
}

/// Keeps the components `keep`, in that order (`env.hide_velocity`).
pub struct SelectObservations {
    keep: Vec<usize>,
}

impl SelectObservations {
    pub fn new(keep: Vec<usize>) -> Self {
        Self { keep }
    }
}

impl ObservationMap for SelectObservations {
    fn dim(&self) -> usize {
        self.keep.len()
    }
    fn reset(&mut self, obs: Vec<f32>) -> Vec<f32> {
        self.step(obs)
    }
    fn step(&mut self, obs: Vec<f32>) -> Vec<f32> {
        self.keep.iter().map(|&i| obs[i]).collect()
    }
}

/// The last `k` observations, oldest first, zeros before the episode's first (SB3's
/// `VecFrameStack`): `[o_{t−k+1}, …, o_t]`.
pub struct FrameStack {
    k: usize,
    frames: Vec<f32>,
}

impl FrameStack {
    /// `k ≥ 1` frames of `dim` components.
    pub fn new(k: usize, dim: usize) -> Self {
        Self {
            k,
            frames: vec![0.0; k * dim],
        }
    }
}

impl ObservationMap for FrameStack {
    fn dim(&self) -> usize {
        self.frames.len()
    }
    fn reset(&mut self, obs: Vec<f32>) -> Vec<f32> {
        self.frames.fill(0.0);
        self.step(obs)
    }
    fn step(&mut self, obs: Vec<f32>) -> Vec<f32> {
        let d = self.frames.len() / self.k;
        self.frames.copy_within(d.., 0);
        let last = self.frames.len() - d;
        self.frames[last..].copy_from_slice(&obs[..d]);
        self.frames.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_stack_pads_with_zeros_and_keeps_the_newest_last() {
        let mut stack = FrameStack::new(3, 2);
        assert_eq!(stack.reset(vec![1.0, 2.0]), [0.0, 0.0, 0.0, 0.0, 1.0, 2.0]);
        assert_eq!(stack.step(vec![3.0, 4.0]), [0.0, 0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(stack.step(vec![5.0, 6.0]), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(stack.step(vec![7.0, 8.0]), [3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        // A new episode forgets the last one.
        assert_eq!(stack.reset(vec![9.0, 9.5]), [0.0, 0.0, 0.0, 0.0, 9.0, 9.5]);
        assert_eq!(FrameStack::new(1, 2).step(vec![1.0, 2.0]), [1.0, 2.0]);
    }

    #[test]
    fn select_keeps_the_named_components_in_order() {
        let mut select = SelectObservations::new(vec![0, 2]);
        assert_eq!(select.dim(), 2);
        assert_eq!(select.reset(vec![1.0, 2.0, 3.0, 4.0]), [1.0, 3.0]);
    }

    #[test]
    fn scale_refuses_a_factor_count_that_does_not_fit() {
        let err = ScaleObservations::new(&[1.0, 2.0], 3).err().unwrap();
        assert!(err.to_string().contains("2 factors for observations of 3"));
    }
}
