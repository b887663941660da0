//! Replays trajectories recorded from Gymnasium 1.4.0 (`scripts/make_fixtures.py`) of
//! CartPole-v1, Acrobot-v1, MountainCar-v0, Pendulum-v1 and MountainCarContinuous-v0 (the
//! last two with box actions, replayed through `step_box`), and requires the Rust environments to
//! reproduce them: rewards and flags identical at every step, states bit-exact (the
//! tolerances below are the ceilings; the measured deviation is printed and, on
//! this platform, is 0).

use pgrl::env::{Acrobot, Action, CartPole, Env, MountainCar, MountainCarContinuous, Pendulum};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    gymnasium_version: String,
    max_episode_steps: usize,
    episodes: Vec<Episode>,
    one_step: Vec<OneStep>,
    /// MountainCar only: episodes of `gymnasium.make("MountainCar-v0", goal_velocity=…)`.
    #[serde(default)]
    goal_velocity_episodes: Option<GoalVelocityEpisodes>,
    /// Pendulum only: episodes of `gymnasium.make("Pendulum-v1", g=…)`.
    #[serde(default)]
    g_episodes: Option<GEpisodes>,
}

#[derive(Deserialize)]
struct GEpisodes {
    g: f64,
    episodes: Vec<Episode>,
}

#[derive(Deserialize)]
struct GoalVelocityEpisodes {
    goal_velocity: f64,
    episodes: Vec<Episode>,
}

#[derive(Deserialize)]
struct Episode {
    description: String,
    initial_state: Vec<f64>,
    initial_observation: Vec<f32>,
    steps: Vec<RecordedStep>,
}

#[derive(Deserialize)]
struct RecordedStep {
    /// A number (discrete) or a list of float32 values (box).
    action: Action,
    state: Vec<f64>,
    observation: Vec<f32>,
    reward: f64,
    terminated: bool,
    truncated: bool,
}

#[derive(Deserialize)]
struct OneStep {
    state: Vec<f64>,
    /// MountainCarContinuous only: "float32" or "float64", the dtype of the state array
    /// (float64 after reset, float32 after a step).
    #[serde(default)]
    state_dtype: Option<String>,
    action: Action,
    next_state: Vec<f64>,
    observation: Vec<f32>,
    reward: f64,
    terminated: bool,
}

fn load(name: &str) -> Fixture {
    let path = format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let f: Fixture = serde_json::from_str(&text).unwrap();
    assert_eq!(f.gymnasium_version, "1.4.0");
    f
}

fn max_abs_diff<A: Into<f64> + Copy, B: Into<f64> + Copy>(a: &[A], b: &[B]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(&x, &y)| (x.into() - y.into()).abs())
        .fold(0.0, f64::max)
}

/// What a replay measured.
#[derive(Default, Debug)]
struct Deviation {
    one_step_state: f64,
    rollout_state: f64,
    rollout_observation: f64,
    reset_observation: f64,
    steps: usize,
    truncated: usize,
    after_termination: usize,
    terminated_episodes: usize,
}

trait Replayable: Env + Sized {
    fn from_state(s: &[f64]) -> Self;
    /// The env at a one-step case's state (of the given numpy dtype, when it matters).
    fn from_state_dtype(s: &[f64], _dtype: Option<&str>) -> Self {
        Self::from_state(s)
    }
    fn get_state(&self) -> Vec<f64>;
    fn current_observation(&self) -> Vec<f32>;
}

/// `Replayable` for envs with `with_state` / `state` / `observation` (and any items of their
/// own in braces).
macro_rules! replayable {
    ($($env:ident $({ $($extra:item)* })?),* $(,)?) => {
        $(impl Replayable for $env {
            fn from_state(s: &[f64]) -> Self {
                $env::with_state(s.try_into().unwrap())
            }
            fn get_state(&self) -> Vec<f64> {
                self.state().to_vec()
            }
            fn current_observation(&self) -> Vec<f32> {
                self.observation()
            }
            $($($extra)*)?
        })*
    };
}

replayable!(
    CartPole,
    MountainCar,
    Pendulum,
    Acrobot,
    // Episodes start from a float64 state (as Gymnasium's reset leaves it); one-step cases
    // also from float32 ones.
    MountainCarContinuous {
        fn from_state_dtype(s: &[f64], dtype: Option<&str>) -> Self {
            match dtype {
                Some("float32") => {
                    let s32: Vec<f32> = s.iter().map(|&v| v as f32).collect();
                    assert_eq!(s32.iter().map(|&v| v as f64).collect::<Vec<_>>(), s);
                    MountainCarContinuous::with_state_f32(s32.try_into().unwrap())
                }
                Some("float64") => Self::from_state(s),
                other => panic!("state_dtype {other:?}"),
            }
        }
    },
);

fn replay<E: Replayable>(fixture: &Fixture) -> Deviation {
    let mut d = Deviation::default();
    for case in &fixture.one_step {
        let mut env = E::from_state_dtype(&case.state, case.state_dtype.as_deref());
        let step = env.act(&case.action).unwrap();
        assert_eq!(
            step.reward, case.reward,
            "one-step reward from {:?}",
            case.state
        );
        assert_eq!(
            step.terminated, case.terminated,
            "one-step terminated from {:?}",
            case.state
        );
        assert!(!step.truncated);
        d.one_step_state = d
            .one_step_state
            .max(max_abs_diff(&env.get_state(), &case.next_state));
        assert_eq!(
            step.observation, case.observation,
            "one-step observation from {:?}",
            case.state
        );
    }
    replay_episodes(
        &fixture.episodes,
        fixture.max_episode_steps,
        E::from_state,
        &mut d,
    );
    d
}

/// Replays whole episodes, each from an env that `make` builds at the episode's initial
/// state, into `d`.
fn replay_episodes<E: Replayable>(
    episodes: &[Episode],
    max_episode_steps: usize,
    make: impl Fn(&[f64]) -> E,
    d: &mut Deviation,
) {
    for ep in episodes {
        let mut env = make(&ep.initial_state);
        assert_eq!(env.max_episode_steps(), max_episode_steps);
        d.reset_observation = d.reset_observation.max(max_abs_diff(
            &env.current_observation(),
            &ep.initial_observation,
        ));
        let mut terminated_before = false;
        for (t, rec) in ep.steps.iter().enumerate() {
            let step = env.act(&rec.action).unwrap();
            let at = || format!("{} at step {}", ep.description, t + 1);
            assert_eq!(step.reward, rec.reward, "reward, {}", at());
            assert_eq!(step.terminated, rec.terminated, "terminated, {}", at());
            assert_eq!(step.truncated, rec.truncated, "truncated, {}", at());
            d.rollout_state = d
                .rollout_state
                .max(max_abs_diff(&env.get_state(), &rec.state));
            d.rollout_observation = d
                .rollout_observation
                .max(max_abs_diff(&step.observation, &rec.observation));
            d.steps += 1;
            d.truncated += rec.truncated as usize;
            d.after_termination += terminated_before as usize;
            terminated_before |= rec.terminated;
        }
        d.terminated_episodes += terminated_before as usize;
    }
}

#[test]
fn cartpole_matches_gymnasium() {
    let fixture = load("cartpole.json");
    let d = replay::<CartPole>(&fixture);
    eprintln!("CartPole-v1 vs Gymnasium: {d:?}");
    assert!(d.one_step_state <= 1e-12, "{d:?}");
    assert!(d.rollout_state <= 1e-9, "{d:?}");
    assert_eq!(d.rollout_observation, 0.0, "{d:?}");
    // CartPole's reset observation is the float64 state rounded to float32.
    assert_eq!(d.reset_observation, 0.0, "{d:?}");
    assert!(
        d.truncated >= 5 && d.after_termination > 0,
        "fixture coverage: {d:?}"
    );
}

#[test]
fn acrobot_matches_gymnasium() {
    let fixture = load("acrobot.json");
    let d = replay::<Acrobot>(&fixture);
    eprintln!("Acrobot-v1 vs Gymnasium: {d:?}");
    assert!(d.one_step_state <= 1e-12, "{d:?}");
    assert!(d.rollout_state <= 1e-6, "{d:?}");
    assert!(d.rollout_observation <= 1e-6, "{d:?}");
    // After reset numpy computes cos/sin in float32: allow one float32 ulp.
    assert!(d.reset_observation <= 1e-7, "{d:?}");
    assert!(
        d.truncated >= 5 && d.after_termination > 0,
        "fixture coverage: {d:?}"
    );
}

/// Left-wall hits in the recorded episodes: steps that end at position -1.2 with velocity 0
/// from a state moving left.
fn wall_hits(episodes: &[Episode]) -> usize {
    episodes
        .iter()
        .map(|ep| {
            let mut prev = ep.initial_state.clone();
            let mut hits = 0;
            for rec in &ep.steps {
                hits += (rec.state == [-1.2, 0.0] && prev != [-1.2, 0.0]) as usize;
                prev = rec.state.clone();
            }
            hits
        })
        .sum()
}

#[test]
fn mountaincar_matches_gymnasium() {
    let fixture = load("mountaincar.json");
    assert_eq!(fixture.max_episode_steps, MountainCar::MAX_EPISODE_STEPS);
    let mut d = replay::<MountainCar>(&fixture);
    eprintln!("MountainCar-v0 vs Gymnasium: {d:?}");
    assert!(d.one_step_state <= 1e-12, "{d:?}");
    assert!(d.rollout_state <= 1e-9, "{d:?}");
    assert_eq!(d.rollout_observation, 0.0, "{d:?}");
    // The reset observation is the float64 state rounded to float32, as for CartPole.
    assert_eq!(d.reset_observation, 0.0, "{d:?}");
    assert!(
        d.truncated >= 5 && d.terminated_episodes >= 5 && d.after_termination > 0,
        "fixture coverage: {d:?}"
    );
    assert!(wall_hits(&fixture.episodes) >= 5, "fixture coverage");

    let gv = fixture
        .goal_velocity_episodes
        .expect("goal_velocity_episodes");
    assert!(gv.goal_velocity > 0.0);
    let before = d.terminated_episodes;
    replay_episodes(
        &gv.episodes,
        fixture.max_episode_steps,
        |s| MountainCar::from_state(s).with_goal_velocity(gv.goal_velocity),
        &mut d,
    );
    eprintln!("with goal_velocity {}: {d:?}", gv.goal_velocity);
    assert!(d.rollout_state <= 1e-9, "{d:?}");
    assert_eq!(d.rollout_observation, 0.0, "{d:?}");
    assert!(d.terminated_episodes > before, "fixture coverage: {d:?}");
}

#[test]
fn pendulum_matches_gymnasium() {
    let fixture = load("pendulum.json");
    assert_eq!(fixture.max_episode_steps, Pendulum::MAX_EPISODE_STEPS);
    let mut d = replay::<Pendulum>(&fixture);
    eprintln!("Pendulum-v1 vs Gymnasium: {d:?}");
    assert_eq!(
        (
            d.one_step_state,
            d.rollout_state,
            d.rollout_observation,
            d.reset_observation
        ),
        (0.0, 0.0, 0.0, 0.0),
        "{d:?}"
    );
    assert!(d.truncated >= 5, "fixture coverage: {d:?}");
    // Out-of-box actions (clipped) and states at the speed limit are recorded.
    let steps = || fixture.episodes.iter().flat_map(|e| &e.steps);
    let clipped = steps()
        .filter(|s| matches!(&s.action, Action::Box(a) if a[0].abs() > 2.0))
        .count();
    let at_limit = steps().filter(|s| s.state[1].abs() == 8.0).count();
    assert!(clipped > 100 && at_limit > 0, "fixture coverage");

    let g = fixture.g_episodes.expect("g_episodes");
    assert_ne!(g.g, 10.0);
    replay_episodes(
        &g.episodes,
        fixture.max_episode_steps,
        |s| Pendulum::from_state(s).with_g(g.g),
        &mut d,
    );
    eprintln!("with g {}: {d:?}", g.g);
    assert_eq!(
        (d.rollout_state, d.rollout_observation),
        (0.0, 0.0),
        "{d:?}"
    );
}

#[test]
fn mountaincar_continuous_matches_gymnasium() {
    let fixture = load("mountaincar_continuous.json");
    assert_eq!(
        fixture.max_episode_steps,
        MountainCarContinuous::MAX_EPISODE_STEPS
    );
    assert!(
        fixture
            .one_step
            .iter()
            .any(|c| c.state_dtype.as_deref() == Some("float32"))
    );
    let mut d = replay::<MountainCarContinuous>(&fixture);
    eprintln!("MountainCarContinuous-v0 vs Gymnasium: {d:?}");
    assert_eq!(
        (
            d.one_step_state,
            d.rollout_state,
            d.rollout_observation,
            d.reset_observation
        ),
        (0.0, 0.0, 0.0, 0.0),
        "{d:?}"
    );
    assert!(
        d.truncated >= 1 && d.terminated_episodes >= 5 && d.after_termination > 0,
        "fixture coverage: {d:?}"
    );
    // Left-wall hits: the velocity set to 0 at the (float32) wall from a state moving left.
    let walls: usize = fixture
        .episodes
        .iter()
        .map(|ep| {
            let mut prev = ep.initial_state.clone();
            let mut hits = 0;
            for rec in &ep.steps {
                hits += (rec.state == [-1.2f32 as f64, 0.0] && prev[1] < 0.0) as usize;
                prev = rec.state.clone();
            }
            hits
        })
        .sum();
    assert!(walls >= 2, "fixture coverage: {walls} wall hits");

    let gv = fixture
        .goal_velocity_episodes
        .expect("goal_velocity_episodes");
    let before = d.terminated_episodes;
    replay_episodes(
        &gv.episodes,
        fixture.max_episode_steps,
        |s| MountainCarContinuous::from_state(s).with_goal_velocity(gv.goal_velocity),
        &mut d,
    );
    eprintln!("with goal_velocity {}: {d:?}", gv.goal_velocity);
    assert_eq!(
        (d.rollout_state, d.rollout_observation),
        (0.0, 0.0),
        "{d:?}"
    );
    assert!(d.terminated_episodes > before, "fixture coverage: {d:?}");
}

#[test]
fn bit_exact_on_this_platform() {
    // glibc's cos/sin/pow are what numpy and Python's math call; on Linux/glibc the replay
    // is bit-exact.
    if !cfg!(all(target_os = "linux", target_env = "gnu")) {
        return;
    }
    let c = replay::<CartPole>(&load("cartpole.json"));
    let a = replay::<Acrobot>(&load("acrobot.json"));
    let m = replay::<MountainCar>(&load("mountaincar.json"));
    assert_eq!((c.one_step_state, c.rollout_state), (0.0, 0.0), "{c:?}");
    assert_eq!((m.one_step_state, m.rollout_state), (0.0, 0.0), "{m:?}");
    assert_eq!(
        (a.one_step_state, a.rollout_state, a.rollout_observation),
        (0.0, 0.0, 0.0),
        "{a:?}"
    );
}
