//! Short learning runs (seconds, release build) that must clear real thresholds.

mod common;

use pgrl::config::Config;
use pgrl::experiment::create_experiment;
use pgrl::train::{TrainOptions, run_experiment};

fn train(config_file: &str, overrides: &[&str]) -> pgrl::metrics::Summary {
    let path = format!("{}/configs/{config_file}", env!("CARGO_MANIFEST_DIR"));
    let config = Config::load(path.as_ref())
        .unwrap()
        .with_overrides(&overrides.iter().map(|s| s.to_string()).collect::<Vec<_>>())
        .unwrap();
    let tmp = common::tempdir();
    create_experiment(tmp.path(), &config, false).unwrap();
    let outcome = run_experiment(tmp.path(), &config, &TrainOptions::default()).unwrap();
    assert!(outcome.failures().is_empty());
    outcome.summary.unwrap()
}

fn assert_every_run_above(s: &pgrl::metrics::Summary, bound: f64) {
    for r in &s.runs {
        assert!(
            r.final_mean.unwrap() > bound,
            "run {} final mean {} <= {bound}",
            r.run,
            r.final_mean.unwrap()
        );
    }
}

#[test]
fn cartpole_reinforce_learns_in_300_episodes() {
    // The study's configuration, cut to 300 episodes; a uniform-random policy scores ~22.
    let s = train("cartpole-reinforce.json", &["runs=2", "episodes=300"]);
    eprintln!(
        "CartPole REINFORCE, 300 episodes: final mean {} ± {}",
        s.final_mean.unwrap(),
        s.final_std.unwrap()
    );
    for r in &s.runs {
        assert!(
            r.final_mean.unwrap() > 150.0,
            "run {} final mean {}",
            r.run,
            r.final_mean.unwrap()
        );
    }
}

/// The uniform-random policy on Cat-vs-Monsters with a 200-step cap scores about −82.5
/// (`pgrl eval` of an untrained policy, 1000 episodes); the optimum is what `pgrl solve`
/// prints (≈ 7.68).
const CAT_RANDOM: f64 = -82.5;

#[test]
fn cat_monsters_reinforce_learns_near_the_optimum() {
    // The tuned recipe (γ^t factor, α_θ = 1e-2, entropy bonus 0.3 annealed to 0), cut to
    // 3 runs × 1000 episodes with the annealing over 500. With the study's settings most
    // runs instead settle on "hide in the corner" (≈ −10 with this cap).
    let s = train(
        "tuned/cat-monsters-reinforce.json",
        &["runs=3", "episodes=1000", "entropy_decay_episodes=500"],
    );
    let optimum = pgrl::env::cat_monsters::solve_cat_monsters(1e-12)
        .solution()
        .start_undiscounted_return
        .unwrap();
    let per_run: Vec<f64> = s.runs.iter().map(|r| r.final_mean.unwrap()).collect();
    eprintln!(
        "Cat-vs-Monsters REINFORCE: final mean {} ± {} per run {per_run:?} (random {CAT_RANDOM}, optimum {optimum})",
        s.final_mean.unwrap(),
        s.final_std.unwrap()
    );
    // Measured here: 7.38, 6.24, 8.23 (mean 7.28). The last-100-episode mean of a
    // near-optimal policy still has a standard error of ~0.4 (monster hits cost 8).
    assert_every_run_above(&s, 5.5);
    assert!(
        s.final_mean.unwrap() > 6.8,
        "mean {} vs optimum {optimum}",
        s.final_mean.unwrap()
    );
}

#[test]
fn cat_monsters_actor_critic_learns_near_the_optimum() {
    // The tuned recipe (tabular policy and value, I ← γI factor, α_θ = 3.6e-2 and
    // α_w = 1.0e-2 annealed to 0, entropy bonus 0.107 annealed to 0), cut to 2 runs × 800
    // episodes with the schedules scaled (the entropy over 700 of them).
    let s = train(
        "tuned/cat-monsters-actor-critic.json",
        &[
            "runs=2",
            "episodes=800",
            "entropy_decay_episodes=700",
            "actor_optimizer.lr_decay_episodes=800",
            "critic_optimizer.lr_decay_episodes=800",
        ],
    );
    let per_run: Vec<f64> = s.runs.iter().map(|r| r.final_mean.unwrap()).collect();
    eprintln!(
        "Cat-vs-Monsters actor-critic: final mean {} ± {} per run {per_run:?} (random {CAT_RANDOM})",
        s.final_mean.unwrap(),
        s.final_std.unwrap()
    );
    // Measured here: 7.07, 7.52 (optimum 7.68). With the entropy annealed over 560
    // episodes instead, run 0 hides (−10.08): the recipe needs its exploration phase.
    assert_every_run_above(&s, 5.5);
    assert!(
        s.final_mean.unwrap() > 6.5,
        "mean {}",
        s.final_mean.unwrap()
    );
}

/// CartPole without its velocities needs memory: with the same settings and 30k env steps,
/// recurrent PPO (an LSTM of 32 per network) clears 100 on every run while the memoryless
/// MLP stays below 80 (measured 2026-12-22: 162.55 and 125.73 against 52.78 and 45.44).
#[test]
fn recurrent_ppo_learns_cartpole_without_velocities_where_an_mlp_cannot() {
    let mut c = serde_json::json!({
        "name": "cartpole-novel",
        "env": {"name": "cartpole", "hide_velocity": true},
        "algorithm": "ppo",
        "gamma": 0.98,
        "env_steps": 30000,
        "runs": 2,
        "seed": 0,
        "device": "flex",
        "policy": {"hidden": [32], "activation": "relu",
                   "recurrent": {"kind": "lstm", "hidden": 32}},
        "value": {"hidden": [32], "activation": "relu",
                  "recurrent": {"kind": "lstm", "hidden": 32}},
        "actor_optimizer": {"kind": "adam", "lr": 1e-3, "epsilon": 1e-5,
                            "lr_decay_steps": 30000, "max_grad_norm": 0.5},
        "critic_optimizer": {"kind": "adam", "lr": 1e-3, "epsilon": 1e-5,
                             "lr_decay_steps": 30000, "max_grad_norm": 0.5},
        "n_envs": 8,
        "n_steps": 32,
        "advantage": {"kind": "gae", "lambda": 0.8},
        "epochs": 10,
        "minibatches": 1,
        "normalize": {"observations": true}
    });
    let run = |c: &serde_json::Value| {
        let config = Config::from_value(c.clone()).unwrap();
        let tmp = common::tempdir();
        create_experiment(tmp.path(), &config, false).unwrap();
        let outcome = run_experiment(tmp.path(), &config, &TrainOptions::default()).unwrap();
        assert!(outcome.failures().is_empty());
        outcome.summary.unwrap()
    };
    let recurrent = run(&c);
    assert_every_run_above(&recurrent, 100.0);
    for net in ["policy", "value"] {
        c[net].as_object_mut().unwrap().remove("recurrent");
    }
    let mlp = run(&c);
    for r in &mlp.runs {
        assert!(
            r.final_mean.unwrap() < 80.0,
            "the MLP run {} reached {:?}",
            r.run,
            r.final_mean
        );
    }
}
