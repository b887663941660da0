//! Issue 32, items 6-9: each message says the true cause, keys that would change nothing
//! are refused, `compare` notes what differs beyond the configs, and the docs agree on the
//! Gymnasium children. (Item 5, squashing onto extreme bounds, is
//! `algo::distribution::tests::squashing_onto_extreme_finite_bounds_stays_finite`.)

mod common;
use common::{one_line_error, script, tiny_config, write_config};
use serde_json::json;
use std::path::Path;
use std::time::{Duration, Instant};

fn train(cfg: &Path, out: &Path, sets: &[&str]) -> std::process::Output {
    let mut cmd = common::pgrl().args(["train", "-q"]);
    for s in sets {
        cmd = cmd.args(["--set", s]);
    }
    cmd.arg("--config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .assert()
        .get_output()
        .clone()
}

/// Item 6: a handshake line past the 1 MB limit (a 65,536-value action box) was "python
/// exited before the handshake" while the child lived; `env.observation_scale` of the
/// wrong length exited 1; a huge `log_std` blamed the learning rate; `--set
/// advantage.lambda` without an `advantage` section said only "missing field kind";
/// `compare --plot x.jpg` named `--out`.
#[test]
fn messages_say_the_true_cause() {
    let tmp = common::tempdir();
    let long = script(
        tmp.path(),
        "long-python",
        "#!/bin/sh\nhead -c 1100000 /dev/zero | tr '\\0' 'a'\nexec sleep 600\n",
    );
    let mut c = tiny_config("actor-critic");
    c["env"] = json!({"gymnasium": "Wide-v0"});
    c["runs"] = 1.into();
    let gym = write_config(tmp.path(), "gym.json", &c);
    let started = Instant::now();
    let out = common::pgrl()
        .env("PGRL_PYTHON", &long)
        .args(["train", "-q", "--config"])
        .arg(&gym)
        .arg("--out")
        .arg(tmp.path().join("g"))
        .assert();
    one_line_error(
        out.get_output(),
        2,
        &["handshake line passed the 1 MB limit"],
    );
    let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
    assert!(!err.contains("exited before"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(30));

    let cfg = write_config(tmp.path(), "c.json", &tiny_config("actor-critic"));
    let o = train(
        &cfg,
        &tmp.path().join("s"),
        &["env.observation_scale=[1,2]"],
    );
    one_line_error(&o, 2, &["env.observation_scale: 2 factors"]);

    let mut p = tiny_config("a2c");
    p["env"] = json!({"name": "pendulum", "max_episode_steps": 20});
    p["policy"] = json!({"hidden": [8], "distribution": "gaussian"});
    let pcfg = write_config(tmp.path(), "p.json", &p);
    let o = train(
        &pcfg,
        &tmp.path().join("l"),
        &["policy.log_std.max=1000", "policy.log_std.init=900"],
    );
    one_line_error(&o, 2, &["policy.log_std.init: 900", "overflow"]);
    assert!(!String::from_utf8_lossy(&o.stderr).contains("learning rate"));

    let o = train(&pcfg, &tmp.path().join("a"), &["advantage.lambda=0.5"]);
    one_line_error(
        &o,
        2,
        &["kind", "no advantage section", "set that field too"],
    );

    let exp = tmp.path().join("e");
    common::train_ok(&cfg, &exp, &[]);
    let out = common::pgrl()
        .args(["compare", "--plot", "x.jpg"])
        .arg(&exp)
        .assert();
    one_line_error(
        out.get_output(),
        2,
        &["--plot x.jpg: unsupported extension"],
    );
    assert!(!String::from_utf8_lossy(&out.get_output().stderr).contains("--out"));
}

/// Item 7: a textbook factor on an algorithm it is not of, and an entropy schedule with no
/// entropy bonus, were accepted and did nothing.
#[test]
fn keys_that_would_change_nothing_are_refused() {
    let tmp = common::tempdir();
    let cases: [(&str, &[&str], &[&str]); 4] = [
        (
            "ppo",
            &["textbook.reinforce_gamma_t=true"],
            &["textbook.reinforce_gamma_t", "change nothing"],
        ),
        (
            "reinforce",
            &["textbook.actor_critic_discount_i=true"],
            &["textbook.actor_critic_discount_i", "change nothing"],
        ),
        (
            "actor-critic",
            &["entropy_coef=0", "entropy_decay_episodes=10"],
            &["entropy_decay_episodes", "which is 0"],
        ),
        (
            "a2c",
            &["entropy_coef=0", "entropy_decay_steps=10"],
            &["entropy_decay_steps", "which is 0"],
        ),
    ];
    for (algorithm, sets, needles) in cases {
        let cfg = write_config(
            tmp.path(),
            &format!("{algorithm}.json"),
            &tiny_config(algorithm),
        );
        let out = tmp.path().join(algorithm);
        one_line_error(&train(&cfg, &out, sets), 2, needles);
        assert!(!out.exists());
    }
    // Where they do something, they stay accepted.
    let cfg = write_config(tmp.path(), "r.json", &tiny_config("reinforce"));
    let o = train(
        &cfg,
        &tmp.path().join("ok"),
        &["textbook.reinforce_gamma_t=true", "episodes=2"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn compare_notes(dirs: &[&Path]) -> String {
    let mut cmd = common::pgrl().args(["compare", "--reps", "100"]);
    for d in dirs {
        cmd = cmd.arg(d);
    }
    let out = cmd.assert().success();
    String::from_utf8_lossy(&out.get_output().stdout).to_string()
}

/// Item 8: `compare` of CartPole against Pendulum gave a verdict with no word that the envs
/// differ, and finished step-budget experiments always got "unfinished runs?" (a step
/// budget ends each run at the end of an episode, so episode counts differ).
#[test]
fn compare_notes_different_envs_and_budgets_and_not_finished_step_runs() {
    let tmp = common::tempdir();
    let mut c = tiny_config("a2c");
    c["env"] = json!({"name": "cartpole"});
    c.as_object_mut().unwrap().remove("episodes");
    c["env_steps"] = 600.into();
    c["runs"] = 3.into();
    let cart = tmp.path().join("cart");
    common::train_ok(&write_config(tmp.path(), "c.json", &c), &cart, &[]);
    let mut p = c.clone();
    p["name"] = "pend".into();
    p["env"] = json!({"name": "pendulum", "max_episode_steps": 50});
    p["policy"] = json!({"hidden": [16], "distribution": "gaussian"});
    p["env_steps"] = 800.into();
    let pend = tmp.path().join("pend");
    common::train_ok(&write_config(tmp.path(), "p.json", &p), &pend, &[]);

    let alone = compare_notes(&[&cart]);
    assert!(!alone.contains("unfinished"), "{alone}");
    let both = compare_notes(&[&cart, &pend]);
    assert!(
        both.contains("different envs (tiny-a2c cartpole, pend pendulum)"),
        "{both}"
    );
    assert!(both.contains("different budgets"), "{both}");
    assert!(
        both.contains("600 env steps") && both.contains("800 env steps"),
        "{both}"
    );
}

/// Issue 36: finished runs were called "unfinished runs?" when their counts differed past
/// the budget (a rollout run's episode budget ends with the rollout in which it is met);
/// only a run short of its budget gets a note, which says how to continue it.
#[test]
fn compare_notes_only_runs_short_of_their_budget() {
    let tmp = common::tempdir();
    let mut c = tiny_config("a2c");
    c["env"] = json!({"name": "cartpole"});
    c["episodes"] = 12.into();
    c["runs"] = 3.into();
    c["n_envs"] = 4.into();
    common::set_algorithm_keys(&mut c, "a2c");
    let exp = tmp.path().join("a2c");
    common::train_ok(&write_config(tmp.path(), "c.json", &c), &exp, &[]);
    let counts: Vec<u64> = (0..3)
        .map(|k| {
            common::read_json(&exp.join(format!("run-{k}/metrics.json")))["episodes"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert!(
        counts.iter().all(|&n| n >= 12) && counts.iter().any(|&n| n != counts[0]),
        "finished runs of different counts: {counts:?}"
    );
    let notes = compare_notes(&[&exp]);
    assert!(
        !notes.contains("short of") && !notes.contains("unfinished"),
        "{notes}"
    );
    // The same runs against a budget raised in config.json are short of it.
    let mut stored = common::read_json(&exp.join("config.json"));
    stored["episodes"] = 1000.into();
    std::fs::write(exp.join("config.json"), stored.to_string()).unwrap();
    let notes = compare_notes(&[&exp]);
    assert!(
        notes.contains("3 of its runs stopped short of its budget of 1000 episodes")
            && notes.contains("pgrl resume"),
        "{notes}"
    );
}

/// Item 9: docs/configs.md said a Gymnasium env is "one child process each" of a run's
/// `n_envs`, while docs/environments.md (and the bridge) has one child per run.
#[test]
fn the_docs_agree_on_one_gymnasium_child_per_run() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let configs = std::fs::read_to_string(root.join("docs/configs.md")).unwrap();
    let envs = std::fs::read_to_string(root.join("docs/environments.md")).unwrap();
    assert!(!configs.contains("one child process each"));
    assert!(configs.contains("envs share one child process"));
    assert!(envs.contains("Each run (also in a cohort) has its own child"));
}

/// Item 6: `compare --power 1e-12` took 11 s (a run-by-run search to the 10,000-run cap);
/// it is now a bisection past 64 runs (its call count is `stats`'s unit test; the minute
/// here only catches a hang).
#[test]
fn a_tiny_power_difference_is_quick() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &tiny_config("actor-critic"));
    let exp = tmp.path().join("e");
    common::train_ok(&cfg, &exp, &[]);
    let started = Instant::now();
    common::pgrl()
        .args(["compare", "--power", "1e-12", "--reps", "100"])
        .arg(&exp)
        .assert()
        .success();
    assert!(
        started.elapsed() < Duration::from_secs(60),
        "{:?}",
        started.elapsed()
    );
}
