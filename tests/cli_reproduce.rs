//! `pgrl reproduce --quick`: the whole pipeline (six shipped configs, training, greedy
//! evaluation, report, figures) as a smoke test, continuing from its own checkpoints.

mod common;

use common::{pgrl, read_json, snapshot};

#[test]
fn reproduce_quick_writes_the_report_and_figures() {
    let tmp = common::tempdir();
    let out = tmp.path().join("report");
    let run = || {
        pgrl()
            .args(["reproduce", "--quick", "-q", "--out"])
            .arg(&out)
            .assert()
            .success()
    };
    run();
    let report = read_json(&out.join("report.json"));
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 6, "six env × algorithm pairs");
    for row in rows {
        assert_eq!(row["runs"], 2);
        assert_eq!(row["episodes"], 20);
        assert!(row["greedy_mean"].as_f64().unwrap().is_finite());
        assert!(row["steps_per_second"].as_f64().unwrap() > 0.0);
    }
    let cat = &rows[0];
    assert_eq!(cat["env"], "cat-monsters");
    assert_eq!(cat["study"], 6.82);
    assert!((cat["optimum"].as_f64().unwrap() - 7.680577).abs() < 1e-5);
    assert!(cat["greedy_optimal_runs"].as_u64().unwrap() <= 2);
    assert!(rows[2]["optimum"].is_null(), "no known optimum for Acrobot");
    assert!(
        rows[5]["study"].is_null(),
        "CartPole actor-critic not reported"
    );

    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(md.contains("| Cat-vs-Monsters | reinforce | cat-monsters-reinforce | 6.82 |"));
    assert!(md.contains("not reported"));
    for env in ["cat-monsters", "acrobot", "cartpole"] {
        let png = std::fs::read(out.join(format!("{env}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{env}.png is a PNG");
        assert!(md.contains(&format!("![{env}.png]({env}.png)")));
    }

    // Running it again trains nothing: the experiments are unchanged.
    let experiments = |dir: &std::path::Path| {
        snapshot(dir)
            .into_iter()
            .filter(|(p, _)| p.components().any(|c| c.as_os_str() == "run-0"))
            .collect::<Vec<_>>()
    };
    let before = experiments(&out);
    run();
    assert_eq!(before, experiments(&out));
}

#[test]
fn reproduce_tuned_runs_every_shipped_tuned_config() {
    let tmp = common::tempdir();
    let out = tmp.path().join("tuned");
    pgrl()
        .args(["reproduce", "--quick", "--tuned-only", "-q", "--out"])
        .arg(&out)
        .assert()
        .success();
    // One tuned config per env x algorithm pair (configs/tuned/ may hold others, such as
    // the 500-episode CartPole actor-critic, which reproduce does not train).
    let pairs = ["cat-monsters", "acrobot", "cartpole"]
        .iter()
        .flat_map(|env| ["reinforce", "actor-critic"].map(|algo| format!("{env}-{algo}")))
        .collect::<Vec<_>>();
    for pair in &pairs {
        let path = std::path::Path::new("configs/tuned").join(format!("{pair}.json"));
        assert!(path.exists(), "{} is shipped", path.display());
    }
    let shipped = pairs.len();
    let report = read_json(&out.join("report.json"));
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), shipped);
    for row in rows {
        assert_eq!(row["variant"], "tuned");
        assert!(row["config"].as_str().unwrap().ends_with("-tuned"));
    }
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(!md.contains("No tuned config shipped (yet) for:"));
    assert!(
        md.contains("pgrl reproduce --out") && md.contains(" --tuned-only"),
        "the report names the command that made it"
    );
}

#[test]
fn reproduce_with_more_episodes_extends_the_experiments() {
    let tmp = common::tempdir();
    let out = tmp.path().join("r");
    let run = |episodes: &str| {
        pgrl()
            .args([
                "reproduce",
                "-q",
                "--runs",
                "1",
                "--eval-episodes",
                "2",
                "--episodes",
                episodes,
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap()
    };
    assert!(run("3").status.success());
    let first = common::returns_of(&out.join("cartpole-reinforce/run-0"));
    assert_eq!(first.len(), 3);
    assert!(run("5").status.success());
    let extended = common::returns_of(&out.join("cartpole-reinforce/run-0"));
    assert_eq!(extended.len(), 5);
    assert_eq!(
        extended[..3],
        first[..],
        "the first episodes are kept, not retrained"
    );
    let fewer = run("4");
    assert!(
        !fewer.status.success(),
        "fewer episodes than trained is refused"
    );
    assert!(String::from_utf8_lossy(&fewer.stderr).contains("different config"));
}

#[test]
fn reproduce_rejects_conflicting_options() {
    let output = pgrl()
        .args(["reproduce", "--quick", "--episodes", "5"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.starts_with("error:") && stderr.contains("--quick"),
        "{stderr}"
    );
    let tmp = common::tempdir();
    let output = pgrl()
        .args(["reproduce", "--quick", "--configs"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("cat-monsters-reinforce.json") && stderr.lines().count() == 1,
        "{stderr}"
    );
}
