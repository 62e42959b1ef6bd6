//! What every update reads and reports.

use protocol::Network;
use protocol::network::Forward;

use crate::natural::{Evaluation, evaluate};

/// The batch and the old policy, as an update sees them.
pub struct UpdateInput<'a, 'n> {
    pub net: &'n Network,
    /// Theta_old.
    pub params: &'a [f64],
    pub inputs: &'a [f32],
    pub actions: &'a [u32],
    /// Centred (and scaled) advantages.
    pub advantages: &'a [f64],
    /// The forward pass at Theta_old, for gradients and Fisher products.
    pub forward: &'a mut Forward<'n>,
    /// pi_old, `N x A`.
    pub probs_old: &'a [f64],
}

impl UpdateInput<'_, '_> {
    /// A candidate's surrogate, KL and entropy on the batch.
    pub fn evaluate(&self, params: &[f64]) -> Evaluation {
        evaluate(
            self.net,
            params,
            self.inputs,
            self.actions,
            self.advantages,
            self.probs_old,
        )
    }
}

/// What an update did; the `train/*` metrics.
#[derive(Clone, Debug, PartialEq)]
pub struct UpdateOutcome {
    /// The new parameters; `None` keeps the old ones (a rejected step).
    pub params: Option<Vec<f64>>,
    /// Achieved mean KL(pi_old || pi_new) (0 when rejected).
    pub kl: f64,
    /// Mean KL(q || pi_old) at the dual's solution (COPS only; NaN otherwise).
    pub kl_dual: f64,
    /// Mean entropy of the new policy on the batch.
    pub entropy_new: f64,
    pub eta: f64,
    pub omega: f64,
    /// The accepted line-search scale; NaN when rejected.
    pub step_scale: f64,
    /// `train/line_search_ok`: whether the update's acceptance test passed. For a
    /// backtracking search (COPS-CG, COPS-GD, TRPO, TRPO+entropy, TNPG), that it accepted a
    /// candidate (false: the old parameters stay); for the COPOS rule, that its eta search
    /// found a candidate inside the KL bound (it steps either way); for the updates without
    /// a test (VPG, RWR), always true. (CEM and CMA-ES report a finite new mean in it.)
    pub line_search_ok: bool,
    pub eta_floored: bool,
    /// Conjugate gradient's final `r^T r`.
    pub cg_residual: f64,
    /// The step was rejected because something in it was not finite.
    pub non_finite: bool,
}

impl UpdateOutcome {
    /// A step taken without a trust region or line search (VPG, RWR): `params` and what
    /// `evaluation` measured of them.
    pub fn plain_step(params: Vec<f64>, evaluation: &Evaluation) -> Self {
        Self {
            params: Some(params),
            kl: evaluation.kl,
            kl_dual: f64::NAN,
            entropy_new: evaluation.entropy,
            eta: f64::NAN,
            omega: f64::NAN,
            step_scale: 1.0,
            line_search_ok: true,
            eta_floored: false,
            cg_residual: f64::NAN,
            non_finite: false,
        }
    }

    /// A rejected step that leaves the policy as it was.
    pub fn rejected(entropy_old: f64, cg_residual: f64, non_finite: bool) -> Self {
        Self {
            params: None,
            kl: 0.0,
            kl_dual: f64::NAN,
            entropy_new: entropy_old,
            eta: f64::NAN,
            omega: f64::NAN,
            step_scale: f64::NAN,
            line_search_ok: false,
            eta_floored: false,
            cg_residual,
            non_finite,
        }
    }
}
