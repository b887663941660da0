//! Gymnasium envs with structured spaces and action masks through the bridge: masks from
//! `info["action_mask"]` and from an `action_masks()` method, MultiDiscrete actions with
//! per-component masks, Dict/Tuple/MultiBinary observations flattened as
//! `gymnasium.spaces.flatten` does, `env.observation_keys`, exact resume mid-episode, and
//! the refusals. The envs are defined in a module written by each test (`MODULE`).

mod common;
use common::{pythons, returns_of, write_config};
use pgrl::env::gymnasium::GymnasiumEnv;
use pgrl::env::{ActionSpace, Env};
use serde_json::{Value, json};
use std::path::Path;

/// The test envs. In `Gate` an action the mask forbids costs −100 and ends the episode;
/// the allowed ones earn +1 (action 1 is always allowed). `Pair` takes two choices
/// (MultiDiscrete([3, 2])) with a mask per component. `Shapes` has a Dict observation with
/// every flattenable kind of subspace; `Texty` one with a Text entry.
const MODULE: &str = r#"import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Gate(gym.Env):
    observation_space = spaces.Box(-1, 1, (2,), np.float32)
    action_space = spaces.Discrete(4)

    def __init__(self, source="info", flags=4):
        self.source, self.flags = source, flags

    def mask(self):
        m = np.array([self.t % 2 == 0, True, self.t % 3 == 0, self.t % 4 == 1], np.int8)
        return m[: self.flags]

    def obs(self):
        return np.array([self.t % 2, (self.t % 3) / 2], np.float32)

    def info(self):
        return {"action_mask": self.mask()} if self.source == "info" else {}

    def action_masks(self):
        if self.source != "method":
            raise AttributeError("action_masks")
        return self.mask()

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = int(self.np_random.integers(0, 6))
        return self.obs(), self.info()

    def step(self, a):
        mask = self.mask()
        legal = bool(a < len(mask) and mask[a])
        self.t += 1
        return self.obs(), (1.0 if legal else -100.0), not legal, False, self.info()


class MethodGate(Gate):
    def __init__(self):
        super().__init__("method")

    def action_masks(self):
        return self.mask()


class Pair(gym.Env):
    observation_space = spaces.Box(0, 5, (1,), np.float32)
    action_space = spaces.MultiDiscrete([3, 2])

    def action_masks(self):
        return (np.array([True, self.t % 2 == 0, True]), np.array([self.t % 3 != 0, True]))

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = int(self.np_random.integers(0, 6))
        return np.array([self.t % 6], np.float32), {}

    def step(self, a):
        first, second = self.action_masks()
        legal = bool(first[a[0]] and second[a[1]])
        self.t += 1
        reward = float(a[0] + a[1]) if legal else -100.0
        return np.array([self.t % 6], np.float32), reward, not legal, False, {}


class Shapes(gym.Env):
    observation_space = spaces.Dict({
        "pos": spaces.Box(-2, 2, (2,), np.float32),
        "flag": spaces.Discrete(3),
        "bits": spaces.MultiBinary(2),
        "nested": spaces.Tuple((spaces.Discrete(2), spaces.Box(0, 1, (1,), np.float32))),
    })
    action_space = spaces.Discrete(2)

    def sample(self):
        return {"pos": np.array([0.25, -1.0], np.float32), "flag": 2,
                "bits": np.array([1, 0], np.int8),
                "nested": (1, np.array([0.5], np.float32))}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return self.sample(), {}

    def step(self, a):
        return self.sample(), 0.0, True, False, {}


class Texty(gym.Env):
    observation_space = spaces.Dict({"x": spaces.Box(-1, 1, (1,), np.float32),
                                     "note": spaces.Text(5)})
    action_space = spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return {"x": np.zeros(1, np.float32), "note": "hi"}, {}

    def step(self, a):
        return {"x": np.ones(1, np.float32), "note": "ho"}, float(a), True, False, {}


for name, entry in [("Gate", Gate), ("MethodGate", MethodGate), ("Pair", Pair),
                    ("Shapes", Shapes), ("Texty", Texty)]:
    gym.register(f"{name}-v0", entry_point=entry, max_episode_steps=20)
gym.register("ShortGate-v0", entry_point=Gate, kwargs={"flags": 3}, max_episode_steps=20)
"#;

/// A temp dir holding the module, and `pgrl` run in it with the test venv.
struct Bench {
    dir: common::TempDir,
}

impl Bench {
    fn new() -> Self {
        let dir = common::tempdir();
        std::fs::write(dir.path().join("spaces_envs.py"), MODULE).unwrap();
        Self { dir }
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    fn pgrl(&self) -> common::Cmd {
        common::pgrl()
            .env("PGRL_PYTHON", &pythons().gym)
            .current_dir(self.path())
    }

    /// A small config of `algorithm` on `env` (a `spaces_envs:` id or a whole section).
    fn config(&self, name: &str, algorithm: &str, env: Value) -> std::path::PathBuf {
        let mut c = common::tiny_config(algorithm);
        c["env"] = match env {
            Value::String(id) => json!({ "gymnasium": format!("spaces_envs:{id}") }),
            section => section,
        };
        c["episodes"] = 40.into();
        common::set_algorithm_keys(&mut c, algorithm);
        if algorithm == "ppo" || algorithm == "a2c" {
            c["n_envs"] = 2.into();
        }
        write_config(self.path(), &format!("{name}.json"), &c)
    }

    fn train(&self, cfg: &Path, out: &str, extra: &[&str]) -> std::path::PathBuf {
        let out = self.path().join(out);
        self.pgrl()
            .args(["train", "-q"])
            .args(extra)
            .arg("--config")
            .arg(cfg)
            .arg("--out")
            .arg(&out)
            .assert()
            .success();
        out
    }

    /// `pgrl train` of `cfg`, which must be refused in one line holding `needles`, with
    /// nothing written.
    fn refused(&self, cfg: &Path, needles: &[&str]) {
        let out = self.path().join("refused");
        let run = self
            .pgrl()
            .args(["train", "-q", "--config"])
            .arg(cfg)
            .arg("--out")
            .arg(&out)
            .assert()
            .failure();
        common::one_line_error(run.get_output(), 2, needles);
        assert!(!out.exists(), "{} was written", out.display());
    }
}

fn all_returns(exp: &Path) -> Vec<f64> {
    (0..2)
        .flat_map(|k| returns_of(&exp.join(format!("run-{k}"))))
        .collect()
}

/// A mask from `info["action_mask"]` and one from an `action_masks()` method keep every
/// algorithm to the allowed actions (no episode pays −100); with `"action_mask": "off"`
/// the same runs take forbidden ones.
#[test]
fn gymnasium_masks_from_info_and_method_keep_training_legal() {
    let bench = Bench::new();
    for (env, algorithm) in [
        ("Gate-v0", "reinforce"),
        ("Gate-v0", "ppo"),
        ("MethodGate-v0", "actor-critic"),
        ("MethodGate-v0", "a2c"),
    ] {
        let cfg = bench.config(&format!("{env}-{algorithm}"), algorithm, json!(env));
        let masked = bench.train(&cfg, &format!("{env}-{algorithm}"), &[]);
        let illegal = all_returns(&masked).iter().filter(|&&r| r < -50.0).count();
        assert_eq!(illegal, 0, "{env} {algorithm}");
        let off = bench.train(
            &cfg,
            &format!("{env}-{algorithm}-off"),
            &["--set", "env.action_mask=off"],
        );
        let illegal = all_returns(&off).iter().filter(|&&r| r < -50.0).count();
        assert!(
            illegal > 0,
            "{env} {algorithm}: no forbidden action without masks"
        );
        let eval = bench
            .pgrl()
            .args(["eval", "--episodes", "4", "--json"])
            .arg(&masked)
            .assert()
            .success();
        let text = String::from_utf8_lossy(&eval.get_output().stdout).to_string();
        assert!(
            !text.contains("-100") && !text.contains("-9"),
            "{env}: {text}"
        );
    }
}

/// MultiDiscrete actions with a mask per component (a tuple from `action_masks()`) train
/// with PPO and A2C, keep to the allowed choices, and resume exactly mid-episode.
#[test]
fn multidiscrete_actions_with_masks_train_and_resume_exactly() {
    let bench = Bench::new();
    for algorithm in ["ppo", "a2c"] {
        let cfg = bench.config(&format!("pair-{algorithm}"), algorithm, json!("Pair-v0"));
        let straight = bench.train(&cfg, &format!("pair-{algorithm}"), &[]);
        assert!(
            all_returns(&straight).iter().all(|&r| r >= 0.0),
            "{algorithm}: a forbidden choice"
        );
        let split = bench.train(
            &cfg,
            &format!("pair-{algorithm}-split"),
            &["--episodes", "13"],
        );
        bench
            .pgrl()
            .args(["resume", "-q", "--episodes", "40"])
            .arg(&split)
            .assert()
            .success();
        // (Bit for bit: the returns and the update's diagnostics.)
        for k in 0..2 {
            let run = format!("run-{k}");
            let metrics = |exp: &Path| common::read_json(&exp.join(&run).join("metrics.json"));
            let (a, b) = (metrics(&straight), metrics(&split));
            for key in ["returns", "lengths", "entropy", "actor_loss", "approx_kl"] {
                assert_eq!(a[key], b[key], "{algorithm} {run} {key}");
            }
        }
    }
    let gaussian = bench.config("pair-gaussian", "ppo", json!("Pair-v0"));
    let mut c = common::read_json(&gaussian);
    c["policy"]["distribution"] = "gaussian".into();
    let gaussian = write_config(bench.path(), "pair-gaussian.json", &c);
    bench.refused(
        &gaussian,
        &["\"gaussian\" needs continuous actions", "[3, 2]"],
    );
    let reinforce = bench.config("pair-reinforce", "reinforce", json!("Pair-v0"));
    bench.refused(&reinforce, &["multi-discrete", "\"a2c\" or \"ppo\""]);
}

/// A Dict observation of Box, Discrete, MultiBinary and a nested Tuple is flattened as
/// `gymnasium.spaces.flatten` does (keys in the space's sorted order; Discrete one-hot),
/// and `env.observation_keys` keeps the keys asked for, in their order.
#[test]
fn dict_and_tuple_observations_are_flattened_as_gymnasium_does() {
    let bench = Bench::new();
    // A python that finds the module.
    let python = common::script(
        bench.path(),
        "python",
        &format!(
            "#!/bin/sh\nPYTHONPATH={} exec {} \"$@\"\n",
            bench.path().display(),
            pythons().gym.display()
        ),
    );
    let start = |keys: Option<&[String]>| {
        let mut envs = GymnasiumEnv::start_many_with_keys(
            &python,
            "spaces_envs:Shapes-v0",
            &json!({}),
            1,
            keys,
            false,
            1,
        );
        envs.as_mut()
            .map(|e| e.pop().unwrap())
            .unwrap_or_else(|e| panic!("{e:#}"))
    };
    let mut env = start(None);
    let obs = env.reset(&mut pgrl::rng::stream(0, 0)).unwrap();
    // bits [1, 0]; flag 2 of 3; nested (1 of 2, [0.5]); pos [0.25, -1].
    assert_eq!(obs, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.5, 0.25, -1.0]);
    let flat = std::process::Command::new(&pythons().gym)
        .current_dir(bench.path())
        .args([
            "-c",
            "import json, numpy as np, spaces_envs as m\nfrom gymnasium import spaces\n\
             e = m.Shapes()\n\
             print(json.dumps([float(v) for v in spaces.flatten(e.observation_space, e.sample())]))",
        ])
        .output()
        .unwrap();
    let gym: Vec<f32> = serde_json::from_slice(&flat.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&flat.stderr)));
    assert_eq!(obs, gym, "the order of gymnasium.spaces.flatten");
    assert_eq!(env.action_space(), ActionSpace::Discrete(2));
    let keys = ["pos".to_string(), "flag".to_string()];
    let mut env = start(Some(&keys));
    assert_eq!(env.observation_dim(), 5);
    let obs = env.reset(&mut pgrl::rng::stream(0, 0)).unwrap();
    assert_eq!(obs, [0.25, -1.0, 0.0, 0.0, 1.0]);
    // And a config trains on it.
    let cfg = bench.config(
        "shapes",
        "ppo",
        json!({"gymnasium": "spaces_envs:Shapes-v0", "observation_keys": ["nested", "bits"]}),
    );
    let exp = bench.train(&cfg, "shapes", &[]);
    assert!(returns_of(&exp.join("run-0")).len() >= 40);
}

/// The refusals, each one line with exit 2 and nothing written: a subspace that cannot be
/// flattened (naming its key, with the hint), `env.observation_keys` naming a missing key,
/// and an env whose mask has the wrong length.
#[test]
fn structured_spaces_refusals() {
    let bench = Bench::new();
    let texty = bench.config("texty", "reinforce", json!("Texty-v0"));
    bench.refused(
        &texty,
        &["note (Text) cannot be flattened", "env.observation_keys"],
    );
    let missing = bench.config(
        "missing",
        "reinforce",
        json!({"gymnasium": "spaces_envs:Texty-v0", "observation_keys": ["x", "y"]}),
    );
    bench.refused(&missing, &["env.observation_keys", "no key 'y'", "note, x"]);
    let kept = bench.config(
        "kept",
        "reinforce",
        json!({"gymnasium": "spaces_envs:Texty-v0", "observation_keys": ["x"]}),
    );
    bench.train(&kept, "kept", &[]);
    let short = bench.config("short", "ppo", json!("ShortGate-v0"));
    bench.refused(
        &short,
        &[
            "an action mask of 3 flags",
            "4 discrete actions need 4",
            "reset",
        ],
    );
    // With the masks off, the env's masks are not looked at.
    bench.train(&short, "short-off", &["--set", "env.action_mask=off"]);
}
