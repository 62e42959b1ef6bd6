//! `launcher trace RUN_DIR`: where a Pocman policy goes (thesis Figure 3.6). The newest
//! checkpoint's policy (sampled, or with `--greedy` its most probable action) plays
//! `episodes` episodes from fresh seeds; every move between neighbouring cells is counted,
//! and the maze is drawn with each move as a line whose width and opacity grow with how
//! often it was taken. `--set env.extra_ghost=true` adds the ghost that blocks the
//! lower-left power pill (Figure 3.6 (b)).
//!
//! The trace also says how the episodes went ([`Outcomes`]): food and ghosts eaten, how
//! they ended, and of every death whether it was seen coming (a ghost in sight shortly
//! before, or in the direction of the fatal move) and whether it was avoidable at the last step (another move survived every trial
//! of that step's randomness). That tells a policy that cannot know where the ghosts are
//! from one that knows and still walks into them.

use std::collections::HashMap;
use std::path::Path;

use actor::env::{Env, Step};
use actor::pocman::{self, Pocman, reward};
use actor::{AnyEnv, rollout::ActionChoice};
use plotters::prelude::*;
use protocol::stream_rng;

use crate::config::apply_sets;
use crate::eval::{policy_of, run_config};

const TRACE_STREAM: u64 = 0x7472_6163;
/// Trials of each move's randomness (the ghosts' moves) at the step before a death.
pub const ESCAPE_TRIALS: u64 = 32;
/// How many observations before a death are searched for a ghost in sight. (A ghost is
/// always heard just before a death: it is within 2 cells then, the hearing range.)
pub const WARNING_STEPS: usize = 5;
/// Observation bits 0-3: a ghost in line of sight N, E, S, W.
const SEEN_BITS: u16 = 0b1111;

/// A maze cell, (x, y).
pub type Spot = (usize, usize);

/// What a trace found.
#[derive(Clone, Debug, PartialEq)]
pub struct Trace {
    /// Moves between neighbouring cells (unordered pairs) and how often each was made.
    pub moves: HashMap<(Spot, Spot), u32>,
    pub episodes: usize,
    pub return_mean: f64,
    pub outcomes: Outcomes,
}

/// Counts over the traced episodes: what was eaten, how the episodes ended, and what came
/// before the deaths.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Outcomes {
    pub episodes: u64,
    /// Food on the maze at the episodes' starts (power pills included).
    pub food_at_start: u64,
    pub food_eaten: u64,
    pub pills_eaten: u64,
    pub ghosts_eaten: u64,
    pub wall_bumps: u64,
    pub deaths: u64,
    /// The deaths' step numbers (1 for a death at the first step), summed.
    pub death_steps: u64,
    pub cleared: u64,
    /// Episodes cut at the horizon.
    pub cut: u64,
    /// Deaths with a ghost in line of sight in one of the [`WARNING_STEPS`] observations
    /// before the fatal step.
    pub seen: u64,
    /// Deaths by a move towards a ghost in sight (the last observation saw one that way).
    pub toward_seen: u64,
    /// Deaths where another move survived all [`ESCAPE_TRIALS`] trials of the fatal step.
    pub escapable: u64,
    /// The share of the trials in which the move taken died, summed over the deaths.
    pub taken_death_chance: f64,
    /// The same share of the safest other move, summed over the deaths.
    pub best_other_death_chance: f64,
}

impl Outcomes {
    /// Counts one step from `before` (a copy of the env before it) to `after` by `action`.
    pub fn record_step(&mut self, before: &Pocman, after: &Pocman, action: usize, step: &Step) {
        let ate = before.state().num_food - after.state().num_food;
        let bumped = Pocman::next_pos(before.state().pocman, action).is_none();
        let died = step.terminated && after.state().num_food > 0;
        let cleared = step.terminated && !died;
        self.food_eaten += u64::from(ate);
        if ate == 1 {
            let (x, y) = pocman::coords(after.state().pocman);
            self.pills_eaten += u64::from(Pocman::seed_and_power(x, y).1);
        }
        self.wall_bumps += u64::from(bumped);
        // A ghost eaten is what the reward holds beyond the other parts (at most one a step).
        let known = reward::STEP
            + if bumped { reward::WALL_BUMP } else { 0.0 }
            + if died { reward::DEATH } else { 0.0 }
            + match (ate, cleared) {
                (_, true) => reward::CLEAR_LEVEL,
                (1, false) => reward::FOOD,
                _ => 0.0,
            };
        let paid = f64::from(step.reward) / after.spec().reward_scale;
        self.ghosts_eaten += u64::from(((paid - known) / reward::EAT_GHOST).round() >= 1.0);
        self.deaths += u64::from(died);
        self.cleared += u64::from(cleared);
        self.cut += u64::from(!step.terminated && step.truncated);
    }

    /// Records what preceded a death: the observations before the fatal step (newest
    /// last) and the death chances of every move from the state before it.
    pub fn record_death(&mut self, step: u64, observations: &[u16], chances: &[f64], taken: usize) {
        self.death_steps += step;
        let recent = || observations.iter().rev().take(WARNING_STEPS);
        self.seen += u64::from(recent().any(|o| o & SEEN_BITS != 0));
        // Sight bits and actions share the order N, E, S, W.
        let last = observations.last().copied().unwrap_or(0);
        let toward = last >> taken & 1 == 1;
        self.toward_seen += u64::from(toward);
        let best_other = chances
            .iter()
            .enumerate()
            .filter(|&(a, _)| a != taken)
            .map(|(_, &c)| c)
            .fold(1.0, f64::min);
        self.escapable += u64::from(best_other == 0.0);
        self.taken_death_chance += chances[taken];
        self.best_other_death_chance += best_other;
    }

    /// The lines `launcher trace` prints.
    pub fn summary(&self) -> Vec<String> {
        let n = self.episodes.max(1) as f64;
        let deaths = self.deaths.max(1) as f64;
        let pct = |k: u64, of: f64| 100.0 * k as f64 / of;
        vec![
            format!(
                "per episode: {:.1} of {:.1} food eaten ({:.2} of 4 power pills), {:.2} ghosts eaten, {:.2} wall bumps",
                self.food_eaten as f64 / n,
                self.food_at_start as f64 / n,
                self.pills_eaten as f64 / n,
                self.ghosts_eaten as f64 / n,
                self.wall_bumps as f64 / n,
            ),
            format!(
                "ends: {:.1} % caught by a ghost (at step {:.1} on average), {:.1} % level cleared, {:.1} % cut at the horizon",
                pct(self.deaths, n),
                self.death_steps as f64 / deaths,
                pct(self.cleared, n),
                pct(self.cut, n),
            ),
            format!(
                "deaths: {:.1} % with a ghost in sight in the {WARNING_STEPS} observations before, \
                 {:.1} % by a move towards a ghost in sight",
                pct(self.seen, deaths),
                pct(self.toward_seen, deaths),
            ),
            format!(
                "deaths: {:.1} % with another move that survived all {ESCAPE_TRIALS} trials of the fatal step; \
                 the move taken died in {:.1} % of its trials, the safest other in {:.1} %",
                pct(self.escapable, deaths),
                100.0 * self.taken_death_chance / deaths,
                100.0 * self.best_other_death_chance / deaths,
            ),
        ]
    }
}

/// The share of `trials` in which each move from `env`'s state dies at once; trial `k` of
/// every move draws the ghosts' moves from the same stream `(seed, [.., k])`.
pub fn death_chances(env: &Pocman, seed: u64, stream: &[u64], trials: u64) -> Vec<f64> {
    (0..pocman::N_ACTIONS)
        .map(|a| {
            let deaths = (0..trials)
                .filter(|&k| {
                    let mut trial = env.clone();
                    let mut path = stream.to_vec();
                    path.push(k);
                    let step = trial.step(a, &mut stream_rng(seed, &path));
                    step.terminated && trial.state().num_food > 0
                })
                .count();
            deaths as f64 / trials.max(1) as f64
        })
        .collect()
}

/// Plays `episodes` episodes of `run_dir`'s policy with `sets` applied to its config.
pub fn trace(
    run_dir: &Path,
    episodes: usize,
    seed: u64,
    sets: &[String],
    choice: ActionChoice,
) -> crate::Result<Trace> {
    let config = apply_sets(&run_config(run_dir)?, sets)?;
    let (env, network, policy) = policy_of(run_dir, &config)?;
    let params = policy.params;
    let AnyEnv::Pocman(mut env) = env else {
        crate::fail!(
            "trace draws Pocman mazes; this run's env is `{}`",
            config.env.id
        );
    };
    let (d, a) = (network.input_dim(), network.n_actions());
    let mut scratch = network.row_scratch();
    let (mut input, mut probs) = (vec![0.0f32; d], vec![0.0f64; a]);
    let mut moves = HashMap::new();
    let mut total = 0.0;
    let mut outcomes = Outcomes {
        episodes: episodes as u64,
        ..Outcomes::default()
    };
    let mut observations = Vec::new();
    for i in 0..episodes as u64 {
        let mut env_rng = stream_rng(seed, &[TRACE_STREAM, i, 0]);
        let mut policy_rng = stream_rng(seed, &[TRACE_STREAM, i, 1]);
        env.reset(&mut env_rng);
        outcomes.food_at_start += u64::from(env.state().num_food);
        observations.clear();
        observations.push(env.last_observation());
        let mut at = position(&env);
        for t in 1u64.. {
            env.write_input(&mut input);
            network.probabilities(&params, &input, &mut scratch, &mut probs);
            let action = choice.pick(&probs, &mut policy_rng);
            let before = env.clone();
            let step = env.step(action, &mut env_rng);
            total += f64::from(step.reward);
            outcomes.record_step(&before, &env, action, &step);
            if step.terminated && env.state().num_food > 0 {
                let chances = death_chances(&before, seed, &[TRACE_STREAM, i, 2], ESCAPE_TRIALS);
                outcomes.record_death(t, &observations, &chances, action);
            }
            observations.push(env.last_observation());
            let next = position(&env);
            // Neighbours only: the tunnel's wrap-around is not a line across the maze.
            if at.0.abs_diff(next.0) + at.1.abs_diff(next.1) == 1 {
                *moves.entry((at.min(next), at.max(next))).or_insert(0) += 1;
            }
            at = next;
            if step.terminated || step.truncated {
                break;
            }
        }
    }
    Ok(Trace {
        moves,
        episodes,
        return_mean: total / episodes.max(1) as f64,
        outcomes,
    })
}

fn position(env: &Pocman) -> Spot {
    pocman::coords(env.state().pocman)
}

/// Draws the maze and the moves into an SVG.
pub fn draw(trace: &Trace, title: &str, path: &Path) -> Result<(), String> {
    let cell = 30i32;
    let (w, h) = (
        pocman::WIDTH as i32 * cell,
        pocman::HEIGHT as i32 * cell + 30,
    );
    let root = SVGBackend::new(path, (w as u32, h as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let e = |r: Result<(), DrawingAreaErrorKind<std::io::Error>>| r.map_err(|e| e.to_string());
    // y grows upwards in the maze's coordinates: row 0 at the bottom.
    let centre = |x: usize, y: usize| {
        (
            x as i32 * cell + cell / 2,
            30 + (pocman::HEIGHT as i32 - 1 - y as i32) * cell + cell / 2,
        )
    };
    e(root.draw(&Text::new(title.to_string(), (8, 8), ("sans-serif", 16))))?;
    for y in 0..pocman::HEIGHT {
        for x in 0..pocman::WIDTH {
            let (cx, cy) = centre(x, y);
            let (x0, y0) = (cx - cell / 2, cy - cell / 2);
            if !Pocman::passable(x, y) {
                e(root.draw(&Rectangle::new(
                    [(x0, y0), (x0 + cell, y0 + cell)],
                    RGBColor(60, 60, 60).filled(),
                )))?;
                continue;
            }
            let (seed, power) = Pocman::seed_and_power(x, y);
            if power {
                e(root.draw(&Circle::new((cx, cy), 7, RGBColor(40, 90, 230).filled())))?;
            } else if seed {
                e(root.draw(&Circle::new((cx, cy), 2, RGBColor(200, 170, 0).filled())))?;
            }
        }
    }
    let most = trace.moves.values().copied().max().unwrap_or(1) as f64;
    let mut moves: Vec<_> = trace.moves.iter().collect();
    moves.sort();
    for (&(from, to), &count) in moves {
        let share = count as f64 / most;
        let style = RGBColor(20, 60, 200)
            .mix(0.15 + 0.85 * share)
            .stroke_width((1.0 + 9.0 * share).round() as u32);
        e(root.draw(&PathElement::new(
            vec![centre(from.0, from.1), centre(to.0, to.1)],
            style,
        )))?;
    }
    let home = centre(pocman::POCMAN_HOME.0, pocman::POCMAN_HOME.1);
    e(root.draw(&Circle::new(home, 6, RED.filled())))?;
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use actor::pocman::{PocmanOptions, cell};

    const N: usize = 0;
    const E: usize = 1;
    const S: usize = 2;
    const W: usize = 3;

    /// Pocman at `at` on the top row with one ghost at `ghost` and food only at `food`.
    fn scene(at: (usize, usize), ghost: (usize, usize), food: &[(usize, usize)]) -> Pocman {
        let options = PocmanOptions {
            ghosts: 1,
            ..PocmanOptions::default()
        };
        let mut env = Pocman::new(Pocman::spec_for("pocman", 15, 0.99, None, 1.0), options);
        let mut s = env.empty_state();
        s.pocman = cell(at.0, at.1);
        s.ghosts[0] = cell(ghost.0, ghost.1);
        for &(x, y) in food {
            s.set_food(x, y, true);
        }
        env.set_state(s);
        env
    }

    #[test]
    fn moving_into_a_ghost_always_dies_and_moving_away_never_does() {
        // The top row is a corridor; (5, 17) below is a wall, so N and S bump and stay.
        let env = scene((5, 18), (6, 18), &[(0, 0)]);
        let chances = death_chances(&env, 7, &[1], ESCAPE_TRIALS);
        assert_eq!(chances[E], 1.0, "into the ghost");
        assert_eq!(
            chances[W], 0.0,
            "the ghost only reaches the cell pocman left"
        );
        // Staying put: the ghost chases with probability 0.75, and a random move may too.
        assert!(chances[N] > 0.5 && chances[S] > 0.5, "{chances:?}");
        // The trials are the same streams for every move: a second call agrees.
        assert_eq!(death_chances(&env, 7, &[1], ESCAPE_TRIALS), chances);
    }

    #[test]
    fn outcomes_count_food_pills_bumps_ghosts_and_the_ends() {
        let mut outcomes = Outcomes::default();
        let mut rng = stream_rng(3, &[]);
        let mut step = |env: &mut Pocman, action: usize, outcomes: &mut Outcomes| {
            let before = env.clone();
            let s = env.step(action, &mut rng);
            outcomes.record_step(&before, env, action, &s);
            s
        };
        // Food to the west, a wall to the south, the ghost far away.
        let mut env = scene((5, 18), (16, 0), &[(4, 18), (0, 0)]);
        step(&mut env, W, &mut outcomes);
        step(&mut env, S, &mut outcomes);
        assert_eq!((outcomes.food_eaten, outcomes.wall_bumps), (1, 1));
        assert_eq!((outcomes.deaths, outcomes.ghosts_eaten), (0, 0));
        // The power pill at (0, 16); a powered pocman walks into a ghost (the collision is
        // tested before the ghost moves).
        let mut env = scene((0, 17), (16, 0), &[(0, 16), (8, 0)]);
        assert!(!step(&mut env, S, &mut outcomes).terminated);
        assert_eq!(outcomes.pills_eaten, 1);
        let mut env = scene((5, 18), (6, 18), &[(0, 0)]);
        env.state_mut().power_steps = 10;
        assert!(!step(&mut env, E, &mut outcomes).terminated);
        assert_eq!(outcomes.ghosts_eaten, 1, "{outcomes:?}");
        assert_eq!(outcomes.deaths, 0);
        // Unpowered into a ghost: a death, not a cleared level.
        let mut env = scene((5, 18), (6, 18), &[(0, 0)]);
        assert!(step(&mut env, E, &mut outcomes).terminated);
        // The last pellet: a cleared level.
        let mut env = scene((5, 18), (16, 0), &[(4, 18)]);
        assert!(step(&mut env, W, &mut outcomes).terminated);
        assert_eq!((outcomes.deaths, outcomes.cleared), (1, 1));
        assert_eq!(outcomes.food_eaten, 3, "a pellet, a pill, the last pellet");
    }

    #[test]
    fn a_death_is_foreseen_by_the_recent_observations_and_escapable_by_a_safe_move() {
        let mut outcomes = Outcomes {
            deaths: 3,
            ..Outcomes::default()
        };
        // A ghost in sight (bit 1, east) six observations back is too old; heard (bit 9) is
        // not in sight.
        let old_sight = [1 << 1, 0, 0, 0, 0, 0];
        outcomes.record_death(10, &old_sight, &[1.0, 1.0, 0.5, 0.25], 0);
        assert_eq!(outcomes.seen, 0);
        outcomes.record_death(20, &[0, 1 << 9], &[0.0, 1.0, 1.0, 1.0], 1);
        assert_eq!(outcomes.seen, 0);
        outcomes.record_death(30, &[1 << 3, 0], &[0.0, 1.0, 1.0, 1.0], 0);
        assert_eq!(outcomes.seen, 1);
        assert_eq!(
            outcomes.toward_seen, 0,
            "none moved towards a ghost it saw last"
        );
        outcomes.record_death(40, &[1 << 3 | 1 << 9], &[0.0, 1.0, 1.0, 1.0], 3);
        assert_eq!(outcomes.toward_seen, 1, "west, into the ghost seen west");
        outcomes.deaths += 1;
        // The second and the fourth had a safe move other than the one taken.
        assert_eq!(outcomes.escapable, 2);
        assert_eq!(outcomes.death_steps, 100);
        assert_eq!(outcomes.taken_death_chance, 1.0 + 1.0 + 0.0 + 1.0);
        assert_eq!(outcomes.best_other_death_chance, 0.25 + 0.0 + 1.0 + 0.0);
        let summary = outcomes.summary().join("\n");
        assert!(
            summary.contains("50.0 % with another move that survived"),
            "{summary}"
        );
        assert!(
            summary.contains("25.0 % by a move towards a ghost in sight"),
            "{summary}"
        );
    }
}
