//! Issue 32, item 1: every file a run writes is consistent after a kill at any instant. A
//! run's checkpoint is its truth; `metrics.json` (written last in a save) vouches for the
//! logs; a resume heals what a kill left behind, and `compare` / `plot` never read a stale
//! file.

mod common;
use common::{read_json, returns_of, write_config};
use serde_json::Value;
use std::path::Path;

/// The run's record as its checkpoint holds it.
fn checkpoint_returns(rdir: &Path) -> Vec<f64> {
    pgrl::checkpoint::load_state(&rdir.join("checkpoint.pgrl"))
        .unwrap()
        .record
        .returns
}

/// `metrics.json` without the wall time (which differs between any two trainings).
fn metrics_without_wall(rdir: &Path) -> Value {
    let mut m = read_json(&rdir.join("metrics.json"));
    m.as_object_mut().unwrap().remove("wall_seconds");
    m
}

/// Kills a training after each of its atomic writes in turn (`PGRL_FAULT_ABORT_AFTER_WRITE`:
/// between every pair of writes), reads the experiment as `compare` and `plot` do, then
/// resumes it: every reader sees the checkpoint's episodes, and after the resume every file
/// equals a straight run's.
#[test]
fn a_kill_between_any_two_writes_is_healed_and_never_read_stale() {
    let tmp = common::tempdir();
    for algorithm in ["reinforce", "actor-critic", "ppo"] {
        let mut c = common::tiny_config(algorithm);
        c["episodes"] = 12.into();
        c["runs"] = 1.into();
        if algorithm == "ppo" {
            c["n_envs"] = 2.into();
            c["n_steps"] = 16.into();
        }
        let cfg = write_config(tmp.path(), &format!("{algorithm}.json"), &c);
        let straight = tmp.path().join(format!("{algorithm}-straight"));
        common::train_ok(&cfg, &straight, &[]);
        let mut kills = 0;
        for n in 1.. {
            let out = tmp.path().join(format!("{algorithm}-{n}"));
            let crashed = common::pgrl()
                .env("PGRL_FAULT_ABORT_AFTER_WRITE", n.to_string())
                .args(["train", "-q", "--config"])
                .arg(&cfg)
                .arg("--out")
                .arg(&out)
                .assert();
            if crashed.get_output().status.success() {
                break;
            }
            kills += 1;
            let rdir = out.join("run-0");
            if rdir.join("checkpoint.pgrl").exists() {
                let truth = checkpoint_returns(&rdir);
                let curves = pgrl::metrics::load_run_curves(&out).unwrap();
                assert_eq!(
                    curves[0].returns, truth,
                    "{algorithm} kill {n}: compare's read"
                );
                if !truth.is_empty() {
                    let curve = pgrl::plot::load_curve(&out).unwrap();
                    assert_eq!(curve.mean, truth, "{algorithm} kill {n}: plot's read");
                }
            }
            common::resume_ok(&out, &[]);
            assert_eq!(
                metrics_without_wall(&rdir),
                metrics_without_wall(&straight.join("run-0")),
                "{algorithm} kill {n}"
            );
            assert_eq!(
                std::fs::read(rdir.join("progress.csv")).unwrap(),
                std::fs::read(straight.join("run-0/progress.csv")).unwrap(),
                "{algorithm} kill {n}: progress.csv"
            );
            let (s, t) = (
                read_json(&out.join("summary.json")),
                read_json(&straight.join("summary.json")),
            );
            assert_eq!(s["mean_returns"], t["mean_returns"], "{algorithm} kill {n}");
            assert_eq!(
                s["runs"][0]["episodes"], t["runs"][0]["episodes"],
                "{algorithm} kill {n}"
            );
            std::fs::remove_dir_all(&out).unwrap();
        }
        assert!(kills >= 10, "{algorithm}: only {kills} writes");
    }
}

/// The deterministic repro: an earlier `metrics.json` copied over a finished run's.
/// `compare` reads the checkpoint's figures, not the stale file; `resume` says it rewrote
/// the file (instead of "nothing to do" over stale metrics) and the files equal a straight
/// run's.
#[test]
fn stale_metrics_beside_a_finished_checkpoint_are_never_read_and_resume_heals_them() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &common::tiny_config("actor-critic"));
    let straight = tmp.path().join("straight");
    common::train_ok(&cfg, &straight, &["--episodes", "20"]);
    let out = tmp.path().join("e");
    common::train_ok(&cfg, &out, &["--episodes", "10"]);
    let early = std::fs::read(out.join("run-0/metrics.json")).unwrap();
    common::resume_ok(&out, &["--episodes", "20"]);
    std::fs::write(out.join("run-0/metrics.json"), &early).unwrap();
    let compare = |a: &Path| {
        let done = common::pgrl()
            .args(["compare", "--labels", "a,b", "--reps", "200"])
            .arg(a)
            .arg(&straight)
            .assert()
            .success();
        String::from_utf8_lossy(&done.get_output().stdout).to_string()
    };
    assert_eq!(compare(&out), compare(&straight));
    let resumed = common::pgrl()
        .args(["resume", "-q"])
        .arg(&out)
        .assert()
        .success();
    let said = String::from_utf8_lossy(&resumed.get_output().stderr).to_string()
        + &String::from_utf8_lossy(&resumed.get_output().stdout);
    assert!(said.contains("rewritten from the checkpoint"), "{said}");
    for run in ["run-0", "run-1"] {
        assert_eq!(
            returns_of(&out.join(run)),
            returns_of(&straight.join(run)),
            "{run}"
        );
    }
    assert_eq!(
        read_json(&out.join("summary.json"))["mean_returns"],
        read_json(&straight.join("summary.json"))["mean_returns"]
    );
}
