//! FieldVisionRockSample FVRS(n, k) (Ross, Pineau, Paquet & Chaib-draa 2008;
//! docs/environments.md Section 2).
//!
//! RockSample without Check actions: after every action the robot reads all k rocks at once
//! from its new cell, each bit right with probability `(1 + 2^(-d_i/d0)) / 2`, independently.
//! Two variants fix the policy input (Table B.1): `full` sees the true rock states (so the
//! input is Markov), `noise` sees the last `history_length` noisy readings, newest first.

use std::sync::Arc;

use protocol::{Draw, EnvSpec, SymbolSpec};
use serde::{Deserialize, Serialize};

use crate::env::{Env, EnvRng, EpisodeClock, Step, Symbol};
use crate::history::History;
use crate::rocks::{RockGrid, RockState, action};

/// What the policy input holds besides the position.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// The current rock states, +1 good / -1 bad (a collected rock reads bad).
    Full,
    /// The last `history_length` noisy k-bit readings.
    Noise,
}

/// Number of FVRS actions: N, E, S, W, Sample.
pub const N_ACTIONS: usize = 5;

/// FVRS(n, k) with its input encoder.
#[derive(Clone, Debug)]
pub struct Fvrs {
    grid: Arc<RockGrid>,
    spec: EnvSpec,
    variant: Variant,
    reward_scale: f64,
    state: RockState,
    /// Noisy readings, bit i = rock i read good. Unused by the `full` variant.
    readings: History<u32>,
    clock: EpisodeClock,
}

impl Fvrs {
    /// `spec` must have been made by [`Fvrs::spec_for`] for this grid and variant.
    pub fn new(
        grid: Arc<RockGrid>,
        spec: EnvSpec,
        variant: Variant,
        history_length: usize,
    ) -> Self {
        let reward_scale = spec.reward_scale;
        let clock = EpisodeClock::new(spec.horizon);
        let state = grid.start_state(0);
        Self {
            grid,
            spec,
            variant,
            reward_scale,
            state,
            readings: History::new(history_length),
            clock,
        }
    }

    /// The spec of FVRS on `grid`: one-hot x + one-hot y + k values (full) or
    /// `history_length * k` values (noise); 5 actions.
    pub fn spec_for(
        id: &str,
        grid: &RockGrid,
        variant: Variant,
        history_length: usize,
        discount: f64,
        horizon: Option<u32>,
        reward_scale: f64,
    ) -> EnvSpec {
        let rows = match variant {
            Variant::Full => 1,
            Variant::Noise => history_length,
        };
        EnvSpec {
            id: id.to_string(),
            input_dim: 2 * grid.n() + rows * grid.k(),
            n_actions: N_ACTIONS,
            discount,
            horizon,
            reward_scale,
            options: String::new(),
            // A k-bit reading (the true states in `full`), no action in the input, the
            // robot's cell fully observed.
            symbols: SymbolSpec {
                observations: 1 << grid.k(),
                visible: (grid.n() * grid.n()) as u32,
                window: rows as u32,
                actions_shown: false,
            },
        }
    }

    pub fn state(&self) -> &RockState {
        &self.state
    }

    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// Puts the env in `state` with no readings yet, for tests and analyses.
    pub fn set_state(&mut self, state: RockState) {
        self.state = state;
        self.readings.clear();
        self.clock.restart();
    }

    pub fn grid(&self) -> &RockGrid {
        &self.grid
    }

    /// Reads every rock from the robot's cell, each bit drawn independently.
    pub fn read_rocks(&self, rng: &mut EnvRng) -> u32 {
        let s = &self.state;
        let truth = s.readable_good();
        let mut reading = 0;
        for rock in 0..self.grid.k() {
            let correct = rng.chance(self.grid.accuracy(s.x, s.y, rock));
            let good = (truth >> rock) & 1 == 1;
            reading |= u32::from(good == correct) << rock;
        }
        reading
    }

    fn observe(&mut self, rng: &mut EnvRng) {
        // The full variant's input is the true state: no reading to draw.
        if self.variant == Variant::Noise {
            let reading = self.read_rocks(rng);
            self.readings.push(reading);
        }
    }
}

#[inline]
fn sign(bit: u32) -> f32 {
    if bit & 1 == 1 { 1.0 } else { -1.0 }
}

impl Env for Fvrs {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut EnvRng) {
        self.state = self.grid.start_state(rng.coins() as u32);
        self.readings.clear();
        self.clock.restart();
        self.observe(rng);
    }

    fn step(&mut self, action: usize, rng: &mut EnvRng) -> Step {
        debug_assert!(action < N_ACTIONS);
        let outcome = self.grid.act(&mut self.state, action);
        if !outcome.terminated {
            self.observe(rng);
        }
        Step {
            reward: (outcome.reward * self.reward_scale) as f32,
            terminated: outcome.terminated,
            truncated: self.clock.tick(outcome.terminated),
        }
    }

    fn legal_actions(&self, legal: &mut [bool]) {
        self.grid.legal_moves(&self.state, legal);
    }

    fn symbol(&self) -> Symbol {
        let observation = match self.variant {
            Variant::Full => self.state.readable_good(),
            // Every step of an episode but a terminal one reads, and the reset reads too:
            // the newest reading is always there.
            Variant::Noise => self.readings.newest_first().next().unwrap_or(0),
        };
        Symbol {
            observation,
            visible: self.grid.cell_symbol(&self.state),
        }
    }

    fn write_input(&self, input: &mut [f32]) {
        let (n, k) = (self.grid.n(), self.grid.k());
        self.grid.write_position(&self.state, input);
        let rest = &mut input[2 * n..];
        match self.variant {
            Variant::Full => {
                let truth = self.state.readable_good();
                for (rock, v) in rest[..k].iter_mut().enumerate() {
                    *v = sign(truth >> rock);
                }
            }
            Variant::Noise => {
                rest.fill(0.0);
                for (row, reading) in rest.chunks_exact_mut(k).zip(self.readings.newest_first()) {
                    for (rock, v) in row.iter_mut().enumerate() {
                        *v = sign(reading >> rock);
                    }
                }
            }
        }
    }
}

// The action indices FVRS shares with RockSample.
const _: () = assert!(action::SAMPLE + 1 == N_ACTIONS);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{AnyEnv, EnvConfig, make_env};
    use crate::rocks::sensor_accuracy;
    use protocol::stream_rng;

    fn fvrs(id: &str) -> Fvrs {
        match make_env(&EnvConfig::new(id)).unwrap() {
            AnyEnv::Fvrs(env) => env,
            _ => unreachable!(),
        }
    }

    #[test]
    fn the_default_half_efficiency_distance_is_a_quarter_diagonal() {
        let env = fvrs("fvrs-5-5-noise");
        // Rock 1 at (0, 4) is 2 from the start (0, 2); d0 = 4 sqrt(2) / 4.
        let p = sensor_accuracy(2.0, 2f64.sqrt());
        assert!((env.grid().accuracy(0, 2, 1).probability() - p).abs() < 1e-12);
        assert!((p - 0.687_607).abs() < 1e-6);
    }

    #[test]
    fn every_bit_is_drawn_independently_with_its_own_accuracy() {
        let mut env = fvrs("fvrs-5-5-noise");
        // All rocks good but rock 2 collected: bit 2 reads bad but for sensor mistakes.
        let mut s = env.grid().start_state(0b11111);
        s.collected = 0b00100;
        env.set_state(s);
        let mut rng = stream_rng(8, &[]);
        let trials = 60_000u32;
        let mut right = [0u32; 5];
        let mut both_01 = 0u32;
        for _ in 0..trials {
            let reading = env.read_rocks(&mut rng);
            let truth = s.readable_good();
            let correct = !(reading ^ truth);
            for (rock, r) in right.iter_mut().enumerate() {
                *r += correct >> rock & 1;
            }
            both_01 += u32::from(correct & 0b11 == 0b11);
        }
        let freq = |c: u32| f64::from(c) / f64::from(trials);
        let tol = |p: f64| 5.0 * (p * (1.0 - p) / f64::from(trials)).sqrt();
        for rock in 0..5 {
            let p = env.grid().accuracy(0, 2, rock).probability();
            assert!((freq(right[rock]) - p).abs() < tol(p), "rock {rock}");
        }
        let joint =
            env.grid().accuracy(0, 2, 0).probability() * env.grid().accuracy(0, 2, 1).probability();
        assert!(
            (freq(both_01) - joint).abs() < tol(joint),
            "bits 0 and 1 are independent"
        );
    }

    #[test]
    fn rewards_leave_scaled_and_the_last_step_observes_nothing() {
        let mut env = fvrs("fvrs-5-5-noise");
        let mut rng = stream_rng(4, &[]);
        env.reset(&mut rng);
        assert_eq!(
            env.readings.len(),
            1,
            "reset reads the rocks from the start cell"
        );
        let mut total = 0.0;
        for t in 0..5 {
            let step = env.step(action::EAST, &mut rng);
            total += step.reward;
            assert_eq!(step.terminated, t == 4);
            assert_eq!(env.readings.len(), (t + 2).min(5));
        }
        assert_eq!(total, 1.0, "+10 in standard units, 0.1 scale");
        assert_eq!(env.readings.len(), 5, "no reading after the exit");
    }

    #[test]
    fn the_horizon_truncates() {
        let mut env = fvrs("fvrs-5-5-full");
        let mut rng = stream_rng(4, &[]);
        env.reset(&mut rng);
        for t in 1..=25 {
            // North then South, never leaving the grid.
            let step = env.step(
                if t % 2 == 1 {
                    action::NORTH
                } else {
                    action::SOUTH
                },
                &mut rng,
            );
            assert!(!step.terminated);
            assert_eq!(step.truncated, t == 25);
        }
    }

    #[test]
    fn the_full_input_is_position_and_true_rock_states() {
        let mut env = fvrs("fvrs-5-5-full");
        let mut s = env.grid().start_state(0b10110);
        s.collected = 0b00100;
        s.x = 3;
        env.set_state(s);
        let mut input = vec![9.0; 15];
        env.write_input(&mut input);
        let want = [
            0., 0., 0., 1., 0., // x = 3
            0., 0., 1., 0., 0., // y = 2
            -1., 1., -1., -1., 1., // rock 2 collected reads bad
        ];
        assert_eq!(input, want);
    }

    #[test]
    fn the_noise_input_is_position_and_readings_newest_first() {
        let mut env = fvrs("fvrs-5-7-noise");
        let mut rng = stream_rng(5, &[]);
        env.reset(&mut rng);
        env.step(action::NORTH, &mut rng);
        let readings: Vec<u32> = env.readings.newest_first().collect();
        let mut input = vec![9.0; env.spec().input_dim];
        env.write_input(&mut input);
        assert_eq!(input.len(), 115);
        assert_eq!(&input[..10], &[1., 0., 0., 0., 0., 0., 0., 0., 1., 0.]);
        for (row, reading) in readings.iter().enumerate() {
            for rock in 0..7 {
                let v = input[10 + row * 7 + rock];
                assert_eq!(v, if reading >> rock & 1 == 1 { 1.0 } else { -1.0 });
            }
        }
        assert!(input[10 + 14..].iter().all(|&v| v == 0.0));
    }
}
