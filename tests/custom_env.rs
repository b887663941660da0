//! An environment written in Rust by a user crate (examples/custom_env.rs: `main_with` a
//! registry with more envs) gets the whole command line: it trains (also on worker
//! processes, which must know the env too) and resumes exactly, with discrete or box
//! actions.

mod common;
use common::{Cmd, read_json, returns_of};
use std::path::PathBuf;

/// The example's binary, built by `cargo test` beside the test binaries.
fn example() -> Cmd {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap();
    let path: PathBuf = dir.join("examples").join("custom_env");
    assert!(path.exists(), "{} not built", path.display());
    Cmd(std::process::Command::new(path))
}

/// The corridor config, its networks seeing the last `frames` observations.
fn config(dir: &std::path::Path, frames: usize) -> PathBuf {
    let mut c =
        read_json(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/corridor.json"));
    c["episodes"] = 40.into();
    c["runs"] = 2.into();
    c["checkpoint_every"] = 7.into();
    c["env"]["frame_stack"] = frames.into();
    common::write_config(dir, &format!("corridor-{frames}.json"), &c)
}

/// A Rust env with a box action space (`steer`) trains with a Gaussian policy on worker
/// processes: every run's last 20 episodes average above −3 (holding still scores about −17
/// on average, the learnt policies about −1).
#[test]
fn a_rust_box_env_trains_with_a_gaussian_policy() {
    let tmp = common::tempdir();
    let cfg = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/steer.json");
    let out = tmp.path().join("steer");
    example()
        .args(["train", "-q", "--jobs", "2", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    for k in 0..3 {
        let returns = returns_of(&out.join(format!("run-{k}")));
        let last = returns[returns.len() - 20..].iter().sum::<f64>() / 20.0;
        assert!(last > -3.0, "run {k}: {last}");
    }
}

/// Also with stacked frames, which make the runs differ.
#[test]
fn a_rust_env_trains_and_resumes_exactly() {
    let tmp = common::tempdir();
    for frames in [1, 3] {
        trains_and_resumes(tmp.path(), frames);
    }
    let returns = |frames: usize| returns_of(&tmp.path().join(format!("straight-{frames}/run-0")));
    assert_ne!(returns(1), returns(3));
}

fn trains_and_resumes(dir: &std::path::Path, frames: usize) {
    let cfg = config(dir, frames);
    let (straight, split) = (
        dir.join(format!("straight-{frames}")),
        dir.join(format!("split-{frames}")),
    );
    example()
        .args(["train", "-q", "--jobs", "2", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&straight)
        .assert()
        .success();
    example()
        .args(["train", "-q", "--jobs", "1", "--episodes", "17", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&split)
        .assert()
        .success();
    example()
        .args(["resume", "-q", "--episodes", "40"])
        .arg(&split)
        .assert()
        .success();
    for k in 0..2 {
        let a = returns_of(&straight.join(format!("run-{k}")));
        assert_eq!(a.len(), 40);
        assert_eq!(a, returns_of(&split.join(format!("run-{k}"))), "run {k}");
    }
    let summary = read_json(&straight.join("summary.json"));
    assert_eq!(summary["env"], "corridor");
}

#[test]
fn the_plain_pgrl_binary_does_not_know_it() {
    let tmp = common::tempdir();
    let cfg = config(tmp.path(), 1);
    let out = common::pgrl()
        .args(["train", "-q", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(tmp.path().join("e"))
        .assert()
        .failure();
    let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
    assert!(err.contains("unknown environment \"corridor\""), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
}

/// A Rust env with multi-discrete actions and an action mask (`pair`) trains with PPO to
/// the optimum: every run's greedy policy averages ≥ 0.75 over 100 episodes (the optimal
/// policy's expected return is 0.808, a uniformly random legal one's below 0); no episode
/// of the masked runs takes an illegal move (one that ends an episode before step 20 with
/// a return of −1 or less: a success scores at least −0.8), while with `env.action_mask` off some do. A run stopped mid-way
/// resumes to the same bits.
#[test]
fn a_rust_multidiscrete_env_with_a_mask_learns_with_ppo_and_resumes_exactly() {
    let tmp = common::tempdir();
    let cfg = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/pair.json");
    let train = |out: &str, extra: &[&str]| {
        let out = tmp.path().join(out);
        example()
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .args(extra)
            .assert()
            .success();
        out
    };
    let illegal = |exp: &std::path::Path| {
        (0..3)
            .map(|k| {
                let m = read_json(&exp.join(format!("run-{k}/metrics.json")));
                let returns: Vec<f64> = serde_json::from_value(m["returns"].clone()).unwrap();
                let lengths: Vec<u64> = serde_json::from_value(m["lengths"].clone()).unwrap();
                returns
                    .iter()
                    .zip(&lengths)
                    .filter(|&(&r, &l)| l < 20 && r < -0.9)
                    .count()
            })
            .sum::<usize>()
    };
    let masked = train("pair", &[]);
    assert_eq!(illegal(&masked), 0);
    assert!(illegal(&train("pair-off", &["--set", "env.action_mask=off"])) > 0);
    let eval = example()
        .args(["eval", "--greedy", "--episodes", "100", "--json"])
        .arg(&masked)
        .assert()
        .success();
    let report: serde_json::Value = serde_json::from_slice(&eval.get_output().stdout).unwrap();
    let runs = report["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 3);
    for run in runs {
        let mean = run["mean_return"].as_f64().unwrap();
        assert!(mean >= 0.75, "{run}");
    }
    let split = train("pair-split", &["--env-steps", "8000"]);
    example()
        .args(["resume", "-q", "--env-steps", "20480"])
        .arg(&split)
        .assert()
        .success();
    for k in 0..3 {
        let run = format!("run-{k}");
        assert_eq!(
            returns_of(&masked.join(&run)),
            returns_of(&split.join(&run)),
            "{run}"
        );
    }
}
