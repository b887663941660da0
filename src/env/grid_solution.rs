//! The exact solution of a gridworld as `pgrl solve` shows it: the tabular solver's figures
//! ([`crate::solve`]) with cells as `(row, col)`, the policy as arrows, and the JSON
//! output. The grid knowledge lives here so that the solver needs none.

use super::gridworld::{GridAction, GridWorld};
use crate::solve::Solution;
use anyhow::{Result, bail};
use serde::{Serialize, Serializer};

/// The solution of a gridworld. Per-cell vectors (in [`Self::solution`]) are row-major
/// over all cells.
#[derive(Debug, Clone)]
pub struct GridSolution {
    world: GridWorld,
    solution: Solution,
}

/// Solves `world` (see [`crate::solve::TabularMdp::solve`]): value iteration until the
/// largest change in a sweep is below `tolerance`, then the greedy policy's evaluation
/// over the world's current step cap.
pub fn solve(world: &GridWorld, tolerance: f64) -> Result<GridSolution> {
    match world.mdp().solve(tolerance) {
        Ok(solution) => Ok(GridSolution {
            world: world.clone(),
            solution,
        }),
        Err(e) => bail!(
            "{}: value iteration did not converge in {} sweeps (gamma = {}; with gamma = 1 \
             every cell must be able to reach a terminal cell)",
            world.name(),
            e.sweeps,
            e.gamma
        ),
    }
}

impl GridSolution {
    /// The world this solves.
    pub fn world(&self) -> &GridWorld {
        &self.world
    }

    /// The figures, with cells as row-major indices.
    pub fn solution(&self) -> &Solution {
        &self.solution
    }

    /// Start cells as `(row, col)`; the `start_*` figures are means over them.
    pub fn start_cells(&self) -> Vec<(usize, usize)> {
        self.positions(&self.solution.starts)
    }

    fn positions(&self, cells: &[usize]) -> Vec<(usize, usize)> {
        cells.iter().map(|&c| self.world.position(c)).collect()
    }

    /// Every action whose Q* is within `1e-9` of the best in `cell` (the optimal actions;
    /// usually one).
    pub fn optimal_actions(&self, cell: (usize, usize)) -> Vec<usize> {
        self.solution.optimal_actions(self.world.index(cell))
    }

    /// How much the best action's Q* exceeds the best non-optimal one's in `cell` (in
    /// discounted return): how hard the cell's greedy action is to learn from samples.
    /// Infinite if every action is optimal.
    pub fn action_gap(&self, cell: (usize, usize)) -> f64 {
        self.solution.action_gaps[self.world.index(cell)]
            .unwrap_or_else(|| panic!("{cell:?} is not a cell where the agent acts"))
    }

    /// Expected visits to `cell` in one episode of the greedy policy from the starts: how
    /// often a learner that acts near-optimally gets to update its action there. NaN if
    /// the policy may never end an episode.
    pub fn expected_visits(&self, cell: (usize, usize)) -> f64 {
        self.solution
            .expected_visits
            .as_ref()
            .map_or(f64::NAN, |v| v[self.world.index(cell)])
    }

    /// The cells the greedy policy visits with non-zero probability from the starts
    /// (terminal cells excluded), in row-major order.
    pub fn reachable_cells(&self) -> Vec<(usize, usize)> {
        self.positions(&self.solution.reachable)
    }

    /// The reachable cells (see [`Self::reachable_cells`]) where `policy` (an action per
    /// cell, row-major) takes a non-optimal action: empty iff `policy` is optimal.
    pub fn mismatched_cells(&self, policy: &[Option<usize>]) -> Vec<(usize, usize)> {
        self.positions(&self.solution.mismatched_states(policy))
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
        let s = &self.solution;
        let mut out = String::new();
        out.push_str(&format!(
            "{}, value iteration (gamma = {}, {} sweeps)\n\nV*:\n",
            w.name(),
            s.gamma,
            s.iterations
        ));
        for r in 0..w.rows() {
            let row: Vec<String> = (0..w.cols())
                .map(|c| {
                    let i = w.index((r, c));
                    let t = w.cell_type(i);
                    if t.blocked || t.to_start {
                        format!("{:>8}", t.symbol)
                    } else {
                        format!("{:>8.4}", s.values[i])
                    }
                })
                .collect();
            out.push_str(&row.join(" "));
            out.push('\n');
        }
        out.push_str("\nGreedy policy:\n");
        for line in self.policy_grid(&s.policy) {
            out.push_str(&line);
            out.push('\n');
        }
        let starts: Vec<String> = self
            .start_cells()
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
            s.start_value,
            or_never(s.start_undiscounted_return),
            or_never(s.start_expected_length)
        ));
        if let Some(p) = s.start_success_probability {
            out.push_str(&format!(
                "probability of ending in a positive-reward terminal cell from s0 = {p:.6}\n"
            ));
        }
        if let (Some(p), Some(limit)) = (s.start_success_within_limit, s.time_limit) {
            out.push_str(&format!(
                "  within the time limit of {limit} steps = {p:.6}\n"
            ));
        }
        let reachable = self.reachable_cells();
        let reached: Vec<String> = reachable
            .iter()
            .map(|(r, c)| format!("({r},{c})"))
            .collect();
        out.push_str(&format!(
            "cells the optimal policy reaches from s0 ({}): {}\n",
            reached.len(),
            reached.join(" ")
        ));
        // Optimal actions that tie (within 1e-9) in some cell.
        for &cell in &reachable {
            let best = self.optimal_actions(cell);
            if best.len() > 1 {
                out.push_str(&format!("tie in {cell:?}: actions {best:?}\n"));
            }
        }
        out.push_str(
            "\nper reached cell: expected visits per episode of the optimal policy, and the \
             action gap Q*(best) - Q*(best non-optimal action):\n",
        );
        for &cell in &reachable {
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

/// The JSON of `pgrl solve --json`: the solution's figures with the world's name and shape,
/// cells as `(row, col)`.
#[derive(Serialize)]
struct GridSolutionJson<'a> {
    name: &'a str,
    rows: usize,
    cols: usize,
    gamma: f64,
    /// The step cap the `*_within_limit` figures use (`null`: none).
    max_steps: Option<usize>,
    values: &'a [f64],
    q_values: &'a [Option<Vec<f64>>],
    policy: &'a [Option<usize>],
    start_cells: Vec<(usize, usize)>,
    start_value: f64,
    start_undiscounted_return: Option<f64>,
    start_expected_length: Option<f64>,
    start_success_probability: Option<f64>,
    start_success_within_limit: Option<f64>,
    start_return_within_limit: Option<f64>,
    expected_visits: &'a Option<Vec<f64>>,
    /// `null` where the agent never acts, or where every action is optimal.
    action_gaps: &'a [Option<f64>],
    reachable_cells: Vec<(usize, usize)>,
    iterations: usize,
}

impl Serialize for GridSolution {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let s = &self.solution;
        GridSolutionJson {
            name: self.world.name(),
            rows: self.world.rows(),
            cols: self.world.cols(),
            gamma: s.gamma,
            max_steps: s.time_limit,
            values: &s.values,
            q_values: &s.q_values,
            policy: &s.policy,
            start_cells: self.start_cells(),
            start_value: s.start_value,
            start_undiscounted_return: s.start_undiscounted_return,
            start_expected_length: s.start_expected_length,
            start_success_probability: s.start_success_probability,
            start_success_within_limit: s.start_success_within_limit,
            start_return_within_limit: s.start_return_within_limit,
            expected_visits: &s.expected_visits,
            action_gaps: &s.action_gaps,
            reachable_cells: self.reachable_cells(),
            iterations: s.iterations,
        }
        .serialize(serializer)
    }
}
