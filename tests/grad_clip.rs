//! `max_grad_norm` (global gradient-norm clipping, per optimiser) in whole training runs: a
//! tiny bound trains, bounds each SGD update by lr·c and changes the results; runs trained
//! together in one cohort (with different bounds, or none) equal the runs alone bit for bit;
//! resume stays exact, in process and after SIGINT.

mod common;
use common::{returns_of, saved_weights};
use common::{run_returns, train_batched, train_options, weight_bits};
use pgrl::algo::Agent;
use pgrl::config::Config;
use pgrl::experiment::create_experiment;
use pgrl::train::{TrainOptions, run_experiment, run_experiments};
use serde_json::json;
use std::path::{Path, PathBuf};

fn config(env: &str, algorithm: &str, device: &str, episodes: usize, kind: &str) -> Config {
    Config::from_value(json!({
        "name": format!("{env}-{algorithm}-{device}"),
        "env": {"name": env, "max_episode_steps": 120},
        "algorithm": algorithm,
        "gamma": 0.97,
        "episodes": episodes,
        "runs": 3,
        "seed": 5,
        "device": device,
        "policy": {"hidden": [32]},
        "value": {"hidden": [32]},
        "actor_optimizer": {"kind": kind, "lr": 3e-3},
        "critic_optimizer": {"kind": kind, "lr": 1e-2},
        "checkpoint_every": 4
    }))
    .unwrap()
}

fn clipped(c: &Config, actor: f64, critic: f64) -> Config {
    c.with_overrides(&[
        format!("actor_optimizer.max_grad_norm={actor}"),
        format!("critic_optimizer.max_grad_norm={critic}"),
    ])
    .unwrap()
}

/// One run's diagnostic `name` per episode.
fn diagnostic(dir: &Path, run: usize, name: &str) -> Vec<f64> {
    let m = common::read_json(&dir.join(format!("run-{run}/metrics.json")));
    serde_json::from_value(m[name].clone()).unwrap()
}

/// The L2 distance between a network's saved parameters and its initial ones, for the
/// policy and the value network, each less the most that rounding each new parameter to
/// f32 can add (half an ulp per entry, in L2): a lower bound on the exact step's norm.
fn moved(config: &Config, dir: &Path, run: usize) -> (f64, f64) {
    let env = config.env.make().unwrap();
    let seed = config.run_seed(run).unwrap();
    let agent = Agent::for_env(config, env.as_ref(), seed).unwrap();
    let mut initial = Vec::new();
    for mlp in [&agent.policy.mlp, &agent.value.mlp] {
        for l in &mlp.layers {
            initial.push(pgrl::algo::to_host(l.weight.val()));
            initial.push(pgrl::algo::to_host(l.bias.as_ref().unwrap().val()));
        }
    }
    // As `saved_weights` lists them: a Gaussian's log σ vector last (empty here).
    initial.push(agent.policy.log_std_host());
    let policy_tensors = 2 * agent.policy.mlp.layers.len();
    let after = saved_weights(dir, run);
    let half_ulp = |x: f32| f64::from((f32::from_bits(x.abs().to_bits() + 1) - x.abs()) / 2.0);
    let distance = |range: std::ops::Range<usize>| {
        let (mut moved, mut rounding) = (0.0, 0.0);
        for i in range {
            for (a, b) in initial[i].iter().zip(&after[i]) {
                moved += (f64::from(*a) - f64::from(*b)).powi(2);
                rounding += half_ulp(*b).powi(2);
            }
        }
        moved.sqrt() - rounding.sqrt()
    };
    (
        distance(0..policy_tensors),
        distance(policy_tensors..after.len()),
    )
}

/// REINFORCE with SGD takes one step per network per episode: after one episode under a
/// tiny bound c, each network has moved by at most lr·c (its gradient norm, reported before
/// clipping, was far above c), where without the bound it moves by far more. Over more
/// episodes the clipped runs train without failing and differ from the unclipped ones.
#[test]
fn a_tiny_bound_trains_and_bounds_each_sgd_step() {
    let tmp = common::tempdir();
    let (actor_c, critic_c) = (1e-3, 2e-3);
    let base = config("cat-monsters", "reinforce", "ndarray", 1, "sgd");
    let tight = clipped(&base, actor_c, critic_c);
    let (a, b) = (tmp.path().join("tight"), tmp.path().join("free"));
    train_batched(&a, &tight, true);
    train_batched(&b, &base, true);
    for run in 0..tight.runs {
        let (policy, value) = moved(&tight, &a, run);
        let (lr_a, lr_c) = (tight.actor_optimizer.lr, tight.critic_optimizer.lr);
        assert!(
            policy <= lr_a * actor_c * (1.0 + 1e-6),
            "run {run}: {policy}"
        );
        assert!(
            value <= lr_c * critic_c * (1.0 + 1e-6),
            "run {run}: {value}"
        );
        assert!(policy > 0.5 * lr_a * actor_c, "run {run}: the policy moved");
        assert!(diagnostic(&a, run, "actor_grad_norm")[0] > 10.0 * actor_c);
        assert!(diagnostic(&a, run, "critic_grad_norm")[0] > 10.0 * critic_c);
        assert_eq!(
            diagnostic(&a, run, "actor_grad_norm"),
            diagnostic(&b, run, "actor_grad_norm"),
            "the diagnostic is the norm before clipping"
        );
        let (free_policy, free_value) = moved(&base, &b, run);
        assert!(free_policy > 10.0 * policy && free_value > 10.0 * value);
    }
    for algorithm in ["reinforce", "actor-critic"] {
        let base = config("cat-monsters", algorithm, "flex", 8, "adam");
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let clipped_returns = train_batched(&a, &clipped(&base, 1e-3, 1e-3), true);
        assert!(clipped_returns.iter().all(|r| r.len() == 8));
        assert_ne!(
            clipped_returns,
            train_batched(&b, &base, true),
            "{algorithm}"
        );
    }
}

/// Clipping is per run: batched runs equal the runs alone bit for bit (returns and
/// weights), on both devices and for both algorithms, and so do experiments with different
/// bounds (one without) trained in one cohort.
#[test]
fn batched_runs_with_clipping_are_bit_identical_to_runs_alone() {
    let tmp = common::tempdir();
    for c in [
        clipped(
            &config("cartpole", "actor-critic", "flex", 8, "adam"),
            0.05,
            0.5,
        ),
        clipped(
            &config("acrobot", "actor-critic", "ndarray", 2, "sgd"),
            0.1,
            1.0,
        ),
        clipped(
            &config("cat-monsters", "reinforce", "ndarray", 12, "adam"),
            0.2,
            0.2,
        ),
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
    let base = config("cartpole", "actor-critic", "flex", 8, "adam");
    let variant = |i: usize, bound: Option<f64>, batched: bool| {
        let mut c = match bound {
            Some(b) => clipped(&base, b, b),
            None => base.clone(),
        };
        c.name = format!("v{i}");
        c.runs = 1;
        c.seed = 40 + i as u64;
        c.batched = Some(batched);
        c
    };
    let bounds = [Some(0.05), None, Some(0.5)];
    let experiments: Vec<(Config, PathBuf)> = bounds
        .iter()
        .enumerate()
        .map(|(i, &bound)| {
            let c = variant(i, bound, true);
            let dir = tmp.path().join(format!("together-{i}"));
            create_experiment(&dir, &c, true).unwrap();
            (c, dir)
        })
        .collect();
    let outcomes = run_experiments(&experiments, &train_options(1)).unwrap();
    assert!(outcomes.iter().all(|o| o.failures().is_empty()));
    for (i, &bound) in bounds.iter().enumerate() {
        let alone = tmp.path().join(format!("alone-{i}"));
        let c = variant(i, bound, false);
        create_experiment(&alone, &c, true).unwrap();
        run_experiment(&alone, &c, &train_options(1)).unwrap();
        let together = &experiments[i].1;
        assert_eq!(
            run_returns(&alone, 1),
            run_returns(together, 1),
            "bound {bound:?}"
        );
        assert_eq!(
            weight_bits(&alone, 0),
            weight_bits(together, 0),
            "bound {bound:?}"
        );
    }
}

/// Training 12 episodes straight, or 6 then resuming to 12 (batched, or alone), gives the
/// same returns and weights with clipping on.
#[test]
fn resume_with_clipping_is_exact() {
    let tmp = common::tempdir();
    for c in [
        clipped(
            &config("cartpole", "actor-critic", "flex", 12, "adam"),
            0.05,
            0.5,
        ),
        clipped(
            &config("cat-monsters", "reinforce", "ndarray", 12, "sgd"),
            0.1,
            0.1,
        ),
    ] {
        let straight = tmp.path().join("straight");
        let expected = train_batched(&straight, &c, true);
        for batched in [true, false] {
            let dir = tmp.path().join(format!("split-{batched}"));
            let mut part = c.clone();
            part.batched = Some(batched);
            create_experiment(&dir, &part, true).unwrap();
            let half = TrainOptions {
                target: Some(pgrl::config::Budget::Episodes(6)),
                ..train_options(1)
            };
            run_experiment(&dir, &part, &half).unwrap();
            assert_eq!(returns_of(&dir.join("run-0")).len(), 6);
            run_experiment(&dir, &part, &train_options(1)).unwrap();
            assert_eq!(run_returns(&dir, c.runs), expected, "{} {batched}", c.name);
            for k in 0..c.runs {
                assert_eq!(
                    weight_bits(&dir, k),
                    weight_bits(&straight, k),
                    "{} run {k}",
                    c.name
                );
            }
        }
    }
}

/// `pgrl train --set ...max_grad_norm=...`, stopped by Ctrl-C once every run has a
/// checkpoint, then `pgrl resume`: the same returns and weights as training straight.
#[test]
fn resume_after_sigint_with_clipping_is_exact() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("actor-critic");
    c["episodes"] = 300.into();
    c["checkpoint_every"] = 20.into();
    let cfg = common::write_config(tmp.path(), "c.json", &c);
    let sets = [
        "--set",
        "actor_optimizer.max_grad_norm=0.05",
        "--set",
        "critic_optimizer.max_grad_norm=0.5",
    ];
    common::stop_resume_matches(tmp.path(), &cfg, 2, 20, "-INT", &sets, "1");
}
