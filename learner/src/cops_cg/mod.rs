//! COPS, conjugate-gradient variant (thesis Algorithm 2; docs/algorithms.md Section 3).
//!
//! Read next to the thesis:
//! 1. the policy gradient g of the surrogate;
//! 2. the natural direction `w = (F + lambda I)^{-1} g` by conjugate gradient (eq. 3.16);
//! 3. the compatible advantage `Ftilde_i(a) = (J_i w)_a - p_i . J_i w` (eq. 3.12);
//! 4. the dual over (eta, omega) (Appendix C, eq. C.14), and the floor on eta;
//! 5. the update: theta in closed form, `theta_new = (eta theta_old + w_theta) / (eta + omega)`
//!    (eq. 3.28, exact for the log-linear part), and `beta_new = beta_old + s w_beta / eta`
//!    (eq. 3.35) with the shared backtracking search on s (`crate::trust_region`).
//!
//! Everything that is not the thesis' method (other floors, other line searches, the COPOS
//! code's rule) is in [`variants`], so this file is the thesis' path alone.

mod variants;

use crate::config::{AlgorithmConfig, DUAL_COLD_START, DualStart, EtaFloor, LineSearch};
use crate::dual::{Dual, DualSolution};
use crate::natural::{natural_direction, safe_ln, score_gradient};
use crate::trust_region::{FullStep, backtrack, scales};
use crate::update::{UpdateInput, UpdateOutcome};

/// The multipliers step 5 uses, and what produced them.
#[derive(Clone, Copy, Debug)]
struct Multipliers {
    /// The multipliers of theta's closed form.
    eta: f64,
    omega: f64,
    /// The beta step is `w_beta * beta_scale`: `1 / eta`, unless a floor acted.
    beta_scale: f64,
    floored: bool,
    /// The dual's statistics at (eta, omega).
    dual: DualSolution,
}

impl Multipliers {
    /// The dual's own solution, used as it is.
    fn of(solution: DualSolution) -> Self {
        Self {
            eta: solution.eta,
            omega: solution.omega,
            beta_scale: 1.0 / solution.eta,
            floored: false,
            dual: solution,
        }
    }
}

/// Steps 1-4: everything the line search needs.
struct Proposal {
    w: Vec<f64>,
    cg_residual: f64,
    /// `w^T (F + lambda I) w`, kept for the tests of TRPO's limit.
    #[cfg_attr(not(test), allow(dead_code))]
    w_fisher_w: f64,
    /// The dual's own optimum, before any floor (warm start of the next iteration).
    solution: DualSolution,
    multipliers: Multipliers,
    /// theta's closed-form update.
    closed_theta: Vec<f64>,
    /// `log pi_old` and the compatible advantage, `N x A`: the dual's data, kept for the
    /// COPOS rule's re-solve of omega.
    log_old: Vec<f64>,
    ftilde: Vec<f64>,
}

fn propose(
    input: &mut UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    entropy_old: f64,
    warm: (f64, f64),
    given_w: Option<Vec<f64>>,
) -> Option<Proposal> {
    let n = input.actions.len();
    let a = input.net.n_actions();
    let damping = config.cg_damping;
    // 1-2. g and w = (F + lambda I)^{-1} g (COPS-GD brings its own w, fitted by Adam).
    let (w, cg_residual) = match given_w {
        Some(w) => (w, f64::NAN),
        None => {
            let g = score_gradient(input.forward, input.actions, input.advantages);
            let cg = natural_direction(input.forward, &g, damping, config.cg_iters);
            (cg.x, cg.residual)
        }
    };
    if !w.iter().all(|v| v.is_finite()) {
        return None;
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
    // 4. The dual, warm- or cold-started, then the floor on eta.
    let start = match config.dual_start() {
        DualStart::Warm => warm,
        DualStart::Cold => DUAL_COLD_START,
    };
    let dual = Dual::new(
        &log_old,
        &ftilde,
        a,
        entropy_old,
        config.kl_bound,
        config.entropy_loss_bound,
    );
    let solution = dual.solve(start);
    let full_step = FullStep::new(input.forward, &w, damping, config.kl_bound);
    let mut multipliers = floor_eta(&dual, solution, full_step.eta(), config.eta_floor);
    multipliers.dual.kl = dual.at(multipliers.eta, multipliers.omega).kl;
    let (eta, omega) = (multipliers.eta, multipliers.omega);
    let theta = input.net.theta_range();
    let closed_theta = input.params[theta.clone()]
        .iter()
        .zip(&w[theta])
        .map(|(t, wt)| (eta * t + wt) / (eta + omega))
        .collect();
    Some(Proposal {
        w,
        cg_residual,
        w_fisher_w: full_step.w_fisher_w,
        solution,
        multipliers,
        closed_theta,
        log_old,
        ftilde,
    })
}

/// Whether `eta` lies below the floor `eta_min` (TRPO's full-step eta), when there is one.
fn below_floor(eta: f64, eta_min: f64) -> bool {
    eta_min.is_finite() && eta_min > 0.0 && eta < eta_min
}

/// Applies `eta_floor` to the dual's solution (docs/algorithms.md Section 3.4).
fn floor_eta(dual: &Dual<'_>, solution: DualSolution, eta_min: f64, rule: EtaFloor) -> Multipliers {
    let plain = Multipliers::of(solution);
    match rule {
        EtaFloor::ThetaScale => variants::q_floor(plain, eta_min),
        _ if !below_floor(solution.eta, eta_min) => plain,
        EtaFloor::None => plain,
        EtaFloor::Cap => Multipliers {
            beta_scale: 1.0 / eta_min,
            floored: true,
            ..plain
        },
        EtaFloor::Trpo => {
            let refit = dual.solve_omega(eta_min, solution.omega);
            Multipliers {
                eta: eta_min,
                omega: refit.omega,
                beta_scale: 1.0 / eta_min,
                floored: true,
                dual: refit,
            }
        }
    }
}

/// How a line-search candidate is built from the proposal at scale s.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Candidate {
    /// The thesis': theta's closed form, and the beta step scaled by s.
    Beta,
    /// [`variants::joint_candidate`].
    Joint,
    /// [`variants::at_eta`] at eta / s.
    Eta,
}

/// Step 5's candidate of the thesis at scale `s`: theta's closed form and
/// `beta_old + s w_beta beta_scale`.
fn beta_candidate(params: &[f64], theta: std::ops::Range<usize>, p: &Proposal, s: f64) -> Vec<f64> {
    let mut out = params.to_vec();
    out[theta.clone()].copy_from_slice(&p.closed_theta);
    for j in 0..theta.start {
        out[j] += s * p.multipliers.beta_scale * p.w[j];
    }
    out
}

fn build(
    params: &[f64],
    theta: std::ops::Range<usize>,
    p: &Proposal,
    s: f64,
    c: Candidate,
) -> Vec<f64> {
    match c {
        Candidate::Beta => beta_candidate(params, theta, p, s),
        Candidate::Joint => variants::joint_candidate(params, theta, p, s),
        Candidate::Eta => {
            let m = &p.multipliers;
            variants::at_eta(params, theta, &p.w, m.eta / s, m.omega)
        }
    }
}

/// What step 5 does: a backtracking search over a schedule of candidates, or the COPOS
/// code's rule.
enum Rule {
    Backtrack(Vec<(f64, Candidate)>),
    Copos,
}

fn rule(config: &AlgorithmConfig) -> Rule {
    let (ratio, tries) = (config.line_search_ratio, config.line_search_max_tries);
    match config.line_search {
        // s = 1, 0.8, ..., then theta alone (s = 0) as a last resort.
        LineSearch::Beta => Rule::Backtrack(
            scales(ratio, tries)
                .chain([0.0])
                .map(|s| (s, Candidate::Beta))
                .collect(),
        ),
        LineSearch::Joint => Rule::Backtrack(variants::schedule(ratio, tries, Candidate::Joint)),
        LineSearch::Eta => Rule::Backtrack(variants::schedule(ratio, tries, Candidate::Eta)),
        LineSearch::BetaJoint => Rule::Backtrack(variants::beta_joint_schedule(ratio, tries)),
        LineSearch::Copos => Rule::Copos,
    }
}

/// One COPS-CG step. `entropies_old` holds H(pi_old(.|x_i)); `warm` is the previous
/// iteration's dual solution, and the new one is returned beside the outcome.
pub fn step(
    input: &mut UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    entropies_old: &[f64],
    warm: (f64, f64),
) -> (UpdateOutcome, (f64, f64)) {
    step_with(input, config, entropies_old, warm, None)
}

/// [`step`] with the compatible weights `w` given (COPS-GD) instead of computed by CG.
pub fn step_with(
    input: &mut UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    entropies_old: &[f64],
    warm: (f64, f64),
    given_w: Option<Vec<f64>>,
) -> (UpdateOutcome, (f64, f64)) {
    let n = input.actions.len();
    let entropy_old = entropies_old.iter().sum::<f64>() / n as f64;
    let Some(p) = propose(input, config, entropy_old, warm, given_w) else {
        return (UpdateOutcome::rejected(entropy_old, f64::NAN, true), warm);
    };
    let next_warm = (p.solution.eta, p.solution.omega);
    let schedule = match rule(config) {
        Rule::Backtrack(schedule) => schedule,
        Rule::Copos => {
            return (
                variants::copos_step(input, config, &p, entropy_old),
                next_warm,
            );
        }
    };
    let input: &UpdateInput<'_, '_> = input;
    let theta = input.net.theta_range();
    // L(Theta_old) = mean A; the test is strict.
    let surrogate_old = input.advantages.iter().sum::<f64>() / n as f64;
    let candidates = schedule
        .into_iter()
        .map(|(s, c)| (s, build(input.params, theta.clone(), &p, s, c)));
    let search = backtrack(input, candidates, |e| {
        e.kl <= config.kl_bound && e.surrogate > surrogate_old
    });
    let m = p.multipliers;
    let Some(accepted) = search.accepted else {
        let gain = |t: crate::trust_region::Trial| (t.scale, t.kl, t.surrogate - surrogate_old);
        tracing::debug!(
            "cops step rejected: eta {:.4} omega {:.4} floored {}; (s, kl, surrogate gain): first {:?} last {:?}",
            m.eta,
            m.omega,
            m.floored,
            search.first.map(gain),
            search.last.map(gain)
        );
        let mut rejected = UpdateOutcome::rejected(entropy_old, p.cg_residual, !search.any_finite);
        rejected.eta = m.eta;
        rejected.omega = m.omega;
        rejected.kl_dual = m.dual.kl;
        rejected.eta_floored = m.floored;
        return (rejected, next_warm);
    };
    let outcome = UpdateOutcome {
        params: Some(accepted.params),
        kl: accepted.evaluation.kl,
        kl_dual: m.dual.kl,
        entropy_new: accepted.evaluation.entropy,
        eta: m.eta,
        omega: m.omega,
        step_scale: accepted.scale,
        line_search_ok: true,
        eta_floored: m.floored,
        cg_residual: p.cg_residual,
        non_finite: false,
    };
    (outcome, next_warm)
}

#[cfg(test)]
mod tests;
