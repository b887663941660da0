//! Gridworld files: validation messages, the file-based Cat-vs-Monsters against the
//! original implementation bit for bit, and the solver on every shipped world.

mod common;

use pgrl::env::cat_monsters::{GridModel, solve_cat_monsters};
use pgrl::env::grid_solution::solve;
use pgrl::env::{CatMonsters, Env, GridAction, GridWorld};
use pgrl::rng::stream;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

fn shipped(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("configs/envs")
        .join(name)
}

fn world(name: &str) -> GridWorld {
    GridWorld::from_file(shipped(name)).unwrap()
}

fn parse(text: &str) -> anyhow::Result<GridWorld> {
    GridWorld::from_json_str(text, "w.json")
}

// ---------------------------------------------------------------- validation

/// A valid world with `{MAP}`, `{CELLS}`, `{MOVES}` substituted.
fn template(map: &str, cells: &str, moves: &str, extra: &str) -> String {
    format!(r##"{{"map": {map}, "cells": {cells}, "moves": {moves}, "gamma": 0.9{extra}}}"##)
}

const CELLS: &str =
    r##"{"S": {"start": true}, "#": {"blocked": true}, "G": {"terminal": true, "reward": 1}}"##;
const MOVES: &str = r##"{"forward": 0.8, "left": 0.1, "right": 0.1}"##;

#[test]
fn a_valid_template_parses() {
    let w = parse(&template(r##"["S.#", "..G"]"##, CELLS, MOVES, "")).unwrap();
    assert_eq!((w.rows(), w.cols(), w.name()), (2, 3, "w"));
}

#[test]
fn bad_files_give_one_line_naming_the_file_and_the_place() {
    let cases: &[(String, &str)] = &[
        (
            template(r##"["S.#", ".XG"]"##, CELLS, MOVES, ""),
            "map row 1, column 1: unknown cell 'X'",
        ),
        (
            template(r##"["S.#", "..G."]"##, CELLS, MOVES, ""),
            "key \"map\": row 1 has 4 cells, row 0 has 3",
        ),
        (
            template("[]", CELLS, MOVES, ""),
            "key \"map\": the map is empty",
        ),
        (
            template(r##"[""]"##, CELLS, MOVES, ""),
            "key \"map\": the map is empty",
        ),
        (
            template(r##"["..#", "..G"]"##, CELLS, MOVES, ""),
            "no start cell",
        ),
        (
            template(
                r##"["S.", ".G"]"##,
                r##"{"S": {"start": true, "blocked": true}, "G": {"terminal": true}}"##,
                MOVES,
                "",
            ),
            "key \"cells.S\": a start cell cannot be blocked",
        ),
        (
            template(
                r##"["S.", ".."]"##,
                r##"{"S": {"start": true, "terminal": true}}"##,
                MOVES,
                "",
            ),
            "every start cell is terminal",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                CELLS,
                r##"{"forward": 0.8, "left": 0.1}"##,
                "",
            ),
            "key \"moves\": the probabilities sum to 0.9",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                CELLS,
                r##"{"forward": 0.8, "left": 0.1, "right": 0.1000001}"##,
                "",
            ),
            "key \"moves\": the probabilities sum to",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                CELLS,
                r##"{"forward": 1.2, "left": -0.2}"##,
                "",
            ),
            "key \"moves.forward\": probability 1.2 is not in [0, 1]",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                CELLS,
                r##"{"forward": 1.0, "left": -0.2, "right": 0.2}"##,
                "",
            ),
            "key \"moves.left\": probability -0.2 is not in [0, 1]",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                CELLS,
                MOVES,
                r##", "colour": "red""##,
            ),
            "key \"colour\": unknown field `colour`",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                r##"{"S": {"start": true, "wet": true}, "#": {"blocked": true}, "G": {"terminal": true}}"##,
                MOVES,
                "",
            ),
            "key \"cells.S.wet\": unknown field `wet`",
        ),
        (
            template(r##"["S.#", "..G"]"##, CELLS, r##"{"forwards": 1}"##, ""),
            "key \"moves.forwards\": unknown field `forwards`",
        ),
        (
            template(r##"["S.#", "..G"]"##, CELLS, MOVES, r##", "gamma2": 1"##),
            "key \"gamma2\": unknown field",
        ),
        (
            template(r##"["S.#", "..G"]"##, CELLS, MOVES, r##", "max_steps": 0"##),
            "key \"max_steps\": must be at least 1",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                CELLS,
                MOVES,
                r##", "max_steps": -3"##,
            ),
            "key \"max_steps\": invalid value",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                r##"{"S": {"start": true}, "#": {"blocked": true}, "G": {"terminal": true, "reward": "lots"}}"##,
                MOVES,
                "",
            ),
            "key \"cells.G.reward\": invalid type",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                r##"{"S": {"start": true}, "#": {"blocked": true, "reward": 3}, "G": {"terminal": true}}"##,
                MOVES,
                "",
            ),
            "key \"cells.#\": a blocked cell is never entered",
        ),
        (
            template(
                r##"["S.C", "..G"]"##,
                r##"{"S": {"start": true}, "C": {"to_start": true, "terminal": true}, "G": {"terminal": true}}"##,
                MOVES,
                "",
            ),
            "key \"cells.C\": a to_start cell cannot also be terminal",
        ),
        (
            template(
                r##"["S.#", "..G"]"##,
                r##"{"S": {"start": true}, "ab": {"blocked": true}, "G": {"terminal": true}}"##,
                MOVES,
                "",
            ),
            "key \"cells.ab\": a cell key must be one character",
        ),
        (
            template(
                r##"["S..", "..G"]"##,
                r##"{"S": {"start": true}, ".": {"reward": 1}, "G": {"terminal": true}}"##,
                MOVES,
                "",
            ),
            "\".\" is the plain cell",
        ),
        (
            r##"{"map": ["S.G"], "cells": {"S": {"start": true}}, "gamma": 0.9}"##.to_string(),
            "missing field `moves`",
        ),
        (
            template(r##"["S.#", "..G"]"##, CELLS, MOVES, r##", "gamma": 1.5"##)
                .replace(r##""gamma": 0.9, "##, ""),
            "key \"gamma\": 1.5 is not in [0, 1]",
        ),
        (
            r##"{"map": ["S.G"] "cells": {}}"##.to_string(),
            "invalid JSON: expected `,` or `}` at line 1 column 17",
        ),
        (
            template(r##"["S.#", "..G"]"##, CELLS, MOVES, "") + " trailing",
            "invalid JSON: trailing characters",
        ),
    ];
    let dir = common::tempdir();
    for (i, (text, expected)) in cases.iter().enumerate() {
        let path = dir.path().join(format!("bad{i}.json"));
        std::fs::write(&path, text).unwrap();
        let message = format!("{:#}", GridWorld::from_file(&path).unwrap_err());
        let prefix = format!("{}: ", path.display());
        assert!(
            message.starts_with(&prefix),
            "case {i}: {message:?} does not start with the file"
        );
        assert!(
            message.contains(expected),
            "case {i}: {message:?} lacks {expected:?}"
        );
        assert!(!message.contains('\n'), "case {i}: {message:?}");
    }
}

#[test]
fn an_unreadable_file_is_one_line_too() {
    let message = format!(
        "{:#}",
        GridWorld::from_file("/nonexistent/world.json").unwrap_err()
    );
    assert!(message.starts_with("cannot read gridworld file /nonexistent/world.json: "));
    assert!(!message.contains('\n'));
}

#[test]
fn every_shipped_file_is_valid() {
    for entry in std::fs::read_dir(shipped("")).unwrap() {
        let path = entry.unwrap().path();
        let w = GridWorld::from_file(&path).unwrap();
        assert_eq!(
            w.name(),
            path.file_stem().unwrap().to_str().unwrap(),
            "{}",
            path.display()
        );
        assert_eq!(w.observation_dim(), w.rows() * w.cols());
        assert_eq!(w.num_actions(), 4);
        solve(&w, 1e-12).unwrap();
    }
}

#[test]
fn shipped_maps_are_gymnasiums() {
    let fl8 = world("frozenlake-8x8.json");
    let expected = [
        "SFFFFFFF", "FFFFFFFF", "FFFHFFFF", "FFFFFHFF", "FFFHFFFF", "FHHFFFHF", "FHFFHFHF",
        "FFFHFFFG",
    ];
    assert_eq!(fl8.map(), expected);
    assert_eq!((fl8.max_steps(), fl8.gamma()), (Some(200), 0.99));
    let fl4 = world("frozenlake-4x4.json");
    assert_eq!(fl4.map(), ["SFFF", "FHFH", "FFFH", "HFFG"]);
    assert_eq!(fl4.max_steps(), Some(100));
    for w in [&fl4, &fl8] {
        let m = w.moves();
        assert!((m.forward - 1.0 / 3.0).abs() < 1e-15 && m.back == 0.0 && m.stay == 0.0);
        assert_eq!(m.left, m.right);
    }
    let cliff = world("cliffwalking.json");
    assert_eq!(
        (cliff.rows(), cliff.cols(), cliff.max_steps()),
        (4, 12, None)
    );
    assert_eq!(cliff.start_cells(), &[cliff.index((3, 0))]);
    for c in 1..11 {
        let t = cliff.cell_type(cliff.index((3, c)));
        assert!(t.to_start && t.reward == Some(-100.0));
    }
    assert!(cliff.cell_type(cliff.index((3, 11))).terminal);
    let g = world("gridworld-687.json");
    let blocked: Vec<usize> = (0..25).filter(|&i| g.cell_type(i).blocked).collect();
    assert_eq!(blocked, [g.index((2, 2)), g.index((3, 2))]);
    assert_eq!(g.reward_of(g.index((4, 2))), -10.0);
    assert_eq!(g.reward_of(g.index((4, 4))), 10.0);
    assert!(g.cell_type(g.index((4, 4))).terminal);
    assert_eq!(g.reward_of(g.index((1, 1))), 0.0);
}

// ---------------------------------------------------------------- bit identity

/// Cat-vs-Monsters as it was implemented before gridworld files (constants, the outcome
/// table intended/right/left/stay, one `f64` per step, one `u64` per reset).
struct ReferenceCat {
    cell: (usize, usize),
    noise: ChaCha8Rng,
    elapsed: usize,
    max: usize,
}

impl ReferenceCat {
    const FURNITURE: [(usize, usize); 4] = [(2, 1), (2, 2), (2, 3), (3, 2)];
    const MONSTERS: [(usize, usize); 2] = [(0, 3), (4, 1)];

    fn moved(cell: (usize, usize), d: (isize, isize)) -> (usize, usize) {
        let (r, c) = (cell.0 as isize + d.0, cell.1 as isize + d.1);
        if !(0..5).contains(&r) || !(0..5).contains(&c) {
            return cell;
        }
        let next = (r as usize, c as usize);
        if Self::FURNITURE.contains(&next) {
            cell
        } else {
            next
        }
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> (usize, usize) {
        self.cell = (0, 0);
        self.noise = ChaCha8Rng::seed_from_u64(rng.next_u64());
        self.elapsed = 0;
        self.cell
    }

    fn step(&mut self, action: usize) -> (f64, bool, bool) {
        self.elapsed += 1;
        let truncated = self.elapsed >= self.max;
        if self.cell == (4, 4) {
            return (0.0, true, truncated);
        }
        // up, down, left, right; right-of and left-of as in GridAction.
        let delta = [(-1, 0), (1, 0), (0, -1), (0, 1)];
        let right_of = [3, 2, 0, 1];
        let left_of = [2, 3, 1, 0];
        let outcomes = [
            (Self::moved(self.cell, delta[action]), 0.70),
            (Self::moved(self.cell, delta[right_of[action]]), 0.12),
            (Self::moved(self.cell, delta[left_of[action]]), 0.12),
            (self.cell, 0.06),
        ];
        let u: f64 = self.noise.random();
        let mut next = self.cell;
        let mut cumulative = 0.0;
        for (cell, p) in outcomes {
            cumulative += p;
            next = cell;
            if u < cumulative {
                break;
            }
        }
        self.cell = next;
        let reward = if next == (4, 4) {
            10.0
        } else if Self::MONSTERS.contains(&next) {
            -8.0
        } else {
            -0.05
        };
        (reward, next == (4, 4), truncated)
    }
}

fn onehot(cell: (usize, usize)) -> Vec<f32> {
    let mut v = vec![0.0; 25];
    v[cell.0 * 5 + cell.1] = 1.0;
    v
}

#[test]
fn the_cat_monsters_file_replays_the_original_env_bit_for_bit() {
    let mut file = world("cat-monsters.json");
    let mut built_in = CatMonsters::new();
    let mut reference = ReferenceCat {
        cell: (0, 0),
        noise: ChaCha8Rng::seed_from_u64(0),
        elapsed: 0,
        max: 1000,
    };
    assert_eq!(file.max_episode_steps(), 1000);
    assert_eq!(built_in.max_episode_steps(), 1000);
    let (mut rng_file, mut rng_built_in, mut rng_ref) =
        (stream(11, 0), stream(11, 0), stream(11, 0));
    let mut actions = stream(11, 1);
    let mut steps = 0;
    for episode in 0..2000 {
        // Some short caps, to cover truncation too.
        let cap = if episode % 5 == 0 { 7 } else { 1000 };
        file = file.with_max_episode_steps(cap);
        built_in = built_in.with_max_episode_steps(cap);
        reference.max = cap;
        let obs = onehot(reference.reset(&mut rng_ref));
        assert_eq!(file.reset(&mut rng_file).unwrap(), obs);
        assert_eq!(built_in.reset(&mut rng_built_in).unwrap(), obs);
        loop {
            // Mostly a fixed direction, so that episodes reach the Food and stay there.
            let a = if actions.random_bool(0.5) {
                [1, 3][episode % 2]
            } else {
                actions.random_range(0..4)
            };
            let (reward, terminated, truncated) = reference.step(a);
            for step in [file.step(a).unwrap(), built_in.step(a).unwrap()] {
                assert_eq!(step.reward.to_bits(), reward.to_bits());
                assert_eq!((step.terminated, step.truncated), (terminated, truncated));
                assert_eq!(step.observation, onehot(reference.cell));
            }
            steps += 1;
            if truncated || (terminated && actions.random_bool(0.9)) {
                break;
            }
        }
    }
    assert!(steps > 50_000, "{steps} steps");
    assert_eq!(rng_file, rng_ref);
    assert_eq!(rng_built_in, rng_ref);
}

// ---------------------------------------------------------------- solver figures

#[test]
fn cat_monsters_figures_from_the_file_and_the_built_in() {
    let from_file = solve(&world("cat-monsters.json"), 1e-12).unwrap();
    let built_in = solve_cat_monsters(1e-12);
    for sol in [&from_file, &built_in] {
        assert!(
            (sol.solution().start_value - 2.663889).abs() < 1e-6,
            "{}",
            sol.solution().start_value
        );
        let ret = sol.solution().start_undiscounted_return.unwrap();
        assert!((ret - 7.680577).abs() < 1e-6, "{ret}");
        assert!((sol.solution().start_success_probability.unwrap() - 1.0).abs() < 1e-12);
        // The 1000-step cap almost never bites.
        assert!((sol.solution().start_return_within_limit.unwrap() - ret).abs() < 1e-9);
    }
    assert_eq!(from_file.solution().values, built_in.solution().values);
    assert_eq!(from_file.solution().policy, built_in.solution().policy);
    assert_eq!(
        from_file.solution().start_expected_length,
        built_in.solution().start_expected_length
    );
    // The Cat-vs-Monsters policy picture as it always looked.
    assert_eq!(
        built_in.policy_grid(&built_in.solution().policy),
        [
            "→ ↓ ← ↓ ↓",
            "→ → → → ↓",
            "↑ # # # ↓",
            "↑ ← # ↓ ↓",
            "↑ → → → F"
        ]
    );
    assert!(
        built_in
            .mismatched_cells(&built_in.solution().policy)
            .is_empty()
    );
    let mut wrong = built_in.solution().policy.clone();
    wrong[GridModel::index((0, 1))] = Some(GridAction::Up as usize);
    assert_eq!(built_in.mismatched_cells(&wrong), [(0, 1)]);
}

#[test]
fn gridworld_687_figures() {
    let sol = solve(&world("gridworld-687.json"), 1e-12).unwrap();
    assert!(
        (sol.solution().start_value - 4.018690).abs() < 1e-6,
        "{}",
        sol.solution().start_value
    );
    // Every episode of the optimal policy ends at the goal and never enters the water.
    let ret = sol.solution().start_undiscounted_return.unwrap();
    assert!((ret - 10.0).abs() < 1e-9, "{ret}");
    assert!(!sol.reachable_cells().contains(&(4, 2)));
    assert!((sol.solution().start_success_probability.unwrap() - 1.0).abs() < 1e-12);
}

#[test]
fn frozenlake_figures() {
    let sol8 = solve(&world("frozenlake-8x8.json"), 1e-12).unwrap();
    assert!(
        (sol8.solution().start_value - 0.414640).abs() < 1e-6,
        "{}",
        sol8.solution().start_value
    );
    let within = sol8.solution().start_success_within_limit.unwrap();
    let ever = sol8.solution().start_success_probability.unwrap();
    assert!((within - 0.862955).abs() < 1e-6, "{within}");
    assert!((ever - 0.893841).abs() < 1e-6, "{ever}");
    // The only reward is the goal's 1, so the undiscounted return is the success probability.
    assert!((sol8.solution().start_undiscounted_return.unwrap() - ever).abs() < 1e-12);
    assert!((sol8.solution().start_return_within_limit.unwrap() - within).abs() < 1e-12);
    // A config's step cap replaces the file's in the finite-horizon figures.
    let capped = solve(
        &world("frozenlake-8x8.json").with_max_episode_steps(100),
        1e-12,
    )
    .unwrap();
    assert_eq!(capped.solution().time_limit, Some(100));
    assert_eq!(capped.solution().policy, sol8.solution().policy);
    assert!(capped.solution().start_success_within_limit.unwrap() < within - 0.2);

    let sol4 = solve(&world("frozenlake-4x4.json"), 1e-12).unwrap();
    assert!(
        (sol4.solution().start_value - 0.542026).abs() < 1e-6,
        "{}",
        sol4.solution().start_value
    );
    assert!((sol4.solution().start_success_probability.unwrap() - 14.0 / 17.0).abs() < 1e-12);
    let within4 = sol4.solution().start_success_within_limit.unwrap();
    assert!((within4 - 0.740165).abs() < 1e-6, "{within4}");
}

#[test]
fn frozenlake_success_within_the_limit_matches_rollouts() {
    let mut env = world("frozenlake-8x8.json");
    let sol = solve(&env, 1e-12).unwrap();
    let mut rng = stream(3, 0);
    let episodes = 20_000;
    let mut wins = 0;
    for _ in 0..episodes {
        env.reset(&mut rng).unwrap();
        loop {
            let a = sol.solution().policy[env.cell()].unwrap();
            let step = env.step(a).unwrap();
            if step.terminated || step.truncated {
                wins += usize::from(step.terminated && step.reward > 0.0);
                break;
            }
        }
    }
    let p = sol.solution().start_success_within_limit.unwrap();
    let freq = wins as f64 / episodes as f64;
    let sigma = (p * (1.0 - p) / episodes as f64).sqrt();
    assert!((freq - p).abs() < 4.0 * sigma, "sampled {freq}, exact {p}");
}

#[test]
fn cliffwalking_optimum_and_its_cliff() {
    let w = world("cliffwalking.json");
    let sol = solve(&w, 1e-12).unwrap();
    // Up, eleven steps right along the cliff edge, down into the goal: 13 steps of -1.
    assert_eq!(sol.solution().start_value, -13.0);
    assert_eq!(sol.solution().start_undiscounted_return, Some(-13.0));
    assert_eq!(sol.solution().start_expected_length, Some(13.0));
    assert_eq!(sol.solution().start_success_probability, None);
    assert_eq!(sol.solution().start_success_within_limit, None);
    let mut path = vec![(3, 0)];
    path.extend((0..12).map(|c| (2, c)));
    path.sort();
    assert_eq!(sol.reachable_cells(), path);

    // Stepping off the edge: reward -100, back at the start, not terminated.
    let mut env = w.clone();
    env.reset(&mut stream(0, 0)).unwrap();
    let step = env.step(GridAction::Right as usize).unwrap();
    assert_eq!(
        (step.reward, step.terminated, step.truncated),
        (-100.0, false, false)
    );
    assert_eq!(env.cell(), w.index((3, 0)));
    // The goal step pays the step reward and terminates.
    let mut env = w.clone().with_cell((2, 11));
    let step = env.step(GridAction::Down as usize).unwrap();
    assert_eq!((step.reward, step.terminated), (-1.0, true));
}

#[test]
fn to_start_jumps_to_a_uniform_start_with_the_cells_reward() {
    let text = r##"{"map": ["A.C", "B.G"], "step_reward": -1,
        "cells": {"A": {"start": true}, "B": {"start": true},
                  "C": {"to_start": true, "reward": -5}, "G": {"terminal": true}},
        "moves": {"forward": 1}, "gamma": 0.9, "max_steps": 50}"##;
    let w = parse(text).unwrap();
    let (a, b, c) = (w.index((0, 0)), w.index((1, 0)), w.index((0, 2)));
    assert_eq!(w.start_cells(), &[a, b]);
    // The model splits the jump evenly.
    let t = w.transitions(w.index((0, 1)), GridAction::Right);
    assert_eq!(t.len(), 2);
    assert!(
        t.iter()
            .all(|t| t.probability == 0.5 && t.reward == -5.0 && !t.terminated)
    );
    assert_eq!([t[0].next, t[1].next], [a, b]);
    // The env: uniform over both starts, at reset and after the jump; the caller's RNG
    // gives one u64 per reset whatever the number of starts.
    let mut env = w.clone();
    let mut rng = stream(5, 0);
    let mut reference = stream(5, 0);
    let (mut at_reset, mut after_jump) = ([0usize; 2], [0usize; 2]);
    let n = 4000;
    for _ in 0..n {
        env.reset(&mut rng).unwrap();
        reference.next_u64();
        assert_eq!(rng, reference);
        at_reset[usize::from(env.cell() == b)] += 1;
        env = env.with_cell((0, 1));
        let step = env.step(GridAction::Right as usize).unwrap();
        assert_eq!((step.reward, step.terminated), (-5.0, false));
        assert_ne!(env.cell(), c);
        after_jump[usize::from(env.cell() == b)] += 1;
    }
    let sigma = (0.25 / n as f64).sqrt();
    for counts in [at_reset, after_jump] {
        let freq = counts[0] as f64 / n as f64;
        assert!((freq - 0.5).abs() < 5.0 * sigma, "{counts:?}");
    }
    // The solver averages over the starts: 3 steps to the goal from A, 2 from B.
    let sol = solve(&w, 1e-12).unwrap();
    assert_eq!(sol.solution().start_expected_length, Some(2.5));
    assert_eq!(sol.solution().start_undiscounted_return, Some(-2.5));
    assert_eq!(sol.start_cells(), [(0, 0), (1, 0)]);
}

#[test]
fn staying_in_a_reward_cell_earns_it_again() {
    let text = r##"{"map": ["SR"], "cells": {"S": {"start": true}, "R": {"reward": 2}},
        "moves": {"forward": 1}, "gamma": 0.5}"##;
    let mut env = parse(text).unwrap().with_cell((0, 1));
    for _ in 0..3 {
        let step = env.step(GridAction::Right as usize).unwrap();
        assert_eq!((step.reward, step.terminated), (2.0, false));
    }
}

#[test]
fn a_policy_that_never_ends_an_episode_has_no_return_or_length() {
    // Sitting in R forever (+1 a step) beats walking into the goal.
    let text = r##"{"map": ["S.R", "..G"], "cells": {"S": {"start": true}, "R": {"reward": 1},
        "G": {"terminal": true}}, "moves": {"forward": 1}, "gamma": 0.9, "max_steps": 100}"##;
    let sol = solve(&parse(text).unwrap(), 1e-12).unwrap();
    assert!((sol.solution().start_value - (0.0 + 0.9 * 1.0 / (1.0 - 0.9))).abs() < 1e-9);
    assert_eq!(sol.solution().start_undiscounted_return, None);
    assert_eq!(sol.solution().start_expected_length, None);
    assert!(sol.expected_visits((0, 0)).is_nan());
    assert_eq!(sol.solution().start_success_probability, None);
    let json = serde_json::to_value(&sol).unwrap();
    assert!(json["start_undiscounted_return"].is_null());
    assert!(json["start_expected_length"].is_null());
    assert!(json["expected_visits"].is_null());

    // A goal that cannot be reached: every policy loops.
    let text = r##"{"map": ["S#G"], "cells": {"S": {"start": true}, "#": {"blocked": true},
        "G": {"terminal": true, "reward": 1}}, "moves": {"forward": 1}, "gamma": 0.9,
        "max_steps": 10}"##;
    let sol = solve(&parse(text).unwrap(), 1e-12).unwrap();
    assert_eq!(sol.solution().start_undiscounted_return, None);
    assert_eq!(sol.solution().start_success_probability, Some(0.0));
    assert_eq!(sol.solution().start_success_within_limit, Some(0.0));
}

#[test]
fn gamma_one_without_a_way_out_is_an_error_not_a_hang() {
    let text = r##"{"map": ["S#G"], "step_reward": -1, "cells": {"S": {"start": true},
        "#": {"blocked": true}, "G": {"terminal": true}}, "moves": {"forward": 1},
        "gamma": 1}"##;
    let message = format!("{:#}", solve(&parse(text).unwrap(), 1e-12).unwrap_err());
    assert!(message.contains("did not converge"), "{message}");
}

#[test]
fn a_worlds_registry_entry_builds_capped_copies_with_a_reference() {
    let spec = world("frozenlake-4x4.json").spec();
    assert_eq!(spec.name, "frozenlake-4x4");
    let env = (spec.make)(Default::default()).unwrap();
    assert_eq!((env.observation_dim(), env.max_episode_steps()), (16, 100));
    let options = pgrl::env::EnvOptions {
        max_episode_steps: Some(7),
        ..Default::default()
    };
    assert_eq!((spec.make)(options).unwrap().max_episode_steps(), 7);
    let references = (spec.references)(Default::default());
    assert_eq!(references.len(), 1);
    assert!((references[0].value - 0.740165).abs() < 1e-6);
    // Without a limit, the reference is the undiscounted return.
    let cliff = (world("cliffwalking.json").spec().references)(Default::default());
    assert_eq!(cliff[0].value, -13.0);
    // The built-in Cat-vs-Monsters keeps its optimum.
    let cat = (pgrl::env::cat_monsters::spec().references)(Default::default());
    assert!((cat[0].value - 7.680577).abs() < 1e-6);
}

// ---------------------------------------------------------------- the CLI

#[test]
fn pgrl_solve_takes_a_file_or_a_built_in_name() {
    let out = std::process::Command::new(common::bin())
        .args([
            "solve",
            shipped("frozenlake-8x8.json").to_str().unwrap(),
            "--json",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "gamma",
        "values",
        "q_values",
        "policy",
        "start_value",
        "start_undiscounted_return",
        "start_expected_length",
        "start_success_probability",
        "start_success_within_limit",
        "expected_visits",
        "action_gaps",
        "reachable_cells",
        "iterations",
    ] {
        assert!(json.get(key).is_some(), "{key} missing");
    }
    let within = json["start_success_within_limit"].as_f64().unwrap();
    assert!((within - 0.862955).abs() < 1e-6);

    let out = std::process::Command::new(common::bin())
        .args(["solve", "cat-monsters", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((json["start_value"].as_f64().unwrap() - 2.663889).abs() < 1e-6);

    let out = std::process::Command::new(common::bin())
        .args(["solve", "no-such-world.json"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("no-such-world.json"));
}

// ------------------------------------------------------- configs that name a file

/// `"env": {"file": ...}` (relative to the config's folder) trains exactly as the built-in
/// env does: Cat-vs-Monsters from configs/envs/cat-monsters.json gives the built-in's
/// returns bit for bit; the experiment's config.json holds the world itself.
#[test]
fn a_gridworld_file_trains_as_the_built_in_env() {
    let tmp = common::tempdir();
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir_all(tmp.path().join("envs")).unwrap();
    std::fs::copy(
        manifest.join("configs/envs/cat-monsters.json"),
        tmp.path().join("envs/cat.json"),
    )
    .unwrap();
    let mut c = common::tiny_config("actor-critic");
    let built_in = common::write_config(tmp.path(), "built-in.json", &c);
    c["env"] = serde_json::json!({"file": "envs/cat.json", "max_episode_steps": 60});
    let from_file = common::write_config(tmp.path(), "file.json", &c);
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    common::train_ok(&built_in, &a, &[]);
    // From another working directory: the file is found relative to the config.
    common::pgrl()
        .current_dir(std::env::temp_dir())
        .args(["train", "-q", "--config"])
        .arg(&from_file)
        .arg("--out")
        .arg(&b)
        .assert()
        .success();
    for k in 0..2 {
        assert_eq!(
            common::returns_of(&a.join(format!("run-{k}"))),
            common::returns_of(&b.join(format!("run-{k}"))),
            "run {k}"
        );
    }
    let stored = common::read_json(&b.join("config.json"));
    assert!(stored["env"]["grid"]["map"].is_array(), "{stored}");
    // The experiment no longer needs the file.
    std::fs::remove_file(tmp.path().join("envs/cat.json")).unwrap();
    common::pgrl()
        .args(["resume", "-q", "--episodes", "35"])
        .arg(&b)
        .assert()
        .success();
}

/// A bad gridworld file, or an env with two sources, is one line and exit 2 before any
/// training.
#[test]
fn bad_env_sections_are_refused_before_training() {
    let tmp = common::tempdir();
    std::fs::write(
        tmp.path().join("ragged.json"),
        r#"{"map": ["S..", ".."], "cells": {"S": {"start": true}}, "moves": {"forward": 1.0}, "gamma": 0.9}"#,
    )
    .unwrap();
    for (env, needle) in [
        (serde_json::json!({"file": "ragged.json"}), "ragged.json"),
        (serde_json::json!({"file": "missing.json"}), "missing.json"),
        (
            serde_json::json!({"name": "cartpole", "gymnasium": "CartPole-v1"}),
            "exactly one of",
        ),
    ] {
        let mut c = common::tiny_config("reinforce");
        c["env"] = env;
        let cfg = common::write_config(tmp.path(), "c.json", &c);
        let out = tmp.path().join("e");
        let assert = common::pgrl()
            .args(["train", "-q", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .assert()
            .failure();
        let output = assert.get_output();
        let err = String::from_utf8_lossy(&output.stderr).to_string();
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{needle:?} not in {err}");
        assert!(!out.exists(), "nothing written for {needle}");
        if needle != "exactly one of" {
            assert_eq!(output.status.code(), Some(2), "{err}");
        }
    }
}
