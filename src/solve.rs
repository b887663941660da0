//! Exact solution of Cat-vs-Monsters: value iteration on the transition model, then exact
//! policy evaluation (a linear solve) of the optimal policy's undiscounted return and
//! episode length from the start — the yardsticks for learning curves on this task.

use crate::env::cat_monsters::{COLS, GAMMA, NUM_CELLS, ROWS, START};
use crate::env::{GridAction, GridModel};
use serde::Serialize;

/// The solution of the gridworld.
#[derive(Debug, Clone, Serialize)]
pub struct GridSolution {
    pub gamma: f64,
    /// V*(s) per cell, row-major (0 for furniture and the terminal Food cell).
    pub values: Vec<f64>,
    /// The greedy action per cell (`None` for furniture and the Food).
    pub policy: Vec<Option<usize>>,
    /// V*(s0), discounted with `gamma`.
    pub start_value: f64,
    /// Expected undiscounted return of the optimal policy from s0.
    pub start_undiscounted_return: f64,
    /// Expected number of steps to the Food under the optimal policy from s0.
    pub start_expected_length: f64,
    /// Value-iteration sweeps until the largest change was below the tolerance.
    pub iterations: usize,
}

/// One-step lookahead: the expected reward + discounted value of `action` in `cell`.
fn q_value(values: &[f64], cell: (usize, usize), action: GridAction, gamma: f64) -> f64 {
    GridModel::outcomes(cell, action)
        .iter()
        .map(|&(next, p)| {
            let v = if GridModel::is_terminal(next) {
                0.0
            } else {
                values[GridModel::index(next)]
            };
            p * (GridModel::reward(next) + gamma * v)
        })
        .sum()
}

/// The action with the largest one-step lookahead (ties go to the lower action index).
fn greedy_action(values: &[f64], cell: (usize, usize), gamma: f64) -> GridAction {
    let mut best = GridAction::Up;
    let mut best_q = f64::NEG_INFINITY;
    for a in GridAction::ALL {
        let q = q_value(values, cell, a, gamma);
        if q > best_q + 1e-12 {
            best = a;
            best_q = q;
        }
    }
    best
}

fn non_terminal_states() -> Vec<(usize, usize)> {
    GridModel::states()
        .filter(|&c| !GridModel::is_terminal(c))
        .collect()
}

/// Solves `(I - P) x = b` restricted to the non-terminal states under a fixed policy, where
/// `b(s)` is `reward_of(next)` in expectation: gives the expected undiscounted return
/// (`reward_of = GridModel::reward`) or the expected length (`reward_of = 1`).
pub fn evaluate_policy_undiscounted(
    policy: &[Option<usize>],
    reward_of: impl Fn((usize, usize)) -> f64,
) -> Vec<f64> {
    let states = non_terminal_states();
    let n = states.len();
    let pos = |cell: (usize, usize)| states.iter().position(|&c| c == cell);
    // Augmented matrix [I - P | b].
    let mut m = vec![vec![0.0; n + 1]; n];
    for (i, &cell) in states.iter().enumerate() {
        let action = GridAction::ALL[policy[GridModel::index(cell)].expect("policy has an action")];
        m[i][i] += 1.0;
        for (next, p) in GridModel::outcomes(cell, action) {
            m[i][n] += p * reward_of(next);
            if let Some(j) = pos(next) {
                m[i][j] -= p;
            }
        }
    }
    solve_linear(m)
}

/// Gaussian elimination with partial pivoting on an augmented `n × (n+1)` matrix.
fn solve_linear(mut m: Vec<Vec<f64>>) -> Vec<f64> {
    let n = m.len();
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))
            .expect("non-empty");
        m.swap(col, pivot);
        let p = m[col][col];
        for row in 0..n {
            if row != col {
                let f = m[row][col] / p;
                if f != 0.0 {
                    let pivot_row = m[col].clone();
                    for (x, p) in m[row][col..].iter_mut().zip(&pivot_row[col..]) {
                        *x -= f * p;
                    }
                }
            }
        }
    }
    (0..n).map(|i| m[i][n] / m[i][i]).collect()
}

/// Value iteration to `tolerance` (max-norm change), then exact policy evaluation.
pub fn solve_cat_monsters(tolerance: f64) -> GridSolution {
    let gamma = GAMMA;
    let states = non_terminal_states();
    let mut values = vec![0.0; NUM_CELLS];
    let mut iterations = 0;
    loop {
        iterations += 1;
        let mut delta: f64 = 0.0;
        let previous = values.clone();
        for &cell in &states {
            let best = GridAction::ALL
                .iter()
                .map(|&a| q_value(&previous, cell, a, gamma))
                .fold(f64::NEG_INFINITY, f64::max);
            delta = delta.max((best - previous[GridModel::index(cell)]).abs());
            values[GridModel::index(cell)] = best;
        }
        if delta < tolerance {
            break;
        }
    }
    let mut policy = vec![None; NUM_CELLS];
    for &cell in &states {
        policy[GridModel::index(cell)] = Some(greedy_action(&values, cell, gamma) as usize);
    }
    let start_pos = states.iter().position(|&c| c == START).expect("start");
    let returns = evaluate_policy_undiscounted(&policy, GridModel::reward);
    let lengths = evaluate_policy_undiscounted(&policy, |_| 1.0);
    GridSolution {
        gamma,
        start_value: values[GridModel::index(START)],
        values,
        policy,
        start_undiscounted_return: returns[start_pos],
        start_expected_length: lengths[start_pos],
        iterations,
    }
}

impl GridSolution {
    /// Every action whose one-step lookahead is within `1e-9` of the best in `cell` (the
    /// optimal actions; usually one).
    pub fn optimal_actions(&self, cell: (usize, usize)) -> Vec<usize> {
        let q: Vec<f64> = GridAction::ALL
            .iter()
            .map(|&a| q_value(&self.values, cell, a, self.gamma))
            .collect();
        let best = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (0..q.len()).filter(|&a| q[a] >= best - 1e-9).collect()
    }

    /// How much the best action's Q* exceeds the best non-optimal one's in `cell` (in
    /// discounted return): how hard the cell's greedy action is to learn from samples.
    pub fn action_gap(&self, cell: (usize, usize)) -> f64 {
        let optimal = self.optimal_actions(cell);
        let q = |a: usize| q_value(&self.values, cell, GridAction::ALL[a], self.gamma);
        let best = q(optimal[0]);
        let second = (0..GridAction::ALL.len())
            .filter(|a| !optimal.contains(a))
            .map(q)
            .fold(f64::NEG_INFINITY, f64::max);
        best - second
    }

    /// Expected visits to `cell` in one episode of the optimal policy from the start: how
    /// often a learner that acts near-optimally gets to update its action there.
    pub fn expected_visits(&self, cell: (usize, usize)) -> f64 {
        let states = non_terminal_states();
        let entries = evaluate_policy_undiscounted(&self.policy, |next| f64::from(next == cell));
        let start = states.iter().position(|&c| c == START).expect("start");
        entries[start] + f64::from(cell == START)
    }

    /// The cells the optimal policy visits with non-zero probability from the start
    /// (the Food excluded), in row-major order.
    pub fn reachable_cells(&self) -> Vec<(usize, usize)> {
        let mut seen = [false; NUM_CELLS];
        let mut stack = vec![START];
        seen[GridModel::index(START)] = true;
        while let Some(cell) = stack.pop() {
            let action =
                GridAction::ALL[self.policy[GridModel::index(cell)].expect("non-terminal")];
            for (next, p) in GridModel::outcomes(cell, action) {
                let i = GridModel::index(next);
                if p > 0.0 && !seen[i] && !GridModel::is_terminal(next) {
                    seen[i] = true;
                    stack.push(next);
                }
            }
        }
        GridModel::states()
            .filter(|&c| seen[GridModel::index(c)])
            .collect()
    }

    /// The reachable cells (see [`Self::reachable_cells`]) where `policy` (an action per
    /// cell, row-major) takes a non-optimal action: empty iff `policy` is optimal.
    pub fn mismatched_cells(&self, policy: &[Option<usize>]) -> Vec<(usize, usize)> {
        self.reachable_cells()
            .into_iter()
            .filter(|&c| match policy[GridModel::index(c)] {
                Some(a) => !self.optimal_actions(c).contains(&a),
                None => true,
            })
            .collect()
    }

    /// The greedy policy as five lines of arrows ('#' furniture, 'F' food).
    pub fn policy_grid(policy: &[Option<usize>]) -> Vec<String> {
        (0..ROWS)
            .map(|r| {
                (0..COLS)
                    .map(|c| {
                        let cell = (r, c);
                        if GridModel::is_furniture(cell) {
                            '#'
                        } else if GridModel::is_terminal(cell) {
                            'F'
                        } else {
                            policy[GridModel::index(cell)]
                                .and_then(GridAction::from_index)
                                .map_or('?', GridAction::arrow)
                        }
                    })
                    .map(|ch| format!("{ch} "))
                    .collect::<String>()
                    .trim_end()
                    .to_string()
            })
            .collect()
    }

    /// Human-readable report, as `pgrl solve cat-monsters` prints it.
    pub fn render(&self) -> String {
        let mut out = String::new();
        out.push_str(&format!(
            "Cat-vs-Monsters, value iteration (gamma = {}, {} sweeps)\n\nV*:\n",
            self.gamma, self.iterations
        ));
        for r in 0..ROWS {
            let row: Vec<String> = (0..COLS)
                .map(|c| {
                    let cell = (r, c);
                    if GridModel::is_furniture(cell) {
                        format!("{:>8}", "#")
                    } else {
                        format!("{:>8.4}", self.values[GridModel::index(cell)])
                    }
                })
                .collect();
            out.push_str(&row.join(" "));
            out.push('\n');
        }
        out.push_str("\nGreedy policy:\n");
        for line in Self::policy_grid(&self.policy) {
            out.push_str(&line);
            out.push('\n');
        }
        out.push_str(&format!(
            "\nV*(s0) = {:.6}\nexpected undiscounted return from s0 = {:.6}\nexpected episode length from s0 = {:.6}\n",
            self.start_value, self.start_undiscounted_return, self.start_expected_length
        ));
        let reached: Vec<String> = self
            .reachable_cells()
            .iter()
            .map(|(r, c)| format!("({r},{c})"))
            .collect();
        out.push_str(&format!(
            "cells the optimal policy reaches from s0 ({}): {}\n",
            reached.len(),
            reached.join(" ")
        ));
        // Optimal actions that tie (within 1e-9) in some cell.
        for cell in self.reachable_cells() {
            let best = self.optimal_actions(cell);
            if best.len() > 1 {
                out.push_str(&format!("tie in {cell:?}: actions {best:?}\n"));
            }
        }
        out.push_str(
            "\nper reached cell: expected visits per episode of the optimal policy, and the \
             action gap Q*(best) - Q*(best non-optimal action):\n",
        );
        for cell in self.reachable_cells() {
            out.push_str(&format!(
                "  ({},{})  visits {:>7.4}  gap {:>7.4}\n",
                cell.0,
                cell.1,
                self.expected_visits(cell),
                self.action_gap(cell)
            ));
        }
        out
    }
}
