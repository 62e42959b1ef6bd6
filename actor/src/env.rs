//! The environment interface every simulator implements, built-in or user-written.
//!
//! An environment is a state machine over a random stream that the caller owns. The caller
//! hands the stream in, so the numbers a copy consumes depend only on where the copy sits in
//! the run (see `protocol::seeding`), never on which process steps it:
//!
//! ```text
//! let mut rng = stream_rng(run_seed, &[iteration, slot, copy, 0]);
//! env.reset(&mut rng);
//! loop {
//!     env.write_input(&mut input);             // the policy's view, history included
//!     let action = policy.select_action(&input);
//!     let step = env.step(action, &mut rng);    // reward, terminated, truncated
//!     if step.terminated || step.truncated { break; }
//! }
//! ```
//!
//! `terminated` marks a true terminal state (no bootstrap); `truncated` marks the horizon
//! cut. An environment reports both, and both travel with the trajectory.

use protocol::{EnvSpec, NO_OBSERVATION, StreamRng};

/// The random stream an environment draws from.
pub type EnvRng = StreamRng;

/// What one step returns. The reward is in the units the actor emits (after `reward_scale`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
}

impl Step {
    /// Whether the episode is over, for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// The symbols of the observation an env's input shows newest, as its spec declares them
/// (`protocol::SymbolSpec`): what the exploration models count, without reading the input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Symbol {
    /// In `0..symbols.observations`, or [`NO_OBSERVATION`] before anything is observed (an
    /// episode's first step only).
    pub observation: u32,
    /// The fully observed part of the state, in `0..symbols.visible` (0 when there is none).
    pub visible: u32,
}

impl Symbol {
    /// Nothing observed (and what an env without symbols gives).
    pub const NONE: Symbol = Symbol {
        observation: NO_OBSERVATION,
        visible: 0,
    };

    /// Observation `observation`, no visible part.
    pub fn observation(observation: u32) -> Self {
        Self {
            observation,
            visible: 0,
        }
    }
}

impl Default for Symbol {
    fn default() -> Self {
        Self::NONE
    }
}

/// A partially observable environment with a fixed-size policy input.
pub trait Env: Send {
    /// The environment's spec: input size, actions, discount, horizon, reward scale.
    fn spec(&self) -> &EnvSpec;

    /// Starts a new episode, drawing the initial state from `rng`.
    fn reset(&mut self, rng: &mut EnvRng);

    /// Starts a new episode from the stream of `seed` and returns that stream, to step on.
    fn reset_with_seed(&mut self, seed: u64) -> EnvRng {
        let mut rng = protocol::stream_rng(seed, &[]);
        self.reset(&mut rng);
        rng
    }

    /// Applies `action` (in `0..n_actions`) and advances the state. Calling it after the
    /// episode is done is a caller error; the result is unspecified but never a panic.
    fn step(&mut self, action: usize, rng: &mut EnvRng) -> Step;

    /// Marks in `legal` (length `n_actions`) the actions the environment's own rule allows.
    fn legal_actions(&self, legal: &mut [bool]) {
        legal.fill(true);
    }

    /// Writes the policy input (length `input_dim`) for the current state and history.
    fn write_input(&self, input: &mut [f32]);

    /// The symbol of the observation [`Env::write_input`] shows newest (after `reset`, the
    /// initial one; after each `step`, the one it emitted), as `spec().symbols` declares
    /// them. An env that declares no symbols keeps the default, [`Symbol::NONE`].
    fn symbol(&self) -> Symbol {
        Symbol::NONE
    }
}

/// Counts the steps of an episode and says when the horizon cuts it.
#[derive(Clone, Copy, Debug)]
pub struct EpisodeClock {
    horizon: Option<u32>,
    steps: u32,
}

impl EpisodeClock {
    pub fn new(horizon: Option<u32>) -> Self {
        Self { horizon, steps: 0 }
    }

    pub fn restart(&mut self) {
        self.steps = 0;
    }

    /// Counts one step; returns whether the episode is truncated by it. A terminal step is
    /// never reported as truncated.
    #[inline]
    pub fn tick(&mut self, terminated: bool) -> bool {
        self.steps += 1;
        !terminated && self.horizon.is_some_and(|h| self.steps >= h)
    }

    /// Steps taken in the current episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reset_with_seed_is_reset_on_the_seeds_stream() {
        use crate::registry::{EnvConfig, make_env};
        let mut a = make_env(&EnvConfig::new("pocman")).unwrap();
        let mut b = a.clone();
        let mut rng_a = a.reset_with_seed(5);
        let mut rng_b = protocol::stream_rng(5, &[]);
        b.reset(&mut rng_b);
        let (mut ia, mut ib) = (vec![0.0; 210], vec![0.0; 210]);
        for t in 0..50 {
            assert_eq!(a.step(t % 4, &mut rng_a), b.step(t % 4, &mut rng_b));
            a.write_input(&mut ia);
            b.write_input(&mut ib);
            assert_eq!(ia, ib);
        }
    }

    #[test]
    fn the_clock_truncates_at_the_horizon_and_never_a_terminal_step() {
        let mut clock = EpisodeClock::new(Some(3));
        assert!(!clock.tick(false));
        assert!(!clock.tick(false));
        assert!(clock.tick(false));
        clock.restart();
        clock.tick(false);
        clock.tick(false);
        assert!(!clock.tick(true));
        let mut uncapped = EpisodeClock::new(None);
        assert!((0..10_000).all(|_| !uncapped.tick(false)));
    }
}
