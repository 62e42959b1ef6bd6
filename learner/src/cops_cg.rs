//! COPS, conjugate-gradient variant (thesis Algorithm 2; algorithms.md Section 3).
//!
//! Read next to the thesis:
//! 1. the policy gradient g of the surrogate;
//! 2. the natural direction `w = (F + lambda I)^{-1} g` by conjugate gradient;
//! 3. the compatible advantage `Ftilde_i(a) = (J_i w)_a - p_i . J_i w` (Section 3.4);
//! 4. the dual over (eta, omega) (Appendix C, eq. C.14), floored per `eta_floor`;
//! 5. the update: theta in closed form, `theta_new = (eta theta_old + w_theta) / (eta + omega)`
//!    (exact for the log-linear part), and `beta_new = beta_old + s w_beta / eta` with a
//!    backtracking line search on s (or on the joint step, or on eta: `line_search`).

use crate::config::{AlgorithmConfig, EtaFloor, LineSearch};
use crate::dual::{Dual, DualSolution};
use crate::natural::{conjugate_gradient, dot, fisher_vector_product, safe_ln, score_gradient};
use crate::update::{UpdateInput, UpdateOutcome};

/// The multipliers the update uses, and what produced them.
struct Multipliers {
    /// For theta's closed form.
    theta: (f64, f64),
    /// The beta step is `w_beta * beta_scale`.
    beta_scale: f64,
    floored: bool,
    dual: DualSolution,
}

/// One COPS-CG step. `entropies_old` holds H(pi_old(.|x_i)); `warm` is the previous
/// iteration's dual solution, and the new one is returned beside the outcome.
pub fn step(
    input: &mut UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    entropies_old: &[f64],
    warm: (f64, f64),
) -> (UpdateOutcome, (f64, f64)) {
    let n = input.actions.len();
    let a = input.net.n_actions();
    let entropy_old = entropies_old.iter().sum::<f64>() / n as f64;

    // 1-2. g and w = (F + lambda I)^{-1} g.
    let g = score_gradient(input.forward, input.actions, input.advantages);
    let damping = config.cg_damping;
    let cg = conjugate_gradient(
        |v| fisher_vector_product(input.forward, v, damping),
        &g,
        config.cg_iters,
    );
    let w = cg.x;
    if !w.iter().all(|v| v.is_finite()) {
        return (
            UpdateOutcome::rejected(entropy_old, cg.residual, true),
            warm,
        );
    }

    // 3. The compatible advantage for every state and action.
    let mut ftilde = vec![0.0; n * a];
    input.forward.jvp(&w, &mut ftilde);
    for (u, p) in ftilde
        .chunks_exact_mut(a)
        .zip(input.probs_old.chunks_exact(a))
    {
        let mean: f64 = u.iter().zip(p).map(|(u, p)| u * p).sum();
        for v in u.iter_mut() {
            *v -= mean;
        }
    }
    let log_old: Vec<f64> = input.probs_old.iter().map(|&p| safe_ln(p)).collect();

    // 4. The dual, warm-started, then the floor on eta.
    let dual = Dual::new(
        &log_old,
        &ftilde,
        a,
        entropy_old,
        config.kl_bound,
        config.entropy_loss_bound,
    );
    let solution = dual.solve(warm);
    let fw = fisher_vector_product(input.forward, &w, damping);
    // TRPO's full step has eta = sqrt(w^T (F + lambda I) w / (2 epsilon)).
    let eta_min = (dot(&w, &fw) / (2.0 * config.kl_bound)).sqrt();
    let multipliers = floor_eta(&dual, solution, eta_min, config.eta_floor);
    let next_warm = (solution.eta, solution.omega);

    // 5. Candidates along the line search.
    let theta = input.net.theta_range();
    let (eta, omega) = multipliers.theta;
    let closed_theta: Vec<f64> = input.params[theta.clone()]
        .iter()
        .zip(&w[theta.clone()])
        .map(|(t, wt)| (eta * t + wt) / (eta + omega))
        .collect();
    let candidate = |s: f64| -> Vec<f64> {
        let mut p = input.params.to_vec();
        match config.line_search {
            LineSearch::Beta => {
                p[theta.clone()].copy_from_slice(&closed_theta);
                for j in 0..theta.start {
                    p[j] += s * multipliers.beta_scale * w[j];
                }
            }
            LineSearch::Joint => {
                for (j, t) in theta.clone().zip(&closed_theta) {
                    p[j] += s * (t - p[j]);
                }
                for j in 0..theta.start {
                    p[j] += s * multipliers.beta_scale * w[j];
                }
            }
            LineSearch::Eta => {
                let eta_s = eta / s;
                for j in theta.clone() {
                    p[j] = (eta_s * p[j] + w[j]) / (eta_s + omega);
                }
                for j in 0..theta.start {
                    p[j] += w[j] / eta_s;
                }
            }
        }
        p
    };
    let surrogate_old = input.advantages.iter().sum::<f64>() / n as f64;
    let mut scales: Vec<f64> = (0..config.line_search_max_tries)
        .map(|k| config.line_search_ratio.powi(k as i32))
        .collect();
    if config.line_search == LineSearch::Beta {
        // Theta alone, as a last resort.
        scales.push(0.0);
    }
    let mut any_finite = false;
    for s in scales {
        let params = candidate(s);
        if !params.iter().all(|v| v.is_finite()) {
            continue;
        }
        let e = input.evaluate(&params);
        if !e.finite {
            continue;
        }
        any_finite = true;
        if e.kl <= config.kl_bound && e.surrogate > surrogate_old {
            let outcome = UpdateOutcome {
                params: Some(params),
                kl: e.kl,
                kl_dual: dual.at(eta, omega).kl,
                entropy_new: e.entropy,
                eta,
                omega,
                step_scale: s,
                line_search_ok: true,
                eta_floored: multipliers.floored,
                cg_residual: cg.residual,
                non_finite: false,
            };
            return (outcome, next_warm);
        }
    }
    let mut rejected = UpdateOutcome::rejected(entropy_old, cg.residual, !any_finite);
    rejected.eta = eta;
    rejected.omega = omega;
    rejected.kl_dual = multipliers.dual.kl;
    rejected.eta_floored = multipliers.floored;
    (rejected, next_warm)
}

/// Applies `eta_floor` to the dual's solution.
fn floor_eta(dual: &Dual<'_>, solution: DualSolution, eta_min: f64, rule: EtaFloor) -> Multipliers {
    let plain = Multipliers {
        theta: (solution.eta, solution.omega),
        beta_scale: 1.0 / solution.eta,
        floored: false,
        dual: solution,
    };
    if !(eta_min.is_finite() && eta_min > 0.0) || solution.eta >= eta_min {
        return plain;
    }
    match rule {
        EtaFloor::None => plain,
        EtaFloor::Cap => Multipliers {
            beta_scale: 1.0 / eta_min,
            floored: true,
            ..plain
        },
        EtaFloor::Trpo => {
            let refit = dual.solve_omega(eta_min, solution.omega);
            Multipliers {
                theta: (eta_min, refit.omega),
                beta_scale: 1.0 / eta_min,
                floored: true,
                dual: refit,
            }
        }
    }
}
