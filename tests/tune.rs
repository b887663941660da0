//! `pgrl tune`: the same search file gives the same study — run once, by two processes on
//! one directory, or killed and continued — and a trial is never trained twice; `--shard
//! auto` reads the array task from the environment; `--slurm` writes the scripts.

mod common;
use common::{pgrl, read_json};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn search_file(dir: &Path) -> PathBuf {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/cartpole-reinforce.json");
    let search = json!({
        "name": "cartpole-test",
        "base": base,
        "set": ["runs=2", "episodes=200", "checkpoint_every=20"],
        "space": {
            "actor_optimizer.lr": {"log": [1e-4, 1e-1]},
            "critic_optimizer.lr": {"log": [1e-4, 1e-1]},
            "policy.hidden,value.hidden": {"choice": [[16], [32]]}
        },
        "trials": 8, "batch": 2, "startup": 4, "seed": 1,
        "pruner": {"marks": [100], "min_trials": 2}
    });
    let path = dir.join("search.json");
    std::fs::write(&path, serde_json::to_string_pretty(&search).unwrap()).unwrap();
    path
}

fn tune(search: &Path, out: &Path) -> Command {
    let mut c = Command::new(common::bin());
    c.args(["tune", "-q", "-j", "1"])
        .arg(search)
        .arg("--out")
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// `(trial, state, value, params)` of every trial, ranked.
fn trials(dir: &Path) -> Vec<(u64, String, Value, Value)> {
    read_json(&dir.join("tune.json"))["trials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t["trial"].as_u64().unwrap(),
                t["state"].as_str().unwrap().to_string(),
                t["value"].clone(),
                t["params"].clone(),
            )
        })
        .collect()
}

/// The journal's events named `event`, by trial.
fn events(dir: &Path, event: &str) -> Vec<Value> {
    std::fs::read_to_string(dir.join("tune-journal.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|e| e["event"] == event)
        .collect()
}

fn run_ok(mut c: Command) {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn one_process_two_processes_and_a_kill_give_one_study() {
    let tmp = common::tempdir();
    let search = search_file(tmp.path());
    let alone = tmp.path().join("alone");
    run_ok(tune(&search, &alone));
    let reference = trials(&alone);
    assert_eq!(reference.len(), 8);
    let states: Vec<&str> = reference.iter().map(|t| t.1.as_str()).collect();
    assert!(
        states.contains(&"complete") && states.contains(&"pruned"),
        "{states:?}"
    );
    // Trials proposed by TPE (after the 4 startup ones) differ from each other.
    assert_ne!(reference[0].3, reference[1].3);
    // The best config is a plain config that trains.
    let best = alone.join("best-config.json");
    let best_config = read_json(&best);
    assert_eq!(best_config["name"], "cartpole-test-best");
    assert!(
        best_config["description"]
            .as_str()
            .unwrap()
            .contains("seeds 0..=1")
    );
    pgrl()
        .args(["train", "-q", "--episodes", "3", "--config"])
        .arg(&best)
        .arg("--out")
        .arg(tmp.path().join("best"))
        .assert()
        .success();
    // The same file again: the same study.
    let again = tmp.path().join("again");
    run_ok(tune(&search, &again));
    assert_eq!(trials(&again), reference);

    // Two processes on one directory: the same study; each trial claimed once, and both
    // processes took some.
    let shared = tmp.path().join("shared");
    let a = tune(&search, &shared).spawn().unwrap();
    let b = tune(&search, &shared).spawn().unwrap();
    for child in [a, b] {
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    assert_eq!(trials(&shared), reference);
    let claims = events(&shared, "claimed");
    let mut claimed: Vec<u64> = claims
        .iter()
        .map(|e| e["trial"].as_u64().unwrap())
        .collect();
    claimed.sort_unstable();
    assert_eq!(
        claimed,
        (0..8).collect::<Vec<_>>(),
        "a trial was claimed twice"
    );
    let owners: std::collections::BTreeSet<&str> =
        claims.iter().map(|e| e["by"].as_str().unwrap()).collect();
    assert_eq!(owners.len(), 2, "one process took every trial: {owners:?}");

    // Killed (SIGKILL) after some trials finished, then continued: the same study, and no
    // trial finished twice.
    let killed = tmp.path().join("killed");
    let mut child = tune(&search, &killed).spawn().unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    while events(&killed, "finished").len() < 3 {
        assert!(Instant::now() < deadline, "timed out");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        events(&killed, "finished").len() < 8,
        "killed too late to test anything"
    );
    // `pgrl resume DIR` continues a study as `pgrl tune DIR` does.
    pgrl()
        .args(["resume", "-q", "-j", "1"])
        .arg(&killed)
        .assert()
        .success();
    assert_eq!(trials(&killed), reference);
    assert_eq!(events(&killed, "finished").len(), 8);
}

#[test]
fn shard_auto_reads_the_array_task() {
    let tmp = common::tempdir();
    let sweep =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/sweeps/cartpole-reinforce.json");
    let out = tmp.path().join("sweep");
    let listed = pgrl()
        .args(["sweep", "--list"])
        .arg(&sweep)
        .assert()
        .success();
    let points = String::from_utf8_lossy(&listed.get_output().stdout)
        .lines()
        .count();
    assert!(points >= 3);
    // Task 1 of an array 1-3 (SLURM_ARRAY_TASK_MIN 1): shard 0/3, the points 0, 3, 6, ...
    pgrl()
        .args([
            "sweep",
            "-q",
            "--episodes",
            "2",
            "--runs",
            "1",
            "--shard",
            "auto",
            "--out",
        ])
        .arg(&out)
        .arg(&sweep)
        .env("SLURM_ARRAY_TASK_ID", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "3")
        .env("SLURM_ARRAY_TASK_MIN", "1")
        .assert()
        .success();
    let trained: Vec<usize> = (0..points)
        .filter(|i| {
            std::fs::read_dir(&out)
                .unwrap()
                .filter_map(|e| e.ok())
                .any(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    name.ends_with(&format!("-p{i:03}")) && e.path().join("run-0").exists()
                })
        })
        .collect();
    assert_eq!(trained, (0..points).step_by(3).collect::<Vec<_>>());
    // Kubernetes without the count, or no array at all: one line, exit 2.
    for env in [vec![("JOB_COMPLETION_INDEX", "0")], vec![]] {
        let mut c = pgrl()
            .args(["sweep", "-q", "--shard", "auto"])
            .arg(&sweep)
            .env_remove("SLURM_ARRAY_TASK_ID")
            .env_remove("JOB_COMPLETION_INDEX");
        for (k, v) in env {
            c = c.env(k, v);
        }
        let out = c.assert();
        let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
        assert_eq!(out.get_output().status.code(), Some(2), "{err}");
        assert!(err.contains("--shard auto"), "{err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    }
}

#[test]
fn slurm_scripts_and_bad_search_files() {
    let tmp = common::tempdir();
    let search = search_file(tmp.path());
    let out = tmp.path().join("study");
    pgrl()
        .args(["tune", "--slurm", "3", "-j", "2", "--out"])
        .arg(&out)
        .arg(&search)
        .assert()
        .success();
    let array = std::fs::read_to_string(out.join("slurm/tune-array.sbatch")).unwrap();
    for needle in [
        "#SBATCH --array=0-2",
        "--cpus-per-task=2",
        "--requeue",
        "--shard auto",
        " tune ",
    ] {
        assert!(array.contains(needle), "{needle} not in:\n{array}");
    }
    let submit = std::fs::read_to_string(out.join("slurm/submit.sh")).unwrap();
    assert!(submit.contains("--dependency=afterok"), "{submit}");
    let report = std::fs::read_to_string(out.join("slurm/tune-report.sbatch")).unwrap();
    assert!(report.contains("--report"), "{report}");

    // A key that names no config field, and an unknown distribution: one line each.
    let mut bad: Value = read_json(&search);
    bad["space"] = json!({"actor_optimizer.lrr": {"log": [1e-4, 1e-1]}});
    std::fs::write(tmp.path().join("bad1.json"), bad.to_string()).unwrap();
    bad["space"] = json!({"gamma": {"normal": [0.9, 0.01]}});
    std::fs::write(tmp.path().join("bad2.json"), bad.to_string()).unwrap();
    // A gridworld-only objective on CartPole.
    bad["space"] = read_json(&search)["space"].clone();
    bad["objective"] = json!({"metric": "optimal-cells"});
    std::fs::write(tmp.path().join("bad3.json"), bad.to_string()).unwrap();
    for (file, needle) in [
        ("bad1.json", "lrr"),
        ("bad2.json", "normal"),
        ("bad3.json", "optimal-cells needs a gridworld"),
    ] {
        let out = pgrl()
            .args(["tune", "--out"])
            .arg(tmp.path().join("x"))
            .arg(tmp.path().join(file))
            .assert()
            .failure();
        let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{err}");
    }
}

/// A trial that diverges is ranked as failed with its error; the study still completes
/// (exit 0: a bad region is a result of the search) and names no best config.
#[test]
fn diverging_trials_are_failed_not_fatal() {
    let tmp = common::tempdir();
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/cartpole-actor-critic.json");
    let search = json!({
        "name": "diverging",
        "base": base,
        "set": ["runs=1", "episodes=5", "actor_optimizer.kind=\"sgd\""],
        "space": {"actor_optimizer.lr": {"choice": [1e30, 1e31]}},
        "trials": 2, "batch": 2, "pruner": null
    });
    let file = tmp.path().join("diverging.json");
    std::fs::write(&file, search.to_string()).unwrap();
    let out = tmp.path().join("study");
    let run = tune(&file, &out).output().unwrap();
    let err = String::from_utf8_lossy(&run.stderr).to_string();
    assert!(run.status.success(), "{err}");
    assert!(err.contains("2 trials failed"), "{err}");
    let ranked = trials(&out);
    assert!(ranked.iter().all(|t| t.1 == "failed"), "{ranked:?}");
    let table = std::fs::read_to_string(out.join("TUNE.md")).unwrap();
    assert!(table.contains("failed: run 0 failed in episode"), "{table}");
    assert!(!out.join("best-config.json").exists());
}

/// `optimal-cells` scores each trial by the fraction of the optimally reached cells where
/// its runs' greedy actions are optimal: the same figure `pgrl eval --greedy` reports.
#[test]
fn optimal_cells_objective_agrees_with_eval() {
    let tmp = common::tempdir();
    let base =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/tuned/cat-monsters-actor-critic.json");
    let search = json!({
        "name": "cells",
        "base": base,
        "set": ["runs=2", "episodes=60", "policy.hidden=[]", "value.hidden=[]"],
        "space": {"actor_optimizer.lr": {"choice": [1e-3, 3e-2]}},
        "trials": 2, "batch": 2, "pruner": null,
        "objective": {"metric": "optimal-cells"}
    });
    let file = tmp.path().join("cells.json");
    std::fs::write(&file, search.to_string()).unwrap();
    let out = tmp.path().join("study");
    run_ok(tune(&file, &out));
    for (trial, state, value, _) in trials(&out) {
        assert_eq!(state, "complete");
        let dir = out.join(format!("trial-{trial:04}"));
        let report = pgrl()
            .args(["eval", "--greedy", "--episodes", "1", "--json"])
            .arg(&dir)
            .assert()
            .success();
        let report: Value = serde_json::from_slice(&report.get_output().stdout).unwrap();
        let off = report["reachable_cells_off"].as_array().unwrap();
        // 15 cells: what `pgrl solve cat-monsters` lists as reached by the optimal policy.
        let expected = off
            .iter()
            .map(|o| 1.0 - o.as_array().unwrap().len() as f64 / 15.0)
            .sum::<f64>()
            / off.len() as f64;
        let value = value.as_f64().unwrap();
        assert!(
            (value - expected).abs() < 1e-12,
            "trial {trial}: {value} vs {expected}"
        );
    }
}

/// `(trial, episodes, value)` of every `reported` event, in journal order.
fn reports(dir: &Path) -> Vec<(u64, u64, f64)> {
    events(dir, "reported")
        .iter()
        .map(|e| {
            (
                e["trial"].as_u64().unwrap(),
                e["episodes"].as_u64().unwrap(),
                e["value"].as_f64().unwrap(),
            )
        })
        .collect()
}

/// A study stopped after a trial of a later batch passed its mark, while it trains towards
/// the end: resumed, that mark is not decided again on the returns beyond it (one report per
/// mark, the uninterrupted study's values), and the study equals the uninterrupted one; with
/// the journal deleted, the marks are rebuilt from the returns up to each mark.
#[test]
fn a_stop_between_marks_resumes_the_same_study() {
    let tmp = common::tempdir();
    let search = search_file(tmp.path());
    let alone = tmp.path().join("alone");
    run_ok(tune(&search, &alone));
    let reference = trials(&alone);
    let mut reference_reports = reports(&alone);
    reference_reports.sort_by_key(|a| (a.0, a.1));
    // Trials of batch 1 on are judged against earlier batches: the stop must hit one of
    // those after it passed the mark (100 episodes).
    let passed: Vec<u64> = reference
        .iter()
        .filter(|t| t.0 >= 2 && t.1 == "complete")
        .map(|t| t.0)
        .collect();
    assert!(
        !passed.is_empty(),
        "no later trial passed the mark: {reference:?}"
    );

    let stopped = tmp.path().join("stopped");
    let mut child = tune(&search, &stopped).spawn().unwrap();
    let returns = |trial: u64| -> usize {
        let path = stopped.join(format!("trial-{trial:04}/run-0/metrics.json"));
        std::fs::read_to_string(path)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .and_then(|m| m["returns"].as_array().map(Vec::len))
            .unwrap_or(0)
    };
    let deadline = Instant::now() + Duration::from_secs(300);
    let target = loop {
        let reported: Vec<u64> = reports(&stopped).iter().map(|r| r.0).collect();
        let finished: Vec<u64> = events(&stopped, "finished")
            .iter()
            .map(|e| e["trial"].as_u64().unwrap())
            .collect();
        if let Some(&k) = passed
            .iter()
            .find(|&&k| reported.contains(&k) && !finished.contains(&k) && returns(k) >= 140)
        {
            break k;
        }
        assert!(child.try_wait().unwrap().is_none(), "the study ended first");
        assert!(Instant::now() < deadline, "timed out");
        std::thread::sleep(Duration::from_millis(2));
    };
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(143));
    let at_stop = returns(target);
    assert!(
        at_stop > 100 && at_stop < 200,
        "trial {target}: {at_stop} episodes"
    );
    run_ok(tune(&search, &stopped));
    assert_eq!(trials(&stopped), reference);
    let mut resumed_reports = reports(&stopped);
    resumed_reports.sort_by_key(|a| (a.0, a.1));
    assert_eq!(resumed_reports, reference_reports, "a mark reported twice");

    std::fs::remove_file(stopped.join("tune-journal.jsonl")).unwrap();
    run_ok(tune(&search, &stopped));
    assert_eq!(trials(&stopped), reference);
    let mut rebuilt = reports(&stopped);
    rebuilt.sort_by_key(|a| (a.0, a.1));
    assert_eq!(
        rebuilt, reference_reports,
        "marks rebuilt from later returns"
    );
}
