//! Actors on other hosts: a gateway per host relays a run's iceoryx2 services through Zenoh
//! (docs/design.md, "Beyond one machine"; docs/operations.md, "Actors on other hosts").
//!
//! The learner and the actors do not know about it: on every host they talk iceoryx2 as
//! they do on one machine, and keep zero-copy there.
//!
//! * [`serve`] runs beside the learner (`launcher --listen ENDPOINT`): a Zenoh router that
//!   takes the remote hosts' batches, work requests and announcements into the learner's
//!   iceoryx2 services, stands in for every remote actor with an iceoryx2 node of its name
//!   (so the learner's census sees a remote actor die as it sees a local one), and sends the
//!   weights, the run description and the work answers out, once per host.
//! * [`join`] runs on a remote host (`launcher join`): a Zenoh client that stands in for the
//!   learner there (its node is named `learner`, so local actors notice when it goes), and
//!   relays the other way.
//! * [`wire`]: how each message travels (its `#[repr(C)]` bytes, a batch's words as they
//!   are); [`zenoh_setup`]: sessions, the run token, key expressions.
//!
//! A host proves it belongs to the run with the run's token (Zenoh's user/password
//! authentication); the protocol version and the byte order are checked when a host joins,
//! the spec hash on every message as on one machine.

pub mod join;
pub mod serve;
pub mod wire;
pub mod zenoh_setup;

use std::time::Duration;

/// How long a relay thread blocks before it looks after its ports (late subscribers get a
/// publisher's history only when it looks) and its stop flag.
pub(crate) const TICK: Duration = Duration::from_millis(100);

/// A gateway's failure, one line.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    /// Something the user gave is wrong (a flag, an endpoint, a token file).
    #[error("{0}")]
    Usage(String),
    /// The other host refused this one, or is not there.
    #[error("{0}")]
    Refused(String),
    #[error("{0}")]
    Transport(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

impl From<protocol::token::TokenError> for GatewayError {
    fn from(e: protocol::token::TokenError) -> Self {
        GatewayError::Usage(e.0)
    }
}

impl GatewayError {
    /// The process exit code: 2 for bad input, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            GatewayError::Usage(_) => 2,
            _ => 1,
        }
    }
}

pub type Result<T> = std::result::Result<T, GatewayError>;

pub(crate) fn transport<E: std::fmt::Debug>(what: &str) -> impl Fn(E) -> GatewayError + '_ {
    move |e| GatewayError::Transport(format!("{what}: {e:?}"))
}

pub(crate) fn zenoh_error(what: &str) -> impl Fn(zenoh::Error) -> GatewayError + '_ {
    move |e| GatewayError::Transport(format!("zenoh {what}: {e}"))
}
