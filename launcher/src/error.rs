//! The launcher's errors, typed by what the user should do about them, each with its exit
//! code (`docs/operations.md` Section 3): bad input (2), stopped by a signal (130), anything
//! else (1).

use crate::config::ConfigError;

/// A run (or sweep) stopped by SIGINT or SIGTERM.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stopped {
    /// Iterations the run completed; `None` for a sweep or a tool.
    pub done: Option<u64>,
}

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The handler cannot tell SIGINT from SIGTERM: name both.
        let signal = "stopped by a signal (Ctrl-C or SIGTERM)";
        match self.done {
            Some(0) => write!(
                f,
                "{signal} before an iteration completed: nothing to resume; the run's shared memory is removed"
            ),
            Some(n) => write!(
                f,
                "{signal} after {n} iterations: metrics.csv holds them, the last is checkpointed, and the run's shared memory is removed"
            ),
            None => write!(
                f,
                "{signal}: finished runs are kept, a run under way continues from its checkpoint"
            ),
        }
    }
}

impl std::error::Error for Stopped {}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A flag, config key or value, file or directory the user named is unusable.
    #[error(transparent)]
    Input(#[from] ConfigError),
    #[error(transparent)]
    Stopped(#[from] Stopped),
    /// Anything else: a run that failed, an I/O error, a child that died.
    #[error("{0}")]
    Failed(String),
}

impl Error {
    /// The process exit code that says what happened.
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Input(_) => 2,
            Error::Stopped(_) => 130,
            Error::Failed(_) => 1,
        }
    }

    pub fn failed(why: impl std::fmt::Display) -> Self {
        Error::Failed(why.to_string())
    }
}

/// Errors of the crates below the launcher, and I/O, are failures (exit 1) with their message.
macro_rules! failures {
    ($($t:ty),* $(,)?) => {
        $(impl From<$t> for Error {
            fn from(e: $t) -> Self {
                Error::Failed(e.to_string())
            }
        })*
    };
}

failures!(
    std::io::Error,
    toml::ser::Error,
    learner::session::SessionError,
    learner::checkpoint::CheckpointError,
    learner::driver::LearnerError,
    protocol::transport::TransportError,
    actor::runtime::ActorError,
    learner::service::ServiceError,
    actor::EnvError,
    protocol::network::NetworkError,
);

pub type Result<T> = std::result::Result<T, Error>;

/// `return Err(Error::Failed(format!(...)))`.
#[macro_export]
macro_rules! fail {
    ($($t:tt)*) => {
        return Err($crate::error::Error::Failed(format!($($t)*)))
    };
}

/// [`fail!`] unless `cond` holds.
#[macro_export]
macro_rules! ensure {
    ($cond:expr, $($t:tt)*) => {
        if !$cond {
            $crate::fail!($($t)*);
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_of_error_has_its_exit_code() {
        assert_eq!(Error::from(ConfigError("x".into())).exit_code(), 2);
        assert_eq!(Error::from(Stopped { done: Some(3) }).exit_code(), 130);
        assert_eq!(Error::failed("x").exit_code(), 1);
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        assert_eq!(Error::from(io).exit_code(), 1);
    }
}
