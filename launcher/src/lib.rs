//! The launcher: composes a run's config, creates its directory, and runs it; runs
//! experiments and reports them.
//!
//! * [`error`]: the typed errors, each with its exit code.
//! * [`launch`]: training one run from the command line (new or resumed), [`tools`]: the
//!   subcommands, [`ui`]: progress bars and lines.
//! * [`config`]: the typed sections of every crate, composed from `configs/<env>.toml` or a
//!   user's file, `--set` overrides and flags.
//! * [`run`]: the run directory and the single-process training path (`--actors 0`), in
//!   which actor threads and the learner talk over the in-process transport exactly as the
//!   processes of the distributed mode do.
//! * [`processes`]: the distributed mode (`--actors N`): learner and actor child processes,
//!   supervised (and, with `--listen`, a gateway for other hosts); [`join`]: another host's
//!   actors for such a run (`launcher join`).
//! * [`experiment`], [`sweep`]: experiments as files and `launcher reproduce`.
//! * [`report`], [`stats`]: tables with the thesis' marking (Welch's t-test) and SVG curves.
//! * [`eval`], [`trace`]: a checkpoint's policy on fresh episodes; its Pocman paths drawn.
//! * [`verify`]: a finished run re-run from its own config, its metrics compared.
//! * [`soak`]: a run under faults against the same run undisturbed.

pub mod config;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod join;
pub mod launch;
pub mod processes;
pub mod report;
pub mod run;
pub mod soak;
pub mod stats;
pub mod sweep;
pub mod tools;
pub mod trace;
pub mod ui;
pub mod verify;

pub use error::{Error, Result};
