//! The rollout algorithms (a2c, ppo): R runs × N envs in lockstep. Exact resume between
//! updates while episodes are in progress (also after SIGINT), runs in a cohort
//! bit-identical to runs alone, observation statistics saved and used by evaluation,
//! refused configs, and learning on CartPole.

mod common;
use common::{pgrl, read_json, returns_of, train_batched, weight_bits, write_config};
use pgrl::config::Config;
use serde_json::{Value, json};
use std::path::Path;

/// A small rollout config on CartPole: 3 envs × 20 steps per rollout, both normalisations.
fn rollout_config(algorithm: &str, env_steps: u64) -> Value {
    let mut c = json!({
        "name": format!("cartpole-{algorithm}"),
        "env": {"name": "cartpole"},
        "algorithm": algorithm,
        "gamma": 0.98,
        "env_steps": env_steps,
        "runs": 3,
        "seed": 11,
        "policy": {"hidden": [16], "activation": "tanh"},
        "value": {"hidden": [16], "activation": "tanh"},
        "actor_optimizer": {"kind": "adam", "lr": 3e-3, "lr_decay_steps": 3000},
        "critic_optimizer": {"kind": "adam", "lr": 3e-3, "max_grad_norm": 0.5},
        "entropy_coef": 0.01,
        "n_envs": 3,
        "n_steps": 20,
        "normalize": {"observations": true, "rewards": true},
        "checkpoint_every": 1
    });
    if algorithm == "ppo" {
        c["epochs"] = 2.into();
        c["minibatches"] = 3.into();
        c["clip_range_value"] = 0.5.into();
        c["advantage"] = json!({"kind": "gae", "lambda": 0.9});
    }
    c
}

fn same_runs(a: &Path, b: &Path, runs: usize) {
    let keys = [
        "env_steps",
        "episodes",
        "lengths",
        "entropy",
        "critic_loss",
        "explained_variance",
    ];
    common::same_runs(a, b, runs, &keys);
}

/// Stopping at an update boundary (with every env in the middle of an episode) and resuming
/// gives the run an uninterrupted run gets, bit for bit: the envs are replayed to where
/// they were, the normalisation statistics, RNGs and optimisers restored.
#[test]
fn a_rollout_run_resumes_exactly_between_updates() {
    let tmp = common::tempdir();
    for algorithm in ["ppo", "a2c"] {
        let cfg = write_config(tmp.path(), "c.json", &rollout_config(algorithm, 1800));
        let straight = tmp.path().join(format!("{algorithm}-straight"));
        common::train_ok(&cfg, &straight, &["--jobs", "1"]);
        let resumed = tmp.path().join(format!("{algorithm}-resumed"));
        // 660 steps: 11 rollouts of 60, with episodes in progress.
        common::train_ok(&cfg, &resumed, &["--jobs", "1", "--env-steps", "660"]);
        let ckpt = pgrl::checkpoint::load_state(&resumed.join("run-0/checkpoint.pgrl")).unwrap();
        let rollout = ckpt.rollout.expect("a rollout run saves its rollout state");
        assert_eq!(ckpt.record.env_steps, 660);
        assert_eq!(rollout.updates, 11);
        assert!(
            rollout.envs.iter().any(|e| !e.actions.is_empty()),
            "the stop should fall in the middle of an episode"
        );
        assert!(rollout.observation_stats.is_some() && rollout.reward_scaler.is_some());
        pgrl()
            .args(["resume", "-q", "--env-steps", "1800"])
            .arg(&resumed)
            .assert()
            .success();
        same_runs(&straight, &resumed, 3);
        let m = read_json(&straight.join("run-0/metrics.json"));
        assert_eq!(
            m["env_steps"], 1800,
            "{algorithm}: a rollout run stops at its budget"
        );
    }
}

/// SIGINT in the middle of training: the run stops at an update boundary (checkpointed) and
/// resumes to the same bits as a run never stopped.
#[test]
fn a_rollout_run_resumes_exactly_after_sigint() {
    let tmp = common::tempdir();
    let mut c = rollout_config("ppo", 60_000);
    c["runs"] = 1.into();
    c["checkpoint_every"] = 5.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let stopped = tmp.path().join("stopped");
    let mut child = common::spawn_train(&cfg, &stopped, &[]);
    let metrics = stopped.join("run-0/metrics.json");
    common::wait_for_marker(&mut child, || {
        std::fs::read(&metrics)
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
            .is_some_and(|m| m["episodes"].as_u64().unwrap_or(0) >= 5)
    });
    let status = common::interrupt(&mut child);
    assert_eq!(status.code(), Some(130));
    let state = pgrl::checkpoint::load_state(&stopped.join("run-0/checkpoint.pgrl")).unwrap();
    assert!(
        state.record.env_steps < 60_000,
        "the stop came too late to test anything"
    );
    assert_eq!(
        state.record.env_steps % 60,
        0,
        "a rollout run stops between updates"
    );
    let steps = state.record.env_steps.to_string();
    pgrl()
        .args(["resume", "-q", "--env-steps", &steps])
        .arg(&stopped)
        .assert()
        .success();
    let straight = tmp.path().join("straight");
    common::train_ok(&cfg, &straight, &["--env-steps", &steps]);
    same_runs(&straight, &stopped, 1);
}

/// Runs trained as one cohort (stacked networks, one program) get the bits each gets alone,
/// with different learning rates and entropy coefficients per run, on both devices (an unset
/// `batched` puts a2c and ppo runs in cohorts when there are more runs than jobs).
#[test]
fn rollout_runs_in_a_cohort_are_bit_identical_to_runs_alone() {
    let tmp = common::tempdir();
    for (algorithm, device) in [
        ("ppo", "ndarray"),
        ("a2c", "ndarray"),
        ("ppo", "flex"),
        ("a2c", "flex"),
    ] {
        let mut c = rollout_config(algorithm, 600);
        c["device"] = device.into();
        let config = Config::from_value(c).unwrap();
        let (a, b) = (
            tmp.path().join(format!("{algorithm}-{device}-batched")),
            tmp.path().join(format!("{algorithm}-{device}-alone")),
        );
        let batched = train_batched(&a, &config, true);
        let alone = train_batched(&b, &config, false);
        assert_eq!(batched, alone, "{algorithm}");
        for k in 0..3 {
            assert_eq!(
                weight_bits(&a, k),
                weight_bits(&b, k),
                "{algorithm} run {k}"
            );
        }
        assert_ne!(batched[0], batched[1], "runs of different seeds differ");
    }
}

/// Evaluation and rendering see observations as training did: the checkpoint's statistics.
#[test]
fn evaluation_uses_the_saved_observation_statistics() {
    let tmp = common::tempdir();
    let mut c = rollout_config("ppo", 600);
    c["runs"] = 1.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let dir = tmp.path().join("e");
    common::train_ok(&cfg, &dir, &[]);
    let config = Config::load(&dir.join("config.json")).unwrap();
    let (agent, _, _) = pgrl::eval::load_agent(&config, &dir.join("run-0")).unwrap();
    let state = pgrl::checkpoint::load_state(&dir.join("run-0/checkpoint.pgrl")).unwrap();
    let saved = state.rollout.unwrap().observation_stats.unwrap();
    assert!(
        saved.count > 600.0,
        "every observation counted: {}",
        saved.count
    );
    assert_eq!(agent.observation_stats.as_ref(), Some(&saved));
    assert_eq!(agent.inference_policy().observation_stats, Some(saved));
    pgrl()
        .args(["eval", "--episodes", "2"])
        .arg(&dir)
        .assert()
        .success();
}

/// Bad rollout settings are refused in one line naming the key.
#[test]
fn rollout_settings_are_checked() {
    let refused = |edit: &dyn Fn(&mut Value), needle: &str| {
        let mut c = rollout_config("ppo", 600);
        edit(&mut c);
        let err = format!("{:#}", Config::from_value(c).unwrap_err());
        assert!(err.contains(needle), "{err:?} should mention {needle:?}");
    };
    refused(
        &|c| c["minibatches"] = 7.into(),
        "minibatches: 7 must divide",
    );
    refused(&|c| c["n_envs"] = 0.into(), "n_envs");
    refused(&|c| c["n_steps"] = 0.into(), "n_steps");
    refused(&|c| c["clip_range"] = (-0.1).into(), "clip_range");
    refused(
        &|c| c["advantage"] = json!({"kind": "n-step", "lambda": 0.9}),
        "advantage.lambda",
    );
    refused(
        &|c| c["advantage"] = json!({"kind": "gae", "lambda": 1.5}),
        "advantage.lambda",
    );
    refused(
        &|c| {
            c["algorithm"] = "a2c".into();
        },
        "epochs: only for \"algorithm\": \"ppo\"",
    );
    // Every algorithm takes several envs, within the same range.
    let mut ac = common::tiny_config("actor-critic");
    ac["n_envs"] = 4.into();
    assert_eq!(Config::from_value(ac.clone()).unwrap().n_envs, 4);
    for n in [0, 1025] {
        ac["n_envs"] = n.into();
        let err = format!("{:#}", Config::from_value(ac.clone()).unwrap_err());
        assert!(
            err.contains("n_envs: ") && err.contains("outside 1..=1024"),
            "{err}"
        );
    }
    // The defaults: a2c n-step over 5 steps, ppo GAE 0.95 over 128, 4 epochs × 4 minibatches.
    let mut a2c = rollout_config("a2c", 600);
    for key in ["n_steps", "normalize"] {
        a2c.as_object_mut().unwrap().remove(key);
    }
    let r = Config::from_value(a2c).unwrap().rollout().unwrap();
    assert_eq!(
        (r.n_steps, r.lambda, r.epochs, r.minibatches),
        (5, 1.0, 1, 1)
    );
    assert_eq!((r.clip_range, r.normalize_advantages), (None, false));
    let mut ppo = rollout_config("ppo", 600);
    for key in [
        "n_steps",
        "epochs",
        "minibatches",
        "advantage",
        "clip_range_value",
    ] {
        ppo.as_object_mut().unwrap().remove(key);
    }
    let r = Config::from_value(ppo).unwrap().rollout().unwrap();
    assert_eq!(
        (r.n_steps, r.lambda, r.epochs, r.minibatches),
        (128, 0.95, 4, 4)
    );
    assert_eq!((r.clip_range, r.normalize_advantages), (Some(0.2), true));
}

/// PPO learns CartPole within 60k env steps (the shipped config, shortened): every run's
/// last 20 episodes average at least 400.
#[test]
fn ppo_learns_cartpole() {
    let tmp = common::tempdir();
    let dir = tmp.path().join("e");
    pgrl()
        .args([
            "train",
            "-q",
            "--config",
            "configs/cartpole-ppo.json",
            "--runs",
            "2",
        ])
        .args(["--env-steps", "60000", "--out"])
        .arg(&dir)
        .assert()
        .success();
    for k in 0..2 {
        let returns = returns_of(&dir.join(format!("run-{k}")));
        let tail = &returns[returns.len() - 20..];
        let mean = tail.iter().sum::<f64>() / 20.0;
        assert!(mean >= 400.0, "run {k}: last-20 mean {mean}");
    }
}

/// An episode budget works too (`--set algorithm=ppo` on an episode config): a run stops
/// after the first update at which it has finished that many episodes.
#[test]
fn an_episode_budget_stops_at_the_first_update_past_it() {
    let tmp = common::tempdir();
    let mut c = rollout_config("a2c", 0);
    c.as_object_mut().unwrap().remove("env_steps");
    c["episodes"] = 12.into();
    c["runs"] = 1.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let dir = tmp.path().join("e");
    common::train_ok(&cfg, &dir, &[]);
    let m = read_json(&dir.join("run-0/metrics.json"));
    let lengths: Vec<u64> = serde_json::from_value(m["lengths"].clone()).unwrap();
    let steps = m["env_steps"].as_u64().unwrap();
    assert!(lengths.len() >= 12, "{} episodes", lengths.len());
    assert_eq!(steps % 60, 0, "stops between updates");
    // The same run one update shorter had not finished 12 episodes.
    let earlier = tmp.path().join("earlier");
    let budget = (steps - 60).to_string();
    common::train_ok(&cfg, &earlier, &["--env-steps", &budget]);
    let returns = returns_of(&earlier.join("run-0"));
    assert!(
        returns.len() < 12,
        "{} episodes one update earlier",
        returns.len()
    );
    assert_eq!(returns[..], returns_of(&dir.join("run-0"))[..returns.len()]);
}

/// Worker processes report a rollout run's progress before its first episode has ended
/// (no last-100 mean yet) without garbling the pipe.
#[test]
fn parallel_rollout_runs_report_progress_cleanly() {
    let tmp = common::tempdir();
    let mut c = rollout_config("ppo", 1200);
    c["env"] = json!({"name": "acrobot"});
    c["n_steps"] = 64.into(); // the first update comes before any Acrobot episode can end
    c["minibatches"] = 4.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let out = pgrl()
        .args(["train", "--jobs", "2", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(tmp.path().join("e"))
        .assert()
        .success();
    let stderr = String::from_utf8_lossy(&out.get_output().stderr).to_string();
    assert!(!stderr.contains("unreadable"), "{stderr}");
}
