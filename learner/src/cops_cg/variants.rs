//! Our variants of COPS-CG's steps 4-5: options that are not the thesis' method, each kept
//! for an experiment (docs/algorithms.md Section 3.7, docs/findings.md), none recommended over
//! the thesis' rule by default.
//!
//! * `eta_floor = "q"`: the beta step at theta's own scale `1 / (eta + omega)`.
//! * `line_search = "joint"`, `"eta"`, `"beta-joint"`: other candidates for the backtracking.
//! * `line_search = "copos"`: the COPOS code's whole rule (its eta bisection, omega re-solved,
//!   an unconditional step).

use super::{Candidate, Multipliers, Proposal, below_floor};
use crate::config::AlgorithmConfig;
use crate::dual::Dual;
use crate::trust_region::scales;
use crate::update::{UpdateInput, UpdateOutcome};

/// `eta_floor = "q"`: the dual's (eta, omega) for theta, and the beta step
/// `w_beta / (eta + omega)`, the scale of theta's closed form; with omega = 0 (where the
/// entropy bound does not bind and a collapsed eta sets the scale) it is `cap`. Not a floor,
/// despite the key's name: with omega > 0 it is always shorter than the thesis' `1 / eta`.
pub(super) fn q_floor(plain: Multipliers, eta_min: f64) -> Multipliers {
    let scale = plain.eta + plain.omega;
    let floored = plain.omega == 0.0 && below_floor(scale, eta_min);
    Multipliers {
        beta_scale: 1.0 / if floored { eta_min } else { scale },
        floored,
        ..plain
    }
}

/// `s = 1, r, ..., r^(tries - 1)`, each building `candidate` (`joint`, `eta`).
pub(super) fn schedule(ratio: f64, tries: usize, candidate: Candidate) -> Vec<(f64, Candidate)> {
    scales(ratio, tries).map(|s| (s, candidate)).collect()
}

/// `beta-joint`: the thesis' schedule (the beta step from s = 1 down, then theta alone), and
/// when every one of its candidates fails, the joint step from s = r down (at s = 1 it is
/// the beta step, tried already).
pub(super) fn beta_joint_schedule(ratio: f64, tries: usize) -> Vec<(f64, Candidate)> {
    let mut out = schedule(ratio, tries, Candidate::Beta);
    out.push((0.0, Candidate::Beta));
    out.extend(scales(ratio, tries).skip(1).map(|s| (s, Candidate::Joint)));
    out
}

/// The joint candidate at scale `s`: `s` scales theta's change to its closed form and the
/// beta step together.
pub(super) fn joint_candidate(
    params: &[f64],
    theta: std::ops::Range<usize>,
    p: &Proposal,
    s: f64,
) -> Vec<f64> {
    let mut out = params.to_vec();
    for (j, t) in theta.clone().zip(&p.closed_theta) {
        out[j] += s * (t - out[j]);
    }
    for j in 0..theta.start {
        out[j] += s * p.multipliers.beta_scale * p.w[j];
    }
    out
}

/// The parameters both blocks take at multipliers (eta, omega): theta's closed form and
/// the beta step `w_beta / eta`.
pub(super) fn at_eta(
    params: &[f64],
    theta: std::ops::Range<usize>,
    w: &[f64],
    eta: f64,
    omega: f64,
) -> Vec<f64> {
    let mut out = params.to_vec();
    for j in theta.clone() {
        out[j] = (eta * out[j] + w[j]) / (eta + omega);
    }
    for j in 0..theta.start {
        out[j] += w[j] / eta;
    }
    out
}

/// What the COPOS code's eta search found.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct EtaSearch {
    /// The best candidate's eta, or the starting eta when none passed.
    pub(super) eta: f64,
    /// Whether any candidate had KL <= epsilon.
    pub(super) passed: bool,
    /// Every eta tried, in order.
    pub(super) tried: Vec<f64>,
}

/// The COPOS code's `eta_search`: 10 bisection steps on a ratio r in [0.1, 10], starting at
/// r = 10, each trying `r * eta`. A candidate whose KL is at most `kl_bound` moves the upper
/// end of the bracket to r and, when its surrogate beats every earlier passing one (no
/// improvement over the old policy is asked), becomes the new `eta` that later ratios
/// multiply; any other moves the lower end. `evaluate(eta)` gives (KL, surrogate), `None`
/// when not finite (a failing candidate, as NaN fails the code's test).
pub(super) fn eta_search(
    eta: f64,
    kl_bound: f64,
    mut evaluate: impl FnMut(f64) -> Option<(f64, f64)>,
) -> EtaSearch {
    const STEPS: usize = 10;
    let (mut low, mut high) = (0.1, 10.0);
    let mut ratio = high;
    let mut base = eta;
    let mut best_gain = f64::NEG_INFINITY;
    let mut passed = false;
    let mut tried = Vec::with_capacity(STEPS);
    for _ in 0..STEPS {
        let candidate = ratio * base;
        tried.push(candidate);
        match evaluate(candidate) {
            Some((kl, gain)) if kl <= kl_bound => {
                if gain > best_gain {
                    base = candidate;
                    best_gain = gain;
                    passed = true;
                }
                high = ratio;
            }
            _ => low = ratio,
        }
        ratio = 0.5 * (low + high);
    }
    EtaSearch {
        eta: base,
        passed,
        tried,
    }
}

/// Step 5 by the COPOS rule ([`LineSearch::Copos`]): the eta search from the (floored)
/// dual's eta, omega re-solved at the eta it found, and that step taken whatever its KL.
pub(super) fn copos_step(
    input: &UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    p: &Proposal,
    entropy_old: f64,
) -> UpdateOutcome {
    let theta = input.net.theta_range();
    let (eta_dual, omega_dual) = (p.multipliers.eta, p.multipliers.omega);
    let search = eta_search(eta_dual, config.kl_bound, |eta| {
        let params = at_eta(input.params, theta.clone(), &p.w, eta, omega_dual);
        let e = input.evaluate(&params);
        (e.finite && params.iter().all(|v| v.is_finite())).then_some((e.kl, e.surrogate))
    });
    copos_apply(input, config, p, entropy_old, &search)
}

/// The COPOS rule after its search: omega re-solved at the eta found, and the step taken
/// at (eta, omega) whatever its KL; rejected only when it is not finite.
pub(super) fn copos_apply(
    input: &UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    p: &Proposal,
    entropy_old: f64,
    search: &EtaSearch,
) -> UpdateOutcome {
    let theta = input.net.theta_range();
    let (eta_dual, omega_dual) = (p.multipliers.eta, p.multipliers.omega);
    let dual = Dual::new(
        &p.log_old,
        &p.ftilde,
        input.net.n_actions(),
        entropy_old,
        config.kl_bound,
        config.entropy_loss_bound,
    );
    let refit = dual.solve_omega(search.eta, omega_dual);
    let (eta, omega) = (search.eta, refit.omega);
    let params = at_eta(input.params, theta, &p.w, eta, omega);
    let e = input.evaluate(&params);
    if !(e.finite && params.iter().all(|v| v.is_finite())) {
        let mut rejected = UpdateOutcome::rejected(entropy_old, p.cg_residual, true);
        (rejected.eta, rejected.omega) = (eta, omega);
        return rejected;
    }
    UpdateOutcome {
        params: Some(params),
        kl: e.kl,
        kl_dual: refit.kl,
        entropy_new: e.entropy,
        eta,
        omega,
        // As for `eta`: the candidate's eta is eta_dual / s.
        step_scale: eta_dual / eta,
        // Whether the search found a candidate inside the bound; the step is taken anyway.
        line_search_ok: search.passed,
        eta_floored: p.multipliers.floored,
        cg_residual: p.cg_residual,
        non_finite: false,
    }
}
