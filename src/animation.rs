//! A saved policy's episodes as the frames of an animation (`pgrl render`): which picture
//! an env gets, and each step's scene read off its observation — enough for every env pgrl
//! draws: CartPole's `[x, ẋ, θ, θ̇]`, Acrobot's `[cos θ1, sin θ1, cos θ2, sin θ2, …]`,
//! MountainCar's and MountainCarContinuous's `[position, velocity]`, Pendulum's
//! `[cos θ, sin θ, θ̇]` (with the torque of the action that led there), and a gridworld's
//! one-hot cell (its board, with the policy's greedy action in every cell). Any other
//! Gymnasium env gives its own pictures (`render()`). The episodes are `eval`'s
//! ([`play_episode`]); the scene is drawn from the observation before
//! `env.observation_scale`, the policy sees it after, as in training.

use crate::algo::InferencePolicy;
use crate::config::{Config, EnvSource};
use crate::env::{Action, Env, GridWorld, Picture};
use crate::error::Refused;
use crate::eval::{greedy_grid_policy, play_episode};
use crate::render::{CellLook, Frame, GridPicture, Scene, every_nth};
use crate::rng::stream;
use anyhow::{Context, Result, bail};
use burn::tensor::Device;

/// What to record: how many episodes, greedy or sampled, the seed of their initial states
/// and action draws, and at most how many frames per episode.
#[derive(Debug, Clone, Copy)]
pub struct Recording {
    pub episodes: usize,
    pub greedy: bool,
    pub seed: u64,
    pub max_frames: usize,
}

/// The recorded episodes of `policy` on `env` (made from `config`) as frames, and the delay
/// between frames (ms) that keeps real time: the first episode's skip factor times a step's
/// duration.
pub fn episode_frames(
    config: &Config,
    env: &mut dyn Env,
    policy: &InferencePolicy,
    device: &Device,
    recording: Recording,
) -> Result<(Vec<Frame>, u32)> {
    let Recording {
        episodes,
        greedy,
        seed,
        max_frames,
    } = recording;
    let drawing = Drawing::of(config, policy, device)?;
    let mut env_rng = stream(seed, 20);
    let mut action_rng = stream(seed, 21);
    let mut frames = Vec::new();
    // The GIF has one frame delay: the first episode's (its skip factor k times a step).
    let mut delay = None;
    for episode in 1..=episodes {
        let replay = (env_rng.clone(), action_rng.clone());
        // What the env made (drawn), with the return so far (the caption).
        let mut steps = Vec::new();
        play_episode(
            env,
            policy,
            device,
            greedy,
            &mut env_rng,
            &mut action_rng,
            |m, _| {
                let obs = config.env.unwrap_observation(m.observation);
                let torque = match m.action {
                    Some(Action::Box(a)) => Some(f64::from(a[0])),
                    _ => None,
                };
                steps.push((obs, torque, m.return_so_far));
                Ok(())
            },
        )?;
        let k = every_nth(steps.len(), max_frames);
        delay.get_or_insert(drawing.step_ms() * k as u32);
        let last = steps.len() - 1;
        let kept = |t: usize| t.is_multiple_of(k) || t == last;
        // An env that draws itself plays the episode again (the same draws, so the same
        // episode), asked for its picture only at the frames kept.
        let mut pictures = Vec::new();
        if matches!(drawing, Drawing::Itself) {
            let (mut env_rng, mut action_rng) = replay;
            play_episode(
                env,
                policy,
                device,
                greedy,
                &mut env_rng,
                &mut action_rng,
                |m, env| {
                    if kept(m.t) {
                        let picture = env.frame()?.context("the env gave no picture")?;
                        pictures.push(picture);
                    }
                    Ok(())
                },
            )?;
        }
        let mut pictures = pictures.into_iter();
        for (t, (obs, torque, ret)) in steps.iter().enumerate() {
            if kept(t) {
                let scene = match (pictures.next(), &drawing) {
                    (Some(picture), _) => Scene::Image(picture),
                    (None, Drawing::Itself) => bail!(
                        "the env did not play episode {episode} again the same way (its \
                         pictures come from a second play of the same seed)"
                    ),
                    (None, _) => drawing.scene(obs, *torque),
                };
                frames.push(Frame {
                    scene,
                    caption: format!("episode {episode}  step {t}  return {ret:.2}"),
                });
            }
        }
    }
    Ok((frames, delay.unwrap_or(100)))
}

/// Whether `config`'s env is drawn from its own pictures ([`Env::frame`]): a Gymnasium env
/// pgrl has no drawing of. Such an env must come from
/// [`EnvConfig::make_drawable`](crate::config::EnvConfig::make_drawable).
pub fn draws_itself(config: &Config) -> bool {
    let spec = config.env.spec();
    spec.world.is_none()
        && spec.picture.is_none()
        && matches!(config.env.source(), EnvSource::Gymnasium { .. })
}

/// How an env is drawn: its spec's picture, a gridworld's board with the policy's arrows,
/// or the env's own pictures (Gymnasium's `render()`).
pub enum Drawing {
    Env(Picture),
    Grid(Box<GridPicture>),
    Itself,
}

impl Drawing {
    pub fn of(config: &Config, policy: &InferencePolicy, device: &Device) -> Result<Self> {
        let spec = config.env.spec();
        if let Some(world) = &spec.world {
            // A policy with memory has no action per cell to draw.
            let arrows = if config.has_memory() {
                vec![None; world.num_cells()]
            } else {
                greedy_grid_policy(&config.env, world, policy, device)
            };
            return Ok(Drawing::Grid(Box::new(grid_picture(world, arrows))));
        }
        match spec.picture {
            Some(picture) => Ok(Drawing::Env(picture)),
            None if draws_itself(config) => Ok(Drawing::Itself),
            None => Err(Refused(format!(
                "pgrl render draws CartPole, Acrobot, MountainCar, MountainCarContinuous, Pendulum, gridworlds and Gymnasium envs, not {}",
                spec.name
            ))
            .into()),
        }
    }

    /// The scene of one observation (as the env made it), and the continuous action that
    /// led to it, where there is one.
    pub fn scene(&self, obs: &[f32], torque: Option<f64>) -> Scene {
        let f = |i: usize| f64::from(obs[i]);
        match self {
            Drawing::Env(Picture::CartPole) => Scene::CartPole {
                x: f(0),
                theta: f(2),
            },
            Drawing::Env(Picture::Acrobot) => Scene::Acrobot {
                theta1: f(1).atan2(f(0)),
                theta2: f(3).atan2(f(2)),
            },
            Drawing::Env(Picture::MountainCar { goal }) => Scene::MountainCar {
                position: f(0),
                goal: *goal,
            },
            Drawing::Env(Picture::Pendulum) => Scene::Pendulum {
                theta: f(1).atan2(f(0)),
                torque: torque.map(|u| u.clamp(-2.0, 2.0)),
            },
            Drawing::Grid(grid) => Scene::Grid {
                grid: grid.as_ref().clone(),
                agent: obs.iter().position(|&v| v == 1.0).unwrap_or(0),
            },
            Drawing::Itself => unreachable!("an env that draws itself gives its pictures"),
        }
    }

    /// Real time between steps (CartPole, Acrobot, Pendulum: their `tau`/`dt`; MountainCar, which
    /// has no time step: Gymnasium's 30 frames/s, as near as GIF delays allow; grid:
    /// readable).
    pub fn step_ms(&self) -> u32 {
        match self {
            Drawing::Env(Picture::CartPole) => 20,
            Drawing::Env(Picture::Acrobot) => 200,
            Drawing::Env(Picture::MountainCar { .. }) => 30,
            Drawing::Env(Picture::Pendulum) => 50,
            Drawing::Grid(_) => 300,
            // Gymnasium's usual `render_fps` of 30.
            Drawing::Itself => 33,
        }
    }
}

/// The board of a gridworld with `arrows`, the policy's greedy action in each cell it acts in.
fn grid_picture(world: &GridWorld, arrows: Vec<Option<usize>>) -> GridPicture {
    let n = world.num_cells();
    let cells = (0..n)
        .map(|i| {
            let t = world.cell_type(i);
            let reward = world.reward_of(i);
            if t.blocked {
                CellLook::Blocked
            } else if t.terminal {
                CellLook::Terminal(reward)
            } else if t.to_start {
                CellLook::ToStart(reward)
            } else if t.reward.is_some() {
                CellLook::Reward(reward)
            } else if t.start {
                CellLook::Start
            } else {
                CellLook::Plain
            }
        })
        .collect();
    GridPicture {
        rows: world.rows(),
        cols: world.cols(),
        cells,
        arrows,
    }
}
