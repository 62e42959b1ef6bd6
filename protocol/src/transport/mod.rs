//! How actors and the learner talk: work, weights, batches.
//!
//! The exchange is pull-based (docs/design.md Section 3): an actor asks for work, the
//! learner answers with a slot to sample (or "wait", or "shutdown"), the actor fetches the
//! weights of the version the answer names, samples, and sends the batch. A crashed or slow
//! actor needs no special case: its slot simply goes back to the queue.
//!
//! [`ActorTransport`] and [`LearnerTransport`] are the two ends. The actor writes a batch in
//! place into memory the transport lends it ([`ActorTransport::send_batch_with`]), and the
//! learner reads received batches in place ([`ReceivedBatch::view`]), so a shared-memory
//! transport needs no copy beyond the one from the actor's staging rows. [`in_process`]
//! implements both ends over channels, for the single-process mode and the tests.

use std::sync::Arc;
use std::time::Duration;

use crate::batch::{BatchMeta, SlotBatch, SlotBatchView};

/// One slot of one iteration, to be sampled with the weights of `policy_version`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WorkItem {
    pub iteration: u64,
    pub policy_version: u64,
    pub slot: u32,
    /// Environment copies stepped in lockstep.
    pub copies: u32,
    /// Each copy runs whole episodes until it has at least this many steps.
    pub steps_per_copy: u32,
    /// The run's seed; copy c draws from the streams at `(seed, iteration, slot, c)`.
    pub seed: u64,
    /// Evolution strategies: evaluate candidates `begin..end` of the population the weights
    /// message carries, one episode each from the streams at `(seed, iteration, i)`
    /// (`copies` and `steps_per_copy` are then unused).
    pub candidates: Option<(u32, u32)>,
    /// Evaluation: run episodes of the one policy the weights carry (`copies` and
    /// `steps_per_copy` are then unused).
    pub evaluation: Option<Evaluation>,
}

/// Evaluation work: episodes `begin..end`, episode i drawing from the streams at
/// `(seed, i, purpose)` (the env's at purpose 0, the policy's at 1) with the policy's
/// actions sampled, or its most probable ones when `greedy`. The same episodes, whoever
/// runs them: what `launcher eval` reports for a built-in env in its own process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Evaluation {
    pub episodes: (u32, u32),
    pub greedy: bool,
}

/// The most episodes one evaluation work item may ask for.
pub const MAX_EVAL_EPISODES: u32 = 4096;

/// The most environment copies one slot may step ([`WorkItem::copies`]).
pub const MAX_COPIES: u32 = 4096;
/// The most steps one slot may ask for (`copies x steps_per_copy`): a bound on the memory a
/// work item can make an actor allocate.
pub const MAX_SLOT_STEPS: u64 = 1 << 24;

impl WorkItem {
    /// What is wrong with the item, if anything: an actor refuses a work item it could not
    /// sample (no copies, no steps, a slot larger than [`MAX_SLOT_STEPS`], an empty or
    /// reversed candidate range) instead of allocating whatever it says.
    pub fn check(&self) -> Result<(), String> {
        if let Some(Evaluation {
            episodes: (begin, end),
            ..
        }) = self.evaluation
        {
            if self.candidates.is_some() {
                return Err("candidates and evaluation episodes in one work item".into());
            }
            if begin >= end || end - begin > MAX_EVAL_EPISODES {
                return Err(format!(
                    "episodes {begin}..{end} not 1..={MAX_EVAL_EPISODES} episodes"
                ));
            }
            return Ok(());
        }
        if let Some((begin, end)) = self.candidates {
            if begin >= end {
                return Err(format!("candidates {begin}..{end} are empty"));
            }
            return Ok(());
        }
        if self.copies == 0 || self.copies > MAX_COPIES {
            return Err(format!("copies {} not in 1..={MAX_COPIES}", self.copies));
        }
        if self.steps_per_copy == 0 {
            return Err("steps_per_copy is 0".into());
        }
        let steps = u64::from(self.copies) * u64::from(self.steps_per_copy);
        if steps > MAX_SLOT_STEPS {
            return Err(format!(
                "{} copies x {} steps exceed {MAX_SLOT_STEPS} steps a slot",
                self.copies, self.steps_per_copy
            ));
        }
        Ok(())
    }
}

/// The learner's answer to a work request.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WorkReply {
    Work(WorkItem),
    /// Nothing to do now: ask again after the next "work ready" signal or a timeout.
    Wait,
    /// The run is over.
    Shutdown,
}

/// A weights message: the parameters of one policy version.
#[derive(Clone, Debug, PartialEq)]
pub struct Weights {
    pub policy_version: u64,
    pub iteration: u64,
    /// Parameter vectors back to back: 1 for the gradient methods, the whole population
    /// for the evolution strategies.
    pub n_candidates: u32,
    pub params: Arc<[f32]>,
}

/// What the learner tells every actor before any weights: the env it adopted and the network
/// whose parameters the weights messages carry.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunDescription {
    pub spec: crate::EnvSpec,
    pub network: crate::NetworkConfig,
}

/// The size of a batch about to be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchShape {
    pub meta: BatchMeta,
    pub input_dim: usize,
    pub n_actions: usize,
    pub n_steps: usize,
    pub n_episodes: usize,
}

/// A batch's arrays, lent for writing.
pub struct SlotBatchMut<'a> {
    pub inputs: &'a mut [f32],
    pub actions: &'a mut [u32],
    pub rewards: &'a mut [f32],
    pub terminated: &'a mut [u8],
    pub truncated: &'a mut [u8],
    pub behaviour_probs: &'a mut [f32],
    pub episode_starts: &'a mut [u32],
    pub observations: &'a mut [u32],
    pub visible: &'a mut [u32],
}

/// Why a transport operation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransportError {
    #[error("the other side is gone: {0}")]
    Disconnected(String),
    #[error("transport: {0}")]
    Other(String),
    /// SIGINT or SIGTERM arrived while waiting ([`crate::cli::stop_on_signals`]).
    #[error("stopped by a signal")]
    Stopped,
    /// The learner closed the run (it ended, refused this actor's run, or aborted).
    #[error("the learner closed the run: {0}")]
    Closed(String),
}

/// The actor's end.
pub trait ActorTransport {
    /// Asks for work; waits up to `timeout` for the answer (`Ok(None)` if none came).
    fn request_work(&mut self, timeout: Duration) -> Result<Option<WorkReply>, TransportError>;

    /// After a [`WorkReply::Wait`]: blocks until the learner signals new work, or `timeout`.
    fn wait_for_work(&mut self, timeout: Duration) -> Result<(), TransportError>;

    /// The weights of `policy_version`, waiting up to `timeout` for them to be published.
    fn weights(
        &mut self,
        policy_version: u64,
        timeout: Duration,
    ) -> Result<Option<Weights>, TransportError>;

    /// Lends memory for a batch of `shape`, lets `fill` write it, and sends it.
    fn send_batch_with(
        &mut self,
        shape: BatchShape,
        fill: &mut dyn FnMut(SlotBatchMut<'_>),
    ) -> Result<(), TransportError>;
}

/// A batch as the learner received it, readable in place.
pub trait ReceivedBatch {
    fn view(&self) -> SlotBatchView<'_>;

    /// What is wrong with the batch's wire header (protocol version, spec hash), if
    /// anything; such a batch counts against the actor that sent it.
    fn header_error(&self) -> Option<String> {
        None
    }
}

impl ReceivedBatch for SlotBatch {
    fn view(&self) -> SlotBatchView<'_> {
        SlotBatch::view(self)
    }
}

/// Something an actor did, as the learner sees it.
pub enum LearnerEvent<B> {
    WorkRequested {
        actor_id: u32,
    },
    Batch(B),
    /// Actor `actor_id`'s process is gone (it died, or announced itself again after a
    /// restart): whatever it was sampling will never come, so its slots go back to the
    /// queue at once instead of after their lease.
    ActorGone {
        actor_id: u32,
    },
}

/// The learner's end.
pub trait LearnerTransport {
    type Batch: ReceivedBatch;

    /// Makes `weights` the current version for every actor, late ones included.
    fn publish_weights(&mut self, weights: Weights) -> Result<(), TransportError>;

    /// Waits up to `timeout` for the next event.
    fn next_event(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<LearnerEvent<Self::Batch>>, TransportError>;

    /// Answers actor `actor_id`'s outstanding request; `Disconnected` when that actor is
    /// gone (the answer, and any slot in it, did not reach anyone).
    fn reply(&mut self, actor_id: u32, reply: WorkReply) -> Result<(), TransportError>;

    /// How many times an actor announced itself again under an id already seen (a restart,
    /// by the launcher or by hand), a diagnostic.
    fn actor_restarts(&self) -> u64 {
        0
    }
}

pub mod iceoryx;

/// Both ends over channels in one process.
pub mod in_process {
    use std::collections::HashMap;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
    use std::sync::{Arc, Condvar, Mutex};
    use std::time::Duration;

    use super::*;

    enum ToLearner {
        Request {
            actor_id: u32,
            reply_to: Sender<WorkReply>,
        },
        // Boxed: a batch's arrays are many words, a request two.
        Batch(Box<SlotBatch>),
    }

    #[derive(Default)]
    struct Published {
        weights: Mutex<Option<Weights>>,
        changed: Condvar,
    }

    /// How many actor ends were made and how many still exist.
    #[derive(Default)]
    struct Ends {
        made: AtomicUsize,
        live: AtomicUsize,
    }

    /// The learner's end; [`InProcessLearner::connect`] makes actor ends.
    pub struct InProcessLearner {
        to_learner: Sender<ToLearner>,
        inbox: Receiver<ToLearner>,
        published: Arc<Published>,
        waiting: HashMap<u32, Sender<WorkReply>>,
        ends: Arc<Ends>,
    }

    /// An actor's end.
    pub struct InProcessActor {
        actor_id: u32,
        to_learner: Sender<ToLearner>,
        published: Arc<Published>,
        /// The answer channel of a request still outstanding after a timeout: asking again
        /// waits on it instead of queueing a second request.
        pending: Option<Receiver<WorkReply>>,
        ends: Arc<Ends>,
    }

    impl Drop for InProcessActor {
        fn drop(&mut self) {
            self.ends.live.fetch_sub(1, Ordering::SeqCst);
        }
    }

    impl Default for InProcessLearner {
        fn default() -> Self {
            Self::new()
        }
    }

    impl InProcessLearner {
        pub fn new() -> Self {
            let (to_learner, inbox) = channel();
            Self {
                to_learner,
                inbox,
                published: Arc::default(),
                waiting: HashMap::new(),
                ends: Arc::default(),
            }
        }

        /// An actor end with id `actor_id`, for any thread.
        pub fn connect(&self, actor_id: u32) -> InProcessActor {
            self.ends.made.fetch_add(1, Ordering::SeqCst);
            self.ends.live.fetch_add(1, Ordering::SeqCst);
            InProcessActor {
                actor_id,
                to_learner: self.to_learner.clone(),
                published: Arc::clone(&self.published),
                pending: None,
                ends: Arc::clone(&self.ends),
            }
        }
    }

    impl LearnerTransport for InProcessLearner {
        type Batch = SlotBatch;

        fn publish_weights(&mut self, weights: Weights) -> Result<(), TransportError> {
            let mut current = self.published.weights.lock().expect("weights lock");
            *current = Some(weights);
            self.published.changed.notify_all();
            Ok(())
        }

        fn next_event(
            &mut self,
            timeout: Duration,
        ) -> Result<Option<LearnerEvent<SlotBatch>>, TransportError> {
            match self.inbox.recv_timeout(timeout) {
                Ok(ToLearner::Request { actor_id, reply_to }) => {
                    self.waiting.insert(actor_id, reply_to);
                    Ok(Some(LearnerEvent::WorkRequested { actor_id }))
                }
                Ok(ToLearner::Batch(b)) => Ok(Some(LearnerEvent::Batch(*b))),
                // Actor threads do not come back: once every end made is gone (its thread
                // ended) and the inbox is empty, waiting on would wait forever.
                Err(RecvTimeoutError::Timeout)
                    if self.ends.made.load(Ordering::SeqCst) > 0
                        && self.ends.live.load(Ordering::SeqCst) == 0 =>
                {
                    Err(TransportError::Disconnected(
                        "every in-process actor has ended".into(),
                    ))
                }
                Err(RecvTimeoutError::Timeout) => Ok(None),
                // The learner holds a sender itself, so this cannot happen; say so if it does.
                Err(RecvTimeoutError::Disconnected) => Err(TransportError::Disconnected(
                    "every actor end dropped".into(),
                )),
            }
        }

        fn reply(&mut self, actor_id: u32, reply: WorkReply) -> Result<(), TransportError> {
            let to = self.waiting.remove(&actor_id).ok_or_else(|| {
                TransportError::Other(format!("actor {actor_id} has no outstanding request"))
            })?;
            to.send(reply)
                .map_err(|_| TransportError::Disconnected(format!("actor {actor_id} is gone")))
        }
    }

    impl ActorTransport for InProcessActor {
        fn request_work(&mut self, timeout: Duration) -> Result<Option<WorkReply>, TransportError> {
            let replies = match self.pending.take() {
                Some(replies) => replies,
                None => {
                    let (reply_to, replies) = channel();
                    self.to_learner
                        .send(ToLearner::Request {
                            actor_id: self.actor_id,
                            reply_to,
                        })
                        .map_err(|_| TransportError::Disconnected("the learner is gone".into()))?;
                    replies
                }
            };
            match replies.recv_timeout(timeout) {
                Ok(reply) => Ok(Some(reply)),
                Err(RecvTimeoutError::Timeout) => {
                    self.pending = Some(replies);
                    Ok(None)
                }
                Err(RecvTimeoutError::Disconnected) => {
                    Err(TransportError::Disconnected("the learner is gone".into()))
                }
            }
        }

        fn wait_for_work(&mut self, timeout: Duration) -> Result<(), TransportError> {
            // New work comes with new weights here, so a publication is the signal.
            let current = self.published.weights.lock().expect("weights lock");
            let _ = self
                .published
                .changed
                .wait_timeout(current, timeout)
                .expect("weights lock");
            Ok(())
        }

        fn weights(
            &mut self,
            policy_version: u64,
            timeout: Duration,
        ) -> Result<Option<Weights>, TransportError> {
            let current = self.published.weights.lock().expect("weights lock");
            let (current, _) = self
                .published
                .changed
                .wait_timeout_while(current, timeout, |w| {
                    w.as_ref().is_none_or(|w| w.policy_version < policy_version)
                })
                .expect("weights lock");
            Ok(current
                .as_ref()
                .filter(|w| w.policy_version == policy_version)
                .cloned())
        }

        fn send_batch_with(
            &mut self,
            shape: BatchShape,
            fill: &mut dyn FnMut(SlotBatchMut<'_>),
        ) -> Result<(), TransportError> {
            let n = shape.n_steps;
            let mut batch = SlotBatch {
                meta: shape.meta,
                input_dim: shape.input_dim,
                n_actions: shape.n_actions,
                inputs: vec![0.0; n * shape.input_dim],
                actions: vec![0; n],
                rewards: vec![0.0; n],
                terminated: vec![0; n],
                truncated: vec![0; n],
                behaviour_probs: vec![0.0; n],
                episode_starts: vec![0; shape.n_episodes],
                observations: vec![0; n],
                visible: vec![0; n],
            };
            fill(SlotBatchMut {
                inputs: &mut batch.inputs,
                actions: &mut batch.actions,
                rewards: &mut batch.rewards,
                terminated: &mut batch.terminated,
                truncated: &mut batch.truncated,
                behaviour_probs: &mut batch.behaviour_probs,
                episode_starts: &mut batch.episode_starts,
                observations: &mut batch.observations,
                visible: &mut batch.visible,
            });
            self.to_learner
                .send(ToLearner::Batch(Box::new(batch)))
                .map_err(|_| TransportError::Disconnected("the learner is gone".into()))
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn work_weights_and_batches_make_the_round_trip() {
            let mut learner = InProcessLearner::new();
            let mut actor = learner.connect(3);
            let t = std::thread::spawn(move || {
                let reply = actor
                    .request_work(Duration::from_secs(10))
                    .unwrap()
                    .unwrap();
                let WorkReply::Work(item) = reply else {
                    panic!("{reply:?}")
                };
                let w = actor
                    .weights(item.policy_version, Duration::from_secs(10))
                    .unwrap()
                    .unwrap();
                let shape = BatchShape {
                    meta: BatchMeta {
                        actor_id: 3,
                        policy_version: w.policy_version,
                        iteration: item.iteration,
                        slot: item.slot,
                    },
                    input_dim: 1,
                    n_actions: 2,
                    n_steps: 1,
                    n_episodes: 1,
                };
                actor
                    .send_batch_with(shape, &mut |b| {
                        b.inputs[0] = w.params[0];
                        b.actions[0] = 1;
                        b.terminated[0] = 1;
                        b.behaviour_probs[0] = 0.5;
                    })
                    .unwrap();
            });
            let Some(LearnerEvent::WorkRequested { actor_id }) =
                learner.next_event(Duration::from_secs(10)).unwrap()
            else {
                panic!("expected a request")
            };
            assert_eq!(actor_id, 3);
            let item = WorkItem {
                iteration: 4,
                policy_version: 7,
                slot: 2,
                copies: 1,
                steps_per_copy: 1,
                seed: 1,
                candidates: None,
                evaluation: None,
            };
            learner.reply(3, WorkReply::Work(item)).unwrap();
            learner
                .publish_weights(Weights {
                    policy_version: 7,
                    iteration: 4,
                    n_candidates: 1,
                    params: vec![0.25f32].into(),
                })
                .unwrap();
            let Some(LearnerEvent::Batch(b)) = learner.next_event(Duration::from_secs(10)).unwrap()
            else {
                panic!("expected a batch")
            };
            t.join().unwrap();
            assert_eq!(b.view().validate(), Ok(()));
            assert_eq!((b.meta.slot, b.meta.iteration, b.inputs[0]), (2, 4, 0.25));
        }

        #[test]
        fn an_actor_waiting_for_a_version_not_yet_published_times_out() {
            let learner = InProcessLearner::new();
            let mut actor = learner.connect(0);
            assert_eq!(actor.weights(1, Duration::from_millis(20)).unwrap(), None);
        }

        #[test]
        fn the_learner_hears_it_once_every_actor_end_is_gone() {
            let mut learner = InProcessLearner::new();
            // No actor yet: a quiet inbox is only quiet.
            assert!(matches!(
                learner.next_event(Duration::from_millis(10)),
                Ok(None)
            ));
            let (a, b) = (learner.connect(0), learner.connect(1));
            drop(a);
            assert!(matches!(
                learner.next_event(Duration::from_millis(10)),
                Ok(None)
            ));
            drop(b);
            assert!(matches!(
                learner.next_event(Duration::from_millis(10)),
                Err(TransportError::Disconnected(_))
            ));
        }
    }
}
