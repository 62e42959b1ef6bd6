//! What the density models see of a history: the policy input of a step, read back into
//! its rows (`docs/algorithms.md` Section 6.2; the encodings are `docs/environments.md`
//! Sections 1.3, 2.1, 3.9 and 4.1).
//!
//! Each history row becomes an observation code and, where the input holds it, the action
//! that led to it; a row not yet filled in the episode (all zeros) is empty. RockSample's
//! and FVRS' inputs begin with the robot's position as two one-hots, which becomes one more
//! symbol. Only the built-in envs have a known layout: a custom env's input is opaque.

use protocol::EnvSpec;

/// The layout of one env's policy input.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    /// Values before the rows: the position one-hots (`2 n`), or none.
    prefix: usize,
    /// The grid side `n` when there is a position.
    side: usize,
    pub rows: usize,
    width: usize,
    encoding: Encoding,
    /// Actions a row can name (0 when rows hold none).
    pub row_actions: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Encoding {
    /// Every value of the observation part is a bit, `+1` set and `-1` clear (Pocman's 10,
    /// FVRS' k readings); the rest of the row is the action's one-hot.
    Bits(usize),
    /// RockSample: one value, `+1` good, `-1` bad, `0` no reading.
    Reading,
}

/// One row of a history, decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Row {
    pub filled: bool,
    /// The observation's code in `0..Layout::obs_codes()`.
    pub obs: u32,
    /// The action that led to it, `row_actions` for none (the reset row, or rows without
    /// actions).
    pub action: u32,
}

fn number(part: Option<&str>, id: &str) -> Result<usize, String> {
    part.and_then(|p| p.parse().ok())
        .ok_or_else(|| format!("env `{id}`: not an id whose input layout is known"))
}

impl Layout {
    /// The layout of `spec`'s input, for the built-in env ids.
    pub fn of(spec: &EnvSpec) -> Result<Self, String> {
        let id = spec.id.as_str();
        let mut parts = id.split('-');
        let family = parts.next().unwrap_or("");
        let layout = match family {
            "pocman" => Self {
                prefix: 0,
                side: 0,
                rows: spec.input_dim / 14,
                width: 14,
                encoding: Encoding::Bits(10),
                row_actions: 4,
            },
            "rocksample" => {
                let (n, k) = (number(parts.next(), id)?, number(parts.next(), id)?);
                let width = 1 + 5 + k;
                Self {
                    prefix: 2 * n,
                    side: n,
                    rows: spec.input_dim.saturating_sub(2 * n) / width,
                    width,
                    encoding: Encoding::Reading,
                    row_actions: 5 + k,
                }
            }
            "fvrs" => {
                let (n, k) = (number(parts.next(), id)?, number(parts.next(), id)?);
                Self {
                    prefix: 2 * n,
                    side: n,
                    rows: spec.input_dim.saturating_sub(2 * n) / k.max(1),
                    width: k,
                    encoding: Encoding::Bits(k),
                    row_actions: 0,
                }
            }
            _ => {
                return Err(format!(
                    "env `{id}`: exploration reads the history from the input, and only the \
                     built-in envs' input layouts are known"
                ));
            }
        };
        if layout.rows == 0 || layout.prefix + layout.rows * layout.width != spec.input_dim {
            return Err(format!(
                "env `{id}`: an input of {} values does not fit its layout",
                spec.input_dim
            ));
        }
        if layout.obs_bits() > 16 {
            return Err(format!(
                "env `{id}`: {} observation bits are more than exploration models",
                layout.obs_bits()
            ));
        }
        Ok(layout)
    }

    /// Bits of an observation (RockSample's reading is two: informative, good).
    pub fn obs_bits(&self) -> usize {
        match self.encoding {
            Encoding::Bits(k) => k,
            Encoding::Reading => 2,
        }
    }

    /// Distinct observation codes.
    pub fn obs_codes(&self) -> u32 {
        match self.encoding {
            Encoding::Bits(k) => 1 << k,
            Encoding::Reading => 3,
        }
    }

    /// Positions on the grid (0 without one).
    pub fn positions(&self) -> u32 {
        (self.side * self.side) as u32
    }

    /// The position symbol `x n + y`, if the input has one.
    pub fn position(&self, input: &[f32]) -> Option<u32> {
        if self.side == 0 {
            return None;
        }
        let hot = |part: &[f32]| part.iter().position(|&v| v > 0.5).unwrap_or(0);
        let (x, y) = (
            hot(&input[..self.side]),
            hot(&input[self.side..self.prefix]),
        );
        Some((x * self.side + y) as u32)
    }

    /// Row `r` (0 the newest) of `input`.
    pub fn row(&self, input: &[f32], r: usize) -> Row {
        let start = self.prefix + r * self.width;
        let values = &input[start..start + self.width];
        let filled = values.iter().any(|&v| v != 0.0);
        let (obs, action_part) = match self.encoding {
            Encoding::Bits(k) => {
                let code = values[..k]
                    .iter()
                    .enumerate()
                    .fold(0u32, |c, (i, &v)| c | (u32::from(v > 0.0) << i));
                (code, &values[k..])
            }
            Encoding::Reading => {
                let code = match values[0] {
                    v if v > 0.0 => 2,
                    v if v < 0.0 => 1,
                    _ => 0,
                };
                (code, &values[1..])
            }
        };
        let action = action_part
            .iter()
            .position(|&v| v > 0.5)
            .map_or(self.row_actions as u32, |a| a as u32);
        Row {
            filled,
            obs,
            action,
        }
    }

    /// Bit `j` of an observation code, in the bits [`Layout::obs_bits`] counts (RockSample:
    /// bit 0 "a reading", bit 1 "good").
    pub fn bit(&self, obs: u32, j: usize) -> u32 {
        match self.encoding {
            Encoding::Bits(_) => (obs >> j) & 1,
            Encoding::Reading => match j {
                0 => u32::from(obs != 0),
                _ => u32::from(obs == 2),
            },
        }
    }
}
