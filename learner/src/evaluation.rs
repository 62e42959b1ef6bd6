//! An evaluation round: fresh episodes of one policy run by actors over a transport, the
//! way a training iteration's slots are (leases, re-queues and checks included). What
//! `launcher eval` runs for an env only its own actor can step.
//!
//! An evaluation of many episodes runs as rounds of at most [`SLOTS_PER_ROUND`] slots of
//! [`EPISODES_PER_SLOT`] episodes (so the batches held at once stay few), round r as
//! "iteration" r. Episode i draws from the streams at `(seed, i, purpose)`: the same
//! episodes, whichever actors run them and in whatever order, and for a built-in env the
//! same as an evaluation in one process.

use std::sync::Arc;

use protocol::transport::{Evaluation, ReceivedBatch, Weights, WorkItem};
use protocol::{EnvSpec, Network, SlotBatchView};

use crate::driver::check_probabilities;
use crate::service::RoundPlan;

/// Episodes a slot of an evaluation holds, at most.
pub const EPISODES_PER_SLOT: u32 = 64;
/// Slots a round of an evaluation holds, at most.
pub const SLOTS_PER_ROUND: u32 = 32;

/// One round: the policy, its episodes and how actions are chosen.
#[derive(Clone)]
pub struct EvalRound {
    spec: EnvSpec,
    network: Network,
    params: Vec<f64>,
    weights: Arc<[f32]>,
    seed: u64,
    round: u64,
    /// The round's episodes, `first..end` of the evaluation.
    first: u32,
    end: u32,
    greedy: bool,
}

/// One evaluation episode's outcome, read from its batch.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeOutcome {
    pub undiscounted_return: f64,
    pub discounted_return: f64,
    pub length: u32,
    /// Ended in a terminal state (not cut at the horizon).
    pub terminated: bool,
}

impl EvalRound {
    /// The rounds of `episodes` episodes (at least 1) of the policy `network` at `params` on
    /// the env `spec` describes, in order. The parameters travel as f32, as in training,
    /// and are checked back in f32 too.
    pub fn rounds(
        spec: EnvSpec,
        network: Network,
        params: &[f64],
        seed: u64,
        episodes: u32,
        greedy: bool,
    ) -> Vec<Self> {
        let weights: Arc<[f32]> = params.iter().map(|&p| p as f32).collect();
        let first = Self {
            spec,
            network,
            params: weights.iter().map(|&p| f64::from(p)).collect(),
            weights,
            seed,
            round: 0,
            first: 0,
            end: 0,
            greedy,
        };
        let per_round = EPISODES_PER_SLOT * SLOTS_PER_ROUND;
        let episodes = episodes.max(1);
        (0..episodes.div_ceil(per_round))
            .map(|r| Self {
                round: u64::from(r),
                first: r * per_round,
                end: ((r + 1) * per_round).min(episodes),
                ..first.clone()
            })
            .collect()
    }

    /// The episodes of the evaluation this round holds.
    pub fn episodes(&self) -> std::ops::Range<u32> {
        self.first..self.end
    }

    fn episodes_of_slot(&self, slot: u32) -> (u32, u32) {
        let begin = (self.first + slot.saturating_mul(EPISODES_PER_SLOT)).min(self.end);
        (begin, (begin + EPISODES_PER_SLOT).min(self.end))
    }

    /// The episodes of the round's batches (in slot order), in episode order.
    pub fn outcomes<B: ReceivedBatch>(&self, batches: &[B]) -> Vec<EpisodeOutcome> {
        let mut out = Vec::with_capacity(self.episodes().len());
        for batch in batches {
            let view = batch.view();
            for e in 0..view.n_episodes() {
                let mut o = EpisodeOutcome::default();
                let mut weight = 1.0;
                let range = view.episode(e);
                o.length = range.len() as u32;
                for t in range {
                    let r = f64::from(view.rewards[t]);
                    o.undiscounted_return += r;
                    o.discounted_return += weight * r;
                    weight *= self.spec.discount;
                    o.terminated = view.terminated[t] != 0;
                }
                out.push(o);
            }
        }
        out
    }
}

impl RoundPlan for EvalRound {
    fn iteration(&self) -> u64 {
        self.round
    }
    fn policy_version(&self) -> u64 {
        0
    }
    fn weights(&self) -> Weights {
        Weights {
            policy_version: 0,
            iteration: self.round,
            n_candidates: 1,
            params: self.weights.clone(),
        }
    }
    fn slots(&self) -> usize {
        self.episodes().len().div_ceil(EPISODES_PER_SLOT as usize)
    }
    fn work_item(&self, slot: u32) -> WorkItem {
        WorkItem {
            iteration: self.round,
            policy_version: 0,
            slot,
            copies: 1,
            steps_per_copy: 1,
            seed: self.seed,
            candidates: None,
            evaluation: Some(Evaluation {
                episodes: self.episodes_of_slot(slot),
                greedy: self.greedy,
            }),
        }
    }
    fn dims(&self) -> (usize, usize) {
        (self.network.input_dim(), self.network.n_actions())
    }
    fn check_content(&self, view: &SlotBatchView<'_>) -> Result<(), String> {
        view.validate()
            .and_then(|()| view.validate_symbols(&self.spec.symbols))
            .map_err(|e| e.to_string())?;
        let (begin, end) = self.episodes_of_slot(view.meta.slot);
        if view.n_episodes() != (end - begin) as usize {
            return Err(format!(
                "{} episodes for evaluation episodes {begin}..{end}",
                view.n_episodes()
            ));
        }
        check_probabilities(
            &self.network,
            &self.params,
            view,
            0..view.n_steps(),
            self.greedy,
        )
    }
    fn seed(&self) -> u64 {
        self.seed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{NetworkConfig, SlotBatch};

    fn spec() -> EnvSpec {
        EnvSpec {
            id: "test".into(),
            input_dim: 2,
            n_actions: 3,
            discount: 0.5,
            horizon: Some(10),
            reward_scale: 1.0,
            options: String::new(),
            symbols: protocol::SymbolSpec::default(),
        }
    }

    #[test]
    fn rounds_and_slots_cover_the_episodes_once_in_order() {
        let net = Network::new(&NetworkConfig::default(), 2, 3).unwrap();
        let params = net.init(&mut protocol::stream_rng(1, &[]));
        let rounds = EvalRound::rounds(spec(), net, &params, 7, 2 * 2048 + 130, true);
        assert_eq!(rounds.len(), 3);
        let mut covered = Vec::new();
        for (r, round) in rounds.iter().enumerate() {
            assert_eq!(round.iteration(), r as u64);
            for s in 0..round.slots() as u32 {
                let item = round.work_item(s);
                assert_eq!((item.check(), item.iteration), (Ok(()), r as u64));
                let (b, e) = item.evaluation.unwrap().episodes;
                covered.extend(b..e);
            }
        }
        assert_eq!(covered, (0..2 * 2048 + 130).collect::<Vec<_>>());
        assert_eq!(rounds[2].slots(), 3);
    }

    #[test]
    fn a_batch_with_other_episodes_or_other_actions_is_refused_and_returns_are_discounted() {
        let net = Network::new(&NetworkConfig::default(), 2, 3).unwrap();
        let params = net.init(&mut protocol::stream_rng(1, &[]));
        let round = EvalRound::rounds(spec(), net.clone(), &params, 7, 2, true).remove(0);
        // Two greedy episodes of lengths 2 and 1, as an actor would send them.
        let inputs = vec![0.5f32, -1.0, 0.25, 0.0, 1.0, 1.0];
        let probs = net.forward(&round.params, &inputs);
        let greedy = |t: usize| {
            let p = &probs.probs()[t * 3..t * 3 + 3];
            (0..3).fold(0, |b, a| if p[a] > p[b] { a } else { b })
        };
        let actions: Vec<u32> = (0..3).map(|t| greedy(t) as u32).collect();
        let batch = SlotBatch {
            input_dim: 2,
            n_actions: 3,
            inputs: inputs.clone(),
            actions: actions.clone(),
            rewards: vec![1.0, 2.0, 4.0],
            terminated: vec![0, 1, 0],
            truncated: vec![0, 0, 1],
            behaviour_probs: (0..3)
                .map(|t| probs.probs()[t * 3 + actions[t] as usize] as f32)
                .collect(),
            episode_starts: vec![0, 2],
            observations: vec![protocol::NO_OBSERVATION; 3],
            visible: vec![0; 3],
            ..SlotBatch::default()
        };
        assert_eq!(round.check_content(&batch.view()), Ok(()));
        let outcomes = round.outcomes(std::slice::from_ref(&batch));
        assert_eq!(outcomes.len(), 2);
        assert_eq!(outcomes[0].undiscounted_return, 3.0);
        assert_eq!(outcomes[0].discounted_return, 1.0 + 0.5 * 2.0);
        assert!(outcomes[0].terminated && !outcomes[1].terminated);
        assert_eq!((outcomes[0].length, outcomes[1].length), (2, 1));

        let mut other = batch.clone();
        other.actions[0] = (actions[0] + 1) % 3;
        other.behaviour_probs[0] = probs.probs()[other.actions[0] as usize] as f32;
        let why = round.check_content(&other.view()).unwrap_err();
        assert!(why.contains("most probable"), "{why}");

        let mut one = batch.clone();
        one.episode_starts = vec![0];
        one.terminated = vec![0, 0, 1];
        one.truncated = vec![0, 0, 0];
        let why = round.check_content(&one.view()).unwrap_err();
        assert!(
            why.contains("1 episodes for evaluation episodes 0..2"),
            "{why}"
        );
    }
}
