//! Episodic environments with a Gymnasium-style interface, and the one registry of them.
//!
//! A built-in env is one file here with a `spec()` (name, title, constructor, reference
//! lines) and one line in [`Registry::builtin`]; a program built on pgrl adds its own with
//! [`Registry::with`] and `cli::main_with`. Gridworld files (`gridworld.rs`) and Gymnasium
//! ids (`gymnasium/`) get their spec from the config.
//!
//! Every environment owns its time limit: `truncated` is set on the step that reaches the
//! cap (and on every later step), exactly as Gymnasium's `TimeLimit` wrapper does, and is
//! independent of `terminated`, which marks a terminal state of the MDP. The learners
//! bootstrap on truncation and not on termination.

pub mod acrobot;
pub mod cartpole;
pub mod cat_monsters;
pub mod grid_solution;
pub mod gridworld;
pub mod gymnasium;
pub mod mountain_car;
pub mod mountain_car_continuous;
pub mod pendulum;
pub mod wrappers;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use cat_monsters::{CatMonsters, GridAction, GridModel};
pub use grid_solution::GridSolution;
pub use gridworld::GridWorld;
pub use mountain_car::MountainCar;
pub use mountain_car_continuous::MountainCarContinuous;
pub use pendulum::Pendulum;
pub use wrappers::{
    FrameStack, ObservationMap, Observations, ScaleObservations, SelectObservations,
};

use rand::Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::sync::{Arc, OnceLock};

/// What one call to [`Env::step`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation of the next state (float32, as Gymnasium returns it).
    pub observation: Vec<f32>,
    /// The reward of the transition.
    pub reward: f64,
    /// The next state is terminal in the MDP (no bootstrapping from it).
    pub terminated: bool,
    /// The time limit was reached (the state is not terminal: bootstrap from it).
    pub truncated: bool,
}

/// An action outside `0..num_actions()`: returned by [`Env::step`] instead of panicking,
/// so that a caller (the CLI, a policy with the wrong output size) gets a clear error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InvalidAction {
    pub action: usize,
    pub num_actions: usize,
}

impl fmt::Display for InvalidAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "invalid action {} (the environment has actions 0..{})",
            self.action, self.num_actions
        )
    }
}

impl std::error::Error for InvalidAction {}

/// An env's action space: Gymnasium's `Discrete(n)`, `MultiDiscrete(nvec)` (K ≥ 1
/// independent choices, component k among `nvec[k]` ≥ 1 actions, flattened in C order), or
/// a `Box` of d ≥ 1 real components with float32 bounds (possibly infinite), flattened.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionSpace {
    Discrete(usize),
    MultiDiscrete(Vec<usize>),
    Box { low: Vec<f32>, high: Vec<f32> },
}

impl ActionSpace {
    /// A box of `dim` components, each in `[low, high]`.
    pub fn uniform_box(dim: usize, low: f32, high: f32) -> Self {
        ActionSpace::Box {
            low: vec![low; dim],
            high: vec![high; dim],
        }
    }

    /// The length of an action mask of the space (`None` for a box): one flag per discrete
    /// action, or per action of each component in turn.
    pub fn mask_len(&self) -> Option<usize> {
        match self {
            ActionSpace::Discrete(n) => Some(*n),
            ActionSpace::MultiDiscrete(nvec) => Some(nvec.iter().sum()),
            ActionSpace::Box { .. } => None,
        }
    }

    /// The space's discrete components' sizes: `[n]`, or `nvec` (empty for a box).
    pub fn components(&self) -> Vec<usize> {
        match self {
            ActionSpace::Discrete(n) => vec![*n],
            ActionSpace::MultiDiscrete(nvec) => nvec.clone(),
            ActionSpace::Box { .. } => Vec::new(),
        }
    }

    /// How it reads in messages: "3 discrete actions", "a box of 1 component in [-2, 2]".
    pub fn describe(&self) -> String {
        match self {
            ActionSpace::Discrete(n) => format!("{n} discrete actions"),
            ActionSpace::MultiDiscrete(nvec) => format!("multi-discrete actions {nvec:?}"),
            ActionSpace::Box { low, high } => {
                let (lo, hi) = (
                    low.iter().copied().fold(f32::INFINITY, f32::min),
                    high.iter().copied().fold(f32::NEG_INFINITY, f32::max),
                );
                format!("a box of {} components in [{lo}, {hi}]", low.len())
            }
        }
    }
}

/// One action, as an env takes it (and as a checkpoint stores the actions of an episode in
/// progress: a number, or an array of numbers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Action {
    Discrete(usize),
    /// One choice per component of a `MultiDiscrete` space (before `Box`: serde tries the
    /// variants in order, and a box's values are never written as integers).
    MultiDiscrete(Vec<usize>),
    Box(Vec<f32>),
}

/// A Gymnasium-style episodic environment.
///
/// Discrete envs implement [`Env::num_actions`] and [`Env::step`]; an env with a box action
/// space implements [`Env::action_space`] and [`Env::step_box`] (its `num_actions` is 0 and
/// its `step` refuses: [`box_env_step`]). Callers that handle both go through [`Env::act`].
///
/// `reset` takes the caller's RNG (a trait object, so that `Box<dyn Env>` works): the
/// initial state — and for stochastic environments the seed of the transition noise — is
/// drawn from it, so one seeded RNG per run makes the whole run reproducible.
pub trait Env: Send {
    /// Length of the observation vector.
    fn observation_dim(&self) -> usize;
    /// Number of discrete actions (0 for an env whose action space is a box).
    fn num_actions(&self) -> usize;
    /// The action space: `num_actions()` discrete actions unless the env says otherwise.
    fn action_space(&self) -> ActionSpace {
        ActionSpace::Discrete(self.num_actions())
    }
    /// Starts a new episode (step counter back to 0) and returns its first observation.
    /// Everything random about the episode must come from `rng` (the run's env stream,
    /// saved in its checkpoints): that is what makes a resumed run continue exactly. An
    /// error (an env in another process that died, say) fails the run.
    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>>;
    /// Applies `action`; an action outside `0..num_actions()` is an [`InvalidAction`] error
    /// and leaves the environment unchanged; any other error fails the run.
    fn step(&mut self, action: usize) -> anyhow::Result<Step>;
    /// Applies a continuous action (one value per component of the box, the env clipping
    /// it to its bounds as Gymnasium's envs do); an env with discrete actions refuses it.
    fn step_box(&mut self, action: &[f32]) -> anyhow::Result<Step> {
        anyhow::bail!(
            "a continuous action {action:?} given to an env with {} discrete actions",
            self.num_actions()
        )
    }
    /// Applies one choice per component of a `MultiDiscrete` action space; an env with
    /// another space refuses it.
    fn step_multi(&mut self, action: &[usize]) -> anyhow::Result<Step> {
        anyhow::bail!(
            "a multi-discrete action {action:?} given to an env with {}",
            self.action_space().describe()
        )
    }
    /// Which actions are allowed in the current state (after the last reset or step):
    /// one flag per discrete action, or per action of each `MultiDiscrete` component in
    /// turn (`ActionSpace::mask_len`). `None`, the default: all are. Masked actions get
    /// zero probability (unless the config sets `"action_mask": "off"`).
    fn action_mask(&self) -> Option<Vec<bool>> {
        None
    }
    /// The step cap after which episodes are truncated.
    fn max_episode_steps(&self) -> usize;
    /// Applies `action`, discrete, multi-discrete or continuous.
    fn act(&mut self, action: &Action) -> anyhow::Result<Step> {
        match action {
            Action::Discrete(a) => self.step(*a),
            Action::MultiDiscrete(a) => self.step_multi(a),
            Action::Box(a) => self.step_box(a),
        }
    }
    /// Sends `action` to an env that steps elsewhere (the Gymnasium bridge's child process)
    /// and returns at once, so that several such envs step at the same time ([`act_all`]);
    /// [`Env::receive_step`] then returns the step. `Ok(false)`: the env steps in place
    /// ([`Env::act`] it instead), as every env does unless it says otherwise.
    fn send_action(&mut self, _action: &Action) -> anyhow::Result<bool> {
        Ok(false)
    }
    /// Lets the actions [`Env::send_action`] queued go now (the Gymnasium bridge writes a
    /// child's batch of steps), so that envs in several child processes step at the same
    /// time before any reply is awaited ([`act_each`]). A failure surfaces in
    /// [`Env::receive_step`].
    fn flush_sent(&mut self) {}
    /// The step of the action [`Env::send_action`] sent.
    fn receive_step(&mut self) -> anyhow::Result<Step> {
        anyhow::bail!("no action was sent to this env")
    }
    /// The env's own picture of its current state, for envs that draw themselves (a
    /// Gymnasium env made with [`EnvOptions::frames`]); `None` for the others.
    fn frame(&mut self) -> anyhow::Result<Option<Image>> {
        Ok(None)
    }
    /// A return the env registers as solving it (Gymnasium's `reward_threshold`), for the
    /// reference lines of plots; the built-in envs give theirs in their [`EnvSpec`].
    fn reward_threshold(&self) -> Option<f64> {
        None
    }
}

/// An RGB picture, row by row, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// Steps each env with its action and returns the steps in order (see [`act_each`]).
pub fn act_all(envs: &mut [Box<dyn Env>], actions: &[&Action]) -> Vec<anyhow::Result<Step>> {
    let indexed: Vec<(usize, &Action)> = actions.iter().copied().enumerate().collect();
    act_each(envs, &indexed)
}

/// Steps env `i` of `envs` with its action for each `(i, action)` (distinct `i`) and
/// returns the steps in that order: every action is sent, and every child's batch written
/// ([`Env::flush_sent`]), before any step is awaited, so envs in child processes step at
/// the same time. Each sent action's step is awaited
/// whatever another env's fails with, so that no env is left with a reply unread.
pub fn act_each(
    envs: &mut [Box<dyn Env>],
    actions: &[(usize, &Action)],
) -> Vec<anyhow::Result<Step>> {
    let sent: Vec<anyhow::Result<bool>> = actions
        .iter()
        .map(|&(i, action)| envs[i].send_action(action))
        .collect();
    for (&(i, _), sent) in actions.iter().zip(&sent) {
        if matches!(sent, Ok(true)) {
            envs[i].flush_sent();
        }
    }
    actions
        .iter()
        .zip(sent)
        .map(|(&(i, action), sent)| match sent? {
            true => envs[i].receive_step(),
            false => envs[i].act(action),
        })
        .collect()
}

/// What [`Env::step`] of an env with a box action space returns: the refusal of a discrete
/// action.
pub fn box_env_step(action: usize, space: &ActionSpace) -> anyhow::Result<Step> {
    anyhow::bail!(
        "the discrete action {action} given to an env with {}",
        space.describe()
    )
}

/// Checks a continuous action's length and values (an env calls it first in `step_box`).
pub fn check_box_action(action: &[f32], dim: usize) -> anyhow::Result<()> {
    if action.len() != dim {
        anyhow::bail!(
            "an action of {} components for an env whose actions have {dim}",
            action.len()
        );
    }
    if let Some(v) = action.iter().find(|v| v.is_nan()) {
        anyhow::bail!("the action {action:?} has the component {v}");
    }
    Ok(())
}

/// Checks a multi-discrete action against the space's `nvec`.
pub fn check_multi_action(action: &[usize], nvec: &[usize]) -> anyhow::Result<()> {
    if action.len() != nvec.len() {
        anyhow::bail!(
            "a multi-discrete action of {} components for an env whose actions have {}",
            action.len(),
            nvec.len()
        );
    }
    if let Some(k) = (0..nvec.len()).find(|&k| action[k] >= nvec[k]) {
        anyhow::bail!(
            "invalid action {action:?}: component {k} is {}, and it has actions 0..{}",
            action[k],
            nvec[k]
        );
    }
    Ok(())
}

/// An env gave an action mask that does not fit its actions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadMask(pub String);

impl fmt::Display for BadMask {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadMask {}

/// Why `mask` is not an action mask of `space` (its length, or a component with no
/// allowed action), as "an action mask of …".
pub fn check_mask(mask: &[bool], space: &ActionSpace) -> Result<(), String> {
    let Some(len) = space.mask_len() else {
        return Err(format!(
            "an action mask of {} flags, and its actions are {} (masks are for discrete actions)",
            mask.len(),
            space.describe()
        ));
    };
    if mask.len() != len {
        return Err(format!(
            "an action mask of {} flags, and its {} need {len}",
            mask.len(),
            space.describe()
        ));
    }
    let mut at = 0;
    for (k, n) in space.components().into_iter().enumerate() {
        if !mask[at..at + n].iter().any(|&allowed| allowed) {
            return Err(match space {
                ActionSpace::MultiDiscrete(_) => {
                    format!("an action mask with no allowed action in component {k}")
                }
                _ => "an action mask with no allowed action".to_string(),
            });
        }
        at += n;
    }
    Ok(())
}

/// Options an environment can be built with (from a config's `env` section).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnvOptions {
    /// Override of the step cap (each env has its own default).
    pub max_episode_steps: Option<usize>,
    /// MountainCar's and MountainCarContinuous's `goal_velocity` (Gymnasium's keyword): the
    /// velocity at the flag that ends an episode. `EnvConfig` refuses it for every other env.
    pub goal_velocity: Option<f64>,
    /// Pendulum's `g` (Gymnasium's keyword): the acceleration of gravity. `EnvConfig`
    /// refuses it for every other env.
    pub g: Option<f64>,
    /// Make the env able to draw itself ([`Env::frame`]: a Gymnasium env is made with
    /// `render_mode="rgb_array"`), for `pgrl render`; envs that cannot ignore it.
    pub frames: bool,
    /// A Gymnasium env's `env.workers`: the child processes a run's envs spread over
    /// (`None`: one). `EnvConfig` refuses it for other envs.
    pub workers: Option<usize>,
}

/// A line plots and reports draw for an env: a return that is known to be reachable.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub value: f64,
    pub label: String,
}

impl Reference {
    /// The line of a return Gymnasium registers as solving the env.
    pub fn solved(value: f64) -> Self {
        Self {
            value,
            label: format!("solved {value} (Gymnasium's threshold)"),
        }
    }
}

/// Builds an env with its options.
pub type MakeEnv = Arc<dyn Fn(EnvOptions) -> anyhow::Result<Box<dyn Env>> + Send + Sync>;

/// Builds this many copies of an env together (sharing what they can: one child process).
pub type MakeEnvs =
    Arc<dyn Fn(EnvOptions, usize) -> anyhow::Result<Vec<Box<dyn Env>>> + Send + Sync>;

/// How `pgrl render` pictures an env's observations (`animation.rs` draws them); a
/// gridworld is drawn from its [`EnvSpec::world`] instead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Picture {
    /// A cart at `obs[0]` with its pole at angle `obs[2]`.
    CartPole,
    /// Two links at angles `atan2(obs[1], obs[0])` and `atan2(obs[3], obs[2])`.
    Acrobot,
    /// A car at position `obs[0]` on Gymnasium's `sin(3x)` hill, with its flag at `goal`.
    MountainCar { goal: f64 },
    /// A pole at angle `atan2(obs[1], obs[0])`, with the torque applied.
    Pendulum,
}

/// What an agent is built for: the observation's length and the actions.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvShape {
    pub observation_dim: usize,
    pub action_space: ActionSpace,
    /// [`Env::reward_threshold`], kept with the sizes since only a made env knows it.
    pub reward_threshold: Option<f64>,
}

impl EnvShape {
    pub fn of(env: &dyn Env) -> Self {
        Self {
            observation_dim: env.observation_dim(),
            action_space: env.action_space(),
            reward_threshold: env.reward_threshold(),
        }
    }
}

/// One registered environment: everything the trainer, plots and reports need to know.
#[derive(Clone)]
pub struct EnvSpec {
    /// The name configs use (`"env": {"name": …}`).
    pub name: String,
    /// The usual name, for titles ("CartPole-v1").
    pub title: String,
    pub make: MakeEnv,
    /// Builds several copies at once, where that is cheaper than one by one (the Gymnasium
    /// bridge: one child for all of a run's envs).
    pub make_many: Option<MakeEnvs>,
    /// The reference lines of plots and reports (e.g. the exact optimum), given the env's
    /// options.
    pub references: Arc<dyn Fn(EnvOptions) -> Vec<Reference> + Send + Sync>,
    /// How `pgrl render` draws it (`None`: it cannot).
    pub picture: Option<Picture>,
    /// The gridworld it is, for the exact solver, grid evaluation and drawing.
    pub world: Option<Arc<GridWorld>>,
    /// The observation's components that are not velocities (`env.hide_velocity`).
    pub velocity_free: Option<VelocityFree>,
}

/// Which of an env's `dim` observation components hold no velocity.
#[derive(Debug, Clone, PartialEq)]
pub struct VelocityFree {
    pub dim: usize,
    pub keep: Vec<usize>,
}

impl fmt::Debug for EnvSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("EnvSpec")
            .field("name", &self.name)
            .field("title", &self.title)
            .field("picture", &self.picture)
            .finish_non_exhaustive()
    }
}

impl EnvSpec {
    /// A spec without reference lines.
    pub fn new(
        name: &str,
        title: &str,
        make: impl Fn(EnvOptions) -> anyhow::Result<Box<dyn Env>> + Send + Sync + 'static,
    ) -> Self {
        Self {
            name: name.to_string(),
            title: title.to_string(),
            make: Arc::new(make),
            references: Arc::new(|_| Vec::new()),
            make_many: None,
            picture: None,
            world: None,
            velocity_free: None,
        }
    }

    /// The same spec, whose observations of `dim` components hold no velocity in `keep`.
    pub fn velocity_free(mut self, dim: usize, keep: &[usize]) -> Self {
        self.velocity_free = Some(VelocityFree {
            dim,
            keep: keep.to_vec(),
        });
        self
    }

    /// The same spec, with copies built together by `make_many`.
    pub fn made_together(
        mut self,
        make_many: impl Fn(EnvOptions, usize) -> anyhow::Result<Vec<Box<dyn Env>>>
        + Send
        + Sync
        + 'static,
    ) -> Self {
        self.make_many = Some(Arc::new(make_many));
        self
    }

    /// The same spec, drawn as `picture`.
    pub fn drawn_as(mut self, picture: Picture) -> Self {
        self.picture = Some(picture);
        self
    }

    /// The same spec, marked as the gridworld `world`.
    pub fn on_grid(mut self, world: GridWorld) -> Self {
        self.world = Some(Arc::new(world));
        self
    }

    /// The same spec with reference lines.
    pub fn with_references(
        mut self,
        references: impl Fn(EnvOptions) -> Vec<Reference> + Send + Sync + 'static,
    ) -> Self {
        self.references = Arc::new(references);
        self
    }
}

/// The environments configs can name: the built-in ones, and those a program built on
/// pgrl adds (`pgrl::cli::main_with`).
#[derive(Debug, Clone)]
pub struct Registry {
    specs: Vec<EnvSpec>,
}

impl Registry {
    /// The built-in environments, each declared in its own file.
    pub fn builtin() -> Self {
        Self {
            specs: vec![
                cartpole::spec(),
                acrobot::spec(),
                cat_monsters::spec(),
                mountain_car::spec(),
                pendulum::spec(),
                mountain_car_continuous::spec(),
            ],
        }
    }

    /// The registry with one more env (replacing a built-in of the same name).
    pub fn with(mut self, spec: EnvSpec) -> Self {
        self.specs.retain(|s| s.name != spec.name);
        self.specs.push(spec);
        self
    }

    pub fn get(&self, name: &str) -> Option<&EnvSpec> {
        self.specs.iter().find(|s| s.name == name)
    }

    /// The specs, in registration order.
    pub fn specs(&self) -> impl Iterator<Item = &EnvSpec> {
        self.specs.iter()
    }

    /// The names, in registration order.
    pub fn names(&self) -> Vec<&str> {
        self.specs.iter().map(|s| s.name.as_str()).collect()
    }

    /// Builds the env `name` with `options`.
    pub fn make(&self, name: &str, options: EnvOptions) -> anyhow::Result<Box<dyn Env>> {
        let spec = self.get(name).ok_or_else(|| UnknownEnv {
            name: name.to_string(),
            valid: self.names().join(", "),
        })?;
        (spec.make)(options)
    }
}

static REGISTRY: OnceLock<Registry> = OnceLock::new();

/// The registry of this process: the built-in one unless [`install_registry`] set another.
pub fn registry() -> &'static Registry {
    REGISTRY.get_or_init(Registry::builtin)
}

/// Sets the registry of this process (once, before anything reads it).
pub fn install_registry(registry: Registry) -> anyhow::Result<()> {
    REGISTRY
        .set(registry)
        .map_err(|_| anyhow::anyhow!("the environment registry is already in use"))
}

/// An unknown environment name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownEnv {
    pub name: String,
    /// The valid names, comma-separated.
    pub valid: String,
}

impl fmt::Display for UnknownEnv {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown environment \"{}\" (valid: {})",
            self.name, self.valid
        )
    }
}

impl std::error::Error for UnknownEnv {}

/// Builds a registered environment by name, e.g. `"cartpole"`.
pub fn make(name: &str, options: EnvOptions) -> anyhow::Result<Box<dyn Env>> {
    registry().make(name, options)
}

/// Gymnasium's `TimeLimit`: counts steps since reset and reports truncation from the cap on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct TimeLimit {
    pub elapsed: usize,
    pub max: usize,
}

impl TimeLimit {
    pub fn new(max: usize) -> Self {
        Self { elapsed: 0, max }
    }

    /// Counts one step and says whether the episode is truncated after it.
    pub fn tick(&mut self) -> bool {
        self.elapsed += 1;
        self.elapsed >= self.max
    }
}

pub(crate) fn check_action(action: usize, num_actions: usize) -> Result<(), InvalidAction> {
    if action < num_actions {
        Ok(())
    } else {
        Err(InvalidAction {
            action,
            num_actions,
        })
    }
}

/// Checks what an env returns on every reset and step — an observation of the right length
/// and finite values, a reward finite even in float32 (the losses' precision) — so that an
/// env's fault is reported as the env's, with the step and the value, not later as a
/// diverged policy; and the env's action masks (of the right length, an action allowed).
pub struct CheckedEnv {
    inner: Box<dyn Env>,
    name: String,
    /// `env.action_mask` is "off": the env's masks are neither checked nor passed on.
    ignore_masks: bool,
    /// Steps since the last reset.
    elapsed: usize,
}

impl CheckedEnv {
    pub fn new(inner: Box<dyn Env>, name: &str) -> Self {
        Self {
            inner,
            name: name.to_string(),
            ignore_masks: false,
            elapsed: 0,
        }
    }

    /// The same env, whose action masks are neither checked nor passed on (every action is
    /// allowed).
    pub fn ignoring_masks(mut self) -> Self {
        self.ignore_masks = true;
        self
    }

    fn checked(&mut self, step: Step) -> anyhow::Result<Step> {
        self.elapsed += 1;
        self.check(&step.observation, Some(step.reward))?;
        // The mask of a state the episode ends in is never used.
        if !(step.terminated || step.truncated) {
            self.check_mask()?;
        }
        Ok(step)
    }

    /// The env's action mask where it gives one: of its space's length, with an allowed
    /// action in every component.
    fn check_mask(&self) -> anyhow::Result<()> {
        let Some(mask) = self.action_mask() else {
            return Ok(());
        };
        let at = if self.elapsed == 0 {
            "reset".to_string()
        } else {
            format!("step {} of the episode", self.elapsed)
        };
        check_mask(&mask, &self.inner.action_space())
            .map_err(|why| BadMask(format!("env {} gave {why} at {at}", self.name)).into())
    }

    fn check(&self, obs: &[f32], reward: Option<f64>) -> anyhow::Result<()> {
        let at = if self.elapsed == 0 {
            "reset".to_string()
        } else {
            format!("step {} of the episode", self.elapsed)
        };
        let dim = self.inner.observation_dim();
        if obs.len() != dim {
            anyhow::bail!(
                "env {} returned an observation of {} values at {at}, expected {dim}",
                self.name,
                obs.len()
            );
        }
        if let Some((i, v)) = obs.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            anyhow::bail!(
                "env {} returned a non-finite observation at {at}: component {i} is {v}",
                self.name
            );
        }
        if let Some(r) = reward
            && !(r as f32).is_finite()
        {
            anyhow::bail!(
                "env {} returned the reward {r:e} at {at} (not finite in float32)",
                self.name
            );
        }
        Ok(())
    }
}

impl Env for CheckedEnv {
    fn observation_dim(&self) -> usize {
        self.inner.observation_dim()
    }
    fn num_actions(&self) -> usize {
        self.inner.num_actions()
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        let obs = self.inner.reset(rng)?;
        self.elapsed = 0;
        self.check(&obs, None)?;
        self.check_mask()?;
        Ok(obs)
    }
    fn action_space(&self) -> ActionSpace {
        self.inner.action_space()
    }
    fn step_multi(&mut self, action: &[usize]) -> anyhow::Result<Step> {
        let step = self.inner.step_multi(action)?;
        self.checked(step)
    }
    fn action_mask(&self) -> Option<Vec<bool>> {
        if self.ignore_masks {
            return None;
        }
        self.inner.action_mask()
    }
    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        let step = self.inner.step(action)?;
        self.checked(step)
    }
    fn step_box(&mut self, action: &[f32]) -> anyhow::Result<Step> {
        let step = self.inner.step_box(action)?;
        self.checked(step)
    }
    fn send_action(&mut self, action: &Action) -> anyhow::Result<bool> {
        self.inner.send_action(action)
    }
    fn flush_sent(&mut self) {
        self.inner.flush_sent();
    }
    fn receive_step(&mut self) -> anyhow::Result<Step> {
        let step = self.inner.receive_step()?;
        self.checked(step)
    }
    fn frame(&mut self) -> anyhow::Result<Option<Image>> {
        self.inner.frame()
    }
    fn reward_threshold(&self) -> Option<f64> {
        self.inner.reward_threshold()
    }
    fn max_episode_steps(&self) -> usize {
        self.inner.max_episode_steps()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// What the envs of one test saw, in order.
    type Log = Arc<Mutex<Vec<String>>>;

    /// An env that steps "elsewhere" (sends, then receives) or in place, logging each call;
    /// action 9 fails.
    struct Logged {
        name: &'static str,
        remote: bool,
        log: Log,
        pending: Option<usize>,
    }

    impl Logged {
        fn step_of(&self, action: usize) -> anyhow::Result<Step> {
            anyhow::ensure!(action != 9, "{} failed", self.name);
            Ok(Step {
                observation: vec![action as f32],
                reward: action as f64,
                terminated: false,
                truncated: false,
            })
        }
    }

    impl Env for Logged {
        fn observation_dim(&self) -> usize {
            1
        }
        fn num_actions(&self) -> usize {
            10
        }
        fn reset(&mut self, _: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
            Ok(vec![0.0])
        }
        fn step(&mut self, action: usize) -> anyhow::Result<Step> {
            self.log.lock().unwrap().push(format!("step {}", self.name));
            self.step_of(action)
        }
        fn max_episode_steps(&self) -> usize {
            10
        }
        fn send_action(&mut self, action: &Action) -> anyhow::Result<bool> {
            if !self.remote {
                return Ok(false);
            }
            self.log.lock().unwrap().push(format!("send {}", self.name));
            let Action::Discrete(a) = action else {
                unreachable!()
            };
            self.pending = Some(*a);
            Ok(true)
        }
        fn flush_sent(&mut self) {
            self.log
                .lock()
                .unwrap()
                .push(format!("flush {}", self.name));
        }
        fn receive_step(&mut self) -> anyhow::Result<Step> {
            self.log
                .lock()
                .unwrap()
                .push(format!("receive {}", self.name));
            let a = self.pending.take().expect("a step was sent");
            self.step_of(a)
        }
    }

    /// Every remote env's action goes out, and is flushed to its child, before any step is
    /// awaited; steps come back in env order, through the wrappers, and a failure leaves no
    /// sent step unread.
    #[test]
    fn act_all_sends_every_action_before_awaiting_any_step() {
        const ORDER: [&str; 7] = [
            "send a",
            "send c",
            "flush a",
            "flush c",
            "receive a",
            "step b",
            "receive c",
        ];
        let log: Log = Default::default();
        let env = |name, remote| -> Box<dyn Env> {
            let inner = Logged {
                name,
                remote,
                log: log.clone(),
                pending: None,
            };
            let scaled =
                Observations::new(Box::new(inner), ScaleObservations::new(&[2.0], 1).unwrap());
            Box::new(CheckedEnv::new(Box::new(scaled), name))
        };
        let mut envs = vec![env("a", true), env("b", false), env("c", true)];
        let actions = [
            Action::Discrete(1),
            Action::Discrete(2),
            Action::Discrete(3),
        ];
        let steps = act_all(&mut envs, &actions.iter().collect::<Vec<_>>());
        let got: Vec<(f32, f64)> = steps
            .into_iter()
            .map(|s| s.map(|s| (s.observation[0], s.reward)).unwrap())
            .collect();
        assert_eq!(got, [(2.0, 1.0), (4.0, 2.0), (6.0, 3.0)]);
        assert_eq!(*log.lock().unwrap(), ORDER);
        log.lock().unwrap().clear();
        let failing = [
            Action::Discrete(9),
            Action::Discrete(2),
            Action::Discrete(3),
        ];
        let steps = act_all(&mut envs, &failing.iter().collect::<Vec<_>>());
        assert!(
            steps[0]
                .as_ref()
                .is_err_and(|e| e.to_string() == "a failed")
        );
        assert!(steps[1].is_ok() && steps[2].is_ok());
        assert_eq!(*log.lock().unwrap(), ORDER);
    }
}
