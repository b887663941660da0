//! Cat-vs-Monsters: a 5×5 stochastic gridworld (the reference study's §2).
//!
//! The cat starts at (0, 0). Each action is carried out as intended with probability 0.70,
//! veers to the right of it with 0.12, to the left with 0.12, and fails (no move) with
//! 0.06. Walls and Forbidden Furniture leave the cat in place. The reward depends on the
//! next state: +10 for the Food (terminal), −8 for a Monster cell, −0.05 otherwise.
//! The paper task has no time limit; a step cap (default 1000) truncates, so that a bad
//! policy cannot hang training.
//!
//! [`GridModel`] is the exact transition model; the environment samples from the very same
//! outcome table, so the solver and the sampled env cannot drift apart.

use super::{Env, InvalidAction, Step, TimeLimit, check_action};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub const ROWS: usize = 5;
pub const COLS: usize = 5;
pub const NUM_CELLS: usize = ROWS * COLS;
pub const START: (usize, usize) = (0, 0);
pub const FOOD: (usize, usize) = (4, 4);
pub const MONSTERS: [(usize, usize); 2] = [(0, 3), (4, 1)];
pub const FURNITURE: [(usize, usize); 4] = [(2, 1), (2, 2), (2, 3), (3, 2)];
pub const REWARD_FOOD: f64 = 10.0;
pub const REWARD_MONSTER: f64 = -8.0;
pub const REWARD_STEP: f64 = -0.05;
/// The task's discount factor.
pub const GAMMA: f64 = 0.925;
/// Probabilities of (intended, veer right, veer left, stay).
pub const OUTCOME_PROBS: [f64; 4] = [0.70, 0.12, 0.12, 0.06];

/// The four actions, numbered as in the environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GridAction {
    Up = 0,
    Down = 1,
    Left = 2,
    Right = 3,
}

impl GridAction {
    pub const ALL: [GridAction; 4] = [Self::Up, Self::Down, Self::Left, Self::Right];

    pub fn from_index(i: usize) -> Option<Self> {
        Self::ALL.get(i).copied()
    }

    /// The direction 90° clockwise (right of Up is Right, of Right is Down, ...).
    pub fn right_of(self) -> Self {
        match self {
            Self::Up => Self::Right,
            Self::Right => Self::Down,
            Self::Down => Self::Left,
            Self::Left => Self::Up,
        }
    }

    /// The direction 90° anticlockwise.
    pub fn left_of(self) -> Self {
        self.right_of().right_of().right_of()
    }

    /// An arrow for printing policies.
    pub fn arrow(self) -> char {
        match self {
            Self::Up => '↑',
            Self::Down => '↓',
            Self::Left => '←',
            Self::Right => '→',
        }
    }

    fn delta(self) -> (isize, isize) {
        match self {
            Self::Up => (-1, 0),
            Self::Down => (1, 0),
            Self::Left => (0, -1),
            Self::Right => (0, 1),
        }
    }
}

/// The exact transition model of the gridworld.
#[derive(Debug, Clone, Copy, Default)]
pub struct GridModel;

impl GridModel {
    pub fn index(cell: (usize, usize)) -> usize {
        cell.0 * COLS + cell.1
    }

    pub fn cell(index: usize) -> (usize, usize) {
        (index / COLS, index % COLS)
    }

    pub fn is_furniture(cell: (usize, usize)) -> bool {
        FURNITURE.contains(&cell)
    }

    pub fn is_monster(cell: (usize, usize)) -> bool {
        MONSTERS.contains(&cell)
    }

    pub fn is_terminal(cell: (usize, usize)) -> bool {
        cell == FOOD
    }

    /// Cells the cat can occupy (all but the furniture), in index order.
    pub fn states() -> impl Iterator<Item = (usize, usize)> {
        (0..NUM_CELLS)
            .map(Self::cell)
            .filter(|&c| !Self::is_furniture(c))
    }

    /// The reward of a transition into `next`.
    pub fn reward(next: (usize, usize)) -> f64 {
        if Self::is_terminal(next) {
            REWARD_FOOD
        } else if Self::is_monster(next) {
            REWARD_MONSTER
        } else {
            REWARD_STEP
        }
    }

    /// Where a move in `direction` from `cell` ends: a wall or furniture leaves it in place.
    pub fn moved(cell: (usize, usize), direction: GridAction) -> (usize, usize) {
        let (dr, dc) = direction.delta();
        let r = cell.0 as isize + dr;
        let c = cell.1 as isize + dc;
        if r < 0 || c < 0 || r >= ROWS as isize || c >= COLS as isize {
            return cell;
        }
        let next = (r as usize, c as usize);
        if Self::is_furniture(next) { cell } else { next }
    }

    /// The four outcomes of `action` in `cell` (intended, right, left, stay), each with its
    /// probability, in the order of [`OUTCOME_PROBS`]. Outcomes may share a next cell.
    pub fn outcomes(cell: (usize, usize), action: GridAction) -> [((usize, usize), f64); 4] {
        [
            (Self::moved(cell, action), OUTCOME_PROBS[0]),
            (Self::moved(cell, action.right_of()), OUTCOME_PROBS[1]),
            (Self::moved(cell, action.left_of()), OUTCOME_PROBS[2]),
            (cell, OUTCOME_PROBS[3]),
        ]
    }
}

/// The Cat-vs-Monsters environment. State `(row, col)`; observation a one-hot of 25 cells.
///
/// The transition noise comes from the env's own ChaCha8 stream, reseeded from the caller's
/// RNG at every [`Env::reset`], so a run's episodes depend only on the run's RNG.
/// Stepping after the Food was reached stays at the Food with reward 0 and
/// `terminated = true` (the absorbing state s∞ of the study).
#[derive(Debug, Clone)]
pub struct CatMonsters {
    cell: (usize, usize),
    noise: ChaCha8Rng,
    time: TimeLimit,
}

impl Default for CatMonsters {
    fn default() -> Self {
        Self::new()
    }
}

impl CatMonsters {
    /// The default step cap (the paper task has none).
    pub const MAX_EPISODE_STEPS: usize = 1000;

    /// An environment at the start cell; call [`Env::reset`] to start an episode.
    pub fn new() -> Self {
        Self::with_state([START.0 as f64, START.1 as f64])
    }

    /// Starts an episode from `[row, col]` (step counter 0, transition noise seeded with 0;
    /// see [`CatMonsters::with_noise_seed`]).
    ///
    /// # Panics
    /// If the cell is outside the grid or is furniture.
    pub fn with_state(state: [f64; 2]) -> Self {
        let cell = (state[0] as usize, state[1] as usize);
        assert!(
            state.iter().all(|&v| v >= 0.0 && v.fract() == 0.0)
                && cell.0 < ROWS
                && cell.1 < COLS
                && !GridModel::is_furniture(cell),
            "Cat-vs-Monsters: {state:?} is not a cell the cat can occupy"
        );
        Self {
            cell,
            noise: ChaCha8Rng::seed_from_u64(0),
            time: TimeLimit::new(Self::MAX_EPISODE_STEPS),
        }
    }

    /// Reseeds the transition noise.
    pub fn with_noise_seed(mut self, seed: u64) -> Self {
        self.noise = ChaCha8Rng::seed_from_u64(seed);
        self
    }

    /// Continues the transition-noise stream of `other` (for sampling many one-step
    /// transitions from fresh start states without reseeding).
    pub fn with_noise_seed_from(mut self, other: &mut CatMonsters) -> Self {
        self.noise = other.noise.clone();
        self
    }

    /// Replaces the step cap (1000 by default).
    pub fn with_max_episode_steps(mut self, max: usize) -> Self {
        self.time.max = max;
        self
    }

    /// The current cell as `[row, col]`.
    pub fn state(&self) -> [f64; 2] {
        [self.cell.0 as f64, self.cell.1 as f64]
    }

    fn observation(&self) -> Vec<f32> {
        let mut obs = vec![0.0; NUM_CELLS];
        obs[GridModel::index(self.cell)] = 1.0;
        obs
    }
}

impl Env for CatMonsters {
    fn observation_dim(&self) -> usize {
        NUM_CELLS
    }

    fn num_actions(&self) -> usize {
        4
    }

    fn max_episode_steps(&self) -> usize {
        self.time.max
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> Vec<f32> {
        self.cell = START;
        self.noise = ChaCha8Rng::seed_from_u64(rng.next_u64());
        self.time.elapsed = 0;
        self.observation()
    }

    fn step(&mut self, action: usize) -> Result<Step, InvalidAction> {
        check_action(action, 4)?;
        let truncated = self.time.tick();
        if GridModel::is_terminal(self.cell) {
            return Ok(Step {
                observation: self.observation(),
                reward: 0.0,
                terminated: true,
                truncated,
            });
        }
        let action = GridAction::ALL[action];
        let u: f64 = self.noise.random();
        let mut next = self.cell;
        let mut cumulative = 0.0;
        for (cell, p) in GridModel::outcomes(self.cell, action) {
            cumulative += p;
            next = cell;
            if u < cumulative {
                break;
            }
        }
        self.cell = next;
        Ok(Step {
            observation: self.observation(),
            reward: GridModel::reward(next),
            terminated: GridModel::is_terminal(next),
            truncated,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outcome_probabilities_sum_to_one() {
        for cell in GridModel::states() {
            for a in GridAction::ALL {
                let total: f64 = GridModel::outcomes(cell, a).iter().map(|o| o.1).sum();
                assert!((total - 1.0).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn walls_and_furniture_block() {
        assert_eq!(GridModel::moved((0, 0), GridAction::Up), (0, 0));
        assert_eq!(GridModel::moved((0, 0), GridAction::Left), (0, 0));
        assert_eq!(GridModel::moved((4, 4), GridAction::Down), (4, 4));
        assert_eq!(GridModel::moved((1, 1), GridAction::Down), (1, 1));
        assert_eq!(GridModel::moved((3, 1), GridAction::Right), (3, 1));
        assert_eq!(GridModel::moved((4, 2), GridAction::Up), (4, 2));
        assert_eq!(GridModel::moved((1, 4), GridAction::Down), (2, 4));
        assert_eq!(GridModel::moved((0, 0), GridAction::Right), (0, 1));
    }

    #[test]
    fn veering_directions() {
        assert_eq!(GridAction::Up.right_of(), GridAction::Right);
        assert_eq!(GridAction::Right.right_of(), GridAction::Down);
        assert_eq!(GridAction::Down.right_of(), GridAction::Left);
        assert_eq!(GridAction::Left.right_of(), GridAction::Up);
        assert_eq!(GridAction::Up.left_of(), GridAction::Left);
    }

    #[test]
    fn rewards_depend_on_next_state() {
        assert_eq!(GridModel::reward((4, 4)), 10.0);
        assert_eq!(GridModel::reward((0, 3)), -8.0);
        assert_eq!(GridModel::reward((4, 1)), -8.0);
        assert_eq!(GridModel::reward((0, 0)), -0.05);
    }

    #[test]
    fn staying_in_a_monster_cell_costs_again() {
        let mut env = CatMonsters::with_state([0.0, 3.0]);
        // Up from (0,3) hits the wall with p=0.7; whatever happens the reward follows the cell.
        for _ in 0..50 {
            let step = env.step(0).unwrap();
            let [r, c] = env.state();
            assert_eq!(step.reward, GridModel::reward((r as usize, c as usize)));
            if step.terminated {
                break;
            }
        }
    }
}
