//! Serving a run: what an actor process does, built-in or a user's own.
//!
//! ```text
//! announce the env's spec  ->  wait for the learner's run description (env + network)
//!   -> check the spec and the spec hash  ->  ask for work, sample, send, until shutdown
//! ```
//!
//! A custom actor needs only an [`Env`]: `actor::serve::serve(my_env, run_id, actor_id,
//! ServeOptions::default())`.

use std::time::{Duration, Instant};

use protocol::transport::TransportError;
use protocol::transport::iceoryx::{IceoryxActor, Limits, leave_run};
use protocol::{Network, spec_hash};

use crate::env::Env;
use crate::runtime::{ActorError, ActorReport, ActorTimeouts, run_actor_with};

/// What an actor process writes to its standard error once it has sent its first slot: the
/// launcher reads it to tell an actor that died after doing work (restarted however often)
/// from one that cannot work at all (given up after a few tries).
pub const FIRST_SLOT_LINE: &str = "actor: first slot sent";
use crate::sampler::SlotSampler;

/// How long to wait for a learner, and the run's transport limits.
#[derive(Clone, Copy, Debug)]
pub struct ServeOptions {
    /// How long to wait for the learner's run description before giving up.
    pub learner_wait: Duration,
    pub limits: Limits,
    pub timeouts: ActorTimeouts,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            learner_wait: Duration::from_secs(600),
            limits: Limits::default(),
            timeouts: ActorTimeouts::default(),
        }
    }
}

/// Why an actor stopped serving.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The env gave a step no batch may carry.
    #[error(transparent)]
    Env(#[from] crate::sampler::EnvFault),
    #[error("no learner described run `{run_id}` within {seconds} s")]
    NoLearner { run_id: String, seconds: u64 },
    #[error(
        "the learner of this run uses env `{theirs}` (input {their_dim}, {their_actions} actions); this actor's is `{ours}` (input {our_dim}, {our_actions} actions)"
    )]
    SpecMismatch {
        theirs: String,
        their_dim: usize,
        their_actions: usize,
        ours: String,
        our_dim: usize,
        our_actions: usize,
    },
    #[error("the learner's network does not fit this env: {0}")]
    Network(String),
    #[error("spec hash {theirs:#x} of the learner differs from this actor's {ours:#x}")]
    HashMismatch { theirs: u64, ours: u64 },
}

/// Serves run `run_id` as actor `actor_id` with copies of `env`, until the learner says stop.
///
/// SIGINT and SIGTERM end it with [`TransportError::Stopped`] (unless the process installed
/// its own handler first), and on every way out it leaves the run's shared memory as it
/// found it: the last process of a run removes the run's files.
pub fn serve<E: Env + Clone>(
    env: E,
    run_id: &str,
    actor_id: u32,
    options: ServeOptions,
) -> Result<ActorReport, ServeError> {
    protocol::cli::stop_on_signals();
    let served = (|| {
        let (mut end, network) = connect(env.spec(), run_id, actor_id, &options)?;
        let mut sampler = SlotSampler::new(env, network);
        let mut first = |report: &ActorReport| {
            if report.slots == 1 {
                eprintln!("{FIRST_SLOT_LINE}");
            }
        };
        run_actor_with(
            &mut end,
            &mut sampler,
            actor_id,
            options.timeouts,
            &mut first,
        )
        .map_err(|e| match e {
            ActorError::Transport(e) => ServeError::Transport(e),
            ActorError::Env(e) => ServeError::Env(e),
        })
    })();
    leave_run(run_id);
    served
}

/// The handshake alone: announces `spec`, waits for the learner's run description and
/// checks it; returns the transport and the run's network, ready for
/// [`run_actor`] (with any [`ActorTransport`](protocol::transport::ActorTransport) wrapped
/// around it). Whoever calls it calls [`leave_run`] after dropping the transport.
pub fn connect(
    spec: &protocol::EnvSpec,
    run_id: &str,
    actor_id: u32,
    options: &ServeOptions,
) -> Result<(IceoryxActor, Network), ServeError> {
    let spec = spec.clone();
    let mut end = IceoryxActor::new(run_id, actor_id, options.limits, 0)?;
    end.announce(&spec)?;
    let started = Instant::now();
    let (description, hash) = loop {
        if let Some(d) = end.wait_description(Duration::from_secs(1))? {
            break d;
        }
        if started.elapsed() > options.learner_wait {
            return Err(ServeError::NoLearner {
                run_id: run_id.to_string(),
                seconds: options.learner_wait.as_secs(),
            });
        }
    };
    if description.spec != spec {
        let theirs = &description.spec;
        return Err(ServeError::SpecMismatch {
            theirs: theirs.id.clone(),
            their_dim: theirs.input_dim,
            their_actions: theirs.n_actions,
            ours: spec.id.clone(),
            our_dim: spec.input_dim,
            our_actions: spec.n_actions,
        });
    }
    let network = Network::new(&description.network, spec.input_dim, spec.n_actions)
        .map_err(|e| ServeError::Network(e.to_string()))?;
    let ours = spec_hash(&spec, &network);
    if ours != hash {
        return Err(ServeError::HashMismatch { theirs: hash, ours });
    }
    Ok((end, network))
}
