//! Actor-critic with eligibility traces (Sutton & Barto §13.6, `actor-critic-traces`):
//! λ = 0 is one-step actor-critic, the traces change the update when λ > 0, runs in a
//! cohort equal runs alone, and resume is exact.

mod common;
use common::{saved_weights, train_batched};
use pgrl::config::Config;
use serde_json::json;

fn config(algorithm: &str, lambdas: Option<(f64, f64)>, episodes: usize) -> Config {
    let mut c = json!({
        "name": "traces",
        "env": {"name": "cartpole"},
        "algorithm": algorithm,
        "gamma": 0.97,
        "episodes": episodes,
        "runs": 3,
        "seed": 4,
        "policy": {"hidden": [16]},
        "value": {"hidden": [16]},
        "actor_optimizer": {"kind": "sgd", "lr": 3e-3},
        "critic_optimizer": {"kind": "sgd", "lr": 3e-3},
        "checkpoint_every": 2
    });
    if let Some((a, w)) = lambdas {
        c["traces"] = json!({"lambda_actor": a, "lambda_critic": w});
    }
    Config::from_value(c).unwrap()
}

fn max_relative_gap(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1e-3))
        .fold(0.0, f32::max)
}

/// λ = 0 is one-step actor-critic without its entropy bonus (to rounding), with one env per
/// run and with several: each env's trace is its own gradient's, so the step is the sum of
/// the envs' one-step updates.
#[test]
fn traces_with_lambda_zero_are_one_step_actor_critic() {
    let tmp = common::tempdir();
    for n_envs in [1, 4] {
        let (a, b, c) = (
            tmp.path().join(format!("traces0-{n_envs}")),
            tmp.path().join(format!("ac-{n_envs}")),
            tmp.path().join(format!("traces-{n_envs}")),
        );
        let with_envs = |mut config: Config| {
            config.n_envs = n_envs;
            config
        };
        let zero = train_batched(
            &a,
            &with_envs(config("actor-critic-traces", Some((0.0, 0.0)), 3 * n_envs)),
            false,
        );
        let plain = train_batched(
            &b,
            &with_envs(config("actor-critic", None, 3 * n_envs)),
            false,
        );
        train_batched(
            &c,
            &with_envs(config("actor-critic-traces", Some((0.9, 0.8)), 3 * n_envs)),
            false,
        );
        assert_eq!(
            zero, plain,
            "{n_envs} envs: the same episodes (rounding never flips an action here)"
        );
        for run in 0..3 {
            let gap = max_relative_gap(&saved_weights(&a, run), &saved_weights(&b, run));
            assert!(
                gap < 1e-4,
                "{n_envs} envs, run {run}: λ = 0 differs from actor-critic by {gap}"
            );
            let gap = max_relative_gap(&saved_weights(&c, run), &saved_weights(&b, run));
            assert!(
                gap > 1e-3,
                "{n_envs} envs, run {run}: λ = 0.9 should change the update ({gap})"
            );
        }
    }
}

#[test]
fn trace_runs_in_a_cohort_are_bit_identical_to_runs_alone_and_resume_exactly() {
    let tmp = common::tempdir();
    let cfg = config("actor-critic-traces", Some((0.8, 0.9)), 6);
    let batched = train_batched(&tmp.path().join("b"), &cfg, true);
    let alone = train_batched(&tmp.path().join("a"), &cfg, false);
    assert_eq!(batched, alone);
    for run in 0..3 {
        assert_eq!(
            common::weight_bits(&tmp.path().join("b"), run),
            common::weight_bits(&tmp.path().join("a"), run)
        );
    }
    // Resume: 3 episodes, then 3 more, equals 6 straight.
    let dir = tmp.path().join("r");
    let path = common::write_config(tmp.path(), "c.json", &cfg.to_value());
    common::train_ok(&path, &dir, &["--episodes", "3"]);
    common::pgrl()
        .args(["resume", "-q", "--episodes", "6"])
        .arg(&dir)
        .assert()
        .success();
    assert_eq!(common::run_returns(&dir, 3), alone);
}

#[test]
fn trace_settings_are_checked() {
    let bad = |c: serde_json::Value, needle: &str| {
        let err = format!("{:#}", Config::from_value(c).unwrap_err());
        assert!(err.contains(needle), "{err:?} should mention {needle:?}");
    };
    let base = config("actor-critic-traces", Some((0.5, 0.5)), 3).to_value();
    let mut c = base.clone();
    c.as_object_mut().unwrap().remove("traces");
    bad(c, "traces: actor-critic-traces needs");
    let mut c = base.clone();
    c["traces"]["lambda_actor"] = 1.5.into();
    bad(c, "traces.lambda_actor");
    let mut c = base.clone();
    c["entropy_coef"] = 0.1.into();
    bad(c, "entropy_coef");
    let mut c = base;
    c["algorithm"] = "actor-critic".into();
    bad(c, "traces: only for");
}
