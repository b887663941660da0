//! Exact solution of a finite tabular MDP: value iteration, then exact evaluation (linear
//! solves) of the greedy policy's undiscounted return, episode length, success probability
//! and visits from the start states — the yardsticks for learning curves on tabular tasks.
//!
//! The solver works on the infinite-horizon task (the time limit is ignored for V*); the
//! finite-horizon figures (`*_within_limit`) evaluate the same policy over the MDP's step
//! cap, as training episodes see it.
//!
//! States are plain indices: what they stand for (grid cells, say) is the caller's business,
//! so that environments can build on this module and not the other way round.

use std::collections::VecDeque;
use std::fmt;

/// Value iteration gives up after this many sweeps (γ = 1 with a state that cannot reach a
/// terminal state never converges).
const MAX_SWEEPS: usize = 1_000_000;

/// Two actions whose lookahead differs by less than this are tied when picking the greedy
/// action (the lower index wins).
const GREEDY_TIE: f64 = 1e-12;

/// Actions within this of the best are all optimal (reports, policy comparisons).
pub const OPTIMAL_TIE: f64 = 1e-9;

/// One outcome of an action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// The state afterwards.
    pub next: usize,
    pub probability: f64,
    pub reward: f64,
    /// The episode ends (`next` is terminal: no value after it).
    pub terminated: bool,
}

/// A finite MDP given by its full transition table.
#[derive(Debug, Clone, PartialEq)]
pub struct TabularMdp {
    pub gamma: f64,
    /// Per state, the outcomes of every action (`None`: the agent never acts there, e.g. a
    /// terminal state). Probabilities of an action's outcomes sum to 1.
    pub transitions: Vec<Option<Vec<Vec<Transition>>>>,
    /// Episodes start in one of these, uniformly (a state may repeat to weigh it).
    pub starts: Vec<usize>,
    /// Per state: ending an episode by entering it counts as a success (`start_success_*`).
    pub success: Vec<bool>,
    /// The step cap episodes are truncated at (`None`: none).
    pub time_limit: Option<usize>,
    /// Per state, the actions allowed there (`None`: all); empty: all, everywhere. A
    /// forbidden action is never chosen (its Q is −∞).
    pub masks: Vec<Option<Vec<bool>>>,
}

/// Value iteration did not converge (γ = 1 with a state that cannot reach a terminal one).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NotConverged {
    pub sweeps: usize,
    pub gamma: f64,
}

impl fmt::Display for NotConverged {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "value iteration did not converge in {} sweeps (gamma = {}; with gamma = 1 every \
             state must be able to reach a terminal state)",
            self.sweeps, self.gamma
        )
    }
}

impl std::error::Error for NotConverged {}

/// The solution of a [`TabularMdp`]. Per-state vectors cover all states.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub gamma: f64,
    /// The MDP's step cap (`None`: none); only the `*_within_limit` figures use it.
    pub time_limit: Option<usize>,
    /// V*(s) per state (0 where the agent never acts).
    pub values: Vec<f64>,
    /// Q*(s, a) per state and action (`None` where the agent never acts).
    pub q_values: Vec<Option<Vec<f64>>>,
    /// The greedy action per state (`None` where the agent never acts).
    pub policy: Vec<Option<usize>>,
    /// The start states; the `start_*` figures are means over them.
    pub starts: Vec<usize>,
    /// V*(s0), discounted with `gamma`.
    pub start_value: f64,
    /// Expected undiscounted return of the greedy policy from s0 (`None`: the policy may
    /// never end an episode).
    pub start_undiscounted_return: Option<f64>,
    /// Expected number of steps to termination under the greedy policy from s0 (`None` as
    /// above).
    pub start_expected_length: Option<f64>,
    /// Probability that the greedy policy ends the episode in a success state (`None`: the
    /// MDP has none).
    pub start_success_probability: Option<f64>,
    /// The same within `time_limit` steps (`None`: no success state or no time limit).
    pub start_success_within_limit: Option<f64>,
    /// Expected undiscounted return of the greedy policy from s0 in episodes truncated at
    /// `time_limit` (`None`: no time limit).
    pub start_return_within_limit: Option<f64>,
    /// Expected visits per state in one episode of the greedy policy (`None`: the policy
    /// may never end an episode).
    pub expected_visits: Option<Vec<f64>>,
    /// Q*(best) − Q*(best non-optimal action) per state (`None` where the agent never
    /// acts; infinite where every action is optimal).
    pub action_gaps: Vec<Option<f64>>,
    /// States the greedy policy visits with non-zero probability from the starts (the
    /// starts included, terminal states excluded), ascending.
    pub reachable: Vec<usize>,
    /// Value-iteration sweeps until the largest change was below the tolerance.
    pub iterations: usize,
}

impl TabularMdp {
    pub fn num_states(&self) -> usize {
        self.transitions.len()
    }

    /// The states where the agent acts, ascending.
    pub fn decision_states(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.transitions.len()).filter(|&s| self.transitions[s].is_some())
    }

    fn of(&self, state: usize, action: usize) -> &[Transition] {
        &self.transitions[state].as_ref().expect("a decision state")[action]
    }

    fn num_actions(&self, state: usize) -> usize {
        self.transitions[state].as_ref().map_or(0, Vec::len)
    }

    /// One-step lookahead: expected reward + discounted value of `action` in `state`.
    fn q(&self, values: &[f64], state: usize, action: usize) -> f64 {
        if let Some(Some(mask)) = self.masks.get(state)
            && !mask[action]
        {
            return f64::NEG_INFINITY;
        }
        self.of(state, action)
            .iter()
            .map(|t| {
                let v = if t.terminated { 0.0 } else { values[t.next] };
                t.probability * (t.reward + self.gamma * v)
            })
            .sum()
    }

    fn is_success(&self, t: &Transition) -> bool {
        t.terminated && self.success[t.next]
    }

    /// Panics on a table that does not describe an MDP (a caller's bug, not bad input).
    fn check(&self) {
        let n = self.num_states();
        assert_eq!(self.success.len(), n, "one success flag per state");
        assert!(!self.starts.is_empty(), "at least one start state");
        assert!(self.starts.iter().all(|&s| s < n), "start states in range");
        assert!(
            self.masks.is_empty() || self.masks.len() == n,
            "one mask (or none) per state"
        );
        for (s, actions) in self.transitions.iter().enumerate() {
            if let Some(actions) = actions {
                assert!(
                    !actions.is_empty(),
                    "state {s}: a decision state needs an action"
                );
                let ok = actions.iter().flatten().all(|t| t.next < n);
                assert!(ok, "state {s}: a transition leads outside the states");
            }
        }
    }

    /// Non-terminal states the policy reaches with non-zero probability from the starts
    /// (the starts included), ascending.
    fn reachable(&self, policy: &[Option<usize>]) -> Vec<usize> {
        let mut seen = vec![false; self.num_states()];
        let mut stack = Vec::new();
        for &s in &self.starts {
            if self.transitions[s].is_some() && !seen[s] {
                seen[s] = true;
                stack.push(s);
            }
        }
        while let Some(state) = stack.pop() {
            let a = policy[state].expect("a decision state");
            for t in self.of(state, a) {
                if t.probability > 0.0 && !t.terminated && !seen[t.next] {
                    seen[t.next] = true;
                    stack.push(t.next);
                }
            }
        }
        (0..seen.len()).filter(|&i| seen[i]).collect()
    }

    /// Decision states from which the policy reaches, with non-zero probability, an
    /// outcome satisfying `exit` (a backward search).
    fn can_reach(&self, policy: &[Option<usize>], exit: impl Fn(&Transition) -> bool) -> Vec<bool> {
        let n = self.num_states();
        let mut predecessors = vec![Vec::new(); n];
        let mut ok = vec![false; n];
        let mut queue = VecDeque::new();
        for state in self.decision_states() {
            let a = policy[state].expect("a decision state");
            for t in self.of(state, a).iter().filter(|t| t.probability > 0.0) {
                if exit(t) {
                    if !ok[state] {
                        ok[state] = true;
                        queue.push_back(state);
                    }
                } else if !t.terminated {
                    predecessors[t.next].push(state);
                }
            }
        }
        while let Some(state) = queue.pop_front() {
            for &p in &predecessors[state] {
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
        for (row, &state) in aug.iter_mut().zip(states) {
            let a = policy[state].expect("a decision state");
            row[n] = self
                .of(state, a)
                .iter()
                .map(|t| t.probability * gain(t))
                .sum();
        }
        solve_linear(aug)
    }

    /// `I − P` restricted to `states` (as an `n × (n+1)` augmented matrix with a zero last
    /// column), and each state's position in `states`.
    fn system(
        &self,
        states: &[usize],
        policy: &[Option<usize>],
    ) -> (Vec<Vec<f64>>, Vec<Option<usize>>) {
        let n = states.len();
        let mut pos = vec![None; self.num_states()];
        for (i, &s) in states.iter().enumerate() {
            pos[s] = Some(i);
        }
        let mut m = vec![vec![0.0; n + 1]; n];
        for (i, &state) in states.iter().enumerate() {
            m[i][i] += 1.0;
            let a = policy[state].expect("a decision state");
            for t in self.of(state, a) {
                if !t.terminated
                    && let Some(j) = pos[t.next]
                {
                    m[i][j] -= t.probability;
                }
            }
        }
        (m, pos)
    }

    /// The mean of `per_state` over the starts; a start where the agent never acts (a
    /// terminal one: the episode ends at its first step with reward 0) contributes 0.
    fn start_mean(&self, per_state: impl Fn(usize) -> f64) -> f64 {
        let total: f64 = self
            .starts
            .iter()
            .filter(|&&s| self.transitions[s].is_some())
            .map(|&s| per_state(s))
            .sum();
        total / self.starts.len() as f64
    }

    /// Solves the MDP: value iteration until the largest change in a sweep is below
    /// `tolerance`, the greedy policy, then its exact evaluation.
    ///
    /// # Panics
    /// If the table is malformed (see the field docs of [`TabularMdp`]).
    pub fn solve(&self, tolerance: f64) -> Result<Solution, NotConverged> {
        self.check();
        let n = self.num_states();
        let states: Vec<usize> = self.decision_states().collect();
        let mut values = vec![0.0; n];
        let mut iterations = 0;
        loop {
            iterations += 1;
            let previous = values.clone();
            let mut delta: f64 = 0.0;
            for &state in &states {
                let best = (0..self.num_actions(state))
                    .map(|a| self.q(&previous, state, a))
                    .fold(f64::NEG_INFINITY, f64::max);
                delta = delta.max((best - previous[state]).abs());
                values[state] = best;
            }
            if delta < tolerance {
                break;
            }
            if iterations >= MAX_SWEEPS || !delta.is_finite() {
                return Err(NotConverged {
                    sweeps: iterations,
                    gamma: self.gamma,
                });
            }
        }
        let q_values: Vec<Option<Vec<f64>>> = (0..n)
            .map(|s| {
                self.transitions[s]
                    .as_ref()
                    .map(|actions| (0..actions.len()).map(|a| self.q(&values, s, a)).collect())
            })
            .collect();
        let policy: Vec<Option<usize>> = q_values
            .iter()
            .map(|q| {
                q.as_ref().map(|q| {
                    let mut best = 0;
                    for a in 1..q.len() {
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
                q.as_ref().map(|q| {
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
        let reached = self.reachable(&policy);
        let terminates = self.can_reach(&policy, |t| t.terminated);
        let proper = reached.iter().all(|&s| terminates[s]);
        let at = |v: &[f64], s: usize| v[reached.binary_search(&s).expect("reached")];
        let (start_return, start_length, expected_visits) = if proper {
            let returns = self.evaluate(&reached, &policy, |t| t.reward);
            let lengths = self.evaluate(&reached, &policy, |_| 1.0);
            let visits = self.visits(&reached, &policy);
            match (returns, lengths, visits) {
                (Some(r), Some(l), Some(v)) => (
                    Some(self.start_mean(|s| at(&r, s))),
                    Some(self.start_mean(|s| at(&l, s))),
                    Some(v),
                ),
                _ => (None, None, None),
            }
        } else {
            (None, None, None)
        };

        let has_success = self.success.iter().any(|&s| s);
        let start_success_probability = has_success
            .then(|| {
                // States that cannot reach a success have probability 0; on the others the
                // system is non-singular.
                let can = self.can_reach(&policy, |t| self.is_success(t));
                let reaching: Vec<usize> = (0..n).filter(|&s| can[s]).collect();
                let p = self.evaluate(&reaching, &policy, |t| f64::from(self.is_success(t)))?;
                let of = |s: usize| reaching.binary_search(&s).map_or(0.0, |k| p[k]);
                Some(self.start_mean(of))
            })
            .flatten();
        let limit = self.time_limit;
        let start_success_within_limit = match (has_success, limit) {
            (true, Some(limit)) => {
                Some(self.within_limit(&policy, limit, |t| f64::from(self.is_success(t))))
            }
            _ => None,
        };
        let start_return_within_limit =
            limit.map(|limit| self.within_limit(&policy, limit, |t| t.reward));

        Ok(Solution {
            gamma: self.gamma,
            time_limit: limit,
            starts: self.starts.clone(),
            start_value: self.start_mean(|s| values[s]),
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
            reachable: reached,
            iterations,
        })
    }

    /// Exact figures of any deterministic `policy` (an action for every decision state)
    /// within the step cap, from the starts: its expected undiscounted return and, where
    /// the MDP has success states, its success probability. `None` without a step cap.
    pub fn evaluate_within_limit(&self, policy: &[Option<usize>]) -> Option<(f64, Option<f64>)> {
        self.check();
        let limit = self.time_limit?;
        let ret = self.within_limit(policy, limit, |t| t.reward);
        let success = self
            .success
            .iter()
            .any(|&s| s)
            .then(|| self.within_limit(policy, limit, |t| f64::from(self.is_success(t))));
        Some((ret, success))
    }

    /// Expected visits per state (all states; 0 off `reached`) in one episode from the
    /// starts: `v = μ0 (I − P)^-1`, i.e. the transposed system `(I − P)ᵀ v = μ0`.
    fn visits(&self, reached: &[usize], policy: &[Option<usize>]) -> Option<Vec<f64>> {
        let (m, pos) = self.system(reached, policy);
        let k = reached.len();
        let mut t = vec![vec![0.0; k + 1]; k];
        for (i, row) in m.iter().enumerate() {
            for (j, &x) in row[..k].iter().enumerate() {
                t[j][i] = x;
            }
        }
        for &s in &self.starts {
            if let Some(i) = pos[s] {
                t[i][k] += 1.0 / self.starts.len() as f64;
            }
        }
        let v = solve_linear(t)?;
        let mut out = vec![0.0; self.num_states()];
        for (&state, x) in reached.iter().zip(v) {
            out[state] = x;
        }
        Some(out)
    }

    /// The expected total `gain` of the outcomes within `limit` steps from the starts (the
    /// success probability with `gain` = 1 for a success): `limit` rounds of the
    /// finite-horizon recursion, stopping early only when a round changes nothing (every
    /// later round would give the same numbers). A terminal start contributes nothing.
    fn within_limit(
        &self,
        policy: &[Option<usize>],
        limit: usize,
        gain: impl Fn(&Transition) -> f64,
    ) -> f64 {
        let states: Vec<usize> = self.decision_states().collect();
        let mut x = vec![0.0; self.num_states()];
        for _ in 0..limit {
            let previous = x.clone();
            for &state in &states {
                let a = policy[state].expect("a decision state");
                x[state] = self
                    .of(state, a)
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
        self.start_mean(|s| x[s])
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

impl Solution {
    /// Every action whose Q* is within [`OPTIMAL_TIE`] of the best in `state` (the optimal
    /// actions; usually one).
    ///
    /// # Panics
    /// If the agent never acts in `state`.
    pub fn optimal_actions(&self, state: usize) -> Vec<usize> {
        let q = self.q_values[state]
            .as_ref()
            .unwrap_or_else(|| panic!("state {state} is not one where the agent acts"));
        let best = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (0..q.len())
            .filter(|&a| q[a] >= best - OPTIMAL_TIE)
            .collect()
    }

    /// The reachable states where `policy` (an action per state) takes a non-optimal
    /// action or none: empty iff `policy` is optimal wherever the optimal policy goes.
    pub fn mismatched_states(&self, policy: &[Option<usize>]) -> Vec<usize> {
        self.reachable
            .iter()
            .copied()
            .filter(|&s| match policy.get(s).copied().flatten() {
                Some(a) => !self.optimal_actions(s).contains(&a),
                None => true,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(next: usize, reward: f64, terminated: bool) -> Transition {
        Transition {
            next,
            probability: 1.0,
            reward,
            terminated,
        }
    }

    /// A chain 0 → 1 → 2 (terminal, reward 1); action 1 stays put with reward 0.
    fn chain(gamma: f64, time_limit: Option<usize>) -> TabularMdp {
        let decide = |s: usize| {
            Some(vec![
                vec![step(s + 1, f64::from(s == 1), s == 1)],
                vec![step(s, 0.0, false)],
            ])
        };
        TabularMdp {
            gamma,
            transitions: vec![decide(0), decide(1), None],
            starts: vec![0],
            success: vec![false, false, true],
            time_limit,
            masks: Vec::new(),
        }
    }

    /// Any policy, evaluated exactly within the cap: the optimal one as `solve` reports it,
    /// the one that stays put never succeeds, and a cap of 1 step is too short.
    #[test]
    fn policies_evaluated_within_the_limit() {
        let mdp = chain(0.9, Some(3));
        let sol = mdp.solve(1e-12).unwrap();
        assert_eq!(
            mdp.evaluate_within_limit(&sol.policy),
            Some((1.0, Some(1.0)))
        );
        assert_eq!(sol.start_return_within_limit, Some(1.0));
        let stay = [Some(1), Some(1), None];
        assert_eq!(mdp.evaluate_within_limit(&stay), Some((0.0, Some(0.0))));
        assert_eq!(
            chain(0.9, Some(1)).evaluate_within_limit(&sol.policy),
            Some((0.0, Some(0.0)))
        );
        assert_eq!(chain(0.9, None).evaluate_within_limit(&sol.policy), None);
    }

    #[test]
    fn a_deterministic_chain() {
        let sol = chain(0.5, Some(1)).solve(1e-12).unwrap();
        assert_eq!(sol.values, [0.5, 1.0, 0.0]);
        assert_eq!(sol.policy, [Some(0), Some(0), None]);
        assert_eq!(sol.start_undiscounted_return, Some(1.0));
        assert_eq!(sol.start_expected_length, Some(2.0));
        assert_eq!(sol.start_success_probability, Some(1.0));
        // One step is not enough to reach the goal.
        assert_eq!(sol.start_success_within_limit, Some(0.0));
        assert_eq!(sol.reachable, [0, 1]);
        assert_eq!(sol.expected_visits, Some(vec![1.0, 1.0, 0.0]));
        assert_eq!(sol.action_gaps[0], Some(0.25));
        assert!(sol.mismatched_states(&sol.policy).is_empty());
        assert_eq!(sol.mismatched_states(&[Some(1), None, None]), [0, 1]);
    }

    #[test]
    fn gamma_one_without_a_way_out_does_not_converge() {
        let mut mdp = chain(1.0, None);
        mdp.transitions[1] = Some(vec![vec![step(1, -1.0, false)]]);
        let err = mdp.solve(1e-12).unwrap_err();
        assert!(err.to_string().contains("did not converge"), "{err}");
    }
}
