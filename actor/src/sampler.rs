//! Sampling one slot of an iteration (docs/design.md Section 4).
//!
//! Slot j of iteration K steps `copies` environment copies in lockstep; copy c draws its
//! dynamics from the stream at `(seed, K, j, c, 0)` and its actions from `(seed, K, j, c, 1)`,
//! and runs whole episodes until it has at least `steps_per_copy` steps, finishing the
//! episode it is in (no episode is cut or dropped for being long). The slot's episodes are
//! ordered by (copy, episode), staged per copy, and copied once into the outgoing batch.
//! Action probabilities come from the network's per-row kernel, so a copy's trajectory does
//! not depend on which copies run beside it or which process runs the slot.

use protocol::network::RowScratch;
use protocol::transport::{BatchShape, Evaluation, SlotBatchMut, Weights, WorkItem};
use protocol::{BatchMeta, Draw, Network, stream_rng};

use crate::env::{Env, Symbol};
use crate::rollout::{ActionChoice, episode_streams};
use crate::vec_env::{CopyStep, VecEnv};

/// Stream purposes below a copy's path.
const ENV_STREAM: u64 = 0;
const POLICY_STREAM: u64 = 1;

/// One copy's steps, waiting to be copied into the batch.
#[derive(Clone, Debug, Default)]
struct Staging {
    inputs: Vec<f32>,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    behaviour_probs: Vec<f32>,
    episode_starts: Vec<u32>,
    observations: Vec<u32>,
    visible: Vec<u32>,
}

impl Staging {
    fn clear(&mut self) {
        self.observations.clear();
        self.visible.clear();
        self.inputs.clear();
        self.actions.clear();
        self.rewards.clear();
        self.terminated.clear();
        self.truncated.clear();
        self.behaviour_probs.clear();
        self.episode_starts.clear();
    }

    fn steps(&self) -> usize {
        self.actions.len()
    }

    /// Records one step (`input` the row the action was chosen on, `symbol` its symbols),
    /// after checking what the env gave: a step the learner would refuse stops here, named.
    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        spec: &protocol::EnvSpec,
        copy: usize,
        input: &[f32],
        symbol: Symbol,
        action: usize,
        step: crate::env::Step,
        prob: f32,
    ) -> Result<(), EnvFault> {
        let first = self.episode_starts.last() == Some(&(self.steps() as u32));
        let fault = |what: String| EnvFault {
            env: spec.id.clone(),
            copy,
            episode: self.episode_starts.len() - 1,
            step: self.steps() - *self.episode_starts.last().unwrap_or(&0) as usize,
            what,
        };
        if !step.reward.is_finite() {
            return Err(fault(format!("reward {} is not finite", step.reward)));
        }
        if let Some(i) = input.iter().position(|v| !v.is_finite()) {
            return Err(fault(format!("input value {i} is {}", input[i])));
        }
        if let Some(what) = spec
            .symbols
            .check_step(symbol.observation, symbol.visible, first)
        {
            return Err(fault(what));
        }
        self.inputs.extend_from_slice(input);
        self.actions.push(action as u32);
        self.rewards.push(step.reward);
        self.terminated.push(u8::from(step.terminated));
        self.truncated.push(u8::from(step.truncated));
        self.behaviour_probs.push(prob);
        self.observations.push(symbol.observation);
        self.visible.push(symbol.visible);
        Ok(())
    }
}

/// An env gave something no batch may carry: the actor stops with this line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("env `{env}`, copy {copy}, episode {episode}, step {step}: {what}")]
pub struct EnvFault {
    pub env: String,
    pub copy: usize,
    /// The copy's episode in this slot, from 0.
    pub episode: usize,
    /// The step within that episode, from 0.
    pub step: usize,
    pub what: String,
}

/// Samples slots for one environment and one network; reuses its buffers across slots.
pub struct SlotSampler<E> {
    env: E,
    network: Network,
    params: Vec<f64>,
    policy_version: Option<u64>,
    scratch: RowScratch,
    staging: Vec<Staging>,
    meta: BatchMeta,
}

/// Draws an action from `probs` by inverting the cumulative distribution at one uniform draw.
pub fn sample_action(probs: &[f64], rng: &mut impl Draw) -> usize {
    let u = rng.unit();
    let mut cumulative = 0.0;
    for (a, p) in probs.iter().enumerate() {
        cumulative += p;
        if u < cumulative {
            return a;
        }
    }
    // Rounding can leave the total a hair below 1: the last action with any mass.
    probs.iter().rposition(|&p| p > 0.0).unwrap_or(0)
}

/// Why a weights message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    #[error(
        "weights message: {got} values, expected {n_params} parameters x {candidates} candidates"
    )]
    Length {
        got: usize,
        n_params: usize,
        candidates: usize,
    },
    #[error("weights message: value {index} is not finite")]
    NotFinite { index: usize },
}

impl<E: Env + Clone> SlotSampler<E> {
    /// `network` must take the env's input size and actions.
    pub fn new(env: E, network: Network) -> Self {
        assert_eq!(
            env.spec().input_dim,
            network.input_dim(),
            "network input size"
        );
        assert_eq!(env.spec().n_actions, network.n_actions(), "network actions");
        let scratch = network.row_scratch();
        Self {
            env,
            params: vec![0.0; network.n_params()],
            network,
            policy_version: None,
            scratch,
            staging: Vec::new(),
            meta: BatchMeta::default(),
        }
    }

    pub fn network(&self) -> &Network {
        &self.network
    }

    /// The version of the weights in use, if any.
    pub fn policy_version(&self) -> Option<u64> {
        self.policy_version
    }

    /// Adopts a weights message (f32 on the wire, evaluated in f64): one parameter vector,
    /// or a whole population of them. A message of the wrong length or with a value that
    /// is not finite is refused, and the weights held stay as they were.
    pub fn set_weights(&mut self, weights: &Weights) -> Result<(), WeightsError> {
        let candidates = weights.n_candidates.max(1) as usize;
        let expected = self.network.n_params().checked_mul(candidates);
        if expected != Some(weights.params.len()) {
            return Err(WeightsError::Length {
                got: weights.params.len(),
                n_params: self.network.n_params(),
                candidates,
            });
        }
        if let Some(i) = weights.params.iter().position(|w| !w.is_finite()) {
            return Err(WeightsError::NotFinite { index: i });
        }
        self.params.clear();
        self.params
            .extend(weights.params.iter().map(|&w| f64::from(w)));
        self.policy_version = Some(weights.policy_version);
        Ok(())
    }

    /// Candidates in the weights adopted last.
    pub fn candidates_held(&self) -> usize {
        self.params.len() / self.network.n_params().max(1)
    }

    /// Samples the slot `item` names with the current weights; then [`Self::shape`] and
    /// [`Self::write`] hand the result over. A step the env got wrong (a reward or input
    /// that is not finite, a symbol its spec does not declare) stops the slot with its
    /// [`EnvFault`]; nothing of it may be sent.
    pub fn sample(&mut self, item: &WorkItem, actor_id: u32) -> Result<(), EnvFault> {
        self.meta = BatchMeta {
            actor_id,
            policy_version: self.policy_version.unwrap_or(0),
            iteration: item.iteration,
            slot: item.slot,
        };
        if let Some((begin, end)) = item.candidates {
            return self.sample_candidates(item, begin, end);
        }
        if let Some(evaluation) = item.evaluation {
            return self.sample_episodes(item, evaluation);
        }
        self.sample_steps(item)
    }

    /// Evaluation: episodes `begin..end` of the policy, one copy each in lockstep, episode
    /// i from [`crate::rollout::episode_streams`] at `(seed, i)`, staged in episode order.
    fn sample_episodes(&mut self, item: &WorkItem, e: Evaluation) -> Result<(), EnvFault> {
        let (begin, end) = e.episodes;
        let (env_rngs, policy_rngs) = (begin..end)
            .map(|i| episode_streams(item.seed, u64::from(i)))
            .unzip();
        self.lockstep(
            env_rngs,
            policy_rngs,
            None,
            ActionChoice::greedy_if(e.greedy),
        )
    }

    /// Evolution strategies: one whole episode for each candidate `begin..end`, candidate
    /// i stepping from the streams at `(seed, iteration, i, purpose)` with its own
    /// parameters. Episodes are staged in candidate order.
    fn sample_candidates(&mut self, item: &WorkItem, begin: u32, end: u32) -> Result<(), EnvFault> {
        let p = self.network.n_params();
        let end = end.min(self.candidates_held() as u32);
        let begin = begin.min(end);
        let count = (end - begin) as usize;
        self.staging.resize_with(count, Staging::default);
        self.staging.truncate(count);
        let (d, a) = (self.network.input_dim(), self.network.n_actions());
        let mut input = vec![0.0f32; d];
        let mut probs = vec![0.0f64; a];
        let mut outcome = [CopyStep::default()];
        let spec = self.env.spec().clone();
        for (k, candidate) in (begin..end).enumerate() {
            let path = |purpose| [item.iteration, u64::from(candidate), purpose];
            let mut policy_rng = stream_rng(item.seed, &path(POLICY_STREAM));
            let mut env = VecEnv::new(
                vec![self.env.clone()],
                vec![stream_rng(item.seed, &path(ENV_STREAM))],
            );
            // One episode: the copy stops when it ends.
            env.finish_after_episode(0);
            let params = &self.params[candidate as usize * p..(candidate as usize + 1) * p];
            let s = &mut self.staging[k];
            s.clear();
            s.episode_starts.push(0);
            while env.active() > 0 {
                env.write_inputs(&mut input);
                let symbol = env.env(0).symbol();
                self.network
                    .probabilities(params, &input, &mut self.scratch, &mut probs);
                let action = sample_action(&probs, &mut policy_rng);
                env.step(&[action], &mut outcome);
                let prob = probs[action] as f32;
                s.push(&spec, k, &input, symbol, action, outcome[0].step, prob)?;
            }
        }
        Ok(())
    }

    fn sample_steps(&mut self, item: &WorkItem) -> Result<(), EnvFault> {
        let copies = item.copies.max(1) as usize;
        let quota = item.steps_per_copy.max(1) as usize;
        let path = |c: usize, purpose| [item.iteration, u64::from(item.slot), c as u64, purpose];
        let env_rngs = (0..copies)
            .map(|c| stream_rng(item.seed, &path(c, ENV_STREAM)))
            .collect();
        let policy_rngs = (0..copies)
            .map(|c| stream_rng(item.seed, &path(c, POLICY_STREAM)))
            .collect();
        self.lockstep(env_rngs, policy_rngs, Some(quota), ActionChoice::Sample)
    }

    /// Steps one copy per pair of streams in lockstep with the one policy held, staging each
    /// copy's steps: with a `quota`, whole episodes until the copy has at least that many
    /// steps; without, one episode each.
    fn lockstep(
        &mut self,
        env_rngs: Vec<protocol::StreamRng>,
        mut policy_rngs: Vec<protocol::StreamRng>,
        quota: Option<usize>,
        choice: ActionChoice,
    ) -> Result<(), EnvFault> {
        // Gradient work after population weights cannot happen in one run; be safe.
        self.params.resize(self.network.n_params(), 0.0);
        let copies = env_rngs.len();
        let mut envs = VecEnv::new(vec![self.env.clone(); copies], env_rngs);
        self.staging.resize_with(copies, Staging::default);
        self.staging.truncate(copies);
        for (c, s) in self.staging.iter_mut().enumerate() {
            s.clear();
            s.episode_starts.push(0);
            if quota.is_none() {
                envs.finish_after_episode(c);
            }
        }
        let (d, a) = (self.network.input_dim(), self.network.n_actions());
        let mut inputs = vec![0.0f32; copies * d];
        let mut probs = vec![0.0f64; a];
        let mut actions = vec![0usize; copies];
        let mut picked = vec![0.0f32; copies];
        let mut symbols = vec![Symbol::NONE; copies];
        let mut outcomes = vec![CopyStep::default(); copies];
        let spec = self.env.spec().clone();
        while envs.active() > 0 {
            envs.write_inputs(&mut inputs);
            for c in 0..copies {
                if !envs.is_active(c) {
                    continue;
                }
                symbols[c] = envs.env(c).symbol();
                let x = &inputs[c * d..(c + 1) * d];
                self.network
                    .probabilities(&self.params, x, &mut self.scratch, &mut probs);
                actions[c] = choice.pick(&probs, &mut policy_rngs[c]);
                picked[c] = probs[actions[c]] as f32;
            }
            // A copy whose quota this step reaches finishes the episode it is in: told before
            // the step, so that an episode ending on this very step is its last.
            if let Some(quota) = quota {
                for c in 0..copies {
                    if envs.is_active(c) && self.staging[c].steps() + 1 >= quota {
                        envs.finish_after_episode(c);
                    }
                }
            }
            envs.step(&actions, &mut outcomes);
            for c in 0..copies {
                let out = outcomes[c];
                if !out.stepped {
                    continue;
                }
                let s = &mut self.staging[c];
                let row = &inputs[c * d..(c + 1) * d];
                s.push(&spec, c, row, symbols[c], actions[c], out.step, picked[c])?;
                if out.episode_length.is_some() && envs.is_active(c) {
                    s.episode_starts.push(s.steps() as u32);
                }
            }
        }
        Ok(())
    }

    /// The size of the slot just sampled.
    pub fn shape(&self) -> BatchShape {
        BatchShape {
            meta: self.meta,
            input_dim: self.network.input_dim(),
            n_actions: self.network.n_actions(),
            n_steps: self.staging.iter().map(Staging::steps).sum(),
            n_episodes: self.staging.iter().map(|s| s.episode_starts.len()).sum(),
        }
    }

    /// Copies the staged steps, copy by copy, into a lent batch of [`Self::shape`].
    pub fn write(&self, out: SlotBatchMut<'_>) {
        let d = self.network.input_dim();
        let (mut step, mut episode) = (0usize, 0usize);
        for s in &self.staging {
            let n = s.steps();
            out.inputs[step * d..(step + n) * d].copy_from_slice(&s.inputs);
            out.actions[step..step + n].copy_from_slice(&s.actions);
            out.rewards[step..step + n].copy_from_slice(&s.rewards);
            out.terminated[step..step + n].copy_from_slice(&s.terminated);
            out.truncated[step..step + n].copy_from_slice(&s.truncated);
            out.behaviour_probs[step..step + n].copy_from_slice(&s.behaviour_probs);
            out.observations[step..step + n].copy_from_slice(&s.observations);
            out.visible[step..step + n].copy_from_slice(&s.visible);
            for (o, &start) in out.episode_starts[episode..]
                .iter_mut()
                .zip(&s.episode_starts)
            {
                *o = start + step as u32;
            }
            step += n;
            episode += s.episode_starts.len();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{EnvConfig, make_env};
    use protocol::transport::ActorTransport;
    use protocol::transport::in_process::InProcessLearner;
    use protocol::{NetworkConfig, SlotBatch};

    /// The inverse-CDF action after the draws `protocol/src/draw.rs` pins, pinned for other
    /// languages too (`python/tests/test_streams.py`).
    #[test]
    fn actions_after_the_pinned_draws_are_pinned() {
        let mut s = protocol::stream_rng(7, &[3, 1, 4, 1]);
        for n in [2, 3, 7, 1000, 1] {
            s.below(n);
        }
        for _ in 0..3 {
            s.unit();
        }
        for p in [0.85, 0.85, 0.5, 0.0, 1.0, 0.25] {
            s.chance(protocol::Chance::new(p));
        }
        let actions: Vec<usize> = (0..6)
            .map(|_| sample_action(&[0.2, 0.5, 0.3], &mut s))
            .collect();
        assert_eq!(actions, [2, 1, 1, 1, 2, 1]);
    }

    #[test]
    fn a_malformed_weights_message_is_refused_and_the_old_weights_stay() {
        let env = make_env(&EnvConfig::new("fvrs-5-5-full")).unwrap();
        let spec = env.spec().clone();
        let net = Network::new(&NetworkConfig::default(), spec.input_dim, spec.n_actions).unwrap();
        let n = net.n_params();
        let mut sampler = SlotSampler::new(env, net);
        let weights = |params: Vec<f32>, n_candidates| Weights {
            policy_version: 7,
            iteration: 1,
            n_candidates,
            params: params.into(),
        };
        sampler.set_weights(&weights(vec![0.1; n], 1)).unwrap();
        let short = sampler.set_weights(&weights(vec![0.1; n - 1], 1));
        assert!(
            matches!(short, Err(WeightsError::Length { .. })),
            "{short:?}"
        );
        let candidates = sampler.set_weights(&weights(vec![0.1; n], 3));
        assert!(candidates.unwrap_err().to_string().contains("3 candidates"));
        let mut nan = vec![0.1; n];
        nan[5] = f32::NAN;
        assert_eq!(
            sampler.set_weights(&weights(nan, 1)),
            Err(WeightsError::NotFinite { index: 5 })
        );
        assert_eq!(sampler.policy_version(), Some(7));
        assert_eq!(sampler.candidates_held(), 1);
    }

    fn sampled(id: &str, item: WorkItem, weights_seed: u64) -> SlotBatch {
        let env = make_env(&EnvConfig::new(id)).unwrap();
        let spec = env.spec().clone();
        let net = Network::new(&NetworkConfig::default(), spec.input_dim, spec.n_actions).unwrap();
        let params: Vec<f32> = net
            .init(&mut stream_rng(weights_seed, &[]))
            .iter()
            .map(|&p| p as f32)
            .collect();
        let mut sampler = SlotSampler::new(env, net);
        sampler
            .set_weights(&Weights {
                policy_version: 3,
                iteration: item.iteration,
                n_candidates: 1,
                params: params.into(),
            })
            .unwrap();
        sampler.sample(&item, 9).unwrap();
        let learner = InProcessLearner::new();
        let mut actor = learner.connect(9);
        let shape = sampler.shape();
        actor
            .send_batch_with(shape, &mut |out| sampler.write(out))
            .unwrap();
        let mut learner = learner;
        use protocol::transport::{LearnerEvent, LearnerTransport};
        match learner
            .next_event(std::time::Duration::from_secs(1))
            .unwrap()
        {
            Some(LearnerEvent::Batch(b)) => b,
            _ => panic!("no batch"),
        }
    }

    fn item(slot: u32, copies: u32, steps: u32) -> WorkItem {
        WorkItem {
            iteration: 5,
            policy_version: 3,
            slot,
            copies,
            steps_per_copy: steps,
            seed: 11,
            candidates: None,
            evaluation: None,
        }
    }

    #[test]
    fn a_slot_is_whole_episodes_of_every_copy_past_its_quota() {
        let b = sampled("pocman", item(2, 3, 100), 1);
        assert_eq!(b.view().validate(), Ok(()));
        assert_eq!(
            b.meta,
            BatchMeta {
                actor_id: 9,
                policy_version: 3,
                iteration: 5,
                slot: 2
            }
        );
        assert!(b.n_steps() >= 300);
        let view = b.view();
        // Each copy's last episode crosses its quota; every episode ends in a terminal or
        // truncated step.
        let ends: usize = b
            .terminated
            .iter()
            .chain(&b.truncated)
            .map(|&f| usize::from(f))
            .sum();
        assert_eq!(ends, view.n_episodes());
    }

    #[test]
    fn the_same_slot_gives_the_same_batch_and_another_slot_another() {
        let a = sampled("fvrs-5-5-noise", item(1, 2, 50), 4);
        let b = sampled("fvrs-5-5-noise", item(1, 2, 50), 4);
        assert_eq!(a, b);
        assert_ne!(
            a.actions,
            sampled("fvrs-5-5-noise", item(2, 2, 50), 4).actions
        );
    }

    #[test]
    fn a_copy_samples_the_same_steps_whatever_the_number_of_copies() {
        let one = sampled("pocman", item(0, 1, 60), 2);
        let three = sampled("pocman", item(0, 3, 60), 2);
        let n = one.n_steps();
        assert_eq!(one.actions[..], three.actions[..n]);
        assert_eq!(one.inputs[..], three.inputs[..n * 210]);
        assert_eq!(one.behaviour_probs[..], three.behaviour_probs[..n]);
    }

    #[test]
    fn recorded_probabilities_are_those_of_the_network() {
        let b = sampled("fvrs-5-7-full", item(0, 2, 40), 6);
        let net = Network::new(&NetworkConfig::default(), 17, 5).unwrap();
        let params = net.init(&mut stream_rng(6, &[]));
        let params: Vec<f64> = params.iter().map(|&p| f64::from(p as f32)).collect();
        let mut scratch = net.row_scratch();
        let mut probs = vec![0.0; 5];
        for t in 0..b.n_steps() {
            net.probabilities(
                &params,
                &b.inputs[t * 17..(t + 1) * 17],
                &mut scratch,
                &mut probs,
            );
            assert_eq!(b.behaviour_probs[t], probs[b.actions[t] as usize] as f32);
        }
    }

    #[test]
    fn action_sampling_inverts_the_distribution() {
        let mut rng = stream_rng(1, &[]);
        let probs = [0.2, 0.0, 0.5, 0.3];
        let mut counts = [0u32; 4];
        for _ in 0..40_000 {
            counts[sample_action(&probs, &mut rng)] += 1;
        }
        assert_eq!(counts[1], 0);
        for (c, p) in counts.iter().zip(probs) {
            assert!((f64::from(*c) / 40_000.0 - p).abs() < 0.01);
        }
    }
}

#[cfg(test)]
mod tests_support {
    use super::*;
    use crate::registry::{EnvConfig, make_env};
    use protocol::transport::in_process::InProcessLearner;
    use protocol::transport::{ActorTransport, LearnerEvent, LearnerTransport};
    use protocol::{NetworkConfig, SlotBatch};

    /// A sampler for `env` with the default network, holding its initial weights of `seed`
    /// times `scale` as policy version 1.
    pub fn sampler_for<E: Env + Clone>(env: E, seed: u64, scale: f64) -> SlotSampler<E> {
        let spec = env.spec().clone();
        let net = Network::new(&NetworkConfig::default(), spec.input_dim, spec.n_actions).unwrap();
        let params: Vec<f32> = net
            .init(&mut stream_rng(seed, &[]))
            .iter()
            .map(|&p| (p * scale) as f32)
            .collect();
        let mut sampler = SlotSampler::new(env, net);
        sampler
            .set_weights(&Weights {
                policy_version: 1,
                iteration: 1,
                n_candidates: 1,
                params: params.into(),
            })
            .unwrap();
        sampler
    }

    /// Samples slot 0 of iteration 1 with the initial weights of `seed` times `scale`.
    pub fn sampled_scaled(id: &str, copies: u32, steps: u32, seed: u64, scale: f64) -> SlotBatch {
        let mut sampler = sampler_for(make_env(&EnvConfig::new(id)).unwrap(), seed, scale);
        let item = WorkItem {
            iteration: 1,
            policy_version: 1,
            slot: 0,
            copies,
            steps_per_copy: steps,
            seed,
            candidates: None,
            evaluation: None,
        };
        sampler.sample(&item, 0).unwrap();
        let mut learner = InProcessLearner::new();
        let mut actor = learner.connect(0);
        actor
            .send_batch_with(sampler.shape(), &mut |out| sampler.write(out))
            .unwrap();
        match learner
            .next_event(std::time::Duration::from_secs(1))
            .unwrap()
        {
            Some(LearnerEvent::Batch(b)) => b,
            _ => panic!("no batch"),
        }
    }
}

#[cfg(test)]
mod more_tests {
    use super::tests_support::*;

    #[test]
    fn slots_are_well_formed_for_many_policies_and_environments() {
        for id in [
            "fvrs-5-5-full",
            "fvrs-5-5-noise",
            "pocman",
            "rocksample-5-5",
        ] {
            for seed in 0..6 {
                let b = sampled_scaled(id, 3, 40, seed, 1.0 + seed as f64);
                b.view()
                    .validate()
                    .unwrap_or_else(|e| panic!("{id} seed {seed}: {e}"));
            }
        }
    }
}

#[cfg(test)]
mod symbol_tests {
    use super::tests_support::*;
    use protocol::NO_OBSERVATION;

    /// The code of `bits` values, bit i set where value i is +1.
    fn code(bits: &[f32]) -> u32 {
        bits.iter()
            .enumerate()
            .fold(0, |c, (i, &v)| c | (u32::from(v > 0.0) << i))
    }

    /// Every built-in env's step symbols say what its input shows newest
    /// (docs/environments.md Sections 2.1, 3.9, 4.1), and pass the spec's check.
    #[test]
    fn each_built_in_envs_symbols_are_its_newest_input_row() {
        for id in [
            "fvrs-5-5-full",
            "fvrs-5-7-noise",
            "pocman",
            "rocksample-5-7",
        ] {
            let b = sampled_scaled(id, 2, 60, 3, 1.0);
            let spec = crate::make_env(&crate::EnvConfig::new(id)).unwrap();
            let symbols = crate::Env::spec(&spec).symbols;
            assert!(symbols.declared(), "{id}");
            b.view().validate_symbols(&symbols).unwrap();
            let d = b.input_dim;
            for t in 0..b.n_steps() {
                let x = &b.inputs[t * d..(t + 1) * d];
                let (obs, visible) = (b.observations[t], b.visible[t]);
                match id {
                    "pocman" => assert_eq!(obs, code(&x[..10]), "{id} step {t}"),
                    "rocksample-5-7" => {
                        let (cell, row) = (&x[..10], &x[10..23]);
                        let hot = |p: &[f32]| p.iter().position(|&v| v > 0.5).unwrap();
                        assert_eq!(visible as usize, hot(&cell[..5]) * 5 + hot(&cell[5..]));
                        let expected = match row[0] {
                            v if v > 0.0 => 2,
                            v if v < 0.0 => 1,
                            _ if row.iter().all(|&v| v == 0.0) => NO_OBSERVATION,
                            _ => 0,
                        };
                        assert_eq!(obs, expected, "{id} step {t}");
                    }
                    _ => {
                        let (n, k) = if id.contains("5-5") { (5, 5) } else { (5, 7) };
                        let hot = |p: &[f32]| p.iter().position(|&v| v > 0.5).unwrap();
                        assert_eq!(visible as usize, hot(&x[..n]) * n + hot(&x[n..2 * n]));
                        assert_eq!(obs, code(&x[2 * n..2 * n + k]), "{id} step {t}");
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod fault_tests {
    use super::*;
    use crate::env::{EnvRng, Step};
    use crate::registry::{AnyEnv, EnvConfig, make_env};

    /// FVRS with one thing wrong from its third step on.
    #[derive(Clone)]
    struct Broken {
        inner: AnyEnv,
        steps: usize,
        fault: &'static str,
    }

    impl Env for Broken {
        fn spec(&self) -> &protocol::EnvSpec {
            self.inner.spec()
        }
        fn reset(&mut self, rng: &mut EnvRng) {
            self.steps = 0;
            self.inner.reset(rng);
        }
        fn step(&mut self, action: usize, rng: &mut EnvRng) -> Step {
            self.steps += 1;
            let mut step = self.inner.step(action, rng);
            if self.fault == "nan" && self.steps == 3 {
                step.reward = f32::NAN;
            }
            step
        }
        fn write_input(&self, input: &mut [f32]) {
            self.inner.write_input(input);
            if self.fault == "inf" && self.steps == 2 {
                input[4] = f32::INFINITY;
            }
        }
        fn symbol(&self) -> Symbol {
            let mut s = self.inner.symbol();
            if self.fault == "symbol" && self.steps == 2 {
                s.observation = 999;
            }
            if self.fault == "visible" && self.steps == 2 {
                s.visible = 25;
            }
            s
        }
    }

    #[test]
    fn a_step_the_env_got_wrong_stops_the_slot_naming_env_step_and_fault() {
        for (fault, said) in [
            ("nan", "step 2: reward NaN is not finite"),
            ("inf", "step 2: input value 4 is inf"),
            (
                "symbol",
                "step 2: observation symbol 999 outside the alphabet 0..128",
            ),
            ("visible", "step 2: visible symbol 25 outside 0..25"),
        ] {
            let env = Broken {
                inner: make_env(&EnvConfig::new("fvrs-5-7-noise")).unwrap(),
                steps: 0,
                fault,
            };
            let mut sampler = super::tests_support::sampler_for(env, 1, 1.0);
            let item = WorkItem {
                iteration: 0,
                policy_version: 1,
                slot: 0,
                copies: 1,
                steps_per_copy: 40,
                seed: 2,
                candidates: None,
                evaluation: None,
            };
            let e = sampler.sample(&item, 0).unwrap_err().to_string();
            assert!(
                e.starts_with("env `fvrs-5-7-noise`, copy 0, episode ") && e.contains(said),
                "{fault}: {e}"
            );
        }
    }
}
