//! The configs, gridworlds and sweeps shipped in `configs/`, compiled into the binary, so
//! that an installed `pgrl` (`cargo install`) works from any directory: a path that does
//! not exist on disk but names a shipped file (`configs/tuned/cartpole-reinforce.json`,
//! or just `tuned/cartpole-reinforce`) is read from here. Files on disk always win.

use std::path::{Component, Path, PathBuf};

/// Every shipped file, by its path in the repository. tests/shipped.rs checks that this
/// list is exactly the files under `configs/`.
pub const FILES: &[(&str, &str)] = &[
    (
        "configs/acrobot-actor-critic.json",
        include_str!("../configs/acrobot-actor-critic.json"),
    ),
    (
        "configs/acrobot-reinforce.json",
        include_str!("../configs/acrobot-reinforce.json"),
    ),
    (
        "configs/cartpole-actor-critic.json",
        include_str!("../configs/cartpole-actor-critic.json"),
    ),
    (
        "configs/cartpole-reinforce.json",
        include_str!("../configs/cartpole-reinforce.json"),
    ),
    (
        "configs/cartpole-ppo.json",
        include_str!("../configs/cartpole-ppo.json"),
    ),
    (
        "configs/cat-monsters-actor-critic.json",
        include_str!("../configs/cat-monsters-actor-critic.json"),
    ),
    (
        "configs/cat-monsters-reinforce.json",
        include_str!("../configs/cat-monsters-reinforce.json"),
    ),
    (
        "configs/cliffwalking-actor-critic.json",
        include_str!("../configs/cliffwalking-actor-critic.json"),
    ),
    (
        "configs/envs/cat-monsters.json",
        include_str!("../configs/envs/cat-monsters.json"),
    ),
    (
        "configs/envs/cliffwalking.json",
        include_str!("../configs/envs/cliffwalking.json"),
    ),
    (
        "configs/envs/frozenlake-4x4.json",
        include_str!("../configs/envs/frozenlake-4x4.json"),
    ),
    (
        "configs/envs/frozenlake-8x8.json",
        include_str!("../configs/envs/frozenlake-8x8.json"),
    ),
    (
        "configs/envs/gridworld-687.json",
        include_str!("../configs/envs/gridworld-687.json"),
    ),
    (
        "configs/frozenlake-4x4-actor-critic.json",
        include_str!("../configs/frozenlake-4x4-actor-critic.json"),
    ),
    (
        "configs/frozenlake-8x8-ppo.json",
        include_str!("../configs/frozenlake-8x8-ppo.json"),
    ),
    (
        "configs/frozenlake-8x8-reinforce.json",
        include_str!("../configs/frozenlake-8x8-reinforce.json"),
    ),
    (
        "configs/gridworld-687-actor-critic.json",
        include_str!("../configs/gridworld-687-actor-critic.json"),
    ),
    (
        "configs/gymnasium-cartpole-actor-critic.json",
        include_str!("../configs/gymnasium-cartpole-actor-critic.json"),
    ),
    (
        "configs/mountaincar-actor-critic.json",
        include_str!("../configs/mountaincar-actor-critic.json"),
    ),
    (
        "configs/sweeps/acrobot-actor-critic.json",
        include_str!("../configs/sweeps/acrobot-actor-critic.json"),
    ),
    (
        "configs/sweeps/acrobot-reinforce.json",
        include_str!("../configs/sweeps/acrobot-reinforce.json"),
    ),
    (
        "configs/sweeps/cartpole-actor-critic-lr-grid.json",
        include_str!("../configs/sweeps/cartpole-actor-critic-lr-grid.json"),
    ),
    (
        "configs/sweeps/cartpole-actor-critic.json",
        include_str!("../configs/sweeps/cartpole-actor-critic.json"),
    ),
    (
        "configs/sweeps/cartpole-reinforce.json",
        include_str!("../configs/sweeps/cartpole-reinforce.json"),
    ),
    (
        "configs/sweeps/cat-monsters-actor-critic.json",
        include_str!("../configs/sweeps/cat-monsters-actor-critic.json"),
    ),
    (
        "configs/sweeps/cat-monsters-reinforce.json",
        include_str!("../configs/sweeps/cat-monsters-reinforce.json"),
    ),
    (
        "configs/sweeps/tuning/acrobot-actor-critic-entropy.json",
        include_str!("../configs/sweeps/tuning/acrobot-actor-critic-entropy.json"),
    ),
    (
        "configs/sweeps/tuning/acrobot-actor-critic.json",
        include_str!("../configs/sweeps/tuning/acrobot-actor-critic.json"),
    ),
    (
        "configs/sweeps/tuning/acrobot-reinforce-shape.json",
        include_str!("../configs/sweeps/tuning/acrobot-reinforce-shape.json"),
    ),
    (
        "configs/sweeps/tuning/acrobot-reinforce.json",
        include_str!("../configs/sweeps/tuning/acrobot-reinforce.json"),
    ),
    (
        "configs/sweeps/tuning/cartpole-actor-critic.json",
        include_str!("../configs/sweeps/tuning/cartpole-actor-critic.json"),
    ),
    (
        "configs/sweeps/tuning/cat-monsters-actor-critic-cells.json",
        include_str!("../configs/sweeps/tuning/cat-monsters-actor-critic-cells.json"),
    ),
    (
        "configs/sweeps/tuning/cat-monsters-actor-critic.json",
        include_str!("../configs/sweeps/tuning/cat-monsters-actor-critic.json"),
    ),
    (
        "configs/sweeps/tuning/cat-monsters-reinforce.json",
        include_str!("../configs/sweeps/tuning/cat-monsters-reinforce.json"),
    ),
    (
        "configs/tune/acrobot-actor-critic.json",
        include_str!("../configs/tune/acrobot-actor-critic.json"),
    ),
    (
        "configs/tune/acrobot-reinforce.json",
        include_str!("../configs/tune/acrobot-reinforce.json"),
    ),
    (
        "configs/tune/cartpole-actor-critic-500.json",
        include_str!("../configs/tune/cartpole-actor-critic-500.json"),
    ),
    (
        "configs/tune/cat-monsters-actor-critic-cells.json",
        include_str!("../configs/tune/cat-monsters-actor-critic-cells.json"),
    ),
    (
        "configs/tune/cat-monsters-actor-critic-greedy.json",
        include_str!("../configs/tune/cat-monsters-actor-critic-greedy.json"),
    ),
    (
        "configs/tune/cat-monsters-reinforce-greedy.json",
        include_str!("../configs/tune/cat-monsters-reinforce-greedy.json"),
    ),
    (
        "configs/tune/frozenlake-8x8-reinforce.json",
        include_str!("../configs/tune/frozenlake-8x8-reinforce.json"),
    ),
    (
        "configs/tuned/acrobot-actor-critic.json",
        include_str!("../configs/tuned/acrobot-actor-critic.json"),
    ),
    (
        "configs/tuned/acrobot-reinforce.json",
        include_str!("../configs/tuned/acrobot-reinforce.json"),
    ),
    (
        "configs/tuned/acrobot-a2c.json",
        include_str!("../configs/tuned/acrobot-a2c.json"),
    ),
    (
        "configs/tuned/mountaincar-a2c.json",
        include_str!("../configs/tuned/mountaincar-a2c.json"),
    ),
    (
        "configs/tuned/acrobot-ppo.json",
        include_str!("../configs/tuned/acrobot-ppo.json"),
    ),
    (
        "configs/tuned/cartpole-novel-ppo.json",
        include_str!("../configs/tuned/cartpole-novel-ppo.json"),
    ),
    (
        "configs/tuned/pendulum-novel-ppo.json",
        include_str!("../configs/tuned/pendulum-novel-ppo.json"),
    ),
    (
        "configs/tuned/mountaincar-continuous-novel-ppo.json",
        include_str!("../configs/tuned/mountaincar-continuous-novel-ppo.json"),
    ),
    (
        "configs/tuned/cartpole-ppo.json",
        include_str!("../configs/tuned/cartpole-ppo.json"),
    ),
    (
        "configs/tuned/mountaincar-ppo.json",
        include_str!("../configs/tuned/mountaincar-ppo.json"),
    ),
    (
        "configs/tuned/pendulum-ppo.json",
        include_str!("../configs/tuned/pendulum-ppo.json"),
    ),
    (
        "configs/tuned/taxi-ppo.json",
        include_str!("../configs/tuned/taxi-ppo.json"),
    ),
    (
        "configs/tuned/blackjack-ppo.json",
        include_str!("../configs/tuned/blackjack-ppo.json"),
    ),
    (
        "configs/tuned/minigrid-doorkey-ppo.json",
        include_str!("../configs/tuned/minigrid-doorkey-ppo.json"),
    ),
    (
        "configs/tuned/lunarlander-ppo.json",
        include_str!("../configs/tuned/lunarlander-ppo.json"),
    ),
    (
        "configs/tuned/lunarlander-continuous-ppo.json",
        include_str!("../configs/tuned/lunarlander-continuous-ppo.json"),
    ),
    (
        "configs/tuned/mountaincar-continuous-ppo.json",
        include_str!("../configs/tuned/mountaincar-continuous-ppo.json"),
    ),
    (
        "configs/tuned/pendulum-a2c.json",
        include_str!("../configs/tuned/pendulum-a2c.json"),
    ),
    (
        "configs/tuned/cartpole-a2c.json",
        include_str!("../configs/tuned/cartpole-a2c.json"),
    ),
    (
        "configs/tuned/cartpole-actor-critic-500.json",
        include_str!("../configs/tuned/cartpole-actor-critic-500.json"),
    ),
    (
        "configs/tuned/cartpole-actor-critic.json",
        include_str!("../configs/tuned/cartpole-actor-critic.json"),
    ),
    (
        "configs/tuned/cartpole-reinforce.json",
        include_str!("../configs/tuned/cartpole-reinforce.json"),
    ),
    (
        "configs/tuned/cat-monsters-actor-critic.json",
        include_str!("../configs/tuned/cat-monsters-actor-critic.json"),
    ),
    (
        "configs/tuned/cat-monsters-reinforce.json",
        include_str!("../configs/tuned/cat-monsters-reinforce.json"),
    ),
];

/// The contents of the shipped file at `path` (as written, or relative to `configs/`,
/// `.json` optional), if there is one.
pub fn get(path: &Path) -> Option<&'static str> {
    let normal = normalize(path);
    let candidates = [
        normal.clone(),
        Path::new("configs").join(&normal),
        normal.with_extension("json"),
        Path::new("configs").join(&normal).with_extension("json"),
    ];
    candidates.iter().find_map(|c| {
        FILES
            .iter()
            .find(|(p, _)| Path::new(p) == c)
            .map(|(_, text)| *text)
    })
}

/// The shipped path a name resolves to (for messages and relative paths inside it).
pub fn path_of(path: &Path) -> Option<PathBuf> {
    let normal = normalize(path);
    [
        normal.clone(),
        Path::new("configs").join(&normal),
        normal.with_extension("json"),
        Path::new("configs").join(&normal).with_extension("json"),
    ]
    .into_iter()
    .find(|c| FILES.iter().any(|(p, _)| Path::new(p) == c))
}

/// Reads `path` from disk, or else from the shipped files: the path it was read from (a
/// shipped file's own path, for resolving paths relative to it) and its text.
pub fn read(path: &Path) -> std::io::Result<(PathBuf, String)> {
    match crate::util::read_text_limited(path, crate::util::MAX_INPUT_BYTES) {
        Ok(text) => Ok((path.to_path_buf(), text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => match path_of(path) {
            Some(p) => {
                let text = get(&p).expect("path_of names a shipped file");
                Ok((p, text.to_string()))
            }
            None => Err(e),
        },
        Err(e) => Err(e),
    }
}

/// `a/./b/../c` → `a/c`, lexically (shipped paths have no symlinks).
fn normalize(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}
