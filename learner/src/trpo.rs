//! TRPO, TRPO with augmented entropy, and TNPG, as rllab and OpenAI baselines do them
//! (docs/algorithms.md Section 5). They share the natural direction `w = (F + lambda I)^{-1} g`
//! and the full step `sqrt(2 delta / (w^T F w + 1e-8)) w`; they differ in the objective
//! (the entropy bonus) and in how the step is accepted (a backtracking search, or one trial).

use crate::config::{Algo, AlgorithmConfig};
use crate::natural::{entropy_gradient, natural_direction, score_gradient};
use crate::trust_region::{FullStep, backtrack, scales};
use crate::update::{UpdateInput, UpdateOutcome};

/// One TRPO / TRPO+entropy / TNPG step. `entropy_old` is the old policy's mean entropy.
pub fn step(
    input: &mut UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    entropy_old: f64,
) -> UpdateOutcome {
    let entcoeff = match config.algo {
        Algo::TrpoEnt if !config.entropy_in_reward => config.entcoeff,
        _ => 0.0,
    };
    // The gradient of the objective mean(ratio A) + entcoeff mean H at Theta_old.
    let mut g = score_gradient(input.forward, input.actions, input.advantages);
    if entcoeff > 0.0 {
        let h = entropy_gradient(input.forward);
        for (gi, hi) in g.iter_mut().zip(&h) {
            *gi += entcoeff * hi;
        }
    }
    let damping = config.cg_damping;
    let cg = natural_direction(input.forward, &g, damping, config.cg_iters);
    let w = cg.x;
    let mut scale = FullStep::new(input.forward, &w, damping, config.kl_bound).scale();
    if scale.is_nan() {
        scale = 1.0;
    }
    if !w.iter().all(|v| v.is_finite()) || !scale.is_finite() {
        return UpdateOutcome::rejected(entropy_old, cg.residual, true);
    }
    let objective_old = input.advantages.iter().sum::<f64>() / input.advantages.len() as f64
        + entcoeff * entropy_old;
    // TNPG tries the full step alone.
    let tries = match config.algo {
        Algo::Tnpg => 1,
        _ => config.line_search_max_tries,
    };
    let candidates = scales(config.line_search_ratio, tries).map(|s| {
        let params = input
            .params
            .iter()
            .zip(&w)
            .map(|(p, d)| p + s * scale * d)
            .collect();
        (s, params)
    });
    let keep_any = config.algo == Algo::Tnpg && config.accept_violation;
    let search = backtrack(input, candidates, |e| {
        let objective = e.surrogate + entcoeff * e.entropy;
        (objective > objective_old && e.kl <= config.kl_bound) || keep_any
    });
    let Some(accepted) = search.accepted else {
        return UpdateOutcome::rejected(entropy_old, cg.residual, !search.any_finite);
    };
    UpdateOutcome {
        params: Some(accepted.params),
        kl: accepted.evaluation.kl,
        kl_dual: f64::NAN,
        entropy_new: accepted.evaluation.entropy,
        eta: f64::NAN,
        omega: f64::NAN,
        step_scale: accepted.scale,
        line_search_ok: true,
        eta_floored: false,
        cg_residual: cg.residual,
        non_finite: false,
    }
}
