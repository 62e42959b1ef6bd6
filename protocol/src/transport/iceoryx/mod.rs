//! Both transport ends over iceoryx2 0.10 shared memory (docs/design.md Section 3).
//!
//! * [`services`]: every service of a run with its limits; [`cleanup`]: who is alive, and
//!   removing a run's files; [`layout`]: a batch's words; [`learner_end`] and
//!   [`actor_end`]: the two transports. The payloads are [`crate::wire`]'s.
//!
//! Every service of a run lives under the iceoryx2 prefix `cops_<run_id>_`, and every service
//! is created by [`open_services`] with explicit limits (iceoryx2's defaults are too small).
//! The work exchange is two publish-subscribe services plus events, which a process can block
//! on with a timeout (no busy polling):
//!
//! | service | payload | direction |
//! |---|---|---|
//! | `weights` | `[f32]` + [`WeightsHeader`], history 1, safe overflow | learner -> actors |
//! | `trajectories` | `[u64]` words + [`BatchHeader`], backpressure with a timeout | actors -> learner |
//! | `work_requests` | [`WorkRequestMessage`] | actors -> learner |
//! | `work_answers` | [`WorkAnswerMessage`] (each actor keeps its own) | learner -> actors |
//! | `wake_learner`, `wake_actors` | events | after every message |
//!
//! A batch is written in place into the loaned sample: its arrays sit at 8-byte aligned word
//! offsets recorded in the header, and the learner reads them in place from the sample.

use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use super::{
    ActorTransport, BatchShape, LearnerEvent, LearnerTransport, ReceivedBatch, RunDescription,
    SlotBatchMut, TransportError, Weights, WorkReply,
};
use crate::EnvSpec;
use crate::batch::{BatchMeta, SlotBatchView};

pub use crate::wire::*;

mod actor_end;
mod cleanup;
mod layout;
mod learner_end;
mod services;

pub use actor_end::*;
pub use cleanup::*;
pub use layout::*;
pub use learner_end::*;
pub use services::*;

fn fail(what: &str) -> impl Fn(&dyn std::fmt::Debug) -> TransportError + '_ {
    move |e| TransportError::Other(format!("iceoryx2 {what}: {e:?}"))
}

/// The longest a port sleeps before it looks after its connections again: a publisher with
/// history delivers it to a subscriber that joined later only when it looks (pitfall P3).
const TEND_INTERVAL: Duration = Duration::from_millis(100);

/// The shortest wait handed to iceoryx2. Its listener turns a timeout into a socket
/// timeout of whole microseconds, and a zero socket timeout means "no timeout" to Linux: a
/// wait of under 1 us would block until the next event, deaf to SIGINT and SIGTERM (the
/// signal handler restarts the call).
const MIN_WAIT: Duration = Duration::from_millis(1);

/// How long one wait towards `deadline` lasts from `now`: at most one [`TEND_INTERVAL`],
/// at least [`MIN_WAIT`]; `None` once the deadline has passed.
fn wait_slice(deadline: Instant, now: Instant) -> Option<Duration> {
    (now < deadline).then(|| (deadline - now).clamp(MIN_WAIT, TEND_INTERVAL))
}

/// Waits on `listener` until `deadline` (at most one [`TEND_INTERVAL`]), draining what
/// arrived; false once the deadline has passed.
fn wait_until(
    listener: &Listener<ipc::Service>,
    deadline: Instant,
) -> Result<bool, TransportError> {
    let Some(timeout) = wait_slice(deadline, Instant::now()) else {
        return Ok(false);
    };
    match listener.timed_wait(|_| {}, timeout) {
        // A signal (Ctrl-C, SIGTERM) cut the wait short: the caller looks at its stop flag.
        Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(true),
        Err(e) => Err(fail("wait")(&e)),
    }
}

#[cfg(test)]
mod tests;
