//! Fault injection on the experiment directory: two writers, stale checkpoints, signals
//! with runs still queued, deleted or garbled derived files, absurd counts and lax input,
//! and a kill between a checkpoint's temp write and its rename. Nothing written is lost or
//! mixed; every refusal is one line.

mod common;
use common::one_line_error;
use common::{read_json, returns_of, snapshot, write_config};
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn spawn(args: &[&str], cfg: &Path, out: &Path) -> Child {
    Command::new(common::bin())
        .args(args)
        .arg("--config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// `pgrl sweep` over actor learning rates around `tmp/c.json`, into `tmp/<name>`.
fn sweep_lrs(tmp: &Path, name: &str, lrs: &[f64]) -> (std::path::PathBuf, common::Assert) {
    let sweep = serde_json::json!({
        "name": name, "base": "c.json",
        "grid": {"actor_optimizer.lr": lrs}
    });
    let file = write_config(tmp, &format!("{name}.json"), &sweep);
    let sdir = tmp.join(name);
    let assert = common::pgrl()
        .args(["sweep", "-q"])
        .arg(&file)
        .arg("--out")
        .arg(&sdir)
        .assert();
    (sdir, assert)
}

fn slow_config(tmp: &Path) -> std::path::PathBuf {
    let mut c = common::tiny_config("actor-critic");
    c["episodes"] = 3000.into();
    c["checkpoint_every"] = 50.into();
    write_config(tmp, "slow.json", &c)
}

/// Finding 1: a second writer (train with other settings, or resume) is refused at once
/// with the holder's pid, exit 2; the first writer's experiment is untouched by it.
#[test]
fn a_second_writer_is_refused() {
    let tmp = common::tempdir();
    let cfg = slow_config(tmp.path());
    let out = tmp.path().join("e");
    let mut first = spawn(&["train", "-q", "--jobs", "1"], &cfg, &out);
    common::wait_for(|| out.join("run-0/checkpoint.pgrl").exists());
    let second = common::pgrl()
        .args([
            "train",
            "-q",
            "--set",
            "actor_optimizer.lr=0.01",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .assert();
    let pid = first.id().to_string();
    one_line_error(second.get_output(), 2, &["being written by", &pid]);
    let resume = common::pgrl().arg("resume").arg(&out).assert();
    one_line_error(resume.get_output(), 2, &["being written by", &pid]);
    let status = common::interrupt(&mut first);
    assert_eq!(status.code(), Some(130));
    assert_eq!(
        read_json(&out.join("config.json"))["actor_optimizer"]["lr"],
        3e-3
    );
    // The lock died with its holder: the next writer gets it.
    common::pgrl()
        .args(["resume", "-q", "--episodes", "60"])
        .arg(&out)
        .assert()
        .success();
}

/// Finding 2: run directories without a config.json are refused (even by a train with other
/// settings); --force clears them; a checkpoint deleted beside its metrics is an error for
/// resume and eval, not a silent retrain or a smaller average.
#[test]
fn stale_checkpoints_are_never_reused() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("reinforce");
    c["episodes"] = 12.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let (out, clean) = (tmp.path().join("e"), tmp.path().join("clean"));
    common::train_ok(&cfg, &out, &[]);
    common::train_ok(&cfg, &clean, &["--set", "actor_optimizer.lr=0.01"]);
    std::fs::remove_file(out.join("config.json")).unwrap();
    let before = snapshot(&out);
    let refused = common::pgrl()
        .args([
            "train",
            "-q",
            "--set",
            "actor_optimizer.lr=0.01",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .assert();
    one_line_error(refused.get_output(), 2, &["no config.json", "--force"]);
    assert_eq!(before, snapshot(&out));
    common::train_ok(&cfg, &out, &["--force", "--set", "actor_optimizer.lr=0.01"]);
    for k in 0..2 {
        let run = format!("run-{k}");
        assert_eq!(
            returns_of(&out.join(&run)),
            returns_of(&clean.join(&run)),
            "{run}: trained afresh"
        );
    }

    std::fs::remove_file(out.join("run-1/checkpoint.pgrl")).unwrap();
    let resume = common::pgrl()
        .args(["resume", "-q", "--episodes", "20"])
        .arg(&out)
        .assert();
    one_line_error(resume.get_output(), 1, &["run-1", "no checkpoint.pgrl"]);
    let eval = common::pgrl()
        .args(["eval", "--episodes", "3"])
        .arg(&out)
        .assert();
    one_line_error(eval.get_output(), 1, &["run-1", "no checkpoint.pgrl"]);
}

/// Finding 3: SIGINT / SIGTERM with runs still queued: nothing new starts, running runs
/// checkpoint, exit 130 / 143, no protocol JSON on the terminal, no null in any file, and a
/// resume finishes every run exactly as a straight train.
#[test]
fn a_stop_stops_with_runs_queued() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("reinforce");
    c["runs"] = 8.into();
    c["episodes"] = 400.into();
    c["checkpoint_every"] = 1000.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let straight = tmp.path().join("straight");
    common::train_ok(&cfg, &straight, &["--jobs", "2"]);
    for (signal, code, jobs) in [("-INT", 130, "1"), ("-TERM", 143, "2")] {
        let out = tmp.path().join(format!("stop{signal}"));
        let mut child = spawn(&["train", "-q", "--jobs", jobs], &cfg, &out);
        // A checkpoint: training is under way (the stop handler was installed first).
        common::wait_for(|| out.join("run-0/checkpoint.pgrl").exists());
        Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status()
            .unwrap();
        let started = Instant::now();
        let status = child.wait().unwrap();
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "stopped promptly"
        );
        assert_eq!(status.code(), Some(code), "{signal}");
        let mut stderr = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
        assert!(
            !stderr.contains("{\"") && !stderr.contains("Progress"),
            "{stderr}"
        );
        let runs = std::fs::read_dir(&out)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with("run-")
            })
            .count();
        assert!(
            runs < 8,
            "{signal}: queued runs did not start ({runs} run dirs)"
        );
        for (path, bytes) in snapshot(&out) {
            if path.extension().is_some_and(|e| e == "json") {
                let text = String::from_utf8(bytes).unwrap();
                assert!(
                    !text.contains("null") && !text.contains("NaN"),
                    "{}: {text}",
                    path.display()
                );
            }
        }
        common::pgrl()
            .args(["resume", "-q"])
            .arg(&out)
            .assert()
            .success();
        for k in 0..8 {
            let run = format!("run-{k}");
            assert_eq!(
                returns_of(&out.join(&run)),
                returns_of(&straight.join(&run)),
                "{signal} {run}"
            );
        }
    }
}

/// Finding 4: a summary that is missing, garbled or older than the runs is rebuilt by
/// `resume` (which says so) and by `sweep --report`; a sweep point without a summary is not
/// "not run".
#[test]
fn summaries_heal() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("reinforce");
    c["episodes"] = 10.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let out = tmp.path().join("e");
    common::train_ok(&cfg, &out, &[]);
    let good = read_json(&out.join("summary.json"));
    let old = std::fs::read(out.join("summary.json")).unwrap();
    common::pgrl()
        .args(["resume", "-q", "--episodes", "20"])
        .arg(&out)
        .assert()
        .success();
    let fresh = read_json(&out.join("summary.json"));
    for garble in [None, Some(b"{not json".to_vec()), Some(old)] {
        let path = out.join("summary.json");
        match &garble {
            None => std::fs::remove_file(&path).unwrap(),
            Some(bytes) => {
                std::fs::write(&path, bytes).unwrap();
                // Older than the runs' metrics.
                let when = std::time::SystemTime::now() - Duration::from_secs(3600);
                std::fs::File::options()
                    .write(true)
                    .open(&path)
                    .unwrap()
                    .set_modified(when)
                    .unwrap();
            }
        }
        let resumed = common::pgrl()
            .args(["resume", "--episodes", "20"])
            .arg(&out)
            .assert()
            .success();
        let said = String::from_utf8_lossy(&resumed.get_output().stdout).to_string();
        assert!(said.contains("rebuilt"), "{said}");
        let mut healed = read_json(&path);
        assert_eq!(healed["mean_returns"], fresh["mean_returns"]);
        assert_eq!(healed["final_mean"], fresh["final_mean"]);
        healed["wall_seconds"] = Value::Null;
    }
    assert_ne!(good["mean_returns"], fresh["mean_returns"]);

    // A sweep point whose summary.json is gone is rebuilt by --report.
    let (sdir, swept) = sweep_lrs(tmp.path(), "heal", &[0.003, 0.01]);
    swept.success();
    let point = std::fs::read_dir(&sdir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.join("config.json").exists())
        .unwrap();
    std::fs::remove_file(point.join("summary.json")).unwrap();
    let report = common::pgrl()
        .args(["sweep"])
        .arg(&sdir)
        .arg("--report")
        .assert()
        .success();
    let table = String::from_utf8_lossy(&report.get_output().stdout).to_string();
    assert!(!table.contains("not run"), "{table}");
    assert!(point.join("summary.json").exists());
}

/// Finding 5: absurd counts are one line, not an abort; a plot of values that overflow
/// terminates with an error.
#[test]
fn limits_instead_of_aborts() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &common::tiny_config("reinforce"));
    let out = tmp.path().join("e");
    common::train_ok(&cfg, &out, &[]);
    let eval = common::pgrl()
        .args(["eval", "--episodes", "18446744073709551615"])
        .arg(&out)
        .assert();
    one_line_error(eval.get_output(), 2, &["--episodes", "outside"]);
    let big = common::pgrl()
        .args([
            "train",
            "-q",
            "--set",
            "policy.hidden=[100000000]",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(tmp.path().join("big"))
        .assert();
    one_line_error(big.get_output(), 2, &["policy.hidden[0]", "limit"]);
    let runs = common::pgrl()
        .args(["train", "-q", "--runs", "100000", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(tmp.path().join("many"))
        .assert();
    one_line_error(runs.get_output(), 2, &["runs", "limit"]);
    assert!(!tmp.path().join("many").exists());

    // Returns of ±1.7e308 (metrics without a checkpoint are the runs' truth): their std
    // overflows f64.
    for run in 0..2 {
        let rdir = out.join(format!("run-{run}"));
        std::fs::remove_file(rdir.join("checkpoint.pgrl")).unwrap();
        let mut metrics = read_json(&rdir.join("metrics.json"));
        let n = metrics["returns"].as_array().unwrap().len();
        let sign = if run == 0 { 1.0 } else { -1.0 };
        metrics["returns"] = Value::from(vec![sign * 1.7e308; n]);
        std::fs::write(rdir.join("metrics.json"), metrics.to_string()).unwrap();
    }
    let started = Instant::now();
    let plot = common::pgrl()
        .arg("plot")
        .arg(&out)
        .arg("--out")
        .arg(tmp.path().join("p.png"))
        .assert();
    assert!(started.elapsed() < Duration::from_secs(20));
    one_line_error(
        plot.get_output(),
        2,
        &["cannot plot", "not finite at episode 1"],
    );
}

/// Finding 6: clear messages and strict input.
#[test]
fn input_is_strict_and_messages_clear() {
    let tmp = common::tempdir();
    let c = common::tiny_config("reinforce");
    let cfg = write_config(tmp.path(), "c.json", &c);
    let eval = common::pgrl()
        .args(["eval", "notexp"])
        .current_dir(tmp.path())
        .assert();
    one_line_error(eval.get_output(), 2, &["notexp does not exist"]);
    let eval = common::pgrl().args(["eval", "/nonexistent"]).assert();
    one_line_error(eval.get_output(), 2, &["/nonexistent does not exist"]);
    let out = tmp.path().join("x");
    let big = common::pgrl()
        .args([
            "train",
            "-q",
            "--set",
            "actor_optimizer.lr=1e400",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .assert();
    one_line_error(big.get_output(), 2, &["1e400", "out of range for f64"]);
    let doubled = tmp.path().join("doubled.json");
    let text = serde_json::to_string(&c).unwrap();
    std::fs::write(&doubled, format!("{text}\n{text}\n")).unwrap();
    let twice = common::pgrl()
        .args(["train", "-q", "--config"])
        .arg(&doubled)
        .arg("--out")
        .arg(&out)
        .assert();
    one_line_error(twice.get_output(), 2, &["trailing"]);
    let seed = common::pgrl()
        .args(["train", "-q", "--seed", "18446744073709551615", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .assert();
    one_line_error(seed.get_output(), 2, &["seed", "overflows"]);
    assert!(!out.exists());

    // Leftover temp files of a killed writer go when the directory is next locked; a
    // read-only experiment still gets its evaluation printed.
    let exp = tmp.path().join("e");
    common::train_ok(&cfg, &exp, &[]);
    let stale = exp.join("run-0/.checkpoint.pgrl.tmp-99999");
    std::fs::write(&stale, b"half a checkpoint").unwrap();
    common::pgrl()
        .args(["resume", "-q", "--episodes", "31"])
        .arg(&exp)
        .assert()
        .success();
    assert!(!stale.exists());
    let ro = Command::new("chmod")
        .args(["-R", "a-w"])
        .arg(&exp)
        .status()
        .unwrap();
    assert!(ro.success());
    let eval = common::pgrl()
        .args(["eval", "--episodes", "3"])
        .arg(&exp)
        .assert()
        .success();
    Command::new("chmod")
        .args(["-R", "u+w"])
        .arg(&exp)
        .status()
        .unwrap();
    let printed = String::from_utf8_lossy(&eval.get_output().stdout).to_string();
    assert!(printed.contains("mean return"), "{printed}");
}

/// A kill between a checkpoint's (or its metrics') temp write and the rename: the previous
/// checkpoint stays valid and a resume continues exactly.
#[test]
fn a_kill_inside_a_checkpoint_write_loses_nothing() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("actor-critic");
    c["episodes"] = 40.into();
    c["runs"] = 1.into();
    c["checkpoint_every"] = 7.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let straight = tmp.path().join("straight");
    common::train_ok(&cfg, &straight, &[]);
    for fault in [
        "checkpoint.pgrl:3",
        "metrics.json:4",
        "progress.csv:2",
        "summary.json:1",
    ] {
        let out = tmp.path().join(fault.replace(':', "-"));
        let crashed = common::pgrl()
            .env("PGRL_FAULT_ABORT_BEFORE_RENAME", fault)
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .assert()
            .failure();
        assert_ne!(crashed.get_output().status.code(), Some(0), "{fault}");
        common::pgrl()
            .args(["resume", "-q"])
            .arg(&out)
            .assert()
            .success();
        assert_eq!(
            returns_of(&out.join("run-0")),
            returns_of(&straight.join("run-0")),
            "{fault}"
        );
        let temp_left = snapshot(&out)
            .keys()
            .any(|p| p.file_name().unwrap().to_string_lossy().contains(".tmp-"));
        assert!(!temp_left, "{fault}: temp files removed");
        assert_eq!(
            read_json(&out.join("summary.json"))["mean_returns"],
            read_json(&straight.join("summary.json"))["mean_returns"],
            "{fault}"
        );
    }
}

/// A run that diverges shows everywhere: its line on the terminal (run, episode, why), the
/// error in its metrics.json, `failed_runs` in summary.json, the point marked failed in
/// SWEEP.md, and exit 1 for train and sweep while the other runs and points still finish.
#[test]
fn failed_runs_show_everywhere() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("actor-critic");
    c["actor_optimizer"] = serde_json::json!({"kind": "sgd", "lr": 1e-3});
    c["episodes"] = 8.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    let out = tmp.path().join("e");
    let train = common::pgrl()
        .args([
            "train",
            "-q",
            "--set",
            "actor_optimizer.lr=1e30",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .assert()
        .code(1);
    let err = String::from_utf8_lossy(&train.get_output().stderr).to_string();
    assert!(
        err.contains("run 0 failed in episode 1") && err.contains("run 1 failed in episode 1"),
        "{err}"
    );
    let m = read_json(&out.join("run-0/metrics.json"));
    assert!(m["error"].as_str().unwrap().contains("non-finite"), "{m}");
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["failed_runs"].as_array().unwrap().len(), 2, "{s}");
    assert_eq!(s["final_runs"], 0);

    let (sdir, swept) = sweep_lrs(tmp.path(), "div", &[0.001, 1e30]);
    swept.code(1);
    let table = std::fs::read_to_string(sdir.join("SWEEP.md")).unwrap();
    assert!(table.contains("| done |"), "{table}");
    assert!(table.contains("failed: run 0 (episode 1)"), "{table}");
}
