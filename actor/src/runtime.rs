//! The actor's loop: ask for work, fetch the weights it names, sample, send; until told to
//! stop. The same loop runs inside an `actor` process (over iceoryx2) and on a thread of the
//! single-process mode (over the in-process transport).

use std::time::Duration;

use protocol::transport::{ActorTransport, TransportError, WorkReply};

use crate::env::Env;
use crate::sampler::{EnvFault, SlotSampler};

/// Why an actor's loop stopped before the learner said so.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActorError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The env gave a step no batch may carry; nothing of the slot was sent.
    #[error(transparent)]
    Env(#[from] EnvFault),
}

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

/// How long the actor has waited on the learner, as the sum of its timed waits with each
/// counted for at most twice its timeout. A wall clock would also count time the process
/// spent stopped (SIGSTOP, a suspended laptop): after such a pause every actor would give up
/// at once, while the learner, paused with them, is fine.
#[derive(Default)]
struct Silence {
    total: Duration,
}

impl Silence {
    fn time<R>(&mut self, timeout: Duration, wait: impl FnOnce() -> R) -> R {
        let start = std::time::Instant::now();
        let result = wait();
        self.total += start.elapsed().min(2 * timeout);
        result
    }
}

/// Serves work until the learner says shutdown (or goes away, which is an error).
pub fn run_actor<T: ActorTransport, E: Env + Clone>(
    transport: &mut T,
    sampler: &mut SlotSampler<E>,
    actor_id: u32,
    timeouts: ActorTimeouts,
) -> Result<ActorReport, ActorError> {
    run_actor_with(transport, sampler, actor_id, timeouts, &mut |_| {})
}

/// [`run_actor`], calling `on_slot` with the report after every slot sent.
pub fn run_actor_with<T: ActorTransport, E: Env + Clone>(
    transport: &mut T,
    sampler: &mut SlotSampler<E>,
    actor_id: u32,
    timeouts: ActorTimeouts,
    on_slot: &mut dyn FnMut(&ActorReport),
) -> Result<ActorReport, ActorError> {
    let mut report = ActorReport::default();
    let mut silence = Silence::default();
    loop {
        let answer = silence.time(timeouts.work, || transport.request_work(timeouts.work))?;
        if answer.is_some() {
            silence = Silence::default();
        } else if silence.total > timeouts.learner_silence {
            return Err(TransportError::Disconnected(format!(
                "no answer from the learner for {} s",
                timeouts.learner_silence.as_secs()
            ))
            .into());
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
            let mut waited = Silence::default();
            let weights = loop {
                let got = waited.time(timeouts.weights, || {
                    transport.weights(item.policy_version, timeouts.weights)
                })?;
                if let Some(w) = got {
                    break w;
                }
                if waited.total > timeouts.learner_silence {
                    return Err(TransportError::Disconnected(format!(
                        "weights version {} never came",
                        item.policy_version
                    ))
                    .into());
                }
            };
            sampler
                .set_weights(&weights)
                .map_err(|e| TransportError::Other(e.to_string()))?;
        }
        // Whatever transport brought it, a work item is checked before it sizes anything.
        item.check()
            .map_err(|why| TransportError::Other(format!("work answer: {why}")))?;
        let held = sampler.candidates_held();
        if let Some((_, end)) = item.candidates
            && end as usize > held
        {
            return Err(TransportError::Other(format!(
                "work answer: candidates up to {end}, the weights hold {held}"
            ))
            .into());
        }
        if item.evaluation.is_some() && held != 1 {
            return Err(TransportError::Other(format!(
                "work answer: evaluation episodes, the weights hold {held} candidates"
            ))
            .into());
        }
        sampler.sample(&item, actor_id)?;
        let shape = sampler.shape();
        transport.send_batch_with(shape, &mut |out| sampler.write(out))?;
        report.slots += 1;
        report.steps += shape.n_steps as u64;
        on_slot(&report);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{EnvConfig, make_env};
    use protocol::transport::{BatchShape, SlotBatchMut, Weights};
    use protocol::{Network, NetworkConfig};

    /// A learner that answers nothing `silent` times, the first wait lasting `first_wait`
    /// (a process stopped and continued), and then says shutdown.
    struct Quiet {
        silent: usize,
        first_wait: Duration,
        calls: usize,
    }

    impl ActorTransport for Quiet {
        fn request_work(&mut self, timeout: Duration) -> Result<Option<WorkReply>, TransportError> {
            self.calls += 1;
            if self.calls > self.silent {
                return Ok(Some(WorkReply::Shutdown));
            }
            std::thread::sleep(if self.calls == 1 {
                self.first_wait
            } else {
                timeout
            });
            Ok(None)
        }
        fn wait_for_work(&mut self, _: Duration) -> Result<(), TransportError> {
            Ok(())
        }
        fn weights(&mut self, _: u64, _: Duration) -> Result<Option<Weights>, TransportError> {
            Ok(None)
        }
        fn send_batch_with(
            &mut self,
            _: BatchShape,
            _: &mut dyn FnMut(SlotBatchMut<'_>),
        ) -> Result<(), TransportError> {
            unreachable!("no work is given")
        }
    }

    fn serve(silent: usize, first_wait: Duration) -> Result<ActorReport, ActorError> {
        let env = make_env(&EnvConfig::new("fvrs-5-5-full")).unwrap();
        let spec = env.spec().clone();
        let net = Network::new(&NetworkConfig::default(), spec.input_dim, spec.n_actions).unwrap();
        let mut sampler = SlotSampler::new(env, net);
        let timeouts = ActorTimeouts {
            work: Duration::from_millis(5),
            weights: Duration::from_millis(5),
            learner_silence: Duration::from_millis(100),
        };
        let mut quiet = Quiet {
            silent,
            first_wait,
            calls: 0,
        };
        run_actor(&mut quiet, &mut sampler, 0, timeouts)
    }

    #[test]
    fn a_pause_longer_than_the_silence_limit_does_not_end_the_actor() {
        assert_eq!(
            serve(2, Duration::from_millis(300)),
            Ok(ActorReport::default())
        );
    }

    #[test]
    fn a_learner_silent_past_the_limit_ends_the_actor() {
        let e = serve(usize::MAX, Duration::from_millis(5)).unwrap_err();
        assert!(e.to_string().contains("no answer from the learner"), "{e}");
    }
}
