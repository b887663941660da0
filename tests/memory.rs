//! Tasks that need memory (issue 34): the velocity-hidden built-in envs, frame stacking on
//! every kind of env, recurrent runs evaluated and rendered with their state carried through
//! each episode, and the refusals. (Recurrent training, exact resume in the middle of
//! episodes and cohorts are in tests/engine.rs; the cell itself in tests/recurrent.rs.)

mod common;
use common::{one_line_error, read_json, returns_of, tiny_config, write_config};
use pgrl::config::EnvConfig;
use pgrl::env::{Action, ActionSpace, Env};
use pgrl::rng::stream;
use rand::RngExt;
use serde_json::{Value, json};
use std::path::Path;

fn env(section: Value) -> Box<dyn Env> {
    let config: EnvConfig = serde_json::from_value(section).unwrap();
    config.make().unwrap()
}

/// A random action of `space`.
fn action(space: &ActionSpace, rng: &mut pgrl::rng::PgrlRng) -> Action {
    match space {
        ActionSpace::Discrete(n) => Action::Discrete(rng.random_range(0..*n)),
        ActionSpace::Box { low, high } => Action::Box(
            low.iter()
                .zip(high)
                .map(|(l, h)| rng.random_range(*l..*h))
                .collect(),
        ),
        ActionSpace::MultiDiscrete(_) => unreachable!("the built-in envs have none"),
    }
}

/// Each velocity-hidden env is its full env seen through the components that are not
/// velocities: the same rewards and episode ends, step by step (the full envs are checked
/// against Gymnasium in tests/envs_vs_gymnasium.rs).
#[test]
fn hidden_velocity_envs_are_their_full_envs_without_the_velocities() {
    for (name, keep) in [
        ("cartpole", &[0, 2][..]),
        ("acrobot", &[0, 1, 2, 3]),
        ("mountaincar", &[0]),
        ("mountaincar-continuous", &[0]),
        ("pendulum", &[0, 1]),
    ] {
        let mut full = env(json!({"name": name}));
        let mut hidden = env(json!({"name": name, "hide_velocity": true}));
        assert_eq!(hidden.observation_dim(), keep.len(), "{name}");
        let space = full.action_space();
        let (mut a, mut b, mut acts) = (stream(4, 1), stream(4, 1), stream(9, 9));
        let pick = |obs: &[f32]| keep.iter().map(|&i| obs[i]).collect::<Vec<_>>();
        assert_eq!(
            pick(&full.reset(&mut a).unwrap()),
            hidden.reset(&mut b).unwrap()
        );
        for t in 0..300 {
            let act = action(&space, &mut acts);
            let (f, h) = (full.act(&act).unwrap(), hidden.act(&act).unwrap());
            assert_eq!(pick(&f.observation), h.observation, "{name} step {t}");
            assert_eq!(
                (f.reward, f.terminated, f.truncated),
                (h.reward, h.terminated, h.truncated),
                "{name} step {t}"
            );
            if f.terminated || f.truncated {
                assert_eq!(
                    pick(&full.reset(&mut a).unwrap()),
                    hidden.reset(&mut b).unwrap()
                );
            }
        }
    }
}

/// `frame_stack` k: the last k observations, oldest first, zeros before the episode's
/// first, on a built-in env and a gridworld (a Gymnasium env in tests/gymnasium_bridge.rs,
/// a Rust env in tests/custom_env.rs); after `observation_scale` and `hide_velocity`.
#[test]
fn frame_stacking_keeps_the_last_k_observations_of_the_episode() {
    let grid = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/envs/frozenlake-4x4.json"),
    )
    .unwrap();
    let grid: Value = serde_json::from_str(&grid).unwrap();
    for (section, plain) in [
        (
            json!({"name": "cartpole", "hide_velocity": true, "observation_scale": [2.0, 3.0], "frame_stack": 3}),
            json!({"name": "cartpole", "hide_velocity": true, "observation_scale": [2.0, 3.0]}),
        ),
        (
            json!({"grid": grid.clone(), "frame_stack": 2}),
            json!({"grid": grid}),
        ),
    ] {
        let k = section["frame_stack"].as_u64().unwrap() as usize;
        let (mut stacked, mut one) = (env(section), env(plain));
        let d = one.observation_dim();
        assert_eq!(stacked.observation_dim(), k * d);
        let space = one.action_space();
        let (mut a, mut b, mut acts) = (stream(2, 1), stream(2, 1), stream(3, 3));
        let mut history: Vec<Vec<f32>> = vec![one.reset(&mut b).unwrap()];
        let mut got = stacked.reset(&mut a).unwrap();
        for t in 0..200 {
            let mut expected = vec![0.0f32; k * d];
            for (j, obs) in history.iter().rev().take(k).enumerate() {
                expected[(k - 1 - j) * d..(k - j) * d].copy_from_slice(obs);
            }
            assert_eq!(got, expected, "step {t}");
            let act = action(&space, &mut acts);
            let (s, o) = (stacked.act(&act).unwrap(), one.act(&act).unwrap());
            assert_eq!((s.reward, s.terminated), (o.reward, o.terminated));
            if o.terminated || o.truncated {
                history = vec![one.reset(&mut b).unwrap()];
                got = stacked.reset(&mut a).unwrap();
            } else {
                history.push(o.observation);
                got = s.observation;
            }
        }
    }
}

/// A small recurrent ppo config on CartPole with its velocities hidden.
fn recurrent_config(cell: &str) -> Value {
    json!({
        "name": format!("memory-{cell}"),
        "env": {"name": "cartpole", "hide_velocity": true},
        "algorithm": "ppo",
        "gamma": 0.98,
        "env_steps": 3000,
        "runs": 2,
        "seed": 3,
        "policy": {"hidden": [16], "recurrent": {"kind": cell, "hidden": 16, "before": [8]}},
        "value": {"hidden": [16], "recurrent": {"kind": cell, "hidden": 16}},
        "actor_optimizer": {"kind": "adam", "lr": 1e-3},
        "critic_optimizer": {"kind": "adam", "lr": 1e-3},
        "n_envs": 4,
        "n_steps": 32,
        "epochs": 2,
        "minibatches": 2
    })
}

/// A recurrent run and a frame-stacked one evaluate and render; evaluation carries the
/// state through each episode, so a policy that learnt to use its memory plays differently
/// from the same policy restarted at every step.
#[test]
fn recurrent_and_frame_stacked_runs_evaluate_and_render() {
    let tmp = common::tempdir();
    let mut stacked = tiny_config("a2c");
    stacked["env"] = json!({"name": "cartpole", "frame_stack": 3, "max_episode_steps": 60});
    stacked["n_steps"] = 5.into();
    for (name, config) in [
        ("lstm", recurrent_config("lstm")),
        ("gru", recurrent_config("gru")),
        ("stacked", stacked),
    ] {
        let cfg = write_config(tmp.path(), &format!("{name}.json"), &config);
        let out = tmp.path().join(name);
        common::train_ok(&cfg, &out, &[]);
        let o = common::pgrl()
            .args(["eval", "--episodes", "5", "--json"])
            .arg(&out)
            .assert()
            .success()
            .get_output()
            .clone();
        let report: Value = serde_json::from_slice(&o.stdout).unwrap();
        let mean = report["mean_return"].as_f64().unwrap();
        assert!(mean.is_finite() && mean >= 1.0, "{name}: {report}");
        let gif = tmp.path().join(format!("{name}.gif"));
        common::pgrl()
            .args(["render", "--episodes", "1", "--out"])
            .arg(&gif)
            .arg(&out)
            .assert()
            .success();
        assert!(std::fs::metadata(&gif).unwrap().len() > 1000, "{name}");
        assert!(!returns_of(&out.join("run-0")).is_empty());
    }
}

/// Evaluation's per-step forward with the state carried is the training forward of the
/// whole episode: `InferencePolicy::logits` step by step equals `Memory::unroll` of the
/// sequence at once.
#[test]
fn evaluation_carries_the_state_through_the_episode() {
    use pgrl::algo::Agent;
    use pgrl::config::Config;
    use pgrl::nets::{tensor3, to_host};
    use pgrl::recurrent::state_tensor;
    let config = Config::from_value(recurrent_config("lstm")).unwrap();
    let shape = config.env.shape().unwrap();
    let agent = Agent::for_shape(&config, &shape, 1).unwrap();
    let policy = agent.inference_policy();
    let device = agent.device.clone().without_autodiff();
    let mut rng = stream(1, 1);
    let observations: Vec<Vec<f32>> = (0..12)
        .map(|_| (0..2).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect();
    let mut state = policy.start();
    let stepped: Vec<f32> = observations
        .iter()
        .flat_map(|o| policy.logits(o, &mut state, &device))
        .collect();
    let memory = policy.memory.as_ref().unwrap();
    let unrolled = memory.unroll(
        tensor3(observations.concat(), 1, 12, 2, &device),
        state_tensor(vec![0.0; memory.state_size()], 1, 1, &device),
        None,
        1,
    );
    let h = unrolled.hidden.reshape([12, memory.hidden()]);
    assert_eq!(to_host(policy.net.forward(h)), stepped);
    // Without the state, the outputs differ after the first step.
    let fresh: Vec<f32> = observations
        .iter()
        .flat_map(|o| policy.logits(o, &mut policy.start(), &device))
        .collect();
    assert_eq!(fresh[..2], stepped[..2]);
    assert_ne!(fresh, stepped);
}

/// Each refusal is one line, exit 2, and nothing is written.
#[test]
fn memory_keys_are_refused_where_they_cannot_work() {
    let tmp = common::tempdir();
    let base = recurrent_config("lstm");
    let cases: [(&str, Value, &[&str]); 7] = [
        (
            "zero-hidden",
            json!({"policy": {"hidden": [16], "recurrent": {"kind": "lstm", "hidden": 0}}}),
            &["policy.recurrent.hidden", "at least 1"],
        ),
        (
            "unknown-kind",
            json!({"value": {"hidden": [16], "recurrent": {"kind": "rnn", "hidden": 4}}}),
            &["unknown variant `rnn`", "lstm", "gru"],
        ),
        (
            "zero-frames",
            json!({"env": {"name": "cartpole", "frame_stack": 0}}),
            &["env.frame_stack: 0"],
        ),
        (
            "reinforce",
            json!({"algorithm": "reinforce", "episodes": 10, "env_steps": null,
                   "n_envs": 1, "n_steps": null, "epochs": null, "minibatches": null}),
            &["policy.recurrent", "a2c", "ppo", "reinforce"],
        ),
        (
            "minibatches",
            json!({"minibatches": 3, "n_steps": 30}),
            &["minibatches", "whole env sequences", "n_envs = 4"],
        ),
        (
            "grid-velocity",
            json!({"env": {"name": "cat-monsters", "hide_velocity": true}}),
            &["env.hide_velocity", "cartpole", "docs/environments.md"],
        ),
        (
            "gymnasium-velocity",
            json!({"env": {"gymnasium": "CartPole-v1", "hide_velocity": true}}),
            &["env.hide_velocity", "Gymnasium"],
        ),
    ];
    for (name, edit, needles) in cases {
        let mut c = base.clone();
        for (key, value) in edit.as_object().unwrap() {
            if value.is_null() {
                c.as_object_mut().unwrap().remove(key);
            } else {
                c[key] = value.clone();
            }
        }
        let cfg = write_config(tmp.path(), &format!("{name}.json"), &c);
        let out = tmp.path().join(name);
        let o = common::pgrl()
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .assert()
            .get_output()
            .clone();
        one_line_error(&o, 2, needles);
        assert!(!out.exists(), "{name}: something was written");
    }
}

/// `pgrl export` and `pgrl::Policy` act on one observation at a time: a run with memory is
/// refused in one line.
#[test]
fn export_refuses_a_policy_with_memory() {
    let tmp = common::tempdir();
    let mut c = recurrent_config("gru");
    c["env_steps"] = 256.into();
    let cfg = write_config(tmp.path(), "gru.json", &c);
    let out = tmp.path().join("gru");
    common::train_ok(&cfg, &out, &[]);
    let o = common::pgrl()
        .args(["export", "--out"])
        .arg(tmp.path().join("p.onnx"))
        .arg(&out)
        .assert()
        .get_output()
        .clone();
    one_line_error(&o, 2, &["remembers its episode", "memoryless"]);
    assert!(!tmp.path().join("p.onnx").exists());
    assert_eq!(read_json(&out.join("run-0/metrics.json"))["run"], 0);
}

/// PPO's replay of each minibatch's env sequences (from the rollout's start states, episode
/// starts zeroed) gives back the log-probabilities the rollout sampled with: with one
/// epoch and a learning rate too small to move anything, the ratio is 1 to float rounding
/// (approx_kl ~1e-17) and nothing is clipped. A state carried across an episode start, or a
/// start zeroed one step early or late, would put the ratio far from 1.
#[test]
fn ppo_replays_the_log_probabilities_its_rollout_sampled_with() {
    let tmp = common::tempdir();
    for cell in ["lstm", "gru"] {
        let mut c = recurrent_config(cell);
        c["runs"] = 1.into();
        c["epochs"] = 1.into();
        c["normalize"] = json!({"observations": true});
        for opt in ["actor_optimizer", "critic_optimizer"] {
            c[opt]["lr"] = 1e-9.into();
        }
        let cfg = write_config(tmp.path(), &format!("{cell}.json"), &c);
        let out = tmp.path().join(cell);
        common::train_ok(&cfg, &out, &[]);
        let m = read_json(&out.join("run-0/metrics.json"));
        let episodes = m["episodes"].as_u64().unwrap();
        assert!(
            episodes > 50,
            "{cell}: {episodes} episodes: too few episode starts to test"
        );
        let most = |key: &str| {
            m[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .fold(0.0, f64::max)
        };
        assert!(
            most("approx_kl") < 1e-9,
            "{cell}: approx_kl {}",
            most("approx_kl")
        );
        assert_eq!(most("clip_fraction"), 0.0, "{cell}");
    }
}
