//! One engine: every algorithm is an update on the one rollout driver, with N envs per run.
//! For each algorithm with `n_envs` 1 and 8: it trains, a run killed at any moment resumes
//! to the bits of a run never stopped (from a checkpoint in the middle of the envs'
//! episodes where the algorithm writes one there), and runs trained as one cohort are bit
//! for bit the runs trained alone. The rollout algorithms are also tested with recurrent
//! networks (`a2c+lstm`, `ppo+gru`: the cell after the `+`), whose states a checkpoint in
//! the middle of an episode holds.

mod common;
use common::{read_json, returns_of, train_batched, weight_bits, write_config};
use pgrl::config::Config;
use serde_json::{Value, json};
use std::path::Path;

const ALGORITHMS: [&str; 5] = [
    "reinforce",
    "actor-critic",
    "actor-critic-traces",
    "a2c",
    "ppo",
];

/// The algorithm of a case (`a2c+lstm`: a2c).
fn base(case: &str) -> &str {
    case.split('+').next().unwrap()
}

/// A small CartPole config of case `algorithm` with `n_envs` envs per run, `episodes` per
/// run (a recurrent case's policy and value each with their own cell).
fn config(case: &str, n_envs: usize, episodes: usize) -> Value {
    let algorithm = base(case);
    let mut c = json!({
        "name": format!("engine-{case}-{n_envs}"),
        "env": {"name": "cartpole", "max_episode_steps": 100},
        "algorithm": algorithm,
        "gamma": 0.98,
        "episodes": episodes,
        "runs": 2,
        "seed": 5,
        "policy": {"hidden": [16], "activation": "tanh"},
        "value": {"hidden": [16], "activation": "tanh"},
        "actor_optimizer": {"kind": "adam", "lr": 3e-3, "lr_decay_episodes": 400},
        "critic_optimizer": {"kind": "adam", "lr": 3e-3, "max_grad_norm": 1.0},
        "entropy_coef": 0.01,
        "n_envs": n_envs,
        "checkpoint_every": 1
    });
    common::set_algorithm_keys(&mut c, algorithm);
    if algorithm == "actor-critic-traces" {
        c["entropy_coef"] = 0.0.into();
    }
    if let Some(cell) = case.split('+').nth(1) {
        for net in ["policy", "value"] {
            c[net]["recurrent"] = json!({"kind": cell, "hidden": 8});
        }
    }
    c
}

/// The algorithms and env counts under test.
fn cases() -> Vec<(&'static str, usize)> {
    let mut cases: Vec<_> = ALGORITHMS
        .iter()
        .flat_map(|&a| [1, 8].map(|n| (a, n)))
        .collect();
    cases.extend([("a2c+lstm", 8), ("ppo+gru", 8), ("ppo+lstm", 2)]);
    cases
}

fn same_runs(a: &Path, b: &Path, runs: usize) {
    common::same_runs(
        a,
        b,
        runs,
        &["episodes", "env_steps", "lengths", "entropy", "critic_loss"],
    );
}

/// Every algorithm trains with one env and with eight: each run records its episodes (one
/// per entry in every series), and eight envs play eight times the episodes' steps of one
/// per update where the algorithm updates per episode or per step.
#[test]
fn every_algorithm_trains_with_one_and_with_eight_envs() {
    let tmp = common::tempdir();
    for (algorithm, n_envs) in cases() {
        let cfg = write_config(tmp.path(), "c.json", &config(algorithm, n_envs, 40));
        let out = tmp.path().join(format!("{algorithm}-{n_envs}"));
        common::train_ok(&cfg, &out, &[]);
        for k in 0..2 {
            let m = read_json(&out.join(format!("run-{k}/metrics.json")));
            let episodes = m["episodes"].as_u64().unwrap();
            match base(algorithm) {
                // Rollout runs stop at the first update at or past the budget.
                "a2c" | "ppo" => assert!(episodes >= 40, "{algorithm} {n_envs}: {episodes}"),
                _ => assert_eq!(episodes, 40, "{algorithm} {n_envs}"),
            }
            let lengths: Vec<u64> = serde_json::from_value(m["lengths"].clone()).unwrap();
            let (steps, finished) = (m["env_steps"].as_u64().unwrap(), lengths.iter().sum());
            assert!(
                steps >= finished,
                "{algorithm} {n_envs}: {steps} env steps < {finished} in finished episodes"
            );
        }
        let one = tmp.path().join(format!("{algorithm}-1"));
        if n_envs == 8 && one.exists() {
            assert_ne!(
                returns_of(&one.join("run-0")),
                returns_of(&out.join("run-0")),
                "{algorithm}: eight envs train differently from one"
            );
        }
    }
}

/// A run SIGKILLed in the middle of training resumes to the bits of a run never stopped;
/// with eight envs, actor-critic (which checkpoints between any two steps) is killed after
/// a checkpoint taken in the middle of its envs' episodes.
#[test]
fn every_algorithm_resumes_exactly_after_a_kill() {
    let tmp = common::tempdir();
    for (algorithm, n_envs) in cases() {
        let episodes = 200;
        let mut c = config(algorithm, n_envs, episodes);
        c["runs"] = 1.into();
        let cfg = write_config(tmp.path(), "c.json", &c);
        let killed = tmp.path().join(format!("{algorithm}-{n_envs}-killed"));
        let mut child = common::spawn_train(&cfg, &killed, &[]);
        let ckpt = killed.join("run-0/checkpoint.pgrl");
        let mid_episode = |state: &pgrl::checkpoint::RunState| {
            state
                .rollout
                .as_ref()
                .is_some_and(|r| r.envs.iter().any(|e| !e.actions.is_empty()))
        };
        let wanted = |state: &pgrl::checkpoint::RunState| {
            state.record.episodes >= 30
                && (mid_episode(state)
                    || !(algorithm.starts_with("actor-critic") && n_envs > 1
                        || algorithm.contains('+')))
        };
        common::wait_for_marker(&mut child, || {
            pgrl::checkpoint::load_state(&ckpt).is_ok_and(|s| wanted(&s))
        });
        child.kill().unwrap();
        child.wait().unwrap();
        let state = pgrl::checkpoint::load_state(&ckpt).unwrap();
        assert!(
            (state.record.episodes as usize) < episodes,
            "{algorithm} {n_envs}: the kill came too late to test anything"
        );
        common::pgrl()
            .args(["resume", "-q"])
            .arg(&killed)
            .assert()
            .success();
        let straight = tmp.path().join(format!("{algorithm}-{n_envs}-straight"));
        common::train_ok(&cfg, &straight, &[]);
        same_runs(&straight, &killed, 1);
    }
}

/// Runs trained as one cohort (stacked networks, one program) get the bits each gets alone,
/// with different learning rates per run.
#[test]
fn cohorts_are_bit_identical_to_runs_alone_for_every_algorithm() {
    let tmp = common::tempdir();
    for (algorithm, n_envs) in cases() {
        let mut c = config(algorithm, n_envs, 24);
        c["runs"] = 3.into();
        let mut config = Config::from_value(c).unwrap();
        config.device = pgrl::device::DeviceKind::Ndarray;
        let name = format!("{algorithm}-{n_envs}");
        let (a, b) = (
            tmp.path().join(format!("{name}-cohort")),
            tmp.path().join(format!("{name}-alone")),
        );
        let batched = train_batched(&a, &config, true);
        let alone = train_batched(&b, &config, false);
        assert_eq!(batched, alone, "{name}");
        for k in 0..3 {
            assert_eq!(weight_bits(&a, k), weight_bits(&b, k), "{name} run {k}");
        }
        assert_ne!(
            batched[0], batched[1],
            "{name}: runs of different seeds differ"
        );
    }
}
