//! The launcher: composes a run's config, creates its directory, and runs it.
//!
//! * [`config`]: the typed sections of every crate, composed from `configs/<env>.toml` or a
//!   user's file, `--set` overrides and flags.
//! * [`run`]: the run directory and the single-process training path (`--actors 0`), in
//!   which actor threads and the learner talk over the in-process transport exactly as the
//!   processes of the distributed mode do.
//! * [`processes`]: the distributed mode (`--actors N`): learner and actor child processes,
//!   supervised.

pub mod config;
pub mod processes;
pub mod run;
