//! pgrl: policy-gradient reinforcement learning on Burn.
//!
//! REINFORCE with baseline and one-step actor-critic (Sutton & Barto, 2nd ed., ch. 13),
//! each written once over R runs, on Cat-vs-Monsters, CartPole-v1, Acrobot-v1, gridworlds
//! from a file, Gymnasium envs through Python and envs written in Rust, with exact resume,
//! diagnostics, evaluation, sweeps, plots and renders. Data flows one way: config →
//! trainer → runs → (env ⇄ agent) → metrics / logs / checkpoints → reports; no module
//! imports one above it (`python3 scripts/check_module_cycles.py src`).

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
pub mod export;
pub mod jobs;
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
pub mod render;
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
