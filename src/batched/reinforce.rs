//! REINFORCE with baseline for every run of a batch, in rounds: in each round every run
//! that wants an episode plays one, all of them in lockstep (one batched inference forward
//! per step; a run whose episode is over waits with zero rows), then all of them update at
//! once: the episodes are padded to the longest, the padding rows get zero gradient, and
//! each run's gradient is the one-run algorithm's ([`output_gradients`]) on its own rows.

use super::{Batch, BatchRun, all_positions, drop_idle, tensor3};
use crate::algo::reinforce::{EpisodeBatch, Rollout, check_loss, output_gradients};
use crate::algo::{EpisodeResult, sample_action, to_host};
use anyhow::Result;
use burn::module::Module;

/// A run's episode in the current round.
struct Playing {
    obs: Vec<f32>,
    rollout: Rollout,
    /// `None` while the episode goes on; then whether the time limit truncated it.
    ended: Option<bool>,
}

/// Trains every run until none wants another episode.
pub fn train(batch: &mut Batch, runs: &mut [impl BatchRun]) -> Result<()> {
    let (obs_dim, actions) = (batch.obs_dim, batch.num_actions);
    let device = batch.device.clone();
    let plain = device.clone().without_autodiff();
    let mut positions = all_positions(batch, runs);
    loop {
        let mut playing: Vec<Option<Playing>> = positions
            .iter()
            .enumerate()
            .map(|(k, &r)| {
                let run = &mut runs[r];
                run.wants_episode().then(|| {
                    if let Some(settings) = run.next_episode_settings() {
                        batch.settings[k] = settings;
                    }
                    let (env, rngs) = run.env_rngs();
                    Playing {
                        obs: env.reset(&mut rngs.env),
                        rollout: Rollout::default(),
                        ended: None,
                    }
                })
            })
            .collect();
        if !drop_idle(batch, runs, &mut positions, &mut playing)? {
            return Ok(());
        }
        let r_len = positions.len();

        // 1. Every playing run generates its episode with the inference copy of π.
        let policy = batch.policy.valid();
        while playing.iter().flatten().any(|p| p.ended.is_none()) {
            let mut states = vec![0.0f32; r_len * obs_dim];
            for (k, p) in playing.iter().enumerate() {
                if let Some(p) = p.as_ref().filter(|p| p.ended.is_none()) {
                    states[k * obs_dim..(k + 1) * obs_dim].copy_from_slice(&p.obs);
                }
            }
            let logits = to_host(policy.forward(tensor3(states, r_len, 1, obs_dim, &plain)));
            for (k, &r) in positions.iter().enumerate() {
                let run = &mut runs[r];
                let Some(p) = playing[k].as_mut().filter(|p| p.ended.is_none()) else {
                    continue;
                };
                let row = &logits[k * actions..(k + 1) * actions];
                let (env, rngs) = run.env_rngs();
                let step =
                    sample_action(row, &mut rngs.actions).and_then(|a| Ok((a, env.step(a)?)));
                match step {
                    Ok((a, step)) => {
                        p.rollout.push(&p.obs, a, step.reward);
                        p.obs = step.observation;
                        if step.terminated || step.truncated {
                            p.ended = Some(!step.terminated);
                        }
                    }
                    Err(e) => {
                        run.diverged(e);
                        playing[k] = None;
                    }
                }
            }
        }

        // 2. Returns, bootstrapped from v̂(S_T) for the truncated episodes (one forward).
        let mut last = vec![0.0f32; r_len * obs_dim];
        for (k, p) in playing.iter().enumerate() {
            if let Some(p) = p.as_ref().filter(|p| p.ended == Some(true)) {
                last[k * obs_dim..(k + 1) * obs_dim].copy_from_slice(&p.obs);
            }
        }
        let bootstraps = if playing.iter().flatten().any(|p| p.ended == Some(true)) {
            let value = batch.value.valid();
            to_host(value.forward(tensor3(last, r_len, 1, obs_dim, &plain)))
        } else {
            vec![0.0; r_len]
        };
        let mut episodes: Vec<Option<(EpisodeBatch, EpisodeResult)>> = playing
            .into_iter()
            .enumerate()
            .map(|(k, p)| {
                p.map(|p| {
                    let bootstrap = if p.ended == Some(true) {
                        bootstraps[k] as f64
                    } else {
                        0.0
                    };
                    p.rollout.finish(bootstrap, &batch.settings[k])
                })
            })
            .collect();

        // 3. One update of all runs on their padded episodes.
        let t_max = episodes
            .iter()
            .flatten()
            .map(|(b, _)| b.actions.len())
            .max()
            .unwrap_or(0);
        if t_max == 0 {
            continue; // every playing run failed
        }
        let mut states = vec![0.0f32; r_len * t_max * obs_dim];
        for (k, (b, _)) in episodes
            .iter()
            .enumerate()
            .filter_map(|(k, e)| Some((k, e.as_ref()?)))
        {
            let at = k * t_max * obs_dim;
            states[at..at + b.states.len()].copy_from_slice(&b.states);
        }
        let states = tensor3(states, r_len, t_max, obs_dim, &device);
        let logits = batch.policy.forward(states.clone());
        let values = batch.value.forward(states);
        let (host_logits, host_values) = (to_host(logits.clone()), to_host(values.clone()));
        let mut g_logits = vec![0.0f32; r_len * t_max * actions];
        let mut g_values = vec![0.0f32; r_len * t_max];
        for (k, &r) in positions.iter().enumerate() {
            let run = &mut runs[r];
            let Some((b, _)) = &episodes[k] else {
                continue;
            };
            let t_len = b.actions.len();
            let (rows, vals) = (k * t_max * actions, k * t_max);
            let (gl, gv, loss) = output_gradients(
                &host_logits[rows..rows + t_len * actions],
                &host_values[vals..vals + t_len],
                b,
            );
            if let Err(e) = check_loss(loss) {
                run.diverged(e);
                episodes[k] = None;
                continue;
            }
            g_logits[rows..rows + t_len * actions].copy_from_slice(&gl);
            g_values[vals..vals + t_len].copy_from_slice(&gv);
        }
        let stepping: Vec<bool> = episodes.iter().map(Option::is_some).collect();
        let loss = (logits * tensor3(g_logits, r_len, t_max, actions, &device)).sum()
            + (values * tensor3(g_values, r_len, t_max, 1, &device)).sum();
        batch.step_networks(loss, &stepping);

        for (k, episode) in episodes.into_iter().enumerate() {
            if let Some((_, result)) = episode {
                runs[positions[k]].episode_done(result, batch, k);
            }
        }
    }
}
