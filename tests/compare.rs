//! `pgrl compare`: figures on experiments whose scores are known exactly, pairing by seed,
//! determinism, bad input; and the intervals the reports and `pgrl plot --band` carry.

mod common;

use common::{pgrl, read_json, tempdir, tiny_config, train_ok, write_config};
use serde_json::{Value, json};
use std::path::Path;

/// An experiment directory whose run k has 100 equal returns `scores[k]` (so its final and
/// AUC scores are exactly `scores[k]`) on seed `seeds[k]`; `errors[k]` marks a failed run.
fn experiment(dir: &Path, name: &str, scores: &[f64], seeds: &[u64], errors: &[Option<&str>]) {
    let mut config = tiny_config("reinforce");
    config["name"] = json!(name);
    config["runs"] = json!(scores.len().max(1));
    std::fs::create_dir_all(dir).unwrap();
    write_config(dir, "config.json", &config);
    for (k, &score) in scores.iter().enumerate() {
        let run = dir.join(format!("run-{k}"));
        std::fs::create_dir_all(&run).unwrap();
        let mut metrics = json!({
            "run": k, "seed": seeds[k],
            "returns": vec![score; 100], "lengths": vec![10; 100],
            "episodes": 100, "env_steps": 1000, "wall_seconds": 1.0,
        });
        if let Some(e) = errors.get(k).copied().flatten() {
            metrics["error"] = json!(e);
        }
        std::fs::write(run.join("metrics.json"), metrics.to_string()).unwrap();
    }
}

fn compare_json(args: &[&str]) -> Value {
    let out = pgrl()
        .arg("compare")
        .args(args)
        .arg("--json")
        .assert()
        .success();
    serde_json::from_slice(&out.get_output().stdout).unwrap()
}

#[test]
fn figures_pairs_and_verdicts() {
    let tmp = tempdir();
    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    // a beats b on every seed; c has other seeds and the scores of b.
    experiment(&a, "a", &[10.0, 20.0, 30.0, 40.0], &[0, 1, 2, 3], &[]);
    experiment(&b, "b", &[1.0, 2.0, 3.0, 4.0], &[0, 1, 2, 3], &[]);
    experiment(&c, "c", &[1.0, 2.0, 3.0, 4.0], &[10, 11, 12, 13], &[]);
    let (sa, sb, sc) = (
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        c.to_str().unwrap(),
    );
    let got = compare_json(&[sa, sb, sc, "--reps", "2000"]);
    let e = &got["experiments"];
    assert_eq!(e[0]["name"], "a");
    assert_eq!(e[0]["runs"], 4);
    assert_eq!(e[0]["scores"], json!([10.0, 20.0, 30.0, 40.0]));
    assert_eq!(e[0]["mean"]["value"], 25.0);
    assert_eq!(e[0]["median"]["value"], 25.0);
    // IQM of 4: the middle two.
    assert_eq!(e[0]["iqm"]["value"], 25.0);
    let [lo, hi] = [
        e[0]["mean"]["ci"][0].as_f64().unwrap(),
        e[0]["mean"]["ci"][1].as_f64().unwrap(),
    ];
    assert!(
        (10.0..25.0).contains(&lo) && hi > 25.0 && hi <= 40.0,
        "{lo} {hi}"
    );
    // Cat-vs-Monsters has a known optimum (the solver's), so there is a gap.
    assert!(e[0]["optimality_gap"]["value"].as_f64().is_some());

    let pairs = got["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 3);
    let ab = &pairs[0];
    assert_eq!((ab["a"].as_str(), ab["b"].as_str()), (Some("a"), Some("b")));
    assert_eq!(ab["probability_of_improvement"]["value"], 1.0);
    assert_eq!(ab["paired"], true);
    assert_eq!(ab["test"], "sign");
    // 4 of 4 positive differences: 2 / 2^4.
    assert_eq!(ab["p_value"], 0.125);
    assert_eq!(ab["mean_difference"]["value"], 22.5);
    assert!(
        ab["verdict"]
            .as_str()
            .unwrap()
            .starts_with("a better than b: P(a>b) = 1.00")
    );
    // b vs c: other seeds -> Welch; identical scores -> P = 0.5, p = 1.
    let bc = &pairs[2];
    assert_eq!(bc["paired"], false);
    assert_eq!(bc["test"], "welch");
    assert_eq!(bc["probability_of_improvement"]["value"], 0.5);
    assert_eq!(bc["p_value"], 1.0);
    assert!(
        bc["verdict"]
            .as_str()
            .unwrap()
            .contains("not distinguishable at 95 %")
    );

    // Markdown: the table and the verdict lines.
    let md = pgrl()
        .args(["compare", sa, sb, "--reps", "500", "--power", "5"])
        .assert()
        .success();
    let text = String::from_utf8_lossy(&md.get_output().stdout).to_string();
    assert!(text.contains("| a | 4 | 25.00 ["), "{text}");
    assert!(text.contains("- a better than b: P(a>b) = 1.00"), "{text}");
    assert!(text.contains("## Seeds needed"), "{text}");
}

#[test]
fn same_inputs_same_bytes_and_seed_matters() {
    let tmp = tempdir();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    experiment(
        &a,
        "a",
        &[3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0],
        &[0, 1, 2, 3, 4, 5, 6],
        &[],
    );
    experiment(&b, "b", &[2.0, 7.0, 1.0, 8.0, 2.0], &[0, 1, 2, 3, 4], &[]);
    let args = [
        "compare",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--reps",
        "3000",
    ];
    let run = |extra: &[&str]| {
        pgrl()
            .args(args)
            .args(extra)
            .assert()
            .success()
            .get_output()
            .stdout
            .clone()
    };
    assert_eq!(run(&[]), run(&[]), "the same inputs print the same bytes");
    assert_eq!(run(&["--json"]), run(&["--json"]));
    assert_ne!(
        run(&[]),
        run(&["--seed", "1"]),
        "the intervals follow the seed"
    );
}

#[test]
fn failed_runs_single_runs_and_unequal_budgets_are_said() {
    let tmp = tempdir();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    experiment(
        &a,
        "a",
        &[1.0, 2.0, 3.0],
        &[0, 1, 2],
        &[None, Some("diverged"), None],
    );
    experiment(&b, "b", &[5.0], &[0], &[]);
    let got = compare_json(&[a.to_str().unwrap(), b.to_str().unwrap(), "--reps", "200"]);
    assert_eq!(got["experiments"][0]["runs"], 2);
    assert_eq!(got["experiments"][0]["failed_runs"][0]["run"], 1);
    assert_eq!(
        got["experiments"][1]["mean"]["ci"],
        Value::Null,
        "one run: no interval"
    );
    let notes = got["notes"].to_string();
    assert!(notes.contains("run 1 (seed 1) has no score"), "{notes}");
    assert!(
        notes.contains("b: one run only, so no confidence interval"),
        "{notes}"
    );
    assert!(
        got["pairs"][0]["verdict"]
            .as_str()
            .unwrap()
            .contains("cannot tell")
    );
}

#[test]
fn bad_input_is_one_line_and_exit_2() {
    let tmp = tempdir();
    let a = tmp.path().join("a");
    experiment(&a, "a", &[1.0, 2.0], &[0, 1], &[]);
    let empty = tmp.path().join("empty");
    experiment(&empty, "empty", &[], &[], &[]);
    let sa = a.to_str().unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![sa.into(), tmp.path().join("nope").display().to_string()],
            "no such directory",
        ),
        (
            vec![sa.into(), empty.display().to_string()],
            "no run has episodes",
        ),
        (
            vec![sa.into(), "--metric".into(), "best".into()],
            "unknown metric",
        ),
        (
            vec![sa.into(), "--metric".into(), "return-at:500".into()],
            "has only 100 episodes",
        ),
        (
            vec![sa.into(), "--labels".into(), "x,y".into()],
            "2 label(s) for 1 experiment(s)",
        ),
        (vec![sa.into(), "--power=-1".into()], "--power"),
        (
            vec![sa.into(), "--plot".into(), "f.jpg".into()],
            "--plot f.jpg: unsupported extension",
        ),
        (
            vec![tmp.path().display().to_string()],
            "not a pgrl experiment",
        ),
    ];
    for (args, needle) in cases {
        let out = pgrl().arg("compare").args(&args).assert().code(2);
        let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
        assert!(err.contains(needle), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
    // Every run failed: refused, naming the directory.
    let failed = tmp.path().join("failed");
    experiment(&failed, "failed", &[1.0], &[0], &[Some("diverged")]);
    let out = pgrl()
        .args(["compare", failed.to_str().unwrap()])
        .assert()
        .code(2);
    assert!(String::from_utf8_lossy(&out.get_output().stderr).contains("every run failed"));
}

#[test]
fn trained_experiments_reports_and_plots_carry_intervals() {
    let tmp = tempdir();
    let cfg = write_config(tmp.path(), "c.json", &tiny_config("actor-critic"));
    let (x, y) = (tmp.path().join("x"), tmp.path().join("y"));
    train_ok(&cfg, &x, &["--runs", "3"]);
    train_ok(&cfg, &y, &["--runs", "3", "--seed", "100"]);
    let summary = read_json(&x.join("summary.json"));
    let ci = summary["final_mean_ci"]
        .as_array()
        .expect("summary.json has the mean's interval");
    let mean = summary["final_mean"].as_f64().unwrap();
    assert!(ci[0].as_f64().unwrap() <= mean && mean <= ci[1].as_f64().unwrap());
    assert!(summary["final_iqm"].as_f64().is_some());
    // compare's final score of each run is summary.json's per-run final_mean, exactly.
    let got = compare_json(&[x.to_str().unwrap(), y.to_str().unwrap(), "--reps", "500"]);
    let per_run: Vec<f64> = summary["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["final_mean"].as_f64().unwrap())
        .collect();
    assert_eq!(got["experiments"][0]["scores"], json!(per_run));
    assert_eq!(
        got["experiments"][0]["mean"]["value"],
        summary["final_mean"]
    );
    // The figure: profiles and IQM curves, over episodes and env steps.
    for axis in ["episodes", "env-steps"] {
        let png = tmp.path().join(format!("cmp-{axis}.png"));
        pgrl()
            .args([
                "compare",
                x.to_str().unwrap(),
                y.to_str().unwrap(),
                "--reps",
                "200",
                "--x",
                axis,
            ])
            .arg("--plot")
            .arg(&png)
            .assert()
            .success();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    }
    // pgrl plot --band ci / iqm.
    for band in ["ci", "iqm"] {
        let png = tmp.path().join(format!("band-{band}.png"));
        pgrl()
            .args([
                "plot",
                x.to_str().unwrap(),
                y.to_str().unwrap(),
                "--band",
                band,
                "--smooth",
                "5",
            ])
            .arg("--out")
            .arg(&png)
            .assert()
            .success();
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    }
    pgrl()
        .args([
            "plot",
            x.to_str().unwrap(),
            "--band",
            "ci",
            "--metric",
            "entropy",
        ])
        .assert()
        .code(2);
}

#[test]
fn a_sweep_root_stands_for_its_points_and_its_table_has_intervals() {
    let tmp = tempdir();
    let mut base = tiny_config("reinforce");
    base["episodes"] = json!(10);
    write_config(tmp.path(), "base.json", &base);
    let sweep = json!({
        "name": "two-rates", "base": "base.json",
        "grid": {"actor_optimizer.lr": [3e-3, 1e-3]}
    });
    let file = write_config(tmp.path(), "sweep.json", &sweep);
    let dir = tmp.path().join("sweep");
    pgrl()
        .args(["sweep", "-q"])
        .arg(&file)
        .arg("--out")
        .arg(&dir)
        .assert()
        .success();
    let table = std::fs::read_to_string(dir.join("SWEEP.md")).unwrap();
    assert!(
        table.contains("| runs | final mean ± std | 95 % CI | IQM [95 % CI] |"),
        "{table}"
    );
    let got = compare_json(&[dir.to_str().unwrap(), "--reps", "100"]);
    let experiments = got["experiments"].as_array().unwrap();
    assert_eq!(experiments.len(), 2, "{got}");
    assert_eq!(got["pairs"].as_array().unwrap().len(), 1);
    // Both points trained the same seeds: the pair is paired.
    assert_eq!(got["pairs"][0]["paired"], true);
    pgrl()
        .args(["compare", dir.to_str().unwrap(), "--labels", "only-one"])
        .assert()
        .code(2);
}
