//! The run's random streams.
//!
//! Every run draws from three independent ChaCha8 streams derived from its seed, so that
//! changing how often one is used (e.g. a different network size consuming more
//! initialisation draws) never shifts the others. ChaCha8's state is serialisable, which is
//! what makes checkpoints resume exactly.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The RNG type used throughout pgrl.
pub type PgrlRng = ChaCha8Rng;

/// Stream numbers of a run's generators.
const STREAM_ENV: u64 = 0;
const STREAM_ACTIONS: u64 = 1;
const STREAM_INIT: u64 = 2;
/// Env i ≥ 1 of a run with several envs draws from stream `STREAM_ROLLOUT_ENVS + i` (above
/// every other stream pgrl uses).
const STREAM_ROLLOUT_ENVS: u64 = 1 << 32;

/// One generator on stream `stream` of `seed`.
pub fn stream(seed: u64, stream: u64) -> PgrlRng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// The generators of one run: initial states/env noise, action sampling, weight init.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunRngs {
    pub env: PgrlRng,
    pub actions: PgrlRng,
}

impl RunRngs {
    pub fn new(seed: u64) -> Self {
        Self {
            env: stream(seed, STREAM_ENV),
            actions: stream(seed, STREAM_ACTIONS),
        }
    }
}

/// The random stream of env `i` of a run with `n_envs` envs (a2c, ppo): env 0 draws from
/// the run's env stream, as a run's one env does; the others from streams of their own.
pub fn env_stream(seed: u64, i: usize) -> PgrlRng {
    match i {
        0 => stream(seed, STREAM_ENV),
        i => stream(seed, STREAM_ROLLOUT_ENVS + i as u64),
    }
}

/// The generator the initial weights of a run are drawn from.
pub fn init_rng(seed: u64) -> PgrlRng {
    stream(seed, STREAM_INIT)
}
