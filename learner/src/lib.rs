//! The learner: COPS and the algorithms it is compared with, as pure functions of a batch.
//!
//! * [`natural`]: policy gradient, Fisher-vector product, conjugate gradient, step evaluation.
//! * [`dual`]: the COPS dual over (eta, omega) with its analytic gradient and Hessian.
//! * [`config`]: the `[algorithm]` and `[sampling]` config sections.

pub mod config;
pub mod dual;
pub mod natural;
