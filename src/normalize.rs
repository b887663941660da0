//! Running observation and reward statistics (`"normalize": {"observations": true,
//! "rewards": true}`), as Stable-Baselines3's `VecNormalize` keeps them.
//!
//! Observations: each one an env returns (after a reset or a step) first updates the
//! running mean and variance of its run, then is fed to the networks as
//! clip((o − μ) / √(σ² + ε), ±10). Rewards: each env keeps its discounted return
//! G ← γG + R (reset at episode end); the variance of those returns scales the rewards the
//! update sees, R / √(σ²_G + ε) clipped to ±10 — the returns reported are always the
//! env's own. The statistics are a run's (over its envs), saved in its checkpoints, and
//! evaluation and rendering use the saved observation statistics unchanged.

use serde::{Deserialize, Serialize};

/// Bound of normalised observations and rewards (SB3's `clip_obs`, `clip_reward`).
pub const CLIP: f64 = 10.0;
/// Added to the variance before the square root (SB3's `epsilon`).
pub const EPSILON: f64 = 1e-8;

/// Running mean and variance of vectors of one length, merged batch by batch (Chan et
/// al.'s parallel formula, SB3's `RunningMeanStd`), in f64.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    /// SB3 starts the count at 1e-4 (a prior of zero mean, unit variance).
    pub count: f64,
}

impl RunningMeanStd {
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    /// Merges a batch of `rows` (each of length `dim`, row-major) into the statistics.
    pub fn update(&mut self, rows: &[f32]) {
        let dim = self.mean.len();
        let n = rows.len() / dim;
        if n == 0 {
            return;
        }
        let batch_count = n as f64;
        for d in 0..dim {
            let column = rows.iter().skip(d).step_by(dim).map(|&x| f64::from(x));
            let batch_mean = column.clone().sum::<f64>() / batch_count;
            let batch_var = column.map(|x| (x - batch_mean).powi(2)).sum::<f64>() / batch_count;
            let delta = batch_mean - self.mean[d];
            let total = self.count + batch_count;
            let m2 = self.var[d] * self.count
                + batch_var * batch_count
                + delta * delta * self.count * batch_count / total;
            self.mean[d] += delta * batch_count / total;
            self.var[d] = m2 / total;
        }
        self.count += batch_count;
    }

    /// `obs` normalised in place: clip((o − μ) / √(σ² + ε), ±CLIP).
    pub fn normalize(&self, obs: &mut [f32]) {
        for ((o, m), v) in obs.iter_mut().zip(&self.mean).zip(&self.var) {
            *o = ((f64::from(*o) - m) / (v + EPSILON).sqrt()).clamp(-CLIP, CLIP) as f32;
        }
    }
}

/// Reward scaling by the running variance of each env's discounted return.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardScaler {
    pub returns: RunningMeanStd,
}

impl Default for RewardScaler {
    fn default() -> Self {
        Self {
            returns: RunningMeanStd::new(1),
        }
    }
}

impl RewardScaler {
    /// Merges one step's discounted returns of the run's envs, one per env.
    pub fn update(&mut self, discounted_returns: &[f64]) {
        let rows: Vec<f32> = discounted_returns.iter().map(|&g| g as f32).collect();
        self.returns.update(&rows);
    }

    /// The reward the update sees: R / √(σ²_G + ε), clipped to ±CLIP.
    pub fn scale(&self, reward: f64) -> f64 {
        (reward / (self.returns.var[0] + EPSILON).sqrt()).clamp(-CLIP, CLIP)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Merging batches gives the statistics of all rows at once (up to rounding), with the
    /// 1e-4 prior's weight.
    #[test]
    fn batches_merge_to_the_whole() {
        let rows: Vec<f32> = (0..40).map(|i| ((i * 7) % 11) as f32 * 0.5 - 2.0).collect();
        let mut whole = RunningMeanStd::new(2);
        whole.update(&rows);
        let mut parts = RunningMeanStd::new(2);
        for chunk in rows.chunks(6) {
            parts.update(chunk);
        }
        for d in 0..2 {
            assert!((whole.mean[d] - parts.mean[d]).abs() < 1e-9);
            assert!((whole.var[d] - parts.var[d]).abs() < 1e-9);
            let column: Vec<f64> = rows.iter().skip(d).step_by(2).map(|&x| x as f64).collect();
            let mean = column.iter().sum::<f64>() / 20.0;
            let var = column.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 20.0;
            assert!(
                (whole.mean[d] - mean).abs() < 1e-4,
                "{} vs {mean}",
                whole.mean[d]
            );
            assert!(
                (whole.var[d] - var).abs() < 1e-3,
                "{} vs {var}",
                whole.var[d]
            );
        }
        assert!((whole.count - 20.0001).abs() < 1e-12);
    }

    #[test]
    fn normalised_values_are_standardised_and_clipped() {
        let stats = RunningMeanStd {
            mean: vec![1.0, 0.0],
            var: vec![4.0, 1e-6],
            count: 10.0,
        };
        let mut obs = [3.0f32, 1.0];
        stats.normalize(&mut obs);
        assert!((obs[0] - 1.0).abs() < 1e-6);
        assert_eq!(obs[1], CLIP as f32);
        let scaler = RewardScaler {
            returns: RunningMeanStd {
                mean: vec![0.0],
                var: vec![9.0],
                count: 3.0,
            },
        };
        assert!((scaler.scale(-3.0) + 1.0).abs() < 1e-6);
    }
}
