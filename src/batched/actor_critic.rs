//! One-step actor-critic for every run of a batch, in lockstep: each step is one batched
//! forward of π over the runs' states, one env step per run, one batched forward of v̂ over
//! each run's (S, S′), the host-side output gradients of each run (the one-run algorithm's
//! [`output_gradients`]), one backward and one update of every playing run.
//!
//! Runs keep their own episodes: a run whose episode ended starts the next one at the next
//! step, or leaves the batch when it wants no more episodes (or failed). A run that fails
//! mid-step is masked for that step (zero rows and gradients, skipped by the optimiser).

use super::{Batch, BatchRun, all_positions, drop_idle, tensor3};
use crate::algo::actor_critic::output_gradients;
use crate::algo::{EpisodeResult, sample_action, to_host};
use anyhow::Result;

/// A run's episode in progress.
struct Playing {
    obs: Vec<f32>,
    episode: EpisodeResult,
    /// The textbook factor I (γ^t).
    i_factor: f64,
}

/// Trains every run until none wants another episode.
pub fn train(batch: &mut Batch, runs: &mut [impl BatchRun]) -> Result<()> {
    let (obs_dim, actions) = (batch.obs_dim, batch.num_actions);
    let device = batch.device.clone();
    let mut positions = all_positions(batch, runs);
    let mut playing: Vec<Option<Playing>> = positions.iter().map(|_| None).collect();
    loop {
        for (k, &r) in positions.iter().enumerate() {
            let run = &mut runs[r];
            if playing[k].is_none() && run.wants_episode() {
                if let Some(settings) = run.next_episode_settings() {
                    batch.settings[k] = settings;
                }
                let (env, rngs) = run.env_rngs();
                let obs = env.reset(&mut rngs.env);
                playing[k] = Some(Playing {
                    obs,
                    episode: EpisodeResult {
                        ret: 0.0,
                        length: 0,
                    },
                    i_factor: 1.0,
                });
            }
        }
        if !drop_idle(batch, runs, &mut positions, &mut playing)? {
            return Ok(());
        }
        let r_len = positions.len();

        // A ~ π(·|S): one forward for all runs (idle runs' rows are zeros).
        let mut states = vec![0.0f32; r_len * obs_dim];
        for (k, p) in playing.iter().enumerate() {
            if let Some(p) = p {
                states[k * obs_dim..(k + 1) * obs_dim].copy_from_slice(&p.obs);
            }
        }
        let logits = batch
            .policy
            .forward(tensor3(states, r_len, 1, obs_dim, &device));
        let host_logits = to_host(logits.clone());
        let mut steps = Vec::with_capacity(r_len);
        for (k, &r) in positions.iter().enumerate() {
            let run = &mut runs[r];
            let step = playing[k].as_ref().map(|_| {
                let row = &host_logits[k * actions..(k + 1) * actions];
                let (env, rngs) = run.env_rngs();
                let a = sample_action(row, &mut rngs.actions)?;
                Ok::<_, anyhow::Error>((a, env.step(a)?))
            });
            steps.push(match step {
                Some(Err(e)) => {
                    run.diverged(e);
                    playing[k] = None;
                    None
                }
                Some(Ok(s)) => Some(s),
                None => None,
            });
        }

        // v̂(S) and v̂(S′) of every run in one forward.
        let mut pairs = vec![0.0f32; r_len * 2 * obs_dim];
        for (k, step) in steps.iter().enumerate() {
            if let (Some(p), Some((_, s))) = (&playing[k], step) {
                let at = k * 2 * obs_dim;
                pairs[at..at + obs_dim].copy_from_slice(&p.obs);
                pairs[at + obs_dim..at + 2 * obs_dim].copy_from_slice(&s.observation);
            }
        }
        let values = batch
            .value
            .forward(tensor3(pairs, r_len, 2, obs_dim, &device));
        let host_values = to_host(values.clone());

        let mut g_logits = vec![0.0f32; r_len * actions];
        let mut g_values = vec![0.0f32; r_len * 2];
        let stepping: Vec<bool> = steps.iter().map(Option::is_some).collect();
        for (k, step) in steps.iter().enumerate() {
            let (Some(p), Some((a, s))) = (&playing[k], step) else {
                continue;
            };
            let settings = &batch.settings[k];
            let bootstrap = if s.terminated { 0.0 } else { settings.gamma };
            let actor_weight = if settings.textbook.actor_critic_discount_i {
                p.i_factor
            } else {
                1.0
            };
            let (gl, gv) = output_gradients(
                &host_logits[k * actions..(k + 1) * actions],
                [host_values[2 * k], host_values[2 * k + 1]],
                *a,
                s.reward,
                bootstrap,
                actor_weight,
            );
            g_logits[k * actions..(k + 1) * actions].copy_from_slice(&gl);
            g_values[2 * k..2 * k + 2].copy_from_slice(&gv);
        }
        let loss = (logits * tensor3(g_logits, r_len, 1, actions, &device)).sum()
            + (values * tensor3(g_values, r_len, 2, 1, &device)).sum();
        batch.step_networks(loss, &stepping);

        for (k, step) in steps.into_iter().enumerate() {
            let (Some(mut p), Some((_, s))) = (playing[k].take(), step) else {
                continue;
            };
            p.episode.ret += s.reward;
            p.episode.length += 1;
            p.i_factor *= batch.settings[k].gamma;
            if s.terminated || s.truncated {
                runs[positions[k]].episode_done(p.episode, batch, k);
            } else {
                p.obs = s.observation;
                playing[k] = Some(p);
            }
        }
    }
}
