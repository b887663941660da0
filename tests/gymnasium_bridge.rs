//! Gymnasium envs through pgrl's Python bridge (`pgrl::env::gymnasium`).
//!
//! Self-contained on a machine with `python3` (venv + pip) and PyPI: the first test to run
//! creates `target/tmp/gym-venv` with `scripts/requirements.txt` (the pinned gymnasium) and
//! a bare venv without gymnasium, under a file lock so that concurrent test processes
//! build them once; a marker holding the requirements' text says the venv is complete.

mod common;

use pgrl::env::gymnasium::{self, GymnasiumEnv, NO_TIME_LIMIT};
use pgrl::env::{ActionSpace, Env, InvalidAction, Pendulum, Step};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::pythons;

fn start(id: &str, kwargs: serde_json::Value) -> GymnasiumEnv {
    GymnasiumEnv::start_with_python(&pythons().gym, id, &kwargs)
        .unwrap_or_else(|e| panic!("{id}: {e:#}"))
}

/// The start error's message, required to be one line.
fn start_error(python: &Path, id: &str, kwargs: serde_json::Value) -> String {
    let msg = match GymnasiumEnv::start_with_python(python, id, &kwargs) {
        Ok(_) => panic!("{id} started"),
        Err(e) => format!("{e:#}"),
    };
    assert!(!msg.contains('\n'), "not one line: {msg}");
    msg
}

/// A linear controller that keeps CartPole up for the whole 500 steps.
fn balance(obs: &[f32]) -> usize {
    usize::from(0.1 * obs[0] + 0.5 * obs[1] + 10.0 * obs[2] + 2.0 * obs[3] > 0.0)
}

fn one_hot_index(obs: &[f32]) -> usize {
    assert_eq!(obs.iter().filter(|&&v| v == 1.0).count(), 1, "{obs:?}");
    assert_eq!(
        obs.iter().filter(|&&v| v == 0.0).count(),
        obs.len() - 1,
        "{obs:?}"
    );
    obs.iter().position(|&v| v == 1.0).unwrap()
}

#[test]
fn spaces_and_time_limits_of_classic_control() {
    for (id, obs_dim, actions, cap) in [
        ("CartPole-v1", 4, 2, 500),
        ("MountainCar-v0", 2, 3, 200),
        ("Acrobot-v1", 6, 3, 500),
    ] {
        let env = start(id, json!({}));
        assert_eq!(
            (
                env.observation_dim(),
                env.num_actions(),
                env.max_episode_steps()
            ),
            (obs_dim, actions, cap),
            "{id}"
        );
        assert_eq!(env.gymnasium_version(), "1.4.0");
    }
    let env = start("CartPole-v1", json!({"max_episode_steps": -1}));
    assert_eq!(env.max_episode_steps(), NO_TIME_LIMIT);
    assert_eq!(gymnasium::probe(&pythons().gym).as_deref(), Ok("1.4.0"));
}

#[test]
fn cartpole_truncates_at_500_and_terminates_when_it_falls() {
    let mut env = start("CartPole-v1", json!({}));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut obs = env.reset(&mut rng).unwrap();
    for t in 1..=500 {
        let s = env.step(balance(&obs)).unwrap();
        assert!(!s.terminated, "fell at step {t}");
        assert_eq!(s.truncated, t == 500, "step {t}");
        assert_eq!(s.reward, 1.0);
        obs = s.observation;
    }
    // Pushing one way only: the pole falls within a few dozen steps.
    env.reset(&mut rng).unwrap();
    let mut t = 0;
    let last = loop {
        t += 1;
        let s = env.step(1).unwrap();
        if s.terminated || s.truncated {
            break s;
        }
    };
    assert!(
        last.terminated && !last.truncated && t < 100,
        "{t} {last:?}"
    );

    let mut env = start("CartPole-v1", json!({"max_episode_steps": 10}));
    assert_eq!(env.max_episode_steps(), 10);
    let mut obs = env.reset(&mut rng).unwrap();
    for t in 1..=10 {
        let s = env.step(balance(&obs)).unwrap();
        assert_eq!((s.terminated, s.truncated), (false, t == 10), "step {t}");
        obs = s.observation;
    }
}

/// Three episodes with random actions; the env RNG seeds the resets.
fn trajectory(env: &mut dyn Env, env_rng: &mut dyn Rng) -> Vec<(Vec<f32>, Vec<Step>)> {
    let mut actions = ChaCha8Rng::seed_from_u64(99);
    (0..3)
        .map(|_| {
            let first = env.reset(env_rng).unwrap();
            let mut steps = Vec::new();
            loop {
                let s = env
                    .step(actions.random_range(0..env.num_actions()))
                    .unwrap();
                let done = s.terminated || s.truncated;
                steps.push(s);
                if done {
                    break (first, steps);
                }
            }
        })
        .collect()
}

#[test]
fn same_env_rng_gives_the_same_trajectories() {
    for id in ["CartPole-v1", "FrozenLake-v1"] {
        let a = trajectory(&mut start(id, json!({})), &mut ChaCha8Rng::seed_from_u64(5));
        let b = trajectory(&mut start(id, json!({})), &mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(a, b, "{id}");
    }
    // A resumed run: a fresh bridge continuing from the RNG's state reproduces the rest.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut env = start("CartPole-v1", json!({}));
    let whole: Vec<_> = (0..2)
        .flat_map(|_| trajectory(&mut env, &mut rng))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let first = trajectory(&mut env, &mut rng);
    let second = trajectory(&mut start("CartPole-v1", json!({})), &mut rng);
    assert_eq!(whole, [first, second].concat());

    let mut firsts = |seed| {
        trajectory(&mut env, &mut ChaCha8Rng::seed_from_u64(seed))[0]
            .0
            .clone()
    };
    assert_ne!(firsts(5), firsts(6));
}

/// Copies of an env started together share one child, yet each steps, resets and is seeded
/// as if it had its own, in batches (`act_all`) of whichever copies are in an episode; a
/// refused action leaves every copy as it was.
#[test]
fn copies_in_one_child_step_as_if_each_had_its_own() {
    copies_step_as_if_each_had_its_own(1);
}

/// The same, with the copies spread over three children (`env.workers`): each batch goes
/// to every child before any reply is read, and every copy's steps keep their bits.
#[test]
fn copies_spread_over_children_step_as_if_each_had_its_own() {
    copies_step_as_if_each_had_its_own(3);
}

fn copies_step_as_if_each_had_its_own(workers: usize) {
    let python = &pythons().gym;
    let alone: Vec<_> = (0..3)
        .map(|k| {
            trajectory(
                &mut start("CartPole-v1", json!({})),
                &mut ChaCha8Rng::seed_from_u64(k),
            )
        })
        .collect();
    let copies = GymnasiumEnv::start_many_with_keys(
        python,
        "CartPole-v1",
        &json!({}),
        3,
        None,
        false,
        workers,
    )
    .unwrap();
    let mut pids: Vec<u32> = copies.iter().map(|e| e.child_pid()).collect();
    pids.dedup();
    assert_eq!(pids.len(), workers, "{pids:?}");
    let mut envs: Vec<Box<dyn Env>> = copies
        .into_iter()
        .map(|e| Box::new(e) as Box<dyn Env>)
        .collect();
    // Each copy's three episodes, stepped together while all are in an episode.
    let mut rngs: Vec<ChaCha8Rng> = (0..3).map(ChaCha8Rng::seed_from_u64).collect();
    let mut actions: Vec<ChaCha8Rng> = (0..3).map(|_| ChaCha8Rng::seed_from_u64(99)).collect();
    let mut got: Vec<Vec<(Vec<f32>, Vec<Step>)>> = vec![Vec::new(); 3];
    let mut live: Vec<Option<(Vec<f32>, Vec<Step>)>> = (0..3)
        .map(|k| Some((envs[k].reset(&mut rngs[k]).unwrap(), Vec::new())))
        .collect();
    while live.iter().any(Option::is_some) {
        let ks: Vec<usize> = (0..3).filter(|&k| live[k].is_some()).collect();
        let chosen: Vec<pgrl::env::Action> = ks
            .iter()
            .map(|&k| pgrl::env::Action::Discrete(actions[k].random_range(0..2)))
            .collect();
        let mut batch: Vec<Box<dyn Env>> = Vec::new();
        let mut order = Vec::new();
        for &k in &ks {
            batch.push(std::mem::replace(&mut envs[k], Box::new(Pendulum::new())));
            order.push(k);
        }
        let refused = pgrl::env::act_all(&mut batch[..1], &[&pgrl::env::Action::Discrete(7)]);
        assert!(refused[0].is_err());
        let steps = pgrl::env::act_all(&mut batch, &chosen.iter().collect::<Vec<_>>());
        for ((k, env), step) in order.into_iter().zip(batch).zip(steps) {
            envs[k] = env;
            let step = step.unwrap();
            let done = step.terminated || step.truncated;
            let (_, steps) = live[k].as_mut().unwrap();
            steps.push(step);
            if done {
                got[k].push(live[k].take().unwrap());
                if got[k].len() < 3 {
                    live[k] = Some((envs[k].reset(&mut rngs[k]).unwrap(), Vec::new()));
                }
            }
        }
    }
    assert_eq!(got, alone);
}

#[test]
fn reset_seed_and_observations_match_gymnasium_itself() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let seed = rng.clone().next_u64();
    let actions = [0, 1, 1, 0, 1, 1, 1, 0];
    let mut env = start("CartPole-v1", json!({}));
    let mut ours = vec![env.reset(&mut rng).unwrap()];
    for &a in &actions {
        ours.push(env.step(a).unwrap().observation);
    }
    // The full u64 goes to reset(seed=...), and float32 observations come back unchanged.
    let script = format!(
        "import gymnasium as gym\n\
         e = gym.make('CartPole-v1')\n\
         o, _ = e.reset(seed={seed})\n\
         assert o.dtype.name == 'float32'\n\
         print(repr(o.tolist()))\n\
         for a in {actions:?}:\n    print(repr(e.step(a)[0].tolist()))\n"
    );
    let out = Command::new(&pythons().gym)
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs: Vec<Vec<f32>> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<Vec<f64>>(l)
                .unwrap()
                .iter()
                .map(|&v| v as f32)
                .collect()
        })
        .collect();
    assert_eq!(ours, theirs);
}

#[test]
fn discrete_observations_are_one_hot() {
    let mut env = start("FrozenLake-v1", json!({"is_slippery": false}));
    assert_eq!(
        (
            env.observation_dim(),
            env.num_actions(),
            env.max_episode_steps()
        ),
        (16, 4, 100)
    );
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Map "SFFF/FHFH/FFFH/HFFG"; actions 0 left, 1 down, 2 right, 3 up.
    assert_eq!(one_hot_index(&env.reset(&mut rng).unwrap()), 0);
    let s = env.step(2).unwrap();
    assert_eq!(
        (one_hot_index(&s.observation), s.reward, s.terminated),
        (1, 0.0, false)
    );
    let s = env.step(1).unwrap();
    assert_eq!(
        (one_hot_index(&s.observation), s.terminated),
        (5, true),
        "a hole"
    );

    env.reset(&mut rng).unwrap();
    let path: Vec<_> = [1, 1, 2, 1, 2, 2].map(|a| env.step(a).unwrap()).into();
    let states: Vec<_> = path.iter().map(|s| one_hot_index(&s.observation)).collect();
    assert_eq!(states, [4, 8, 9, 13, 14, 15]);
    let last = path.last().unwrap();
    assert_eq!(
        (last.reward, last.terminated, last.truncated),
        (1.0, true, false)
    );

    let mut slippery = start("FrozenLake-v1", json!({}));
    for (first, steps) in trajectory(&mut slippery, &mut rng) {
        one_hot_index(&first);
        for s in &steps {
            one_hot_index(&s.observation);
        }
    }
}

#[test]
fn unknown_ids_and_bad_kwargs_are_refused() {
    let gym = &pythons().gym;
    let msg = start_error(gym, "Foo-v9", json!({}));
    assert!(
        msg.starts_with("gymnasium env \"Foo-v9\": unknown id ("),
        "{msg}"
    );
    let msg = start_error(gym, "CartPole-v9", json!({}));
    assert!(msg.contains("unknown id") && msg.contains("v1"), "{msg}");
    let msg = start_error(gym, "CartPole-v1", json!({"no_such_option": 1}));
    assert!(
        msg.contains("gym.make failed: TypeError") && msg.contains("no_such_option"),
        "{msg}"
    );
    let msg = start_error(gym, "CartPole-v1", json!([1]));
    assert!(msg.contains("kwargs must be a JSON object"), "{msg}");
}

#[test]
fn missing_python_or_gymnasium_is_refused() {
    let bare = &pythons().bare;
    let msg = start_error(bare, "CartPole-v1", json!({}));
    assert!(
        msg.starts_with("gymnasium env \"CartPole-v1\": gymnasium is not installed for ")
            && msg.ends_with(" (pip install gymnasium)"),
        "{msg}"
    );
    let probe = gymnasium::probe(bare).unwrap_err();
    assert!(
        probe.starts_with("gymnasium is not installed for "),
        "{probe}"
    );

    let msg = start_error(Path::new("/nonexistent/python3"), "CartPole-v1", json!({}));
    assert!(
        msg.contains("/nonexistent/python3 not found (check PGRL_PYTHON)"),
        "{msg}"
    );
    assert!(gymnasium::probe("/nonexistent/python3").is_err());
}

#[cfg(unix)]
#[test]
fn a_child_that_is_not_the_bridge_is_refused_with_its_stderr() {
    let msg = start_error(Path::new("/bin/false"), "CartPole-v1", json!({}));
    assert!(
        msg.contains("exited before the handshake (exit status: 1)"),
        "{msg}"
    );

    use std::os::unix::fs::PermissionsExt;
    let fake = Path::new(env!("CARGO_TARGET_TMPDIR")).join("gym-fake-python.sh");
    std::fs::write(&fake, "#!/bin/sh\necho 'Traceback (most recent call last):' >&2\necho 'SomeError: boom' >&2\nexit 3\n").unwrap();
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let msg = start_error(&fake, "CartPole-v1", json!({}));
    assert!(
        msg.ends_with(
            "exited before the handshake (exit status: 3); last stderr line: SomeError: boom"
        ),
        "{msg}"
    );
}

/// Runs one of the tests below in a child test process with the given environment, since
/// `PGRL_PYTHON` and `PATH` are process-wide.
fn rerun_with(test: &str, vars: &[(&str, &std::ffi::OsStr)]) {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([test, "--exact", "--include-ignored", "--test-threads=1"])
        .env_remove("PGRL_PYTHON")
        .env("PGRL_GYM_TEST_CHILD", "1");
    for (k, v) in vars {
        cmd.env(k, v);
    }
    let out = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "{stdout}"
    );
}

#[test]
fn pgrl_python_selects_the_interpreter() {
    let gym = pythons().gym.as_os_str();
    rerun_with("pgrl_python_child", &[("PGRL_PYTHON", gym)]);
    rerun_with(
        "pgrl_python_child",
        &[("PGRL_PYTHON", "/nonexistent/python3".as_ref())],
    );
    let empty = Path::new(env!("CARGO_TARGET_TMPDIR")).join("gym-empty-path");
    std::fs::create_dir_all(&empty).unwrap();
    rerun_with("pgrl_python_child", &[("PATH", empty.as_os_str())]);
}

#[test]
#[ignore = "run by pgrl_python_selects_the_interpreter"]
fn pgrl_python_child() {
    if std::env::var_os("PGRL_GYM_TEST_CHILD").is_none() {
        return;
    }
    let result = GymnasiumEnv::start("CartPole-v1", &json!({}));
    match std::env::var("PGRL_PYTHON").ok().as_deref() {
        Some("/nonexistent/python3") => {
            let msg = format!("{:#}", result.err().unwrap());
            assert_eq!(
                msg,
                "gymnasium env \"CartPole-v1\": Python interpreter /nonexistent/python3 \
                 not found (check PGRL_PYTHON)"
            );
        }
        Some(_) => assert_eq!(result.unwrap().observation_dim(), 4),
        None => {
            let msg = format!("{:#}", result.err().unwrap());
            assert_eq!(
                msg,
                "gymnasium env \"CartPole-v1\": python3 not found (set PGRL_PYTHON)"
            );
        }
    }
}

#[test]
fn invalid_actions_and_env_exceptions_are_errors_and_the_env_survives() {
    let mut env = start("CartPole-v1", json!({}));
    let msg = format!("{:#}", env.step(0).unwrap_err());
    assert!(
        msg.starts_with("gymnasium env \"CartPole-v1\": step raised ResetNeeded"),
        "{msg}"
    );
    let err = env.step(2).unwrap_err();
    assert_eq!(
        err.downcast_ref::<InvalidAction>(),
        Some(&InvalidAction {
            action: 2,
            num_actions: 2
        })
    );
    env.reset(&mut ChaCha8Rng::seed_from_u64(0)).unwrap();
    assert_eq!(env.step(1).unwrap().observation.len(), 4);
}

#[cfg(unix)]
#[test]
fn a_killed_child_makes_the_next_call_fail_with_its_last_stderr_line() {
    let mut env = start("CartPole-v1", json!({}));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    env.reset(&mut rng).unwrap();
    // Stepping past termination makes gymnasium warn on stderr.
    while !env.step(1).unwrap().terminated {}
    env.step(1).unwrap();
    common::run_ok(Command::new("kill").args(["-KILL", &env.child_pid().to_string()]));
    // Not the reply timeout (60 s by default): a dead child is noticed at once. The bound
    // is loose so that a loaded machine cannot fail it.
    let t0 = Instant::now();
    let msg = format!("{:#}", env.step(0).unwrap_err());
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());
    assert!(
        msg.starts_with(
            "gymnasium env \"CartPole-v1\": the Python child was killed (signal: 9 (SIGKILL)) \
             during step; last stderr line: "
        ) && msg.contains("terminated = True"),
        "{msg}"
    );
    assert!(!msg.contains('\n') && !msg.contains('\u{1b}'), "{msg}");
    let again = format!("{:#}", env.reset(&mut rng).unwrap_err());
    assert_eq!(again, msg);
}

/// Ctrl-C and SIGTERM can reach the whole process group; pgrl then finishes the episode
/// and checkpoints, so the child must survive them.
#[cfg(unix)]
#[test]
fn the_child_ignores_sigint_and_sigterm() {
    let mut env = start("CartPole-v1", json!({}));
    env.reset(&mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    // An ignored signal is discarded when it is sent, so the step after it needs no wait.
    assert!(common::ignores_stop_signals(env.child_pid()));
    for signal in ["-INT", "-TERM"] {
        common::run_ok(Command::new("kill").args([signal, &env.child_pid().to_string()]));
        assert_eq!(env.step(0).unwrap().observation.len(), 4, "{signal}");
    }
}

#[cfg(target_os = "linux")]
#[test]
fn drop_reaps_the_child() {
    let env = start("CartPole-v1", json!({}));
    let proc = PathBuf::from(format!("/proc/{}", env.child_pid()));
    assert!(proc.exists());
    drop(env);
    assert!(!proc.exists(), "the child is still there (or a zombie)");
}

/// A config with `"env": {"gymnasium": ...}` trains through `pgrl train` (on two worker
/// processes, each run with its own Python child), resumes exactly, and an unknown id is
/// refused in one line (exit 2) before any run starts.
#[test]
fn pgrl_trains_and_resumes_a_gymnasium_env_exactly() {
    let python = &pythons().gym;
    let tmp = common::tempdir();
    let mut c = common::tiny_config("actor-critic");
    c["env"] = json!({"gymnasium": "CartPole-v1", "max_episode_steps": 60});
    c["episodes"] = 12.into();
    c["checkpoint_every"] = 4.into();
    let cfg = common::write_config(tmp.path(), "c.json", &c);
    let (straight, split) = (tmp.path().join("straight"), tmp.path().join("split"));
    let train = |out: &Path, extra: &[&str]| {
        common::pgrl()
            .env("PGRL_PYTHON", python)
            .args(["train", "-q"])
            .args(extra)
            .arg("--config")
            .arg(&cfg)
            .arg("--out")
            .arg(out)
            .assert()
            .success();
    };
    train(&straight, &["--jobs", "2"]);
    train(&split, &["--jobs", "1", "--episodes", "5"]);
    common::pgrl()
        .env("PGRL_PYTHON", python)
        .args(["resume", "-q", "--episodes", "12"])
        .arg(&split)
        .assert()
        .success();
    for k in 0..2 {
        let a = common::returns_of(&straight.join(format!("run-{k}")));
        assert_eq!(a.len(), 12);
        assert!(a.iter().all(|&r| r <= 60.0), "capped at 60 steps: {a:?}");
        assert_eq!(
            a,
            common::returns_of(&split.join(format!("run-{k}"))),
            "run {k}"
        );
    }

    c["env"] = json!({"gymnasium": "NoSuchEnv-v9"});
    let cfg = common::write_config(tmp.path(), "bad.json", &c);
    let out = tmp.path().join("bad");
    let assert = common::pgrl()
        .env("PGRL_PYTHON", python)
        .args(["train", "-q", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .assert()
        .code(2);
    let err = String::from_utf8_lossy(&assert.get_output().stderr).to_string();
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("NoSuchEnv-v9") && err.contains("unknown id"),
        "{err}"
    );
    assert!(!out.join("run-0").exists(), "nothing trained");
}

/// The Python children of process `pid` running the bridge.
fn bridge_children(pid: u32) -> usize {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return 0;
    };
    entries
        .flatten()
        .filter(|e| {
            let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
            let ppid = stat
                .rsplit(')')
                .next()
                .and_then(|rest| rest.split_whitespace().nth(1));
            let cmdline = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
            ppid == Some(&pid.to_string()) && String::from_utf8_lossy(&cmdline).contains("python")
        })
        .count()
}

/// A small Gymnasium CartPole config of `algorithm` with `n_envs` envs per run.
fn bridge_config(algorithm: &str, n_envs: usize, episodes: usize) -> Value {
    let mut c = common::tiny_config(algorithm);
    c["env"] = json!({"gymnasium": "CartPole-v1", "max_episode_steps": 60});
    c["episodes"] = episodes.into();
    c["n_envs"] = n_envs.into();
    c["checkpoint_every"] = 1.into();
    common::set_algorithm_keys(&mut c, algorithm);
    c
}

/// `pgrl train -q --config CFG --out OUT [extra]` with the bridge's venv, which must succeed.
fn train_bridged(python: &Path, cfg: &Path, out: &Path, extra: &[&str]) {
    common::pgrl()
        .env("PGRL_PYTHON", python)
        .args(["train", "-q", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .args(extra)
        .assert()
        .success();
}

/// Runs `runs` of experiments `a` and `b` recorded the same episodes and diagnostics.
/// (Not `common::same_runs`: loading the weights would start a child without the venv.)
fn same_metrics(a: &Path, b: &Path, runs: usize, what: &str) {
    for k in 0..runs {
        let run = format!("run-{k}/metrics.json");
        let (ma, mb) = (
            common::read_json(&a.join(&run)),
            common::read_json(&b.join(&run)),
        );
        for key in [
            "returns",
            "lengths",
            "episodes",
            "env_steps",
            "entropy",
            "actor_loss",
        ] {
            assert_eq!(ma[key], mb[key], "{what} run {k}: {key}");
        }
    }
}

/// Every algorithm on 1 and on 8 Gymnasium envs per run: a run's envs live in one child; a
/// run killed mid-training (mid-episode where its checkpoints can be: a rollout run's, and
/// actor-critic's with several envs) resumes to the bits of a run never stopped; and runs
/// trained as one cohort equal the same runs trained alone. Also ppo with stacked frames and
/// recurrent networks on 4 envs.
#[test]
fn every_algorithm_trains_one_and_eight_gymnasium_envs_resumes_and_batches_exactly() {
    let python = &pythons().gym;
    let tmp = common::tempdir();
    let mut cases: Vec<(&str, usize, bool)> = [
        "reinforce",
        "actor-critic",
        "actor-critic-traces",
        "a2c",
        "ppo",
    ]
    .iter()
    .flat_map(|&a| [(a, 1, false), (a, 8, false)])
    .collect();
    // Memory on a Gymnasium env: stacked frames and recurrent networks.
    cases.push(("ppo", 4, true));
    let with_memory = |mut c: serde_json::Value, memory: bool| {
        if memory {
            c["env"]["frame_stack"] = 2.into();
            for net in ["policy", "value"] {
                c[net]["recurrent"] = json!({"kind": "gru", "hidden": 8});
            }
        }
        c
    };
    for (algorithm, n_envs, memory) in cases {
        {
            let name = format!(
                "{algorithm}-{n_envs}{}",
                if memory { "-memory" } else { "" }
            );
            let mut c = with_memory(bridge_config(algorithm, n_envs, 60), memory);
            c["runs"] = 1.into();
            let cfg = common::write_config(tmp.path(), &format!("{name}.json"), &c);
            let killed = tmp.path().join(format!("{name}-killed"));
            let mut child = Command::new(common::bin())
                .env("PGRL_PYTHON", python)
                .args(["train", "-q", "--jobs", "1", "--config"])
                .arg(&cfg)
                .arg("--out")
                .arg(&killed)
                .stdout(std::process::Stdio::null())
                .spawn()
                .unwrap();
            let ckpt = killed.join("run-0/checkpoint.pgrl");
            let needs_mid_episode =
                algorithm != "reinforce" && !(algorithm.starts_with("actor-critic") && n_envs == 1);
            common::wait_for_marker(&mut child, || {
                pgrl::checkpoint::load_state(&ckpt).is_ok_and(|s| {
                    s.record.episodes >= 16
                        && (!needs_mid_episode
                            || s.rollout
                                .is_some_and(|r| r.envs.iter().any(|e| !e.actions.is_empty())))
                })
            });
            let live_children = bridge_children(child.id());
            child.kill().unwrap();
            child.wait().unwrap();
            assert_eq!(live_children, 1, "{name}: one child holds the run's envs");
            let state = pgrl::checkpoint::load_state(&ckpt).unwrap();
            assert!(state.record.episodes < 60, "{name}: killed too late");
            common::pgrl()
                .env("PGRL_PYTHON", python)
                .args(["resume", "-q"])
                .arg(&killed)
                .assert()
                .success();
            let straight = tmp.path().join(format!("{name}-straight"));
            train_bridged(python, &cfg, &straight, &[]);
            same_metrics(&straight, &killed, 1, &format!("{name} resumed"));

            let mut c = with_memory(bridge_config(algorithm, n_envs, 16), memory);
            c["runs"] = 3.into();
            let cfg = common::write_config(tmp.path(), &format!("{name}-3.json"), &c);
            let (cohort, alone) = (
                tmp.path().join(format!("{name}-cohort")),
                tmp.path().join(format!("{name}-alone")),
            );
            train_bridged(
                python,
                &cfg,
                &cohort,
                &["--jobs", "1", "--set", "batched=true"],
            );
            train_bridged(
                python,
                &cfg,
                &alone,
                &["--jobs", "1", "--set", "batched=false"],
            );
            same_metrics(&cohort, &alone, 3, &format!("{name} cohort"));
        }
    }
}

/// An env registered without a time limit (CliffWalking-v1: walking up from the start never
/// ends an episode) gets pgrl's default cap of 10,000 steps; an explicit
/// `max_episode_steps` (here -1: none) is the user's choice and stays.
#[test]
fn an_env_without_a_time_limit_gets_the_default_cap() {
    let mut env = start("CliffWalking-v1", json!({}));
    assert_eq!(
        env.max_episode_steps(),
        gymnasium::DEFAULT_MAX_EPISODE_STEPS
    );
    env.reset(&mut ChaCha8Rng::seed_from_u64(5)).unwrap();
    for t in 1..=gymnasium::DEFAULT_MAX_EPISODE_STEPS {
        let s = env.step(0).unwrap();
        assert!(!s.terminated, "step {t}");
        assert_eq!(
            s.truncated,
            t == gymnasium::DEFAULT_MAX_EPISODE_STEPS,
            "step {t}"
        );
    }
    let env = start("CliffWalking-v1", json!({"max_episode_steps": -1}));
    assert_eq!(env.max_episode_steps(), NO_TIME_LIMIT);

    // `pgrl train` on two worker processes says so in one line.
    let tmp = common::tempdir();
    let mut c = common::tiny_config("reinforce");
    c["env"] = json!({"gymnasium": "CliffWalking-v1"});
    c["episodes"] = 1.into();
    let cfg = common::write_config(tmp.path(), "c.json", &c);
    let out = common::pgrl()
        .env("PGRL_PYTHON", &pythons().gym)
        .args([
            "train",
            "-q",
            "--jobs",
            "2",
            "--batched",
            "false",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(tmp.path().join("e"))
        .assert()
        .success();
    let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
    assert_eq!(
        err.matches("has no registered time limit: episodes are truncated at 10000 steps")
            .count(),
        1,
        "{err}"
    );
}

/// A child that stops answering mid-episode (SIGSTOP) is killed after the reply timeout
/// (`PGRL_GYMNASIUM_TIMEOUT`, here 1 s), with an error saying so.
#[test]
fn a_stopped_child_times_out() {
    rerun_with(
        "a_stopped_child_times_out_child",
        &[
            ("PGRL_PYTHON", pythons().gym.as_os_str()),
            ("PGRL_GYMNASIUM_TIMEOUT", "1".as_ref()),
        ],
    );
}

#[test]
#[ignore = "run by a_stopped_child_times_out"]
fn a_stopped_child_times_out_child() {
    if std::env::var_os("PGRL_GYM_TEST_CHILD").is_none() {
        return;
    }
    let mut env = GymnasiumEnv::start("CartPole-v1", &json!({})).unwrap();
    env.reset(&mut ChaCha8Rng::seed_from_u64(6)).unwrap();
    common::run_ok(Command::new("kill").args(["-STOP", &env.child_pid().to_string()]));
    // The 1 s timeout, not the default 60 s (loose, for a loaded machine).
    let t0 = Instant::now();
    let msg = format!("{:#}", env.step(0).unwrap_err());
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());
    assert!(
        msg.contains("did not answer step within 1 s and was killed")
            && msg.contains("PGRL_GYMNASIUM_TIMEOUT"),
        "{msg}"
    );
}

/// The user's own env module in the working directory is found (`"gymnasium":
/// "my_envs:Good-v0"`), and a Discrete observation of the wrong shape is the env's error in
/// one line, not Python's "only 0-dimensional arrays can be converted".
#[test]
fn a_custom_env_module_in_the_working_directory_trains_and_is_checked() {
    let tmp = common::tempdir();
    std::fs::write(
        tmp.path().join("my_envs.py"),
        r#"import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Walk(gym.Env):
    observation_space = spaces.Discrete(4)
    action_space = spaces.Discrete(2)

    def __init__(self, wrong_shape=False):
        self.wrong_shape = wrong_shape

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return self.obs(), {}

    def obs(self):
        return np.array([self.s]) if self.wrong_shape else self.s

    def step(self, a):
        self.s = min(3, max(0, self.s + (1 if a else -1)))
        return self.obs(), float(self.s == 3), self.s == 3, False, {}


gym.register("Good-v0", entry_point=Walk, max_episode_steps=20)
gym.register("Bad-v0", entry_point=Walk, kwargs={"wrong_shape": True}, max_episode_steps=20)


class Multi(Walk):
    action_space = spaces.MultiDiscrete([2, 3])


gym.register("Multi-v0", entry_point=Multi, max_episode_steps=20)
"#,
    )
    .unwrap();
    let train = |id: &str| {
        let mut c = common::tiny_config("reinforce");
        c["env"] = json!({"gymnasium": id});
        c["episodes"] = 3.into();
        c["runs"] = 1.into();
        let cfg = common::write_config(tmp.path(), "c.json", &c);
        common::pgrl()
            .env("PGRL_PYTHON", &pythons().gym)
            .current_dir(tmp.path())
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(tmp.path().join(id.replace(':', "-")))
            .assert()
    };
    train("my_envs:Good-v0").success();
    let bad = train("my_envs:Bad-v0");
    let err = String::from_utf8_lossy(&bad.get_output().stderr).to_string();
    assert_eq!(bad.get_output().status.code(), Some(1), "{err}");
    assert!(err.contains("is not one integer"), "{err}");
    assert!(!err.contains("0-dimensional"), "{err}");
    let multi = train("my_envs:Multi-v0");
    let err = String::from_utf8_lossy(&multi.get_output().stderr).to_string();
    assert!(!multi.get_output().status.success(), "{err}");
    // MultiDiscrete actions train with a2c and ppo only (tests/structured_spaces.rs).
    assert_eq!(multi.get_output().status.code(), Some(2), "{err}");
    assert!(
        err.contains("multi-discrete actions [2, 3] are trained by \"a2c\" or \"ppo\""),
        "{err}"
    );
}

/// Box action spaces through the bridge: Pendulum-v1 steps exactly as the built-in
/// `pendulum` from the same state (read from Gymnasium after a reset with the seed the
/// bridge sends), actions outside the box included; malformed actions are refused in pgrl
/// with one line, and the env carries on.
#[test]
fn box_actions_pendulum_matches_the_builtin_step_for_step() {
    let mut env = start("Pendulum-v1", json!({}));
    assert_eq!(env.action_space(), ActionSpace::uniform_box(1, -2.0, 2.0));
    assert_eq!((env.num_actions(), env.observation_dim()), (0, 3));
    assert_eq!(env.max_episode_steps(), 200);
    let mcc = start("MountainCarContinuous-v0", json!({}));
    assert_eq!(mcc.action_space(), ActionSpace::uniform_box(1, -1.0, 1.0));
    drop(mcc);

    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // The bridge sends the rng's next u64 as reset(seed=…); Gymnasium's state after that
    // reset, exactly (repr of float64), from a second Python.
    let seed = rng.clone().next_u64();
    let script = format!(
        "import gymnasium as gym, json; e = gym.make('Pendulum-v1'); e.reset(seed={seed}); \
         print(json.dumps([float(v) for v in e.unwrapped.state]))"
    );
    let out = Command::new(&pythons().gym)
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let state: Vec<f64> = serde_json::from_slice(&out.stdout).unwrap();
    let mut builtin = Pendulum::with_state(state.try_into().unwrap());
    assert_eq!(env.reset(&mut rng).unwrap(), builtin.observation());

    let up = f32::from_bits(2.0f32.to_bits() + 1);
    let edges = [
        3.0,
        -3.0,
        2.5,
        -2.5,
        2.0,
        -2.0,
        up,
        -up,
        1e30,
        f32::INFINITY,
        0.0,
        -0.7,
    ];
    let mut rng_actions = ChaCha8Rng::seed_from_u64(12);
    for t in 0..203 {
        let a = if t % 3 == 0 {
            edges[(t / 3) % edges.len()]
        } else {
            rng_actions.random_range(-2.5f32..2.5)
        };
        let (theirs, ours) = (env.step_box(&[a]).unwrap(), builtin.step_box(&[a]).unwrap());
        assert_eq!(theirs, ours, "step {} with action {a}", t + 1);
        assert_eq!(theirs.truncated, t + 1 >= 200);
    }

    for bad in [vec![f32::NAN], vec![0.0, 0.0], vec![]] {
        let msg = format!("{:#}", env.step_box(&bad).unwrap_err());
        assert!(!msg.contains('\n') && msg.contains("component"), "{msg}");
    }
    let msg = format!("{:#}", env.step(0).unwrap_err());
    assert!(
        msg.contains("discrete action 0") && !msg.contains('\n'),
        "{msg}"
    );
    // The env is still in order.
    env.reset(&mut rng).unwrap();
    let step = env.step_box(&[1.0]).unwrap();
    assert!(step.reward.is_finite() && step.observation.iter().all(|v| v.is_finite()));

    // A discrete env refuses continuous actions (and still steps).
    let mut cartpole = start("CartPole-v1", json!({}));
    cartpole.reset(&mut rng).unwrap();
    assert!(cartpole.step_box(&[0.5]).is_err());
    cartpole.step(1).unwrap();
}

/// PPO on 3 envs per run through the bridge (3 children): a run stopped between updates, with
/// its Gymnasium episodes in progress, resumes exactly (the envs are replayed from their
/// reset seeds and actions).
#[test]
fn a_ppo_run_on_gymnasium_envs_resumes_exactly_mid_episode() {
    let tmp = common::tempdir();
    // Discrete actions, and a box (Pendulum-v1 with a Gaussian policy, tanh-squashed).
    let gaussian = json!({"hidden": [8], "activation": "tanh", "distribution": "gaussian",
                          "squash": "tanh"});
    for (id, policy) in [
        ("CartPole-v1", json!({"hidden": [8], "activation": "tanh"})),
        ("Pendulum-v1", gaussian),
    ] {
        let c = json!({
            "name": "gym-ppo",
            "env": {"gymnasium": id},
            "algorithm": "ppo",
            "gamma": 0.98,
            "env_steps": 600,
            "runs": 1,
            "policy": policy,
            "value": {"hidden": [8], "activation": "tanh"},
            "actor_optimizer": {"kind": "adam", "lr": 3e-3},
            "critic_optimizer": {"kind": "adam", "lr": 3e-3},
            "n_envs": 3,
            "n_steps": 20,
            "epochs": 2,
            "minibatches": 2,
            "normalize": {"observations": true},
            "checkpoint_every": 1
        });
        let cfg = common::write_config(tmp.path(), &format!("{id}.json"), &c);
        let python = pythons().gym.clone();
        let train = |dir: &Path, extra: &[&str]| {
            common::pgrl()
                .env("PGRL_PYTHON", &python)
                .args(["train", "-q", "--config"])
                .arg(&cfg)
                .arg("--out")
                .arg(dir)
                .args(extra)
                .assert()
                .success();
        };
        let straight = tmp.path().join(format!("{id}-straight"));
        train(&straight, &[]);
        // Where the processes run changes no result.
        let unpinned = tmp.path().join(format!("{id}-unpinned"));
        common::pgrl()
            .env("PGRL_PYTHON", &python)
            .env("PGRL_GYMNASIUM_PIN", "0")
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&unpinned)
            .assert()
            .success();
        let resumed = tmp.path().join(format!("{id}-resumed"));
        train(&resumed, &["--env-steps", "300"]);
        let state = pgrl::checkpoint::load_state(&resumed.join("run-0/checkpoint.pgrl")).unwrap();
        assert!(
            state
                .rollout
                .unwrap()
                .envs
                .iter()
                .any(|e| !e.actions.is_empty()),
            "{id}"
        );
        common::pgrl()
            .env("PGRL_PYTHON", &python)
            .args(["resume", "-q", "--env-steps", "600"])
            .arg(&resumed)
            .assert()
            .success();
        let returns = common::returns_of(&straight.join("run-0"));
        assert!(!returns.is_empty(), "{id}");
        assert_eq!(returns, common::returns_of(&resumed.join("run-0")), "{id}");
        assert_eq!(returns, common::returns_of(&unpinned.join("run-0")), "{id}");
    }
}

/// `pgrl render` of a Gymnasium env pgrl has no drawing of shows the env's own pictures
/// (`render_mode="rgb_array"`), one per step kept: here a bar as long as the walker's
/// position, so each frame must show the step's position. An env that cannot draw itself
/// is refused in one line.
#[test]
fn render_shows_a_gymnasium_envs_own_pictures() {
    let tmp = common::tempdir();
    std::fs::write(
        tmp.path().join("paint_envs.py"),
        r#"import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Paint(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    observation_space = spaces.Box(-10, 10, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, render_mode=None):
        self.render_mode = render_mode

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = int(self.np_random.integers(0, 3))
        return np.array([self.x], np.float32), {}

    def step(self, a):
        self.x += 1 if a == 1 else -1
        return np.array([self.x], np.float32), float(a), abs(self.x) >= 5, False, {}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        img = np.zeros((20, 40, 3), np.uint8)
        img[:, :, 2] = 255
        img[:, : 4 * (self.x + 5), 0] = 255
        return img


gym.register("Paint-v0", entry_point=Paint, max_episode_steps=40)
"#,
    )
    .unwrap();
    let pgrl = || {
        common::pgrl()
            .env("PGRL_PYTHON", &pythons().gym)
            .current_dir(tmp.path())
    };
    let mut c = common::tiny_config("reinforce");
    c["env"] = json!({"gymnasium": "paint_envs:Paint-v0"});
    c["episodes"] = 3.into();
    c["runs"] = 1.into();
    let cfg = common::write_config(tmp.path(), "c.json", &c);
    let exp = tmp.path().join("exp");
    pgrl()
        .args(["train", "-q", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&exp)
        .assert()
        .success();
    let gif = tmp.path().join("paint.gif");
    pgrl()
        .arg("render")
        .arg(&exp)
        .arg("--out")
        .arg(&gif)
        .assert()
        .success();
    // Each frame's share of red along the picture's middle row is (x + 5) / 10.
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options
        .read_info(std::fs::File::open(&gif).unwrap())
        .unwrap();
    let (w, h) = (decoder.width() as usize, decoder.height() as usize);
    let mut positions = Vec::new();
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        let row = &frame.buffer[(h * 2 / 3) * w * 4..][..w * 4];
        let px: Vec<&[u8]> = row.chunks(4).collect();
        let red = px.iter().filter(|p| p[0] > 200 && p[2] > 200).count();
        let blue = px.iter().filter(|p| p[0] < 50 && p[2] > 200).count();
        assert_eq!(red + blue, w, "every pixel of the row is the env's");
        positions.push((10.0 * red as f64 / w as f64).round() as i64 - 5);
    }
    assert!(
        positions.len() >= 2 && (0..3).contains(&positions[0]),
        "{positions:?}"
    );
    assert!(
        positions.windows(2).all(|p| (p[1] - p[0]).abs() == 1),
        "one step between frames: {positions:?}"
    );
    // The episode ends at ±5 or at the 40-step cap.
    assert!(
        positions.last().unwrap().abs() == 5 || positions.len() == 41,
        "{positions:?}"
    );

    // An env without a picture.
    std::fs::write(
        tmp.path().join("paint_envs.py"),
        std::fs::read_to_string(tmp.path().join("paint_envs.py"))
            .unwrap()
            .replace("if self.render_mode != \"rgb_array\":", "if True:"),
    )
    .unwrap();
    let refused = pgrl()
        .arg("render")
        .arg(&exp)
        .arg("--out")
        .arg(&gif)
        .assert()
        .code(1);
    let err = String::from_utf8_lossy(&refused.get_output().stderr).to_string();
    assert!(
        err.contains("render() gave None: the env draws no picture"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// A module env whose episodes last `$FLAKY_LENGTH` steps (40 unset) and whose
/// observation is `[t × $FLAKY_SCALE, last action]`, both read at each reset: a run resumed
/// with other values cannot be replayed, as BipedalWalker-v3 cannot (its Box2D world
/// outlives its resets).
const FLAKY: &str = r#"import os
import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Flaky(gym.Env):
    observation_space = spaces.Box(-1e6, 1e6, (2,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.length = int(os.environ.get("FLAKY_LENGTH", "40"))
        self.scale = float(os.environ.get("FLAKY_SCALE", "1"))
        return self.obs(0), {}

    def obs(self, a):
        return np.array([self.t * self.scale, a], np.float32)

    def step(self, a):
        self.t += 1
        return self.obs(a), 1.0, self.t >= self.length, False, {}


gym.register("Flaky-v0", entry_point=Flaky, max_episode_steps=1000)
"#;

/// Issue 36: `resume` failed for good on an env that its replay does not rebuild. Trained
/// to 32 steps (each of the 2 envs 16 steps into a 40-step episode), then resumed to 128:
/// with the same env the resume is exact and silent; with episodes of 5 steps each env's
/// replay ends early, and with observations scaled by 2 it reaches another observation;
/// either way the resume succeeds, one warning line per env names the run, the env and
/// what was not replayed, `metrics.json` lists it under `not_replayed`, and the env plays
/// fresh episodes from there.
#[test]
fn a_resume_that_cannot_replay_an_env_starts_it_afresh_and_says_so() {
    let python = &pythons().gym;
    let tmp = common::tempdir();
    std::fs::write(tmp.path().join("flaky_envs.py"), FLAKY).unwrap();
    let c = json!({
        "name": "flaky", "env": {"gymnasium": "flaky_envs:Flaky-v0"}, "algorithm": "ppo",
        "gamma": 0.99, "env_steps": 128, "runs": 1, "n_envs": 2, "n_steps": 8, "epochs": 1,
        "minibatches": 2, "policy": {"hidden": [8]}, "value": {"hidden": [8]},
        "actor_optimizer": {"kind": "adam", "lr": 1e-3},
        "critic_optimizer": {"kind": "adam", "lr": 1e-3}, "checkpoint_every": 1
    });
    let cfg = common::write_config(tmp.path(), "c.json", &c);
    let pgrl = || {
        common::pgrl()
            .env("PGRL_PYTHON", python)
            .env_remove("FLAKY_LENGTH")
            .env_remove("FLAKY_SCALE")
            .current_dir(tmp.path())
    };
    let train = |out: &str, steps: &str| {
        pgrl()
            .args(["train", "-q", "--env-steps", steps, "--config"])
            .arg(&cfg)
            .args(["--out", out])
            .assert()
            .success();
    };
    let resume = |out: &str, var: (&str, &str)| {
        let done = pgrl()
            .env(var.0, var.1)
            .args(["resume", "-q", "--env-steps", "128", out])
            .assert()
            .success();
        String::from_utf8_lossy(&done.get_output().stderr).to_string()
    };
    train("straight", "128");
    let warnings = |stderr: &str| {
        stderr
            .lines()
            .filter(|l| l.contains("could not be replayed"))
            .map(String::from)
            .collect::<Vec<_>>()
    };
    for (out, var, why) in [
        ("same", ("FLAKY_LENGTH", "40"), None),
        (
            "short",
            ("FLAKY_LENGTH", "5"),
            Some("the env ended the episode at step 5 of 16"),
        ),
        (
            "scaled",
            ("FLAKY_SCALE", "2"),
            Some("was not where the run had left it"),
        ),
    ] {
        train(out, "32");
        let state =
            pgrl::checkpoint::load_state(&tmp.path().join(out).join("run-0/checkpoint.pgrl"))
                .unwrap();
        let envs = state.rollout.unwrap().envs;
        assert!(
            envs.iter()
                .all(|e| e.actions.len() == 16 && e.observation.is_some()),
            "{out}: mid-episode with the observation to reach"
        );
        let stderr = resume(out, var);
        let lines = warnings(&stderr);
        let metrics = common::read_json(&tmp.path().join(out).join("run-0/metrics.json"));
        let Some(why) = why else {
            assert!(lines.is_empty(), "{out}: {stderr}");
            assert!(metrics.get("not_replayed").is_none(), "{out}");
            same_metrics(&tmp.path().join("straight"), &tmp.path().join(out), 1, out);
            continue;
        };
        assert_eq!(lines.len(), 2, "{out}: one line per env: {stderr}");
        for (i, line) in lines.iter().enumerate() {
            assert!(
                line.contains(&format!("flaky run 0: env {i} could not be replayed"))
                    && line.contains(why)
                    && line.contains("16 steps"),
                "{out}: {line}"
            );
        }
        let lost = metrics["not_replayed"].as_array().unwrap();
        assert_eq!(lost.len(), 2, "{out}: {metrics}");
        for (i, l) in lost.iter().enumerate() {
            assert_eq!(
                (l["env"].as_u64(), l["steps"].as_u64()),
                (Some(i as u64), Some(16))
            );
            assert_eq!(l["env_steps"], 32, "{out}");
            assert!(l["why"].as_str().unwrap().contains(why), "{out}: {l}");
        }
        assert!(metrics["env_steps"].as_u64().unwrap() >= 128, "{out}");
        let lengths: Vec<u64> = metrics["lengths"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l.as_u64().unwrap())
            .collect();
        let fresh = if out == "short" { 5 } else { 40 };
        assert!(
            !lengths.is_empty() && lengths.iter().all(|&l| l == fresh),
            "{out}: only fresh episodes: {lengths:?}"
        );
    }
}

/// Issue 36: an env seeded with numpy's legacy `RandomState` (MinAtar) refused pgrl's
/// 64-bit seeds ("Seed must be between 0 and 2**32 - 1"). It gets each seed's low 32 bits:
/// every episode's return here is 3 × `RandomState(seed mod 2^32).rand()` for the seeds
/// of the run's env stream, computed by numpy itself.
#[test]
fn an_env_on_numpys_legacy_random_state_gets_seeds_below_2_to_the_32() {
    let python = &pythons().gym;
    let tmp = common::tempdir();
    std::fs::write(
        tmp.path().join("legacy_envs.py"),
        r#"import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Legacy(gym.Env):
    observation_space = spaces.Box(0, 1, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.random = np.random.RandomState(seed)
        self.first, self.t = float(self.random.rand()), 0
        return np.array([self.first], np.float32), {}

    def step(self, a):
        self.t += 1
        obs = np.array([self.random.rand()], np.float32)
        return obs, self.first, self.t >= 3, False, {}


gym.register("Legacy-v0", entry_point=Legacy, max_episode_steps=100)
"#,
    )
    .unwrap();
    let mut c = common::tiny_config("reinforce");
    c["env"] = json!({"gymnasium": "legacy_envs:Legacy-v0"});
    c["episodes"] = 4.into();
    c["runs"] = 1.into();
    let cfg = common::write_config(tmp.path(), "c.json", &c);
    common::pgrl()
        .env("PGRL_PYTHON", python)
        .current_dir(tmp.path())
        .args(["train", "-q", "--config"])
        .arg(&cfg)
        .args(["--out", "exp"])
        .assert()
        .success();
    let mut stream = pgrl::rng::env_stream(11, 0);
    let seeds: Vec<u64> = (0..4).map(|_| stream.next_u64()).collect();
    assert!(seeds.iter().any(|&s| s >= 1 << 32), "{seeds:?}");
    let script = format!(
        "import json, numpy as np\nout = []\nfor s in {seeds:?}:\n    f = float(np.random.RandomState(s % 2**32).rand())\n    r = 0.0\n    for _ in range(3):\n        r += f\n    out.append(r)\nprint(json.dumps(out))"
    );
    let out = Command::new(python).args(["-c", &script]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let expected: Vec<f64> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(common::returns_of(&tmp.path().join("exp/run-0")), expected);
}

/// A module env that draws a one-colour float frame: orange where `MUJOCO_GL` is a
/// headless backend, blue for `glfw`, grey where unset; in [0, 1], or in [0, 255] with
/// `$FRAMES_SCALE=255`. It registers a `reward_threshold` of 2.5.
const FRAMES: &str = r#"import os
import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Frames(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    observation_space = spaces.Box(-1, 1, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, render_mode=None):
        self.render_mode = render_mode

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, a):
        self.t += 1
        return np.zeros(1, np.float32), 1.0, self.t >= 3, False, {}

    def render(self):
        colours = {"egl": (1.0, 0.5, 0.0), "osmesa": (1.0, 0.5, 0.0), "glfw": (0.0, 0.5, 1.0)}
        frame = np.ones((20, 40, 3)) * np.array(colours.get(os.environ.get("MUJOCO_GL"), (0.5, 0.5, 0.5)))
        return frame * 255.0 if os.environ.get("FRAMES_SCALE") == "255" else frame


gym.register("Frames-v0", entry_point=Frames, max_episode_steps=50, reward_threshold=2.5)
"#;

/// A trained 3-episode experiment of `frames_envs:Frames-v0` in `dir`.
fn train_frames(dir: &Path) -> PathBuf {
    std::fs::write(dir.join("frames_envs.py"), FRAMES).unwrap();
    let mut c = common::tiny_config("reinforce");
    c["env"] = json!({"gymnasium": "frames_envs:Frames-v0"});
    c["episodes"] = 3.into();
    c["runs"] = 1.into();
    let cfg = common::write_config(dir, "c.json", &c);
    let exp = dir.join("exp");
    common::pgrl()
        .env("PGRL_PYTHON", &pythons().gym)
        .current_dir(dir)
        .args(["train", "-q", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&exp)
        .assert()
        .success();
    exp
}

/// Issue 36: MuJoCo's renders failed without a display unless `MUJOCO_GL` was set, and
/// MinAtar's float frames were refused (with advice to use `render_mode="rgb_array"`,
/// which it did). Without `DISPLAY` and `MUJOCO_GL` the bridge sets a headless backend; a
/// display or the user's own choice is left alone; float frames in [0, 1] and [0, 255]
/// draw the same colours.
#[test]
fn render_sets_a_headless_mujoco_gl_and_draws_float_frames() {
    let tmp = common::tempdir();
    let exp = train_frames(tmp.path());
    let gif = tmp.path().join("f.gif");
    let first_pixel = |vars: &[(&str, &str)]| {
        let mut cmd = common::pgrl()
            .env("PGRL_PYTHON", &pythons().gym)
            .env_remove("DISPLAY")
            .env_remove("WAYLAND_DISPLAY")
            .env_remove("MUJOCO_GL")
            .current_dir(tmp.path());
        for (k, v) in vars {
            cmd = cmd.env(k, v);
        }
        cmd.arg("render")
            .arg(&exp)
            .arg("--out")
            .arg(&gif)
            .assert()
            .success();
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut decoder = options
            .read_info(std::fs::File::open(&gif).unwrap())
            .unwrap();
        let (w, h) = (decoder.width() as usize, decoder.height() as usize);
        let frame = decoder.read_next_frame().unwrap().unwrap();
        let at = ((h * 2 / 3) * w + w / 2) * 4;
        [frame.buffer[at], frame.buffer[at + 1], frame.buffer[at + 2]]
    };
    assert_eq!(first_pixel(&[]), [255, 128, 0], "headless, [0, 1]");
    assert_eq!(
        first_pixel(&[("FRAMES_SCALE", "255")]),
        [255, 128, 0],
        "[0, 255]"
    );
    assert_eq!(
        first_pixel(&[("DISPLAY", ":0")]),
        [128, 128, 128],
        "a display"
    );
    assert_eq!(
        first_pixel(&[("MUJOCO_GL", "glfw")]),
        [0, 128, 255],
        "the user's"
    );
}

/// Issue 36: no reference line was drawn for envs that register a `reward_threshold`
/// (LunarLander: 200). The bridge reports it, training records it in `env.json`, and
/// `pgrl plot` draws it without starting Python.
#[test]
fn plots_draw_a_gymnasium_envs_reward_threshold() {
    let tmp = common::tempdir();
    let exp = train_frames(tmp.path());
    assert_eq!(
        common::read_json(&exp.join("env.json")),
        json!({"reward_threshold": 2.5})
    );
    let svg = tmp.path().join("p.svg");
    common::pgrl()
        .env("PGRL_PYTHON", "/nonexistent/python")
        .arg("plot")
        .arg(&exp)
        .arg("--out")
        .arg(&svg)
        .assert()
        .success();
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(
        text.contains("solved 2.5 (Gymnasium&apos;s threshold)")
            || text.contains("solved 2.5 (Gymnasium's threshold)"),
        "no reference line"
    );
}

/// An env whose observation is the pid of the process stepping it; `Slow-v0` computes for
/// 2 ms per step (a busy wait: the step is timed in CPU time).
const PID_ENVS: &str = r#"import os, time
import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Pid(gym.Env):
    observation_space = spaces.Box(0.0, 1e7, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, pause=0.0):
        self.pause = pause

    def obs(self):
        return np.array([os.getpid()], dtype=np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return self.obs(), {}

    def step(self, a):
        start = time.process_time()
        while time.process_time() - start < self.pause:
            pass
        return self.obs(), 0.0, False, False, {}


gym.register("Slow-v0", entry_point=Pid, kwargs={"pause": 0.002}, max_episode_steps=50)
gym.register("Fast-v0", entry_point=Pid, max_episode_steps=50)
"#;

/// With `env.workers` unset, a run's envs spread over its spare cores only where one child
/// would step them slowly: 4 copies of a 2 ms env over 2 cores take 2 children, over 1 core
/// one; a fast env stays in one child (`env::gymnasium::workers`: the rule's own cases are
/// its unit test).
#[test]
fn unset_env_workers_spreads_only_slow_envs_over_spare_cores() {
    let tmp = common::tempdir();
    std::fs::write(tmp.path().join("pid_envs.py"), PID_ENVS).unwrap();
    rerun_with(
        "auto_workers_child",
        &[
            ("PGRL_PYTHON", pythons().gym.as_os_str()),
            ("PYTHONPATH", tmp.path().as_os_str()),
        ],
    );
}

#[test]
#[ignore = "run by unset_env_workers_spreads_only_slow_envs_over_spare_cores"]
fn auto_workers_child() {
    if std::env::var_os("PGRL_GYM_TEST_CHILD").is_none() {
        return;
    }
    let children = |id: &str, cores: usize| {
        gymnasium::set_cores_per_run(cores);
        let config: pgrl::config::EnvConfig =
            serde_json::from_value(json!({"gymnasium": id})).unwrap();
        let mut envs = config.make_many(4).unwrap();
        let mut pids: Vec<u32> = envs
            .iter_mut()
            .map(|e| e.reset(&mut ChaCha8Rng::seed_from_u64(0)).unwrap()[0] as u32)
            .collect();
        pids.dedup();
        pids.len()
    };
    assert_eq!(children("pid_envs:Slow-v0", 2), 2);
    assert_eq!(children("pid_envs:Slow-v0", 1), 1);
    assert_eq!(children("pid_envs:Fast-v0", 2), 1);
}
