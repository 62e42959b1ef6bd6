//! The grid, rocks, moves and sensor shared by RockSample and FieldVisionRockSample
//! (docs/environments.md Sections 1 and 2).
//!
//! Both environments put a robot on an `n x n` grid with `k` rocks of unknown type; they
//! differ only in how the robot senses the rocks (one Check action per rock, or a noisy
//! reading of all rocks after every step). What they share lives here: the five layouts, the
//! move and Sample rules with their rewards, and the sensor accuracy table.

use protocol::Chance;
use serde::{Deserialize, Serialize};

/// Rewards in standard units (docs/environments.md Section 1.2); the env multiplies them by its
/// `reward_scale` before they leave the actor.
pub mod reward {
    /// East from the last column: the robot leaves the grid, episode over.
    pub const EXIT: f64 = 10.0;
    /// Sample on a good rock not yet collected.
    pub const GOOD_SAMPLE: f64 = 10.0;
    /// Sample on a bad rock not yet collected.
    pub const BAD_SAMPLE: f64 = -10.0;
    /// The default of the env option `penalty`: the reward of a move North, South or West
    /// across the grid edge, and of a Sample on a cell without a rock or on a rock already
    /// collected.
    pub const DEFAULT_PENALTY: f64 = -100.0;
}

/// Action indices shared by both environments; RockSample's Check(i) is `CHECK_BASE + i`.
pub mod action {
    pub const NORTH: usize = 0;
    pub const EAST: usize = 1;
    pub const SOUTH: usize = 2;
    pub const WEST: usize = 3;
    pub const SAMPLE: usize = 4;
    pub const CHECK_BASE: usize = 5;
}

/// What a move across the North, South or West edge does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EdgeRule {
    /// The penalty and the episode ends (the thesis; the authors' own model).
    #[default]
    Terminate,
    /// The penalty and the robot stays where it is (POMCP, DESPOT).
    Stay,
}

/// A grid size, its start cell and its rock cells, rock `i` at `rocks[i]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    pub n: usize,
    pub start: (usize, usize),
    pub rocks: Vec<(usize, usize)>,
}

/// A cell (x, y).
type Xy = (usize, usize);

/// The layouts of docs/environments.md Section 1.1, as `(n, k, start, rocks)`.
const LAYOUTS: [(usize, usize, Xy, &[Xy]); 5] = [
    (4, 4, (0, 2), &[(3, 1), (2, 1), (1, 3), (1, 0)]),
    (5, 5, (0, 2), &[(2, 4), (0, 4), (3, 3), (2, 2), (4, 1)]),
    (
        5,
        7,
        (0, 2),
        &[(1, 0), (2, 1), (1, 2), (2, 2), (4, 2), (0, 3), (3, 4)],
    ),
    (
        7,
        8,
        (0, 3),
        &[
            (2, 0),
            (0, 1),
            (3, 1),
            (6, 3),
            (2, 4),
            (3, 4),
            (5, 5),
            (1, 6),
        ],
    ),
    (
        11,
        11,
        (0, 5),
        &[
            (0, 3),
            (0, 7),
            (1, 8),
            (2, 4),
            (3, 3),
            (3, 8),
            (4, 3),
            (5, 8),
            (6, 1),
            (9, 3),
            (9, 9),
        ],
    ),
];

impl Layout {
    /// The standard layout for RockSample(n, k), if there is one.
    pub fn standard(n: usize, k: usize) -> Option<Self> {
        LAYOUTS
            .iter()
            .find(|(ln, lk, _, _)| (*ln, *lk) == (n, k))
            .map(|&(n, _, start, rocks)| Self {
                n,
                start,
                rocks: rocks.to_vec(),
            })
    }

    pub fn k(&self) -> usize {
        self.rocks.len()
    }
}

/// Sensor accuracy `P(reading = true type) = (1 + 2^(-d / d0)) / 2` at Euclidean distance `d`
/// (docs/environments.md Section 1.3), with `d0` the half-efficiency distance.
pub fn sensor_accuracy(distance: f64, half_efficiency_distance: f64) -> f64 {
    (1.0 + (-distance / half_efficiency_distance).exp2()) / 2.0
}

/// The robot and the rocks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RockState {
    pub x: usize,
    pub y: usize,
    /// Bit i: rock i is good (its type drawn at reset).
    pub good: u32,
    /// Bit i: rock i has been sampled.
    pub collected: u32,
}

impl RockState {
    /// Bit i set when rock i would read good to a perfect sensor: good and not collected.
    #[inline]
    pub fn readable_good(&self) -> u32 {
        self.good & !self.collected
    }
}

/// The fixed part of a rock grid: layout, lookup tables, rule options.
#[derive(Clone, Debug)]
pub struct RockGrid {
    pub layout: Layout,
    pub edge: EdgeRule,
    /// The reward of a move across the N, S or W edge and of a Sample on an empty cell or a
    /// collected rock, in standard units (the env option `penalty`).
    pub penalty: f64,
    /// `rock_at[y * n + x]`: the rock on that cell, if any.
    rock_at: Vec<Option<u8>>,
    /// `accuracy[(y * n + x) * k + i]`: the chance a reading of rock i from (x, y) is right.
    accuracy: Vec<Chance>,
}

/// The outcome of a move or Sample, in standard units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    pub reward: f64,
    pub terminated: bool,
}

impl RockGrid {
    pub fn new(layout: Layout, edge: EdgeRule, half_efficiency_distance: f64) -> Self {
        let (n, k) = (layout.n, layout.k());
        let mut rock_at = vec![None; n * n];
        for (i, &(x, y)) in layout.rocks.iter().enumerate() {
            rock_at[y * n + x] = Some(i as u8);
        }
        let mut accuracy = Vec::with_capacity(n * n * k);
        for y in 0..n {
            for x in 0..n {
                for &(rx, ry) in &layout.rocks {
                    let d = (x as f64 - rx as f64).hypot(y as f64 - ry as f64);
                    accuracy.push(Chance::new(sensor_accuracy(d, half_efficiency_distance)));
                }
            }
        }
        Self {
            layout,
            edge,
            penalty: reward::DEFAULT_PENALTY,
            rock_at,
            accuracy,
        }
    }

    /// The same grid with `penalty` (standard units) for the edge and the empty Sample.
    /// The thesis' own FVRS appears to have used -10 (`results/penalty-scale`).
    pub fn with_penalty(mut self, penalty: f64) -> Self {
        self.penalty = penalty;
        self
    }

    pub fn n(&self) -> usize {
        self.layout.n
    }

    pub fn k(&self) -> usize {
        self.layout.k()
    }

    /// The start state with rock types `good` (bits above k ignored).
    pub fn start_state(&self, good: u32) -> RockState {
        let (x, y) = self.layout.start;
        RockState {
            x,
            y,
            good: good & self.all_rocks(),
            collected: 0,
        }
    }

    /// A bit for every rock.
    pub fn all_rocks(&self) -> u32 {
        (1u32 << self.k()) - 1
    }

    pub fn rock_at(&self, x: usize, y: usize) -> Option<usize> {
        self.rock_at[y * self.n() + x].map(usize::from)
    }

    /// The chance a reading of `rock` from (x, y) is right.
    #[inline]
    pub fn accuracy(&self, x: usize, y: usize, rock: usize) -> Chance {
        self.accuracy[(y * self.n() + x) * self.k() + rock]
    }

    /// Applies a move (0..=3) or Sample (4).
    pub fn act(&self, s: &mut RockState, action: usize) -> Outcome {
        let n = self.n();
        // Across the N, S or W edge the robot stays put either way; only the episode's fate
        // depends on the rule.
        let edge = Outcome {
            reward: self.penalty,
            terminated: self.edge == EdgeRule::Terminate,
        };
        let moved = Outcome {
            reward: 0.0,
            terminated: false,
        };
        match action {
            action::NORTH if s.y + 1 < n => {
                s.y += 1;
                moved
            }
            action::SOUTH if s.y > 0 => {
                s.y -= 1;
                moved
            }
            action::WEST if s.x > 0 => {
                s.x -= 1;
                moved
            }
            action::NORTH | action::SOUTH | action::WEST => edge,
            action::EAST if s.x + 1 < n => {
                s.x += 1;
                moved
            }
            // East from the last column leaves the grid; the robot's cell is kept so the
            // state stays inside the tables.
            action::EAST => Outcome {
                reward: reward::EXIT,
                terminated: true,
            },
            action::SAMPLE => {
                let reward = match self.rock_at(s.x, s.y) {
                    Some(i) if s.collected & (1 << i) == 0 => {
                        s.collected |= 1 << i;
                        if s.good & (1 << i) != 0 {
                            reward::GOOD_SAMPLE
                        } else {
                            reward::BAD_SAMPLE
                        }
                    }
                    _ => self.penalty,
                };
                Outcome {
                    reward,
                    terminated: false,
                }
            }
            _ => unreachable!("RockGrid::act takes moves and Sample only"),
        }
    }

    /// POMCP's legal moves and Sample (docs/environments.md Section 3.10): N, S, W only inside the
    /// grid, E always, Sample only on an uncollected rock. Writes `legal[0..5]`.
    pub fn legal_moves(&self, s: &RockState, legal: &mut [bool]) {
        let n = self.n();
        legal[action::NORTH] = s.y + 1 < n;
        legal[action::EAST] = true;
        legal[action::SOUTH] = s.y > 0;
        legal[action::WEST] = s.x > 0;
        legal[action::SAMPLE] = self
            .rock_at(s.x, s.y)
            .is_some_and(|i| s.collected & (1 << i) == 0);
    }

    /// Writes the one-hot x (n values) then one-hot y (n values) into `out[0..2n]`.
    #[inline]
    /// The robot's cell as one symbol, `x n + y` (the visible part of the state the
    /// exploration models count; `docs/algorithms.md` Section 6.2).
    pub fn cell_symbol(&self, s: &RockState) -> u32 {
        (s.x * self.n() + s.y) as u32
    }

    pub fn write_position(&self, s: &RockState, out: &mut [f32]) {
        let n = self.n();
        out[..2 * n].fill(0.0);
        out[s.x] = 1.0;
        out[n + s.y] = 1.0;
    }

    /// The expected discounted return, in standard units, of the best policy that sees every
    /// rock's type from the start (FVRS full: the input holds them), with the horizon cut
    /// after `horizon` actions; the mean over the 2^k equally likely rock types of a
    /// backward induction over (t, cell, collected) through [`RockGrid::act`]. An upper
    /// bound for every variant (a noisy sensor only loses), the yardstick for FVRS tables.
    pub fn full_information_optimum(&self, discount: f64, horizon: usize) -> f64 {
        let (n, k) = (self.n(), self.k());
        let masks = 1usize << k;
        let index = |s: &RockState| (s.y * n + s.x) * masks + s.collected as usize;
        let mut total = 0.0;
        for good in 0..masks as u32 {
            // value[index]: the optimum from that state with `t` actions left; 0 when t = 0.
            let mut value = vec![0.0; n * n * masks];
            let mut next = value.clone();
            for _ in 0..horizon {
                for y in 0..n {
                    for x in 0..n {
                        for collected in 0..masks as u32 {
                            let s = RockState {
                                x,
                                y,
                                good,
                                collected,
                            };
                            let best = (0..=action::SAMPLE)
                                .map(|a| {
                                    let mut t = s;
                                    let o = self.act(&mut t, a);
                                    let later = if o.terminated { 0.0 } else { value[index(&t)] };
                                    o.reward + discount * later
                                })
                                .fold(f64::NEG_INFINITY, f64::max);
                            next[index(&s)] = best;
                        }
                    }
                }
                std::mem::swap(&mut value, &mut next);
            }
            total += value[index(&self.start_state(good))];
        }
        total / masks as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, k: usize, edge: EdgeRule) -> RockGrid {
        RockGrid::new(Layout::standard(n, k).unwrap(), edge, 20.0)
    }

    #[test]
    fn the_full_information_optimum_is_the_best_route_for_each_rock_draw() {
        // 4x4, start (0,2), one rock at (1,3). Bad (1/2): straight out, the 4th action
        // leaves: 10 * 0.95^3. Good (1/2): N, E, Sample (10 * 0.95^2), E, E, E out
        // (10 * 0.95^5).
        let layout = Layout {
            n: 4,
            start: (0, 2),
            rocks: vec![(1, 3)],
        };
        let g = RockGrid::new(layout, EdgeRule::Terminate, 20.0);
        let d = 0.95f64;
        let out = 10.0 * d.powi(3);
        let sample = 10.0 * d.powi(2);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        let both = (out + sample + 10.0 * d.powi(5)) / 2.0;
        assert!(close(g.full_information_optimum(d, 50), both));
        // Cut after 4 actions the good draw samples and cannot get out any more; after 3
        // the bad draw cannot leave the grid at all.
        assert!(close(
            g.full_information_optimum(d, 4),
            (out + sample) / 2.0
        ));
        assert!(close(g.full_information_optimum(d, 3), sample / 2.0));
        assert_eq!(g.full_information_optimum(d, 0), 0.0);
    }

    #[test]
    fn sensor_accuracy_matches_the_spec_table() {
        let table = [
            (0.0, 1.0),
            (1.0, 0.982968),
            (2f64.sqrt(), 0.976084),
            (2.0, 0.966516),
            (3.0, 0.950625),
            (5.0, 0.920448),
            (10.0, 0.853553),
        ];
        for (d, p) in table {
            assert!((sensor_accuracy(d, 20.0) - p).abs() < 1e-6, "d = {d}");
        }
    }

    #[test]
    fn the_7_8_layout_is_the_spec_picture() {
        let picture = [
            ".7.....", ".....6.", "..45...", "S.....3", ".......", "1..2...", "..0....",
        ];
        let layout = Layout::standard(7, 8).unwrap();
        for (row, line) in picture.iter().enumerate() {
            let y = 6 - row;
            for (x, ch) in line.chars().enumerate() {
                let rock = layout.rocks.iter().position(|&r| r == (x, y));
                match ch {
                    'S' => assert_eq!(layout.start, (x, y)),
                    '.' => assert_eq!(rock, None, "({x}, {y})"),
                    digit => assert_eq!(rock, digit.to_digit(10).map(|d| d as usize)),
                }
            }
        }
        for (n, k) in [(4, 4), (5, 5), (5, 7), (7, 8), (11, 11)] {
            let l = Layout::standard(n, k).unwrap();
            assert_eq!(l.k(), k);
            assert!(l.rocks.iter().all(|&(x, y)| x < n && y < n));
        }
    }

    #[test]
    fn moves_and_samples_pay_the_spec_rewards() {
        let g = grid(5, 5, EdgeRule::Terminate);
        let outcome = |reward, terminated| Outcome { reward, terminated };
        // Rock 3 at (2, 2) is good, rock 4 at (4, 1) bad.
        let mut s = RockState {
            x: 2,
            y: 2,
            good: 0b01000,
            collected: 0,
        };
        assert_eq!(g.act(&mut s, action::SAMPLE), outcome(10.0, false));
        assert_eq!(s.collected, 0b01000);
        assert_eq!(s.readable_good(), 0, "a collected rock reads bad");
        assert_eq!(
            g.act(&mut s, action::SAMPLE),
            outcome(-100.0, false),
            "collected"
        );
        s.x = 4;
        s.y = 1;
        assert_eq!(
            g.act(&mut s, action::SAMPLE),
            outcome(-10.0, false),
            "bad rock"
        );
        s.y = 0;
        assert_eq!(
            g.act(&mut s, action::SAMPLE),
            outcome(-100.0, false),
            "no rock"
        );
        assert_eq!(
            g.act(&mut s, action::SOUTH),
            outcome(-100.0, true),
            "S edge"
        );
        assert_eq!(g.act(&mut s, action::EAST), outcome(10.0, true), "exit");
        assert_eq!((s.x, s.y), (4, 0));
        let mut s = g.start_state(0);
        assert_eq!(g.act(&mut s, action::WEST), outcome(-100.0, true), "W edge");
        s.y = 4;
        assert_eq!(
            g.act(&mut s, action::NORTH),
            outcome(-100.0, true),
            "N edge"
        );
        assert_eq!(g.act(&mut s, action::EAST), outcome(0.0, false));
        assert_eq!((s.x, s.y), (1, 4));
    }

    #[test]
    fn the_penalty_option_sets_the_edge_and_the_empty_sample_and_nothing_else() {
        let g = grid(5, 5, EdgeRule::Terminate).with_penalty(-10.0);
        let outcome = |reward, terminated| Outcome { reward, terminated };
        let mut s = g.start_state(0b01000);
        assert_eq!(g.act(&mut s, action::WEST), outcome(-10.0, true), "W edge");
        assert_eq!(
            g.act(&mut s, action::SAMPLE),
            outcome(-10.0, false),
            "no rock"
        );
        s.x = 2;
        assert_eq!(
            g.act(&mut s, action::SAMPLE),
            outcome(10.0, false),
            "good rock"
        );
        assert_eq!(
            g.act(&mut s, action::SAMPLE),
            outcome(-10.0, false),
            "collected"
        );
        s.x = 4;
        s.y = 1;
        assert_eq!(
            g.act(&mut s, action::SAMPLE),
            outcome(-10.0, false),
            "bad rock"
        );
        assert_eq!(g.act(&mut s, action::EAST), outcome(10.0, true), "exit");
    }

    #[test]
    fn the_stay_edge_rule_keeps_the_robot_in_place_without_ending() {
        let g = grid(4, 4, EdgeRule::Stay);
        let mut s = g.start_state(0);
        let before = s;
        let o = g.act(&mut s, action::WEST);
        assert_eq!((o.reward, o.terminated), (-100.0, false));
        assert_eq!(s, before);
    }

    #[test]
    fn legal_moves_follow_pomcps_rule() {
        let g = grid(5, 5, EdgeRule::Terminate);
        let mut legal = [false; 5];
        let mut s = g.start_state(0b11111);
        g.legal_moves(&s, &mut legal);
        assert_eq!(
            legal,
            [true, true, true, false, false],
            "(0,2): no W, no rock"
        );
        s.x = 2;
        s.y = 4;
        g.legal_moves(&s, &mut legal);
        assert_eq!(
            legal,
            [false, true, true, true, true],
            "(2,4): rock 0, no N"
        );
        s.collected = 1;
        g.legal_moves(&s, &mut legal);
        assert!(!legal[action::SAMPLE], "rock 0 collected");
        s.x = 4;
        s.y = 0;
        g.legal_moves(&s, &mut legal);
        assert_eq!(
            legal,
            [true, true, false, true, false],
            "E is legal at the exit"
        );
    }
}
