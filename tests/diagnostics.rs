//! Per-episode diagnostics (entropy, losses, |δ|, gradient norms, rates): the same bits at
//! any number of jobs and after a resume, in metrics.json, progress.csv and the TensorBoard
//! event file alike, with values that mean what their names say.

mod common;
use common::{read_json, write_config};
use pgrl::diagnostics::{COMMON, NAMES};
use serde_json::Value;
use std::path::Path;

fn series(run_dir: &Path, name: &str) -> Vec<f64> {
    serde_json::from_value(read_json(&run_dir.join("metrics.json"))[name].clone()).unwrap()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn config(algorithm: &str, tmp: &Path) -> std::path::PathBuf {
    let mut c = common::tiny_config(algorithm);
    c["runs"] = 3.into();
    c["episodes"] = 24.into();
    c["entropy_coef"] = 0.05.into();
    c["entropy_decay_episodes"] = 20.into();
    c["actor_optimizer"]["lr_decay_episodes"] = 30.into();
    write_config(tmp, &format!("{algorithm}.json"), &c)
}

#[test]
fn diagnostics_are_the_same_at_any_jobs_and_after_resume() {
    let tmp = common::tempdir();
    for algorithm in ["actor-critic", "reinforce"] {
        let cfg = config(algorithm, tmp.path());
        let one = tmp.path().join(format!("{algorithm}-1"));
        let two = tmp.path().join(format!("{algorithm}-2"));
        let split = tmp.path().join(format!("{algorithm}-split"));
        common::train_ok(&cfg, &one, &["--jobs", "1"]);
        common::train_ok(&cfg, &two, &["--jobs", "2"]);
        common::train_ok(&cfg, &split, &["--jobs", "2", "--episodes", "9"]);
        common::pgrl()
            .args(["resume", "-q", "--episodes", "24"])
            .arg(&split)
            .assert()
            .success();
        for k in 0..3 {
            let run = format!("run-{k}");
            for name in &NAMES[..COMMON] {
                let a = series(&one.join(&run), name);
                assert_eq!(a.len(), 24, "{algorithm} {run} {name}");
                assert_eq!(
                    bits(&a),
                    bits(&series(&two.join(&run), name)),
                    "{algorithm} {run} {name}: jobs"
                );
                assert_eq!(
                    bits(&a),
                    bits(&series(&split.join(&run), name)),
                    "{algorithm} {run} {name}: resume"
                );
            }
            // What the names say.
            let m = read_json(&one.join(&run).join("metrics.json"));
            let get = |n: &str| -> Vec<f64> { serde_json::from_value(m[n].clone()).unwrap() };
            let max_entropy = (4f64).ln();
            assert!(
                get("entropy")
                    .iter()
                    .all(|&h| h > 0.0 && h <= max_entropy + 1e-6)
            );
            assert!(get("critic_loss").iter().all(|&l| l >= 0.0));
            assert!(get("abs_td_error").iter().all(|&d| d >= 0.0));
            assert!(get("actor_grad_norm").iter().all(|&g| g > 0.0));
            assert!(get("critic_grad_norm").iter().all(|&g| g > 0.0));
            let (lr, coef) = (get("actor_lr"), get("entropy_coef"));
            for e in 0..24 {
                assert!(
                    (lr[e] - 3e-3 * (1.0 - e as f64 / 30.0)).abs() < 1e-15,
                    "lr at {e}"
                );
                let want = 0.05 * (1.0 - e as f64 / 20.0).max(0.0);
                assert!((coef[e] - want).abs() < 1e-15, "entropy_coef at {e}");
            }
            assert!(get("critic_lr").iter().all(|&r| r == 1e-2));
        }
        let summary = read_json(&one.join("summary.json"));
        for name in &NAMES[..COMMON] {
            assert_eq!(
                summary["diagnostics"][name]["mean"]
                    .as_array()
                    .unwrap()
                    .len(),
                24
            );
        }
    }
}

#[test]
fn progress_csv_and_tensorboard_hold_the_metrics() {
    let tmp = common::tempdir();
    let cfg = config("actor-critic", tmp.path());
    let out = tmp.path().join("e");
    common::train_ok(&cfg, &out, &[]);
    let run = out.join("run-1");
    let metrics = read_json(&run.join("metrics.json"));
    let column =
        |v: &Value, name: &str| -> Vec<f64> { serde_json::from_value(v[name].clone()).unwrap() };

    let csv = std::fs::read_to_string(run.join("progress.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let mut expected = vec!["episode", "env_steps", "return", "length"];
    expected.extend(&NAMES[..COMMON]);
    assert_eq!(header, expected);
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 24);
    let lengths = column(&metrics, "lengths");
    let mut steps = 0.0;
    for (e, row) in rows.iter().enumerate() {
        steps += lengths[e];
        assert_eq!(row[0], (e + 1) as f64);
        assert_eq!(row[1], steps);
        assert_eq!(row[2].to_bits(), column(&metrics, "returns")[e].to_bits());
        assert_eq!(row[3], lengths[e]);
        for (i, name) in NAMES[..COMMON].iter().enumerate() {
            assert_eq!(
                row[4 + i].to_bits(),
                column(&metrics, name)[e].to_bits(),
                "{name} at {e}"
            );
        }
    }

    // The event file, through pgrl's own reader (CRCs checked): every scalar, as f32.
    let bytes = std::fs::read(run.join("events.out.tfevents.pgrl")).unwrap();
    let scalars = pgrl::tensorboard::read_scalars(&bytes).unwrap();
    assert_eq!(scalars.len(), 24 * (2 + COMMON));
    let mut tags = vec![
        ("episode/return".to_string(), "returns"),
        ("episode/length".to_string(), "lengths"),
    ];
    tags.extend(NAMES[..COMMON].iter().map(|n| (format!("train/{n}"), *n)));
    for (tag, name) in tags {
        let values: Vec<(i64, f32)> = scalars
            .iter()
            .filter(|s| s.tag == tag)
            .map(|s| (s.step, s.value))
            .collect();
        let want: Vec<(i64, f32)> = column(&metrics, name)
            .iter()
            .enumerate()
            .map(|(e, v)| (e as i64 + 1, *v as f32))
            .collect();
        assert_eq!(values, want, "{tag}");
    }
}
