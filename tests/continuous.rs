//! Gaussian policies on continuous actions (Pendulum-v1): every algorithm trains one,
//! resumes exactly and gives the same bits in a cohort as alone; PPO learns Pendulum;
//! evaluation, rendering and checkpoints follow the policy; configs that do not fit are
//! refused in one line with nothing written.

mod common;
use common::{pgrl, read_json, returns_of, train_batched, write_config};
use pgrl::config::Config;
use serde_json::{Value, json};
use std::path::Path;

/// A short Pendulum config of `algorithm` with a Gaussian policy (3 runs).
fn pendulum_config(algorithm: &str, episodes: usize) -> Value {
    let mut c = json!({
        "name": format!("pendulum-{algorithm}"),
        "env": {"name": "pendulum", "max_episode_steps": 40},
        "algorithm": algorithm,
        "gamma": 0.9,
        "episodes": episodes,
        "runs": 3,
        "seed": 5,
        "policy": {"hidden": [16], "activation": "tanh", "distribution": "gaussian",
                   "log_std": {"init": -0.5}},
        "value": {"hidden": [16], "activation": "tanh"},
        "actor_optimizer": {"kind": "adam", "lr": 1e-3},
        "critic_optimizer": {"kind": "adam", "lr": 1e-3, "max_grad_norm": 1.0},
        "checkpoint_every": 1
    });
    match algorithm {
        "actor-critic-traces" => {
            c["traces"] = json!({"lambda_actor": 0.8, "lambda_critic": 0.8});
        }
        "a2c" | "ppo" => {
            c["n_envs"] = 2.into();
            c["n_steps"] = 30.into();
            c["normalize"] = json!({"observations": true, "rewards": true});
            c["entropy_coef"] = 0.01.into();
        }
        _ => c["entropy_coef"] = 0.01.into(),
    }
    if algorithm == "ppo" {
        c["epochs"] = 2.into();
        c["minibatches"] = 2.into();
    }
    c
}

/// The variants of the Gaussian each algorithm is tested with.
fn variants(algorithm: &str) -> Vec<Value> {
    let mut c = pendulum_config(algorithm, 8);
    let plain = c.clone();
    c["policy"]["log_std"] = json!({"state_dependent": true, "init": -0.3, "min": -3, "max": 0.5});
    c["policy"]["squash"] = "tanh".into();
    vec![plain, c]
}

fn same_runs(a: &Path, b: &Path, runs: usize) {
    let keys = [
        "env_steps",
        "episodes",
        "entropy",
        "actor_loss",
        "action_std",
    ];
    common::same_runs(a, b, runs, &keys);
    for k in 0..runs {
        let m = read_json(&a.join(format!("run-{k}/metrics.json")));
        assert!(
            m["action_std"].is_array(),
            "run {k}: a Gaussian run records action_std"
        );
    }
}

/// Every algorithm, with a state-independent log σ (clipped actions) and with a log σ head
/// (tanh-squashed): stopped half-way and resumed equals straight through, and a cohort of
/// three equals each run trained alone, bit for bit (the log σ vector included).
#[test]
fn every_algorithm_trains_a_gaussian_policy_resumes_exactly_and_batches_bit_identically() {
    let tmp = common::tempdir();
    for algorithm in [
        "reinforce",
        "actor-critic",
        "actor-critic-traces",
        "a2c",
        "ppo",
    ] {
        for (v, config) in variants(algorithm).into_iter().enumerate() {
            let name = format!("{algorithm}-{v}");
            let cfg = write_config(tmp.path(), &format!("{name}.json"), &config);
            let straight = tmp.path().join(format!("{name}-straight"));
            common::train_ok(&cfg, &straight, &["--jobs", "1"]);
            let resumed = tmp.path().join(format!("{name}-resumed"));
            common::train_ok(&cfg, &resumed, &["--jobs", "1", "--episodes", "4"]);
            let state = pgrl::checkpoint::load_state(&resumed.join("run-0/checkpoint.pgrl"));
            if let Some(rollout) = state
                .unwrap()
                .rollout
                .filter(|_| ["a2c", "ppo"].contains(&algorithm))
            {
                // A rollout run stops in the middle of episodes: resume replays box actions
                // (the others stop between episodes).
                let actions: Vec<_> = rollout.envs.iter().flat_map(|e| &e.actions).collect();
                assert!(!actions.is_empty(), "{name}: no episode in progress");
                assert!(
                    actions
                        .iter()
                        .all(|a| matches!(a, pgrl::env::Action::Box(v) if v.len() == 1)),
                    "{name}"
                );
            }
            pgrl()
                .args(["resume", "-q", "--episodes", "8"])
                .arg(&resumed)
                .assert()
                .success();
            same_runs(&straight, &resumed, 3);

            let parsed = Config::from_value(config.clone()).unwrap();
            let together = train_batched(&tmp.path().join(format!("{name}-b")), &parsed, true);
            let alone = train_batched(&tmp.path().join(format!("{name}-a")), &parsed, false);
            assert_eq!(together, alone, "{name}: cohort vs alone");
            same_runs(
                &tmp.path().join(format!("{name}-b")),
                &tmp.path().join(format!("{name}-a")),
                3,
            );
            let m = read_json(&straight.join("run-0/metrics.json"));
            let std = m["action_std"].as_array().unwrap();
            assert!(
                std.iter().all(|s| s.as_f64().unwrap() > 0.0),
                "{name}: σ is positive"
            );
            let returns = returns_of(&straight.join("run-0"));
            assert!(returns.iter().all(|r| r.is_finite() && *r <= 0.0), "{name}");
        }
    }
}

/// PPO learns Pendulum: every run's last 20 episodes average above −500 within 60k env
/// steps (a random policy scores about −1200; the shipped config reaches about −170).
#[test]
fn ppo_learns_pendulum() {
    let tmp = common::tempdir();
    let config = json!({
        "name": "pendulum-ppo-learns",
        "env": {"name": "pendulum"},
        "algorithm": "ppo",
        "gamma": 0.9,
        "env_steps": 60000,
        "runs": 2,
        "seed": 0,
        "device": "flex",
        "n_envs": 4,
        "n_steps": 1024,
        "epochs": 10,
        "minibatches": 64,
        "advantage": {"kind": "gae", "lambda": 0.95},
        "normalize": {"observations": false, "rewards": true},
        "policy": {"hidden": [64, 64], "activation": "tanh", "distribution": "gaussian"},
        "value": {"hidden": [64, 64], "activation": "tanh"},
        "actor_optimizer": {"kind": "adam", "lr": 1e-3, "max_grad_norm": 0.5},
        "critic_optimizer": {"kind": "adam", "lr": 1e-3, "max_grad_norm": 0.5}
    });
    let cfg = write_config(tmp.path(), "c.json", &config);
    let out = tmp.path().join("out");
    common::train_ok(&cfg, &out, &[]);
    for k in 0..2 {
        let returns = returns_of(&out.join(format!("run-{k}")));
        let last: f64 = returns[returns.len() - 20..].iter().sum::<f64>() / 20.0;
        assert!(last > -500.0, "run {k}: last 20 episodes {last}");
        // The first 20 episodes end before the first update (4 envs × 1024 steps): they
        // record the initial policy's σ = e⁰ and its entropy ½(1 + ln 2π), not zeros.
        let m = read_json(&out.join(format!("run-{k}/metrics.json")));
        assert_eq!(m["action_std"][0], 1.0);
        let h = m["entropy"][0].as_f64().unwrap();
        assert!((h - 1.418_938_5).abs() < 1e-6, "{h}");
        assert!(
            m["action_std"][25].as_f64().unwrap() < 1.0,
            "σ moves after updates"
        );
    }
}

/// `eval` plays the greedy (mean) action and a sampled one; `render` draws the pendulum.
#[test]
fn a_gaussian_run_evaluates_and_renders() {
    let tmp = common::tempdir();
    let mut config = pendulum_config("ppo", 4);
    config["runs"] = 1.into();
    let cfg = write_config(tmp.path(), "c.json", &config);
    let out = tmp.path().join("out");
    common::train_ok(&cfg, &out, &[]);
    for greedy in [true, false] {
        let mut cmd = pgrl()
            .args(["eval", "--episodes", "3"])
            .arg(out.join("run-0"));
        if greedy {
            cmd = cmd.arg("--greedy");
        }
        cmd.assert().success().stdout_contains("return");
    }
    let gif = tmp.path().join("p.gif");
    pgrl()
        .args(["render", "--episodes", "1", "--out"])
        .arg(&gif)
        .arg(&out)
        .assert()
        .success()
        .stdout_contains("wrote");
    assert!(std::fs::metadata(&gif).unwrap().len() > 1000);
}

/// A policy that does not fit the env, or bad log σ keys: one line naming the key, exit 2,
/// nothing written.
#[test]
fn configs_that_do_not_fit_are_refused_in_one_line() {
    let tmp = common::tempdir();
    let gaussian_cartpole = {
        let mut c = pendulum_config("ppo", 4);
        c["env"] = json!({"name": "cartpole"});
        c
    };
    let categorical_pendulum = {
        let mut c = pendulum_config("ppo", 4);
        c["policy"] = json!({"hidden": [8]});
        c
    };
    let bounds = {
        let mut c = pendulum_config("ppo", 4);
        c["policy"]["log_std"] = json!({"min": 1, "max": -1});
        c
    };
    let init = {
        let mut c = pendulum_config("ppo", 4);
        c["policy"]["log_std"] = json!({"init": 5});
        c
    };
    let value_key = {
        let mut c = pendulum_config("ppo", 4);
        c["value"]["distribution"] = "gaussian".into();
        c
    };
    for (config, starts) in [
        (gaussian_cartpole, "policy.distribution"),
        (categorical_pendulum, "policy.distribution"),
        (bounds, "policy.log_std.min and max"),
        (init, "policy.log_std.init"),
        (value_key, "value.distribution"),
    ] {
        let cfg = write_config(tmp.path(), "bad.json", &config);
        let out = tmp.path().join("never");
        let output = pgrl()
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .assert()
            .code(2);
        let stderr = String::from_utf8_lossy(&output.get_output().stderr).to_string();
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
        assert!(stderr.contains(starts), "{starts}: {stderr}");
        assert!(!out.exists(), "{starts}: nothing is written");
    }
}

/// Sweeps and `pgrl tune` reach the Gaussian's keys like any other: each point or trial
/// trains with its own log σ settings.
#[test]
fn sweeps_and_tune_set_the_gaussian_keys() {
    let tmp = common::tempdir();
    let mut base = pendulum_config("ppo", 2);
    base["runs"] = 1.into();
    write_config(tmp.path(), "base.json", &base);
    let sweep = write_config(
        tmp.path(),
        "sweep.json",
        &json!({"name": "gaussian-sweep", "base": "base.json",
                "grid": [{"policy.log_std.init": [-1.0, 0.0], "policy.squash": ["none", "tanh"]}]}),
    );
    let out = tmp.path().join("sweep");
    pgrl()
        .args(["sweep", "-q", "--out"])
        .arg(&out)
        .arg(&sweep)
        .assert()
        .success();
    let mut seen = std::collections::BTreeSet::new();
    for p in 0..4 {
        let point = out.join(format!("gaussian-sweep-p{p:03}"));
        let c = read_json(&point.join("config.json"));
        seen.insert((
            c["policy"]["log_std"]["init"].to_string(),
            c["policy"]["squash"].to_string(),
        ));
        assert!(!returns_of(&point.join("run-0")).is_empty());
    }
    assert_eq!(seen.len(), 4, "{seen:?}");
    let search = write_config(
        tmp.path(),
        "tune.json",
        &json!({"name": "gaussian-tune", "base": "base.json", "pruner": null,
                "space": {"policy.log_std.init": {"uniform": [-1.5, 0.5]},
                          "policy.log_std.state_dependent": {"choice": [false, true]}}}),
    );
    let out = tmp.path().join("tune");
    pgrl()
        .args(["tune", "-q", "--trials", "3", "--out"])
        .arg(&out)
        .arg(&search)
        .assert()
        .success();
    let best = read_json(&out.join("best-config.json"));
    assert_eq!(best["policy"]["distribution"], "gaussian");
    assert!(best["policy"]["log_std"]["init"].is_number());
}
