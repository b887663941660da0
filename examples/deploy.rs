//! A trained policy in your own program: load a run's checkpoint with `pgrl::Policy` and
//! play an episode with it, taking the actions `pgrl eval --greedy` takes, bit for bit.
//!
//! ```sh
//! cargo run --release --example deploy                      # the shipped CartPole PPO policy
//! cargo run --release --example deploy -- checkpoints/cartpole-ppo 3   # run 3 of your own
//! ```
//!
//! The shipped policy (`assets/policies/cartpole-ppo`) is run 0 of
//! `configs/tuned/cartpole-ppo.json`, trained for its full budget. The same policy as an
//! ONNX file, for a runtime outside Rust: `pgrl export assets/policies/cartpole-ppo --out
//! cartpole.onnx` (docs/experiments.md, "Deploying a policy").

use pgrl::Policy;
use pgrl::env::Action;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/assets/policies/cartpole-ppo").into()
    });
    let run = args.next().map(|k| k.parse()).transpose()?;
    let policy = Policy::load_run(&dir, run)?;
    println!(
        "{} run {}: {} on {} ({} episodes of training)",
        policy.config().name,
        policy.run(),
        policy.config().algorithm.as_str(),
        policy.config().env.title(),
        policy.trained_episodes()
    );

    // One episode: the env as the policy meets it (its own observations; the policy
    // applies the run's observation scale and normalisation itself).
    let mut env = policy.make_env()?;
    let mut rng = pgrl::rng::stream(0, 0);
    let mut observation = env.reset(&mut rng)?;
    let (mut total, mut steps) = (0.0, 0usize);
    loop {
        let action = policy.act(&observation)?;
        let step = env.act(&action)?;
        total += step.reward;
        steps += 1;
        observation = step.observation;
        if step.terminated || step.truncated {
            break;
        }
    }
    println!("one greedy episode: return {total} in {steps} steps");

    // What one action costs.
    let calls = 20_000;
    let start = Instant::now();
    let mut last = Action::Discrete(0);
    for _ in 0..calls {
        last = policy.act(&observation)?;
    }
    let per_call = start.elapsed().as_secs_f64() / calls as f64;
    println!(
        "Policy::act: {:.1} µs per observation (mean of {calls} calls; last action {last:?})",
        per_call * 1e6
    );
    Ok(())
}
