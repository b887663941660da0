//! Cohorts (R runs trained together as one Burn program) against training each run alone (a
//! cohort of one): the same returns and the same weights bit for bit where the stacked
//! computation is exact (one-step actor-critic on both devices, REINFORCE on ndarray, with
//! and without an entropy bonus), to float rounding for REINFORCE on flex; no coupling
//! between runs (learning rates, episode targets); exact resume in both modes and across
//! them.

mod common;
use common::{run_returns, train_batched, train_options, weight_bits};
use common::{saved_weights, write_config};
use pgrl::config::Config;
use pgrl::experiment::create_experiment;
use pgrl::train::{TrainOptions, run_experiment, run_experiments};
use serde_json::json;
use std::path::PathBuf;

/// A small config of the shipped shapes' kind (hidden layers shrunk where it does not matter).
fn config(env: &str, algorithm: &str, device: &str, hidden: usize, episodes: usize) -> Config {
    Config::from_value(json!({
        "name": format!("{env}-{algorithm}-{device}"),
        "env": {"name": env, "max_episode_steps": 120},
        "algorithm": algorithm,
        "gamma": 0.97,
        "episodes": episodes,
        "runs": 3,
        "seed": 5,
        "device": device,
        "policy": {"hidden": [hidden]},
        "value": {"hidden": [hidden]},
        "actor_optimizer": {"kind": "adam", "lr": 3e-3},
        "critic_optimizer": {"kind": "adam", "lr": 1e-2},
        "checkpoint_every": 4
    }))
    .unwrap()
}

#[test]
fn batched_runs_are_bit_identical_to_runs_alone() {
    let tmp = common::tempdir();
    for c in [
        config("cartpole", "actor-critic", "flex", 256, 10),
        config("acrobot", "actor-critic", "ndarray", 32, 2),
        config("cat-monsters", "actor-critic", "flex", 32, 6),
        config("cat-monsters", "reinforce", "ndarray", 32, 16),
        config("cartpole", "reinforce", "ndarray", 256, 16),
        config("acrobot", "actor-critic", "flex", 32, 2)
            .with_overrides(&["entropy_coef=0.01".into()])
            .unwrap(),
        config("cat-monsters", "reinforce", "ndarray", 32, 12)
            .with_overrides(&["entropy_coef=0.3".into(), "entropy_decay_episodes=8".into()])
            .unwrap(),
        config("cat-monsters", "actor-critic", "ndarray", 32, 6)
            .with_overrides(&["entropy_coef=0.3".into()])
            .unwrap(),
        // Linear (tabular on one-hot cells) policy and value: one stacked layer each.
        config("cat-monsters", "actor-critic", "flex", 32, 6)
            .with_overrides(&["policy.hidden=[]".into(), "value.hidden=[]".into()])
            .unwrap(),
    ] {
        let (a, b) = (tmp.path().join("batched"), tmp.path().join("alone"));
        assert_eq!(
            train_batched(&a, &c, true),
            train_batched(&b, &c, false),
            "{}",
            c.name
        );
        for k in 0..c.runs {
            assert_eq!(
                weight_bits(&a, k),
                weight_bits(&b, k),
                "{} run {k}: weights",
                c.name
            );
        }
    }
}

/// Learning-rate annealing follows each run's own episode count in both modes: batched
/// equals alone bit for bit, and once the rates reach 0 the weights stop moving.
#[test]
fn learning_rate_schedules_apply_in_both_modes() {
    let tmp = common::tempdir();
    for algorithm in ["actor-critic", "reinforce"] {
        let c = config("cat-monsters", algorithm, "ndarray", 16, 6)
            .with_overrides(&[
                "actor_optimizer.lr_decay_episodes=3".into(),
                "critic_optimizer.lr_decay_episodes=3".into(),
            ])
            .unwrap();
        let (a, b) = (tmp.path().join("batched"), tmp.path().join("alone"));
        assert_eq!(
            train_batched(&a, &c, true),
            train_batched(&b, &c, false),
            "{algorithm}"
        );
        let short = Config {
            episodes: Some(3),
            ..c.clone()
        };
        let s = tmp.path().join("short");
        train_batched(&s, &short, false);
        for k in 0..c.runs {
            assert_eq!(
                weight_bits(&a, k),
                weight_bits(&b, k),
                "{algorithm} run {k}: weights"
            );
            assert_eq!(
                weight_bits(&a, k),
                weight_bits(&s, k),
                "{algorithm} run {k}: lr 0 after 3"
            );
        }
    }
}

/// On flex, a batched REINFORCE update pads the episodes and flex's matmul rounds some
/// rows differently for another row count: the runs agree to rounding, not bit for bit.
#[test]
fn batched_reinforce_on_flex_matches_to_rounding() {
    let tmp = common::tempdir();
    let c = config("cartpole", "reinforce", "flex", 256, 6);
    let (a, b) = (tmp.path().join("batched"), tmp.path().join("alone"));
    assert_eq!(
        train_batched(&a, &c, true),
        train_batched(&b, &c, false),
        "same episodes"
    );
    for k in 0..c.runs {
        for (x, y) in saved_weights(&a, k).iter().zip(saved_weights(&b, k)) {
            for (x, y) in x.iter().zip(y) {
                assert!(
                    (x - y).abs() <= 1e-6 * x.abs().max(1.0),
                    "run {k}: {x} vs {y}"
                );
            }
        }
    }
}

/// Three experiments of one shape in one batch: changing one's learning rate or episode
/// count changes nothing in the others, and each equals its experiment trained alone.
#[test]
fn runs_in_a_batch_do_not_couple() {
    let tmp = common::tempdir();
    for base in [
        config("cartpole", "actor-critic", "flex", 64, 8),
        config("cat-monsters", "reinforce", "ndarray", 32, 12),
    ] {
        let variant = |i: usize, lr: f64, episodes: usize| {
            let mut c = base.clone();
            c.name = format!("{}-{i}", base.name);
            c.runs = 1;
            c.seed = 40 + i as u64;
            c.episodes = Some(episodes);
            c.actor_optimizer.lr = lr;
            c.batched = Some(true);
            c
        };
        let train_all = |tag: &str, configs: Vec<Config>| -> Vec<Vec<Vec<f64>>> {
            let experiments: Vec<(Config, PathBuf)> = configs
                .into_iter()
                .map(|c| {
                    let dir = tmp.path().join(format!("{tag}-{}", c.name));
                    create_experiment(&dir, &c, true).unwrap();
                    (c, dir)
                })
                .collect();
            let outcomes = run_experiments(&experiments, &train_options(1)).unwrap();
            assert!(outcomes.iter().all(|o| o.failures().is_empty()));
            experiments.iter().map(|(_, d)| run_returns(d, 1)).collect()
        };
        let e = base.episodes.unwrap();
        let first = train_all(
            "a",
            vec![
                variant(0, 3e-3, e),
                variant(1, 1e-3, e),
                variant(2, 2e-3, e / 2),
            ],
        );
        let second = train_all(
            "b",
            vec![
                variant(0, 3e-3, e),
                variant(1, 3e-2, e * 2),
                variant(2, 2e-3, e / 2),
            ],
        );
        assert_eq!(
            first[0], second[0],
            "{}: run 0 moved with run 1's lr",
            base.name
        );
        assert_eq!(
            first[2], second[2],
            "{}: run 2 moved with run 1's lr",
            base.name
        );
        assert_ne!(
            first[1], second[1],
            "{}: run 1's lr should matter",
            base.name
        );
        assert_eq!(first[2][0].len(), e / 2, "a run stops at its own target");
        let alone = tmp.path().join("alone");
        let mut c = variant(2, 2e-3, e / 2);
        c.batched = Some(false);
        create_experiment(&alone, &c, true).unwrap();
        run_experiment(&alone, &c, &train_options(1)).unwrap();
        assert_eq!(
            run_returns(&alone, 1),
            first[2],
            "{}: batched run vs alone",
            base.name
        );
    }
}

/// Training 12 episodes straight, or 6 then resuming to 12 — batched both times, or
/// batched then alone, or alone then batched — gives the same returns and weights.
#[test]
fn resume_is_exact_in_and_across_modes() {
    let tmp = common::tempdir();
    for c in [
        config("cartpole", "actor-critic", "flex", 64, 12),
        config("cat-monsters", "reinforce", "ndarray", 32, 12),
    ] {
        let straight = tmp.path().join("straight");
        let expected = train_batched(&straight, &c, true);
        for (first, then) in [(true, true), (true, false), (false, true)] {
            let dir = tmp.path().join(format!("{first}-{then}"));
            let mut part = c.clone();
            part.batched = Some(first);
            create_experiment(&dir, &part, true).unwrap();
            let half = TrainOptions {
                target: Some(pgrl::config::Budget::Episodes(6)),
                ..train_options(1)
            };
            run_experiment(&dir, &part, &half).unwrap();
            part.batched = Some(then);
            run_experiment(&dir, &part, &train_options(1)).unwrap();
            assert_eq!(
                run_returns(&dir, c.runs),
                expected,
                "{} {first}->{then}",
                c.name
            );
            for k in 0..c.runs {
                assert_eq!(
                    weight_bits(&dir, k),
                    weight_bits(&straight, k),
                    "{} {first}->{then} run {k}",
                    c.name
                );
            }
        }
    }
}

/// Ctrl-C during a batched run: every run of the batch stops after its current episode
/// with a checkpoint, and `pgrl resume` (batched again) continues each one exactly.
#[test]
fn batched_resume_after_sigint_is_exact() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("actor-critic");
    c["episodes"] = 400.into();
    c["runs"] = 3.into();
    // The first checkpoint after 20 episodes is the marker that every run is under way.
    c["checkpoint_every"] = 20.into();
    c["batched"] = true.into();
    let cfg = write_config(tmp.path(), "c.json", &c);
    common::stop_resume_matches(tmp.path(), &cfg, 3, 20, "-INT", &[], "1");
}
