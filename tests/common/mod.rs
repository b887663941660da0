//! Helpers shared by the CLI tests.
#![allow(dead_code)]

use assert_cmd::Command;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub fn pgrl() -> Command {
    Command::cargo_bin("pgrl").unwrap()
}

/// A small, fast config (Cat-vs-Monsters, short episodes, small networks).
pub fn tiny_config(algorithm: &str) -> Value {
    json!({
        "name": format!("tiny-{algorithm}"),
        "env": {"name": "cat-monsters", "max_episode_steps": 60},
        "algorithm": algorithm,
        "gamma": 0.925,
        "episodes": 30,
        "runs": 2,
        "seed": 11,
        "policy": {"hidden": [16]},
        "value": {"hidden": [16]},
        "actor_optimizer": {"kind": "adam", "lr": 3e-3},
        "critic_optimizer": {"kind": "adam", "lr": 1e-2},
        "checkpoint_every": 5
    })
}

/// `pgrl train -q [extra...] --config CFG --out OUT`, which must succeed.
pub fn train_ok(cfg: &Path, out: &Path, extra: &[&str]) {
    pgrl()
        .args(["train", "-q"])
        .args(extra)
        .arg("--config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .assert()
        .success();
}

pub fn write_config(dir: &Path, name: &str, config: &Value) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(config).unwrap()).unwrap();
    path
}

pub fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

pub fn returns_of(run_dir: &Path) -> Vec<f64> {
    serde_json::from_value(read_json(&run_dir.join("metrics.json"))["returns"].clone()).unwrap()
}

/// Every file under `dir` with its bytes (to check that nothing changed).
pub fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    if dir.is_dir() {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                out.extend(snapshot(&path));
            } else {
                out.insert(path.clone(), std::fs::read(&path).unwrap());
            }
        }
    }
    out
}

/// All parameters of a run's saved networks, as host vectors.
pub fn saved_weights(exp_dir: &Path, run: usize) -> Vec<Vec<f32>> {
    let config = pgrl::train::load_experiment_config(exp_dir).unwrap();
    let (agent, _, _) =
        pgrl::eval::load_agent(&config, &exp_dir.join(format!("run-{run}"))).unwrap();
    let mut out = Vec::new();
    for mlp in [&agent.policy.mlp, &agent.value.mlp] {
        for l in &mlp.layers {
            out.push(pgrl::algo::to_host(l.weight.val()));
            out.push(pgrl::algo::to_host(l.bias.as_ref().unwrap().val()));
        }
    }
    out
}

/// Sends SIGINT to `child` after `after`, then waits (at most a minute) for it to exit.
pub fn interrupt(
    child: &mut std::process::Child,
    after: std::time::Duration,
) -> std::process::ExitStatus {
    std::thread::sleep(after);
    let kill = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "pgrl did not stop after SIGINT"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}
