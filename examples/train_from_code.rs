//! Training from Rust code instead of the command line: a config built in code, an
//! experiment directory made for it, its runs trained (two at a time, each a worker thread
//! of this process), and the summary read back — what `pgrl train` does, through the
//! library's front page (`pgrl::Config`, `pgrl::create_experiment`, `pgrl::train`).
//!
//! ```sh
//! cargo run --release --example train_from_code
//! ```

use serde_json::json;
use std::path::Path;

fn main() -> anyhow::Result<()> {
    // Any config file's JSON: here REINFORCE with baseline on CartPole, 4 envs per run.
    let config = pgrl::Config::from_value(json!({
        "name": "cartpole-reinforce-from-code",
        "env": {"name": "cartpole"},
        "algorithm": "reinforce",
        "gamma": 0.99,
        "episodes": 400,
        "runs": 2,
        "n_envs": 4,
        "policy": {"hidden": [32], "activation": "tanh"},
        "value": {"hidden": [32], "activation": "tanh"},
        "actor_optimizer": {"kind": "adam", "lr": 2e-3},
        "critic_optimizer": {"kind": "adam", "lr": 5e-3}
    }))?;
    let dir = Path::new("checkpoints/cartpole-reinforce-from-code");
    // `true`: start over if the directory already holds this experiment.
    pgrl::create_experiment(dir, &config, true)?;
    let options = pgrl::TrainOptions {
        jobs: 2,
        quiet: false,
        ..pgrl::TrainOptions::default()
    };
    let outcome = pgrl::train(dir, &config, &options)?;
    for failure in outcome.failures() {
        eprintln!("{}", failure.describe());
    }
    let summary = outcome.summary.expect("the runs trained");
    println!(
        "{}: final mean {:.2} over {} runs (last 100 episodes of each), files in {}",
        summary.name,
        summary.final_mean.unwrap_or(f64::NAN),
        summary.runs.len(),
        dir.display()
    );
    Ok(())
}
