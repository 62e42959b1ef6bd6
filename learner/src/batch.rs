//! An iteration's batch: the slot batches joined in slot order, returns, and the rollout
//! statistics (docs/algorithms.md Section 2; docs/design.md Section 4).

use protocol::SlotBatchView;

/// The steps an update sees, whole episodes only.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IterationBatch {
    pub input_dim: usize,
    pub n_actions: usize,
    /// `n x input_dim`.
    pub inputs: Vec<f32>,
    pub actions: Vec<u32>,
    pub rewards: Vec<f64>,
    pub behaviour_probs: Vec<f32>,
    /// Each episode's steps, in order: `episodes[e]..episodes[e + 1]` (last ends at n).
    pub episode_starts: Vec<usize>,
    /// Whether each episode ended in a terminal state (rather than being truncated).
    pub terminated: Vec<bool>,
    /// Each step's observation symbol and visible symbol (`protocol::SymbolSpec`).
    pub observations: Vec<u32>,
    pub visible: Vec<u32>,
}

impl IterationBatch {
    /// Joins `slots` (in slot order). With `truncate_to` set, keeps whole episodes in order
    /// until at least that many steps are in, and drops the rest.
    pub fn assemble(slots: &[SlotBatchView<'_>], truncate_to: Option<usize>) -> Self {
        let first = slots.first().expect("at least one slot");
        let mut out = Self {
            input_dim: first.input_dim,
            n_actions: first.n_actions,
            ..Self::default()
        };
        let d = first.input_dim;
        'slots: for slot in slots {
            for e in 0..slot.n_episodes() {
                if truncate_to.is_some_and(|limit| out.len() >= limit) {
                    break 'slots;
                }
                let range = slot.episode(e);
                out.episode_starts.push(out.len());
                out.inputs
                    .extend_from_slice(&slot.inputs[range.start * d..range.end * d]);
                out.actions.extend_from_slice(&slot.actions[range.clone()]);
                out.rewards
                    .extend(slot.rewards[range.clone()].iter().map(|&r| f64::from(r)));
                out.behaviour_probs
                    .extend_from_slice(&slot.behaviour_probs[range.clone()]);
                out.observations
                    .extend_from_slice(&slot.observations[range.clone()]);
                out.visible.extend_from_slice(&slot.visible[range.clone()]);
                out.terminated.push(slot.terminated[range.end - 1] != 0);
            }
        }
        out
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    pub fn n_episodes(&self) -> usize {
        self.episode_starts.len()
    }

    /// The step range of episode `e`.
    pub fn episode(&self, e: usize) -> std::ops::Range<usize> {
        let end = self
            .episode_starts
            .get(e + 1)
            .copied()
            .unwrap_or(self.len());
        self.episode_starts[e]..end
    }

    /// The index of every step within its episode.
    pub fn step_in_episode(&self) -> Vec<usize> {
        let mut t = vec![0; self.len()];
        for e in 0..self.n_episodes() {
            for (k, i) in self.episode(e).enumerate() {
                t[i] = k;
            }
        }
        t
    }

    /// Monte-Carlo returns `Qhat_t = sum_{h >= t} gamma^(h-t) r_h` within each episode, no
    /// bootstrap (rllab's `discount_cumsum`), of `rewards` (one per step).
    pub fn discounted_returns(&self, rewards: &[f64], discount: f64) -> Vec<f64> {
        let mut q = vec![0.0; self.len()];
        for e in 0..self.n_episodes() {
            let mut acc = 0.0;
            for i in self.episode(e).rev() {
                acc = rewards[i] + discount * acc;
                q[i] = acc;
            }
        }
        q
    }

    /// GAE (Schulman et al. 2016): `A_t = sum_k (gamma lambda)^k delta_{t+k}` within each
    /// episode, `delta_t = r_t + gamma V_{t+1} - V_t`, with `V` after an episode's last step
    /// 0 whether it terminated or was cut (the returns do not bootstrap either).
    pub fn gae(&self, rewards: &[f64], values: &[f64], discount: f64, lambda: f64) -> Vec<f64> {
        let mut advantages = vec![0.0; self.len()];
        for e in 0..self.n_episodes() {
            let steps = self.episode(e);
            let (mut acc, mut next) = (0.0, 0.0);
            for i in steps.rev() {
                let delta = rewards[i] + discount * next - values[i];
                acc = delta + discount * lambda * acc;
                advantages[i] = acc;
                next = values[i];
            }
        }
        advantages
    }

    /// `sum_{h >= t} gamma^h r_h` within each episode (h and t counted from the episode's
    /// start): the thesis' eq. 2.22 read literally, [`Self::discounted_returns`] times
    /// `gamma^t`. Summed as written, not as that product: the two round differently, and
    /// `results/discount-from` was made with this sum (the product's runs part from row 63).
    pub fn returns_discounted_from_start(&self, rewards: &[f64], discount: f64) -> Vec<f64> {
        let mut q = vec![0.0; self.len()];
        for e in 0..self.n_episodes() {
            let steps = self.episode(e);
            let mut acc = 0.0;
            let first = steps.start;
            let weights: Vec<f64> = steps
                .clone()
                .scan(1.0, |w, _| {
                    let now = *w;
                    *w *= discount;
                    Some(now)
                })
                .collect();
            for i in steps.rev() {
                acc += weights[i - first] * rewards[i];
                q[i] = acc;
            }
        }
        q
    }

    /// Mean undiscounted return, mean discounted return and mean length over the episodes.
    pub fn rollout_stats(&self, discount: f64) -> RolloutStats {
        let q = self.discounted_returns(&self.rewards, discount);
        let n = self.n_episodes() as f64;
        let (mut ret, mut disc, mut len) = (0.0, 0.0, 0.0);
        for e in 0..self.n_episodes() {
            let range = self.episode(e);
            ret += self.rewards[range.clone()].iter().sum::<f64>();
            disc += q[range.start];
            len += range.len() as f64;
        }
        RolloutStats {
            return_mean: ret / n,
            disc_return_mean: disc / n,
            ep_len_mean: len / n,
            episodes: self.n_episodes(),
        }
    }
}

/// The `rollout/*` metrics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RolloutStats {
    pub return_mean: f64,
    pub disc_return_mean: f64,
    pub ep_len_mean: f64,
    pub episodes: usize,
}

/// `A <- (A - mean) / (std + 1e-8)` with the population std (rllab's `center_advantages`).
pub fn center(advantages: &mut [f64]) {
    let n = advantages.len() as f64;
    let mean = advantages.iter().sum::<f64>() / n;
    let var = advantages
        .iter()
        .map(|a| (a - mean) * (a - mean))
        .sum::<f64>()
        / n;
    let scale = 1.0 / (var.sqrt() + 1e-8);
    for a in advantages.iter_mut() {
        *a = (*a - mean) * scale;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{BatchMeta, SlotBatch};

    fn slot(slot: u32, lengths: &[usize]) -> SlotBatch {
        let n: usize = lengths.iter().sum();
        let mut b = SlotBatch {
            meta: BatchMeta {
                slot,
                ..BatchMeta::default()
            },
            input_dim: 1,
            n_actions: 2,
            inputs: (0..n).map(|i| i as f32).collect(),
            actions: vec![0; n],
            rewards: vec![1.0; n],
            terminated: vec![0; n],
            truncated: vec![0; n],
            behaviour_probs: vec![0.5; n],
            episode_starts: Vec::new(),
            observations: vec![protocol::NO_OBSERVATION; n],
            visible: vec![0; n],
        };
        let mut start = 0;
        for &len in lengths {
            b.episode_starts.push(start as u32);
            start += len;
            b.terminated[start - 1] = 1;
        }
        b
    }

    #[test]
    fn assembly_keeps_whole_episodes_in_slot_order_up_to_the_step_count() {
        let (a, b) = (slot(0, &[3, 4]), slot(1, &[2, 5]));
        let views = [a.view(), b.view()];
        let all = IterationBatch::assemble(&views, None);
        assert_eq!(all.len(), 14);
        assert_eq!(all.episode_starts, [0, 3, 7, 9]);
        // At least 8 steps: the first three episodes (9 steps); the fourth is dropped whole.
        let cut = IterationBatch::assemble(&views, Some(8));
        assert_eq!(cut.len(), 9);
        assert_eq!(cut.n_episodes(), 3);
        assert_eq!(cut.inputs[7..], [0.0, 1.0]);
    }

    #[test]
    fn returns_are_discounted_within_episodes_only() {
        let b = slot(0, &[3, 2]);
        let batch = IterationBatch::assemble(&[b.view()], None);
        let q = batch.discounted_returns(&batch.rewards, 0.5);
        assert_eq!(q, [1.75, 1.5, 1.0, 1.5, 1.0]);
        let stats = batch.rollout_stats(0.5);
        assert_eq!(stats.return_mean, 2.5);
        assert_eq!(stats.disc_return_mean, (1.75 + 1.5) / 2.0);
        assert_eq!(stats.ep_len_mean, 2.5);
        assert_eq!(batch.step_in_episode(), [0, 1, 2, 0, 1]);
        // The thesis' literal gamma^h: each episode's clock starts again at its first step.
        let from_start = batch.returns_discounted_from_start(&batch.rewards, 0.5);
        assert_eq!(from_start, [1.75, 0.75, 0.25, 1.5, 0.5]);
    }

    #[test]
    fn gae_is_the_returns_minus_the_values_at_lambda_1_and_the_td_error_at_0() {
        let b = slot(0, &[3, 2]);
        let batch = IterationBatch::assemble(&[b.view()], None);
        let rewards = [1.0, -2.0, 4.0, 0.5, 3.0];
        let values = [0.3, -1.0, 2.0, 0.7, 1.5];
        let gamma = 0.9;
        let q = batch.discounted_returns(&rewards, gamma);
        for (a, (q, v)) in batch
            .gae(&rewards, &values, gamma, 1.0)
            .iter()
            .zip(q.iter().zip(&values))
        {
            assert!((a - (q - v)).abs() < 1e-12, "{a} vs {}", q - v);
        }
        // lambda 0: one-step TD errors, and no bootstrap past an episode's last step.
        let td = batch.gae(&rewards, &values, gamma, 0.0);
        let expected = [
            1.0 - gamma - 0.3,
            -2.0 + gamma * 2.0 + 1.0,
            4.0 - 2.0,
            0.5 + gamma * 1.5 - 0.7,
            3.0 - 1.5,
        ];
        for (a, e) in td.iter().zip(expected) {
            assert!((a - e).abs() < 1e-12, "{td:?} vs {expected:?}");
        }
        // In between: the recursion A_t = delta_t + gamma lambda A_{t+1} by hand.
        let half = batch.gae(&rewards, &values, gamma, 0.5);
        let a2 = expected[2];
        let a1 = expected[1] + gamma * 0.5 * a2;
        let a0 = expected[0] + gamma * 0.5 * a1;
        assert!((half[0] - a0).abs() < 1e-12 && (half[1] - a1).abs() < 1e-12);
        assert_eq!(half[4], expected[4]);
    }

    #[test]
    fn centring_gives_zero_mean_and_unit_std() {
        let mut a = vec![1.0, 2.0, 3.0, 10.0];
        center(&mut a);
        let mean: f64 = a.iter().sum::<f64>() / 4.0;
        let var: f64 = a.iter().map(|x| x * x).sum::<f64>() / 4.0;
        assert!(mean.abs() < 1e-12 && (var - 1.0).abs() < 1e-6);
    }
}
