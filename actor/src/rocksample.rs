//! RockSample(n, k) (Smith & Simmons 2004; docs/environments.md Sections 1 and 4.1).
//!
//! Actions N, E, S, W, Sample and Check(i) for each rock. Only Check returns an informative
//! observation: a noisy reading of one rock whose accuracy decays with distance. The policy
//! input is the robot's position (it always knows it) and the last `history_length`
//! (observation, action) rows, newest first.

use std::sync::Arc;

use protocol::{Draw, EnvSpec, NO_OBSERVATION, SymbolSpec};

use crate::env::{Env, EnvRng, EpisodeClock, Step, Symbol};
use crate::history::History;
use crate::rocks::{RockGrid, RockState, action};

/// One history row: what Check returned (+1 good, -1 bad, 0 none) and the action that led
/// to it (`None` for the reset row).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Row {
    pub observation: i8,
    pub action: Option<u8>,
}

/// RockSample(n, k) with its history encoder.
#[derive(Clone, Debug)]
pub struct RockSample {
    grid: Arc<RockGrid>,
    spec: EnvSpec,
    reward_scale: f64,
    state: RockState,
    history: History<Row>,
    clock: EpisodeClock,
}

impl RockSample {
    /// `spec` must have been made by [`RockSample::spec_for`] for this grid.
    pub fn new(grid: Arc<RockGrid>, spec: EnvSpec, history_length: usize) -> Self {
        let reward_scale = spec.reward_scale;
        let clock = EpisodeClock::new(spec.horizon);
        let state = grid.start_state(0);
        Self {
            grid,
            spec,
            reward_scale,
            state,
            history: History::new(history_length),
            clock,
        }
    }

    /// The spec of RockSample on `grid`: input one-hot x + one-hot y + `history_length` rows
    /// of (1 + 5 + k) values; 5 + k actions.
    pub fn spec_for(
        id: &str,
        grid: &RockGrid,
        history_length: usize,
        discount: f64,
        horizon: Option<u32>,
        reward_scale: f64,
    ) -> EnvSpec {
        let n_actions = action::CHECK_BASE + grid.k();
        EnvSpec {
            id: id.to_string(),
            input_dim: 2 * grid.n() + history_length * (1 + n_actions),
            n_actions,
            discount,
            horizon,
            reward_scale,
            options: String::new(),
            // Check's result (0 none, 1 bad, 2 good) with the action that led to it; the
            // robot's cell fully observed; nothing observed at reset.
            symbols: SymbolSpec {
                observations: 3,
                visible: (grid.n() * grid.n()) as u32,
                window: history_length as u32,
                actions_shown: true,
            },
        }
    }

    pub fn state(&self) -> &RockState {
        &self.state
    }

    /// Puts the env in `state` with an empty history, for tests and analyses.
    pub fn set_state(&mut self, state: RockState) {
        self.state = state;
        self.history.clear();
        self.history.push(Row::default());
        self.clock.restart();
    }

    pub fn grid(&self) -> &RockGrid {
        &self.grid
    }

    /// A reading of `rock` from the robot's cell: +1 good, -1 bad. A collected rock is bad.
    fn check(&self, rock: usize, rng: &mut EnvRng) -> i8 {
        let s = &self.state;
        let good = s.readable_good() & (1 << rock) != 0;
        let correct = rng.chance(self.grid.accuracy(s.x, s.y, rock));
        if good == correct { 1 } else { -1 }
    }
}

impl Env for RockSample {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut EnvRng) {
        // Each rock is good with probability 1/2: one fair coin per bit.
        self.state = self.grid.start_state(rng.coins() as u32);
        self.history.clear();
        self.history.push(Row::default());
        self.clock.restart();
    }

    fn step(&mut self, action: usize, rng: &mut EnvRng) -> Step {
        let (reward, terminated, observation) = if action >= action::CHECK_BASE {
            (0.0, false, self.check(action - action::CHECK_BASE, rng))
        } else {
            let outcome = self.grid.act(&mut self.state, action);
            (outcome.reward, outcome.terminated, 0)
        };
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
        let s = &self.state;
        self.grid.legal_moves(s, legal);
        for rock in 0..self.grid.k() {
            legal[action::CHECK_BASE + rock] = s.collected & (1 << rock) == 0;
        }
    }

    fn symbol(&self) -> Symbol {
        let newest = self.history.newest_first().next().unwrap_or_default();
        let observation = match (newest.action, newest.observation) {
            // The reset row: nothing observed yet (its input row is all zeros).
            (None, _) => NO_OBSERVATION,
            (Some(_), 0) => 0,
            (Some(_), o) if o < 0 => 1,
            (Some(_), _) => 2,
        };
        Symbol {
            observation,
            visible: self.grid.cell_symbol(&self.state),
        }
    }

    fn write_input(&self, input: &mut [f32]) {
        let n = self.grid.n();
        let row_len = 1 + self.spec.n_actions;
        self.grid.write_position(&self.state, input);
        let rows = &mut input[2 * n..];
        rows.fill(0.0);
        for (row, item) in rows
            .chunks_exact_mut(row_len)
            .zip(self.history.newest_first())
        {
            row[0] = f32::from(item.observation);
            if let Some(a) = item.action {
                row[1 + usize::from(a)] = 1.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{AnyEnv, EnvConfig, make_env};
    use crate::rocks::sensor_accuracy;
    use protocol::stream_rng;

    fn rocksample(id: &str) -> RockSample {
        match make_env(&EnvConfig::new(id)).unwrap() {
            AnyEnv::RockSample(env) => env,
            _ => unreachable!(),
        }
    }

    /// The fraction of `trials` Checks of `rock` from the robot's cell that read good.
    fn good_readings(env: &RockSample, rock: usize, trials: u32) -> f64 {
        let mut rng = stream_rng(77, &[rock as u64]);
        let mut good = 0;
        for _ in 0..trials {
            let mut e = env.clone();
            e.step(action::CHECK_BASE + rock, &mut rng);
            good += u32::from(e.history.newest_first().next().unwrap().observation == 1);
        }
        f64::from(good) / f64::from(trials)
    }

    #[test]
    fn check_is_right_with_the_distance_accuracy_and_a_collected_rock_reads_bad() {
        let mut env = rocksample("rocksample-7-8");
        let trials = 40_000;
        // Robot at (0, 3); rock 3 at (6, 3) is 6 away, rock 7 at (1, 6) is sqrt(10) away.
        let mut s = env.grid().start_state(0b1000_1000);
        env.set_state(s);
        for (rock, d) in [(3, 6.0), (7, 10f64.sqrt())] {
            let p = sensor_accuracy(d, 20.0);
            let f = good_readings(&env, rock, trials);
            let sd = (p * (1.0 - p) / f64::from(trials)).sqrt();
            assert!((f - p).abs() < 5.0 * sd, "rock {rock}: {f} vs {p}");
        }
        // A bad rock reads good with 1 - p.
        let p = sensor_accuracy(2.0, 20.0);
        let f = good_readings(&env, 1, trials);
        assert!((f - (1.0 - p)).abs() < 5.0 * (p * (1.0 - p) / f64::from(trials)).sqrt());
        // Rock 3, good but collected, now reads good only by mistake.
        s.collected = 0b1000;
        env.set_state(s);
        let p = sensor_accuracy(6.0, 20.0);
        let f = good_readings(&env, 3, trials);
        assert!((f - (1.0 - p)).abs() < 5.0 * (p * (1.0 - p) / f64::from(trials)).sqrt());
        // On its own cell the sensor is exact.
        s.x = 6;
        env.set_state(s);
        assert_eq!(good_readings(&env, 3, 1000), 0.0);
    }

    #[test]
    fn check_actions_are_free_and_legal_only_for_uncollected_rocks() {
        let mut env = rocksample("rocksample-4-4");
        let mut rng = stream_rng(1, &[]);
        env.reset(&mut rng);
        let step = env.step(action::CHECK_BASE + 2, &mut rng);
        assert_eq!((step.reward, step.terminated), (0.0, false));
        let mut s = *env.state();
        s.collected = 0b0101;
        env.set_state(s);
        let mut legal = [false; 9];
        env.legal_actions(&mut legal);
        assert_eq!(&legal[5..], &[false, true, false, true]);
    }

    #[test]
    fn the_input_is_position_then_observation_and_action_rows_newest_first() {
        let mut env = rocksample("rocksample-4-4");
        let mut rng = stream_rng(3, &[]);
        env.reset(&mut rng);
        env.step(action::EAST, &mut rng);
        env.step(action::CHECK_BASE + 3, &mut rng);
        let reading = env.history.newest_first().next().unwrap().observation;
        let mut input = vec![9.0; env.spec().input_dim];
        env.write_input(&mut input);
        assert_eq!(input.len(), 158);
        // Robot at (1, 2) on a 4 x 4 grid.
        assert_eq!(&input[..8], &[0., 1., 0., 0., 0., 0., 1., 0.]);
        let row = |obs: f32, action: Option<usize>| {
            let mut r = vec![obs];
            r.extend((0..9).map(|a| if Some(a) == action { 1.0 } else { 0.0 }));
            r
        };
        assert_eq!(input[8..18], row(f32::from(reading), Some(8))[..]);
        assert_eq!(input[18..28], row(0.0, Some(action::EAST))[..]);
        assert!(
            input[28..].iter().all(|&v| v == 0.0),
            "reset row and unfilled rows"
        );
    }
}
