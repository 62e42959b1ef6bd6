//! The COPS actor-learner system, re-exported in one place for examples and the end-to-end
//! tests in `tests/`. The real code lives in the workspace crates: [`protocol`] (the contract
//! both sides share) and [`actor`] (simulators and the environment loop).

pub use actor;
pub use protocol;
