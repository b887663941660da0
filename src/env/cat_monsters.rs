//! Cat-vs-Monsters: a 5×5 stochastic gridworld (the reference study's §2).
//!
//! The cat starts at (0, 0). Each action is carried out as intended with probability 0.70,
//! veers to the right of it with 0.12, to the left with 0.12, and fails (no move) with
//! 0.06. Walls and Forbidden Furniture leave the cat in place. The reward depends on the
//! next state: +10 for the Food (terminal), −8 for a Monster cell, −0.05 otherwise.
//! The paper task has no time limit; a step cap (default 1000) truncates, so that a bad
//! policy cannot hang training.
//!
//! The world is `configs/envs/cat-monsters.json`, embedded: [`CatMonsters`] is a
//! [`GridWorld`] built from it, and [`GridModel`] reads the same world, so the solver, the
//! built-in env and a config naming the file cannot drift apart. The constants below
//! describe the file (a unit test checks them against it).

use super::grid_solution::{self, GridSolution};
pub use super::gridworld::GridAction;
use super::gridworld::GridWorld;
use super::{Env, EnvSpec, Reference, Step};
use rand::Rng;
use std::sync::LazyLock;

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

/// The gridworld file the built-in env is made from.
pub const FILE: &str = include_str!("../../configs/envs/cat-monsters.json");

static WORLD: LazyLock<GridWorld> = LazyLock::new(|| {
    GridWorld::from_json_str(FILE, "configs/envs/cat-monsters.json (built in)")
        .expect("the embedded Cat-vs-Monsters file is valid")
});

/// The exact transition model of the gridworld (cells as `(row, col)`).
#[derive(Debug, Clone, Copy, Default)]
pub struct GridModel;

impl GridModel {
    /// The embedded world, as a [`GridWorld`] at the start cell.
    pub fn world() -> &'static GridWorld {
        &WORLD
    }

    pub fn index(cell: (usize, usize)) -> usize {
        cell.0 * COLS + cell.1
    }

    pub fn cell(index: usize) -> (usize, usize) {
        (index / COLS, index % COLS)
    }

    pub fn is_furniture(cell: (usize, usize)) -> bool {
        WORLD.cell_type(Self::index(cell)).blocked
    }

    pub fn is_monster(cell: (usize, usize)) -> bool {
        MONSTERS.contains(&cell)
    }

    pub fn is_terminal(cell: (usize, usize)) -> bool {
        WORLD.cell_type(Self::index(cell)).terminal
    }

    /// Cells the cat can occupy (all but the furniture), in index order.
    pub fn states() -> impl Iterator<Item = (usize, usize)> {
        (0..NUM_CELLS)
            .map(Self::cell)
            .filter(|&c| !Self::is_furniture(c))
    }

    /// The reward of a transition into `next`.
    pub fn reward(next: (usize, usize)) -> f64 {
        WORLD.reward_of(Self::index(next))
    }

    /// Where a move in `direction` from `cell` ends: a wall or furniture leaves it in place.
    pub fn moved(cell: (usize, usize), direction: GridAction) -> (usize, usize) {
        Self::cell(WORLD.moved(Self::index(cell), direction))
    }

    /// The four outcomes of `action` in `cell` (intended, right, left, stay), each with its
    /// probability, in the order of [`OUTCOME_PROBS`]. Outcomes may share a next cell.
    pub fn outcomes(cell: (usize, usize), action: GridAction) -> [((usize, usize), f64); 4] {
        let mut out = [(cell, 0.0); 4];
        let mut n = 0;
        for (slot, (next, p)) in out
            .iter_mut()
            .zip(WORLD.move_outcomes(Self::index(cell), action))
        {
            *slot = (Self::cell(next), p);
            n += 1;
        }
        debug_assert_eq!(n, 4);
        out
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
    world: GridWorld,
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
            world: WORLD
                .clone()
                .with_cell(cell)
                .with_noise_seed(0)
                .with_max_episode_steps(Self::MAX_EPISODE_STEPS),
        }
    }

    /// Reseeds the transition noise.
    pub fn with_noise_seed(mut self, seed: u64) -> Self {
        self.world = self.world.with_noise_seed(seed);
        self
    }

    /// Continues the transition-noise stream of `other` (for sampling many one-step
    /// transitions from fresh start states without reseeding).
    pub fn with_noise_seed_from(mut self, other: &mut CatMonsters) -> Self {
        self.world = self.world.with_noise_from(&other.world);
        self
    }

    /// Replaces the step cap (1000 by default).
    pub fn with_max_episode_steps(mut self, max: usize) -> Self {
        self.world = self.world.with_max_episode_steps(max);
        self
    }

    /// The current cell as `[row, col]`.
    pub fn state(&self) -> [f64; 2] {
        let (r, c) = GridModel::cell(self.world.cell());
        [r as f64, c as f64]
    }

    /// The underlying gridworld.
    pub fn world(&self) -> &GridWorld {
        &self.world
    }
}

impl Env for CatMonsters {
    fn observation_dim(&self) -> usize {
        self.world.observation_dim()
    }

    fn num_actions(&self) -> usize {
        self.world.num_actions()
    }

    fn max_episode_steps(&self) -> usize {
        self.world.max_episode_steps()
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        self.world.reset(rng)
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        self.world.step(action)
    }
}

/// Value iteration to `tolerance` on the built-in world, then exact evaluation.
pub fn solve_cat_monsters(tolerance: f64) -> GridSolution {
    grid_solution::solve(&WORLD, tolerance).expect("Cat-vs-Monsters is solvable")
}

/// The registry entry (`env::Registry::builtin`), with the solver's optimum as reference.
pub fn spec() -> EnvSpec {
    EnvSpec::new("cat-monsters", "Cat-vs-Monsters", |options| {
        let cap = options
            .max_episode_steps
            .unwrap_or(CatMonsters::MAX_EPISODE_STEPS);
        Ok(Box::new(CatMonsters::new().with_max_episode_steps(cap)))
    })
    .with_references(|_| {
        let v = solve_cat_monsters(1e-12)
            .solution()
            .start_undiscounted_return
            .expect("the Cat-vs-Monsters optimum ends every episode");
        vec![Reference {
            value: v,
            label: format!("optimum (solver) {v:.2}"),
        }]
    })
    .on_grid(GridModel::world().clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_file_matches_the_constants() {
        let w = GridModel::world();
        assert_eq!((w.rows(), w.cols(), w.num_cells()), (ROWS, COLS, NUM_CELLS));
        assert_eq!(w.start_cells(), &[GridModel::index(START)]);
        assert_eq!(w.gamma(), GAMMA);
        assert_eq!(w.max_steps(), Some(CatMonsters::MAX_EPISODE_STEPS));
        assert_eq!(w.step_reward(), REWARD_STEP);
        let m = w.moves();
        assert_eq!([m.forward, m.right, m.left, m.stay], OUTCOME_PROBS);
        assert_eq!(m.back, 0.0);
        for i in 0..NUM_CELLS {
            let cell = GridModel::cell(i);
            let t = w.cell_type(i);
            assert_eq!(t.blocked, FURNITURE.contains(&cell), "{cell:?}");
            assert_eq!(t.terminal, cell == FOOD, "{cell:?}");
            assert_eq!(t.start, cell == START, "{cell:?}");
            assert!(!t.to_start);
            let reward = if cell == FOOD {
                REWARD_FOOD
            } else if MONSTERS.contains(&cell) {
                REWARD_MONSTER
            } else {
                REWARD_STEP
            };
            assert_eq!(w.reward_of(i), reward, "{cell:?}");
        }
    }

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
    fn outcomes_are_intended_right_left_stay() {
        let out = GridModel::outcomes((1, 1), GridAction::Up);
        assert_eq!(
            out,
            [
                ((0, 1), 0.70),
                ((1, 2), 0.12),
                ((1, 0), 0.12),
                ((1, 1), 0.06)
            ]
        );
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
        assert_eq!(GridAction::Up.back_of(), GridAction::Down);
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
