//! A cohort's learner: the policy and value networks of R runs trained in lockstep, stacked,
//! with their optimisers ([`Cohort`]; one run is a cohort of one), and the one-run form a
//! checkpoint holds and evaluation loads ([`Agent`]).
//!
//! Why R runs at once: on networks this small an update costs per-op overhead, not
//! arithmetic, so one op over R runs costs little more than one op over one run. Every
//! parameter gets a leading run dimension ([`StackedMlp`]) and the optimisers keep per-run
//! learning rates, step counts and moments (`optim.rs`). Each run keeps its own envs, RNG
//! streams, episode counter, settings and files, and is at every moment exactly a one-run
//! [`Agent`] ([`Cohort::agent`]): a run's results depend only on its config and seed, not
//! on which runs share its cohort (tests/cohort.rs says how exactly on each device).

use super::distribution::{PolicyHead, mask_logits};
use super::settings::AgentSettings;
use crate::config::{Config, OptimizerConfig, OptimizerKind};
use crate::env::{Action, Env, EnvShape};
use crate::nets::{
    InferenceMlp, PolicyNet, PolicyNetConfig, StackedMlp, StackedPolicy, StackedValue, ValueNet,
    ValueNetConfig, tensor2, tensor3, to_host,
};
use crate::normalize::RunningMeanStd;
use crate::optim::{AdamHyper, NetOptimizer, Rule};
use crate::recurrent::{Memory, state_tensor};
use crate::rng::{PgrlRng, init_rng};
use crate::subnormals::FlushSubnormals;
use anyhow::{Result, bail};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};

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
/// autodiff, its distribution, and the run's observation normalisation, if it has one. A
/// recurrent policy's state is the caller's: [`InferencePolicy::start`] at each episode's
/// start, then handed to every step.
pub struct InferencePolicy {
    pub net: InferenceMlp,
    pub memory: Option<Memory>,
    pub head: PolicyHead,
    /// A Gaussian policy's state-independent log σ (empty otherwise).
    pub log_std: Vec<f32>,
    pub observation_stats: Option<RunningMeanStd>,
}

impl InferencePolicy {
    /// The state at an episode's start: zeros (empty for a policy without memory).
    pub fn start(&self) -> Vec<f32> {
        vec![0.0; self.memory.as_ref().map_or(0, Memory::state_size)]
    }

    /// The network's outputs (logits, or a Gaussian's parameters) for one observation (as
    /// the env gives it), stepping a recurrent policy's `state` ([`Self::start`]).
    pub fn logits(&self, obs: &[f32], state: &mut Vec<f32>, device: &Device) -> Vec<f32> {
        let mut seen = obs.to_vec();
        if let Some(stats) = &self.observation_stats {
            stats.normalize(&mut seen);
        }
        let n = seen.len();
        let Some(memory) = &self.memory else {
            return to_host(self.net.forward(tensor2(seen, 1, n, device)));
        };
        let unrolled = memory.unroll(
            tensor3(seen, 1, 1, n, device),
            state_tensor(std::mem::take(state), 1, 1, device),
            None,
            1,
        );
        *state = to_host(unrolled.last);
        let h = unrolled.hidden.reshape([1, memory.hidden()]);
        to_host(self.net.forward(h))
    }

    /// The action for one observation: greedy (the best allowed one), or drawn from `rng`
    /// among the actions `mask` allows (`state` as in [`Self::logits`]).
    pub fn act(
        &self,
        obs: &[f32],
        state: &mut Vec<f32>,
        mask: Option<&[bool]>,
        greedy: bool,
        rng: &mut PgrlRng,
        device: &Device,
    ) -> Result<Action> {
        let mut row = self.logits(obs, state, device);
        if let Some(mask) = mask {
            mask_logits(&mut row, mask);
        }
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
        check_algorithm_fits(config, &head)?;
        Ok(Self::new(config, shape.observation_dim, head, seed))
    }

    /// The policy without autodiff, for evaluation (no graph is built).
    pub fn inference_policy(&self) -> InferencePolicy {
        InferencePolicy {
            net: InferenceMlp::new(&self.policy.mlp),
            memory: self.policy.memory.as_ref().map(|m| m.valid()),
            head: self.head.clone(),
            log_std: self.policy.log_std_host(),
            observation_stats: self.observation_stats.clone(),
        }
    }
}

/// Refuses a policy head the config's algorithm does not train: multi-discrete actions
/// need a rollout algorithm (a2c, ppo).
pub fn check_algorithm_fits(config: &Config, head: &PolicyHead) -> Result<()> {
    if let PolicyHead::MultiCategorical { nvec } = head
        && config.rollout().is_none()
    {
        bail!(
            "algorithm: multi-discrete actions {nvec:?} are trained by \"a2c\" or \"ppo\", not \"{}\"",
            config.algorithm.as_str()
        );
    }
    Ok(())
}

/// R runs' agents as one learner: stacked networks and optimisers, and each run's settings.
pub struct Cohort {
    pub policy: StackedPolicy,
    pub value: StackedValue,
    pub actor_opt: NetOptimizer,
    pub critic_opt: NetOptimizer,
    /// Per run (learning rates, γ, textbook switches, entropy bonus may differ).
    pub settings: Vec<AgentSettings>,
    /// The autodiff device.
    pub device: Device,
    pub obs_dim: usize,
    pub head: PolicyHead,
}

impl Cohort {
    /// Stacks one-run agents (same env, algorithm and network shapes) into one cohort.
    pub fn from_agents(agents: &[&Agent]) -> Result<Self> {
        let first = agents.first().expect("a cohort has at least one run");
        for a in agents {
            let memory = |m: &Option<Memory>| m.as_ref().map(Memory::sizes);
            if a.policy.mlp.hidden_sizes() != first.policy.mlp.hidden_sizes()
                || a.value.mlp.hidden_sizes() != first.value.mlp.hidden_sizes()
                || memory(&a.policy.memory) != memory(&first.policy.memory)
                || memory(&a.value.memory) != memory(&first.value.memory)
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
        let values: Vec<_> = agents.iter().map(|a| &a.value).collect();
        let actor_opts: Vec<_> = agents.iter().map(|a| &a.actor_opt).collect();
        let critic_opts: Vec<_> = agents.iter().map(|a| &a.critic_opt).collect();
        Ok(Self {
            policy: StackedPolicy::stack(&policies, &device),
            value: StackedValue::stack(&values, &device),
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

    /// Values in one env's state of the policy's memory and of the value's (0 without).
    pub fn state_sizes(&self) -> [usize; 2] {
        [&self.policy.memory, &self.value.memory].map(|m| m.as_ref().map_or(0, Memory::state_size))
    }

    /// Run `run` as a one-run agent (a copy: for checkpoints and evaluation).
    pub fn agent(&self, run: usize) -> Agent {
        Agent {
            policy: self.policy.unstack(run, &self.device),
            value: self.value.unstack(run, &self.device),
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
        if let Some(memory) = &self.policy.memory {
            return CohortInference::Recurrent(Box::new((memory.valid(), self.policy.mlp.valid())));
        }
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
        let (mut actor_grads, mut critic_grads) = self.gradients(loss, log_std_grad);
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
        let value = std::mem::replace(&mut self.value, StackedValue::placeholder());
        self.value = self
            .critic_opt
            .step(&critic_lrs, stepping, value, &mut critic_grads);
    }
}

impl Cohort {
    /// The gradients of `loss` for the policy (with the log σ vector's, `log_std_grad`,
    /// where given) and for the value network.
    fn gradients(
        &self,
        loss: Tensor<1>,
        log_std_grad: Option<Vec<f32>>,
    ) -> (GradientsParams, GradientsParams) {
        let mut grads = loss.backward();
        let mut actor_grads = GradientsParams::from_module(&mut grads, &self.policy);
        let critic_grads = GradientsParams::from_module(&mut grads, &self.value);
        if let (Some(g), Some(param)) = (log_std_grad, &self.policy.log_std) {
            let [r, _, d] = param.val().dims();
            let plain = self.device.clone().without_autodiff();
            actor_grads.register(param.id, tensor3(g, r, 1, d, &plain));
        }
        (actor_grads, critic_grads)
    }

    /// The gradients of `loss` on the host without a step: the policy's and the value
    /// network's, one vector per parameter in module order (each parameter's runs in equal
    /// consecutive chunks), as [`EditGradients`] is handed them.
    pub fn host_gradients(
        &self,
        loss: Tensor<1>,
        log_std_grad: Option<Vec<f32>>,
    ) -> [Vec<Vec<f32>>; 2] {
        let _flush = (self.actor_opt.flush_is_harmless() && self.critic_opt.flush_is_harmless())
            .then(FlushSubnormals::new);
        let (mut actor_grads, mut critic_grads) = self.gradients(loss, log_std_grad);
        let mut out: [Vec<Vec<f32>>; 2] = Default::default();
        crate::optim::edit_gradients(&self.policy, &mut actor_grads, |g| out[0] = g.to_vec());
        crate::optim::edit_gradients(&self.value, &mut critic_grads, |g| out[1] = g.to_vec());
        out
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
    /// Recurrent policies: their memories, then their MLPs.
    Recurrent(Box<(Memory, StackedMlp)>),
}

impl CohortInference {
    /// The outputs `[runs, rows, outputs]` of `rows` states per run (`states`:
    /// `[runs, rows, obs_dim]`), stepping recurrent policies' `memory` (`[runs, rows, S]`,
    /// one state per row) in place.
    pub fn logits(
        &self,
        states: Vec<f32>,
        runs: usize,
        rows: usize,
        obs_dim: usize,
        device: &Device,
        memory: &mut Vec<f32>,
    ) -> Vec<f32> {
        match self {
            CohortInference::Recurrent(nets) => {
                let (cell, mlp) = &**nets;
                let unrolled = cell.unroll(
                    tensor3(states, runs, rows, obs_dim, device),
                    state_tensor(std::mem::take(memory), runs, rows, device),
                    None,
                    rows,
                );
                *memory = to_host(unrolled.last);
                to_host(mlp.forward(unrolled.hidden))
            }
            CohortInference::One(policy) => {
                to_host(policy.forward(tensor2(states, rows, obs_dim, device)))
            }
            CohortInference::Many(policy) => {
                to_host(policy.forward(tensor3(states, runs, rows, obs_dim, device)))
            }
        }
    }
}

/// Adds `x` into `sum` element by element (`sum` may be longer). A zero-filled sum takes
/// `x` bit for bit, a negative zero included (`0.0 + -0.0` would be `0.0`), so one term
/// summed is that term.
pub fn add_into(sum: &mut [f32], x: &[f32]) {
    for (s, &x) in sum.iter_mut().zip(x) {
        *s = if s.to_bits() == 0 { x } else { *s + x };
    }
}
