//! Action masks from a gridworld file (`forbidden` moves): every algorithm keeps off the
//! forbidden moves in training and evaluation, the solver honours them, and masked runs
//! resume exactly and batch bit-identically. (A Rust env's masks and multi-discrete actions:
//! tests/custom_env.rs; a Gymnasium env's: tests/structured_spaces.rs.)

mod common;
use common::{returns_of, tiny_config, write_config};
use pgrl::env::GridWorld;
use serde_json::{Value, json};

/// A corridor S . . . G over a trap T that only the move down from the cell above it
/// reaches; that cell forbids the move down. Entering T costs −10 and ends the episode,
/// reaching G gives +1, every other step costs 0.01.
fn trap_world() -> Value {
    json!({
        "name": "trap",
        "map": ["SF..G", "#T###"],
        "cells": {
            "S": {"start": true},
            "F": {"forbidden": ["down"]},
            "T": {"reward": -10.0, "terminal": true},
            "#": {"blocked": true},
            "G": {"reward": 1.0, "terminal": true}
        },
        "step_reward": -0.01,
        "moves": {"forward": 1.0},
        "gamma": 0.99,
        "max_steps": 30
    })
}

fn trap_config(algorithm: &str) -> Value {
    let mut c = tiny_config(algorithm);
    c["env"] = json!({ "grid": trap_world() });
    c["episodes"] = 60.into();
    // High entropy early: an unmasked policy walks into the trap.
    c["actor_optimizer"]["lr"] = 1e-3.into();
    common::set_algorithm_keys(&mut c, algorithm);
    c
}

/// Every algorithm trains on the trap world without ever entering the trap; with the
/// masks off the same runs do enter it (the test can fail).
#[test]
fn no_algorithm_takes_a_forbidden_move() {
    let tmp = common::tempdir();
    for algorithm in [
        "reinforce",
        "actor-critic",
        "actor-critic-traces",
        "a2c",
        "ppo",
    ] {
        let cfg = write_config(
            tmp.path(),
            &format!("{algorithm}.json"),
            &trap_config(algorithm),
        );
        for (mask, trapped) in [("auto", false), ("off", true)] {
            let out = tmp.path().join(format!("{algorithm}-{mask}"));
            common::train_ok(&cfg, &out, &["--set", &format!("env.action_mask={mask}")]);
            let entered = (0..2)
                .flat_map(|k| returns_of(&out.join(format!("run-{k}"))))
                .filter(|&r| r < -5.0)
                .count();
            assert_eq!(entered > 0, trapped, "{algorithm}, masks {mask}: {entered}");
            if mask == "auto" {
                let eval = common::pgrl()
                    .args(["eval", "--greedy", "--episodes", "5"])
                    .arg(&out)
                    .assert()
                    .success();
                let text = String::from_utf8_lossy(&eval.get_output().stdout).to_string();
                assert!(!text.contains("-10."), "{algorithm}: {text}");
            }
        }
    }
}

/// The exact optimum with a forbidden move: from S . F . G (a second row below), F forbids
/// the move right, so the shortest path takes 6 steps instead of 4.
#[test]
fn the_solver_honours_forbidden_moves() {
    let world = |forbidden: &[&str]| {
        let text = json!({
            "map": ["S.F.G", "....."],
            "cells": {
                "S": {"start": true},
                "F": {"forbidden": forbidden},
                "G": {"reward": 1.0, "terminal": true}
            },
            "step_reward": -0.1,
            "moves": {"forward": 1.0},
            "gamma": 0.99
        })
        .to_string();
        GridWorld::from_json_str(&text, "detour").unwrap()
    };
    let solve = |w: &GridWorld| w.mdp().solve(1e-12).unwrap();
    let free = solve(&world(&[]));
    let masked_world = world(&["right"]);
    let masked = solve(&masked_world);
    let ret = |s: &pgrl::solve::Solution| s.start_undiscounted_return.unwrap();
    assert!((ret(&free) - 0.7).abs() < 1e-9, "{}", ret(&free));
    assert!((ret(&masked) - 0.5).abs() < 1e-9, "{}", ret(&masked));
    let f = masked_world.index((0, 2));
    assert_ne!(
        masked.policy[f],
        Some(3),
        "the greedy policy moves right in F"
    );
    assert!(!masked.optimal_actions(f).contains(&3));
    assert_eq!(masked_world.mask_of(f), Some(vec![true, true, true, false]));
}

/// Bad `forbidden` keys are refused in one line naming the key.
#[test]
fn bad_forbidden_moves_are_refused() {
    for (cells, needle) in [
        (
            json!({"S": {"start": true, "forbidden": ["north"]}}),
            "\"north\" is not an action",
        ),
        (
            json!({"S": {"start": true, "forbidden": ["up", "down", "left", "right"]}}),
            "every action is forbidden",
        ),
        (
            json!({"S": {"start": true}, "G": {"terminal": true, "forbidden": ["up"]}}),
            "only for cells where the agent acts",
        ),
    ] {
        let mut text = json!({"map": ["S.G"], "moves": {"forward": 1.0}, "gamma": 0.9});
        text["cells"] = cells;
        if text["cells"].get("G").is_none() {
            text["cells"]["G"] = json!({"terminal": true});
        }
        let err = GridWorld::from_json_str(&text.to_string(), "w.json")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(needle) && err.starts_with("w.json: key \"cells."),
            "{err}"
        );
    }
}

/// A masked run stopped between updates resumes to the same bits as a straight one (the
/// episodes in progress replayed, their masks with them), and runs batched into one
/// cohort give the bits of runs trained alone.
#[test]
fn masked_runs_resume_exactly_and_batch_bit_identically() {
    let tmp = common::tempdir();
    for algorithm in ["ppo", "actor-critic"] {
        let mut c = trap_config(algorithm);
        c["runs"] = 3.into();
        let cfg = write_config(tmp.path(), &format!("{algorithm}.json"), &c);
        let straight = tmp.path().join(format!("{algorithm}-straight"));
        common::train_ok(&cfg, &straight, &["--jobs", "1"]);
        let split = tmp.path().join(format!("{algorithm}-split"));
        common::train_ok(&cfg, &split, &["--jobs", "2", "--episodes", "23"]);
        common::resume_ok(&split, &["--episodes", "60"]);
        common::same_runs(&straight, &split, 3, &["entropy"]);
        let config = pgrl::config::Config::load(&cfg).unwrap();
        let alone =
            common::train_batched(&tmp.path().join(format!("{algorithm}-a")), &config, false);
        let together =
            common::train_batched(&tmp.path().join(format!("{algorithm}-b")), &config, true);
        assert_eq!(alone, together, "{algorithm}");
    }
}
