//! A config's `env` section: which environment, resolved once when the config is read
//! into the spec that makes it, names it, draws it and gives its reference lines.
//!
//! On disk the section keeps its flat JSON form (exactly one of `name`, `file`/`grid` and
//! `gymnasium`, beside the options); in memory it is an [`EnvSource`] with its resolved
//! [`EnvSpec`], so that nothing re-parses a gridworld or re-reads the registry later.

use super::{ActionMaskUse, MAX_EPISODE_STEPS};
use crate::env::gymnasium::GymnasiumEnv;
use crate::env::{
    CheckedEnv, Env, EnvOptions, EnvShape, EnvSpec, FrameStack, GridWorld, Observations, Reference,
    ScaleObservations, SelectObservations, VelocityFree,
};
use crate::error::Refused;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// Which environment a config trains on.
#[derive(Debug, Clone, PartialEq)]
pub enum EnvSource {
    /// A registered env (`"name"`, `env::registry`).
    Named(String),
    /// A gridworld: `"grid"` holds the world (a `"file"` is read into it when the config is
    /// loaded, so that an experiment's `config.json` holds the whole world).
    Grid { file: Option<PathBuf>, grid: Value },
    /// A Gymnasium id run in a Python child process, with `gymnasium.make`'s keyword
    /// arguments.
    Gymnasium {
        id: String,
        kwargs: Option<Value>,
        /// `observation_keys`: the Dict observation's keys the networks see, in this order.
        keys: Option<Vec<String>>,
    },
}

/// The `env` section: its source and options, and the spec they resolve to.
#[derive(Clone, Serialize, Deserialize)]
#[serde(try_from = "EnvFields", into = "EnvFields")]
pub struct EnvConfig {
    source: EnvSource,
    options: EnvOptions,
    observation_scale: Option<Vec<f64>>,
    /// `hide_velocity`: only the components that are not velocities.
    hide_velocity: bool,
    /// `frame_stack`: the last k observations (1: the observation alone).
    frame_stack: usize,
    /// `action_mask`: whether the env's action masks are used.
    action_mask: ActionMaskUse,
    resolved: Arc<Resolved>,
}

/// What the source resolves to, shared by a config's clones.
struct Resolved {
    spec: EnvSpec,
    /// The sizes, known once an env has been made.
    shape: OnceLock<EnvShape>,
}

impl std::fmt::Debug for EnvConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EnvConfig")
            .field("source", &self.source)
            .field("options", &self.options)
            .field("observation_scale", &self.observation_scale)
            .field("hide_velocity", &self.hide_velocity)
            .field("frame_stack", &self.frame_stack)
            .finish_non_exhaustive()
    }
}

impl PartialEq for EnvConfig {
    fn eq(&self, other: &Self) -> bool {
        (
            &self.source,
            &self.options,
            &self.observation_scale,
            self.hide_velocity,
            self.frame_stack,
        ) == (
            &other.source,
            &other.options,
            &other.observation_scale,
            other.hide_velocity,
            other.frame_stack,
        )
    }
}

/// The section as JSON has it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvFields {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    name: Option<String>,
    /// A gridworld file, relative to the config file's folder (as written).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    file: Option<PathBuf>,
    /// The gridworld itself (the file's contents once loaded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    grid: Option<Value>,
    /// A Gymnasium id, e.g. "MountainCar-v0".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    gymnasium: Option<String>,
    /// Keyword arguments of `gymnasium.make`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    kwargs: Option<Value>,
    /// A Gymnasium env's Dict observation cut down to these keys, each flattened as
    /// `gymnasium.spaces.flatten` does and concatenated in this order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    observation_keys: Option<Vec<String>>,
    /// Step cap (truncation). Default: the env's own (500 for CartPole/Acrobot, 200 for
    /// MountainCar, 1000 for Cat-vs-Monsters, the file's `max_steps`, Gymnasium's
    /// registered limit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max_episode_steps: Option<usize>,
    /// Multiplies each observation component (one factor per component), e.g. Acrobot's
    /// angular velocities (up to 4π and 9π) by 1/(4π) and 1/(9π) so that every input is
    /// O(1): a fixed, stateless rescaling, the same in training, evaluation and rendering.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    observation_scale: Option<Vec<f64>>,
    /// MountainCar's `goal_velocity` (Gymnasium's keyword, default 0): the velocity the car
    /// needs at the flag for the episode to end. Only for `"name": "mountaincar"` and
    /// `"mountaincar-continuous"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    goal_velocity: Option<f64>,
    /// Pendulum's `g` (Gymnasium's keyword, default 10): the acceleration of gravity. Only
    /// for `"name": "pendulum"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    g: Option<f64>,
    /// Only the observation's components that are not velocities (CartPole [x, θ],
    /// Pendulum [cos θ, sin θ], MountainCar [position], Acrobot its four trig terms): a
    /// task that needs memory. The dynamics and rewards are the env's own. Only for the
    /// built-in envs that register which components those are.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    hide_velocity: Option<bool>,
    /// The policy and value networks see the last k observations, oldest first, zeros
    /// before the episode's first (SB3's `VecFrameStack`); default 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    frame_stack: Option<usize>,
    /// Whether the env's action masks are used: "auto" (the default) whenever the env gives
    /// one, "off" never (every action may be sampled; the env is not asked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    action_mask: Option<ActionMaskUse>,
    /// A Gymnasium env's child processes per run: the run's envs spread over them, which
    /// step at the same time. Default 1: one child, pinned to the run's CPU
    /// (`gymnasium::process::pinning`), which is faster for light envs on small VMs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    workers: Option<usize>,
}

/// The most child processes `env.workers` takes.
pub const MAX_WORKERS: usize = 256;

/// The most frames `env.frame_stack` takes.
pub const MAX_FRAME_STACK: usize = 1024;

/// The keys of `env` that say which env it is (exactly one is given).
pub(super) const ENV_KINDS: [&str; 4] = ["name", "file", "grid", "gymnasium"];

impl TryFrom<EnvFields> for EnvConfig {
    type Error = anyhow::Error;

    /// Checks that exactly one source is given, that the options fit it and that it
    /// resolves (a registered name, a gridworld that parses and can end; a Gymnasium id is
    /// checked when its env starts, before training).
    fn try_from(f: EnvFields) -> Result<Self> {
        let given = [
            f.name.is_some(),
            f.file.is_some() || f.grid.is_some(),
            f.gymnasium.is_some(),
        ];
        if given.iter().filter(|&&g| g).count() != 1 {
            bail!("env: give exactly one of \"name\", \"file\" and \"gymnasium\"");
        }
        match f.max_episode_steps {
            Some(0) => bail!("env.max_episode_steps: must be at least 1"),
            Some(cap) if cap > MAX_EPISODE_STEPS => {
                bail!("env.max_episode_steps: {cap} is above the limit {MAX_EPISODE_STEPS}")
            }
            _ => {}
        }
        if f.kwargs.is_some() && f.gymnasium.is_none() {
            bail!("env.kwargs: only for a \"gymnasium\" env");
        }
        if let Some(keys) = &f.observation_keys {
            if f.gymnasium.is_none() {
                bail!("env.observation_keys: only for a \"gymnasium\" env with Dict observations");
            }
            if keys.is_empty() {
                bail!("env.observation_keys: give at least one key");
            }
            if let Some(k) = keys
                .iter()
                .enumerate()
                .find_map(|(i, k)| keys[..i].contains(k).then_some(k))
            {
                bail!("env.observation_keys: the key {k:?} is given twice");
            }
        }
        if let Some(w) = f.workers {
            if f.gymnasium.is_none() {
                bail!("env.workers: only for a \"gymnasium\" env (the others step in pgrl)");
            }
            if !(1..=MAX_WORKERS).contains(&w) {
                bail!("env.workers: {w} must be from 1 to {MAX_WORKERS}");
            }
        }
        if let Some(k) = &f.kwargs
            && !k.is_object()
        {
            bail!("env.kwargs: must be an object");
        }
        if let Some(scale) = &f.observation_scale
            && let Some(bad) = scale.iter().find(|s| !(s.is_finite() && **s != 0.0))
        {
            bail!("env.observation_scale: {bad} must be finite and non-zero");
        }
        if let Some(v) = f.goal_velocity {
            if !matches!(
                f.name.as_deref(),
                Some("mountaincar" | "mountaincar-continuous")
            ) {
                bail!(
                    "env.goal_velocity: only for \"name\": \"mountaincar\" or \
                     \"mountaincar-continuous\" (a Gymnasium id takes it in \"kwargs\")"
                );
            }
            if !v.is_finite() {
                bail!("env.goal_velocity: {v} must be finite");
            }
        }
        if let Some(g) = f.g {
            if f.name.as_deref() != Some("pendulum") {
                bail!(
                    "env.g: only for \"name\": \"pendulum\" (a Gymnasium id takes it in \
                     \"kwargs\")"
                );
            }
            if !g.is_finite() {
                bail!("env.g: {g} must be finite");
            }
        }
        let source = match (f.name, f.grid, f.gymnasium) {
            (Some(name), ..) => EnvSource::Named(name),
            (_, Some(grid), _) => EnvSource::Grid { file: f.file, grid },
            (.., Some(id)) => EnvSource::Gymnasium {
                id,
                kwargs: f.kwargs,
                keys: f.observation_keys,
            },
            (None, None, None) => bail!(
                "env.file: the gridworld file was not read (load the config with Config::load)"
            ),
        };
        let options = EnvOptions {
            max_episode_steps: f.max_episode_steps,
            goal_velocity: f.goal_velocity,
            g: f.g,
            frames: false,
            workers: f.workers,
        };
        let spec = resolve(&source)?;
        let hide_velocity = f.hide_velocity.unwrap_or(false);
        if hide_velocity && spec.velocity_free.is_none() {
            let names: Vec<&str> = crate::env::registry()
                .specs()
                .filter(|s| s.velocity_free.is_some())
                .map(|s| s.name.as_str())
                .collect();
            bail!(
                "env.hide_velocity: only for the built-in envs {} (a Gymnasium env takes an observation wrapper in a module: docs/environments.md)",
                names.join(", ")
            );
        }
        let frame_stack = f.frame_stack.unwrap_or(1);
        if !(1..=MAX_FRAME_STACK).contains(&frame_stack) {
            bail!("env.frame_stack: {frame_stack} must be from 1 to {MAX_FRAME_STACK}");
        }
        if let (EnvSource::Grid { .. }, Some(world)) = (&source, &spec.world)
            && options.max_episode_steps.is_none()
            && world.max_steps().is_none()
            && !world.can_end()
        {
            return Err(Refused(format!(
                "env: gridworld {}: no terminal cell can be reached from a start cell and there is no step cap, so no episode would ever end; give the file \"max_steps\" (or set env.max_episode_steps)",
                world.name()
            ))
            .into());
        }
        Ok(Self {
            source,
            options,
            observation_scale: f.observation_scale,
            hide_velocity,
            frame_stack,
            action_mask: f.action_mask.unwrap_or_default(),
            resolved: Arc::new(Resolved {
                spec,
                shape: OnceLock::new(),
            }),
        })
    }
}

impl From<EnvConfig> for EnvFields {
    fn from(c: EnvConfig) -> Self {
        let mut f = EnvFields {
            max_episode_steps: c.options.max_episode_steps,
            goal_velocity: c.options.goal_velocity,
            g: c.options.g,
            workers: c.options.workers,
            observation_scale: c.observation_scale,
            hide_velocity: c.hide_velocity.then_some(true),
            frame_stack: (c.frame_stack != 1).then_some(c.frame_stack),
            action_mask: (c.action_mask != ActionMaskUse::Auto).then_some(c.action_mask),
            ..Default::default()
        };
        match c.source {
            EnvSource::Named(name) => f.name = Some(name),
            EnvSource::Grid { file, grid } => (f.file, f.grid) = (file, Some(grid)),
            EnvSource::Gymnasium { id, kwargs, keys } => {
                (f.gymnasium, f.kwargs, f.observation_keys) = (Some(id), kwargs, keys)
            }
        }
        f
    }
}

/// The spec a source names: a registered one, or one made for its gridworld or Gymnasium
/// id. Errors in a gridworld are the user's to fix (exit 2).
fn resolve(source: &EnvSource) -> Result<EnvSpec> {
    match source {
        EnvSource::Named(name) => crate::env::registry().get(name).cloned().with_context(|| {
            format!(
                "env.name: unknown environment \"{name}\" (valid: {})",
                crate::env::registry().names().join(", ")
            )
        }),
        EnvSource::Grid { file, grid } => {
            let origin = file
                .as_ref()
                .map_or_else(|| "env.grid".to_string(), |f| f.display().to_string());
            let world = GridWorld::from_json_str(&grid.to_string(), &origin)
                .map_err(|e| Refused(format!("{e:#}")))?;
            Ok(world.spec())
        }
        EnvSource::Gymnasium { id, kwargs, keys } => {
            Ok(gymnasium_spec(id, kwargs.as_ref(), keys.clone()))
        }
    }
}

/// A spec that starts `id` in a child process (one for all the copies made together); it
/// is drawn like the built-in env of the same title, if one is registered.
fn gymnasium_spec(id: &str, kwargs: Option<&Value>, keys: Option<Vec<String>>) -> EnvSpec {
    let kwargs = kwargs
        .cloned()
        .unwrap_or_else(|| Value::Object(Default::default()));
    let child_id = id.to_string();
    let start = move |options: EnvOptions, copies: usize| {
        let mut kwargs = kwargs.clone();
        if let (Some(cap), Some(obj)) = (options.max_episode_steps, kwargs.as_object_mut()) {
            obj.insert("max_episode_steps".into(), cap.into());
        }
        // A stop while the child starts is no input error.
        let copies = if options.frames { 1 } else { copies };
        let python = crate::env::gymnasium::python_command();
        let workers = options.workers.unwrap_or_else(|| {
            crate::env::gymnasium::auto_workers(&python, &child_id, &kwargs, copies)
        });
        let started = GymnasiumEnv::start_many_with_keys(
            python,
            &child_id,
            &kwargs,
            copies,
            keys.as_deref(),
            options.frames,
            workers,
        );
        let envs = started.map_err(|e| {
            if e.is::<crate::signal::Stopped>() {
                e
            } else {
                anyhow::Error::from(Refused(format!("{e:#}")))
            }
        })?;
        Ok(envs
            .into_iter()
            .map(|env| Box::new(env) as Box<dyn Env>)
            .collect::<Vec<_>>())
    };
    let start_one = start.clone();
    let spec = EnvSpec::new(id, id, move |options| {
        Ok(start_one(options, 1)?.pop().expect("one env"))
    })
    .made_together(start);
    let twin = crate::env::registry()
        .specs()
        .find(|s| s.title == id)
        .and_then(|s| s.picture);
    match twin {
        Some(picture) => spec.drawn_as(picture),
        None => spec,
    }
}

impl EnvConfig {
    /// Which env it is.
    pub fn source(&self) -> &EnvSource {
        &self.source
    }

    /// The resolved spec: name, title, maker, references, picture and gridworld.
    pub fn spec(&self) -> &EnvSpec {
        &self.resolved.spec
    }

    pub fn options(&self) -> EnvOptions {
        self.options
    }

    /// Builds the env (checked, and with `observation_scale` applied).
    pub fn make(&self) -> Result<Box<dyn Env>> {
        self.wrap((self.spec().make)(self.options)?)
    }

    /// Builds the env able to draw itself where it can ([`Env::frame`]: a Gymnasium env
    /// rendering to RGB arrays), for `pgrl render`.
    pub fn make_drawable(&self) -> Result<Box<dyn Env>> {
        let options = EnvOptions {
            frames: true,
            ..self.options
        };
        self.wrap((self.spec().make)(options)?)
    }

    /// Builds `n` copies of the env, together where the spec can (one Gymnasium child for
    /// all of them).
    pub fn make_many(&self, n: usize) -> Result<Vec<Box<dyn Env>>> {
        let envs = match &self.spec().make_many {
            Some(make_many) => make_many(self.options, n)?,
            None => (0..n)
                .map(|_| (self.spec().make)(self.options))
                .collect::<Result<_>>()?,
        };
        envs.into_iter().map(|env| self.wrap(env)).collect()
    }

    /// The env as training sees it: checked, then its velocities hidden, its observations
    /// scaled and stacked, as the config says (`env::wrappers`).
    fn wrap(&self, env: Box<dyn Env>) -> Result<Box<dyn Env>> {
        let mut checked = CheckedEnv::new(env, &self.label());
        if !self.action_masks() {
            checked = checked.ignoring_masks();
        }
        let mut env: Box<dyn Env> = Box::new(checked);
        if let Some(hidden) = self.hidden_velocity() {
            env = Box::new(Observations::new(
                env,
                SelectObservations::new(hidden.keep.clone()),
            ));
        }
        if let Some(scale) = &self.observation_scale {
            let dim = env.observation_dim();
            env = Box::new(Observations::new(env, ScaleObservations::new(scale, dim)?));
        }
        if self.frame_stack > 1 {
            let dim = env.observation_dim();
            env = Box::new(Observations::new(
                env,
                FrameStack::new(self.frame_stack, dim),
            ));
        }
        let _ = self.resolved.shape.set(EnvShape::of(env.as_ref()));
        Ok(env)
    }

    /// The env's sizes: known from the first env made with this config (a Gymnasium
    /// env's child is started only when none has been).
    pub fn shape(&self) -> Result<EnvShape> {
        if let Some(shape) = self.resolved.shape.get() {
            return Ok(shape.clone());
        }
        Ok(EnvShape::of(self.make()?.as_ref()))
    }

    /// Whether the env's action masks are used (`action_mask`).
    pub fn action_masks(&self) -> bool {
        self.action_mask.enabled()
    }

    /// The factors of `observation_scale`, if the config has them.
    pub fn observation_scale(&self) -> Option<&[f64]> {
        self.observation_scale.as_deref()
    }

    /// Applies `observation_scale` to an observation made outside an env (a gridworld
    /// cell's one-hot vector in evaluation).
    pub fn scale_observation(&self, obs: &mut [f32]) {
        if let Some(scale) = &self.observation_scale {
            for (x, s) in obs.iter_mut().zip(scale) {
                *x *= *s as f32;
            }
        }
    }

    /// The observation as the env made it, for drawing, from one the wrappers made: the
    /// newest frame, unscaled (to within rounding; exactly for a one-hot cell), with hidden
    /// velocities put back as zeros.
    pub fn unwrap_observation(&self, obs: &[f32]) -> Vec<f32> {
        let d = obs.len() / self.frame_stack;
        let mut obs = obs[obs.len() - d..].to_vec();
        if let Some(scale) = &self.observation_scale {
            for (x, s) in obs.iter_mut().zip(scale) {
                *x /= *s as f32;
            }
        }
        match self.hidden_velocity() {
            None => obs,
            Some(hidden) => {
                let mut full = vec![0.0; hidden.dim];
                for (&i, x) in hidden.keep.iter().zip(obs) {
                    full[i] = x;
                }
                full
            }
        }
    }

    /// Which components `hide_velocity` keeps, if it is set.
    fn hidden_velocity(&self) -> Option<&VelocityFree> {
        self.spec()
            .velocity_free
            .as_ref()
            .filter(|_| self.hide_velocity)
    }

    /// `frame_stack`: how many observations the networks see at once.
    pub fn frame_stack(&self) -> usize {
        self.frame_stack
    }

    /// Whether the networks see more than the env's current observation: a gridworld's
    /// policy is then not a function of the cell (no exact evaluation).
    pub fn stacks_frames(&self) -> bool {
        self.frame_stack > 1
    }

    /// The env's name as summaries, reports and checkpoints show it: the registered name,
    /// the gridworld's `name` or the Gymnasium id.
    pub fn label(&self) -> String {
        self.spec().name.clone()
    }

    /// The env's usual name, for titles.
    pub fn title(&self) -> String {
        self.spec().title.clone()
    }

    /// The reference lines of plots and reports.
    pub fn references(&self) -> Vec<Reference> {
        (self.spec().references)(self.options)
    }

    /// The gridworld the config trains on, if it is one (a built-in gridworld included).
    pub fn grid_world(&self) -> Option<&GridWorld> {
        self.spec().world.as_deref()
    }
}

/// Reads the gridworld file a config's env names (relative to `base`, the config file's
/// folder) into its `grid`, so that the config is self-contained from then on.
pub(super) fn resolve_env_file(value: &mut Value, base: &Path) -> Result<()> {
    let Some(env) = value.get_mut("env").and_then(Value::as_object_mut) else {
        return Ok(());
    };
    // A resolved config (an experiment's config.json) already holds the world.
    if env.contains_key("grid") {
        return Ok(());
    }
    let Some(file) = env.get("file").and_then(Value::as_str).map(PathBuf::from) else {
        return Ok(());
    };
    let path = if file.is_relative() {
        base.join(&file)
    } else {
        file.clone()
    };
    let (path, text) = crate::shipped::read(&path).map_err(|e| {
        Refused(format!(
            "env.file: cannot read gridworld file {}: {e}",
            path.display()
        ))
    })?;
    // Parsed here to name the file in errors; stored as JSON.
    GridWorld::from_json_str(&text, &path.display().to_string())
        .map_err(|e| Refused(format!("{e:#}")))?;
    let grid: Value = serde_json::from_str(&text).context("gridworld JSON")?;
    env.insert("grid".into(), grid);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Picture;

    fn env(json: &str) -> Result<EnvConfig> {
        Ok(serde_json::from_str(json)?)
    }

    /// Each kind of source resolves into a spec that names, titles and draws it, and says
    /// whether it is a gridworld; a Gymnasium id of a built-in env is drawn like it.
    #[test]
    fn every_kind_resolves_into_its_spec() {
        let cartpole = env(r#"{"name": "cartpole"}"#).unwrap();
        assert_eq!(
            (cartpole.label(), cartpole.title()),
            ("cartpole".into(), "CartPole-v1".into())
        );
        assert_eq!(cartpole.spec().picture, Some(Picture::CartPole));
        assert!(cartpole.grid_world().is_none());
        assert_eq!(cartpole.references()[0].value, 500.0);

        let cat = env(r#"{"name": "cat-monsters"}"#).unwrap();
        assert_eq!(cat.grid_world().map(|w| w.num_cells()), Some(25));

        let grid_text = crate::shipped::read(Path::new("configs/envs/frozenlake-4x4.json"))
            .unwrap()
            .1;
        let grid = env(&format!(
            r#"{{"file": "frozenlake-4x4.json", "grid": {grid_text}, "max_episode_steps": 7}}"#
        ))
        .unwrap();
        let world = grid.grid_world().expect("a gridworld");
        assert_eq!(
            (grid.label(), world.num_cells()),
            (world.name().to_string(), 16)
        );
        assert_eq!(grid.spec().picture, None);
        assert_eq!(grid.options().max_episode_steps, Some(7));

        let gym = env(r#"{"gymnasium": "Pendulum-v1", "kwargs": {"g": 9.81}}"#).unwrap();
        assert_eq!(
            (gym.label(), gym.title()),
            ("Pendulum-v1".into(), "Pendulum-v1".into())
        );
        assert_eq!(gym.spec().picture, Some(Picture::Pendulum));
        let other = env(r#"{"gymnasium": "LunarLander-v3"}"#).unwrap();
        assert_eq!(other.spec().picture, None);
    }

    /// The section reads and writes the same flat JSON as before it was an enum, so that
    /// experiments' `config.json` files and checkpoints' configs compare equal.
    #[test]
    fn the_json_form_round_trips() {
        for text in [
            r#"{"name":"mountaincar","max_episode_steps":300,"goal_velocity":0.01}"#,
            r#"{"name":"acrobot","observation_scale":[1.0,1.0,1.0,1.0,0.08,0.035]}"#,
            r#"{"gymnasium":"CartPole-v1","kwargs":{"sutton_barto_reward":true}}"#,
            r#"{"file":"w.json","grid":{"cells":{"G":{"reward":1.0,"terminal":true},"S":{"start":true}},"gamma":0.9,"map":["S.G"],"moves":{"forward":1.0},"name":"w"}}"#,
        ] {
            let parsed: Value = serde_json::from_str(text).unwrap();
            let config: EnvConfig =
                serde_json::from_value(parsed.clone()).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!(serde_json::to_value(&config).unwrap(), parsed);
        }
    }

    /// Each refusal names its key.
    #[test]
    fn bad_sections_are_refused_with_their_key() {
        for (text, expected) in [
            (
                r#"{"name": "cartpole", "gymnasium": "CartPole-v1"}"#,
                "give exactly one of",
            ),
            (r#"{}"#, "give exactly one of"),
            (r#"{"file": "w.json"}"#, "the gridworld file was not read"),
            (
                r#"{"name": "cartpole", "kwargs": {}}"#,
                "env.kwargs: only for",
            ),
            (
                r#"{"name": "cartpole", "workers": 2}"#,
                "env.workers: only for",
            ),
            (
                r#"{"gymnasium": "CartPole-v1", "workers": 0}"#,
                "env.workers: 0 must be from 1",
            ),
            (
                r#"{"gymnasium": "CartPole-v1", "kwargs": 3}"#,
                "env.kwargs: must be an object",
            ),
            (
                r#"{"name": "cartpole", "max_episode_steps": 0}"#,
                "env.max_episode_steps: must be",
            ),
            (
                r#"{"name": "cartpole", "goal_velocity": 0.1}"#,
                "env.goal_velocity: only for",
            ),
            (r#"{"name": "cartpole", "g": 1.0}"#, "env.g: only for"),
            (r#"{"name": "nope"}"#, "unknown environment \"nope\""),
            (
                r#"{"name": "cartpole", "probe": 1}"#,
                "unknown field `probe`",
            ),
        ] {
            let err = env(text).map(|_| ()).unwrap_err().to_string();
            assert!(err.contains(expected), "{text}: {err}");
        }
    }

    /// The sizes are learnt from the first env made and shared by the config's clones.
    #[test]
    fn the_shape_is_known_after_one_env() {
        let config = env(r#"{"name": "pendulum"}"#).unwrap();
        let copy = config.clone();
        assert!(copy.resolved.shape.get().is_none());
        let env = config.make().unwrap();
        assert_eq!(copy.resolved.shape.get(), Some(&EnvShape::of(env.as_ref())));
        assert_eq!(copy.shape().unwrap().observation_dim, 3);
    }
}
