//! Gridworlds defined by a JSON file (`configs/envs/*.json`), with the exact model the
//! solver uses and the sampled environment the trainer uses, both from one outcome table.
//!
//! The format (unknown keys are errors):
//!
//! ```json
//! {
//!   "name": "cat-monsters",
//!   "map": ["S..M.", ".....", ".###.", "..#..", ".M..F"],
//!   "cells": {"S": {"start": true}, "#": {"blocked": true}, "M": {"reward": -8.0},
//!             "F": {"reward": 10.0, "terminal": true}},
//!   "step_reward": -0.05,
//!   "moves": {"forward": 0.7, "right": 0.12, "left": 0.12, "stay": 0.06},
//!   "gamma": 0.925,
//!   "max_steps": 1000
//! }
//! ```
//!
//! `map` lists the rows top to bottom; `.` is a plain cell and every other character is a
//! key of `cells`. A cell type may be `start`, `blocked`, `terminal`, `to_start` and may
//! carry a `reward`: the reward of every transition that ends in the cell (staying
//! included), in place of `step_reward`, and `forbidden`: the actions (`"up"`, `"down"`,
//! `"left"`, `"right"`) the agent may not choose there, which the env's action mask and
//! the solver honour. `moves` gives the probabilities of moving
//! `forward`, 90° to the `right` or `left` of the chosen direction, `back`, or to `stay`
//! (omitted ones are 0). `gamma` is the discount `pgrl solve` uses; `max_steps` the time
//! limit (omitted: none, as Gymnasium registers CliffWalking). `name` defaults to the file
//! stem; `step_reward` to 0.
//!
//! Sampling consumes randomness exactly as the original Cat-vs-Monsters env did: `reset`
//! takes one `u64` from the caller's RNG to seed the env's own ChaCha8 stream, and every
//! step from a non-terminal cell draws one `f64` from that stream, taking the first
//! outcome (in the order forward, right, left, back, stay) whose cumulative probability
//! exceeds it. A world with several start cells draws the start (and a `to_start` cell
//! the new start) from the env's stream, so the caller's RNG use never depends on the map.

use super::{Env, EnvSpec, Reference, Step, TimeLimit, check_action};
use crate::solve::TabularMdp;
/// One outcome of an action in the exact model (the solver's type, so that [`GridWorld::mdp`]
/// hands the outcomes over as they are).
pub use crate::solve::Transition;
use anyhow::{Context, Result, anyhow, bail};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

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

    /// The opposite direction.
    pub fn back_of(self) -> Self {
        self.right_of().right_of()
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

/// Where the agent goes relative to the chosen action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Move {
    Forward,
    Right,
    Left,
    Back,
    Stay,
}

impl Move {
    /// The sampling order of outcomes (Cat-vs-Monsters' order, with `back` before `stay`).
    pub const ALL: [Move; 5] = [
        Self::Forward,
        Self::Right,
        Self::Left,
        Self::Back,
        Self::Stay,
    ];

    /// The direction actually taken for `action` (`None`: no move).
    pub fn direction(self, action: GridAction) -> Option<GridAction> {
        match self {
            Self::Forward => Some(action),
            Self::Right => Some(action.right_of()),
            Self::Left => Some(action.left_of()),
            Self::Back => Some(action.back_of()),
            Self::Stay => None,
        }
    }
}

/// The move probabilities of a world.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Moves {
    #[serde(default)]
    pub forward: f64,
    #[serde(default)]
    pub right: f64,
    #[serde(default)]
    pub left: f64,
    #[serde(default)]
    pub back: f64,
    #[serde(default)]
    pub stay: f64,
}

impl Moves {
    pub fn probability(&self, m: Move) -> f64 {
        match m {
            Move::Forward => self.forward,
            Move::Right => self.right,
            Move::Left => self.left,
            Move::Back => self.back,
            Move::Stay => self.stay,
        }
    }
}

/// What a map character stands for.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CellType {
    /// The map character.
    pub symbol: char,
    /// Episodes start in one of the start cells, uniformly.
    pub start: bool,
    /// Cannot be entered: the agent stays where it is, as at the outer walls.
    pub blocked: bool,
    /// Reward of every transition that ends here (`None`: the world's `step_reward`).
    pub reward: Option<f64>,
    /// Entering ends the episode (terminated).
    pub terminal: bool,
    /// Entering moves the agent to a start cell at once (CliffWalking's cliff).
    pub to_start: bool,
    /// The actions the agent may not choose in the cell (`forbidden`): the env's action
    /// mask there, which the solver honours too.
    pub forbidden: Vec<GridAction>,
}

impl CellType {
    /// A cell where the agent chooses an action: not blocked, terminal or `to_start` (the
    /// agent never rests in a `to_start` cell).
    pub fn is_decision(&self) -> bool {
        !(self.blocked || self.terminal || self.to_start)
    }
}

/// A cell type as written in the file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CellTypeFile {
    #[serde(default)]
    start: bool,
    #[serde(default)]
    blocked: bool,
    #[serde(default)]
    reward: Option<f64>,
    #[serde(default)]
    terminal: bool,
    #[serde(default)]
    to_start: bool,
    #[serde(default)]
    forbidden: Vec<String>,
}

/// The file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    #[serde(default)]
    name: Option<String>,
    map: Vec<String>,
    cells: BTreeMap<String, CellTypeFile>,
    #[serde(default)]
    step_reward: f64,
    moves: Moves,
    gamma: f64,
    #[serde(default)]
    max_steps: Option<usize>,
}

/// Tolerance on the sum of the move probabilities.
const PROBABILITY_TOLERANCE: f64 = 1e-9;

/// The immutable part of a world, shared by all its env copies.
#[derive(Debug)]
struct Layout {
    name: String,
    rows: usize,
    cols: usize,
    map: Vec<String>,
    /// The type of every cell, row-major.
    cells: Vec<CellType>,
    step_reward: f64,
    moves: Moves,
    /// The moves with non-zero probability, in sampling order.
    move_list: Vec<(Move, f64)>,
    gamma: f64,
    max_steps: Option<usize>,
    /// Start cells, row-major.
    starts: Vec<usize>,
    /// Some cell forbids an action (the env gives action masks), known once.
    masked: bool,
}

/// A gridworld environment: the shared layout plus the agent's cell, its noise stream and
/// its step counter. Cloning is cheap (the layout is shared).
///
/// Stepping from a terminal cell stays there with reward 0 and `terminated = true` (an
/// absorbing state), as Gymnasium's toy-text worlds do.
#[derive(Debug, Clone)]
pub struct GridWorld {
    layout: Arc<Layout>,
    cell: usize,
    noise: ChaCha8Rng,
    time: TimeLimit,
}

/// The most cells a world may have: its observation is one-hot over the cells, so the
/// networks' first layer, the checkpoints and the solver grow with them.
pub const MAX_CELLS: usize = 10_000;

fn one_line(origin: &str, what: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("{origin}: {what}")
}

impl GridWorld {
    /// Reads and validates a gridworld file; errors are one line naming the file and the
    /// offending key or map position.
    pub fn from_file(path: impl AsRef<Path>) -> Result<GridWorld> {
        let path = path.as_ref();
        let text = crate::util::read_text_limited(path, crate::util::MAX_INPUT_BYTES)
            .with_context(|| format!("cannot read gridworld file {}", path.display()))?;
        Self::from_json_str(&text, &path.display().to_string())
    }

    /// Parses and validates a gridworld; `origin` (a path, usually) starts every error
    /// message and gives the default name.
    pub fn from_json_str(text: &str, origin: &str) -> Result<GridWorld> {
        crate::util::check_unique_keys(text).map_err(|e| one_line(origin, e))?;
        let mut de = serde_json::Deserializer::from_str(text);
        let file: GridFile = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let path = e.path().to_string();
            // serde_json's message already says "at line L column C".
            let inner = e.into_inner();
            if inner.is_syntax() || inner.is_eof() {
                one_line(origin, format_args!("invalid JSON: {inner}"))
            } else if path == "." || path == "?" {
                one_line(origin, inner)
            } else {
                one_line(origin, format_args!("key \"{path}\": {inner}"))
            }
        })?;
        de.end()
            .map_err(|e| one_line(origin, format_args!("invalid JSON: {e}")))?;
        let layout = Layout::new(file, origin)?;
        let start = layout.starts[0];
        let max = layout.max_steps.unwrap_or(usize::MAX);
        Ok(GridWorld {
            layout: Arc::new(layout),
            cell: start,
            noise: ChaCha8Rng::seed_from_u64(0),
            time: TimeLimit::new(max),
        })
    }

    pub fn name(&self) -> &str {
        &self.layout.name
    }

    pub fn rows(&self) -> usize {
        self.layout.rows
    }

    pub fn cols(&self) -> usize {
        self.layout.cols
    }

    /// `rows() * cols()`: the observation size (blocked cells included).
    pub fn num_cells(&self) -> usize {
        self.layout.cells.len()
    }

    /// The file's discount factor (for the solver).
    pub fn gamma(&self) -> f64 {
        self.layout.gamma
    }

    /// The file's time limit (`None`: no limit).
    pub fn max_steps(&self) -> Option<usize> {
        self.layout.max_steps
    }

    /// The map rows as written in the file.
    pub fn map(&self) -> &[String] {
        &self.layout.map
    }

    pub fn step_reward(&self) -> f64 {
        self.layout.step_reward
    }

    pub fn moves(&self) -> Moves {
        self.layout.moves
    }

    /// Start cells (indices, row-major).
    pub fn start_cells(&self) -> &[usize] {
        &self.layout.starts
    }

    /// The type of cell `index` (row-major).
    pub fn cell_type(&self, index: usize) -> &CellType {
        &self.layout.cells[index]
    }

    /// The index of `(row, col)`.
    pub fn index(&self, cell: (usize, usize)) -> usize {
        cell.0 * self.layout.cols + cell.1
    }

    /// The `(row, col)` of `index`.
    pub fn position(&self, index: usize) -> (usize, usize) {
        (index / self.layout.cols, index % self.layout.cols)
    }

    /// The reward of a transition that ends in `index`.
    pub fn reward_of(&self, index: usize) -> f64 {
        self.layout.cells[index]
            .reward
            .unwrap_or(self.layout.step_reward)
    }

    /// Where a move in `direction` from `index` ends: an outer wall or a blocked cell
    /// leaves the agent in place.
    pub fn moved(&self, index: usize, direction: GridAction) -> usize {
        let (r, c) = self.position(index);
        let (dr, dc) = direction.delta();
        let (r, c) = (r as isize + dr, c as isize + dc);
        if r < 0 || c < 0 || r >= self.layout.rows as isize || c >= self.layout.cols as isize {
            return index;
        }
        let next = self.index((r as usize, c as usize));
        if self.layout.cells[next].blocked {
            index
        } else {
            next
        }
    }

    /// The cells the moves of `action` from `index` end in, before any `to_start` jump,
    /// with their probabilities, in sampling order (zero-probability moves left out;
    /// outcomes may share a cell).
    pub fn move_outcomes(
        &self,
        index: usize,
        action: GridAction,
    ) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.layout.move_list.iter().map(move |&(m, p)| {
            let target = m.direction(action).map_or(index, |d| self.moved(index, d));
            (target, p)
        })
    }

    /// The exact model: the outcomes of `action` in non-terminal cell `index`, a
    /// `to_start` outcome split evenly over the start cells.
    pub fn transitions(&self, index: usize, action: GridAction) -> Vec<Transition> {
        let starts = &self.layout.starts;
        let mut out = Vec::new();
        for (target, p) in self.move_outcomes(index, action) {
            let reward = self.reward_of(target);
            if self.layout.cells[target].to_start {
                let share = p / starts.len() as f64;
                for &s in starts {
                    out.push(Transition {
                        next: s,
                        probability: share,
                        reward,
                        terminated: self.layout.cells[s].terminal,
                    });
                }
            } else {
                out.push(Transition {
                    next: target,
                    probability: p,
                    reward,
                    terminated: self.layout.cells[target].terminal,
                });
            }
        }
        out
    }

    /// Whether some sequence of actions from a start cell reaches a terminal cell; a world
    /// where none does runs every episode forever unless a step cap truncates it.
    pub fn can_end(&self) -> bool {
        let mut seen = vec![false; self.num_cells()];
        let mut todo: Vec<usize> = self.layout.starts.clone();
        while let Some(i) = todo.pop() {
            if std::mem::replace(&mut seen[i], true) {
                continue;
            }
            if self.layout.cells[i].terminal {
                return true;
            }
            for action in GridAction::ALL {
                for t in self.transitions(i, action) {
                    if t.probability > 0.0 && !seen[t.next] {
                        todo.push(t.next);
                    }
                }
            }
        }
        false
    }

    /// The exact model as the solver's table: cells are states (row-major), the agent acts
    /// in the decision cells, and a success is ending in a terminal cell with a positive
    /// reward; the step cap is [`Self::time_limit`].
    pub fn mdp(&self) -> TabularMdp {
        let n = self.num_cells();
        TabularMdp {
            gamma: self.gamma(),
            transitions: (0..n)
                .map(|i| {
                    self.cell_type(i)
                        .is_decision()
                        .then(|| GridAction::ALL.map(|a| self.transitions(i, a)).to_vec())
                })
                .collect(),
            starts: self.start_cells().to_vec(),
            success: (0..n)
                .map(|i| self.cell_type(i).terminal && self.reward_of(i) > 0.0)
                .collect(),
            time_limit: self.time_limit(),
            masks: if self.has_masks() {
                (0..n).map(|i| self.mask_of(i)).collect()
            } else {
                Vec::new()
            },
        }
    }

    /// Whether some cell forbids an action (then the env gives action masks).
    pub fn has_masks(&self) -> bool {
        self.layout.masked
    }

    /// The allowed actions in cell `index` (`None`: all are).
    pub fn mask_of(&self, index: usize) -> Option<Vec<bool>> {
        let forbidden = &self.layout.cells[index].forbidden;
        (!forbidden.is_empty()).then(|| GridAction::ALL.map(|a| !forbidden.contains(&a)).to_vec())
    }

    /// The agent's cell (index).
    pub fn cell(&self) -> usize {
        self.cell
    }

    /// Puts the agent in `(row, col)` (step counter 0; the noise stream is kept).
    ///
    /// # Panics
    /// If the cell is outside the grid or blocked.
    pub fn with_cell(mut self, cell: (usize, usize)) -> Self {
        assert!(
            cell.0 < self.rows()
                && cell.1 < self.cols()
                && !self.cell_type(self.index(cell)).blocked,
            "{}: {cell:?} is not a cell the agent can occupy",
            self.name()
        );
        self.cell = self.index(cell);
        self.time.elapsed = 0;
        self
    }

    /// Reseeds the transition noise (`reset` reseeds it from the caller's RNG).
    pub fn with_noise_seed(mut self, seed: u64) -> Self {
        self.noise = ChaCha8Rng::seed_from_u64(seed);
        self
    }

    /// Continues the noise stream of `other`.
    pub fn with_noise_from(mut self, other: &GridWorld) -> Self {
        self.noise = other.noise.clone();
        self
    }

    /// Replaces the step cap (`usize::MAX`: none).
    pub fn with_max_episode_steps(mut self, max: usize) -> Self {
        self.time.max = max;
        self
    }

    /// The step cap episodes are truncated at (`None`: none): the file's `max_steps`
    /// unless [`Self::with_max_episode_steps`] replaced it.
    pub fn time_limit(&self) -> Option<usize> {
        (self.time.max != usize::MAX).then_some(self.time.max)
    }

    /// A registry entry for this world, named by its `name`: builds copies (a config's
    /// `max_episode_steps` replaces the file's limit) and draws the solver's greedy policy's
    /// expected return (within the limit, if any) as the reference line.
    pub fn spec(&self) -> EnvSpec {
        let world = self.clone();
        let make = move |cap: Option<usize>| match cap {
            Some(cap) => world.clone().with_max_episode_steps(cap),
            None => world.clone(),
        };
        let for_references = make.clone();
        EnvSpec::new(self.name(), self.name(), move |options| {
            Ok(Box::new(make(options.max_episode_steps)))
        })
        .with_references(move |options| {
            let world = for_references(options.max_episode_steps);
            world
                .mdp()
                .solve(1e-12)
                .ok()
                .and_then(|sol| {
                    sol.start_return_within_limit
                        .or(sol.start_undiscounted_return)
                })
                .map(|v| Reference {
                    value: v,
                    label: format!("optimal policy (solver) {v:.2}"),
                })
                .into_iter()
                .collect()
        })
        .on_grid(self.clone())
    }

    fn observation(&self) -> Vec<f32> {
        let mut obs = vec![0.0; self.num_cells()];
        obs[self.cell] = 1.0;
        obs
    }

    /// A start cell, uniformly; no draw when there is only one.
    fn draw_start(&mut self) -> usize {
        let starts = &self.layout.starts;
        if starts.len() == 1 {
            starts[0]
        } else {
            starts[self.noise.random_range(0..starts.len())]
        }
    }
}

impl Layout {
    fn new(file: GridFile, origin: &str) -> Result<Layout> {
        let err = |what: String| one_line(origin, what);
        // Cell types.
        let mut types: BTreeMap<char, CellType> = BTreeMap::new();
        types.insert(
            '.',
            CellType {
                symbol: '.',
                ..CellType::default()
            },
        );
        for (key, t) in &file.cells {
            let mut chars = key.chars();
            let (Some(symbol), None) = (chars.next(), chars.next()) else {
                return Err(err(format!(
                    "key \"cells.{key}\": a cell key must be one character"
                )));
            };
            if symbol == '.' {
                return Err(err(
                    "key \"cells..\": \".\" is the plain cell and cannot be redefined".into(),
                ));
            }
            let bad = |why: &str| err(format!("key \"cells.{key}\": {why}"));
            if t.blocked && t.start {
                return Err(bad("a start cell cannot be blocked"));
            }
            if t.blocked && (t.terminal || t.to_start || t.reward.is_some()) {
                return Err(bad(
                    "a blocked cell is never entered: it cannot also be terminal, to_start or have a reward",
                ));
            }
            if t.to_start && (t.terminal || t.start) {
                return Err(bad("a to_start cell cannot also be terminal or a start"));
            }
            if let Some(r) = t.reward
                && !r.is_finite()
            {
                return Err(bad("reward must be finite"));
            }
            let mut forbidden = Vec::new();
            for name in &t.forbidden {
                let action = match name.as_str() {
                    "up" => GridAction::Up,
                    "down" => GridAction::Down,
                    "left" => GridAction::Left,
                    "right" => GridAction::Right,
                    other => {
                        return Err(bad(&format!(
                            "forbidden: {other:?} is not an action (up, down, left, right)"
                        )));
                    }
                };
                if !forbidden.contains(&action) {
                    forbidden.push(action);
                }
            }
            if forbidden.len() == GridAction::ALL.len() {
                return Err(bad(
                    "forbidden: every action is forbidden, the agent could not move",
                ));
            }
            if !forbidden.is_empty() && (t.blocked || t.terminal || t.to_start) {
                return Err(bad(
                    "forbidden: only for cells where the agent acts (not blocked, terminal or to_start)",
                ));
            }
            types.insert(
                symbol,
                CellType {
                    symbol,
                    start: t.start,
                    blocked: t.blocked,
                    reward: t.reward,
                    terminal: t.terminal,
                    to_start: t.to_start,
                    forbidden,
                },
            );
        }
        // Map.
        if file.map.is_empty() || file.map[0].is_empty() {
            return Err(err("key \"map\": the map is empty".into()));
        }
        let rows = file.map.len();
        let cols = file.map[0].chars().count();
        if rows.saturating_mul(cols) > MAX_CELLS {
            return Err(err(format!(
                "key \"map\": {rows} x {cols} cells, above the limit of {MAX_CELLS} (each cell is an input of the networks)"
            )));
        }
        let mut cells = Vec::with_capacity(rows * cols);
        for (r, row) in file.map.iter().enumerate() {
            let len = row.chars().count();
            if len != cols {
                return Err(err(format!(
                    "key \"map\": row {r} has {len} cells, row 0 has {cols} (rows must have equal lengths)"
                )));
            }
            for (c, ch) in row.chars().enumerate() {
                let Some(t) = types.get(&ch) else {
                    return Err(err(format!(
                        "map row {r}, column {c}: unknown cell {ch:?} (neither \".\" nor a key of \"cells\")"
                    )));
                };
                cells.push(t.clone());
            }
        }
        let starts: Vec<usize> = (0..cells.len()).filter(|&i| cells[i].start).collect();
        if starts.is_empty() {
            return Err(err(
                "no start cell (the map has no cell of a type with \"start\": true)".into(),
            ));
        }
        if starts.iter().all(|&i| cells[i].terminal) {
            return Err(err("every start cell is terminal".into()));
        }
        // Moves.
        let moves = file.moves;
        let names = ["forward", "right", "left", "back", "stay"];
        for (name, m) in names.iter().zip(Move::ALL) {
            let p = moves.probability(m);
            if !(0.0..=1.0).contains(&p) {
                return Err(err(format!(
                    "key \"moves.{name}\": probability {p} is not in [0, 1]"
                )));
            }
        }
        let total: f64 = Move::ALL.iter().map(|&m| moves.probability(m)).sum();
        if (total - 1.0).abs() > PROBABILITY_TOLERANCE {
            return Err(err(format!(
                "key \"moves\": the probabilities sum to {total}, not 1"
            )));
        }
        let move_list = Move::ALL
            .iter()
            .map(|&m| (m, moves.probability(m)))
            .filter(|&(_, p)| p > 0.0)
            .collect();
        // Scalars.
        if !file.step_reward.is_finite() {
            bail!("{origin}: key \"step_reward\": must be finite");
        }
        if !(0.0..=1.0).contains(&file.gamma) {
            bail!("{origin}: key \"gamma\": {} is not in [0, 1]", file.gamma);
        }
        if file.max_steps == Some(0) {
            bail!("{origin}: key \"max_steps\": must be at least 1");
        }
        let name = file.name.unwrap_or_else(|| {
            Path::new(origin)
                .file_stem()
                .map_or_else(|| origin.to_string(), |s| s.to_string_lossy().into_owned())
        });
        let masked = cells.iter().any(|c| !c.forbidden.is_empty());
        Ok(Layout {
            name,
            rows,
            cols,
            map: file.map,
            cells,
            step_reward: file.step_reward,
            moves,
            move_list,
            gamma: file.gamma,
            max_steps: file.max_steps,
            masked,
            starts,
        })
    }
}

impl Env for GridWorld {
    fn observation_dim(&self) -> usize {
        self.num_cells()
    }

    fn num_actions(&self) -> usize {
        4
    }

    fn max_episode_steps(&self) -> usize {
        self.time.max
    }

    /// The current cell's allowed moves, in a world where some cell forbids one: every move
    /// elsewhere. (With `"action_mask": "off"` a forbidden move is made like any other.)
    fn action_mask(&self) -> Option<Vec<bool>> {
        self.has_masks()
            .then(|| self.mask_of(self.cell).unwrap_or_else(|| vec![true; 4]))
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> Result<Vec<f32>> {
        self.noise = ChaCha8Rng::seed_from_u64(rng.next_u64());
        self.cell = self.draw_start();
        self.time.elapsed = 0;
        Ok(self.observation())
    }

    fn step(&mut self, action: usize) -> Result<Step> {
        check_action(action, 4)?;
        let truncated = self.time.tick();
        if self.layout.cells[self.cell].terminal {
            return Ok(Step {
                observation: self.observation(),
                reward: 0.0,
                terminated: true,
                truncated,
            });
        }
        let action = GridAction::ALL[action];
        let u: f64 = self.noise.random();
        let mut target = self.cell;
        let mut cumulative = 0.0;
        for (cell, p) in self.move_outcomes(self.cell, action) {
            cumulative += p;
            target = cell;
            if u < cumulative {
                break;
            }
        }
        let reward = self.reward_of(target);
        let kind = &self.layout.cells[target];
        let terminated = kind.terminal;
        self.cell = if kind.to_start {
            self.draw_start()
        } else {
            target
        };
        Ok(Step {
            observation: self.observation(),
            reward,
            terminated,
            truncated,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = r#"{"map": ["S.G"], "cells": {"S": {"start": true},
        "G": {"terminal": true, "reward": 1}}, "moves": {"forward": 1}, "gamma": 0.5}"#;

    #[test]
    fn defaults_and_accessors() {
        let w = GridWorld::from_json_str(SMALL, "dir/small.json").unwrap();
        assert_eq!(w.name(), "small");
        assert_eq!((w.rows(), w.cols(), w.num_cells()), (1, 3, 3));
        assert_eq!(w.max_steps(), None);
        assert_eq!(w.max_episode_steps(), usize::MAX);
        assert_eq!(w.step_reward(), 0.0);
        assert_eq!(w.start_cells(), &[0]);
        assert!(w.cell_type(2).terminal && !w.cell_type(2).is_decision());
        assert_eq!(w.reward_of(1), 0.0);
        assert_eq!(w.reward_of(2), 1.0);
    }

    #[test]
    fn deterministic_walk_to_the_goal() {
        let mut w = GridWorld::from_json_str(SMALL, "small").unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(w.reset(&mut rng).unwrap(), vec![1.0, 0.0, 0.0]);
        let s = w.step(GridAction::Right as usize).unwrap();
        assert_eq!((s.reward, s.terminated), (0.0, false));
        let s = w.step(GridAction::Right as usize).unwrap();
        assert_eq!((s.reward, s.terminated), (1.0, true));
        assert_eq!(s.observation, vec![0.0, 0.0, 1.0]);
        let s = w.step(GridAction::Left as usize).unwrap();
        assert_eq!((s.reward, s.terminated, w.cell()), (0.0, true, 2));
        assert!(w.step(4).is_err());
    }

    #[test]
    fn back_and_stay_moves() {
        let text = r#"{"map": ["...", ".S.", "..."], "cells": {"S": {"start": true}},
            "moves": {"back": 0.5, "stay": 0.5}, "gamma": 0.9}"#;
        let w = GridWorld::from_json_str(text, "t").unwrap();
        let out: Vec<_> = w.move_outcomes(4, GridAction::Up).collect();
        assert_eq!(out, vec![(7, 0.5), (4, 0.5)]);
    }
}
