//! The contract that actors and the learner share.
//!
//! An actor steps an environment and streams trajectories; the learner turns them into new
//! policy weights. Both sides must agree on three things, and this crate is where they are
//! written down once:
//!
//! * [`EnvSpec`]: what an environment looks like from the outside (the policy input size, the
//!   number of actions, the discount, the horizon, the reward scale). An actor announces it;
//!   the learner builds its network from it, so a new environment needs no registry entry.
//! * [`seeding`]: how random streams are derived from `(run_seed, iteration, slot, copy)`, so
//!   that a run gives the same numbers whatever process happens to step a slot.
//! * [`draw`]: the few random draws the simulators make, defined on raw 64-bit outputs so that
//!   their values never change under a dependency upgrade.
//!
//! Later parts of the system (the slot-batch layout, the transports, the wire types and the
//! policy networks) live here too, for the same reason: both sides must read them alike.

pub mod batch;
pub mod cli;
pub mod draw;
pub mod network;
pub mod seeding;
mod spec;
pub mod token;
pub mod transport;
pub mod wire;

pub use batch::{BatchError, BatchMeta, SlotBatch, SlotBatchView};
pub use draw::{Chance, Draw};
pub use network::{Network, NetworkConfig};
pub use seeding::{StreamRng, stream_rng};
pub use spec::{EnvSpec, HASH_SCHEME, NO_OBSERVATION, SpecError, SymbolSpec, spec_hash};
