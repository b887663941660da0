//! `pgrl bench`: single-threaded throughput of the environments, of policy rollouts and of
//! training, per env × algorithm at the shipped configs' network sizes.

use crate::algo::{Agent, policy_logits, sample_action};
use crate::config::Config;
use crate::device::DeviceKind;
use crate::env::{self, EnvOptions};
use crate::rng::stream;
use anyhow::Result;
use rand::RngExt;
use serde::Serialize;
use std::time::Instant;

/// One row of the benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    pub config: String,
    pub device: String,
    /// The env alone, uniformly random actions.
    pub env_steps_per_second: f64,
    /// Rollouts with one policy inference forward per step (no learning).
    pub rollout_steps_per_second: f64,
    /// Training, updates included.
    pub train_steps_per_second: f64,
    /// Per update: per step for actor-critic, per episode for REINFORCE.
    pub us_per_update: f64,
    pub mean_episode_length: f64,
}

/// Measures one config; `budget_steps` bounds the env steps of each measurement.
pub fn bench_config(config: &Config, device: DeviceKind, budget_steps: u64) -> Result<BenchRow> {
    let mut config = config.clone();
    config.device = device;
    let options = EnvOptions {
        max_episode_steps: config.env.max_episode_steps,
    };
    let mut env = env::make(config.env.name.as_str(), options)?;
    let mut rng = stream(1, 0);

    let start = Instant::now();
    let mut steps = 0u64;
    while steps < budget_steps * 20 {
        env.reset(&mut rng);
        loop {
            let a = rng.random_range(0..env.num_actions());
            let s = env.step(a)?;
            steps += 1;
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    let env_rate = steps as f64 / start.elapsed().as_secs_f64();

    let mut agent = Agent::new(&config, env.observation_dim(), env.num_actions(), 0);
    let policy = agent.inference_policy();
    let plain = device.device();
    let start = Instant::now();
    let mut steps = 0u64;
    while steps < budget_steps {
        let mut obs = env.reset(&mut rng);
        loop {
            let a = sample_action(&policy_logits(&policy, &obs, &plain), &mut rng)?;
            let s = env.step(a)?;
            steps += 1;
            obs = s.observation;
            if s.terminated || s.truncated {
                break;
            }
        }
    }
    let rollout_rate = steps as f64 / start.elapsed().as_secs_f64();

    let mut rngs = crate::rng::RunRngs::new(0);
    let start = Instant::now();
    let (mut steps, mut episodes) = (0u64, 0u64);
    while steps < budget_steps {
        let ep = agent.train_episode(env.as_mut(), &mut rngs)?;
        steps += ep.length as u64;
        episodes += 1;
    }
    let elapsed = start.elapsed().as_secs_f64();
    let train_rate = steps as f64 / elapsed;
    let updates = match config.algorithm {
        crate::config::Algorithm::Reinforce => episodes,
        crate::config::Algorithm::ActorCritic => steps,
    };
    // Update time: training time minus what the same steps cost as a pure rollout.
    let us_per_update = ((elapsed - steps as f64 / rollout_rate).max(0.0) * 1e6) / updates as f64;
    Ok(BenchRow {
        config: config.name.clone(),
        device: device.name().to_string(),
        env_steps_per_second: env_rate,
        rollout_steps_per_second: rollout_rate,
        train_steps_per_second: train_rate,
        us_per_update,
        mean_episode_length: steps as f64 / episodes as f64,
    })
}
