//! What both algorithms share: the agent (two Burn networks, each with its own optimiser and
//! learning rate), host-side action sampling, and the per-episode result.
//!
//! The algorithms themselves live in [`reinforce`] and [`actor_critic`], each readable top
//! to bottom in one function.

pub mod actor_critic;
pub mod reinforce;

use crate::config::{Algorithm, Config, OptimizerConfig, OptimizerKind, TextbookConfig};
use crate::env::Env;
use crate::nets::{InferenceMlp, Mlp, PolicyNet, PolicyNetConfig, ValueNet, ValueNetConfig};
use crate::optim::{AdamHyper, NetOptimizer, Rule};
use crate::rng::{PgrlRng, RunRngs, init_rng};
use anyhow::{Result, bail};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand::RngExt;

/// The outcome of one training episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeResult {
    /// Undiscounted return (sum of rewards), the figure every report uses.
    pub ret: f64,
    /// Number of steps.
    pub length: usize,
}

/// Hyperparameters an update reads (copied from the config so the algorithms need nothing
/// else).
#[derive(Debug, Clone, Copy)]
pub struct AgentSettings {
    pub algorithm: Algorithm,
    pub gamma: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub textbook: TextbookConfig,
    pub entropy_coef: f64,
}

impl AgentSettings {
    /// The settings of the episode that follows `episodes_done` episodes (learning rates
    /// and entropy bonus follow their schedules).
    pub fn for_episode(config: &Config, episodes_done: usize) -> Self {
        Self {
            algorithm: config.algorithm,
            gamma: config.gamma,
            actor_lr: config.actor_optimizer.lr_at(episodes_done),
            critic_lr: config.critic_optimizer.lr_at(episodes_done),
            textbook: config.textbook,
            entropy_coef: config.entropy_coef_at(episodes_done),
        }
    }
}

/// The learner: policy π(a|s,θ) and value v̂(s,w), each with its own optimiser.
pub struct Agent {
    pub policy: PolicyNet,
    pub value: ValueNet,
    pub actor_opt: NetOptimizer,
    pub critic_opt: NetOptimizer,
    pub settings: AgentSettings,
    /// The autodiff device the networks train on.
    pub device: Device,
    pub obs_dim: usize,
    pub num_actions: usize,
}

/// The update rule of one network's optimiser config (Adam's hyperparameters in f32, as
/// Burn's `AdamConfig` holds them).
pub fn optimizer_rule(config: &OptimizerConfig) -> Rule {
    match config.kind {
        OptimizerKind::Adam => Rule::Adam(AdamHyper {
            beta1: config.beta1 as f32,
            beta2: config.beta2 as f32,
            epsilon: config.epsilon as f32,
        }),
        OptimizerKind::Sgd => Rule::Sgd,
    }
}

impl Agent {
    /// A fresh agent for `config` on an env with the given sizes; initial weights come from
    /// the run's own init stream of `seed` (policy first, then value).
    pub fn new(config: &Config, obs_dim: usize, num_actions: usize, seed: u64) -> Self {
        let device = config.device.autodiff();
        let mut rng = init_rng(seed);
        let policy = PolicyNetConfig::from_network(obs_dim, num_actions, &config.policy)
            .init(&device, &mut rng);
        let value = ValueNetConfig::from_network(obs_dim, &config.value).init(&device, &mut rng);
        Self {
            policy,
            value,
            actor_opt: NetOptimizer::new(vec![optimizer_rule(&config.actor_optimizer)]),
            critic_opt: NetOptimizer::new(vec![optimizer_rule(&config.critic_optimizer)]),
            settings: AgentSettings::for_episode(config, 0),
            device,
            obs_dim,
            num_actions,
        }
    }

    /// One training episode with the configured algorithm.
    pub fn train_episode(
        &mut self,
        env: &mut dyn Env,
        rngs: &mut RunRngs,
    ) -> Result<EpisodeResult> {
        match self.settings.algorithm {
            Algorithm::Reinforce => reinforce::train_episode(self, env, rngs),
            Algorithm::ActorCritic => actor_critic::train_episode(self, env, rngs),
        }
    }

    /// One backward pass through the sum of the critic and actor losses (they share no
    /// parameters, so each network gets exactly its own loss's gradient), then one step of
    /// each network's own optimiser with its own learning rate.
    pub fn step_networks(&mut self, loss: Tensor<1>) {
        let mut grads = loss.backward();
        let mut actor_grads = GradientsParams::from_module(&mut grads, &self.policy);
        let mut critic_grads = GradientsParams::from_module(&mut grads, &self.value);
        let s = self.settings;
        // By value, not cloned: see `Mlp::placeholder`.
        let placeholder = || Mlp::placeholder();
        let policy = std::mem::replace(&mut self.policy, PolicyNet { mlp: placeholder() });
        self.policy = self
            .actor_opt
            .step(&[s.actor_lr], &[true], policy, &mut actor_grads);
        let value = std::mem::replace(&mut self.value, ValueNet { mlp: placeholder() });
        self.value = self
            .critic_opt
            .step(&[s.critic_lr], &[true], value, &mut critic_grads);
    }

    /// The policy without autodiff, for rollouts and evaluation (no graph is built).
    pub fn inference_policy(&self) -> InferenceMlp {
        InferenceMlp::new(&self.policy.mlp)
    }
}

/// Total entropy Σ_rows H(π(·|s)) of a batch of log-probabilities `[batch, actions]`.
pub fn entropy(log_probs: Tensor<2>) -> Tensor<1> {
    (log_probs.clone().exp() * log_probs).sum().neg()
}

/// The gradient with respect to one row of logits of a loss that depends on them only
/// through `log_softmax(logits)`, given the loss's gradient `upstream` with respect to those
/// log-probabilities. It replays, on the host and in the same order, the f32 operations of
/// Burn's autodiff backward through its log-softmax (`x − max`, `exp`, row sum, `log`,
/// subtraction), so the result is the one Burn computes bit for bit:
/// g_i = u_i + ((−Σ_j u_j) · (1/Σ_j e_j)) · e_i with e_j = exp(x_j − max x).
/// Both sums run in index order, as both Burn CPU devices reduce rows this short (flex's
/// SIMD row sum only splits rows of at least one vector width, 8 on AVX2); every pgrl env
/// has at most 4 actions.
pub fn log_softmax_backward(logits: &[f32], upstream: &[f32], out: &mut Vec<f32>) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exps = logits.iter().map(|&l| (l - max).exp());
    let total = exps.clone().fold(0.0f32, |acc, e| acc + e);
    let upstream_total = upstream.iter().fold(0.0f32, |acc, &u| acc + -u);
    let through_normaliser = upstream_total * (1.0 / total);
    out.extend(
        upstream
            .iter()
            .zip(exps)
            .map(|(&u, e)| u + through_normaliser * e),
    );
}

/// A `[rows, cols]` float tensor from host data.
pub fn tensor2(data: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

/// A `[n]` float tensor from host data.
pub fn tensor1(data: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = data.len();
    Tensor::from_data(TensorData::new(data, [n]), device)
}

/// Copies a tensor's values to the host.
pub fn to_host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("pgrl tensors are float32")
}

/// Softmax of one row of logits, on the host in float64 (no extra tensor ops).
pub fn softmax_host(logits: &[f32]) -> Vec<f64> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let exps: Vec<f64> = logits.iter().map(|&l| (l as f64 - max).exp()).collect();
    let total: f64 = exps.iter().sum();
    exps.into_iter().map(|e| e / total).collect()
}

/// Draws an action from `logits` (softmax) with one uniform draw from `rng`; non-finite
/// logits (a diverged network) are an error.
pub fn sample_action(logits: &[f32], rng: &mut PgrlRng) -> Result<usize> {
    if logits.iter().any(|l| !l.is_finite()) {
        bail!("the policy produced non-finite logits {logits:?} (learning rate too high?)");
    }
    let probs = softmax_host(logits);
    let u: f64 = rng.random();
    let mut cumulative = 0.0;
    for (a, p) in probs.iter().enumerate() {
        cumulative += p;
        if u < cumulative {
            return Ok(a);
        }
    }
    // Rounding left the cumulative sum a hair below 1: take the last possible action.
    Ok(probs.iter().rposition(|&p| p > 0.0).unwrap_or(0))
}

/// The arg-max action (ties to the lowest index).
pub fn greedy_action(logits: &[f32]) -> usize {
    let mut best = 0;
    for (a, &l) in logits.iter().enumerate() {
        if l > logits[best] {
            best = a;
        }
    }
    best
}

/// Logits of one observation under an inference (non-autodiff) policy.
pub fn policy_logits(policy: &InferenceMlp, obs: &[f32], device: &Device) -> Vec<f32> {
    to_host(policy.forward(tensor2(obs.to_vec(), 1, obs.len(), device)))
}
