//! What the density models see of a history: the window of observation rows the env's spec
//! declares (`protocol::SymbolSpec`), rebuilt from the batch's observation symbols and
//! actions (`docs/algorithms.md` Section 6.2). Nothing here reads the policy input or knows
//! any env: a custom env that declares its symbols is modelled like a built-in one.
//!
//! Row `r` (0 the newest) of step `t` of an episode is the observation of step `t - r` and,
//! when the env's input shows actions, the action of step `t - r - 1` that led to it (none
//! for the episode's first observation). A row before the episode's start, or one whose
//! step observed nothing (an env that observes nothing at reset), is empty. This is what the
//! built-in envs' inputs hold row by row, so the models see what they saw when they read
//! the input itself (protocol version 3).

use protocol::{EnvSpec, NO_OBSERVATION};

use crate::batch::IterationBatch;

/// The window of history rows an env's spec declares.
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    pub rows: usize,
    observations: u32,
    /// Actions a row can name (0 when the input shows none).
    pub row_actions: usize,
    /// Values of the env's fully observed part (0 without one).
    visible: u32,
}

/// One row of a history.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Row {
    pub filled: bool,
    /// The observation's symbol, in `0..Window::obs_codes()`.
    pub obs: u32,
    /// The action that led to it, `row_actions` for none (the episode's first row, or rows
    /// of an input that shows no actions).
    pub action: u32,
}

impl Window {
    /// The window `spec` declares; an error naming the env when it declares no symbols.
    pub fn of(spec: &EnvSpec) -> Result<Self, String> {
        let s = spec.symbols;
        if !s.declared() {
            return Err(format!(
                "[exploration] model: env `{}` declares no observation symbols (its spec's \
                 `symbols`), so there is no history to model; declare them, or set model = \
                 \"none\"",
                spec.id
            ));
        }
        Ok(Self {
            rows: s.window as usize,
            observations: s.observations,
            row_actions: if s.actions_shown { spec.n_actions } else { 0 },
            visible: s.visible,
        })
    }

    /// Bits of an observation symbol: enough to write the alphabet's largest (at least 1).
    pub fn obs_bits(&self) -> usize {
        (u32::BITS - (self.observations - 1).leading_zeros()).max(1) as usize
    }

    /// Distinct observation symbols.
    pub fn obs_codes(&self) -> u32 {
        self.observations
    }

    /// Values of the fully observed part (0 without one).
    pub fn positions(&self) -> u32 {
        self.visible
    }

    /// Bit `j` of an observation symbol.
    pub fn bit(&self, obs: u32, j: usize) -> u32 {
        (obs >> j) & 1
    }

    /// Every step's rows, newest first, in the batch's order.
    pub fn rows_of(&self, batch: &IterationBatch) -> Vec<Vec<Row>> {
        let empty = Row {
            filled: false,
            obs: 0,
            action: self.row_actions as u32,
        };
        let mut out = Vec::with_capacity(batch.len());
        for e in 0..batch.n_episodes() {
            let steps = batch.episode(e);
            let first = steps.start;
            for t in steps {
                out.push(
                    (0..self.rows)
                        .map(|r| {
                            let Some(at) = t.checked_sub(r).filter(|&at| at >= first) else {
                                return empty;
                            };
                            let obs = batch.observations[at];
                            if obs == NO_OBSERVATION {
                                return empty;
                            }
                            let action = if self.row_actions > 0 && at > first {
                                batch.actions[at - 1]
                            } else {
                                self.row_actions as u32
                            };
                            Row {
                                filled: true,
                                obs,
                                action,
                            }
                        })
                        .collect(),
                );
            }
        }
        out
    }
}
