//! Issue 32, items 3 and 4: a rollout run's checkpoint stays small while its episodes run
//! on (the replayed actions are binary, under a cap with a clear message), and `resume
//! --force` refuses the edits it cannot honour, naming the key, recording nothing.

mod common;
use common::one_line_error;
use common::{read_json, snapshot, write_config};
use serde_json::{Value, json};
use std::path::Path;

/// Pendulum A2C whose episodes never end within the test (a 10⁶-step cap), 2 envs.
fn endless_pendulum() -> Value {
    json!({
        "name": "pendulum-endless",
        "env": {"name": "pendulum", "max_episode_steps": 1_000_000},
        "algorithm": "a2c",
        "gamma": 0.9,
        "env_steps": 2000,
        "runs": 1,
        "seed": 3,
        "n_envs": 2,
        "n_steps": 500,
        "policy": {"hidden": [16], "activation": "tanh", "distribution": "gaussian",
                   "log_std": {"init": -0.5}},
        "value": {"hidden": [16], "activation": "tanh"},
        "actor_optimizer": {"kind": "adam", "lr": 1e-3},
        "critic_optimizer": {"kind": "adam", "lr": 1e-3}
    })
}

fn checkpoint_bytes(exp: &Path) -> u64 {
    std::fs::metadata(exp.join("run-0/checkpoint.pgrl"))
        .unwrap()
        .len()
}

/// Item 3: each env step of an episode in progress adds 4 bytes (one f32) to the
/// checkpoint of a 1-value box action (13 bytes as JSON before); above the cap, the
/// checkpoint is refused with a message naming the limit and the remedy, and the run keeps
/// its last good checkpoint.
#[test]
fn replayed_actions_are_binary_and_capped() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "p.json", &endless_pendulum());
    let exp = tmp.path().join("e");
    common::train_ok(&cfg, &exp, &[]);
    let at_2000 = checkpoint_bytes(&exp);
    common::resume_ok(&exp, &["--env-steps", "6000"]);
    let per_step = (checkpoint_bytes(&exp) - at_2000) as f64 / 4000.0;
    assert!(per_step <= 4.1, "{per_step} bytes per env step");

    let capped = tmp.path().join("capped");
    let out = common::pgrl()
        .env("PGRL_TEST_MAX_REPLAY_BYTES", "4000")
        .args(["train", "-q", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&capped)
        .assert()
        .code(1);
    let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
    for needle in [
        "bytes of actions to replay on resume",
        "limit of 4000",
        "env.max_episode_steps",
        "n_envs",
    ] {
        assert!(err.contains(needle), "{needle:?} not in {err}");
    }
}

/// A tiny PPO run on CartPole (2 envs), trained, with its config.json as JSON.
fn trained_ppo(tmp: &Path) -> (std::path::PathBuf, Value) {
    let c = json!({
        "name": "edits",
        "env": {"name": "cartpole"},
        "algorithm": "ppo",
        "gamma": 0.99,
        "env_steps": 256,
        "runs": 1,
        "seed": 1,
        "n_envs": 2,
        "n_steps": 32,
        "epochs": 2,
        "minibatches": 2,
        "policy": {"hidden": [8]},
        "value": {"hidden": [8]},
        "actor_optimizer": {"kind": "adam", "lr": 1e-3},
        "critic_optimizer": {"kind": "adam", "lr": 1e-3}
    });
    let cfg = write_config(tmp, "c.json", &c);
    let exp = tmp.join("e");
    common::train_ok(&cfg, &exp, &[]);
    let written = read_json(&exp.join("config.json"));
    (exp, written)
}

/// Item 4: `n_envs` (raised or lowered), the networks' shapes, the env, an initial-weight
/// key and normalisation are refused by `resume --force` (exit 2, the key named, nothing
/// written or recorded), as is `env.max_episode_steps` lowered under an episode in
/// progress (it blamed the env's determinism); a key that does take effect is recorded,
/// and a key absent when trained reads "not set", not "null".
#[test]
fn resume_force_refuses_the_edits_it_cannot_honour() {
    let tmp = common::tempdir();
    let (exp, written) = trained_ppo(tmp.path());
    let edits: [(&str, Value, &[&str]); 8] = [
        ("n_envs", json!(4), &["n_envs", "each of its envs"]),
        ("n_envs", json!(1), &["n_envs"]),
        ("policy", json!({"hidden": [16]}), &["policy.hidden"]),
        ("value", json!({"hidden": [8, 8]}), &["value.hidden"]),
        (
            "env",
            json!({"name": "acrobot"}),
            &["env.name", "another env"],
        ),
        (
            "policy",
            json!({"hidden": [8], "output_init_scale": 0.5}),
            &["policy.output_init_scale", "initial weights"],
        ),
        (
            "normalize",
            json!({"observations": true}),
            &["normalize.observations"],
        ),
        (
            "env",
            json!({"name": "cartpole", "max_episode_steps": 1}),
            &["env.max_episode_steps", "into its episode"],
        ),
    ];
    for (key, value, needles) in edits {
        let mut edited = written.clone();
        edited[key] = value;
        std::fs::write(exp.join("config.json"), edited.to_string()).unwrap();
        let before = snapshot(&exp);
        let out = common::pgrl()
            .args(["resume", "-q", "--force", "--env-steps", "512"])
            .arg(&exp)
            .assert();
        one_line_error(out.get_output(), 2, needles);
        assert_eq!(snapshot(&exp), before, "{key}: nothing written");
        assert!(!exp.join("config-changes.jsonl").exists(), "{key}");
    }
    // A change that takes effect, and one from "not set".
    let mut edited = written.clone();
    edited["actor_optimizer"]["max_grad_norm"] = json!(0.5);
    std::fs::write(exp.join("config.json"), edited.to_string()).unwrap();
    let refused = common::pgrl()
        .args(["resume", "-q", "--env-steps", "512"])
        .arg(&exp)
        .assert();
    one_line_error(
        refused.get_output(),
        2,
        &["actor_optimizer.max_grad_norm (not set when trained, now 0.5)"],
    );
    let err = String::from_utf8_lossy(&refused.get_output().stderr).to_string();
    assert!(!err.contains("null"), "{err}");
    common::resume_ok(&exp, &["--force", "--env-steps", "512"]);
    let record = std::fs::read_to_string(exp.join("config-changes.jsonl")).unwrap();
    assert_eq!(record.lines().count(), 1, "{record}");
    assert!(record.contains("actor_optimizer.max_grad_norm"), "{record}");
}
