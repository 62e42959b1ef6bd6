//! The T-maze (Bakker 2002), a memory POMDP: the agent starts at the foot of a corridor and
//! sees, there only, a sign saying whether the goal is up or down; it walks the corridor,
//! seeing nothing but "corridor", to a junction where it must turn the way the sign said.
//! A policy that forgets the sign scores half of the turns.
//!
//! The whole contract with COPS is the [`Env`] impl: a spec, `reset` and `step` drawing only
//! from the stream they are given, the policy input, and (for the exploration bonus) the
//! symbol of each observation.

use actor::env::{Env, EnvRng, EpisodeClock, Step, Symbol};
use protocol::{Draw, EnvSpec, SymbolSpec};

/// Corridor cells between the sign and the junction.
pub const CORRIDOR: usize = 4;
/// Observations the input shows, newest first: enough to still see the sign at the
/// junction when the agent walked straight there.
pub const WINDOW: usize = CORRIDOR + 2;

/// The actions.
pub const FORWARD: usize = 0;
pub const BACK: usize = 1;
pub const UP: usize = 2;
pub const DOWN: usize = 3;

/// The observations: the sign (goal up, goal down), the corridor, the junction.
pub const SIGN_UP: u32 = 0;
pub const SIGN_DOWN: u32 = 1;
pub const IN_CORRIDOR: u32 = 2;
pub const AT_JUNCTION: u32 = 3;
const OBSERVATIONS: usize = 4;

/// Rewards: reaching the goal, turning the wrong way, and each step (walking is not free).
pub const GOAL: f32 = 4.0;
pub const WRONG_TURN: f32 = -1.0;
pub const STEP: f32 = -0.1;

#[derive(Clone, Debug)]
pub struct TMaze {
    spec: EnvSpec,
    goal_up: bool,
    /// 0 the sign's cell, CORRIDOR + 1 the junction.
    position: usize,
    /// The observations of this episode, newest first, at most WINDOW.
    seen: Vec<u32>,
    clock: EpisodeClock,
}

impl Default for TMaze {
    fn default() -> Self {
        Self::new()
    }
}

impl TMaze {
    pub fn new() -> Self {
        let spec = EnvSpec {
            id: "custom:tmaze".into(),
            input_dim: WINDOW * OBSERVATIONS,
            n_actions: 4,
            discount: 0.95,
            horizon: Some(30),
            reward_scale: 1.0,
            options: String::new(),
            symbols: SymbolSpec {
                observations: OBSERVATIONS as u32,
                visible: 0,
                window: WINDOW as u32,
                actions_shown: false,
            },
        };
        Self {
            clock: EpisodeClock::new(spec.horizon),
            spec,
            goal_up: false,
            position: 0,
            seen: Vec::new(),
        }
    }

    /// Where the agent is: 0 the sign, `CORRIDOR + 1` the junction.
    pub fn position(&self) -> usize {
        self.position
    }

    pub fn goal_up(&self) -> bool {
        self.goal_up
    }

    fn observation(&self) -> u32 {
        match self.position {
            0 if self.goal_up => SIGN_UP,
            0 => SIGN_DOWN,
            p if p == CORRIDOR + 1 => AT_JUNCTION,
            _ => IN_CORRIDOR,
        }
    }

    fn observe(&mut self) {
        self.seen.insert(0, self.observation());
        self.seen.truncate(WINDOW);
    }
}

impl Env for TMaze {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut EnvRng) {
        self.goal_up = rng.below(2) == 0;
        self.position = 0;
        self.seen.clear();
        self.clock.restart();
        self.observe();
    }

    fn step(&mut self, action: usize, _rng: &mut EnvRng) -> Step {
        let junction = CORRIDOR + 1;
        let (reward, terminated) = match action {
            FORWARD => {
                self.position = (self.position + 1).min(junction);
                (STEP, false)
            }
            BACK => {
                self.position = self.position.saturating_sub(1);
                (STEP, false)
            }
            // Turning anywhere but at the junction bumps into a wall.
            UP | DOWN if self.position != junction => (STEP, false),
            turn => {
                let right = (turn == UP) == self.goal_up;
                (if right { GOAL } else { WRONG_TURN }, true)
            }
        };
        self.observe();
        Step {
            reward,
            terminated,
            truncated: self.clock.tick(terminated),
        }
    }

    fn write_input(&self, input: &mut [f32]) {
        input.fill(0.0);
        for (row, &o) in input.chunks_exact_mut(OBSERVATIONS).zip(&self.seen) {
            row[o as usize] = 1.0;
        }
    }

    fn symbol(&self) -> Symbol {
        Symbol::observation(self.observation())
    }
}
