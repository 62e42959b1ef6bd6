//! The learner: COPS and the algorithms it is compared with, as pure functions of a batch,
//! and the shell that feeds them.
//!
//! * [`driver::Learner`]: `step(slot batches) -> metrics row`, the iteration driver.
//! * [`cops_cg`], [`cops_gd`], [`trpo`], [`vpg`], [`rwr`]: the updates (TRPO, TRPO+entropy
//!   and TNPG share one file); [`es`]: CEM and CMA-ES.
//! * [`natural`]: policy gradient, Fisher-vector product, conjugate gradient, evaluation.
//! * [`trust_region`]: the full natural step's size and the backtracking search that
//!   COPS-CG, TRPO and TNPG share.
//! * [`dual`]: the COPS dual over (eta, omega) with its analytic gradient and Hessian.
//! * [`exploration`]: pseudocount exploration from factored CTS density models (Chapter 4).
//! * [`adam`]: the one Adam that VPG, COPS-GD and the compatible baseline use.
//! * [`batch`], [`baseline`]: returns, the three baselines, advantage centring.
//! * [`metrics`]: the metrics row and `metrics.csv`.
//! * [`service`]: handing out slots and collecting batches over a transport; [`evaluation`]:
//!   a round of evaluation episodes collected the same way.
//! * [`session`]: the iteration loop both modes run: collect, update, metrics, checkpoints,
//!   resume.
//! * [`checkpoint`]: the learner's whole state in safetensors plus a sidecar.
//! * [`config`]: the `[algorithm]`, `[sampling]`, `[checkpoint]` and `[actors]` sections.

pub mod adam;
pub mod baseline;
pub mod batch;
pub mod checkpoint;
pub mod config;
pub mod cops_cg;
pub mod cops_gd;
pub mod driver;
pub mod dual;
pub mod es;
pub mod evaluation;
pub mod exploration;
pub mod metrics;
pub mod natural;
pub mod rwr;
pub mod service;
pub mod session;
pub mod trpo;
pub mod trust_region;
pub mod update;
pub mod vpg;

pub use config::{Algo, AlgorithmConfig, SamplingConfig};
pub use driver::Learner;
