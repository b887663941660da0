//! A training budget in env steps (`"env_steps": N` instead of `"episodes"`): each run stops
//! at the end of the first episode at which its env steps reach N, exactly under resume
//! (also after a signal), in a cohort as alone, with step schedules and a step axis in plots.

mod common;
use common::{pgrl, read_json, returns_of, saved_weights, write_config};
use serde_json::Value;
use std::path::Path;

fn lengths_of(run_dir: &Path) -> Vec<u64> {
    let m = read_json(&run_dir.join("metrics.json"));
    serde_json::from_value(m["lengths"].clone()).unwrap()
}

fn series(run_dir: &Path, name: &str) -> Vec<f64> {
    let m = read_json(&run_dir.join("metrics.json"));
    serde_json::from_value(m[name].clone()).unwrap()
}

/// The tiny config with a step budget instead of episodes.
fn steps_config(algorithm: &str, steps: u64) -> Value {
    let mut c = common::tiny_config(algorithm);
    c.as_object_mut().unwrap().remove("episodes");
    c["env_steps"] = steps.into();
    c
}

/// Asserts that every run of `dir` stopped at the first episode end at or after `budget`.
fn stopped_at_budget(dir: &Path, runs: usize, budget: u64) {
    for k in 0..runs {
        let rdir = dir.join(format!("run-{k}"));
        let lengths = lengths_of(&rdir);
        let total: u64 = lengths.iter().sum();
        let last = *lengths.last().unwrap();
        assert!(total >= budget, "run {k}: {total} steps < {budget}");
        assert!(
            total - last < budget,
            "run {k}: went on after {budget} steps"
        );
        let m = read_json(&rdir.join("metrics.json"));
        assert_eq!(m["env_steps"].as_u64(), Some(total), "run {k}");
    }
}

#[test]
fn a_step_budget_stops_each_run_at_the_first_episode_end_past_it() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &steps_config("reinforce", 700));
    let dir = tmp.path().join("e");
    common::train_ok(&cfg, &dir, &["--jobs", "1"]);
    stopped_at_budget(&dir, 2, 700);
    // The config keeps its budget; a finished run is finished for resume.
    let stored = read_json(&dir.join("config.json"));
    assert_eq!(stored["env_steps"], 700);
    assert!(stored.get("episodes").is_none());
    pgrl()
        .args(["resume", "-q"])
        .arg(&dir)
        .assert()
        .success()
        .stdout_contains("have finished 700 env steps; nothing to do");
    // `resume --env-steps` extends it to what a run trained to the larger budget holds.
    pgrl()
        .args(["resume", "-q", "--env-steps", "1500"])
        .arg(&dir)
        .assert()
        .success();
    stopped_at_budget(&dir, 2, 1500);
    let straight = tmp.path().join("straight");
    common::train_ok(&cfg, &straight, &["--env-steps", "1500"]);
    for k in 0..2 {
        let run = format!("run-{k}");
        assert_eq!(
            returns_of(&dir.join(&run)),
            returns_of(&straight.join(&run))
        );
    }
    // `train --env-steps` replaces an episode budget.
    let ep = write_config(tmp.path(), "ep.json", &common::tiny_config("reinforce"));
    let swapped = tmp.path().join("swapped");
    common::train_ok(&ep, &swapped, &["--env-steps", "700"]);
    for k in 0..2 {
        let run = format!("run-{k}");
        assert_eq!(
            returns_of(&swapped.join(&run)),
            returns_of(&straight.join(&run))[..returns_of(&swapped.join(&run)).len()]
        );
    }
    stopped_at_budget(&swapped, 2, 700);
}

#[test]
fn both_budgets_or_both_schedule_forms_are_refused() {
    let tmp = common::tempdir();
    let out = tmp.path().join("never");
    let mut both = steps_config("reinforce", 500);
    both["episodes"] = 10.into();
    let mut decay = steps_config("reinforce", 500);
    decay["actor_optimizer"]["lr_decay_episodes"] = 10.into();
    decay["actor_optimizer"]["lr_decay_steps"] = 100.into();
    let mut warmup = steps_config("reinforce", 500);
    warmup["critic_optimizer"]["lr_warmup_episodes"] = 10.into();
    warmup["critic_optimizer"]["lr_warmup_steps"] = 100.into();
    let mut entropy = steps_config("reinforce", 500);
    entropy["entropy_coef"] = 0.01.into();
    entropy["entropy_decay_episodes"] = 10.into();
    entropy["entropy_decay_steps"] = 100.into();
    let mut zero = steps_config("reinforce", 500);
    zero["env_steps"] = 0.into();
    let mut none = steps_config("reinforce", 500);
    none.as_object_mut().unwrap().remove("env_steps");
    for (name, config, needle) in [
        (
            "both",
            both,
            "episodes and env_steps: give one budget, not both",
        ),
        (
            "decay",
            decay,
            "lr_decay_episodes and actor_optimizer.lr_decay_steps",
        ),
        (
            "warmup",
            warmup,
            "lr_warmup_episodes and critic_optimizer.lr_warmup_steps",
        ),
        (
            "entropy",
            entropy,
            "entropy_decay_episodes and entropy_decay_steps",
        ),
        ("zero", zero, "env_steps: must be at least 1"),
        ("none", none, "give `episodes` or `env_steps`"),
    ] {
        let cfg = write_config(tmp.path(), &format!("{name}.json"), &config);
        let assert = pgrl()
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .assert()
            .code(2);
        let err = String::from_utf8_lossy(&assert.get_output().stderr).to_string();
        assert_eq!(err.trim_end().lines().count(), 1, "{name}: {err}");
        assert!(err.contains(needle), "{name}: {err}");
    }
    let cfg = write_config(tmp.path(), "ok.json", &common::tiny_config("reinforce"));
    for args in [
        vec!["--episodes", "5", "--env-steps", "100"],
        vec!["--set", "episodes=5", "--set", "env_steps=100"],
    ] {
        let assert = pgrl()
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .args(&args)
            .assert()
            .failure();
        let err = String::from_utf8_lossy(&assert.get_output().stderr).to_string();
        assert!(
            err.contains("env-steps") || err.contains("give one budget"),
            "{args:?}: {err}"
        );
    }
    pgrl()
        .args(["resume", "--episodes", "5", "--env-steps", "100"])
        .arg(tmp.path())
        .assert()
        .code(2);
    assert!(!out.exists());
}

/// SIGINT, then SIGTERM, in the middle of step-budget runs (2 jobs): `pgrl resume` continues
/// each to the same bits as an uninterrupted run.
#[test]
fn resume_after_a_signal_continues_a_step_budget_exactly() {
    let tmp = common::tempdir();
    let mut c = steps_config("actor-critic", 12_000);
    c["runs"] = 3.into();
    c["checkpoint_every"] = 10.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let straight = tmp.path().join("straight");
    common::train_ok(&cfg, &straight, &["--jobs", "1"]);
    stopped_at_budget(&straight, 3, 12_000);
    for signal in ["-INT", "-TERM"] {
        common::stop_resume_matches(tmp.path(), &cfg, 3, 10, signal, &[], "2");
    }
}

/// Runs with step budgets batched in one cohort (they leave it after different numbers of
/// episodes) equal the same runs trained alone, bit for bit; a step schedule included.
#[test]
fn batched_step_budgets_equal_runs_alone() {
    let tmp = common::tempdir();
    let mut c = steps_config("actor-critic", 3000);
    c["runs"] = 4.into();
    c["actor_optimizer"]["lr_decay_steps"] = 2500.into();
    c["entropy_coef"] = 0.01.into();
    c["entropy_decay_steps"] = 2000.into();
    for (name, batched) in [("batched", true), ("alone", false)] {
        c["batched"] = batched.into();
        let cfg = write_config(tmp.path(), &format!("{name}.json"), &c);
        common::train_ok(&cfg, &tmp.path().join(name), &["--jobs", "1"]);
    }
    let (batched, alone) = (tmp.path().join("batched"), tmp.path().join("alone"));
    let mut episodes = Vec::new();
    for k in 0..4 {
        let run = format!("run-{k}");
        let r = returns_of(&batched.join(&run));
        assert_eq!(r, returns_of(&alone.join(&run)), "run {k}");
        assert_eq!(
            saved_weights(&batched, k),
            saved_weights(&alone, k),
            "run {k}"
        );
        episodes.push(r.len());
    }
    stopped_at_budget(&batched, 4, 3000);
    episodes.dedup();
    assert!(
        episodes.len() > 1,
        "every run played as many episodes: {episodes:?}"
    );
}

/// `lr_decay_steps`, `lr_warmup_steps` and `entropy_decay_steps` set each episode's values
/// from the env steps done when it starts (as `actor_lr`, `critic_lr` and `entropy_coef`
/// record them).
#[test]
fn step_schedules_follow_the_env_steps_at_each_episode_start() {
    let tmp = common::tempdir();
    let mut c = steps_config("actor-critic", 1500);
    c["runs"] = 1.into();
    c["actor_optimizer"]["lr_decay_steps"] = 1000.into();
    c["actor_optimizer"]["lr_end"] = 1e-3.into();
    c["critic_optimizer"]["lr_warmup_steps"] = 400.into();
    c["entropy_coef"] = 0.05.into();
    c["entropy_decay_steps"] = 800.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let dir = tmp.path().join("e");
    common::train_ok(&cfg, &dir, &[]);
    let rdir = dir.join("run-0");
    let (actor, critic, coef) = (
        series(&rdir, "actor_lr"),
        series(&rdir, "critic_lr"),
        series(&rdir, "entropy_coef"),
    );
    let mut done = 0u64;
    for (e, length) in lengths_of(&rdir).into_iter().enumerate() {
        let p = (done as f64 / 1000.0).min(1.0);
        let want = 3e-3 * (1.0 - p) + 1e-3 * p;
        assert!((actor[e] - want).abs() < 1e-15, "actor lr at episode {e}");
        let want = if done < 400 {
            1e-2 * done as f64 / 400.0
        } else {
            1e-2
        };
        assert!((critic[e] - want).abs() < 1e-15, "critic lr at episode {e}");
        let want = 0.05 * (1.0 - done as f64 / 800.0).max(0.0);
        assert!(
            (coef[e] - want).abs() < 1e-15,
            "entropy_coef at episode {e}"
        );
        done += length;
    }
    assert!(done >= 1500 && actor.last() == Some(&1e-3));
}

#[test]
fn plot_on_an_env_step_axis_writes_a_png() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &steps_config("reinforce", 600));
    let dir = tmp.path().join("e");
    common::train_ok(&cfg, &dir, &[]);
    for (name, extra) in [
        ("std.png", vec![]),
        ("smooth.png", vec!["--smooth", "5"]),
        ("iqm.png", vec!["--band", "iqm", "--reps", "50"]),
    ] {
        let png = tmp.path().join(name);
        pgrl()
            .args(["plot", "--x", "env-steps", "--out"])
            .arg(&png)
            .args(&extra)
            .arg(&dir)
            .assert()
            .success();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{name}");
    }
    let default = tmp.path().join("default.png");
    let steps = tmp.path().join("std.png");
    pgrl()
        .args(["plot", "--out"])
        .arg(&default)
        .arg(&dir)
        .assert()
        .success();
    assert_ne!(
        std::fs::read(&default).unwrap(),
        std::fs::read(&steps).unwrap()
    );
    pgrl()
        .args(["plot", "--x", "env-steps", "--metric", "entropy"])
        .arg(&dir)
        .assert()
        .code(2);
}
