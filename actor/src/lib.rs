//! The actor side: environments, their policy inputs, and the loop that steps them.
//!
//! * [`Env`] is the interface every simulator implements, built-in or a user's own; its
//!   module doc holds the environment loop in pseudo-code.
//! * [`pocman`], [`rocksample`] and [`fvrs`] are the simulators of
//!   the project's environment spec (docs/environments.md), each with its policy-input encoder.
//! * [`registry`] maps environment ids and options to simulators.
//! * [`VecEnv`] steps many copies in lockstep for a batched forward pass.
//! * [`rollout`] runs the weight-free baseline policies behind `actor rollout`.

pub mod env;
pub mod fvrs;
pub mod history;
pub mod pocman;
pub mod registry;
pub mod rocks;
pub mod rocksample;
pub mod rollout;
pub mod runtime;
pub mod sampler;
pub mod serve;
pub mod vec_env;

pub use env::{Env, EnvRng, EpisodeClock, Step, Symbol};
pub use registry::{AnyEnv, ENV_IDS, EnvConfig, EnvError, make_env};
pub use vec_env::{CopyStep, VecEnv};
