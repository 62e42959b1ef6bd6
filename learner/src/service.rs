//! The learner's side of the work exchange: hand out an iteration's slots, collect and check
//! the batches, re-queue what fails (docs/design.md Sections 3-5). Generic over the
//! transport, so the in-process mode and the multi-process mode run the same code.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use protocol::SlotBatchView;
use protocol::transport::{
    LearnerEvent, LearnerTransport, ReceivedBatch, TransportError, Weights, WorkItem, WorkReply,
};

use crate::driver::Learner;

/// What one round of slots hands out and accepts: the learner's next iteration, or an
/// evaluation ([`crate::evaluation::EvalRound`]). [`WorkQueue::collect_iteration`] runs
/// either with the same leases, re-queues and fault counting.
pub trait RoundPlan {
    fn iteration(&self) -> u64;
    fn policy_version(&self) -> u64;
    /// The weights message actors sample this round with.
    fn weights(&self) -> Weights;
    fn slots(&self) -> usize;
    fn work_item(&self, slot: u32) -> WorkItem;
    /// The network's input size and action count, which a batch must have.
    fn dims(&self) -> (usize, usize);
    /// Whether a well-addressed batch's content is what its slot should hold; a failure is
    /// the slot's (its seed is fixed, so it repeats everywhere), named.
    fn check_content(&self, batch: &SlotBatchView<'_>) -> Result<(), String>;
    /// The seed a failed slot's error names.
    fn seed(&self) -> u64;
}

impl RoundPlan for Learner {
    fn iteration(&self) -> u64 {
        Learner::iteration(self)
    }
    fn policy_version(&self) -> u64 {
        Learner::policy_version(self)
    }
    fn weights(&self) -> Weights {
        Learner::weights(self)
    }
    fn slots(&self) -> usize {
        Learner::slots(self)
    }
    fn work_item(&self, slot: u32) -> WorkItem {
        Learner::work_item(self, slot)
    }
    fn dims(&self) -> (usize, usize) {
        (self.network().input_dim(), self.network().n_actions())
    }
    fn check_content(&self, view: &SlotBatchView<'_>) -> Result<(), String> {
        view.validate()
            .and_then(|()| view.validate_symbols(&self.spec().symbols))
            .map_err(|e| e.to_string())
            .and_then(|()| self.check_behaviour(view))
    }
    fn seed(&self) -> u64 {
        Learner::seed(self)
    }
}

/// Counters the shell reports as diagnostics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServiceCounters {
    pub rejected_batches: u64,
    pub slot_retries: u64,
}

/// How long a slot may stay with an actor before it is handed to another (a crashed actor
/// never answers; its slot simply goes back to the queue).
pub const DEFAULT_LEASE: Duration = Duration::from_secs(30);

/// Work requests held until there is work, across iterations.
#[derive(Debug)]
pub struct WorkQueue {
    waiting: VecDeque<u32>,
    lease: Duration,
    /// Header failures after which an actor is told to stop instead of given work.
    max_rejected: u32,
    header_failures: HashMap<u32, u32>,
    /// Leases that expired in a row on each actor with no batch from it in between.
    silent_leases: HashMap<u32, u32>,
    pub counters: ServiceCounters,
}

/// Leases in a row that may expire on one actor with no batch from it before it gets no
/// more work. An actor that is merely slow cannot reach it (it asks for its next slot only
/// after sending the last); one whose batches are lost on the way (a remote host whose link
/// carries requests but not batches) would otherwise be handed slot after slot forever.
pub const MAX_SILENT_LEASES: u32 = 2;

impl Default for WorkQueue {
    fn default() -> Self {
        Self::with_lease(DEFAULT_LEASE)
    }
}

/// The default of `actors.max_rejected`.
pub const DEFAULT_MAX_REJECTED: u32 = 5;

/// A slot whose batches failed on this many distinct actors aborts the run: its seed is
/// fixed, so a simulator bug repeats everywhere.
pub const SLOT_FAILURE_ACTORS: usize = 3;
/// With fewer actors than that, this many failures of one slot abort it all the same.
pub const SLOT_FAILURE_LIMIT: usize = 6;

/// What went wrong while collecting an iteration.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(
        "iteration {iteration} slot {slot} (seed {seed}) failed on {actors} actor(s), {failures} time(s); last: {why}"
    )]
    SlotFailed {
        iteration: u64,
        slot: u32,
        seed: u64,
        actors: usize,
        failures: usize,
        why: String,
    },
    #[error("stopped while collecting iteration {iteration}")]
    Stopped { iteration: u64 },
}

/// Whether a rejected batch is the sender's fault (its header) or its slot's (its content:
/// the slot's seed is fixed, so a simulator bug repeats on every actor).
enum Fault {
    Actor(String),
    Slot(String),
}

/// The slots of one iteration while they are collected.
struct Collecting<B> {
    /// Slots waiting for an actor, in order.
    queue: VecDeque<u32>,
    received: Vec<Option<B>>,
    outstanding: usize,
    /// The actors each slot's content failed on.
    failures: Vec<Vec<u32>>,
    /// When each slot was handed out, and to whom.
    leased: Vec<Option<(Instant, u32)>>,
}

impl<B> Collecting<B> {
    fn new(slots: usize) -> Self {
        Self {
            queue: (0..slots as u32).collect(),
            received: (0..slots).map(|_| None).collect(),
            outstanding: slots,
            failures: vec![Vec::new(); slots],
            leased: vec![None; slots],
        }
    }
}

/// Puts back in the queue every slot not yet received whose lease (handed out at, to)
/// `lost` says is lost; returns those slots.
fn requeue_where<B>(
    received: &[Option<B>],
    leased: &mut [Option<(Instant, u32)>],
    queue: &mut VecDeque<u32>,
    mut lost: impl FnMut(Instant, u32) -> bool,
) -> Vec<(usize, u32)> {
    let mut out = Vec::new();
    for slot in 0..received.len() {
        if received[slot].is_none()
            && let Some((since, actor)) = leased[slot]
            && lost(since, actor)
        {
            leased[slot] = None;
            queue.push_back(slot as u32);
            out.push((slot, actor));
        }
    }
    out
}

/// Whether a batch of the current iteration is fit for the update, and whose fault it is
/// when not: its header's (the sender's), or its content's (the slot's).
fn check_batch(
    batch: &impl ReceivedBatch,
    plan: &impl RoundPlan,
    policy_version: u64,
) -> Result<(), Fault> {
    let view = batch.view();
    if let Some(why) = batch.header_error() {
        return Err(Fault::Actor(why));
    }
    if view.meta.policy_version != policy_version {
        return Err(Fault::Actor(format!(
            "stale policy version {} (current {policy_version})",
            view.meta.policy_version
        )));
    }
    if (view.input_dim, view.n_actions) != plan.dims() {
        return Err(Fault::Actor(
            "input size or action count differ from the network's".into(),
        ));
    }
    plan.check_content(&view).map_err(Fault::Slot)
}

impl WorkQueue {
    /// A queue whose slots go back to the queue after `lease` without a batch.
    pub fn with_lease(lease: Duration) -> Self {
        Self {
            waiting: VecDeque::new(),
            lease,
            max_rejected: DEFAULT_MAX_REJECTED,
            header_failures: HashMap::new(),
            silent_leases: HashMap::new(),
            counters: ServiceCounters::default(),
        }
    }

    /// Sets `actors.max_rejected`.
    pub fn with_max_rejected(mut self, max_rejected: u32) -> Self {
        self.max_rejected = max_rejected.max(1);
        self
    }

    fn banned(&self, actor_id: u32) -> bool {
        self.header_failures
            .get(&actor_id)
            .is_some_and(|&n| n >= self.max_rejected)
            || self
                .silent_leases
                .get(&actor_id)
                .is_some_and(|&n| n >= MAX_SILENT_LEASES)
    }

    /// Counts a lease that expired on `actor`; at [`MAX_SILENT_LEASES`] it gets no more work.
    fn count_silent_lease(&mut self, actor: u32) {
        let n = self.silent_leases.entry(actor).or_insert(0);
        *n += 1;
        if *n == MAX_SILENT_LEASES {
            tracing::warn!(
                "actor {actor} sent no batch for its last {n} slots ({} s each): it gets no more work and its slots go to the others (a remote actor: its host's link carries no batches; the gateway's log names the host)",
                self.lease.as_secs_f64()
            );
        }
    }

    /// Records a request; an actor that asks again while waiting is not queued twice, and
    /// one with too many header failures is told to stop.
    fn ask<T: LearnerTransport>(
        &mut self,
        transport: &mut T,
        actor_id: u32,
    ) -> Result<(), TransportError> {
        if self.banned(actor_id) {
            return match transport.reply(actor_id, WorkReply::Shutdown) {
                Ok(()) | Err(TransportError::Disconnected(_)) => Ok(()),
                Err(e) => Err(e),
            };
        }
        if !self.waiting.contains(&actor_id) {
            self.waiting.push_back(actor_id);
        }
        Ok(())
    }

    /// Publishes the round's weights (for a learner, call [`Learner::begin_iteration`]
    /// first), hands out every slot of the round (the learner's next iteration),
    /// and returns the checked batches in slot order. Gives up with
    /// [`ServiceError::Stopped`] once `stop` turns true (checked every `poll`).
    pub fn collect_iteration<T: LearnerTransport>(
        &mut self,
        transport: &mut T,
        learner: &impl RoundPlan,
        poll: Duration,
        stop: &AtomicBool,
    ) -> Result<Vec<T::Batch>, ServiceError> {
        let iteration = learner.iteration();
        let policy_version = learner.policy_version();
        transport.publish_weights(learner.weights())?;
        let item = |slot: u32| learner.work_item(slot);
        let slots = learner.slots();
        let mut round: Collecting<T::Batch> = Collecting::new(slots);
        let Collecting {
            queue,
            received,
            outstanding,
            failures,
            leased,
        } = &mut round;
        while *outstanding > 0 {
            if stop.load(Ordering::Relaxed) {
                return Err(ServiceError::Stopped { iteration });
            }
            // Slots whose actor went quiet go back to the queue; a late batch from it is
            // still welcome if it comes first (a slot's content is fixed by its seed).
            let lease = self.lease;
            for (slot, actor) in
                requeue_where(received, leased, queue, |since, _| since.elapsed() > lease)
            {
                tracing::warn!(
                    "iteration {iteration} slot {slot}: lease expired on actor {actor}, re-queued"
                );
                self.counters.slot_retries += 1;
                self.count_silent_lease(actor);
            }
            while let (Some(&slot), Some(&actor)) = (queue.front(), self.waiting.front()) {
                queue.pop_front();
                if received[slot as usize].is_some() {
                    // Re-queued, then its first batch came after all.
                    continue;
                }
                self.waiting.pop_front();
                if self.banned(actor) {
                    // Given up on while it waited: told so, and the slot waits for another.
                    queue.push_front(slot);
                    match transport.reply(actor, WorkReply::Shutdown) {
                        Ok(()) | Err(TransportError::Disconnected(_)) => {}
                        Err(e) => return Err(e.into()),
                    }
                    continue;
                }
                match transport.reply(actor, WorkReply::Work(item(slot))) {
                    Ok(()) => leased[slot as usize] = Some((Instant::now(), actor)),
                    // The actor went away after asking: the slot waits for someone else.
                    Err(TransportError::Disconnected(_)) => queue.push_front(slot),
                    Err(e) => return Err(e.into()),
                }
            }
            match transport.next_event(poll)? {
                None => {}
                Some(LearnerEvent::WorkRequested { actor_id }) => {
                    self.ask(transport, actor_id)?;
                }
                Some(LearnerEvent::ActorGone { actor_id }) => {
                    // Its slots will never come: hand them out again now, not after the lease.
                    self.waiting.retain(|&a| a != actor_id);
                    for (slot, _) in requeue_where(received, leased, queue, |_, a| a == actor_id) {
                        tracing::warn!(
                            "iteration {iteration} slot {slot}: actor {actor_id} is gone, re-queued"
                        );
                        self.counters.slot_retries += 1;
                    }
                }
                Some(LearnerEvent::Batch(batch)) => {
                    let view = batch.view();
                    let meta = view.meta;
                    // Its batches arrive: whatever expired before was slowness, not loss.
                    self.silent_leases.remove(&meta.actor_id);
                    let slot = meta.slot as usize;
                    let current = meta.iteration == iteration && slot < slots;
                    if !current {
                        // A late batch of an earlier iteration: not counted.
                        continue;
                    }
                    if let Some(kept) = &received[slot] {
                        // A late copy of a slot that was reassigned is expected; the same
                        // actor sending one slot twice is not.
                        if kept.view().meta.actor_id == meta.actor_id {
                            self.counters.rejected_batches += 1;
                            self.count_header_failure(
                                meta.actor_id,
                                iteration,
                                slot,
                                "a duplicate",
                            );
                        }
                        continue;
                    }
                    match check_batch(&batch, learner, policy_version) {
                        Ok(()) => {
                            received[slot] = Some(batch);
                            *outstanding -= 1;
                        }
                        Err(Fault::Actor(why)) => {
                            self.counters.rejected_batches += 1;
                            self.counters.slot_retries += 1;
                            self.count_header_failure(meta.actor_id, iteration, slot, &why);
                            leased[slot] = None;
                            queue.push_back(meta.slot);
                        }
                        Err(Fault::Slot(why)) => {
                            tracing::warn!(
                                "rejected batch from actor {} for iteration {iteration} slot {slot}: {why}",
                                meta.actor_id
                            );
                            self.counters.rejected_batches += 1;
                            self.counters.slot_retries += 1;
                            let failed = &mut failures[slot];
                            failed.push(meta.actor_id);
                            let mut actors = failed.clone();
                            actors.sort_unstable();
                            actors.dedup();
                            if actors.len() >= SLOT_FAILURE_ACTORS
                                || failed.len() >= SLOT_FAILURE_LIMIT
                            {
                                return Err(ServiceError::SlotFailed {
                                    iteration,
                                    slot: meta.slot,
                                    seed: learner.seed(),
                                    actors: actors.len(),
                                    failures: failed.len(),
                                    why,
                                });
                            }
                            leased[slot] = None;
                            queue.push_back(meta.slot);
                        }
                    }
                }
            }
        }
        Ok(std::mem::take(received)
            .into_iter()
            .map(|b| b.expect("every slot received"))
            .collect())
    }

    fn count_header_failure(&mut self, actor_id: u32, iteration: u64, slot: usize, why: &str) {
        let n = self.header_failures.entry(actor_id).or_insert(0);
        *n += 1;
        tracing::warn!(
            "rejected batch from actor {actor_id} for iteration {iteration} slot {slot}: {why} (header failure {n} of {} allowed)",
            self.max_rejected
        );
        if *n == self.max_rejected {
            tracing::warn!("actor {actor_id} gets no more work");
            self.waiting.retain(|&a| a != actor_id);
        }
    }

    /// Tells `actors` actors to stop: the waiting ones now, the others when they next ask
    /// (giving up after `patience`).
    pub fn shutdown<T: LearnerTransport>(
        &mut self,
        transport: &mut T,
        actors: usize,
        patience: Duration,
    ) -> Result<(), ServiceError> {
        let mut told = 0;
        let deadline = std::time::Instant::now() + patience;
        while told < actors && std::time::Instant::now() < deadline {
            if let Some(actor) = self.waiting.pop_front() {
                match transport.reply(actor, WorkReply::Shutdown) {
                    Ok(()) | Err(TransportError::Disconnected(_)) => told += 1,
                    Err(e) => return Err(e.into()),
                }
                continue;
            }
            if let Some(LearnerEvent::WorkRequested { actor_id }) =
                transport.next_event(Duration::from_millis(100))?
                && !self.waiting.contains(&actor_id)
            {
                self.waiting.push_back(actor_id);
            }
        }
        Ok(())
    }
}
