//! `pgrl sweep`: every grid point trained and ranked, points identical to training them
//! alone, shards merging into one table, an interrupted sweep resuming exactly, and clear
//! errors for bad sweeps.

mod common;

use common::{pgrl, read_json, returns_of, snapshot, tiny_config, write_config};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// A base config and a sweep file over it in `dir`; the grid is a union with one repeated
/// point (so 2×2 + 2 − 1 = 5 points).
fn tiny_sweep(dir: &Path, base: &Value) -> PathBuf {
    write_config(dir, "base.json", base);
    let sweep = json!({
        "name": "tiny-sweep",
        "description": "two learning rates by two critic rates, plus two widths",
        "base": "base.json",
        "set": ["episodes=20"],
        "grid": [
            {"actor_optimizer.lr": [3e-3, 1e-3], "critic_optimizer.lr": [1e-2, 1e-3]},
            {"policy.hidden,value.hidden": [[16], [8]]}
        ]
    });
    write_config(dir, "sweep.json", &sweep)
}

fn sweep_ok(args: &[&str]) {
    pgrl().args(["sweep", "-q"]).args(args).assert().success();
}

fn point_names(dir: &Path) -> Vec<String> {
    let spec = read_json(&dir.join("sweep-spec.json"));
    spec["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect()
}

fn ranked_finals(dir: &Path) -> Vec<(String, f64)> {
    let report = read_json(&dir.join("sweep.json"));
    report["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["name"].as_str().unwrap().to_string(),
                p["final_mean"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn sweep_trains_every_point_ranks_them_and_points_match_training_alone() {
    let tmp = common::tempdir();
    let file = tiny_sweep(tmp.path(), &tiny_config("reinforce"));
    let out = tmp.path().join("out");
    let (f, o) = (file.to_str().unwrap(), out.to_str().unwrap());
    sweep_ok(&[f, "--out", o]);

    let names = point_names(&out);
    assert_eq!(names.len(), 5, "4 + 2 points with the shared one once");
    let report = read_json(&out.join("sweep.json"));
    for p in report["points"].as_array().unwrap() {
        assert_eq!(p["status"], "done");
        assert!(p["auc"].as_f64().unwrap().is_finite());
        assert!(p["wall_seconds"].as_f64().unwrap() > 0.0);
    }
    let finals = ranked_finals(&out);
    assert!(
        finals.windows(2).all(|w| w[0].1 >= w[1].1),
        "ranked: {finals:?}"
    );
    let table = std::fs::read_to_string(out.join("SWEEP.md")).unwrap();
    for name in &names {
        assert!(table.contains(name.as_str()), "{name} in SWEEP.md");
    }
    assert!(table.contains("policy.hidden,value.hidden=[8]"));

    // A point is exactly the experiment `pgrl train` makes from its config.
    let point = out.join(&names[3]);
    let alone = tmp.path().join("alone");
    pgrl()
        .args(["train", "-q", "--config"])
        .arg(point.join("config.json"))
        .arg("--out")
        .arg(&alone)
        .assert()
        .success();
    for run in 0..2 {
        let k = format!("run-{run}");
        assert_eq!(returns_of(&point.join(&k)), returns_of(&alone.join(&k)));
    }

    // Running the finished sweep again trains nothing and changes no file.
    let before = snapshot(&out);
    sweep_ok(&[f, "--out", o]);
    let after = snapshot(&out);
    let changed: Vec<_> = before
        .keys()
        .filter(|k| before.get(*k) != after.get(*k))
        .filter(|k| !k.ends_with("sweep.json") && !k.ends_with("SWEEP.md"))
        .collect();
    assert!(changed.is_empty(), "changed: {changed:?}");
}

#[test]
fn shards_merge_into_the_table_of_the_whole_sweep() {
    let tmp = common::tempdir();
    let mut base = tiny_config("actor-critic");
    base["runs"] = 1.into();
    let file = tiny_sweep(tmp.path(), &base);
    let f = file.to_str().unwrap();
    let whole = tmp.path().join("whole");
    let sharded = tmp.path().join("sharded");
    sweep_ok(&[f, "--out", whole.to_str().unwrap()]);
    let s = sharded.to_str().unwrap();

    sweep_ok(&[f, "--out", s, "--shard", "1/2"]);
    let names = point_names(&sharded);
    assert!(!sharded.join(&names[0]).exists(), "shard 1/2 skips point 0");
    assert!(sharded.join(&names[1]).join("summary.json").exists());
    // A report before every shard is in lists the missing points as not run.
    sweep_ok(&[f, "--out", s, "--report"]);
    let partial = read_json(&sharded.join("sweep.json"));
    let not_run = partial["points"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["status"] == "not_run")
        .count();
    assert_eq!(not_run, 3, "points 0, 2, 4 belong to shard 0/2");

    sweep_ok(&[f, "--out", s, "--shard", "0/2"]);
    sweep_ok(&[f, "--out", s, "--report"]);
    assert_eq!(ranked_finals(&sharded), ranked_finals(&whole));
}

#[test]
fn interrupted_sweep_resumes_exactly() {
    let tmp = common::tempdir();
    let mut base = tiny_config("actor-critic");
    base["runs"] = 1.into();
    // The first checkpoint after 20 episodes is the marker that a point is under way.
    base["checkpoint_every"] = 20.into();
    write_config(tmp.path(), "base.json", &base);
    let sweep = json!({
        "name": "long-sweep",
        "base": "base.json",
        "set": ["episodes=300"],
        "grid": {"actor_optimizer.lr": [3e-3, 1e-3]}
    });
    let file = write_config(tmp.path(), "sweep.json", &sweep);
    let straight = tmp.path().join("straight");
    let split = tmp.path().join("split");
    sweep_ok(&[file.to_str().unwrap(), "--out", straight.to_str().unwrap()]);

    let bin = common::bin();
    let mut child = std::process::Command::new(bin)
        .args(["sweep", "-q"])
        .arg(&file)
        .arg("--out")
        .arg(&split)
        .spawn()
        .unwrap();
    // Every point trains at once (one cohort on one job, or one task per job).
    let names = point_names(&straight);
    common::wait_for_marker(&mut child, || {
        names
            .iter()
            .all(|n| common::episodes_recorded(&split.join(n).join("run-0")) >= 20)
    });
    let status = common::interrupt(&mut child);
    assert_eq!(status.code(), Some(130));
    assert_eq!(point_names(&split), names);
    let done: Vec<usize> = names
        .iter()
        .map(|n| returns_of(&split.join(n).join("run-0")).len())
        .collect();
    assert!(
        done.iter().any(|&d| d < 300),
        "stopped before every point finished: {done:?}"
    );
    // `pgrl resume DIR` continues a sweep directory.
    pgrl().args(["resume", "-q"]).arg(&split).assert().success();
    for name in &names {
        assert_eq!(
            returns_of(&straight.join(name).join("run-0")),
            returns_of(&split.join(name).join("run-0")),
            "{name}"
        );
    }
    assert_eq!(ranked_finals(&straight), ranked_finals(&split));
}

/// A failing `pgrl sweep ...` prints one `error:` line.
fn sweep_fails(args: &[&str], needle: &str) {
    let output = pgrl().arg("sweep").args(args).output().unwrap();
    assert!(!output.status.success(), "{args:?} should fail");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains(needle), "{args:?}: {stderr}");
    assert!(
        !stderr.contains("panicked"),
        "{args:?}: no panic expected: {stderr}"
    );
}

#[test]
fn bad_sweeps_are_clear_errors() {
    let tmp = common::tempdir();
    let file = tiny_sweep(tmp.path(), &tiny_config("reinforce"));
    let f = file.to_str().unwrap();
    let bad = |name: &str, sweep: Value| {
        write_config(tmp.path(), name, &sweep)
            .to_str()
            .unwrap()
            .to_string()
    };
    let unknown_field = bad(
        "u.json",
        json!({"name": "x", "base": "base.json", "grid": {}, "bogus": 1}),
    );
    sweep_fails(&[&unknown_field], "unknown field `bogus`");
    let unknown_key = bad(
        "k.json",
        json!({"name": "x", "base": "base.json", "grid": {"actor_optimizer.lrr": [1e-3]}}),
    );
    sweep_fails(&[&unknown_key, "--list"], "lrr");
    let bad_value = bad(
        "v.json",
        json!({"name": "x", "base": "base.json", "grid": {"gamma": [0.9, 1.5]}}),
    );
    sweep_fails(&[&bad_value, "--list"], "gamma");
    let empty_axis = bad(
        "e.json",
        json!({"name": "x", "base": "base.json", "grid": {"gamma": []}}),
    );
    sweep_fails(&[&empty_axis, "--list"], "no values");
    let missing_base = bad(
        "m.json",
        json!({"name": "x", "base": "nope.json", "grid": {"gamma": [0.9]}}),
    );
    sweep_fails(&[&missing_base], "nope.json");
    sweep_fails(&[f, "--shard", "2/2"], "shard");

    // Another sweep cannot reuse a sweep directory.
    let out = tmp.path().join("out");
    let o = out.to_str().unwrap();
    sweep_ok(&[f, "--out", o, "--shard", "0/5"]);
    sweep_fails(
        &[f, "--out", o, "--set", "gamma=0.9"],
        "holds a different sweep",
    );
    sweep_fails(&[o, "--set", "gamma=0.9"], "settings are fixed");
}
