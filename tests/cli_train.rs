//! `pgrl train` / `resume` from the command line: the files it writes, determinism across
//! `--jobs`, and exact resume (after a clean stop and after SIGINT).

mod common;
use common::*;

#[test]
fn train_writes_the_documented_files() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &tiny_config("reinforce"));
    let out = tmp.path().join("exp");
    pgrl()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .arg("--quiet")
        .assert()
        .success();
    let config = read_json(&out.join("config.json"));
    assert_eq!(config["name"], "tiny-reinforce");
    assert_eq!(config["actor_optimizer"]["epsilon"], 1e-8);
    for k in 0..2 {
        let m = read_json(&out.join(format!("run-{k}/metrics.json")));
        for key in [
            "returns",
            "lengths",
            "seed",
            "env_steps",
            "wall_seconds",
            "final_mean",
        ] {
            assert!(m.get(key).is_some(), "metrics.json lacks {key}");
        }
        assert_eq!(m["returns"].as_array().unwrap().len(), 30);
        assert_eq!(m["seed"], 11 + k);
        assert!(out.join(format!("run-{k}/checkpoint.pgrl")).exists());
    }
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["mean_returns"].as_array().unwrap().len(), 30);
    assert_eq!(s["std_returns"].as_array().unwrap().len(), 30);
    assert_eq!(s["runs"].as_array().unwrap().len(), 2);
    assert!(s["final_mean"].is_f64() && s["final_std"].is_f64());
}

#[test]
fn metrics_do_not_depend_on_jobs_or_on_other_runs() {
    let tmp = common::tempdir();
    for algo in ["reinforce", "actor-critic"] {
        let mut c = tiny_config(algo);
        c["runs"] = 3.into();
        let cfg = write_config(tmp.path(), "c.json", &c);
        let mut results = Vec::new();
        for (jobs, runs) in [("1", "3"), ("2", "3"), ("2", "2")] {
            let out = tmp.path().join(format!("{algo}-j{jobs}-r{runs}"));
            pgrl()
                .args(["train", "-q", "--jobs", jobs, "--runs", runs, "--config"])
                .arg(&cfg)
                .arg("--out")
                .arg(&out)
                .assert()
                .success();
            results.push(
                (0..2)
                    .map(|k| returns_of(&out.join(format!("run-{k}"))))
                    .collect::<Vec<_>>(),
            );
        }
        assert_eq!(results[0], results[1], "{algo}: --jobs 1 vs --jobs 2");
        assert_eq!(
            results[0], results[2],
            "{algo}: run k must not depend on how many runs share the process"
        );
        assert_ne!(
            results[0][0], results[0][1],
            "{algo}: different seeds should differ"
        );
    }
}

/// Trains E straight and E/2 + resume to E; returns and final weights must be identical.
fn check_exact_resume(algo: &str) {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &tiny_config(algo));
    let straight = tmp.path().join("straight");
    let split = tmp.path().join("split");
    train_ok(&cfg, &straight, &[]);
    // Stop at 13 (not a checkpoint multiple): the run checkpoints at its target.
    train_ok(&cfg, &split, &["--episodes", "13"]);
    pgrl()
        .args(["resume", "-q", "--episodes", "30"])
        .arg(&split)
        .assert()
        .success();
    for k in 0..2 {
        assert_eq!(
            returns_of(&straight.join(format!("run-{k}"))),
            returns_of(&split.join(format!("run-{k}"))),
            "{algo} run {k} returns"
        );
        assert_eq!(
            saved_weights(&straight, k),
            saved_weights(&split, k),
            "{algo} run {k} weights"
        );
    }
    // Resuming a finished experiment changes nothing.
    let before = snapshot(&split);
    pgrl()
        .args(["resume", "-q"])
        .arg(&split)
        .assert()
        .success()
        .stdout_contains("nothing to do");
    assert_eq!(before, snapshot(&split));
}

#[test]
fn resume_is_exact_reinforce() {
    check_exact_resume("reinforce");
}

#[test]
fn resume_is_exact_actor_critic() {
    check_exact_resume("actor-critic");
}

#[test]
fn resume_after_sigint_is_exact() {
    // 3 runs on 2 jobs: two worker processes, which only hear of the signal from the
    // parent (it is sent to the parent alone).
    let tmp = common::tempdir();
    let mut c = tiny_config("actor-critic");
    c["episodes"] = 400.into();
    c["runs"] = 3.into();
    // The first checkpoint after 20 episodes is the marker that every run is under way.
    c["checkpoint_every"] = 20.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    common::stop_resume_matches(tmp.path(), &cfg, 3, 20, "-INT", &[], "2");
}

#[test]
fn resume_one_run_directory_continues_only_that_run() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &tiny_config("reinforce"));
    let straight = tmp.path().join("straight");
    let split = tmp.path().join("split");
    train_ok(&cfg, &straight, &[]);
    train_ok(&cfg, &split, &["--episodes", "10"]);
    let run0_before = snapshot(&split.join("run-0"));
    pgrl()
        .args(["resume", "-q", "--episodes", "30"])
        .arg(split.join("run-1"))
        .assert()
        .success();
    assert_eq!(
        run0_before,
        snapshot(&split.join("run-0")),
        "run 0 untouched"
    );
    assert_eq!(
        returns_of(&straight.join("run-1")),
        returns_of(&split.join("run-1"))
    );
}

/// `pgrl bench --from DIR` measures a trained experiment from its checkpoints: it reads the
/// experiment's config, starts run k from run k's checkpoint, and refuses (one line, exit
/// 1) a cohort larger than the runs saved.
#[test]
fn bench_from_a_trained_experiment() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &tiny_config("actor-critic"));
    let out = tmp.path().join("exp");
    train_ok(&cfg, &out, &[]);
    let report = tmp.path().join("bench.json");
    let bench = |cohort_runs: &str| {
        pgrl()
            .args(["bench", "--device", "flex", "--steps", "300"])
            .args(["--cohort-runs", cohort_runs])
            .arg("--from")
            .arg(&out)
            .arg("--out")
            .arg(&report)
            .assert()
    };
    bench("2").success().stdout_contains("tiny-actor-critic");
    let r = read_json(&report);
    assert_eq!(r["rows"][0]["config"], "tiny-actor-critic");
    assert_eq!(r["cohorts"][0]["runs"], 2);
    assert!(r["rows"][0]["train_steps_per_second"].as_f64().unwrap() > 0.0);
    let fails = bench("3").code(1);
    let stderr = String::from_utf8_lossy(&fails.get_output().stderr).to_string();
    assert!(stderr.contains("has no run 2 checkpoint"), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
}

/// A rollout config's µs per update is the update's own time: more than nothing, and no
/// more than a whole rollout and its update take in training.
#[test]
fn bench_times_a_rollout_algorithms_update() {
    let tmp = common::tempdir();
    let mut config = tiny_config("ppo");
    config["n_envs"] = 4.into();
    config["n_steps"] = 16.into();
    let cfg = write_config(tmp.path(), "c.json", &config);
    let report = tmp.path().join("bench.json");
    pgrl()
        .args(["bench", "--device", "flex", "--steps", "2000", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&report)
        .assert()
        .success();
    let row = &read_json(&report)["rows"][0];
    let us = row["us_per_update"].as_f64().unwrap();
    let us_per_rollout = 1e6 * 64.0 / row["train_steps_per_second"].as_f64().unwrap();
    assert!(
        us > 0.0 && us <= us_per_rollout,
        "{us} µs of {us_per_rollout}"
    );
}

/// Issue 36: `-q` printed nothing, not even the final figure; now it prints the final line
/// and nothing else (train and resume). A run trained from a config with another env
/// through `--set` kept the config's name, directory and legend; now they follow the env,
/// unless `name` is set too.
#[test]
fn quiet_prints_the_final_line_and_the_name_follows_the_env() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &tiny_config("reinforce"));
    let train = |sets: &[&str]| {
        let mut cmd = pgrl()
            .current_dir(tmp.path())
            .args(["train", "-q", "--episodes", "3", "--config"])
            .arg(&cfg);
        for set in sets {
            cmd = cmd.args(["--set", set]);
        }
        let out = cmd.assert().success();
        String::from_utf8_lossy(&out.get_output().stdout).to_string()
    };
    let final_line = |stdout: &str| {
        assert_eq!(stdout.lines().count(), 1, "{stdout}");
        assert!(
            stdout.starts_with("final mean (last 100 episodes) over 2 runs: "),
            "{stdout}"
        );
    };
    final_line(&train(&["env.name=\"cartpole\""]));
    let exp = tmp.path().join("checkpoints/cartpole-reinforce");
    assert_eq!(
        read_json(&exp.join("config.json"))["name"],
        "cartpole-reinforce"
    );
    assert_eq!(
        read_json(&exp.join("summary.json"))["name"],
        "cartpole-reinforce"
    );
    let resumed = pgrl()
        .args(["resume", "-q", "--episodes", "4"])
        .arg(&exp)
        .assert()
        .success();
    final_line(&String::from_utf8_lossy(&resumed.get_output().stdout));

    final_line(&train(&["env.name=\"cartpole\"", "name=mine"]));
    assert_eq!(
        read_json(&tmp.path().join("checkpoints/mine/config.json"))["name"],
        "mine"
    );
    final_line(&train(&["env.max_episode_steps=40"]));
    assert!(
        tmp.path()
            .join("checkpoints/tiny-reinforce/config.json")
            .exists()
    );
}
