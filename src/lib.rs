//! pgrl: policy-gradient reinforcement learning on Burn.
//!
//! REINFORCE with baseline, one-step actor-critic and actor-critic with traces (Sutton &
//! Barto, 2nd ed., ch. 13), A2C and PPO, with softmax or Gaussian policies: each an update
//! on one rollout driver that steps R runs × N envs in lockstep (`algo`), on the classic
//! control tasks re-implemented bit for bit, gridworlds from a file, Gymnasium envs through
//! Python and envs written in Rust, with exact resume, diagnostics, evaluation, sweeps,
//! tuning, plots and renders. Data flows one way: config → trainer → runs → (envs ⇄
//! policy) → updates → metrics / logs / checkpoints → reports; no module imports one above
//! it (`python3 scripts/check_module_cycles.py src`).
//!
//! # From Rust code
//!
//! What a Rust user needs is named here; every module stays public for the rest.
//! - Train: a [`Config`] (from a file with [`Config::load`], or JSON with
//!   [`Config::from_value`]), an experiment directory for it ([`create_experiment`]), its
//!   runs trained ([`train`], with [`TrainOptions`]) — `examples/train_from_code.rs`.
//! - Your own tasks: implement [`Env`] (spaces, `reset` from the given RNG, `step`), put it
//!   in a [`Registry`] with an [`EnvSpec`], and hand that to [`cli::main_with`] for the
//!   whole command line — `examples/custom_env.rs`.
//! - A trained run's policy: [`Policy::load`] and [`Policy::act`] (below).
//!
//! # Using a trained policy
//!
//! [`Policy`] loads a run's checkpoint (an experiment directory, for its lowest-numbered
//! trained run, or one of its `run-<k>` directories) and acts on the env's own
//! observations, applying the run's `observation_scale` and saved observation
//! normalisation itself. [`Policy::act`] returns the action `pgrl eval --greedy` takes, bit
//! for bit (the arg-max, or a Gaussian's mean squashed or clipped onto the box);
//! [`Policy::act_sampled`] draws from π with the generator it is given, as `pgrl eval`
//! does with its own; [`Policy::evaluate`] adds π's parameters and v̂.
//!
//! ```no_run
//! use pgrl::Policy;
//!
//! let policy = Policy::load("assets/policies/cartpole-ppo")?;
//! let mut env = policy.make_env()?;
//! let mut rng = pgrl::rng::stream(0, 0);
//! let mut observation = env.reset(&mut rng)?;
//! loop {
//!     let action = policy.act(&observation)?;
//!     let step = env.act(&action)?;
//!     observation = step.observation;
//!     if step.terminated || step.truncated {
//!         break;
//!     }
//! }
//! # Ok::<(), anyhow::Error>(())
//! ```
//!
//! `examples/deploy.rs` plays an episode of the shipped CartPole policy this way. For a
//! runtime outside Rust, `pgrl export DIR --out policy.onnx` writes the same computation as
//! an ONNX model ([`export`]; docs/experiments.md, "Deploying a policy").

pub use config::Config;
pub use env::{Action, ActionSpace, Env, EnvSpec, Registry, Step};
pub use experiment::create_experiment;
pub use train::{TrainOptions, run_experiment as train};

// Burn 0.22 deprecates `Device::ndarray()` in favour of flex, but the ndarray CPU device
// is the default the users asked for; the allowance lives in `device.rs` only.

pub mod algo;
pub mod animation;
pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod compare;
pub mod config;
pub mod device;
pub mod diagnostics;
pub mod env;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod expf;
pub mod export;
pub mod fused_recurrence;
pub mod fused_tanh;
pub mod glyphs;
pub mod jobs;
pub mod layers;
pub mod logs;
pub mod metrics;
pub mod nets;
pub mod normalize;
pub mod onnx;
pub mod optim;
pub mod plot;
pub mod policy;
pub mod progress;
pub mod protobuf;
pub mod record;
pub mod recurrent;
pub mod render;
pub mod replay;
pub mod reproduce;
pub mod rng;
pub mod shard;
pub mod shipped;
pub mod signal;
pub mod slurm;
pub mod solve;
pub mod stats;
pub mod subnormals;
pub mod sweep;
pub mod tensorboard;
pub mod train;
pub mod tune;
pub mod util;
pub mod worker;

pub use policy::Policy;
