//! What a hostile or careless user tried (issue 26), one test per item of the fault table
//! in docs/faults.md: files pgrl did not write are left alone, a stop always stops, every
//! input is bounded, and each error names its cause.

mod common;
use common::{one_line_error, script};
use common::{pgrl, read_json, snapshot, tiny_config, write_config};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn train(cfg: &Path, out: Option<&Path>, extra: &[&str]) -> std::process::Output {
    let mut c = pgrl()
        .args(["train", "-q"])
        .args(extra)
        .arg("--config")
        .arg(cfg);
    if let Some(out) = out {
        c = c.arg("--out").arg(out);
    }
    c.assert().get_output().clone()
}

/// Item 2a: names that are not a plain file name are refused before anything is written
/// (`"name": ".."` trained into the working directory's parent of `checkpoints/`).
#[test]
fn names_that_are_not_a_plain_file_name_are_refused() {
    let tmp = common::tempdir();
    let work = tmp.path().join("work");
    std::fs::create_dir(&work).unwrap();
    std::fs::write(work.join("summary.json"), "mine").unwrap();
    for name in ["..", ".", "/", "", "a/b"] {
        let mut c = tiny_config("reinforce");
        c["name"] = name.into();
        c["episodes"] = 2.into();
        let cfg = write_config(tmp.path(), "c.json", &c);
        let out = pgrl()
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .current_dir(&work)
            .assert();
        one_line_error(out.get_output(), 2, &["name"]);
        assert_eq!(
            std::fs::read_to_string(work.join("summary.json")).unwrap(),
            "mine"
        );
        assert!(
            !work.join("checkpoints").exists(),
            "{name:?}: wrote checkpoints/"
        );
    }
}

/// Item 2b: `--out` into a directory holding the user's own files is refused (exit 2,
/// naming them), with or without `--force`; `--force` on an experiment removes only what
/// pgrl wrote and says so; the user's files in a run directory stay.
#[test]
fn foreign_files_are_never_overwritten_or_deleted() {
    let tmp = common::tempdir();
    let mut c = tiny_config("reinforce");
    c["episodes"] = 4.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let mine = tmp.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("summary.json"), "my summary").unwrap();
    std::fs::write(mine.join("notes.txt"), "my notes").unwrap();
    let before = snapshot(&mine);
    for extra in [&[][..], &["--force"][..]] {
        let out = train(&cfg, Some(&mine), extra);
        one_line_error(
            &out,
            2,
            &[
                "neither empty nor a pgrl experiment",
                "notes.txt",
                "summary.json",
            ],
        );
        assert_eq!(snapshot(&mine), before);
        assert!(!mine.join(".pgrl.lock").exists(), "a lock file was left");
    }
    // A file as --out: refused naming it.
    let file = tmp.path().join("afile");
    std::fs::write(&file, "x").unwrap();
    one_line_error(
        &train(&cfg, Some(&file), &[]),
        2,
        &["afile", "not a directory"],
    );

    let exp = tmp.path().join("exp");
    assert!(train(&cfg, Some(&exp), &[]).status.success());
    std::fs::write(exp.join("run-0/my-analysis.csv"), "keep me").unwrap();
    std::fs::write(exp.join("README"), "keep me too").unwrap();
    let forced = train(&cfg, Some(&exp), &["--force"]);
    let err = String::from_utf8_lossy(&forced.stderr).to_string();
    assert!(forced.status.success(), "{err}");
    assert!(
        err.contains("--force: removed") && err.contains("run-0/checkpoint.pgrl"),
        "{err}"
    );
    assert!(!err.contains("my-analysis"), "{err}");
    assert_eq!(
        std::fs::read_to_string(exp.join("run-0/my-analysis.csv")).unwrap(),
        "keep me"
    );
    assert_eq!(
        std::fs::read_to_string(exp.join("README")).unwrap(),
        "keep me too"
    );
    assert_eq!(read_json(&exp.join("run-0/metrics.json"))["episodes"], 4);
}

/// Item 2c: `train` into a sweep's or a study's root directory is refused, naming it.
#[test]
fn train_into_a_sweep_or_study_root_is_refused() {
    let tmp = common::tempdir();
    let mut c = tiny_config("reinforce");
    c["episodes"] = 2.into();
    c["runs"] = 1.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let sweep = serde_json::json!({
        "name": "s", "base": "c.json", "grid": {"actor_optimizer.lr": [1e-3]}
    });
    let sweep_file = write_config(tmp.path(), "s.json", &sweep);
    let sdir = tmp.path().join("sweep");
    pgrl()
        .args(["sweep", "-q"])
        .arg(&sweep_file)
        .arg("--out")
        .arg(&sdir)
        .assert()
        .success();
    let search = serde_json::json!({
        "name": "t", "base": "c.json",
        "space": {"actor_optimizer.lr": {"choice": [1e-3]}},
        "trials": 1, "batch": 1, "pruner": null
    });
    let search_file = write_config(tmp.path(), "t.json", &search);
    let tdir = tmp.path().join("study");
    pgrl()
        .args(["tune", "-q", "-j", "1"])
        .arg(&search_file)
        .arg("--out")
        .arg(&tdir)
        .assert()
        .success();
    for (dir, what) in [(&sdir, "sweep"), (&tdir, "tuning study")] {
        let before = snapshot(dir);
        for extra in [&[][..], &["--force"][..]] {
            one_line_error(&train(&cfg, Some(dir), extra), 2, &[what, "another --out"]);
        }
        assert_eq!(snapshot(dir), before);
    }
}

/// A gridworld of two cells and no terminal one: its episodes end only at `max_steps`.
fn endless_world(dir: &Path, max_steps: Option<u64>) -> std::path::PathBuf {
    let mut world = serde_json::json!({
        "map": ["S."], "cells": {"S": {"start": true}}, "moves": {"forward": 1}, "gamma": 0.9
    });
    if let Some(m) = max_steps {
        world["max_steps"] = m.into();
    }
    write_config(dir, "endless.json", &world)
}

fn endless_config(dir: &Path, algorithm: &str, max_steps: Option<u64>) -> std::path::PathBuf {
    endless_world(dir, max_steps);
    let mut c = tiny_config(algorithm);
    c["env"] = serde_json::json!({"file": "endless.json"});
    c["runs"] = 1.into();
    write_config(dir, &format!("{algorithm}.json"), &c)
}

fn spawn(cmd: &mut Command) -> Child {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits at most `limit` for `child`; kills it and fails if it has not ended by then.
fn wait_within(child: &mut Child, limit: Duration) -> std::process::Output {
    let deadline = Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let out = std::mem::replace(child, Command::new("true").spawn().unwrap());
            let out = out.wait_with_output().unwrap();
            panic!(
                "still running after {limit:?}; stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = std::mem::replace(child, Command::new("true").spawn().unwrap());
    out.wait_with_output().unwrap()
}

fn kill(signal: &str, pid: u32) {
    Command::new("kill")
        .args([signal, &pid.to_string()])
        .status()
        .unwrap();
}

/// Item 3a: SIGINT / SIGTERM stop an episode that never ends (within a second or two, not
/// at the episode's end 10⁸ steps later), for both algorithms: exit 130 / 143, the
/// checkpoint at the last episode boundary, and the run resumable.
#[test]
fn a_stop_interrupts_an_episode_that_never_ends() {
    let tmp = common::tempdir();
    for (algorithm, signal, code) in [("reinforce", "-INT", 130), ("actor-critic", "-TERM", 143)] {
        let cfg = endless_config(tmp.path(), algorithm, Some(100_000_000));
        let out = tmp.path().join(algorithm);
        let mut child = spawn(
            Command::new(common::bin())
                .args(["train", "-q", "--jobs", "1", "--config"])
                .arg(&cfg)
                .arg("--out")
                .arg(&out),
        );
        common::wait_for(|| out.join("run-0/checkpoint.pgrl").exists());
        kill(signal, child.id());
        let output = wait_within(&mut child, Duration::from_secs(10));
        assert_eq!(
            output.status.code(),
            Some(code),
            "{algorithm}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        assert_eq!(read_json(&out.join("run-0/metrics.json"))["episodes"], 0);
        assert!(read_json(&out.join("run-0/metrics.json"))["error"].is_null());
        // Resumable: the same stop again.
        let mut child = spawn(Command::new(common::bin()).args(["resume", "-q"]).arg(&out));
        common::wait_for(|| common::catches_stop_signals(child.id()));
        kill(signal, child.id());
        let output = wait_within(&mut child, Duration::from_secs(10));
        assert_eq!(output.status.code(), Some(code), "{algorithm} resume");
    }
}

/// Item 3a: a gridworld from whose start no terminal cell can be reached is refused
/// without a step cap (its first episode would never end).
#[test]
fn a_gridworld_that_cannot_end_needs_a_step_cap() {
    let tmp = common::tempdir();
    let cfg = endless_config(tmp.path(), "reinforce", None);
    let mut child = spawn(
        Command::new(common::bin())
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(tmp.path().join("e")),
    );
    let out = wait_within(&mut child, Duration::from_secs(20));
    one_line_error(&out, 2, &["no episode would ever end", "max_steps"]);
    assert!(!tmp.path().join("e").exists());
    // With a cap in the config instead of the file, it trains.
    let mut c = read_json(&cfg);
    c["env"]["max_episode_steps"] = 5.into();
    c["episodes"] = 2.into();
    let capped = write_config(tmp.path(), "capped.json", &c);
    assert!(
        train(&capped, Some(&tmp.path().join("capped")), &[])
            .status
            .success()
    );
}

fn gymnasium_config(dir: &Path) -> std::path::PathBuf {
    let mut c = tiny_config("actor-critic");
    c["env"] = serde_json::json!({"gymnasium": "Fake-v0"});
    c["runs"] = 1.into();
    c["episodes"] = 3.into();
    write_config(dir, "gym.json", &c)
}

/// Item 3b: a Gymnasium child that never answers: with a reply timeout it is killed and
/// the run refused in one line naming the limit; with the default (60 s) timeout the first
/// Ctrl-C still stops pgrl at once (exit 130).
#[test]
fn a_silent_gymnasium_child_times_out_and_a_stop_stops_the_wait() {
    let tmp = common::tempdir();
    let silent = script(tmp.path(), "silent-python", "#!/bin/sh\nexec sleep 600\n");
    let cfg = gymnasium_config(tmp.path());
    let mut child = spawn(
        Command::new(common::bin())
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(tmp.path().join("a"))
            .env("PGRL_PYTHON", &silent)
            .env("PGRL_GYMNASIUM_TIMEOUT", "1"),
    );
    let out = wait_within(&mut child, Duration::from_secs(20));
    one_line_error(
        &out,
        2,
        &["did not answer within 1 s", "PGRL_GYMNASIUM_TIMEOUT"],
    );

    // This one marks its start: the stop comes while pgrl waits for its handshake.
    let started = tmp.path().join("started");
    let marking = script(
        tmp.path(),
        "marking-python",
        &format!("#!/bin/sh\ntouch '{}'\nexec sleep 600\n", started.display()),
    );
    let mut child = spawn(
        Command::new(common::bin())
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(tmp.path().join("b"))
            .env("PGRL_PYTHON", &marking)
            .env_remove("PGRL_GYMNASIUM_TIMEOUT"),
    );
    common::wait_for(|| started.exists() && common::catches_stop_signals(child.id()));
    kill("-INT", child.id());
    let out = wait_within(&mut child, Duration::from_secs(10));
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(130), "{err}");
    assert!(!err.contains("error:"), "{err}");
}

/// Item 3c: a FIFO as `--config` (or any file that is not a regular file) is refused at
/// once instead of blocking.
#[test]
fn a_fifo_as_config_is_refused() {
    let tmp = common::tempdir();
    let fifo = tmp.path().join("fifo.json");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let mut child = spawn(
        Command::new(common::bin())
            .args(["train", "-q", "--config"])
            .arg(&fifo)
            .arg("--out")
            .arg(tmp.path().join("e")),
    );
    let out = wait_within(&mut child, Duration::from_secs(10));
    one_line_error(&out, 2, &["fifo.json", "not a regular file"]);
}

/// Item 3d: a second Ctrl-C that reaches the worker processes first (as two quick Ctrl-C
/// on a terminal do) is a stop, not a failure: exit 130, no run recorded as failed.
#[test]
fn a_double_ctrl_c_is_a_stop_not_a_failure() {
    let tmp = common::tempdir();
    let cfg = endless_config(tmp.path(), "actor-critic", Some(100_000_000));
    let mut c = read_json(&cfg);
    c["runs"] = 2.into();
    c["batched"] = false.into();
    let cfg = write_config(tmp.path(), "two.json", &c);
    let out = tmp.path().join("e");
    let mut child = spawn(
        Command::new(common::bin())
            .args(["train", "-q", "--jobs", "2", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out),
    );
    common::wait_for(|| (0..2).all(|k| out.join(format!("run-{k}/checkpoint.pgrl")).exists()));
    let workers = || -> Vec<u32> {
        let mut pids = Vec::new();
        for task in std::fs::read_dir(format!("/proc/{}/task", child.id())).unwrap() {
            let children =
                std::fs::read_to_string(task.unwrap().path().join("children")).unwrap_or_default();
            pids.extend(
                children
                    .split_whitespace()
                    .map(|p| p.parse::<u32>().unwrap()),
            );
        }
        pids
    };
    common::wait_for(|| workers().len() == 2);
    let pids = workers();
    kill("-INT", child.id());
    for pid in &pids {
        kill("-INT", *pid);
        kill("-INT", *pid);
    }
    let output = wait_within(&mut child, Duration::from_secs(20));
    let err = String::from_utf8_lossy(&output.stderr).to_string();
    assert_eq!(output.status.code(), Some(130), "{err}");
    assert!(!err.contains("failed"), "{err}");
    for k in 0..2 {
        let metrics = read_json(&out.join(format!("run-{k}/metrics.json")));
        assert!(metrics["error"].is_null(), "run {k}: {metrics}");
    }
    let summary = read_json(&out.join("summary.json"));
    assert!(
        summary["failed_runs"]
            .as_array()
            .is_none_or(|f| f.is_empty()),
        "{summary}"
    );
}

/// Item 4a: a gridworld file that is /dev/zero, under an address-space limit of 2 GB
/// (`prlimit --as`): refused in one line before reading, instead of reading until the
/// memory runs out; a regular file above the size limit is refused too.
#[test]
fn dev_zero_as_a_gridworld_file_is_refused_under_a_memory_limit() {
    let tmp = common::tempdir();
    let mut c = tiny_config("reinforce");
    c["env"] = serde_json::json!({"file": "/dev/zero"});
    let cfg = write_config(tmp.path(), "zero.json", &c);
    let mut child = spawn(
        Command::new("prlimit")
            .arg("--as=2000000000")
            .arg(common::bin())
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(tmp.path().join("e")),
    );
    let out = wait_within(&mut child, Duration::from_secs(30));
    one_line_error(&out, 2, &["/dev/zero", "not a regular file"]);

    let big = tmp.path().join("big.json");
    let file = std::fs::File::create(&big).unwrap();
    file.set_len(17 << 20).unwrap();
    c["env"] = serde_json::json!({"file": "big.json"});
    let cfg = write_config(tmp.path(), "big-config.json", &c);
    one_line_error(
        &train(&cfg, Some(&tmp.path().join("e")), &[]),
        2,
        &["big.json", "above the limit"],
    );
}

/// Item 4b: limits checked before any work, one line each: a map of more cells than the
/// networks can take, an observation of a million values, eval episodes that would not fit
/// in memory.
#[test]
fn huge_maps_observations_and_eval_counts_are_refused_before_work() {
    let tmp = common::tempdir();
    let row = ".".repeat(200);
    let mut map = vec![row.clone(); 200];
    map[0] = format!("S{}G", ".".repeat(198));
    let world = serde_json::json!({
        "map": map,
        "cells": {"S": {"start": true}, "G": {"terminal": true, "reward": 1}},
        "moves": {"forward": 1}, "gamma": 0.9, "max_steps": 100
    });
    let file = write_config(tmp.path(), "huge.json", &world);
    let mut child = spawn(Command::new(common::bin()).arg("solve").arg(&file));
    let solve = wait_within(&mut child, Duration::from_secs(20));
    one_line_error(&solve, 2, &["200 x 200", "above the limit"]);
    let mut c = tiny_config("reinforce");
    c["env"] = serde_json::json!({"file": "huge.json"});
    let cfg = write_config(tmp.path(), "huge-config.json", &c);
    let mut child = spawn(
        Command::new(common::bin())
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(tmp.path().join("h")),
    );
    let out = wait_within(&mut child, Duration::from_secs(20));
    one_line_error(&out, 2, &["above the limit"]);
    assert!(!tmp.path().join("h").exists());

    let fake = script(
        tmp.path(),
        "wide-python",
        "#!/bin/sh\necho '{\"ok\": true, \"obs_dim\": 1000000, \"num_actions\": 2, \"max_episode_steps\": 10, \"gymnasium\": \"1.4.0\"}'\nexec sleep 600\n",
    );
    let out = pgrl()
        .args(["train", "-q", "--config"])
        .arg(gymnasium_config(tmp.path()))
        .arg("--out")
        .arg(tmp.path().join("g"))
        .env("PGRL_PYTHON", &fake)
        .assert();
    one_line_error(out.get_output(), 2, &["1000000 values", "above the limit"]);

    let mut c = tiny_config("reinforce");
    c["episodes"] = 1.into();
    c["runs"] = 11.into();
    let cfg = write_config(tmp.path(), "small.json", &c);
    let exp = tmp.path().join("small");
    assert!(train(&cfg, Some(&exp), &[]).status.success());
    // 10⁸ episodes per run (the old documented maximum), and 10⁶ on 11 runs (1.1·10⁷
    // returns held at once).
    for (episodes, needle) in [
        ("100000000", "outside 1..=1000000"),
        ("1000000", "11 runs is 11000000 returns, above the limit"),
    ] {
        let mut child = spawn(
            Command::new(common::bin())
                .args(["eval", "--episodes", episodes])
                .arg(&exp),
        );
        let out = wait_within(&mut child, Duration::from_secs(20));
        one_line_error(&out, 2, &[needle]);
    }
}

/// A fake Gymnasium child speaking the bridge's protocol (scripts/gym_bridge.py) in plain
/// Python: 2 observation values, 2 actions, 50 steps an episode, no action masks (the
/// reply's last byte 0); `bad` is the Python
/// expression of (observation, reward) at step 3.
fn fake_gymnasium(dir: &Path, name: &str, bad: &str) -> std::path::PathBuf {
    script(
        dir,
        name,
        &format!(
            r#"#!/usr/bin/env python3
import json, struct, sys
out, inp = sys.stdout.buffer, sys.stdin.buffer
out.write((json.dumps({{"ok": True, "obs_dim": 2, "num_actions": 2, "max_episode_steps": 50, "gymnasium": "1.4.0"}}) + "\n").encode())
out.flush()
t = 0
while True:
    msg = inp.read(9)
    if len(msg) < 9:
        break
    cmd, arg = struct.unpack("<cQ", msg)
    if cmd == b"r":
        t = 0
        out.write(b"k" + struct.pack("<2f", 0.0, 0.0) + b"\x00")
    else:
        t += 1
        obs, reward = ([0.5, 0.5], 1.0) if t != 3 else {bad}
        out.write(b"k" + struct.pack("<2f", *obs) + struct.pack("<dBB", reward, 0, int(t == 50)) + b"\x00")
    out.flush()
"#
        ),
    )
}

/// Item 5a: NaN or infinite observations and NaN or huge rewards from an env are the env's
/// fault, named with the env, the step and the value (not "the policy produced non-finite
/// logits").
#[test]
fn non_finite_observations_and_rewards_are_the_envs_fault() {
    let tmp = common::tempdir();
    let cfg = gymnasium_config(tmp.path());
    for (name, bad, needles) in [
        (
            "nan-obs",
            "([float('nan'), 0.0], 1.0)",
            &["component 0 is NaN"][..],
        ),
        (
            "inf-obs",
            "([0.0, float('inf')], 1.0)",
            &["component 1 is inf"][..],
        ),
        (
            "nan-reward",
            "([0.0, 0.0], float('nan'))",
            &["reward NaN"][..],
        ),
        ("huge-reward", "([0.0, 0.0], 1e308)", &["reward 1e308"][..]),
    ] {
        let python = fake_gymnasium(tmp.path(), &format!("{name}-python"), bad);
        let out = pgrl()
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(tmp.path().join(name))
            .env("PGRL_PYTHON", &python)
            .assert();
        let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
        assert_eq!(out.get_output().status.code(), Some(1), "{name}: {err}");
        for n in needles
            .iter()
            .chain(&["env Fake-v0", "step 3 of the episode", "episode 1"])
        {
            assert!(err.contains(n), "{name}: {n:?} not in {err}");
        }
        assert!(!err.contains("logits"), "{name}: {err}");
    }
}

/// Item 5b: a garbled `wall.json` heals on resume (it is bookkeeping), and `pgrl plot`
/// rebuilds a `summary.json` older than the runs before drawing it.
#[test]
fn wall_json_heals_and_plot_rebuilds_a_stale_summary() {
    let tmp = common::tempdir();
    let mut c = tiny_config("reinforce");
    c["episodes"] = 10.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let exp = tmp.path().join("e");
    assert!(train(&cfg, Some(&exp), &[]).status.success());
    let short = std::fs::read(exp.join("summary.json")).unwrap();
    std::fs::write(exp.join("wall.json"), "{\"wall_sec").unwrap();
    let resumed = pgrl()
        .args(["resume", "-q", "--episodes", "14"])
        .arg(&exp)
        .assert();
    let err = String::from_utf8_lossy(&resumed.get_output().stderr).to_string();
    assert!(resumed.get_output().status.success(), "{err}");
    assert!(
        read_json(&exp.join("wall.json"))["wall_seconds"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    // A resume killed before it wrote summary.json: the old one, older than the metrics.
    std::fs::write(exp.join("summary.json"), &short).unwrap();
    assert!(
        Command::new("touch")
            .args(["-d", "2000-01-01"])
            .arg(exp.join("summary.json"))
            .status()
            .unwrap()
            .success()
    );
    let plot = pgrl()
        .arg("plot")
        .arg(&exp)
        .arg("--out")
        .arg(tmp.path().join("p.svg"))
        .assert();
    assert!(plot.get_output().status.success());
    let summary = read_json(&exp.join("summary.json"));
    assert_eq!(summary["mean_returns"].as_array().unwrap().len(), 14);
}

/// Item 5c: `tune DIR --report` with the journal deleted is refused in one line and leaves
/// TUNE.md and tune.json as they were.
#[test]
fn a_tune_report_without_its_journal_is_refused() {
    let tmp = common::tempdir();
    let mut c = tiny_config("reinforce");
    c["episodes"] = 2.into();
    c["runs"] = 1.into();
    write_config(tmp.path(), "c.json", &c);
    let search = serde_json::json!({
        "name": "t", "base": "c.json",
        "space": {"actor_optimizer.lr": {"choice": [1e-3, 1e-2]}},
        "trials": 2, "batch": 2, "pruner": null
    });
    let file = write_config(tmp.path(), "t.json", &search);
    let dir = tmp.path().join("study");
    pgrl()
        .args(["tune", "-q", "-j", "1"])
        .arg(&file)
        .arg("--out")
        .arg(&dir)
        .assert()
        .success();
    std::fs::remove_file(dir.join("tune-journal.jsonl")).unwrap();
    let before = snapshot(&dir);
    let out = pgrl().args(["tune", "--report"]).arg(&dir).assert();
    one_line_error(out.get_output(), 2, &["tune-journal.jsonl", "missing"]);
    assert_eq!(snapshot(&dir), before);
}

/// Item 5d: messages that name the file and the cause: a lock that is a symlink, a
/// duplicate key in a config or a gridworld file.
#[test]
fn messages_name_the_file_and_the_cause() {
    let tmp = common::tempdir();
    let mut c = tiny_config("reinforce");
    c["episodes"] = 2.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let exp = tmp.path().join("e");
    assert!(train(&cfg, Some(&exp), &[]).status.success());
    std::fs::remove_file(exp.join(".pgrl.lock")).unwrap();
    std::os::unix::fs::symlink("/nonexistent/lock", exp.join(".pgrl.lock")).unwrap();
    let out = pgrl()
        .args(["resume", "-q", "--episodes", "3"])
        .arg(&exp)
        .assert();
    one_line_error(out.get_output(), 2, &[".pgrl.lock", "not a plain file"]);

    let text = serde_json::to_string_pretty(&c).unwrap();
    let doubled = text.replacen(
        "\"episodes\": 2,",
        "\"episodes\": 2,\n  \"episodes\": 5,",
        1,
    );
    assert_ne!(text, doubled);
    let dup = tmp.path().join("dup.json");
    std::fs::write(&dup, doubled).unwrap();
    one_line_error(
        &train(&dup, Some(&tmp.path().join("d")), &[]),
        2,
        &["dup.json", "duplicate key \"episodes\""],
    );
    let world = tmp.path().join("w.json");
    std::fs::write(
        &world,
        r#"{"map": ["SG"], "cells": {"S": {"start": true}, "G": {"terminal": true, "reward": 1, "reward": 5}}, "moves": {"forward": 1}, "gamma": 0.9}"#,
    )
    .unwrap();
    let solve = pgrl().arg("solve").arg(&world).assert();
    one_line_error(
        solve.get_output(),
        2,
        &["w.json", "cells.G", "duplicate key \"reward\""],
    );
}

/// Item 5e: a `config.json` edited by hand between train and resume is refused, naming
/// the keys that differ; `--force` continues with the new values and records it.
#[test]
fn a_resume_with_an_edited_config_is_refused_unless_forced() {
    let tmp = common::tempdir();
    let mut c = tiny_config("actor-critic");
    c["episodes"] = 4.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let exp = tmp.path().join("e");
    assert!(train(&cfg, Some(&exp), &[]).status.success());
    let mut edited = read_json(&exp.join("config.json"));
    edited["actor_optimizer"]["lr"] = 0.5.into();
    std::fs::write(exp.join("config.json"), edited.to_string()).unwrap();
    let before = snapshot(&exp);
    let out = pgrl()
        .args(["resume", "-q", "--episodes", "6"])
        .arg(&exp)
        .assert();
    one_line_error(
        out.get_output(),
        2,
        &["actor_optimizer.lr", "0.003", "0.5", "--force"],
    );
    assert_eq!(snapshot(&exp), before);
    let forced = pgrl()
        .args(["resume", "-q", "--force", "--episodes", "6"])
        .arg(&exp)
        .assert();
    let err = String::from_utf8_lossy(&forced.get_output().stderr).to_string();
    assert!(forced.get_output().status.success(), "{err}");
    assert!(err.contains("actor_optimizer.lr"), "{err}");
    let record = std::fs::read_to_string(exp.join("config-changes.jsonl")).unwrap();
    assert!(
        record.contains("actor_optimizer.lr") && record.contains("\"episode\":4"),
        "{record}"
    );
    assert_eq!(read_json(&exp.join("run-0/metrics.json"))["episodes"], 6);
    // Continued with the new values, the checkpoints vouch for them: no refusal now.
    pgrl()
        .args(["resume", "-q", "--episodes", "7"])
        .arg(&exp)
        .assert()
        .success();
}

/// Item 5d: with `-q`, a run's failure is still printed when a later write fails (here
/// `summary.json` cannot be replaced, as on a full disk), not only that write's error.
#[test]
fn failures_are_printed_with_quiet_when_the_summary_cannot_be_written() {
    let tmp = common::tempdir();
    let mut c = tiny_config("actor-critic");
    c["episodes"] = 3.into();
    c["runs"] = 1.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let exp = tmp.path().join("e");
    assert!(train(&cfg, Some(&exp), &[]).status.success());
    // The next episodes diverge (continued with --force), and summary.json is a directory.
    let mut edited = read_json(&exp.join("config.json"));
    edited["actor_optimizer"] = serde_json::json!({"kind": "sgd", "lr": 1e30});
    std::fs::write(exp.join("config.json"), edited.to_string()).unwrap();
    std::fs::remove_file(exp.join("summary.json")).unwrap();
    std::fs::create_dir_all(exp.join("summary.json/keep")).unwrap();
    let out = pgrl()
        .args(["resume", "-q", "--force", "--episodes", "6"])
        .arg(&exp)
        .assert();
    let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
    assert_eq!(out.get_output().status.code(), Some(1), "{err}");
    assert!(err.contains("summary.json"), "{err}");
    assert!(err.contains("run 0 failed in episode"), "{err}");
}
