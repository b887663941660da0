//! Advantages of a rollout: GAE(λ) (Schulman et al. 2016) and n-step returns.
//!
//! For one env's steps t = 0 … T−1 of a rollout:
//! δ_t = R_{t+1} + γ (1 − terminated_t) v̂(S′_t) − v̂(S_t), where S′_t is the state the step
//! led to — the next state of the rollout, the state after the rollout for its last step,
//! or the final observation of an episode the time limit **truncated** (not terminal: it is
//! bootstrapped from, as every pgrl algorithm does). Then
//! Â_t = δ_t + γλ (1 − ended_t) Â_{t+1}, where an episode ends by termination or truncation,
//! and the value target is Â_t + v̂(S_t). λ = 1 is the n-step return from t to the end of the
//! rollout (or of the episode) minus v̂(S_t): the A2C paper's advantage.

use super::batch::Batch;
use super::learner::Cohort;
use crate::nets::{StackedValue, tensor3, to_host};
use crate::recurrent::{Resets, state_tensor};
use burn::module::Module;
use burn::tensor::Device;

/// Fills each run's v̂_old(S_t), Â_t and value targets (`n_envs` envs, GAE's `lambda`): the
/// values of the rollout's states, of the states after it and of each truncated episode's
/// final observation, without autodiff ([`values`], or [`recurrent_values`]), then [`gae`]
/// per env.
pub fn estimate(cohort: &Cohort, batches: &mut [Option<Batch>], n_envs: usize, lambda: f64) {
    let rows = batches.iter().flatten().map(Batch::rows).max().unwrap_or(0);
    let n_steps = rows / n_envs;
    let most_truncated = batches
        .iter()
        .flatten()
        .map(|b| b.truncated.len())
        .max()
        .unwrap_or(0);
    let (values, final_values) = if cohort.value.memory.is_some() {
        recurrent_values(cohort, batches, n_envs, rows, most_truncated)
    } else {
        self::values(cohort, batches, n_envs, rows, most_truncated)
    };
    for (k, b) in batches.iter_mut().enumerate() {
        let Some(b) = b else { continue };
        let v = &values[k * (rows + n_envs)..(k + 1) * (rows + n_envs)];
        let mut next = v[n_envs..].to_vec();
        for (j, (row, _)) in b.truncated.iter().enumerate() {
            next[*row] = final_values[k * most_truncated + j];
        }
        let (mut adv, mut targets) = (vec![0.0f32; rows], vec![0.0f32; rows]);
        fn column<T: Copy>(xs: &[T], i: usize, n: usize) -> Vec<T> {
            xs.iter().skip(i).step_by(n).copied().collect()
        }
        for i in 0..n_envs {
            let (a, t) = gae(
                &EnvSteps {
                    rewards: &column(&b.rewards, i, n_envs),
                    values: &column(&v[..rows], i, n_envs),
                    next_values: &column(&next, i, n_envs),
                    terminated: &column(&b.terminated, i, n_envs),
                    ended: &column(&b.ended, i, n_envs),
                },
                cohort.settings[k].gamma,
                lambda,
            );
            for step in 0..n_steps {
                adv[step * n_envs + i] = a[step];
                targets[step * n_envs + i] = t[step];
            }
        }
        b.values = v[..rows].to_vec();
        b.advantages = adv;
        b.targets = targets;
    }
}

/// Each run's values `[rows + n_envs]` (the rollout's states, then the states after it)
/// and `[most_truncated]` (the truncated episodes' final observations): two stacked
/// forwards.
fn values(
    cohort: &Cohort,
    batches: &[Option<Batch>],
    n_envs: usize,
    rows: usize,
    most_truncated: usize,
) -> (Vec<f32>, Vec<f32>) {
    let (r_len, obs_dim) = (cohort.runs(), cohort.obs_dim);
    let plain = cohort.device.clone().without_autodiff();
    let value = cohort.value.valid();
    let mut input = vec![0.0f32; r_len * (rows + n_envs) * obs_dim];
    let mut finals = vec![0.0f32; r_len * most_truncated.max(1) * obs_dim];
    for (k, b) in batches.iter().enumerate() {
        let Some(b) = b else { continue };
        let at = k * (rows + n_envs) * obs_dim;
        input[at..at + rows * obs_dim].copy_from_slice(&b.states);
        input[at + rows * obs_dim..at + (rows + n_envs) * obs_dim].copy_from_slice(&b.last_states);
        for (j, (_, obs)) in b.truncated.iter().enumerate() {
            let at = (k * most_truncated + j) * obs_dim;
            finals[at..at + obs_dim].copy_from_slice(obs);
        }
    }
    let values = to_host(value.forward(tensor3(input, r_len, rows + n_envs, obs_dim, &plain)));
    let final_values = if most_truncated > 0 {
        to_host(value.forward(tensor3(finals, r_len, most_truncated, obs_dim, &plain)))
    } else {
        Vec::new()
    };
    (values, final_values)
}

/// Each env's episode-start flags of a rollout, step-major (row t·N + i: env i's episode
/// ended at step t − 1, so its state is zeroed before step t).
pub fn episode_starts(batch: &Batch, n_envs: usize) -> Vec<bool> {
    let mut starts = vec![false; batch.rows()];
    let rows = batch.rows();
    starts[n_envs..].copy_from_slice(&batch.ended[..rows - n_envs]);
    starts
}

/// [`values`] of a recurrent value: the rollout unrolled from each env's state at its
/// start (zeroed where episodes start), the states after it bootstrapped from the state
/// the rollout left (zeroed where the last step ended an episode: what each env's value
/// state is from then on, saved in `value_memory_after`), and each truncated episode's final
/// observation from the state after its last step.
fn recurrent_values(
    cohort: &Cohort,
    batches: &mut [Option<Batch>],
    n_envs: usize,
    rows: usize,
    most_truncated: usize,
) -> (Vec<f32>, Vec<f32>) {
    let (r_len, obs_dim) = (cohort.runs(), cohort.obs_dim);
    let s = cohort.state_sizes()[1];
    let plain = cohort.device.clone().without_autodiff();
    let value = cohort.value.valid();
    let hidden = value.memory.as_ref().expect("a recurrent value").hidden();
    let mut input = vec![0.0f32; r_len * rows * obs_dim];
    let mut start = vec![0.0f32; r_len * n_envs * s];
    let mut last = vec![0.0f32; r_len * n_envs * obs_dim];
    let mut starts = Vec::with_capacity(r_len);
    for (k, b) in batches.iter().enumerate() {
        let Some(b) = b else {
            starts.push(None);
            continue;
        };
        input[k * rows * obs_dim..(k + 1) * rows * obs_dim].copy_from_slice(&b.states);
        start[k * n_envs * s..(k + 1) * n_envs * s].copy_from_slice(&b.value_memory);
        last[k * n_envs * obs_dim..(k + 1) * n_envs * obs_dim].copy_from_slice(&b.last_states);
        starts.push(Some(episode_starts(b, n_envs)));
    }
    let resets = Resets::new(&starts, &plain);
    let (out, unrolled) = value.forward_sequence(
        tensor3(input, r_len, rows, obs_dim, &plain),
        state_tensor(start, r_len, n_envs, &plain),
        resets.as_ref(),
        n_envs,
    );
    let rollout_values = to_host(out);
    let mut carried = to_host(unrolled.last);
    for (k, b) in batches.iter_mut().enumerate() {
        let Some(b) = b else { continue };
        let run = &mut carried[k * n_envs * s..(k + 1) * n_envs * s];
        for (i, state) in run.chunks_exact_mut(s).enumerate() {
            if b.ended[rows - n_envs + i] {
                state.fill(0.0);
            }
        }
        b.value_memory_after = run.to_vec();
    }
    let after = one_step(&value, last, carried, r_len, n_envs, obs_dim, &plain);
    let mut values = Vec::with_capacity(r_len * (rows + n_envs));
    for k in 0..r_len {
        values.extend_from_slice(&rollout_values[k * rows..(k + 1) * rows]);
        values.extend_from_slice(&after[k * n_envs..(k + 1) * n_envs]);
    }
    if most_truncated == 0 {
        return (values, Vec::new());
    }
    // The state after each truncated step: h, then an LSTM's c.
    let h = to_host(unrolled.hidden);
    let c = unrolled.cells.map(to_host);
    let mut finals = vec![0.0f32; r_len * most_truncated * obs_dim];
    let mut states = vec![0.0f32; r_len * most_truncated * s];
    for (k, b) in batches.iter().enumerate() {
        let Some(b) = b else { continue };
        for (j, (row, obs)) in b.truncated.iter().enumerate() {
            let at = k * most_truncated + j;
            finals[at * obs_dim..(at + 1) * obs_dim].copy_from_slice(obs);
            let from = (k * rows + row) * hidden;
            let state = &mut states[at * s..(at + 1) * s];
            state[..hidden].copy_from_slice(&h[from..from + hidden]);
            if let Some(c) = &c {
                state[hidden..].copy_from_slice(&c[from..from + hidden]);
            }
        }
    }
    let final_values = one_step(
        &value,
        finals,
        states,
        r_len,
        most_truncated,
        obs_dim,
        &plain,
    );
    (values, final_values)
}

/// The values of `n` observations per run, each from its own state (one step of the
/// memory).
fn one_step(
    value: &StackedValue,
    obs: Vec<f32>,
    states: Vec<f32>,
    r_len: usize,
    n: usize,
    obs_dim: usize,
    device: &Device,
) -> Vec<f32> {
    let (out, _) = value.forward_sequence(
        tensor3(obs, r_len, n, obs_dim, device),
        state_tensor(states, r_len, n, device),
        None,
        n,
    );
    to_host(out)
}

/// One env's rollout, as the advantage needs it (index t = step).
pub struct EnvSteps<'a> {
    pub rewards: &'a [f64],
    /// v̂(S_t).
    pub values: &'a [f32],
    /// v̂(S′_t) (see the module docs; anything after a termination, it is not used).
    pub next_values: &'a [f32],
    pub terminated: &'a [bool],
    /// Terminated or truncated.
    pub ended: &'a [bool],
}

/// Â_t and the value targets Â_t + v̂(S_t) of one env's rollout, in f64 (then f32).
pub fn gae(steps: &EnvSteps<'_>, gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
    let n = steps.rewards.len();
    let (mut advantages, mut targets) = (vec![0.0f32; n], vec![0.0f32; n]);
    let mut next_advantage = 0.0f64;
    for t in (0..n).rev() {
        let bootstrap = if steps.terminated[t] {
            0.0
        } else {
            gamma * f64::from(steps.next_values[t])
        };
        let value = f64::from(steps.values[t]);
        let delta = steps.rewards[t] + bootstrap - value;
        let carry = if steps.ended[t] { 0.0 } else { next_advantage };
        let advantage = delta + gamma * lambda * carry;
        advantages[t] = advantage as f32;
        targets[t] = (advantage + value) as f32;
        next_advantage = advantage;
    }
    (advantages, targets)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Worked by hand: three steps, the second ends its episode by truncation (bootstrapped
    /// from its final observation's value) and cuts the trace.
    #[test]
    fn gae_by_hand() {
        let steps = EnvSteps {
            rewards: &[1.0, 2.0, 0.5],
            values: &[0.5, 1.0, 2.0],
            next_values: &[1.0, 4.0, 3.0],
            terminated: &[false, false, false],
            ended: &[false, true, false],
        };
        let (g, l) = (0.9, 0.5);
        let (adv, targets) = gae(&steps, g, l);
        let d2 = 0.5 + 0.9 * 3.0 - 2.0;
        let d1 = 2.0 + 0.9 * 4.0 - 1.0;
        let d0 = 1.0 + 0.9 * 1.0 - 0.5;
        let expected = [d0 + g * l * d1, d1, d2];
        for t in 0..3 {
            assert!((f64::from(adv[t]) - expected[t]).abs() < 1e-6, "t={t}");
            assert!((f64::from(targets[t]) - (expected[t] + steps.values[t] as f64)).abs() < 1e-6);
        }
    }

    /// λ = 1 is the discounted return to the end of the rollout, bootstrapped there, minus
    /// v̂(S_t); a termination bootstraps from nothing.
    #[test]
    fn lambda_one_is_the_n_step_return() {
        let steps = EnvSteps {
            rewards: &[1.0, 1.0, 1.0, 1.0],
            values: &[0.2, 0.4, 0.6, 0.8],
            next_values: &[0.4, 0.6, 9.0, 5.0],
            terminated: &[false, false, true, false],
            ended: &[false, false, true, false],
        };
        let (adv, targets) = gae(&steps, 0.5, 1.0);
        let returns = [1.0 + 0.5 + 0.25, 1.0 + 0.5, 1.0, 1.0 + 0.5 * 5.0];
        for t in 0..4 {
            assert!((f64::from(targets[t]) - returns[t]).abs() < 1e-6, "t={t}");
            assert!((f64::from(adv[t]) - (returns[t] - steps.values[t] as f64)).abs() < 1e-6);
        }
    }
}
