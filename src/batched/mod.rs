//! Many seeds for the price of one: R runs of the same network shapes trained as one
//! batched Burn program.
//!
//! On networks this small an update costs per-op overhead, not arithmetic, so one op over
//! R runs costs little more than one op over one run. [`Batch`] stacks R runs' networks
//! (every parameter gets a leading run dimension, see [`nets`]) and optimisers (per-run
//! learning rate, step count and moments, see `optim.rs`); [`actor_critic`] and
//! [`reinforce`] train every run in lockstep. Each run keeps its own env, RNG streams,
//! episode counter and checkpoint file, and is at every moment exactly a one-run
//! [`Agent`] ([`Batch::agent`]): checkpoints are the one-run format, so a batched
//! experiment resumes unbatched and vice versa.
//!
//! What each run computes (tests/batched.rs): one-step actor-critic is the one-run
//! computation bit for bit on both devices (the batched matmuls run each run's slice with
//! the one-run shapes). REINFORCE pads the runs' episodes to the longest one (the padding
//! is masked: zero gradient); that is bit-identical on ndarray, while flex's matmul rounds
//! some rows differently when the row count changes, so there a batched REINFORCE run
//! matches its one-run twin to float rounding only (≈1e-7 relative per update) and its
//! rounding depends on the other runs' episode lengths. Automatic batching (`batched`
//! unset) is used only where it is faster and exact: actor-critic ([`auto_batches`]).

pub mod actor_critic;
pub mod nets;
pub mod reinforce;

use crate::algo::{Agent, AgentSettings, EpisodeResult};
use crate::config::{Algorithm, Config};
use crate::env::Env;
use crate::nets::{PolicyNet, ValueNet};
use crate::optim::NetOptimizer;
use crate::rng::RunRngs;
use anyhow::{Result, bail};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use nets::BatchedMlp;

/// R runs' agents as one: stacked networks and optimisers, and each run's settings.
pub struct Batch {
    pub policy: BatchedMlp,
    pub value: BatchedMlp,
    pub actor_opt: NetOptimizer,
    pub critic_opt: NetOptimizer,
    /// Per run (learning rates, γ, textbook switches may differ between runs).
    pub settings: Vec<AgentSettings>,
    /// The autodiff device.
    pub device: Device,
    pub obs_dim: usize,
    pub num_actions: usize,
}

/// A run of a batch as the batched algorithms see it; the trainer implements it.
pub trait BatchRun {
    /// The run's env and random streams.
    fn env_rngs(&mut self) -> (&mut dyn Env, &mut RunRngs);
    /// Whether the run should play another episode (else it leaves the batch).
    fn wants_episode(&self) -> bool;
    /// The run's settings for the episode it starts next, where they follow a schedule
    /// (learning-rate annealing); `None` keeps them as they are.
    fn next_episode_settings(&self) -> Option<AgentSettings> {
        None
    }
    /// Records a finished episode; run `index` of `batch` holds its networks (to
    /// checkpoint; a run that cannot save leaves the batch).
    fn episode_done(&mut self, episode: EpisodeResult, batch: &Batch, index: usize);
    /// The run's networks diverged: it wants no more episodes.
    fn diverged(&mut self, error: anyhow::Error);
    /// The run leaves the batch for good (done, stopped or failed); run `index` of `batch`
    /// holds its final networks (to checkpoint).
    fn leave(&mut self, batch: &Batch, index: usize);
}

/// `runs[positions[k]]` is the batch's run k; runs that leave are dropped from both. At the
/// start every run of `runs` is in the batch, in order.
pub fn all_positions(batch: &Batch, runs: &[impl BatchRun]) -> Vec<usize> {
    assert_eq!(
        runs.len(),
        batch.runs(),
        "one BatchRun per run of the batch"
    );
    (0..runs.len()).collect()
}

/// Hands the runs that want no more episodes (`idle`) their final networks and removes
/// them from the batch, since a run that stays in it still costs its share of every
/// batched op. `positions[i]` is the index in `runs` of the batch's run `i`; `playing`
/// holds one entry per batch run. Returns false once no run is left.
pub fn drop_idle<R: BatchRun, P>(
    batch: &mut Batch,
    runs: &mut [R],
    positions: &mut Vec<usize>,
    playing: &mut Vec<Option<P>>,
) -> Result<bool> {
    let keep: Vec<bool> = playing.iter().map(Option::is_some).collect();
    if keep.iter().all(|&k| k) {
        return Ok(true);
    }
    for (i, &k) in positions.iter().enumerate() {
        if !keep[i] {
            runs[k].leave(batch, i);
        }
    }
    let mut i = 0;
    positions.retain(|_| (keep[i], i += 1).0);
    playing.retain(Option::is_some);
    if positions.is_empty() {
        return Ok(false);
    }
    batch.retain(&keep)?;
    Ok(true)
}

/// Whether `config`'s runs can be trained batched, and why not.
pub fn unsupported(config: &Config) -> Option<&'static str> {
    (config.entropy_coef > 0.0).then_some("an entropy bonus (entropy_coef > 0)")
}

/// Whether automatic batching (`batched` unset) may batch `config`'s runs: where batching
/// is both faster and the one-run computation bit for bit — one-step actor-critic (an
/// update per step: per-op overhead dominates and is shared by the batch). REINFORCE's
/// update is one larger product per episode whose cost grows with the runs (and with the
/// padding), so batching it was not faster in `pgrl bench --batch-runs` (BENCHMARKS.md);
/// `batched: true` still batches it.
pub fn auto_batches(config: &Config) -> bool {
    config.algorithm == Algorithm::ActorCritic
}

impl Batch {
    /// Stacks one-run agents (same env and network shapes) into one batch.
    pub fn from_agents(agents: &[&Agent]) -> Result<Self> {
        let first = agents.first().expect("a batch has at least one run");
        for a in agents {
            if a.policy.mlp.hidden_sizes() != first.policy.mlp.hidden_sizes()
                || a.value.mlp.hidden_sizes() != first.value.mlp.hidden_sizes()
                || (a.obs_dim, a.num_actions) != (first.obs_dim, first.num_actions)
            {
                bail!("runs of one batch must have the same network shapes");
            }
        }
        let device = first.device.clone();
        let policies: Vec<_> = agents.iter().map(|a| &a.policy.mlp).collect();
        let values: Vec<_> = agents.iter().map(|a| &a.value.mlp).collect();
        let actor_opts: Vec<_> = agents.iter().map(|a| &a.actor_opt).collect();
        let critic_opts: Vec<_> = agents.iter().map(|a| &a.critic_opt).collect();
        Ok(Self {
            policy: BatchedMlp::stack(&policies, &device),
            value: BatchedMlp::stack(&values, &device),
            actor_opt: NetOptimizer::stack(&actor_opts)?,
            critic_opt: NetOptimizer::stack(&critic_opts)?,
            settings: agents.iter().map(|a| a.settings).collect(),
            obs_dim: first.obs_dim,
            num_actions: first.num_actions,
            device,
        })
    }

    pub fn runs(&self) -> usize {
        self.settings.len()
    }

    /// Run `run` as a one-run agent (a copy: for checkpoints and evaluation).
    pub fn agent(&self, run: usize) -> Agent {
        Agent {
            policy: PolicyNet {
                mlp: self.policy.unstack(run, &self.device),
            },
            value: ValueNet {
                mlp: self.value.unstack(run, &self.device),
            },
            actor_opt: self.actor_opt.run_optimizer(run),
            critic_opt: self.critic_opt.run_optimizer(run),
            settings: self.settings[run],
            device: self.device.clone(),
            obs_dim: self.obs_dim,
            num_actions: self.num_actions,
        }
    }

    /// Keeps only the runs marked in `keep`, in order (each exactly as it was).
    pub fn retain(&mut self, keep: &[bool]) -> Result<()> {
        let agents: Vec<Agent> = (0..self.runs())
            .filter(|&k| keep[k])
            .map(|k| self.agent(k))
            .collect();
        *self = Batch::from_agents(&agents.iter().collect::<Vec<_>>())?;
        Ok(())
    }

    /// One backward pass through the sum of all runs' losses (no parameter is shared, so
    /// each run's slice gets exactly its own loss's gradient), then one optimiser step of
    /// each run marked in `stepping`, with its own learning rates.
    pub fn step_networks(&mut self, loss: Tensor<1>, stepping: &[bool]) {
        let mut grads = loss.backward();
        let mut actor_grads = GradientsParams::from_module(&mut grads, &self.policy);
        let mut critic_grads = GradientsParams::from_module(&mut grads, &self.value);
        let actor_lrs: Vec<f64> = self.settings.iter().map(|s| s.actor_lr).collect();
        let critic_lrs: Vec<f64> = self.settings.iter().map(|s| s.critic_lr).collect();
        // By value, not cloned: see `Mlp::placeholder`.
        let policy = std::mem::replace(&mut self.policy, BatchedMlp::placeholder());
        self.policy = self
            .actor_opt
            .step(&actor_lrs, stepping, policy, &mut actor_grads);
        let value = std::mem::replace(&mut self.value, BatchedMlp::placeholder());
        self.value = self
            .critic_opt
            .step(&critic_lrs, stepping, value, &mut critic_grads);
    }
}

/// A `[runs, rows, cols]` float tensor from host data.
pub fn tensor3(
    data: Vec<f32>,
    runs: usize,
    rows: usize,
    cols: usize,
    device: &Device,
) -> Tensor<3> {
    Tensor::from_data(TensorData::new(data, [runs, rows, cols]), device)
}
