//! Short learning runs (seconds, release build) that must clear real thresholds.

use pgrl::config::Config;
use pgrl::solve::solve_cat_monsters;
use pgrl::train::{TrainOptions, create_experiment, run_experiment};

fn train(config_file: &str, overrides: &[&str]) -> pgrl::metrics::Summary {
    let path = format!("{}/configs/{config_file}", env!("CARGO_MANIFEST_DIR"));
    let config = Config::load(path.as_ref())
        .unwrap()
        .with_overrides(&overrides.iter().map(|s| s.to_string()).collect::<Vec<_>>())
        .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    create_experiment(tmp.path(), &config, false).unwrap();
    let outcome = run_experiment(tmp.path(), &config, &TrainOptions::default()).unwrap();
    assert!(outcome.failures().is_empty());
    outcome.summary.unwrap()
}

#[test]
fn cartpole_reinforce_learns_in_300_episodes() {
    // The study's configuration, cut to 300 episodes; a uniform-random policy scores ~22.
    let s = train("cartpole-reinforce.json", &["runs=2", "episodes=300"]);
    eprintln!("CartPole REINFORCE, 300 episodes: final mean {} ± {}", s.final_mean, s.final_std);
    for r in &s.runs {
        assert!(r.final_mean > 150.0, "run {} final mean {}", r.run, r.final_mean);
    }
}
