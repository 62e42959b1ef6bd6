//! The actor's loop: ask for work, fetch the weights it names, sample, send; until told to
//! stop. The same loop runs inside an `actor` process (over iceoryx2) and on a thread of the
//! single-process mode (over the in-process transport).

use std::time::Duration;

use protocol::transport::{ActorTransport, TransportError, WorkReply};

use crate::env::Env;
use crate::sampler::SlotSampler;

/// How long each blocking call may wait before the loop looks around again.
#[derive(Clone, Copy, Debug)]
pub struct ActorTimeouts {
    pub work: Duration,
    pub weights: Duration,
    /// With no answer from the learner for this long, the actor gives up (the learner is
    /// gone, or its launcher died): orphaned actors must not run forever.
    pub learner_silence: Duration,
}

impl Default for ActorTimeouts {
    fn default() -> Self {
        Self {
            work: Duration::from_millis(500),
            weights: Duration::from_millis(500),
            learner_silence: Duration::from_secs(120),
        }
    }
}

/// What an actor did before it was told to stop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ActorReport {
    pub slots: u64,
    pub steps: u64,
}

/// Serves work until the learner says shutdown (or goes away, which is an error).
pub fn run_actor<T: ActorTransport, E: Env + Clone>(
    transport: &mut T,
    sampler: &mut SlotSampler<E>,
    actor_id: u32,
    timeouts: ActorTimeouts,
) -> Result<ActorReport, TransportError> {
    let mut report = ActorReport::default();
    let mut last_word = std::time::Instant::now();
    loop {
        let answer = transport.request_work(timeouts.work)?;
        if answer.is_some() {
            last_word = std::time::Instant::now();
        } else if last_word.elapsed() > timeouts.learner_silence {
            return Err(TransportError::Disconnected(format!(
                "no answer from the learner for {} s",
                timeouts.learner_silence.as_secs()
            )));
        }
        let item = match answer {
            None => continue,
            Some(WorkReply::Wait) => {
                transport.wait_for_work(timeouts.work)?;
                continue;
            }
            Some(WorkReply::Shutdown) => return Ok(report),
            Some(WorkReply::Work(item)) => item,
        };
        if sampler.policy_version() != Some(item.policy_version) {
            // A slot starts only once the weights it names are here.
            let asked = std::time::Instant::now();
            let weights = loop {
                if let Some(w) = transport.weights(item.policy_version, timeouts.weights)? {
                    break w;
                }
                if asked.elapsed() > timeouts.learner_silence {
                    return Err(TransportError::Disconnected(format!(
                        "weights version {} never came",
                        item.policy_version
                    )));
                }
            };
            sampler.set_weights(&weights);
        }
        sampler.sample(&item, actor_id);
        let shape = sampler.shape();
        transport.send_batch_with(shape, &mut |out| sampler.write(out))?;
        report.slots += 1;
        report.steps += shape.n_steps as u64;
    }
}
