//! A second, deliberately plain Pocman written straight from docs/environments.md Section 3: the
//! maze as text, coordinates instead of lookup tables, every rule spelled out in the order of
//! the spec's pseudo-code. Stepped in lockstep with `actor::pocman` from the same random
//! stream, it must agree on every state, observation and reward; that checks the tables
//! (neighbours, lines of sight, smell masks, random-move sets) the fast version is built on.

use actor::pocman::{self, Pocman, PocmanState};
use actor::{Env, EnvConfig, EnvRng, make_env};
use protocol::{Chance, Draw, stream_rng};

const MAZE: [&str; 19] = [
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
const DIRS: [(i32, i32); 4] = [(0, 1), (1, 0), (0, -1), (-1, 0)];

fn tile(x: i32, y: i32) -> u8 {
    MAZE[(18 - y) as usize].as_bytes()[x as usize]
}

fn inside(x: i32, y: i32) -> bool {
    (0..17).contains(&x) && (0..19).contains(&y)
}

fn passable(x: i32, y: i32) -> bool {
    inside(x, y) && tile(x, y) != b'#'
}

fn next_pos((x, y): (i32, i32), d: usize) -> Option<(i32, i32)> {
    let n = if (x, y) == (0, 10) && d == 3 {
        (16, 10)
    } else if (x, y) == (16, 10) && d == 1 {
        (0, 10)
    } else {
        (x + DIRS[d].0, y + DIRS[d].1)
    };
    passable(n.0, n.1).then_some(n)
}

fn manhattan(a: (i32, i32), b: (i32, i32)) -> i32 {
    (a.0 - b.0).abs() + (a.1 - b.1).abs()
}

#[derive(Clone, Debug, PartialEq)]
struct Plain {
    pocman: (i32, i32),
    ghosts: Vec<(i32, i32)>,
    dirs: Vec<i32>,
    food: Vec<Vec<bool>>, // food[y][x]
    num_food: i32,
    power: i32,
}

impl Plain {
    fn from_fast(s: &PocmanState, n_ghosts: usize) -> Self {
        let xy = |c| {
            let (x, y) = pocman::coords(c);
            (x as i32, y as i32)
        };
        Self {
            pocman: xy(s.pocman),
            ghosts: (0..n_ghosts).map(|g| xy(s.ghosts[g])).collect(),
            dirs: (0..n_ghosts).map(|g| i32::from(s.ghost_dirs[g])).collect(),
            food: (0..19)
                .map(|y| (0..17).map(|x| s.has_food(x, y)).collect())
                .collect(),
            num_food: s.num_food as i32,
            power: s.power_steps as i32,
        }
    }

    fn random_move(&mut self, g: usize, rng: &mut EnvRng, rejection: bool) {
        let here = self.ghosts[g];
        let ok = |d: usize| next_pos(here, d).is_some() && ((d + 2) % 4) as i32 != self.dirs[g];
        let d = if rejection {
            // The reference's own loop: redraw until valid and not a reversal.
            loop {
                let d = rng.below(4) as usize;
                if ok(d) {
                    break d;
                }
            }
        } else {
            let allowed: Vec<usize> = (0..4).filter(|&d| ok(d)).collect();
            allowed[rng.below(allowed.len() as u32) as usize]
        };
        self.ghosts[g] = next_pos(here, d).unwrap();
        self.dirs[g] = d as i32;
    }

    fn move_ghost(&mut self, g: usize, rng: &mut EnvRng, rejection: bool) {
        let (p, q) = (self.pocman, self.ghosts[g]);
        let dist = [q.1 - p.1, q.0 - p.0, p.1 - q.1, p.0 - q.0];
        if manhattan(p, q) >= 6 {
            return self.random_move(g, rng, rejection);
        }
        let flee = self.power > 0;
        if flee {
            if rng.chance(Chance::new(0.25)) && self.dirs[g] >= 0 {
                self.dirs[g] = -1;
                return;
            }
        } else if !rng.chance(Chance::new(0.75)) {
            return self.random_move(g, rng, rejection);
        }
        let mut best = if flee { 0 } else { 36 };
        let mut best_pos = q;
        for d in 0..4 {
            let better = if flee {
                dist[d] >= best
            } else {
                dist[d] <= best
            };
            if let Some(n) = next_pos(q, d)
                && better
                && ((d + 2) % 4) as i32 != self.dirs[g]
            {
                best = dist[d];
                best_pos = n;
            }
        }
        self.ghosts[g] = best_pos;
        self.dirs[g] = -1;
    }

    fn observe(&self) -> u16 {
        let mut obs = 0;
        for d in 0..4 {
            let (mut x, mut y) = (self.pocman.0 + DIRS[d].0, self.pocman.1 + DIRS[d].1);
            while passable(x, y) {
                if self.ghosts.contains(&(x, y)) {
                    obs |= 1 << d;
                }
                x += DIRS[d].0;
                y += DIRS[d].1;
            }
            if next_pos(self.pocman, d).is_some() {
                obs |= 1 << (4 + d);
            }
        }
        for dx in -1..=1 {
            for dy in -1..=1 {
                let (x, y) = (self.pocman.0 + dx, self.pocman.1 + dy);
                if inside(x, y) && self.food[y as usize][x as usize] {
                    obs |= 1 << 8;
                }
            }
        }
        if self.ghosts.iter().any(|&g| manhattan(g, self.pocman) <= 2) {
            obs |= 1 << 9;
        }
        obs
    }

    /// One step: (reward, terminated, observation).
    fn step(&mut self, action: usize, rng: &mut EnvRng, rejection: bool) -> (f64, bool, u16) {
        let mut reward = -1.0;
        match next_pos(self.pocman, action) {
            Some(n) => self.pocman = n,
            None => reward -= 25.0,
        }
        if self.power > 0 {
            self.power -= 1;
        }
        let mut hit = None;
        for g in 0..self.ghosts.len() {
            if self.ghosts[g] == self.pocman {
                hit = Some(g);
            }
            self.move_ghost(g, rng, rejection);
            if self.ghosts[g] == self.pocman {
                hit = Some(g);
            }
        }
        if let Some(g) = hit {
            if self.power > 0 {
                reward += 25.0;
                self.ghosts[g] = (8, 10);
                self.dirs[g] = -1;
            } else {
                return (reward - 100.0, true, 0);
            }
        }
        let obs = self.observe();
        let (x, y) = (self.pocman.0 as usize, self.pocman.1 as usize);
        if self.food[y][x] {
            self.food[y][x] = false;
            self.num_food -= 1;
            if self.num_food == 0 {
                return (reward + 1000.0, true, obs);
            }
            if tile(x as i32, y as i32) == b'o' {
                self.power = 15;
            }
            reward += 10.0;
        }
        (reward, false, obs)
    }
}

fn fast_pocman() -> Pocman {
    let config = EnvConfig {
        horizon: Some(0),
        ..EnvConfig::new("pocman")
    };
    match make_env(&config).unwrap() {
        actor::AnyEnv::Pocman(p) => *p,
        _ => unreachable!(),
    }
}

#[test]
fn the_fast_pocman_agrees_with_a_plain_reading_of_the_spec_step_by_step() {
    let mut fast = fast_pocman();
    let mut steps = 0;
    for episode in 0..3000u64 {
        let mut rng = stream_rng(99, &[episode]);
        let mut actions = stream_rng(98, &[episode]);
        fast.reset(&mut rng);
        let mut plain = Plain::from_fast(fast.state(), fast.n_ghosts());
        assert_eq!(plain.observe(), fast.last_observation());
        // Power up now and then, so that defensive ghosts are exercised too.
        if episode % 3 == 0 {
            fast.state_mut().power_steps = 15;
            plain.power = 15;
        }
        let mut plain_rng = rng.clone();
        loop {
            let action = actions.below(4) as usize;
            let step = fast.step(action, &mut rng);
            let (reward, terminated, obs) = plain.step(action, &mut plain_rng, false);
            steps += 1;
            assert_eq!(f64::from(step.reward), reward, "episode {episode}");
            assert_eq!(step.terminated, terminated);
            assert_eq!(fast.last_observation(), obs, "episode {episode}");
            if terminated {
                break;
            }
            assert_eq!(Plain::from_fast(fast.state(), fast.n_ghosts()), plain);
        }
    }
    assert!(steps > 50_000, "{steps}");
}

/// Not a test of ours but a measurement: the plain simulator with the reference's rejection
/// loop for random ghost moves, under the legal policy, for comparison with the spec's
/// reference statistics. Run with `--ignored --nocapture`.
#[test]
#[ignore]
fn measure_plain_pocman_with_rejection_sampling_under_the_legal_policy() {
    let episodes = 2_000_000u64;
    let (mut sum, mut sum_sq, mut len_sum) = (0.0, 0.0, 0.0);
    let fast = fast_pocman();
    for episode in 0..episodes {
        let mut rng = stream_rng(7, &[episode]);
        let mut e = fast.clone();
        e.reset(&mut rng);
        let mut plain = Plain::from_fast(e.state(), e.n_ghosts());
        let (mut ret, mut len) = (0.0, 0.0);
        loop {
            let legal: Vec<usize> = (0..4)
                .filter(|&d| next_pos(plain.pocman, d).is_some())
                .collect();
            let a = legal[rng.below(legal.len() as u32) as usize];
            let (r, done, _) = plain.step(a, &mut rng, true);
            ret += r;
            len += 1.0;
            if done {
                break;
            }
        }
        sum += ret;
        sum_sq += ret * ret;
        len_sum += len;
    }
    let n = episodes as f64;
    let mean = sum / n;
    let se = ((sum_sq / n - mean * mean) / (n - 1.0)).sqrt();
    println!(
        "plain+rejection legal: return {mean:.4} +- {se:.4}, length {:.4}",
        len_sum / n
    );
}
