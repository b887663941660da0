//! Exact solution of a gridworld: value iteration on the transition model, then exact
//! evaluation (linear solves) of the greedy policy's undiscounted return, episode length,
//! success probability and visits from the start cells — the yardsticks for learning
//! curves on these tasks.
//!
//! The solver works on the infinite-horizon task (the time limit is ignored for V*); the
//! finite-horizon figures (`*_within_limit`) evaluate the same policy over the env's step
//! cap (the file's `max_steps` unless overridden), as training episodes see it.

use crate::env::cat_monsters::GridModel;
use crate::env::gridworld::{GridAction, GridWorld, Transition};
use anyhow::{Result, bail};
use serde::Serialize;
use std::collections::VecDeque;

/// Value iteration gives up after this many sweeps (γ = 1 with a state that cannot reach a
/// terminal cell never converges).
const MAX_SWEEPS: usize = 1_000_000;

/// Two actions whose lookahead differs by less than this are tied when picking the greedy
/// action (the lower index wins).
const GREEDY_TIE: f64 = 1e-12;

/// Actions within this of the best are all optimal (reports, policy comparisons).
const OPTIMAL_TIE: f64 = 1e-9;

/// The solution of a gridworld. Per-cell vectors are row-major over all cells.
#[derive(Debug, Clone, Serialize)]
pub struct GridSolution {
    #[serde(skip)]
    world: GridWorld,
    pub name: String,
    pub rows: usize,
    pub cols: usize,
    pub gamma: f64,
    /// The env's step cap (`None`: none); only the `*_within_limit` figures use it.
    pub max_steps: Option<usize>,
    /// V*(s) per cell (0 for blocked, terminal and `to_start` cells).
    pub values: Vec<f64>,
    /// Q*(s, a) per cell and action (`None` where the agent never chooses an action).
    pub q_values: Vec<Option<[f64; 4]>>,
    /// The greedy action per cell (`None` where the agent never chooses an action).
    pub policy: Vec<Option<usize>>,
    /// Start cells as `(row, col)`; the `start_*` figures are means over them.
    pub start_cells: Vec<(usize, usize)>,
    /// V*(s0), discounted with `gamma`.
    pub start_value: f64,
    /// Expected undiscounted return of the greedy policy from s0 (`None`: the policy may
    /// never end an episode).
    pub start_undiscounted_return: Option<f64>,
    /// Expected number of steps to a terminal cell under the greedy policy from s0
    /// (`None` as above).
    pub start_expected_length: Option<f64>,
    /// Probability that the greedy policy enters a terminal cell with a positive reward
    /// (`None`: the world has no such cell).
    pub start_success_probability: Option<f64>,
    /// The same within `max_steps` steps (`None`: no success cell or no time limit).
    pub start_success_within_limit: Option<f64>,
    /// Expected undiscounted return of the greedy policy from s0 in episodes truncated at
    /// `max_steps` (`None`: no time limit).
    pub start_return_within_limit: Option<f64>,
    /// Expected visits per cell in one episode of the greedy policy (`None`: the policy
    /// may never end an episode).
    expected_visits: Option<Vec<f64>>,
    /// Q*(best) − Q*(best non-optimal action) per cell (`null` in JSON where the agent
    /// never acts, or where every action is optimal).
    action_gaps: Vec<Option<f64>>,
    /// Cells the greedy policy visits with non-zero probability from the starts.
    reachable_cells: Vec<(usize, usize)>,
    /// Value-iteration sweeps until the largest change was below the tolerance.
    pub iterations: usize,
}

/// The exact model of one world: the outcomes of every action in every decision cell.
struct Model<'a> {
    world: &'a GridWorld,
    gamma: f64,
    /// `Some(outcomes per action)` for the cells where the agent acts.
    outcomes: Vec<Option<[Vec<Transition>; 4]>>,
}

impl<'a> Model<'a> {
    fn new(world: &'a GridWorld) -> Self {
        let outcomes = (0..world.num_cells())
            .map(|i| {
                world
                    .cell_type(i)
                    .is_decision()
                    .then(|| GridAction::ALL.map(|a| world.transitions(i, a)))
            })
            .collect();
        Self {
            world,
            gamma: world.gamma(),
            outcomes,
        }
    }

    fn decision_cells(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.outcomes.len()).filter(|&i| self.outcomes[i].is_some())
    }

    fn of(&self, cell: usize, action: usize) -> &[Transition] {
        &self.outcomes[cell].as_ref().expect("a decision cell")[action]
    }

    /// One-step lookahead: expected reward + discounted value of `action` in `cell`.
    fn q(&self, values: &[f64], cell: usize, action: usize) -> f64 {
        self.of(cell, action)
            .iter()
            .map(|t| {
                let v = if t.terminated { 0.0 } else { values[t.next] };
                t.probability * (t.reward + self.gamma * v)
            })
            .sum()
    }

    fn is_success(&self, t: &Transition) -> bool {
        t.terminated && self.world.reward_of(t.next) > 0.0
    }

    /// Non-terminal cells the policy reaches with non-zero probability from the starts
    /// (the starts included), in index order.
    fn reachable(&self, policy: &[Option<usize>]) -> Vec<usize> {
        let mut seen = vec![false; self.outcomes.len()];
        let mut stack = Vec::new();
        for &s in self.world.start_cells() {
            if self.outcomes[s].is_some() && !seen[s] {
                seen[s] = true;
                stack.push(s);
            }
        }
        while let Some(cell) = stack.pop() {
            let a = policy[cell].expect("a decision cell");
            for t in self.of(cell, a) {
                if t.probability > 0.0 && !t.terminated && !seen[t.next] {
                    seen[t.next] = true;
                    stack.push(t.next);
                }
            }
        }
        (0..seen.len()).filter(|&i| seen[i]).collect()
    }

    /// Decision cells from which the policy reaches, with non-zero probability, an outcome
    /// satisfying `exit` (a backward search).
    fn can_reach(&self, policy: &[Option<usize>], exit: impl Fn(&Transition) -> bool) -> Vec<bool> {
        let n = self.outcomes.len();
        let mut predecessors = vec![Vec::new(); n];
        let mut ok = vec![false; n];
        let mut queue = VecDeque::new();
        for cell in self.decision_cells() {
            let a = policy[cell].expect("a decision cell");
            for t in self.of(cell, a).iter().filter(|t| t.probability > 0.0) {
                if exit(t) {
                    if !ok[cell] {
                        ok[cell] = true;
                        queue.push_back(cell);
                    }
                } else if !t.terminated {
                    predecessors[t.next].push(cell);
                }
            }
        }
        while let Some(cell) = queue.pop_front() {
            for &p in &predecessors[cell] {
                if !ok[p] {
                    ok[p] = true;
                    queue.push_back(p);
                }
            }
        }
        ok
    }

    /// `(I − P) x = b` on `states` under `policy`, with `b(s) = Σ p · gain(outcome)` and
    /// outcomes leaving `states` counting 0: the expected total gain until an outcome
    /// leaves `states` or terminates. `states` must be such that every one of them leaves
    /// with non-zero probability eventually (else the system is singular: `None`).
    fn evaluate(
        &self,
        states: &[usize],
        policy: &[Option<usize>],
        gain: impl Fn(&Transition) -> f64,
    ) -> Option<Vec<f64>> {
        let (mut aug, _) = self.system(states, policy);
        let n = states.len();
        for (row, &cell) in aug.iter_mut().zip(states) {
            let a = policy[cell].expect("a decision cell");
            row[n] = self
                .of(cell, a)
                .iter()
                .map(|t| t.probability * gain(t))
                .sum();
        }
        solve_linear(aug)
    }

    /// `I − P` restricted to `states` (as an `n × (n+1)` augmented matrix with a zero last
    /// column), and each cell's position in `states`.
    fn system(
        &self,
        states: &[usize],
        policy: &[Option<usize>],
    ) -> (Vec<Vec<f64>>, Vec<Option<usize>>) {
        let n = states.len();
        let mut pos = vec![None; self.outcomes.len()];
        for (i, &s) in states.iter().enumerate() {
            pos[s] = Some(i);
        }
        let mut m = vec![vec![0.0; n + 1]; n];
        for (i, &cell) in states.iter().enumerate() {
            m[i][i] += 1.0;
            let a = policy[cell].expect("a decision cell");
            for t in self.of(cell, a) {
                if !t.terminated
                    && let Some(j) = pos[t.next]
                {
                    m[i][j] -= t.probability;
                }
            }
        }
        (m, pos)
    }
}

/// Gaussian elimination with partial pivoting on an augmented `n × (n+1)` matrix; `None`
/// if it is singular.
fn solve_linear(mut m: Vec<Vec<f64>>) -> Option<Vec<f64>> {
    let n = m.len();
    for col in 0..n {
        let pivot = (col..n).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        m.swap(col, pivot);
        let p = m[col][col];
        if p == 0.0 {
            return None;
        }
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
    Some((0..n).map(|i| m[i][n] / m[i][i]).collect())
}

/// The mean of `per_cell` over the start cells; a terminal start, where an episode ends at
/// its first step with reward 0, contributes 0.
fn start_mean(world: &GridWorld, per_cell: impl Fn(usize) -> f64) -> f64 {
    let starts = world.start_cells();
    let total: f64 = starts
        .iter()
        .filter(|&&s| !world.cell_type(s).terminal)
        .map(|&s| per_cell(s))
        .sum();
    total / starts.len() as f64
}

/// Solves `world`: value iteration until the largest change in a sweep is below
/// `tolerance`, the greedy policy, then its exact evaluation.
pub fn solve(world: &GridWorld, tolerance: f64) -> Result<GridSolution> {
    let model = Model::new(world);
    let n = world.num_cells();
    let states: Vec<usize> = model.decision_cells().collect();
    let mut values = vec![0.0; n];
    let mut iterations = 0;
    loop {
        iterations += 1;
        let previous = values.clone();
        let mut delta: f64 = 0.0;
        for &cell in &states {
            let best = (0..4)
                .map(|a| model.q(&previous, cell, a))
                .fold(f64::NEG_INFINITY, f64::max);
            delta = delta.max((best - previous[cell]).abs());
            values[cell] = best;
        }
        if delta < tolerance {
            break;
        }
        if iterations >= MAX_SWEEPS || !delta.is_finite() {
            bail!(
                "{}: value iteration did not converge in {iterations} sweeps (gamma = {}; with gamma = 1 \
                 every cell must be able to reach a terminal cell)",
                world.name(),
                world.gamma()
            );
        }
    }
    let q_values: Vec<Option<[f64; 4]>> = (0..n)
        .map(|i| {
            model.outcomes[i]
                .as_ref()
                .map(|_| [0, 1, 2, 3].map(|a| model.q(&values, i, a)))
        })
        .collect();
    let policy: Vec<Option<usize>> = q_values
        .iter()
        .map(|q| {
            q.map(|q| {
                let mut best = 0;
                for a in 1..4 {
                    if q[a] > q[best] + GREEDY_TIE {
                        best = a;
                    }
                }
                best
            })
        })
        .collect();
    let action_gaps = q_values
        .iter()
        .map(|q| {
            q.map(|q| {
                let best = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let second = q
                    .iter()
                    .copied()
                    .filter(|&v| v < best - OPTIMAL_TIE)
                    .fold(f64::NEG_INFINITY, f64::max);
                best - second
            })
        })
        .collect();

    // The chain the greedy policy induces from the starts.
    let reached = model.reachable(&policy);
    let terminates = model.can_reach(&policy, |t| t.terminated);
    let proper = reached.iter().all(|&c| terminates[c]);
    let at = |v: &[f64], cell: usize| v[reached.binary_search(&cell).expect("reached")];
    let (start_return, start_length, expected_visits) = if proper {
        let returns = model.evaluate(&reached, &policy, |t| t.reward);
        let lengths = model.evaluate(&reached, &policy, |_| 1.0);
        let visits = visits(&model, &reached, &policy);
        match (returns, lengths, visits) {
            (Some(r), Some(l), Some(v)) => (
                Some(start_mean(world, |s| at(&r, s))),
                Some(start_mean(world, |s| at(&l, s))),
                Some(v),
            ),
            _ => (None, None, None),
        }
    } else {
        (None, None, None)
    };

    let has_success = (0..n).any(|i| world.cell_type(i).terminal && world.reward_of(i) > 0.0);
    let start_success_probability = has_success
        .then(|| {
            // Cells that cannot reach a success have probability 0; on the others the
            // system is non-singular.
            let can = model.can_reach(&policy, |t| model.is_success(t));
            let cells: Vec<usize> = (0..n).filter(|&i| can[i]).collect();
            let p = model.evaluate(&cells, &policy, |t| f64::from(model.is_success(t)))?;
            let of = |s: usize| cells.binary_search(&s).map_or(0.0, |k| p[k]);
            Some(start_mean(world, of))
        })
        .flatten();
    let limit = world.time_limit();
    let start_success_within_limit = match (has_success, limit) {
        (true, Some(limit)) => Some(within_limit(&model, &policy, limit, |t| {
            f64::from(model.is_success(t))
        })),
        _ => None,
    };
    let start_return_within_limit =
        limit.map(|limit| within_limit(&model, &policy, limit, |t| t.reward));

    Ok(GridSolution {
        world: world.clone(),
        name: world.name().to_string(),
        rows: world.rows(),
        cols: world.cols(),
        gamma: world.gamma(),
        max_steps: limit,
        start_cells: world
            .start_cells()
            .iter()
            .map(|&s| world.position(s))
            .collect(),
        start_value: start_mean(world, |s| values[s]),
        values,
        q_values,
        policy,
        start_undiscounted_return: start_return,
        start_expected_length: start_length,
        start_success_probability,
        start_success_within_limit,
        start_return_within_limit,
        expected_visits,
        action_gaps,
        reachable_cells: reached.iter().map(|&c| world.position(c)).collect(),
        iterations,
    })
}

/// Expected visits per cell (all cells; 0 off `reached`) in one episode from the starts:
/// `v = μ0 (I − P)^-1`, i.e. the transposed system `(I − P)ᵀ v = μ0`.
fn visits(model: &Model, reached: &[usize], policy: &[Option<usize>]) -> Option<Vec<f64>> {
    let world = model.world;
    let (m, pos) = model.system(reached, policy);
    let k = reached.len();
    let mut t = vec![vec![0.0; k + 1]; k];
    for (i, row) in m.iter().enumerate() {
        for (j, &x) in row[..k].iter().enumerate() {
            t[j][i] = x;
        }
    }
    let starts = world.start_cells();
    for &s in starts {
        if let Some(i) = pos[s] {
            t[i][k] += 1.0 / starts.len() as f64;
        }
    }
    let v = solve_linear(t)?;
    let mut out = vec![0.0; world.num_cells()];
    for (&cell, x) in reached.iter().zip(v) {
        out[cell] = x;
    }
    Some(out)
}

/// The expected total `gain` of the outcomes within `limit` steps from the starts (the
/// success probability with `gain` = 1 for a success): `limit` rounds of the
/// finite-horizon recursion, stopping early only when a round changes nothing (every later
/// round would give the same numbers). A terminal start contributes nothing.
fn within_limit(
    model: &Model,
    policy: &[Option<usize>],
    limit: usize,
    gain: impl Fn(&Transition) -> f64,
) -> f64 {
    let world = model.world;
    let states: Vec<usize> = model.decision_cells().collect();
    let mut x = vec![0.0; world.num_cells()];
    for _ in 0..limit {
        let previous = x.clone();
        for &cell in &states {
            let a = policy[cell].expect("a decision cell");
            x[cell] = model
                .of(cell, a)
                .iter()
                .map(|t| {
                    let rest = if t.terminated { 0.0 } else { previous[t.next] };
                    t.probability * (gain(t) + rest)
                })
                .sum();
        }
        if x == previous {
            break;
        }
    }
    start_mean(world, |s| x[s])
}

/// Value iteration to `tolerance` on the built-in Cat-vs-Monsters, then exact evaluation.
pub fn solve_cat_monsters(tolerance: f64) -> GridSolution {
    solve(GridModel::world(), tolerance).expect("Cat-vs-Monsters is solvable")
}

impl GridSolution {
    /// The world this solves.
    pub fn world(&self) -> &GridWorld {
        &self.world
    }

    fn q(&self, cell: (usize, usize)) -> [f64; 4] {
        self.q_values[self.world.index(cell)]
            .unwrap_or_else(|| panic!("{cell:?} is not a cell where the agent acts"))
    }

    /// Every action whose Q* is within `1e-9` of the best in `cell` (the optimal actions;
    /// usually one).
    pub fn optimal_actions(&self, cell: (usize, usize)) -> Vec<usize> {
        let q = self.q(cell);
        let best = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (0..q.len())
            .filter(|&a| q[a] >= best - OPTIMAL_TIE)
            .collect()
    }

    /// How much the best action's Q* exceeds the best non-optimal one's in `cell` (in
    /// discounted return): how hard the cell's greedy action is to learn from samples.
    /// Infinite if every action is optimal.
    pub fn action_gap(&self, cell: (usize, usize)) -> f64 {
        self.action_gaps[self.world.index(cell)]
            .unwrap_or_else(|| panic!("{cell:?} is not a cell where the agent acts"))
    }

    /// Expected visits to `cell` in one episode of the greedy policy from the starts: how
    /// often a learner that acts near-optimally gets to update its action there. NaN if
    /// the policy may never end an episode.
    pub fn expected_visits(&self, cell: (usize, usize)) -> f64 {
        self.expected_visits
            .as_ref()
            .map_or(f64::NAN, |v| v[self.world.index(cell)])
    }

    /// The cells the greedy policy visits with non-zero probability from the starts
    /// (terminal cells excluded), in row-major order.
    pub fn reachable_cells(&self) -> Vec<(usize, usize)> {
        self.reachable_cells.clone()
    }

    /// The reachable cells (see [`Self::reachable_cells`]) where `policy` (an action per
    /// cell, row-major) takes a non-optimal action: empty iff `policy` is optimal.
    pub fn mismatched_cells(&self, policy: &[Option<usize>]) -> Vec<(usize, usize)> {
        self.reachable_cells
            .iter()
            .copied()
            .filter(
                |&c| match policy.get(self.world.index(c)).copied().flatten() {
                    Some(a) => !self.optimal_actions(c).contains(&a),
                    None => true,
                },
            )
            .collect()
    }

    /// `policy` (an action per cell, row-major) as one line of arrows per row; cells where
    /// the agent does not act show their map character ('#' furniture, 'F' food).
    pub fn policy_grid(&self, policy: &[Option<usize>]) -> Vec<String> {
        let w = &self.world;
        (0..w.rows())
            .map(|r| {
                (0..w.cols())
                    .map(|c| {
                        let i = w.index((r, c));
                        let t = w.cell_type(i);
                        if t.is_decision() {
                            policy
                                .get(i)
                                .copied()
                                .flatten()
                                .and_then(GridAction::from_index)
                                .map_or('?', GridAction::arrow)
                        } else {
                            t.symbol
                        }
                    })
                    .map(|ch| format!("{ch} "))
                    .collect::<String>()
                    .trim_end()
                    .to_string()
            })
            .collect()
    }

    /// Human-readable report, as `pgrl solve` prints it.
    pub fn render(&self) -> String {
        let w = &self.world;
        let mut out = String::new();
        out.push_str(&format!(
            "{}, value iteration (gamma = {}, {} sweeps)\n\nV*:\n",
            self.name, self.gamma, self.iterations
        ));
        for r in 0..w.rows() {
            let row: Vec<String> = (0..w.cols())
                .map(|c| {
                    let i = w.index((r, c));
                    let t = w.cell_type(i);
                    if t.blocked || t.to_start {
                        format!("{:>8}", t.symbol)
                    } else {
                        format!("{:>8.4}", self.values[i])
                    }
                })
                .collect();
            out.push_str(&row.join(" "));
            out.push('\n');
        }
        out.push_str("\nGreedy policy:\n");
        for line in self.policy_grid(&self.policy) {
            out.push_str(&line);
            out.push('\n');
        }
        let starts: Vec<String> = self
            .start_cells
            .iter()
            .map(|(r, c)| format!("({r},{c})"))
            .collect();
        let of_starts = if starts.len() > 1 {
            format!(" (mean over the start cells {})", starts.join(" "))
        } else {
            String::new()
        };
        let or_never = |x: Option<f64>| {
            x.map_or(
                "none: the greedy policy may never end an episode".to_string(),
                |v| format!("{v:.6}"),
            )
        };
        out.push_str(&format!(
            "\nV*(s0) = {:.6}{of_starts}\nexpected undiscounted return from s0 = {}\nexpected episode length from s0 = {}\n",
            self.start_value,
            or_never(self.start_undiscounted_return),
            or_never(self.start_expected_length)
        ));
        if let Some(p) = self.start_success_probability {
            out.push_str(&format!(
                "probability of ending in a positive-reward terminal cell from s0 = {p:.6}\n"
            ));
        }
        if let (Some(p), Some(limit)) = (self.start_success_within_limit, self.max_steps) {
            out.push_str(&format!(
                "  within the time limit of {limit} steps = {p:.6}\n"
            ));
        }
        let reached: Vec<String> = self
            .reachable_cells
            .iter()
            .map(|(r, c)| format!("({r},{c})"))
            .collect();
        out.push_str(&format!(
            "cells the optimal policy reaches from s0 ({}): {}\n",
            reached.len(),
            reached.join(" ")
        ));
        // Optimal actions that tie (within 1e-9) in some cell.
        for &cell in &self.reachable_cells {
            let best = self.optimal_actions(cell);
            if best.len() > 1 {
                out.push_str(&format!("tie in {cell:?}: actions {best:?}\n"));
            }
        }
        out.push_str(
            "\nper reached cell: expected visits per episode of the optimal policy, and the \
             action gap Q*(best) - Q*(best non-optimal action):\n",
        );
        for &cell in &self.reachable_cells {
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
