//! The launcher's integration tests, one binary.
//!
//! * `cli`: the real `launcher` binary: run directory, metrics, one-line errors.
//! * `training`: determinism across actor counts, the KL bound, and learning tests that can
//!   fail (release mode: several hundred iterations each).

mod cli;
mod training;
mod transport;
