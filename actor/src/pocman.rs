//! Pocman (Silver & Veness 2010) on the full 17 x 19 maze, exactly as POMCP 1.0's
//! `pocman.cpp` plays it, quirks included (docs/environments.md Section 3).
//!
//! Pocman sees only 10 bits a step: a ghost in line of sight in each direction, which
//! directions are open, food within smelling range, a ghost within hearing range. The policy
//! input stacks the last `history_length` (observation, previous action) rows, newest first.
//!
//! Speed matters here (the actors step millions of states per second), so the maze is turned
//! once into lookup tables: the neighbour of every cell in every direction (the tunnel
//! included), the length of every line of sight, and for a random ghost move the directions
//! it may take. Food is one bitmask per row, so smelling is a few masks. A step allocates
//! nothing.

use std::sync::LazyLock;

use protocol::{Chance, Draw, EnvSpec};
use serde::{Deserialize, Serialize};

use crate::env::{Env, EnvRng, EpisodeClock, Step};
use crate::history::History;

/// Maze width (x in 0..WIDTH).
pub const WIDTH: usize = 17;
/// Maze height (y in 0..HEIGHT), North at the top.
pub const HEIGHT: usize = 19;
/// The row whose two ends are joined by the tunnel.
pub const PASSAGE_Y: usize = 10;
/// A ghost chases or flees iff its Manhattan distance to pocman is below this.
pub const GHOST_RANGE: i32 = 6;
/// Chance that an aggressive ghost chases rather than moving at random.
pub const CHASE_PROB: f64 = 0.75;
/// Chance that a defensive ghost that has a direction pauses instead of fleeing.
pub const DEFENSIVE_SLIP: f64 = 0.25;
/// PowerSteps after eating a power pill (decremented before the ghosts move: 14 effective).
pub const POWER_NUM_STEPS: u32 = 15;
/// Manhattan distance within which pocman hears a ghost, through walls.
pub const HEAR_RANGE: i32 = 2;
/// Pocman's start cell.
pub const POCMAN_HOME: (usize, usize) = (8, 6);
/// Where an eaten ghost respawns.
pub const GHOST_HOME: (usize, usize) = (8, 10);
/// The start cells of ghosts 0..3: `(8 + g % 2, 10 + g / 2)`.
pub const GHOST_STARTS: [(usize, usize); 4] = [(8, 10), (9, 10), (8, 11), (9, 11)];
/// The start of the extra ghost of thesis Figure 3.6 (b), between pocman and the pill (0, 4).
pub const EXTRA_GHOST_START: (usize, usize) = (0, 5);
/// Ghosts at most: the four standard ones plus the extra one.
pub const MAX_GHOSTS: usize = 5;
/// Actions N, E, S, W.
pub const N_ACTIONS: usize = 4;
/// Observation bits.
pub const OBSERVATION_BITS: usize = 10;

/// Rewards (docs/environments.md Section 3.1).
pub mod reward {
    pub const STEP: f64 = -1.0;
    pub const WALL_BUMP: f64 = -25.0;
    pub const FOOD: f64 = 10.0;
    pub const EAT_GHOST: f64 = 25.0;
    pub const DEATH: f64 = -100.0;
    pub const CLEAR_LEVEL: f64 = 1000.0;
}

/// The maze, North at the top (row 0 of this array is y = 18). `#` wall, ` ` passable,
/// `.` food cell, `o` power pill; `P` and `G` mark the pocman and ghost starts (a food cell
/// and a plain passable cell).
const MAZE: [&str; HEIGHT] = [
    ".................",
    ".##.###.#.###.##.",
    "o...............o",
    ".##.#.#####.#.##.",
    "....#...#...#....",
    "###.###.#.###.###",
    "###.#       #.###",
    "###.# # GG# #.###",
    "   .# # GG# #.   ",
    "###.# ##### #.###",
    "###.#       #.###",
    "###.#.#####.#.###",
    "........P........",
    ".##.###.#.###.##.",
    "o.#...........#.o",
    "#.#.#.#####.#.#.#",
    "....#...#...#....",
    ".######.#.######.",
    ".................",
];

/// A cell index `y * WIDTH + x`.
pub type Cell = u16;
const NO_CELL: Cell = Cell::MAX;
const CELLS: usize = WIDTH * HEIGHT;
/// Unit vectors of N, E, S, W.
const COMPASS: [(i32, i32); 4] = [(0, 1), (1, 0), (0, -1), (-1, 0)];
/// Where `GhostDir` is "none".
const NO_DIR: i8 = -1;

/// The cell at (x, y).
pub const fn cell(x: usize, y: usize) -> Cell {
    (y * WIDTH + x) as Cell
}

const fn opposite(d: usize) -> usize {
    (d + 2) % 4
}

/// The maze as lookup tables, built once.
struct Maze {
    passable: [bool; CELLS],
    xy: [(i32, i32); CELLS],
    /// `next[c][d]`: NextPos(c, d), or NO_CELL.
    next: [[Cell; 4]; CELLS],
    /// `sight[c][d]`: how many cells pocman sees from c in direction d (no tunnel wrap).
    sight: [[u8; 4]; CELLS],
    /// `random_moves[c][dir + 1]`: the directions a random ghost at c with direction dir may
    /// take (valid and not reversing), count first.
    random_moves: [[(u8, [u8; 4]); 5]; CELLS],
    /// Bit x of `seed_rows[y]`: (x, y) may hold food. `power_rows` likewise for pills.
    seed_rows: [u32; HEIGHT],
    power_rows: [u32; HEIGHT],
}

static THE_MAZE: LazyLock<Maze> = LazyLock::new(Maze::build);

impl std::fmt::Debug for Maze {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Maze({WIDTH}x{HEIGHT})")
    }
}

impl Maze {
    fn build() -> Self {
        let mut passable = [false; CELLS];
        let mut xy = [(0, 0); CELLS];
        let mut seed_rows = [0u32; HEIGHT];
        let mut power_rows = [0u32; HEIGHT];
        for (row, line) in MAZE.iter().enumerate() {
            let y = HEIGHT - 1 - row;
            for (x, ch) in line.bytes().enumerate() {
                let c = usize::from(cell(x, y));
                xy[c] = (x as i32, y as i32);
                let (open, seed, power) = match ch {
                    b'#' => (false, false, false),
                    b' ' | b'G' => (true, false, false),
                    b'.' | b'P' => (true, true, false),
                    b'o' => (true, true, true),
                    other => panic!("unknown maze character {:?}", other as char),
                };
                passable[c] = open;
                seed_rows[y] |= u32::from(seed) << x;
                power_rows[y] |= u32::from(power) << x;
            }
        }
        let inside_open = |x: i32, y: i32| {
            (0..WIDTH as i32).contains(&x)
                && (0..HEIGHT as i32).contains(&y)
                && passable[usize::from(cell(x as usize, y as usize))]
        };
        let mut next = [[NO_CELL; 4]; CELLS];
        let mut sight = [[0u8; 4]; CELLS];
        for c in 0..CELLS {
            let (x, y) = xy[c];
            for (d, &(dx, dy)) in COMPASS.iter().enumerate() {
                let (mut nx, ny) = (x + dx, y + dy);
                // The tunnel joins (0, 10) and (16, 10); it carries moves, not sight.
                if y == PASSAGE_Y as i32 && x == 0 && d == 3 {
                    nx = WIDTH as i32 - 1;
                } else if y == PASSAGE_Y as i32 && x == WIDTH as i32 - 1 && d == 1 {
                    nx = 0;
                }
                if inside_open(nx, ny) {
                    next[c][d] = cell(nx as usize, ny as usize);
                }
                let mut seen = 0u8;
                let (mut sx, mut sy) = (x + dx, y + dy);
                while inside_open(sx, sy) {
                    seen += 1;
                    sx += dx;
                    sy += dy;
                }
                sight[c][d] = seen;
            }
        }
        let mut random_moves = [[(0u8, [0u8; 4]); 5]; CELLS];
        for c in 0..CELLS {
            for dir in -1i8..4 {
                let entry = &mut random_moves[c][(dir + 1) as usize];
                for d in 0..4 {
                    if next[c][d] != NO_CELL && opposite(d) as i8 != dir {
                        entry.1[usize::from(entry.0)] = d as u8;
                        entry.0 += 1;
                    }
                }
            }
        }
        Self {
            passable,
            xy,
            next,
            sight,
            random_moves,
            seed_rows,
            power_rows,
        }
    }
}

/// Which cells pocman smells food in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SmellRule {
    /// The 3 x 3 block around pocman, its own cell included (POMCP, DESPOT).
    #[default]
    Chebyshev,
    /// Pocman's cell and its four neighbours (the thesis' text).
    Manhattan,
}

/// The full state of a Pocman episode.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PocmanState {
    pub pocman: Cell,
    pub ghosts: [Cell; MAX_GHOSTS],
    /// The direction of each ghost's last random move; -1 for none.
    pub ghost_dirs: [i8; MAX_GHOSTS],
    /// Bit x of `food[y]`: food at (x, y).
    pub food: [u32; HEIGHT],
    pub num_food: u32,
    pub power_steps: u32,
}

impl PocmanState {
    /// Whether (x, y) holds food.
    pub fn has_food(&self, x: usize, y: usize) -> bool {
        self.food[y] >> x & 1 == 1
    }

    /// Puts food on (x, y) or takes it away, keeping `num_food` in step.
    pub fn set_food(&mut self, x: usize, y: usize, food: bool) {
        if self.has_food(x, y) != food {
            self.food[y] ^= 1 << x;
            if food {
                self.num_food += 1;
            } else {
                self.num_food -= 1;
            }
        }
    }
}

/// The (x, y) of a cell.
pub fn coords(c: Cell) -> (usize, usize) {
    let c = usize::from(c);
    (c % WIDTH, c / WIDTH)
}

/// Options of the Pocman environment (the spec's names).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PocmanOptions {
    /// Ghosts 0..ghosts start at their standard cells (at most 4).
    pub ghosts: usize,
    /// Adds ghost `ghosts` at (0, 5), the extra ghost of thesis Figure 3.6 (b).
    pub extra_ghost: bool,
    pub smell: SmellRule,
    pub history_length: usize,
}

impl Default for PocmanOptions {
    fn default() -> Self {
        Self {
            ghosts: 4,
            extra_ghost: false,
            smell: SmellRule::Chebyshev,
            history_length: 15,
        }
    }
}

/// One history row: the observation and the action that led to it (`None` at reset).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Row {
    observation: u16,
    action: Option<u8>,
}

/// Pocman with its history encoder.
#[derive(Clone, Debug)]
pub struct Pocman {
    maze: &'static Maze,
    spec: EnvSpec,
    reward_scale: f64,
    ghost_starts: [Cell; MAX_GHOSTS],
    n_ghosts: usize,
    smell: SmellRule,
    chase: Chance,
    slip: Chance,
    state: PocmanState,
    history: History<Row>,
    clock: EpisodeClock,
}

impl Pocman {
    /// The spec of Pocman with `history_length` rows of 10 bits + 4 action values.
    pub fn spec_for(
        id: &str,
        history_length: usize,
        discount: f64,
        horizon: Option<u32>,
        reward_scale: f64,
    ) -> EnvSpec {
        EnvSpec {
            id: id.to_string(),
            input_dim: history_length * (OBSERVATION_BITS + N_ACTIONS),
            n_actions: N_ACTIONS,
            discount,
            horizon,
            reward_scale,
            options: String::new(),
            // The 10 observation bits as one symbol, shown with the action that led to it.
            symbols: protocol::SymbolSpec {
                observations: 1 << OBSERVATION_BITS,
                visible: 0,
                window: history_length as u32,
                actions_shown: true,
            },
        }
    }

    /// `spec` must have been made by [`Pocman::spec_for`] with `options.history_length`.
    /// Panics if `options.ghosts > 4`; the registry checks it first.
    pub fn new(spec: EnvSpec, options: PocmanOptions) -> Self {
        assert!(
            options.ghosts <= GHOST_STARTS.len(),
            "at most 4 standard ghosts"
        );
        let mut ghost_starts = [cell(GHOST_HOME.0, GHOST_HOME.1); MAX_GHOSTS];
        for (g, &(x, y)) in GHOST_STARTS.iter().take(options.ghosts).enumerate() {
            ghost_starts[g] = cell(x, y);
        }
        let mut n_ghosts = options.ghosts;
        if options.extra_ghost {
            ghost_starts[n_ghosts] = cell(EXTRA_GHOST_START.0, EXTRA_GHOST_START.1);
            n_ghosts += 1;
        }
        let maze: &'static Maze = &THE_MAZE;
        let state = PocmanState {
            pocman: cell(POCMAN_HOME.0, POCMAN_HOME.1),
            ghosts: ghost_starts,
            ghost_dirs: [NO_DIR; MAX_GHOSTS],
            food: [0; HEIGHT],
            num_food: 0,
            power_steps: 0,
        };
        Self {
            maze,
            reward_scale: spec.reward_scale,
            clock: EpisodeClock::new(spec.horizon),
            spec,
            ghost_starts,
            n_ghosts,
            smell: options.smell,
            chase: Chance::new(CHASE_PROB),
            slip: Chance::new(DEFENSIVE_SLIP),
            state,
            history: History::new(options.history_length),
        }
    }

    pub fn state(&self) -> &PocmanState {
        &self.state
    }

    /// The state, to edit in place (tests and analyses); the history is left as it is.
    pub fn state_mut(&mut self) -> &mut PocmanState {
        &mut self.state
    }

    pub fn n_ghosts(&self) -> usize {
        self.n_ghosts
    }

    /// The start state with no food anywhere and the ghosts at their starts.
    pub fn empty_state(&self) -> PocmanState {
        PocmanState {
            pocman: cell(POCMAN_HOME.0, POCMAN_HOME.1),
            ghosts: self.ghost_starts,
            ghost_dirs: [NO_DIR; MAX_GHOSTS],
            food: [0; HEIGHT],
            num_food: 0,
            power_steps: 0,
        }
    }

    /// Puts the env in `state` as if an episode had just started there (the history holds
    /// only the observation of `state`).
    pub fn set_state(&mut self, state: PocmanState) {
        self.state = state;
        self.start_history();
        self.clock.restart();
    }

    /// The observation of the latest step (or of the reset).
    pub fn last_observation(&self) -> u16 {
        self.history
            .newest_first()
            .next()
            .map_or(0, |r| r.observation)
    }

    /// Whether (x, y) is passable.
    pub fn passable(x: usize, y: usize) -> bool {
        THE_MAZE.passable[usize::from(cell(x, y))]
    }

    /// Whether (x, y) is a seed cell (may hold food) and whether it is a power-pill cell.
    pub fn seed_and_power(x: usize, y: usize) -> (bool, bool) {
        (
            THE_MAZE.seed_rows[y] >> x & 1 == 1,
            THE_MAZE.power_rows[y] >> x & 1 == 1,
        )
    }

    /// NextPos(from, d): the neighbour in direction d through the tunnel, if passable.
    pub fn next_pos(from: Cell, d: usize) -> Option<Cell> {
        let n = THE_MAZE.next[usize::from(from)][d];
        (n != NO_CELL).then_some(n)
    }

    fn start_history(&mut self) {
        self.history.clear();
        let observation = self.make_observation();
        self.history.push(Row {
            observation,
            action: None,
        });
    }

    #[inline]
    fn manhattan(&self, a: Cell, b: Cell) -> i32 {
        let (ax, ay) = self.maze.xy[usize::from(a)];
        let (bx, by) = self.maze.xy[usize::from(b)];
        (ax - bx).abs() + (ay - by).abs()
    }

    /// MakeObservations (docs/environments.md Section 3.7).
    pub fn make_observation(&self) -> u16 {
        let s = &self.state;
        let m = self.maze;
        let p = usize::from(s.pocman);
        let (px, py) = m.xy[p];
        let mut obs = 0u16;
        for g in 0..self.n_ghosts {
            let (gx, gy) = m.xy[usize::from(s.ghosts[g])];
            // A ghost is seen when it stands on a cell of a line of sight from pocman.
            let seen_dir = if gx == px && gy != py {
                if gy > py {
                    Some((0, gy - py))
                } else {
                    Some((2, py - gy))
                }
            } else if gy == py && gx != px {
                if gx > px {
                    Some((1, gx - px))
                } else {
                    Some((3, px - gx))
                }
            } else {
                None
            };
            if let Some((d, dist)) = seen_dir
                && dist <= i32::from(m.sight[p][d])
            {
                obs |= 1 << d;
            }
            if (gx - px).abs() + (gy - py).abs() <= HEAR_RANGE {
                obs |= 1 << 9;
            }
        }
        for d in 0..4 {
            if m.next[p][d] != NO_CELL {
                obs |= 1 << (4 + d);
            }
        }
        if self.smells_food(px as usize, py as usize) {
            obs |= 1 << 8;
        }
        obs
    }

    #[inline]
    fn smells_food(&self, x: usize, y: usize) -> bool {
        let food = &self.state.food;
        // Columns x-1..=x+1 (clipped at the grid edge; no tunnel wrap).
        let block = (0b111u32 << x) >> 1;
        let own = 1u32 << x;
        let (side, centre) = match self.smell {
            SmellRule::Chebyshev => (block, block),
            SmellRule::Manhattan => (own, block),
        };
        let below = if y > 0 { food[y - 1] & side } else { 0 };
        let above = if y + 1 < HEIGHT {
            food[y + 1] & side
        } else {
            0
        };
        (food[y] & centre) | below | above != 0
    }

    /// MoveGhost (docs/environments.md Section 3.6).
    pub fn move_ghost(&mut self, g: usize, rng: &mut EnvRng) {
        if self.manhattan(self.state.pocman, self.state.ghosts[g]) < GHOST_RANGE {
            if self.state.power_steps > 0 {
                self.move_ghost_defensive(g, rng);
            } else {
                self.move_ghost_aggressive(g, rng);
            }
        } else {
            self.move_ghost_random(g, rng);
        }
    }

    /// DirectionalDistance(pocman, ghost, d) for d = N, E, S, W.
    #[inline]
    fn directional_distances(&self, g: usize) -> [i32; 4] {
        let (px, py) = self.maze.xy[usize::from(self.state.pocman)];
        let (gx, gy) = self.maze.xy[usize::from(self.state.ghosts[g])];
        [gy - py, gx - px, py - gy, px - gx]
    }

    /// The chase (`flee = false`) or flight target of ghost g: the valid, non-reversing
    /// neighbour with the least (most) directional distance, ties to the later direction
    /// (the reference tests `<=` and `>=`); the ghost's own cell if none qualifies.
    pub fn best_move(&self, g: usize, flee: bool) -> Cell {
        let dist = self.directional_distances(g);
        let here = self.state.ghosts[g];
        let dir = self.state.ghost_dirs[g];
        // The reference starts the chase at the maze's width + height, the flight at 0.
        let mut best = if flee { 0 } else { (WIDTH + HEIGHT) as i32 };
        let mut best_pos = here;
        for d in 0..4 {
            let next = self.maze.next[usize::from(here)][d];
            let better = if flee {
                dist[d] >= best
            } else {
                dist[d] <= best
            };
            if better && next != NO_CELL && opposite(d) as i8 != dir {
                best = dist[d];
                best_pos = next;
            }
        }
        best_pos
    }

    fn move_ghost_aggressive(&mut self, g: usize, rng: &mut EnvRng) {
        if !rng.chance(self.chase) {
            self.move_ghost_random(g, rng);
            return;
        }
        self.state.ghosts[g] = self.best_move(g, false);
        // The reference never records a chase direction.
        self.state.ghost_dirs[g] = NO_DIR;
    }

    fn move_ghost_defensive(&mut self, g: usize, rng: &mut EnvRng) {
        // The draw is made whatever the direction, as the reference evaluates it first.
        if rng.chance(self.slip) && self.state.ghost_dirs[g] >= 0 {
            self.state.ghost_dirs[g] = NO_DIR;
            return;
        }
        self.state.ghosts[g] = self.best_move(g, true);
        self.state.ghost_dirs[g] = NO_DIR;
    }

    fn move_ghost_random(&mut self, g: usize, rng: &mut EnvRng) {
        // The reference redraws a uniform direction until it is valid and not a reversal;
        // drawing uniformly from the allowed set has the same distribution in one draw.
        let here = usize::from(self.state.ghosts[g]);
        let (count, dirs) = self.maze.random_moves[here][(self.state.ghost_dirs[g] + 1) as usize];
        let d = usize::from(dirs[rng.below(u32::from(count)) as usize]);
        self.state.ghosts[g] = self.maze.next[here][d];
        self.state.ghost_dirs[g] = d as i8;
    }
}

impl Env for Pocman {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut EnvRng) {
        let mut state = self.empty_state();
        for y in 0..HEIGHT {
            // A fair coin per seed cell; power-pill cells always hold food.
            let row = (rng.coins() as u32 & self.maze.seed_rows[y]) | self.maze.power_rows[y];
            state.food[y] = row;
            state.num_food += row.count_ones();
        }
        self.set_state(state);
    }

    fn step(&mut self, action: usize, rng: &mut EnvRng) -> Step {
        debug_assert!(action < N_ACTIONS);
        let mut reward = reward::STEP;
        let next = self.maze.next[usize::from(self.state.pocman)][action];
        if next != NO_CELL {
            self.state.pocman = next;
        } else {
            reward += reward::WALL_BUMP;
        }
        // Decremented before the ghosts move: a pill gives 14 powered steps.
        if self.state.power_steps > 0 {
            self.state.power_steps -= 1;
        }
        let mut hit = None;
        for g in 0..self.n_ghosts {
            if self.state.ghosts[g] == self.state.pocman {
                hit = Some(g);
            }
            self.move_ghost(g, rng);
            // Only the last colliding ghost counts. A swap of cells collides: the test
            // before the move saw pocman on the ghost's cell (docs/environments.md 3.5).
            if self.state.ghosts[g] == self.state.pocman {
                hit = Some(g);
            }
        }
        let mut terminated = false;
        let mut observation = 0;
        if let Some(g) = hit {
            if self.state.power_steps > 0 {
                reward += reward::EAT_GHOST;
                self.state.ghosts[g] = cell(GHOST_HOME.0, GHOST_HOME.1);
                self.state.ghost_dirs[g] = NO_DIR;
            } else {
                reward += reward::DEATH;
                terminated = true;
            }
        }
        if !terminated {
            // Observed before the food on pocman's cell is eaten.
            observation = self.make_observation();
            let (x, y) = coords(self.state.pocman);
            if self.state.has_food(x, y) {
                self.state.food[y] &= !(1 << x);
                self.state.num_food -= 1;
                if self.state.num_food == 0 {
                    // Clearing the level pays +1000 instead of +10.
                    reward += reward::CLEAR_LEVEL;
                    terminated = true;
                } else {
                    if self.maze.power_rows[y] >> x & 1 == 1 {
                        self.state.power_steps = POWER_NUM_STEPS;
                    }
                    reward += reward::FOOD;
                }
            }
        }
        self.history.push(Row {
            observation,
            action: Some(action as u8),
        });
        Step {
            reward: (reward * self.reward_scale) as f32,
            terminated,
            truncated: self.clock.tick(terminated),
        }
    }

    fn legal_actions(&self, legal: &mut [bool]) {
        let p = usize::from(self.state.pocman);
        for (d, l) in legal.iter_mut().enumerate().take(N_ACTIONS) {
            *l = self.maze.next[p][d] != NO_CELL;
        }
    }

    fn symbol(&self) -> crate::env::Symbol {
        crate::env::Symbol::observation(u32::from(self.last_observation()))
    }

    fn write_input(&self, input: &mut [f32]) {
        const ROW: usize = OBSERVATION_BITS + N_ACTIONS;
        input.fill(0.0);
        for (row, item) in input.chunks_exact_mut(ROW).zip(self.history.newest_first()) {
            for (bit, v) in row[..OBSERVATION_BITS].iter_mut().enumerate() {
                *v = if item.observation >> bit & 1 == 1 {
                    1.0
                } else {
                    -1.0
                };
            }
            if let Some(a) = item.action {
                row[OBSERVATION_BITS + usize::from(a)] = 1.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::stream_rng;

    const N: usize = 0;
    const E: usize = 1;
    const S: usize = 2;
    const W: usize = 3;

    fn pocman(ghosts: usize) -> Pocman {
        let options = PocmanOptions {
            ghosts,
            ..PocmanOptions::default()
        };
        Pocman::new(Pocman::spec_for("pocman", 15, 0.99, None, 1.0), options)
    }

    /// An env in a state with pocman at `at`, ghosts `ghosts` (the rest parked far away),
    /// and food only at `food` plus one far pellet, so that no level is cleared by accident.
    fn scene(at: (usize, usize), ghosts: &[(usize, usize)], food: &[(usize, usize)]) -> Pocman {
        let mut env = pocman(ghosts.len().max(1));
        let mut s = env.empty_state();
        s.pocman = cell(at.0, at.1);
        for g in 0..env.n_ghosts() {
            s.ghosts[g] = cell(16, 18);
        }
        for (g, &(x, y)) in ghosts.iter().enumerate() {
            s.ghosts[g] = cell(x, y);
        }
        for &(x, y) in food {
            s.set_food(x, y, true);
        }
        s.set_food(16, 0, true);
        env.set_state(s);
        env
    }

    fn rng() -> EnvRng {
        stream_rng(2024, &[])
    }

    #[test]
    fn the_maze_has_the_spec_counts_and_no_dead_ends() {
        let mut passable = 0;
        let mut food_cells = 0;
        let mut pills = Vec::new();
        for y in 0..HEIGHT {
            for x in 0..WIDTH {
                if !Pocman::passable(x, y) {
                    continue;
                }
                passable += 1;
                let (seed, power) = Pocman::seed_and_power(x, y);
                food_cells += usize::from(seed);
                if power {
                    pills.push((x, y));
                }
                let exits = (0..4).filter(|&d| Pocman::next_pos(cell(x, y), d).is_some());
                assert!(exits.count() >= 2, "dead end at ({x}, {y})");
            }
        }
        assert_eq!(passable, 189);
        assert_eq!(food_cells, 157);
        pills.sort();
        assert_eq!(pills, [(0, 4), (0, 16), (16, 4), (16, 16)]);
        let home = cell(POCMAN_HOME.0, POCMAN_HOME.1);
        assert_eq!(Pocman::next_pos(home, N), None);
        assert_eq!(Pocman::next_pos(home, S), None);
    }

    #[test]
    fn the_start_observation_shows_only_east_and_west_open() {
        let mut env = pocman(4);
        let mut rng = rng();
        for _ in 0..100 {
            env.reset(&mut rng);
            assert_eq!(env.last_observation() & 0xF0, 0xA0);
            // No ghost is in sight or hearing from the start; smell depends on the food.
            assert_eq!(env.last_observation() & 0x20F, 0);
        }
    }

    #[test]
    fn reset_puts_food_on_every_pill_and_half_the_other_seed_cells() {
        let mut env = pocman(4);
        let mut rng = rng();
        let (mut total, episodes) = (0u64, 2000);
        for _ in 0..episodes {
            env.reset(&mut rng);
            let s = env.state();
            for (x, y) in [(0, 4), (16, 4), (0, 16), (16, 16)] {
                assert!(s.has_food(x, y));
            }
            let counted: u32 = s.food.iter().map(|r| r.count_ones()).sum();
            assert_eq!(counted, s.num_food);
            total += u64::from(s.num_food);
        }
        // 4 pills + Binomial(153, 1/2): mean 80.5, sd of the mean 6.18 / sqrt(2000).
        let mean = total as f64 / episodes as f64;
        assert!(
            (mean - 80.5).abs() < 5.0 * 6.185 / (episodes as f64).sqrt(),
            "{mean}"
        );
    }

    #[test]
    fn a_wall_bump_costs_26_and_pocman_stays() {
        let mut env = scene(POCMAN_HOME, &[], &[]);
        let step = env.step(N, &mut rng());
        assert_eq!(step.reward, -26.0);
        assert_eq!(env.state().pocman, cell(POCMAN_HOME.0, POCMAN_HOME.1));
    }

    #[test]
    fn food_is_observed_by_smell_before_it_is_eaten() {
        let mut env = scene((3, 6), &[], &[(4, 6)]);
        let step = env.step(E, &mut rng());
        assert_eq!(step.reward, 9.0);
        assert_ne!(
            env.last_observation() & (1 << 8),
            0,
            "the eaten pellet was smelled"
        );
        assert!(!env.state().has_food(4, 6));
    }

    #[test]
    fn the_last_pellet_pays_1000_instead_of_10_and_ends_the_episode() {
        let mut env = scene((3, 6), &[], &[(4, 6)]);
        env.state_mut().set_food(16, 0, false);
        let step = env.step(E, &mut rng());
        assert_eq!(step.reward, 999.0);
        assert!(step.terminated && !step.truncated);
        assert_eq!(env.state().num_food, 0);
    }

    #[test]
    fn a_pill_gives_exactly_14_steps_on_which_a_ghost_is_eaten() {
        // Pocman eats the pill at (0, 4), then walks (0, 4) <-> (0, 5); before each step a
        // ghost is put on the cell pocman enters.
        let mut env = scene((1, 4), &[(16, 18)], &[(0, 4)]);
        let mut rng = rng();
        let step = env.step(W, &mut rng);
        assert_eq!(step.reward, 9.0);
        assert_eq!(env.state().power_steps, POWER_NUM_STEPS);
        for k in 1..=15u32 {
            let (target, action) = if env.state().pocman == cell(0, 4) {
                ((0, 5), N)
            } else {
                ((0, 4), S)
            };
            let s = env.state_mut();
            s.ghosts[0] = cell(target.0, target.1);
            s.ghost_dirs[0] = -1;
            let step = env.step(action, &mut rng);
            if k <= 14 {
                assert_eq!(step.reward, 24.0, "powered step {k}");
                assert!(!step.terminated);
                assert_eq!(env.state().ghosts[0], cell(GHOST_HOME.0, GHOST_HOME.1));
                assert_eq!(env.state().ghost_dirs[0], -1);
                assert_eq!(env.state().power_steps, 15 - k);
            } else {
                assert_eq!(step.reward, -101.0, "the 15th step is unpowered");
                assert!(step.terminated);
                assert_eq!(env.last_observation(), 0, "death observes 0");
            }
        }
    }

    #[test]
    fn a_second_pill_resets_the_power_to_15() {
        let mut env = scene((1, 4), &[], &[(0, 4)]);
        env.state_mut().power_steps = 5;
        env.step(W, &mut rng());
        assert_eq!(env.state().power_steps, POWER_NUM_STEPS);
    }

    #[test]
    fn only_the_last_colliding_ghost_is_eaten() {
        let mut env = scene((3, 6), &[(4, 6), (4, 6)], &[]);
        env.state_mut().power_steps = 5;
        let step = env.step(E, &mut rng());
        assert_eq!(step.reward, 24.0, "one ghost eaten, not two");
        let s = env.state();
        assert_eq!(s.ghosts[1], cell(GHOST_HOME.0, GHOST_HOME.1));
        assert_ne!(s.ghosts[0], cell(GHOST_HOME.0, GHOST_HOME.1));
    }

    #[test]
    fn a_ghost_that_walks_into_pocman_kills_him() {
        // Pocman bumps into a wall and stays; the ghost moves onto him (chasing or not, it
        // has only one way to go from (0, 5) without reversing North: South onto (0, 4)).
        let mut deaths = 0;
        let mut rng = rng();
        for _ in 0..200 {
            let mut env = scene((0, 4), &[(0, 5)], &[]);
            env.state_mut().ghost_dirs[0] = S as i8;
            let step = env.step(W, &mut rng);
            deaths += usize::from(step.terminated);
            assert!(!step.terminated || step.reward == -126.0);
        }
        assert_eq!(deaths, 200);
    }

    #[test]
    fn swapping_cells_is_a_collision_because_pocman_is_checked_before_each_ghost_moves() {
        // The spec's step order checks `ghost == pocman` before every ghost's move, so
        // pocman walking onto a ghost's cell collides whatever that ghost then does: a swap
        // of cells is never a pass. (docs/environments.md Section 3.5's quirk list says a swap
        // does not collide; its own pseudo-code, the reference's, says it does.)
        let mut rng = rng();
        for _ in 0..200 {
            let mut env = scene((3, 6), &[(4, 6)], &[]);
            let step = env.step(E, &mut rng);
            assert!(step.terminated);
            assert_eq!(step.reward, -101.0);
        }
        // Moving apart is no collision even when the ghost takes pocman's old cell.
        let mut passed = 0;
        for _ in 0..2000 {
            let mut env = scene((3, 6), &[(4, 6)], &[]);
            env.state_mut().ghost_dirs[0] = W as i8;
            let step = env.step(W, &mut rng);
            if env.state().ghosts[0] == cell(3, 6) {
                assert!(!step.terminated, "the ghost took pocman's old cell: no hit");
                passed += 1;
            }
        }
        assert!(passed > 0);
    }

    #[test]
    fn the_tunnel_joins_the_ends_of_row_10_but_sight_and_hearing_do_not_wrap() {
        let mut env = scene((0, 10), &[(16, 10)], &[]);
        let obs = env.make_observation();
        assert_ne!(obs & (1 << 7), 0, "West is open through the tunnel");
        assert_eq!(
            obs & 0x20F,
            0,
            "the ghost at (16, 10) is neither seen nor heard"
        );
        env.step(W, &mut rng());
        assert_eq!(coords(env.state().pocman), (16, 10));
        let mut env = scene((16, 10), &[], &[]);
        env.step(E, &mut rng());
        assert_eq!(coords(env.state().pocman), (0, 10));
    }

    #[test]
    fn smell_covers_the_3x3_block_including_pocmans_own_cell() {
        let smells = |rule: SmellRule, food: (usize, usize)| {
            let mut env = scene((1, 4), &[], &[food]);
            env.state_mut().set_food(16, 0, false);
            env.smell = rule;
            env.make_observation() & (1 << 8) != 0
        };
        for rule in [SmellRule::Chebyshev, SmellRule::Manhattan] {
            assert!(smells(rule, (1, 4)), "own cell, {rule:?}");
            assert!(smells(rule, (0, 4)), "side neighbour, {rule:?}");
            assert!(!smells(rule, (3, 4)), "two cells away, {rule:?}");
        }
        assert!(smells(SmellRule::Chebyshev, (0, 5)), "diagonal");
        assert!(
            !smells(SmellRule::Manhattan, (0, 5)),
            "diagonal under Manhattan"
        );
    }

    #[test]
    fn ghosts_are_seen_along_open_lines_and_heard_within_2() {
        let env = scene((3, 6), &[(3, 9), (5, 6), (3, 0)], &[]);
        let obs = env.make_observation();
        assert_eq!(
            obs & 0xF,
            0b0010 | 0b0001,
            "N (3,9) and E (5,6); (3,0) is behind the wall at (3,1)"
        );
        assert_ne!(obs & (1 << 9), 0, "(5, 6) is 2 away");
        let far = scene((3, 6), &[(3, 9)], &[]);
        assert_eq!(far.make_observation() & (1 << 9), 0, "(3, 9) is 3 away");
        assert_eq!(far.make_observation() & 0xF0, 0xF0, "(3, 6) is a crossing");
    }

    #[test]
    fn chase_and_flight_break_ties_towards_the_later_direction() {
        // Ghost at (3, 6), pocman at (5, 8): directional distances N -2, E -2, S 2, W 2.
        let mut env = scene((5, 8), &[(3, 6)], &[]);
        assert_eq!(env.best_move(0, false), cell(4, 6), "chase: E beats N");
        assert_eq!(env.best_move(0, true), cell(2, 6), "flight: W beats S");
        // Having come East, the ghost may not reverse West; having come South, not North.
        env.state_mut().ghost_dirs[0] = E as i8;
        assert_eq!(env.best_move(0, true), cell(3, 5));
        env.state_mut().ghost_dirs[0] = S as i8;
        assert_eq!(env.best_move(0, false), cell(4, 6));
        env.state_mut().ghost_dirs[0] = W as i8;
        assert_eq!(env.best_move(0, false), cell(3, 7), "E barred: N");
        // A fleeing ghost with no move of non-negative distance stays put.
        let mut stuck = scene((3, 8), &[(0, 5)], &[]);
        stuck.state_mut().ghost_dirs[0] = N as i8;
        assert_eq!(stuck.best_move(0, true), cell(0, 5));
    }

    /// Where a ghost ends up: its cell and its recorded direction.
    type Landing = ((usize, usize), i8);

    /// How often ghost 0 ends on each cell (and with which direction) over many moves.
    fn move_frequencies(env: &Pocman, trials: u32) -> std::collections::BTreeMap<Landing, f64> {
        let mut rng = rng();
        let mut counts = std::collections::BTreeMap::new();
        for _ in 0..trials {
            let mut e = env.clone();
            e.move_ghost(0, &mut rng);
            let key = (coords(e.state().ghosts[0]), e.state().ghost_dirs[0]);
            *counts.entry(key).or_insert(0u32) += 1;
        }
        counts
            .into_iter()
            .map(|(k, c)| (k, f64::from(c) / f64::from(trials)))
            .collect()
    }

    fn assert_frequencies(
        got: &std::collections::BTreeMap<Landing, f64>,
        want: &[(Landing, f64)],
        trials: u32,
    ) {
        assert_eq!(got.len(), want.len(), "{got:?}");
        for (key, p) in want {
            let f = got.get(key).copied().unwrap_or(0.0);
            let sd = (p * (1.0 - p) / f64::from(trials)).sqrt();
            assert!((f - p).abs() <= 5.0 * sd, "{key:?}: {f} vs {p}; {got:?}");
        }
    }

    #[test]
    fn an_aggressive_ghost_chases_three_times_in_four_and_forgets_its_direction() {
        let trials = 40_000;
        let env = scene((5, 8), &[(3, 6)], &[]);
        let got = move_frequencies(&env, trials);
        // Chase to E (dir -1) w.p. 0.75; a random move (dir recorded) w.p. 0.25 / 4 each.
        let want = [
            (((4, 6), -1), 0.75),
            (((3, 7), 0), 0.0625),
            (((4, 6), 1), 0.0625),
            (((3, 5), 2), 0.0625),
            (((2, 6), 3), 0.0625),
        ];
        assert_frequencies(&got, &want, trials);
    }

    #[test]
    fn a_defensive_ghost_flees_or_pauses_once_after_a_random_move() {
        let trials = 40_000;
        let mut env = scene((5, 8), &[(3, 6)], &[]);
        env.state_mut().power_steps = 3;
        // Without a direction it always flees (W), and forgets the direction.
        let got = move_frequencies(&env, trials);
        assert_frequencies(&got, &[(((2, 6), -1), 1.0)], trials);
        // With one (it came North), it pauses w.p. 0.25, else flees; S is a reversal.
        env.state_mut().ghost_dirs[0] = N as i8;
        let got = move_frequencies(&env, trials);
        assert_frequencies(&got, &[(((3, 6), -1), 0.25), (((2, 6), -1), 0.75)], trials);
    }

    #[test]
    fn a_distant_ghost_moves_at_random_but_never_reverses() {
        let trials = 30_000;
        let mut env = scene((13, 6), &[(3, 6)], &[]);
        env.state_mut().ghost_dirs[0] = N as i8;
        let got = move_frequencies(&env, trials);
        let third = 1.0 / 3.0;
        let want = [
            (((3, 7), 0), third),
            (((4, 6), 1), third),
            (((2, 6), 3), third),
        ];
        assert_frequencies(&got, &want, trials);
    }

    #[test]
    fn the_input_stacks_observation_and_action_rows_newest_first() {
        let mut env = pocman(4);
        let mut rng = rng();
        env.reset(&mut rng);
        let o0 = env.last_observation();
        env.step(E, &mut rng);
        let o1 = env.last_observation();
        let mut input = vec![9.0; env.spec().input_dim];
        env.write_input(&mut input);
        let row = |obs: u16, action: Option<usize>| {
            let mut r: Vec<f32> = (0..10)
                .map(|b| if obs >> b & 1 == 1 { 1.0 } else { -1.0 })
                .collect();
            r.extend((0..4).map(|a| if Some(a) == action { 1.0 } else { 0.0 }));
            r
        };
        assert_eq!(input[..14], row(o1, Some(E))[..]);
        assert_eq!(input[14..28], row(o0, None)[..]);
        assert!(input[28..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn an_extra_ghost_starts_between_pocman_and_the_lower_left_pill() {
        let options = PocmanOptions {
            extra_ghost: true,
            ..PocmanOptions::default()
        };
        let env = Pocman::new(Pocman::spec_for("pocman", 15, 0.99, None, 1.0), options);
        assert_eq!(env.n_ghosts(), 5);
        assert_eq!(coords(env.empty_state().ghosts[4]), EXTRA_GHOST_START);
        let two = pocman(2);
        assert_eq!(two.n_ghosts(), 2);
    }
}
