//! What both algorithms share: the learner of R runs trained in lockstep (a [`Cohort`]; one
//! run is a cohort of one), the one-run form of a run's learner ([`Agent`]: what a
//! checkpoint holds and evaluation loads), host-side action sampling, and the host-side
//! gradient of the log-softmax and the entropy bonus.
//!
//! The algorithms themselves live in [`reinforce`] and [`actor_critic`], each written once
//! over R runs (as CleanRL writes PPO once over `num_envs`) and readable top to bottom.
//!
//! Why R runs at once: on networks this small an update costs per-op overhead, not
//! arithmetic, so one op over R runs costs little more than one op over one run. Every
//! parameter gets a leading run dimension ([`StackedMlp`]) and the optimisers keep per-run
//! learning rates, step counts and moments (`optim.rs`). Each run keeps its own env, RNG
//! streams, episode counter, settings and files, and is at every moment exactly a one-run
//! [`Agent`] ([`Cohort::agent`]): a run's results depend only on its config and seed, not
//! on which runs share its cohort (tests/cohort.rs says how exactly on each device).

pub mod a2c;
pub mod actor_critic;
pub mod advantage;
pub mod distribution;
pub mod minibatch;
pub mod ppo;
pub mod reinforce;
pub mod rollout;

use crate::config::{Algorithm, Config, OptimizerConfig, OptimizerKind, TextbookConfig};
use crate::diagnostics::EpisodeDiagnostics;
use crate::env::Action;
use crate::env::{Env, EnvShape};
use crate::nets::{
    InferenceMlp, PolicyNet, PolicyNetConfig, StackedMlp, StackedPolicy, ValueNet, ValueNetConfig,
};
use crate::normalize::RunningMeanStd;
use crate::optim::{AdamHyper, NetOptimizer, Rule};
use crate::rng::{PgrlRng, RunRngs, init_rng};
use crate::subnormals::FlushSubnormals;
use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use distribution::PolicyHead;
use rand::RngExt;

/// The outcome of one training episode.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EpisodeResult {
    /// Undiscounted return (sum of rewards), the figure every report uses.
    pub ret: f64,
    /// Number of steps.
    pub length: usize,
    pub diagnostics: EpisodeDiagnostics,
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
    /// actor-critic-traces: (λ_θ, λ_w).
    pub traces: Option<(f64, f64)>,
}

impl AgentSettings {
    /// The settings of the episode that follows `episodes_done` episodes of `env_steps` env
    /// steps in all (learning rates and entropy bonus follow their schedules).
    pub fn for_episode(config: &Config, episodes_done: usize, env_steps: u64) -> Self {
        Self {
            algorithm: config.algorithm,
            gamma: config.gamma,
            actor_lr: config.actor_optimizer.lr_at(episodes_done, env_steps),
            critic_lr: config.critic_optimizer.lr_at(episodes_done, env_steps),
            textbook: config.textbook,
            entropy_coef: config.entropy_coef_at(episodes_done, env_steps),
            traces: config.traces.map(|t| (t.lambda_actor, t.lambda_critic)),
        }
    }
}

/// One run's learner: policy π(a|s,θ) and value v̂(s,w), each with its own optimiser. This
/// is what a checkpoint stores and evaluation loads; training stacks agents into a
/// [`Cohort`].
pub struct Agent {
    pub policy: PolicyNet,
    pub value: ValueNet,
    pub actor_opt: NetOptimizer,
    pub critic_opt: NetOptimizer,
    pub settings: AgentSettings,
    /// The autodiff device the networks train on.
    pub device: Device,
    pub obs_dim: usize,
    /// What the policy's outputs mean (its distribution over the env's actions).
    pub head: PolicyHead,
    /// The observation statistics of a run that normalises observations (a2c, ppo), as its
    /// checkpoint holds them: what the policy was trained to see.
    pub observation_stats: Option<RunningMeanStd>,
}

/// A policy that does not learn (evaluation, rendering, benchmarks): the network without
/// autodiff, its distribution, and the run's observation normalisation, if it has one.
pub struct InferencePolicy {
    pub net: InferenceMlp,
    pub head: PolicyHead,
    /// A Gaussian policy's state-independent log σ (empty otherwise).
    pub log_std: Vec<f32>,
    pub observation_stats: Option<RunningMeanStd>,
}

impl InferencePolicy {
    /// The network's outputs (logits, or a Gaussian's parameters) for one observation (as
    /// the env gives it).
    pub fn logits(&self, obs: &[f32], device: &Device) -> Vec<f32> {
        let mut seen = obs.to_vec();
        if let Some(stats) = &self.observation_stats {
            stats.normalize(&mut seen);
        }
        let n = seen.len();
        to_host(self.net.forward(tensor2(seen, 1, n, device)))
    }

    /// The action for one observation: greedy, or drawn from `rng`.
    pub fn act(
        &self,
        obs: &[f32],
        greedy: bool,
        rng: &mut PgrlRng,
        device: &Device,
    ) -> Result<Action> {
        let row = self.logits(obs, device);
        if greedy {
            Ok(self.head.greedy(&row))
        } else {
            Ok(self.head.sample(&row, &self.log_std, rng)?.action)
        }
    }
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

/// A fresh one-run optimiser of one network's optimiser config, with its gradient-norm
/// bound.
pub fn optimizer(config: &OptimizerConfig) -> NetOptimizer {
    NetOptimizer::new(vec![optimizer_rule(config)]).with_max_grad_norms(vec![config.max_grad_norm])
}

impl Agent {
    /// A fresh agent for `config` on an env of `obs_dim` observations whose actions `head`
    /// describes ([`PolicyHead::new`]); initial weights come from the run's own init stream
    /// of `seed` (policy first, then value).
    pub fn new(config: &Config, obs_dim: usize, head: PolicyHead, seed: u64) -> Self {
        let device = config.device.autodiff();
        let mut rng = init_rng(seed);
        let mut shape = PolicyNetConfig::from_network(obs_dim, head.outputs(), &config.policy);
        // A Gaussian's log σ: a vector, or a head whose biases start at the initial log σ.
        match head.gaussian() {
            Some(g) if g.state_dependent => shape.log_std_head = Some((g.dim, g.log_std_init)),
            Some(g) => shape.log_std = Some((g.dim, g.log_std_init)),
            None => {}
        }
        let policy = shape.init(&device, &mut rng);
        let value = ValueNetConfig::from_network(obs_dim, &config.value).init(&device, &mut rng);
        Self {
            policy,
            value,
            actor_opt: optimizer(&config.actor_optimizer),
            critic_opt: optimizer(&config.critic_optimizer),
            settings: AgentSettings::for_episode(config, 0, 0),
            device,
            obs_dim,
            head,
            observation_stats: None,
        }
    }

    /// A fresh agent for `config` on `env` (its sizes and action space); a policy
    /// distribution that does not fit the env's actions is an error naming the key.
    pub fn for_env(config: &Config, env: &dyn Env, seed: u64) -> Result<Self> {
        Self::for_shape(config, &EnvShape::of(env), seed)
    }

    /// A fresh agent for `config` on an env of this shape.
    pub fn for_shape(config: &Config, shape: &EnvShape, seed: u64) -> Result<Self> {
        let head = PolicyHead::new(&config.policy, &shape.action_space)?;
        Ok(Self::new(config, shape.observation_dim, head, seed))
    }

    /// The policy without autodiff, for evaluation (no graph is built).
    pub fn inference_policy(&self) -> InferencePolicy {
        InferencePolicy {
            net: InferenceMlp::new(&self.policy.mlp),
            head: self.head.clone(),
            log_std: self.policy.log_std_host(),
            observation_stats: self.observation_stats.clone(),
        }
    }
}

/// R runs' agents as one learner: stacked networks and optimisers, and each run's settings.
pub struct Cohort {
    pub policy: StackedPolicy,
    pub value: StackedMlp,
    pub actor_opt: NetOptimizer,
    pub critic_opt: NetOptimizer,
    /// Per run (learning rates, γ, textbook switches, entropy bonus may differ).
    pub settings: Vec<AgentSettings>,
    /// The autodiff device.
    pub device: Device,
    pub obs_dim: usize,
    pub head: PolicyHead,
}

/// What happens to a run of a cohort besides its episodes, whatever its algorithm: the
/// trainer (and the benchmark) implement it once for [`CohortRun`] and
/// [`RolloutRun`](rollout::RolloutRun).
pub trait RunEvents {
    /// The run failed (its networks diverged, or its env failed): it wants no more
    /// episodes.
    fn failed(&mut self, error: anyhow::Error);
    /// A stop interrupted the run's episode or rollout (`signal::interrupt_episodes`),
    /// which is dropped: the run leaves the cohort at its last checkpoint, since its
    /// networks or random streams are mid-way. [`RunEvents::leave`] follows.
    fn interrupted(&mut self) {}
    /// Whether an episode's error is a stop's doing (an env call a stop cut short), not the
    /// run's failure.
    fn interrupts(&mut self, error: anyhow::Error) {
        if error.is::<crate::signal::Stopped>() {
            self.interrupted();
        } else {
            self.failed(error);
        }
    }
    /// The run leaves the cohort for good (done, stopped or failed); run `index` of
    /// `cohort` holds its final networks (to checkpoint).
    fn leave(&mut self, cohort: &Cohort, index: usize);
}

/// A run of a cohort as the episode algorithms see it; the trainer (and the benchmark)
/// implement it.
pub trait CohortRun: RunEvents {
    /// The run's env and random streams.
    fn env_rngs(&mut self) -> (&mut dyn Env, &mut RunRngs);
    /// Whether the run should play another episode (else it leaves the cohort).
    fn wants_episode(&self) -> bool;
    /// The run's settings for the episode it starts next, where they follow a schedule;
    /// `None` keeps them as they are.
    fn next_episode_settings(&self) -> Option<AgentSettings> {
        None
    }
    /// Records a finished episode; run `index` of `cohort` holds its networks (to
    /// checkpoint; a run that cannot save leaves the cohort).
    fn episode_done(&mut self, episode: EpisodeResult, cohort: &Cohort, index: usize);
}

/// Trains every run until none wants another episode, with the runs' algorithm.
pub fn train(cohort: &mut Cohort, runs: &mut [impl CohortRun]) -> Result<()> {
    match cohort.settings[0].algorithm {
        Algorithm::Reinforce => reinforce::train(cohort, runs),
        Algorithm::ActorCritic | Algorithm::ActorCriticTraces => actor_critic::train(cohort, runs),
        Algorithm::A2c | Algorithm::Ppo => {
            unreachable!("a2c and ppo train through rollout::train")
        }
    }
}

/// Trains every run of a cohort of `a2c` or `ppo` runs until none wants another rollout.
pub fn train_rollouts(
    cohort: &mut Cohort,
    runs: &mut [impl rollout::RolloutRun],
    settings: &crate::config::RolloutSettings,
) -> Result<()> {
    let update: rollout::Update = match cohort.settings[0].algorithm {
        Algorithm::A2c => a2c::update,
        Algorithm::Ppo => ppo::update,
        other => bail!("{} does not learn from rollouts", other.as_str()),
    };
    rollout::train(cohort, runs, settings, update)
}

impl Cohort {
    /// Stacks one-run agents (same env, algorithm and network shapes) into one cohort.
    pub fn from_agents(agents: &[&Agent]) -> Result<Self> {
        let first = agents.first().expect("a cohort has at least one run");
        for a in agents {
            if a.policy.mlp.hidden_sizes() != first.policy.mlp.hidden_sizes()
                || a.value.mlp.hidden_sizes() != first.value.mlp.hidden_sizes()
                || (a.obs_dim, &a.head) != (first.obs_dim, &first.head)
            {
                bail!("runs of one cohort must have the same network shapes");
            }
            if a.settings.algorithm != first.settings.algorithm {
                bail!("runs of one cohort must use the same algorithm");
            }
        }
        let device = first.device.clone();
        let policies: Vec<_> = agents.iter().map(|a| &a.policy).collect();
        let values: Vec<_> = agents.iter().map(|a| &a.value.mlp).collect();
        let actor_opts: Vec<_> = agents.iter().map(|a| &a.actor_opt).collect();
        let critic_opts: Vec<_> = agents.iter().map(|a| &a.critic_opt).collect();
        Ok(Self {
            policy: StackedPolicy::stack(&policies, &device),
            value: StackedMlp::stack(&values, &device),
            actor_opt: NetOptimizer::stack(&actor_opts)?,
            critic_opt: NetOptimizer::stack(&critic_opts)?,
            settings: agents.iter().map(|a| a.settings).collect(),
            obs_dim: first.obs_dim,
            head: first.head.clone(),
            device,
        })
    }

    pub fn runs(&self) -> usize {
        self.settings.len()
    }

    /// Run `run` as a one-run agent (a copy: for checkpoints and evaluation).
    pub fn agent(&self, run: usize) -> Agent {
        Agent {
            policy: self.policy.unstack(run, &self.device),
            value: ValueNet {
                mlp: self.value.unstack(run, &self.device),
            },
            actor_opt: self.actor_opt.run_optimizer(run),
            critic_opt: self.critic_opt.run_optimizer(run),
            settings: self.settings[run],
            device: self.device.clone(),
            obs_dim: self.obs_dim,
            head: self.head.clone(),
            observation_stats: None,
        }
    }

    /// The policies without autodiff, for rollouts (no graph is built): a cohort of one
    /// run takes the one-run network's ops (`InferenceMlp`), which cost fewer instructions
    /// per forward than the stacked ones; the values are the same.
    pub fn inference_policy(&self) -> CohortInference {
        if self.runs() == 1 {
            CohortInference::One(InferenceMlp::new(&self.policy.mlp.unstack(0, &self.device)))
        } else {
            CohortInference::Many(self.policy.mlp.valid())
        }
    }

    /// Keeps only the runs marked in `keep`, in order (each exactly as it was).
    pub fn retain(&mut self, keep: &[bool]) -> Result<()> {
        let agents: Vec<Agent> = (0..self.runs())
            .filter(|&k| keep[k])
            .map(|k| self.agent(k))
            .collect();
        *self = Cohort::from_agents(&agents.iter().collect::<Vec<_>>())?;
        Ok(())
    }

    /// One backward pass through the sum of all runs' losses (no parameter is shared, so
    /// each run's slice gets exactly its own loss's gradient), then one optimiser step of
    /// each run marked in `stepping`, with its own learning rates and, where set, its own
    /// gradient-norm bounds (each run's norm over its own slices of one network: clipping is
    /// per run and per network). Both under [`FlushSubnormals`] where that is harmless (see
    /// `subnormals`).
    pub fn step_networks(&mut self, loss: Tensor<1>, stepping: &[bool]) {
        self.step_networks_with(loss, stepping, None, None);
    }

    /// [`Cohort::step_networks`], with the gradient of the policy's log σ vector given
    /// (`log_std_grad`, `[R·d]`: the episode algorithms compute it on the host, so the loss
    /// need not carry it) and with `edit` (where given) handed the gradients of the policy
    /// (`true`) and of the value network (`false`), one host vector per parameter in module
    /// order, to change before the optimisers step on them.
    pub fn step_networks_with(
        &mut self,
        loss: Tensor<1>,
        stepping: &[bool],
        log_std_grad: Option<Vec<f32>>,
        mut edit: Option<&mut EditGradients<'_>>,
    ) {
        let _flush = (self.actor_opt.flush_is_harmless() && self.critic_opt.flush_is_harmless())
            .then(FlushSubnormals::new);
        let mut grads = loss.backward();
        let mut actor_grads = GradientsParams::from_module(&mut grads, &self.policy);
        let mut critic_grads = GradientsParams::from_module(&mut grads, &self.value);
        if let (Some(g), Some(param)) = (log_std_grad, &self.policy.log_std) {
            let [r, _, d] = param.val().dims();
            let plain = self.device.clone().without_autodiff();
            actor_grads.register(param.id, tensor3(g, r, 1, d, &plain));
        }
        if let Some(edit) = edit.as_mut() {
            crate::optim::edit_gradients(&self.policy, &mut actor_grads, |g| edit(true, g));
            crate::optim::edit_gradients(&self.value, &mut critic_grads, |g| edit(false, g));
        }
        let actor_lrs: Vec<f64> = self.settings.iter().map(|s| s.actor_lr).collect();
        let critic_lrs: Vec<f64> = self.settings.iter().map(|s| s.critic_lr).collect();
        // By value, not cloned: see `Mlp::placeholder`.
        let policy = std::mem::replace(&mut self.policy, StackedPolicy::placeholder());
        self.policy = self
            .actor_opt
            .step(&actor_lrs, stepping, policy, &mut actor_grads);
        let value = std::mem::replace(&mut self.value, StackedMlp::placeholder());
        self.value = self
            .critic_opt
            .step(&critic_lrs, stepping, value, &mut critic_grads);
    }
}

/// A change to a cohort's gradients before its optimisers step (see
/// [`Cohort::step_networks_with`]): `true` for the policy's, `false` for the value
/// network's, one host vector per parameter.
pub type EditGradients<'a> = dyn FnMut(bool, &mut [Vec<f32>]) + 'a;

/// A cohort's policies for rollouts (see [`Cohort::inference_policy`]).
pub enum CohortInference {
    One(InferenceMlp),
    Many(StackedMlp),
}

impl CohortInference {
    /// The logits `[runs, actions]` of one state per run (`states`: `[runs, obs_dim]`).
    pub fn logits(
        &self,
        states: Vec<f32>,
        runs: usize,
        obs_dim: usize,
        device: &Device,
    ) -> Vec<f32> {
        match self {
            CohortInference::One(policy) => {
                to_host(policy.forward(tensor2(states, 1, obs_dim, device)))
            }
            CohortInference::Many(policy) => {
                to_host(policy.forward(tensor3(states, runs, 1, obs_dim, device)))
            }
        }
    }
}

/// `runs[positions[k]]` is the cohort's run k; runs that leave are dropped from both. At
/// the start every run of `runs` is in the cohort, in order.
fn all_positions(cohort: &Cohort, runs: &[impl CohortRun]) -> Vec<usize> {
    assert_eq!(
        runs.len(),
        cohort.runs(),
        "one CohortRun per run of the cohort"
    );
    (0..runs.len()).collect()
}

/// Hands the runs that want no more episodes (`idle`) their final networks and removes
/// them from the cohort, since a run that stays in it still costs its share of every
/// stacked op. `positions[i]` is the index in `runs` of the cohort's run `i`; `playing`
/// holds one entry per cohort run. Returns false once no run is left.
fn drop_idle<R, P>(
    cohort: &mut Cohort,
    runs: &mut [R],
    positions: &mut Vec<usize>,
    playing: &mut Vec<Option<P>>,
    mut leave: impl FnMut(&mut R, &Cohort, usize),
) -> Result<bool> {
    let keep: Vec<bool> = playing.iter().map(Option::is_some).collect();
    if keep.iter().all(|&k| k) {
        return Ok(true);
    }
    for (i, &k) in positions.iter().enumerate() {
        if !keep[i] {
            leave(&mut runs[k], cohort, i);
        }
    }
    let mut i = 0;
    positions.retain(|_| (keep[i], i += 1).0);
    playing.retain(Option::is_some);
    if positions.is_empty() {
        return Ok(false);
    }
    cohort.retain(&keep)?;
    Ok(true)
}

/// Total entropy Σ_rows H(π(·|s)) of a batch of log-probabilities `[rows, actions]` (the
/// loss graph's form, the reference for [`entropy_upstream`]).
pub fn entropy(log_probs: Tensor<2>) -> Tensor<1> {
    (log_probs.clone().exp() * log_probs).sum().neg()
}

/// log π(·|s) of one row of logits, with the f32 operations of Burn's log-softmax in its
/// order (`x − max`, `exp`, row sum in index order, `log`, subtraction).
pub fn log_softmax_host(logits: &[f32], out: &mut Vec<f32>) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let total = logits.iter().fold(0.0f32, |acc, &l| acc + (l - max).exp());
    let log_total = total.ln();
    out.extend(logits.iter().map(|&l| (l - max) - log_total));
}

/// log π(a|s) of one row of logits: element `a` of [`log_softmax_host`], with the same f32
/// operations (and so the same bits), without the row.
pub fn log_softmax_at(logits: &[f32], a: usize) -> f32 {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let total = logits.iter().fold(0.0f32, |acc, &l| acc + (l - max).exp());
    (logits[a] - max) - total.ln()
}

/// Adds to `upstream` (the gradient of the loss with respect to one row of log-probabilities
/// `log_probs`) the gradient of the entropy bonus −β·H(π), H = −Σ_i π_i ln π_i, and returns
/// H. It replays the f32 backward of [`entropy`]'s graph (`exp(lp)·lp`, summed, negated,
/// scaled by β, subtracted) in Burn's order: the product's two branches first — β·e_i, then
/// (β·lp_i)·e_i from the `exp` — then the policy-gradient term already in `upstream`:
/// ∂(−βH)/∂lp_i = β·e_i + β·lp_i·e_i, i.e. ∂/∂z_i = β π_i (ln π_i + H) after the softmax.
pub fn entropy_upstream(log_probs: &[f32], beta: f32, upstream: &mut [f32]) -> f32 {
    let mut h = 0.0f32;
    for (u, &lp) in upstream.iter_mut().zip(log_probs) {
        let e = lp.exp();
        *u += beta * e + (beta * lp) * e;
        h += e * lp;
    }
    -h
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
