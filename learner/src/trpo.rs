//! TRPO, TRPO with augmented entropy, and TNPG, as rllab and OpenAI baselines do them
//! (docs/algorithms.md Section 5). They share the natural direction `w = (F + lambda I)^{-1} g`
//! and the full step `sqrt(2 delta / (w^T F w + 1e-8)) w`; they differ in the objective
//! (the entropy bonus) and in how the step is accepted (a backtracking search, or one trial).

use crate::config::{Algo, AlgorithmConfig};
use crate::natural::{
    dot, entropy_gradient, fisher_vector_product, natural_direction, score_gradient,
};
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
    let fw = fisher_vector_product(input.forward, &w, damping);
    let mut scale = (2.0 * config.kl_bound / (dot(&w, &fw) + 1e-8)).sqrt();
    if scale.is_nan() {
        scale = 1.0;
    }
    if !w.iter().all(|v| v.is_finite()) || !scale.is_finite() {
        return UpdateOutcome::rejected(entropy_old, cg.residual, true);
    }
    let objective_old = input.advantages.iter().sum::<f64>() / input.advantages.len() as f64
        + entcoeff * entropy_old;
    let tries = match config.algo {
        Algo::Tnpg => 1,
        _ => config.line_search_max_tries,
    };
    let mut any_finite = false;
    for k in 0..tries {
        let s = config.line_search_ratio.powi(k as i32);
        let candidate: Vec<f64> = input
            .params
            .iter()
            .zip(&w)
            .map(|(p, d)| p + s * scale * d)
            .collect();
        let e = input.evaluate(&candidate);
        if !e.finite {
            continue;
        }
        any_finite = true;
        let objective = e.surrogate + entcoeff * e.entropy;
        let accepted = (objective > objective_old && e.kl <= config.kl_bound)
            || (config.algo == Algo::Tnpg && config.accept_violation);
        if accepted {
            return UpdateOutcome {
                params: Some(candidate),
                kl: e.kl,
                kl_dual: f64::NAN,
                entropy_new: e.entropy,
                eta: f64::NAN,
                omega: f64::NAN,
                step_scale: s,
                line_search_ok: true,
                eta_floored: false,
                cg_residual: cg.residual,
                non_finite: false,
            };
        }
    }
    UpdateOutcome::rejected(entropy_old, cg.residual, !any_finite)
}
