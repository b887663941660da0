//! Bad input from the command line: one line naming the file and the problem, exit status
//! 2 for input refused before work starts (a bad config, a missing experiment, a usage
//! error) and 1 for a failure during work (a damaged checkpoint, a diverged run), no panic
//! or backtrace, and no file changed.

mod common;
use common::Assert;
use common::*;
use serde_json::json;
use std::path::Path;

/// Asserts a clean failure: the exit code, one line on stderr, containing every `needle`.
fn fails_cleanly(assert: Assert, code: i32, needles: &[&str]) {
    let out = assert.get_output().clone();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(code), "stderr: {stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "{stderr}"
    );
    // clap's usage errors (status 2) add a usage paragraph.
    if code != 2 || !stderr.contains("Usage:") {
        assert_eq!(
            stderr.trim_end().lines().count(),
            1,
            "one line expected: {stderr}"
        );
    }
    for n in needles {
        assert!(stderr.contains(n), "{n:?} not in {stderr:?}");
    }
}

fn train(cfg: &Path, out: &Path) -> Assert {
    pgrl()
        .args(["train", "-q", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .assert()
}

#[test]
fn config_errors() {
    let tmp = common::tempdir();
    let out = tmp.path().join("never");
    fails_cleanly(
        train(&tmp.path().join("missing.json"), &out),
        2,
        &["missing.json", "cannot read config"],
    );

    let syntax = tmp.path().join("syntax.json");
    std::fs::write(&syntax, "{\n  \"name\": \"x\",\n  \"env\": {,\n}").unwrap();
    fails_cleanly(
        train(&syntax, &out),
        2,
        &["syntax.json", "line 3", "column"],
    );

    let cases: Vec<(&str, serde_json::Value, Vec<&str>)> = vec![
        (
            "unknown-key",
            json!({"learning_rate": 1}),
            vec!["unknown field `learning_rate`"],
        ),
        (
            "wrong-type",
            json!({"episodes": "many"}),
            vec!["invalid type", "episodes"],
        ),
        (
            "lr-zero",
            json!({"actor_optimizer": {"kind": "adam", "lr": 0.0}}),
            vec!["actor_optimizer.lr", "> 0"],
        ),
        (
            "lr-negative",
            json!({"critic_optimizer": {"kind": "sgd", "lr": -1.0}}),
            vec!["critic_optimizer.lr"],
        ),
        (
            "max-grad-norm-zero",
            json!({"actor_optimizer": {"kind": "adam", "lr": 1e-3, "max_grad_norm": 0.0}}),
            vec!["actor_optimizer.max_grad_norm", "finite and > 0"],
        ),
        (
            "max-grad-norm-negative",
            json!({"critic_optimizer": {"kind": "sgd", "lr": 1e-2, "max_grad_norm": -0.5}}),
            vec!["critic_optimizer.max_grad_norm", "finite and > 0"],
        ),
        ("gamma-high", json!({"gamma": 1.5}), vec!["gamma", "(0, 1]"]),
        ("gamma-zero", json!({"gamma": 0.0}), vec!["gamma"]),
        (
            "zero-units",
            json!({"policy": {"hidden": [16, 0]}}),
            vec!["policy.hidden[1]"],
        ),
        (
            "zero-episodes",
            json!({"episodes": 0}),
            vec!["episodes", "at least 1"],
        ),
        (
            "bad-env",
            json!({"env": {"name": "pong"}}),
            vec!["pong", "cartpole", "acrobot", "cat-monsters"],
        ),
        (
            "bad-algo",
            json!({"algorithm": "sac"}),
            vec!["sac", "reinforce", "actor-critic", "ppo"],
        ),
        (
            "goal-velocity-not-mountaincar",
            json!({"env": {"name": "cartpole", "goal_velocity": 0.05}}),
            vec!["env.goal_velocity", "mountaincar"],
        ),
        (
            "nested-unknown",
            json!({"env": {"name": "cartpole", "max_steps": 3}}),
            vec!["unknown field `max_steps`"],
        ),
    ];
    for (name, patch, needles) in cases {
        let mut c = tiny_config("reinforce");
        for (k, v) in patch.as_object().unwrap() {
            c[k] = v.clone();
        }
        let file = format!("{name}.json");
        let path = write_config(tmp.path(), &file, &c);
        let mut all = needles.clone();
        all.push(&file);
        fails_cleanly(train(&path, &out), 2, &all);
    }
    let good = write_config(tmp.path(), "good.json", &tiny_config("reinforce"));
    fails_cleanly(
        pgrl()
            .args(["train", "-q", "--set", "actor_optimizer.lrr=1", "--config"])
            .arg(&good)
            .arg("--out")
            .arg(&out)
            .assert(),
        2,
        &["unknown field `lrr`"],
    );
    assert!(
        !out.exists(),
        "a failed train must not create its output directory"
    );
    // Usage errors come from clap with status 2.
    fails_cleanly(
        pgrl().args(["train", "--no-such-flag"]).assert(),
        2,
        &["--no-such-flag"],
    );
    fails_cleanly(pgrl().args(["eval"]).assert(), 2, &[]);
}

/// Both `pgrl resume` and `pgrl eval` on `out` fail cleanly with these messages.
fn resume_and_eval_fail(out: &Path, resume_needles: &[&str], eval_needles: &[&str]) {
    let resume = pgrl()
        .args(["resume", "-q", "--episodes", "40"])
        .arg(out)
        .assert();
    fails_cleanly(resume, 1, resume_needles);
    fails_cleanly(pgrl().args(["eval"]).arg(out).assert(), 1, eval_needles);
}

/// A trained tiny experiment to break in various ways.
fn trained(tmp: &Path) -> std::path::PathBuf {
    let cfg = write_config(tmp, "c.json", &tiny_config("reinforce"));
    let out = tmp.join("exp");
    train(&cfg, &out).success();
    out
}

#[test]
fn refuses_to_overwrite_an_experiment_unless_forced() {
    let tmp = common::tempdir();
    let out = trained(tmp.path());
    let before = snapshot(&out);
    fails_cleanly(
        train(&tmp.path().join("c.json"), &out),
        2,
        &["already holds an experiment", "--force"],
    );
    assert_eq!(before, snapshot(&out));
    pgrl()
        .args(["train", "-q", "--force", "--config"])
        .arg(tmp.path().join("c.json"))
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
}

#[test]
fn checkpoint_errors_leave_files_untouched() {
    let tmp = common::tempdir();
    let out = trained(tmp.path());
    let ckpt = out.join("run-0/checkpoint.pgrl");
    let good = std::fs::read(&ckpt).unwrap();

    // Truncated.
    std::fs::write(&ckpt, &good[..good.len() / 2]).unwrap();
    let before = snapshot(&out);
    resume_and_eval_fail(
        &out,
        &["checkpoint.pgrl", "corrupted checkpoint"],
        &["checkpoint.pgrl", "corrupted checkpoint"],
    );
    assert_eq!(before, snapshot(&out));

    // One byte flipped in the middle (a weight).
    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x40;
    std::fs::write(&ckpt, &flipped).unwrap();
    fails_cleanly(
        pgrl()
            .args(["resume", "-q", "--episodes", "40"])
            .arg(&out)
            .assert(),
        1,
        &["corrupted checkpoint", "checksum"],
    );

    // Not a checkpoint at all.
    std::fs::write(&ckpt, b"hello").unwrap();
    fails_cleanly(
        pgrl().args(["eval"]).arg(out.join("run-0")).assert(),
        1,
        &["not a pgrl checkpoint"],
    );

    // Missing.
    std::fs::remove_file(&ckpt).unwrap();
    fails_cleanly(
        pgrl().args(["eval"]).arg(out.join("run-0")).assert(),
        1,
        &["run-0", "no checkpoint"],
    );
    std::fs::write(&ckpt, &good).unwrap();

    // Shapes that do not fit the config.
    let config_path = out.join("config.json");
    let original = std::fs::read(&config_path).unwrap();
    let mut c = read_json(&config_path);
    c["policy"]["hidden"] = json!([32]);
    std::fs::write(&config_path, serde_json::to_string(&c).unwrap()).unwrap();
    let before = snapshot(&out);
    // resume names the edited key before it loads anything (exit 2); eval, which takes the
    // config as it is, finds the checkpoint does not fit it.
    fails_cleanly(
        pgrl()
            .args(["resume", "-q", "--episodes", "40"])
            .arg(&out)
            .assert(),
        2,
        &["policy.hidden", "trained with [16], now [32]"],
    );
    fails_cleanly(
        pgrl().args(["eval"]).arg(&out).assert(),
        1,
        &["does not fit the config"],
    );
    assert_eq!(before, snapshot(&out));
    std::fs::write(&config_path, original).unwrap();

    // Resuming something that is not an experiment.
    fails_cleanly(
        pgrl().args(["resume"]).arg(tmp.path()).assert(),
        2,
        &["is not a pgrl experiment"],
    );
    fails_cleanly(
        pgrl()
            .args(["resume"])
            .arg(tmp.path().join("nowhere"))
            .assert(),
        2,
        &["nowhere", "does not exist"],
    );
    fails_cleanly(
        pgrl().args(["eval"]).arg(tmp.path()).assert(),
        2,
        &["not a pgrl experiment"],
    );
}

#[test]
fn divergence_stops_the_run_with_a_clear_error_and_keeps_its_checkpoint() {
    let tmp = common::tempdir();
    let mut c = tiny_config("actor-critic");
    c["actor_optimizer"] = json!({"kind": "sgd", "lr": 1e30});
    c["critic_optimizer"] = json!({"kind": "sgd", "lr": 1e30});
    c["checkpoint_every"] = 1.into();
    c["runs"] = 1.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let out = tmp.path().join("exp");
    fails_cleanly(
        train(&cfg, &out),
        1,
        &["run 0", "failed in episode", "non-finite"],
    );
    let m = read_json(&out.join("run-0/metrics.json"));
    let done = m["episodes"].as_u64().unwrap();
    assert!(done < 30, "the run stopped early ({done} episodes)");
    assert!(out.join("run-0/checkpoint.pgrl").exists());
}
