//! The actor crate's integration tests, one binary (it links once).
//!
//! * `cli`: the real `actor` binary, its outputs and its exit codes.
//! * `properties`: random action sequences on every environment.
//! * `statistics`: Pocman's baseline returns against docs/environments.md Section 3.11.

mod cli;
mod pocman_reference;
mod properties;
mod statistics;
