//! `pgrl render DIR`: an animated GIF of a run's saved policy playing episodes (the frames
//! are `animation::episode_frames`').

use crate::animation::{Recording, episode_frames};
use crate::error::Refused;
use crate::eval::load_agent_for;
use crate::experiment::{load_experiment_config, run_dir};
use crate::render::{DEFAULT_MAX_FRAMES, default_size, write_gif};
use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;

/// Episodes a GIF may hold.
const MAX_EPISODES: usize = 100;

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Experiment directory (trained by `pgrl train`).
    pub dir: PathBuf,
    /// The run whose saved policy plays.
    #[arg(long, default_value_t = 0)]
    pub run: usize,
    /// Episodes to play, one after the other.
    #[arg(long, default_value_t = 1)]
    pub episodes: usize,
    /// Act greedily (the arg-max; a Gaussian policy's mean) instead of sampling from π.
    #[arg(long)]
    pub greedy: bool,
    /// Seed of the episodes' initial states and action draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The GIF to write.
    #[arg(long)]
    pub out: PathBuf,
    /// At most this many frames per episode: longer episodes keep every k-th step (and
    /// the last), shown k times as long, so the animation keeps real time.
    #[arg(long, default_value_t = DEFAULT_MAX_FRAMES)]
    pub max_frames: usize,
}

pub fn run(args: RenderArgs) -> Result<i32> {
    if args.episodes == 0 || args.episodes > MAX_EPISODES {
        return Err(Refused(format!("--episodes: must be in 1..={MAX_EPISODES}")).into());
    }
    if args.max_frames == 0 {
        return Err(Refused("--max-frames: must be at least 1".into()).into());
    }
    if args.out.extension().is_none_or(|e| e != "gif") {
        return Err(Refused(format!("--out: {} must end in .gif", args.out.display())).into());
    }
    let config = load_experiment_config(&args.dir)?;
    if args.run >= config.runs {
        return Err(Refused(format!(
            "--run: {} has runs 0..{}, not run {}",
            args.dir.display(),
            config.runs,
            args.run
        ))
        .into());
    }
    let mut env = if crate::animation::draws_itself(&config) {
        config.env.make_drawable()?
    } else {
        config.env.make()?
    };
    let (agent, _, trained) = load_agent_for(&config, env.as_ref(), &run_dir(&args.dir, args.run))?;
    let policy = agent.inference_policy();
    let device = agent.device.clone().without_autodiff();
    let recording = Recording {
        episodes: args.episodes,
        greedy: args.greedy,
        seed: args.seed,
        max_frames: args.max_frames,
    };
    let (frames, delay) = episode_frames(&config, env.as_mut(), &policy, &device, recording)?;
    let Some(first) = frames.first() else {
        bail!("no frames");
    };
    let size = default_size(&first.scene);
    write_gif(&args.out, &frames, delay, size)?;
    println!(
        "wrote {} ({} frames, run {} after {trained} episodes of training, {})",
        args.out.display(),
        frames.len(),
        args.run,
        if args.greedy {
            "greedy"
        } else {
            "sampling from π"
        }
    );
    Ok(0)
}
