//! Cat-vs-Monsters: the sampled environment agrees with the exact model, and the solver's
//! figures agree with Monte Carlo rollouts of its policy.

use pgrl::env::cat_monsters::{FOOD, GAMMA, NUM_CELLS, solve_cat_monsters};
use pgrl::env::{CatMonsters, Env, GridAction, GridModel};
use pgrl::rng::stream;

#[test]
fn sampled_transitions_match_the_model() {
    let n = 20_000;
    for cell in GridModel::states().filter(|&c| !GridModel::is_terminal(c)) {
        for action in GridAction::ALL {
            let mut counts = [0usize; NUM_CELLS];
            let mut env =
                CatMonsters::with_state([cell.0 as f64, cell.1 as f64]).with_noise_seed(7);
            for _ in 0..n {
                env = CatMonsters::with_state([cell.0 as f64, cell.1 as f64])
                    .with_noise_seed_from(&mut env);
                let step = env.step(action as usize).unwrap();
                let [r, c] = env.state();
                let next = (r as usize, c as usize);
                assert_eq!(step.reward, GridModel::reward(next));
                assert_eq!(step.terminated, next == FOOD);
                counts[GridModel::index(next)] += 1;
            }
            let mut expected = [0.0; NUM_CELLS];
            for (next, p) in GridModel::outcomes(cell, action) {
                expected[GridModel::index(next)] += p;
            }
            for i in 0..NUM_CELLS {
                let p = expected[i];
                let freq = counts[i] as f64 / n as f64;
                let sigma = (p * (1.0 - p) / n as f64).sqrt();
                assert!(
                    (freq - p).abs() <= 5.0 * sigma + 1e-12,
                    "{cell:?} {action:?} -> {:?}: sampled {freq}, model {p}",
                    GridModel::cell(i)
                );
            }
        }
    }
}

#[test]
fn value_iteration_satisfies_bellman_optimality() {
    let sol = solve_cat_monsters(1e-12);
    for cell in GridModel::states().filter(|&c| !GridModel::is_terminal(c)) {
        let best = GridAction::ALL
            .iter()
            .map(|&a| {
                GridModel::outcomes(cell, a)
                    .iter()
                    .map(|&(next, p)| {
                        let v = if next == FOOD {
                            0.0
                        } else {
                            sol.solution().values[GridModel::index(next)]
                        };
                        p * (GridModel::reward(next) + GAMMA * v)
                    })
                    .sum::<f64>()
            })
            .fold(f64::NEG_INFINITY, f64::max);
        assert!((best - sol.solution().values[GridModel::index(cell)]).abs() < 1e-10);
    }
    // Known optimum of this task (to the printed precision).
    assert!(
        (sol.solution().start_value - 2.663889).abs() < 1e-6,
        "{}",
        sol.solution().start_value
    );
}

#[test]
fn solver_figures_match_monte_carlo_rollouts() {
    let sol = solve_cat_monsters(1e-12);
    let mut env = CatMonsters::new();
    let mut rng = stream(42, 0);
    let episodes = 40_000;
    let (mut sum, mut sum_sq, mut len_sum, mut disc_sum) = (0.0, 0.0, 0.0, 0.0);
    let mut visits = [0.0f64; 25];
    for _ in 0..episodes {
        env.reset(&mut rng).unwrap();
        let (mut ret, mut disc, mut g) = (0.0, 0.0, 1.0);
        loop {
            let [r, c] = env.state();
            visits[GridModel::index((r as usize, c as usize))] += 1.0;
            let a = sol.solution().policy[GridModel::index((r as usize, c as usize))].unwrap();
            let step = env.step(a).unwrap();
            ret += step.reward;
            disc += g * step.reward;
            g *= GAMMA;
            len_sum += 1.0;
            if step.terminated || step.truncated {
                break;
            }
        }
        sum += ret;
        sum_sq += ret * ret;
        disc_sum += disc;
    }
    let n = episodes as f64;
    let mean = sum / n;
    let se = ((sum_sq / n - mean * mean) / n).sqrt();
    assert!(
        (mean - sol.solution().start_undiscounted_return.unwrap()).abs() < 4.0 * se,
        "MC {mean} ± {se} vs exact {:?}",
        sol.solution().start_undiscounted_return
    );
    assert!(
        (len_sum / n - sol.solution().start_expected_length.unwrap()).abs() < 0.1,
        "length {} vs {:?}",
        len_sum / n,
        sol.solution().start_expected_length
    );
    assert!(
        (disc_sum / n - sol.solution().start_value).abs() < 0.05,
        "discounted {} vs V* {}",
        disc_sum / n,
        sol.solution().start_value
    );
    // Expected visits per cell (what `pgrl solve` prints beside each cell's action gap).
    let mut total = 0.0;
    for cell in sol.reachable_cells() {
        let (mc, exact) = (
            visits[GridModel::index(cell)] / n,
            sol.expected_visits(cell),
        );
        total += exact;
        assert!(
            (mc - exact).abs() < 0.02 + 0.02 * exact,
            "{cell:?}: {mc} visits vs {exact}"
        );
        assert!(sol.action_gap(cell) > 0.0, "{cell:?}");
    }
    assert!((total - sol.solution().start_expected_length.unwrap()).abs() < 1e-9);
}

#[test]
fn food_is_absorbing_and_the_cap_truncates() {
    let mut env = CatMonsters::with_state([4.0, 4.0]);
    let step = env.step(0).unwrap();
    assert_eq!((step.reward, step.terminated), (0.0, true));
    let mut env = CatMonsters::new().with_max_episode_steps(3);
    env.reset(&mut stream(1, 0)).unwrap();
    let flags: Vec<bool> = (0..3).map(|_| env.step(0).unwrap().truncated).collect();
    assert_eq!(flags, [false, false, true]);
    assert!(env.step(4).is_err());
}
