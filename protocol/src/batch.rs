//! The slot batch: what one actor sends for one slot of one iteration.
//!
//! A struct of arrays, so that the wire (a shared-memory sample) and the learner read the same
//! layout without any encoding: `n_steps` rows of inputs, actions, rewards, flags and
//! behaviour probabilities, observation symbols, plus the index of every episode's first
//! step. Episodes are whole:
//! each one ends with exactly one `terminated` or `truncated` step, at its last row.
//! [`SlotBatch`] owns its arrays; [`SlotBatchView`] borrows them (from a `SlotBatch` or, later,
//! straight from shared memory) and checks them.

/// Who sent a batch and for what.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BatchMeta {
    pub actor_id: u32,
    pub policy_version: u64,
    pub iteration: u64,
    pub slot: u32,
}

/// A slot's steps, owned.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SlotBatch {
    pub meta: BatchMeta,
    pub input_dim: usize,
    pub n_actions: usize,
    /// `n_steps x input_dim`, row-major.
    pub inputs: Vec<f32>,
    pub actions: Vec<u32>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<u8>,
    pub truncated: Vec<u8>,
    /// The behaviour policy's probability of the action taken.
    pub behaviour_probs: Vec<f32>,
    /// Index of each episode's first step, ascending, starting at 0.
    pub episode_starts: Vec<u32>,
    /// The symbol of the observation each step's input shows newest
    /// ([`crate::NO_OBSERVATION`] for none; every step's when the spec declares no symbols).
    pub observations: Vec<u32>,
    /// The value of the env's fully observed part at each step (0 when it has none).
    pub visible: Vec<u32>,
}

/// A slot's steps, borrowed.
#[derive(Clone, Copy, Debug)]
pub struct SlotBatchView<'a> {
    pub meta: BatchMeta,
    pub input_dim: usize,
    pub n_actions: usize,
    pub inputs: &'a [f32],
    pub actions: &'a [u32],
    pub rewards: &'a [f32],
    pub terminated: &'a [u8],
    pub truncated: &'a [u8],
    pub behaviour_probs: &'a [f32],
    pub episode_starts: &'a [u32],
    pub observations: &'a [u32],
    pub visible: &'a [u32],
}

/// What is wrong with a batch's content (its header is checked by the transport).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BatchError {
    #[error("batch arrays do not add up: {0}")]
    Lengths(String),
    #[error("step {step}: action {action} out of range (n_actions {n_actions})")]
    ActionOutOfRange {
        step: usize,
        action: u32,
        n_actions: usize,
    },
    #[error("step {step}: non-finite {what}")]
    NonFinite { step: usize, what: &'static str },
    #[error("episodes malformed: {0}")]
    Episodes(String),
    #[error("step {step}: {what}")]
    Symbol { step: usize, what: String },
}

impl SlotBatch {
    /// An empty batch for `meta` with room for `steps` steps.
    pub fn with_capacity(
        meta: BatchMeta,
        input_dim: usize,
        n_actions: usize,
        steps: usize,
    ) -> Self {
        Self {
            meta,
            input_dim,
            n_actions,
            inputs: Vec::with_capacity(steps * input_dim),
            actions: Vec::with_capacity(steps),
            rewards: Vec::with_capacity(steps),
            terminated: Vec::with_capacity(steps),
            truncated: Vec::with_capacity(steps),
            behaviour_probs: Vec::with_capacity(steps),
            episode_starts: Vec::new(),
            observations: Vec::with_capacity(steps),
            visible: Vec::with_capacity(steps),
        }
    }

    pub fn n_steps(&self) -> usize {
        self.actions.len()
    }

    pub fn view(&self) -> SlotBatchView<'_> {
        SlotBatchView {
            meta: self.meta,
            input_dim: self.input_dim,
            n_actions: self.n_actions,
            inputs: &self.inputs,
            actions: &self.actions,
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            behaviour_probs: &self.behaviour_probs,
            episode_starts: &self.episode_starts,
            observations: &self.observations,
            visible: &self.visible,
        }
    }
}

impl<'a> SlotBatchView<'a> {
    pub fn n_steps(&self) -> usize {
        self.actions.len()
    }

    pub fn n_episodes(&self) -> usize {
        self.episode_starts.len()
    }

    /// The step range of episode `e`.
    pub fn episode(&self, e: usize) -> std::ops::Range<usize> {
        let start = self.episode_starts[e] as usize;
        let end = self
            .episode_starts
            .get(e + 1)
            .map_or(self.n_steps(), |&s| s as usize);
        start..end
    }

    pub fn to_owned(&self) -> SlotBatch {
        SlotBatch {
            meta: self.meta,
            input_dim: self.input_dim,
            n_actions: self.n_actions,
            inputs: self.inputs.to_vec(),
            actions: self.actions.to_vec(),
            rewards: self.rewards.to_vec(),
            terminated: self.terminated.to_vec(),
            truncated: self.truncated.to_vec(),
            behaviour_probs: self.behaviour_probs.to_vec(),
            episode_starts: self.episode_starts.to_vec(),
            observations: self.observations.to_vec(),
            visible: self.visible.to_vec(),
        }
    }

    /// Checks lengths, ranges, finiteness and episode structure; nothing from a batch that
    /// fails may reach an update.
    pub fn validate(&self) -> Result<(), BatchError> {
        let n = self.n_steps();
        let lengths = [
            ("rewards", self.rewards.len()),
            ("terminated", self.terminated.len()),
            ("truncated", self.truncated.len()),
            ("behaviour_probs", self.behaviour_probs.len()),
            ("observations", self.observations.len()),
            ("visible", self.visible.len()),
        ];
        for (name, len) in lengths {
            if len != n {
                return Err(BatchError::Lengths(format!(
                    "{name} has {len} entries, actions {n}"
                )));
            }
        }
        if self.inputs.len() != n * self.input_dim {
            return Err(BatchError::Lengths(format!(
                "inputs has {} values, expected {n} x {}",
                self.inputs.len(),
                self.input_dim
            )));
        }
        if n == 0 {
            return Err(BatchError::Lengths("no steps".into()));
        }
        for (step, &action) in self.actions.iter().enumerate() {
            if action as usize >= self.n_actions {
                return Err(BatchError::ActionOutOfRange {
                    step,
                    action,
                    n_actions: self.n_actions,
                });
            }
        }
        if let Some(step) = self.rewards.iter().position(|r| !r.is_finite()) {
            return Err(BatchError::NonFinite {
                step,
                what: "reward",
            });
        }
        if let Some(i) = self.inputs.iter().position(|v| !v.is_finite()) {
            return Err(BatchError::NonFinite {
                step: i / self.input_dim,
                what: "input",
            });
        }
        if let Some(step) = self
            .behaviour_probs
            .iter()
            .position(|p| !(p.is_finite() && *p > 0.0 && *p <= 1.0))
        {
            return Err(BatchError::NonFinite {
                step,
                what: "behaviour probability (must be in (0, 1])",
            });
        }
        if self.episode_starts.first() != Some(&0) {
            return Err(BatchError::Episodes(
                "the first episode must start at step 0".into(),
            ));
        }
        if self.episode_starts.windows(2).any(|w| w[0] >= w[1])
            || self.episode_starts.last().is_some_and(|&s| s as usize >= n)
        {
            return Err(BatchError::Episodes(
                "episode starts must ascend within the batch".into(),
            ));
        }
        for e in 0..self.n_episodes() {
            let range = self.episode(e);
            let last = range.end - 1;
            for t in range {
                let ends = self.terminated[t] != 0 || self.truncated[t] != 0;
                if self.terminated[t] > 1 || self.truncated[t] > 1 {
                    return Err(BatchError::Episodes(format!(
                        "step {t}: flags must be 0 or 1"
                    )));
                }
                if ends != (t == last) {
                    return Err(BatchError::Episodes(format!(
                        "episode {e} must end exactly at its last step {last} (step {t})"
                    )));
                }
                if self.terminated[t] != 0 && self.truncated[t] != 0 {
                    return Err(BatchError::Episodes(format!(
                        "step {t} is both terminated and truncated"
                    )));
                }
            }
        }
        Ok(())
    }

    /// Checks every step's symbols against the spec's declaration (after
    /// [`SlotBatchView::validate`], which makes the episodes well formed).
    pub fn validate_symbols(&self, symbols: &crate::SymbolSpec) -> Result<(), BatchError> {
        let mut next_start = 0;
        let mut e = 0;
        for step in 0..self.n_steps() {
            let first = step == next_start;
            if first {
                e += 1;
                next_start = self
                    .episode_starts
                    .get(e)
                    .map_or(usize::MAX, |&s| s as usize);
            }
            if let Some(what) =
                symbols.check_step(self.observations[step], self.visible[step], first)
            {
                return Err(BatchError::Symbol { step, what });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two episodes: 3 steps ending terminated, 2 steps ending truncated.
    fn good() -> SlotBatch {
        SlotBatch {
            meta: BatchMeta::default(),
            input_dim: 2,
            n_actions: 3,
            inputs: vec![0.0, 1.0, -1.0, 0.0, 1.0, 1.0, 0.0, 0.0, -1.0, -1.0],
            actions: vec![0, 1, 2, 1, 0],
            rewards: vec![-1.0, -1.0, 10.0, 0.0, 0.0],
            terminated: vec![0, 0, 1, 0, 0],
            truncated: vec![0, 0, 0, 0, 1],
            behaviour_probs: vec![0.3, 0.3, 0.4, 0.5, 1.0],
            episode_starts: vec![0, 3],
            observations: vec![crate::NO_OBSERVATION, 1, 0, 1, 1],
            visible: vec![0; 5],
        }
    }

    #[test]
    fn a_well_formed_batch_passes_and_splits_into_episodes() {
        let b = good();
        assert_eq!(b.view().validate(), Ok(()));
        assert_eq!(b.view().episode(0), 0..3);
        assert_eq!(b.view().episode(1), 3..5);
        assert_eq!(b.view().to_owned(), b);
    }

    #[test]
    fn each_kind_of_damage_is_caught() {
        type Damage = fn(&mut SlotBatch);
        let damage: Vec<(&str, Damage)> = vec![
            ("Lengths", |b| {
                b.rewards.pop();
            }),
            ("Lengths", |b| {
                b.inputs.push(0.0);
            }),
            ("ActionOutOfRange", |b| b.actions[1] = 3),
            ("NonFinite", |b| b.rewards[0] = f32::NAN),
            ("NonFinite", |b| b.inputs[3] = f32::INFINITY),
            ("NonFinite", |b| b.behaviour_probs[2] = 0.0),
            ("Episodes", |b| b.episode_starts = vec![1, 3]),
            ("Episodes", |b| b.episode_starts = vec![0, 5]),
            ("Episodes", |b| b.terminated[2] = 0),
            ("Episodes", |b| b.truncated[1] = 1),
            ("Episodes", |b| b.terminated[4] = 1),
            ("Lengths", |b| {
                b.observations.pop();
            }),
            ("Lengths", |b| {
                b.visible.push(0);
            }),
        ];
        for (kind, f) in damage {
            let mut b = good();
            f(&mut b);
            let err = b.view().validate().unwrap_err();
            assert!(format!("{err:?}").starts_with(kind), "{kind}: got {err:?}");
        }
    }

    #[test]
    fn symbols_are_checked_step_by_step_against_the_declaration() {
        let spec = crate::SymbolSpec {
            observations: 2,
            visible: 0,
            window: 1,
            actions_shown: true,
        };
        let b = good();
        assert_eq!(b.view().validate_symbols(&spec), Ok(()));
        for (step, value, want) in [
            (1, 2, "outside the alphabet"),
            (4, crate::NO_OBSERVATION, "first step"),
        ] {
            let mut bad = good();
            bad.observations[step] = value;
            let err = bad.view().validate_symbols(&spec).unwrap_err();
            assert!(
                matches!(&err, BatchError::Symbol { step: s, what } if *s == step && what.contains(want)),
                "{err:?}"
            );
        }
        // Episode 2 starts at step 3: "none" is allowed there.
        let mut second = good();
        second.observations[3] = crate::NO_OBSERVATION;
        assert_eq!(second.view().validate_symbols(&spec), Ok(()));
        // Without a declaration, only "none" and visible 0.
        assert!(
            b.view()
                .validate_symbols(&crate::SymbolSpec::default())
                .is_err()
        );
    }
}
