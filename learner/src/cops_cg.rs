//! COPS, conjugate-gradient variant (thesis Algorithm 2; docs/algorithms.md Section 3).
//!
//! Read next to the thesis:
//! 1. the policy gradient g of the surrogate;
//! 2. the natural direction `w = (F + lambda I)^{-1} g` by conjugate gradient;
//! 3. the compatible advantage `Ftilde_i(a) = (J_i w)_a - p_i . J_i w` (Section 3.4);
//! 4. the dual over (eta, omega) (Appendix C, eq. C.14), floored per `eta_floor`;
//! 5. the update: theta in closed form, `theta_new = (eta theta_old + w_theta) / (eta + omega)`
//!    (exact for the log-linear part), and `beta_new = beta_old + s w_beta / eta` with a
//!    backtracking line search on s (or on the joint step, or on eta: `line_search`), or
//!    the COPOS code's bisection on eta followed by an unconditional step (`copos`).

use crate::config::{AlgorithmConfig, DUAL_COLD_START, DualStart, EtaFloor, LineSearch};
use crate::dual::{Dual, DualSolution};
use crate::natural::{dot, fisher_vector_product, natural_direction, safe_ln, score_gradient};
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
    let fw = fisher_vector_product(input.forward, &w, damping);
    let w_fisher_w = dot(&w, &fw);
    // TRPO's full step has eta = sqrt(w^T (F + lambda I) w / (2 epsilon)).
    let eta_min = (w_fisher_w / (2.0 * config.kl_bound)).sqrt();
    let mut multipliers = floor_eta(&dual, solution, eta_min, config.eta_floor);
    let (eta, omega) = multipliers.theta;
    multipliers.dual.kl = dual.at(eta, omega).kl;
    let theta = input.net.theta_range();
    let closed_theta = input.params[theta.clone()]
        .iter()
        .zip(&w[theta])
        .map(|(t, wt)| (eta * t + wt) / (eta + omega))
        .collect();
    Some(Proposal {
        w,
        cg_residual,
        w_fisher_w,
        solution,
        multipliers,
        closed_theta,
        log_old,
        ftilde,
    })
}

/// Step 5's candidate at line-search scale `s`.
fn candidate(
    params: &[f64],
    theta: std::ops::Range<usize>,
    p: &Proposal,
    s: f64,
    rule: LineSearch,
) -> Vec<f64> {
    let w = &p.w;
    let (eta, omega) = p.multipliers.theta;
    let mut out = params.to_vec();
    match rule {
        LineSearch::Beta => {
            out[theta.clone()].copy_from_slice(&p.closed_theta);
            for j in 0..theta.start {
                out[j] += s * p.multipliers.beta_scale * w[j];
            }
        }
        LineSearch::Joint | LineSearch::BetaJoint => {
            for (j, t) in theta.clone().zip(&p.closed_theta) {
                out[j] += s * (t - out[j]);
            }
            for j in 0..theta.start {
                out[j] += s * p.multipliers.beta_scale * w[j];
            }
        }
        LineSearch::Eta => return at_eta(params, theta, w, eta / s, omega),
        LineSearch::Copos => unreachable!("the COPOS rule builds its candidates by at_eta"),
    }
    out
}

/// The parameters both blocks take at multipliers (eta, omega): theta's closed form and
/// the beta step `w_beta / eta`.
fn at_eta(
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
struct EtaSearch {
    /// The best candidate's eta, or the starting eta when none passed.
    eta: f64,
    /// Whether any candidate had KL <= epsilon.
    passed: bool,
    /// Every eta tried, in order.
    tried: Vec<f64>,
}

/// The COPOS code's `eta_search`: 10 bisection steps on a ratio r in [0.1, 10], starting at
/// r = 10, each trying `r * eta`. A candidate whose KL is at most `kl_bound` moves the upper
/// end of the bracket to r and, when its surrogate beats every earlier passing one (no
/// improvement over the old policy is asked), becomes the new `eta` that later ratios
/// multiply; any other moves the lower end. `evaluate(eta)` gives (KL, surrogate), `None`
/// when not finite (a failing candidate, as NaN fails the code's test).
fn eta_search(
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
fn copos_step(
    input: &UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    p: &Proposal,
    entropy_old: f64,
) -> UpdateOutcome {
    let theta = input.net.theta_range();
    let (eta_dual, omega_dual) = p.multipliers.theta;
    let search = eta_search(eta_dual, config.kl_bound, |eta| {
        let params = at_eta(input.params, theta.clone(), &p.w, eta, omega_dual);
        let e = input.evaluate(&params);
        (e.finite && params.iter().all(|v| v.is_finite())).then_some((e.kl, e.surrogate))
    });
    copos_apply(input, config, p, entropy_old, &search)
}

/// The COPOS rule after its search: omega re-solved at the eta found, and the step taken
/// at (eta, omega) whatever its KL; rejected only when it is not finite.
fn copos_apply(
    input: &UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    p: &Proposal,
    entropy_old: f64,
    search: &EtaSearch,
) -> UpdateOutcome {
    let theta = input.net.theta_range();
    let (eta_dual, omega_dual) = p.multipliers.theta;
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
    let Some(proposal) = propose(input, config, entropy_old, warm, given_w) else {
        return (UpdateOutcome::rejected(entropy_old, f64::NAN, true), warm);
    };
    let next_warm = (proposal.solution.eta, proposal.solution.omega);
    if config.line_search == LineSearch::Copos {
        return (copos_step(input, config, &proposal, entropy_old), next_warm);
    }
    let (eta, omega) = proposal.multipliers.theta;
    let theta = input.net.theta_range();
    let surrogate_old = input.advantages.iter().sum::<f64>() / n as f64;
    let scale = |k: usize| config.line_search_ratio.powi(k as i32);
    let tries = config.line_search_max_tries;
    let mut scales: Vec<(f64, LineSearch)> = match config.line_search {
        LineSearch::BetaJoint => (0..tries).map(|k| (scale(k), LineSearch::Beta)).collect(),
        rule => (0..tries).map(|k| (scale(k), rule)).collect(),
    };
    if matches!(config.line_search, LineSearch::Beta | LineSearch::BetaJoint) {
        // Theta alone, as a last resort.
        scales.push((0.0, LineSearch::Beta));
    }
    if config.line_search == LineSearch::BetaJoint {
        // The joint step at s = 1 is the beta step at s = 1, tried already.
        scales.extend((1..tries).map(|k| (scale(k), LineSearch::Joint)));
    }
    let mut any_finite = false;
    // The first and last candidates' (s, kl, surrogate gain), for the debug log of a
    // rejected step.
    let (mut first, mut last) = (None, None);
    for (s, rule) in scales {
        let params = candidate(input.params, theta.clone(), &proposal, s, rule);
        if !params.iter().all(|v| v.is_finite()) {
            continue;
        }
        let e = input.evaluate(&params);
        if !e.finite {
            continue;
        }
        any_finite = true;
        last = Some((s, e.kl, e.surrogate - surrogate_old));
        first = first.or(last);
        if e.kl <= config.kl_bound && e.surrogate > surrogate_old {
            let outcome = UpdateOutcome {
                params: Some(params),
                kl: e.kl,
                kl_dual: proposal.multipliers.dual.kl,
                entropy_new: e.entropy,
                eta,
                omega,
                step_scale: s,
                line_search_ok: true,
                eta_floored: proposal.multipliers.floored,
                cg_residual: proposal.cg_residual,
                non_finite: false,
            };
            return (outcome, next_warm);
        }
    }
    tracing::debug!(
        "cops step rejected: eta {eta:.4} omega {omega:.4} floored {}; (s, kl, surrogate gain): first {:?} last {:?}",
        proposal.multipliers.floored,
        first,
        last
    );
    let mut rejected = UpdateOutcome::rejected(entropy_old, proposal.cg_residual, !any_finite);
    rejected.eta = eta;
    rejected.omega = omega;
    rejected.kl_dual = proposal.multipliers.dual.kl;
    rejected.eta_floored = proposal.multipliers.floored;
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
    let below = |scale: f64| eta_min.is_finite() && eta_min > 0.0 && scale < eta_min;
    match rule {
        // With omega > 0 the entropy bound, not a collapsed eta, sets the scale; with
        // omega = 0 this is `cap`.
        EtaFloor::Q => {
            let scale = solution.eta + solution.omega;
            let floored = solution.omega == 0.0 && below(scale);
            Multipliers {
                beta_scale: 1.0 / if floored { eta_min } else { scale },
                floored,
                ..plain
            }
        }
        _ if !below(solution.eta) => plain,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::center;
    use crate::config::EtaFloor;
    use protocol::{Draw, Network, NetworkConfig, stream_rng};

    /// A batch of random states, actions and advantages for a small network.
    struct Fixture {
        net: Network,
        params: Vec<f64>,
        inputs: Vec<f32>,
        actions: Vec<u32>,
        advantages: Vec<f64>,
    }

    fn fixture() -> Fixture {
        fixture_scaled(1.0)
    }

    /// With the initial parameters multiplied by `scale` (peaked policies for scale > 1).
    fn fixture_scaled(scale: f64) -> Fixture {
        let net = Network::new(&NetworkConfig::default(), 12, 4).unwrap();
        let params: Vec<f64> = net
            .init(&mut stream_rng(1, &[]))
            .iter()
            .map(|p| p * scale)
            .collect();
        let mut rng = stream_rng(2, &[]);
        let n = 600;
        let inputs: Vec<f32> = (0..n * 12)
            .map(|_| [-1.0, 0.0, 1.0][rng.below(3) as usize])
            .collect();
        let actions: Vec<u32> = (0..n).map(|_| rng.below(4)).collect();
        // Advantages that favour action 1 when input 0 is positive: a learnable signal.
        let mut advantages: Vec<f64> = (0..n)
            .map(|i| {
                let sign = if inputs[i * 12] > 0.0 { 1.0 } else { -1.0 };
                sign * if actions[i] == 1 { 1.0 } else { -0.3 } + 0.1 * (rng.unit() - 0.5)
            })
            .collect();
        center(&mut advantages);
        Fixture {
            net,
            params,
            inputs,
            actions,
            advantages,
        }
    }

    fn with_input<R>(f: &Fixture, run: impl FnOnce(&mut UpdateInput<'_, '_>, f64) -> R) -> R {
        let mut forward = f.net.forward(&f.params, &f.inputs);
        let probs_old = forward.probs().to_vec();
        let a = f.net.n_actions();
        let entropy_old = probs_old
            .chunks(a)
            .map(crate::natural::entropy)
            .sum::<f64>()
            / f.actions.len() as f64;
        let mut input = UpdateInput {
            net: &f.net,
            params: &f.params,
            inputs: &f.inputs,
            actions: &f.actions,
            advantages: &f.advantages,
            forward: &mut forward,
            probs_old: &probs_old,
        };
        run(&mut input, entropy_old)
    }

    /// One COPS-CG step on `f` from a cold dual.
    fn step_on(f: &Fixture, c: &AlgorithmConfig) -> UpdateOutcome {
        with_input(f, |input, _| {
            let a = f.net.n_actions();
            let hs: Vec<f64> = input
                .probs_old
                .chunks(a)
                .map(crate::natural::entropy)
                .collect();
            step(input, c, &hs, (1.0, 0.0)).0
        })
    }

    fn config(kl_bound: f64) -> AlgorithmConfig {
        AlgorithmConfig {
            kl_bound,
            entropy_loss_bound: f64::INFINITY,
            eta_floor: EtaFloor::None,
            ..AlgorithmConfig::default()
        }
    }

    #[test]
    fn without_an_entropy_bound_the_full_step_is_parallel_to_w() {
        let f = fixture();
        let p = with_input(&f, |input, h| {
            propose(input, &config(0.01), h, (1.0, 0.0), None).unwrap()
        });
        assert_eq!(p.solution.omega, 0.0);
        assert!(
            ((p.solution.kl - 0.01) / 0.01).abs() < 1e-6,
            "{}",
            p.solution.kl
        );
        let new = candidate(&f.params, f.net.theta_range(), &p, 1.0, LineSearch::Beta);
        let step: Vec<f64> = new.iter().zip(&f.params).map(|(a, b)| a - b).collect();
        let cosine = dot(&step, &p.w) / (dot(&step, &step) * dot(&p.w, &p.w)).sqrt();
        assert!(cosine > 1.0 - 1e-9, "{cosine}");
    }

    #[test]
    fn without_an_entropy_bound_eta_tends_to_trpos_step_as_the_bound_shrinks() {
        let f = fixture();
        let gaps: Vec<f64> = [1e-2, 1e-3, 1e-4]
            .iter()
            .map(|&bound| {
                let p = with_input(&f, |input, h| {
                    propose(input, &config(bound), h, (1.0, 0.0), None).unwrap()
                });
                let ratio = p.solution.eta * (2.0 * bound / p.w_fisher_w).sqrt();
                (ratio - 1.0).abs()
            })
            .collect();
        assert!(gaps[0] > gaps[1] && gaps[1] > gaps[2], "{gaps:?}");
        assert!(gaps[2] < 0.02, "{gaps:?}");
    }

    #[test]
    fn an_accepted_step_respects_the_kl_bound_and_improves_the_surrogate() {
        let f = fixture();
        for bound in [0.002, 0.01, 0.05] {
            for rule in [
                LineSearch::Beta,
                LineSearch::Joint,
                LineSearch::Eta,
                LineSearch::BetaJoint,
            ] {
                let c = AlgorithmConfig {
                    kl_bound: bound,
                    line_search: rule,
                    ..AlgorithmConfig::default()
                };
                let outcome = step_on(&f, &c);
                assert!(outcome.line_search_ok, "{bound} {rule:?}");
                assert!(outcome.kl <= bound, "{bound} {rule:?}: {}", outcome.kl);
                let params = outcome.params.unwrap();
                let e = crate::natural::evaluate(
                    &f.net,
                    &params,
                    &f.inputs,
                    &f.actions,
                    &f.advantages,
                    f.net.forward(&f.params, &f.inputs).probs(),
                );
                assert!(e.surrogate > 0.0 && (e.kl - outcome.kl).abs() < 1e-15);
            }
        }
    }

    /// A peaked policy (theta x 4) whose advantages mostly favour each state's likeliest
    /// action: the entropy bound binds (omega > 0), so theta's closed form shrinks it.
    fn fixture_shrinking() -> Fixture {
        let mut f = fixture();
        for t in &mut f.params[f.net.theta_range()] {
            *t *= 4.0;
        }
        let probs = f.net.forward(&f.params, &f.inputs).probs().to_vec();
        let a = f.net.n_actions();
        for (i, adv) in f.advantages.iter_mut().enumerate() {
            let p = &probs[i * a..(i + 1) * a];
            let best = (0..a).max_by(|&x, &y| p[x].total_cmp(&p[y])).unwrap();
            *adv += 3.0
                * if f.actions[i] as usize == best {
                    1.0
                } else {
                    -0.3
                };
        }
        center(&mut f.advantages);
        f
    }

    #[test]
    fn with_the_cap_a_shrinking_theta_breaks_every_beta_candidate_and_beta_joint_recovers() {
        let f = fixture_shrinking();
        let cap = AlgorithmConfig {
            kl_bound: 0.01,
            entropy_loss_bound: 0.005,
            eta_floor: EtaFloor::Cap,
            line_search: LineSearch::Beta,
            ..AlgorithmConfig::default()
        };
        let beta = step_on(&f, &cap);
        assert!(beta.omega > 0.5 && beta.eta_floored, "{beta:?}");
        assert!(!beta.line_search_ok && beta.params.is_none(), "{beta:?}");
        // The fallback scales theta's change too and finds a step inside the bound.
        let joint = step_on(
            &f,
            &AlgorithmConfig {
                line_search: LineSearch::BetaJoint,
                ..cap.clone()
            },
        );
        assert!(joint.line_search_ok, "{joint:?}");
        assert!(
            joint.kl <= cap.kl_bound && joint.step_scale < 1.0,
            "{joint:?}"
        );
        let e = crate::natural::evaluate(
            &f.net,
            joint.params.as_ref().unwrap(),
            &f.inputs,
            &f.actions,
            &f.advantages,
            f.net.forward(&f.params, &f.inputs).probs(),
        );
        assert!(e.surrogate > 0.0, "{}", e.surrogate);
        // Without the cap the beta step is long enough to offset the shrink.
        for floor in [EtaFloor::None, EtaFloor::Trpo] {
            let other = step_on(
                &f,
                &AlgorithmConfig {
                    eta_floor: floor,
                    ..cap.clone()
                },
            );
            assert!(other.line_search_ok, "{floor:?}: {other:?}");
        }
    }

    #[test]
    fn the_specs_beta_step_realises_the_duals_q_and_the_cap_does_not() {
        // A short step (first order holds) with the entropy bound binding: omega > 0. Theta's
        // closed form shrinks theta by eta / (eta + omega), and the logits' Jacobian in beta
        // with it, so the beta step that realises q to first order is w_beta / eta (the
        // spec's, `none`), not w_beta / (eta + omega) (`q`) nor the cap's w_beta / eta_min.
        let f = fixture_shrinking();
        let a = f.net.n_actions();
        let gap = |rule: EtaFloor| {
            let c = AlgorithmConfig {
                kl_bound: 1e-3,
                entropy_loss_bound: 1e-4,
                eta_floor: rule,
                ..AlgorithmConfig::default()
            };
            with_input(&f, |input, h| {
                let p = propose(input, &c, h, (1.0, 0.0), None).unwrap();
                let (eta, omega) = p.multipliers.theta;
                assert!(omega > 0.05 * eta, "{rule:?}: omega {omega}, eta {eta}");
                let mut ftilde = vec![0.0; input.probs_old.len()];
                input.forward.jvp(&p.w, &mut ftilde);
                let new = candidate(input.params, f.net.theta_range(), &p, 1.0, LineSearch::Beta);
                let fwd = f.net.forward(&new, &f.inputs);
                let mut total = 0.0;
                for ((old, u), now) in input
                    .probs_old
                    .chunks(a)
                    .zip(ftilde.chunks(a))
                    .zip(fwd.probs().chunks(a))
                {
                    // q = softmax((eta log pi_old + Ftilde) / (eta + omega)); Ftilde's
                    // centring cancels in the softmax.
                    let z: Vec<f64> = old
                        .iter()
                        .zip(u)
                        .map(|(p, u)| (eta * safe_ln(*p) + u) / (eta + omega))
                        .collect();
                    let m = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                    let norm: f64 = z.iter().map(|z| (z - m).exp()).sum();
                    total += z
                        .iter()
                        .zip(now)
                        .map(|(z, now)| {
                            let q = (z - m).exp() / norm;
                            q * (safe_ln(q) - safe_ln(*now))
                        })
                        .sum::<f64>();
                }
                total / f.actions.len() as f64
            })
        };
        let (q, cap, none) = (gap(EtaFloor::Q), gap(EtaFloor::Cap), gap(EtaFloor::None));
        // KL(q || pi_new): the realised policy against the one the dual planned.
        assert!(none < q && q < 0.2 * cap, "none {none}, q {q}, cap {cap}");
    }

    #[test]
    fn beta_joint_is_beta_until_beta_fails() {
        let f = fixture();
        for floor in [EtaFloor::Cap, EtaFloor::Trpo] {
            let c = AlgorithmConfig {
                kl_bound: 0.01,
                entropy_loss_bound: 0.005,
                eta_floor: floor,
                ..AlgorithmConfig::default()
            };
            let beta = step_on(&f, &c);
            assert!(beta.line_search_ok, "{beta:?}");
            let joint = step_on(
                &f,
                &AlgorithmConfig {
                    line_search: LineSearch::BetaJoint,
                    ..c
                },
            );
            assert_eq!(beta.params, joint.params);
            assert_eq!(beta.step_scale.to_bits(), joint.step_scale.to_bits());
        }
    }

    // A near-uniform old policy, a generous KL bound and a tight entropy bound: the
    // entropy constraint binds, the KL one is slack, and the dual's eta sits at 1e-8.
    const SCALE: f64 = 1.0;
    const KL: f64 = 0.5;
    const KAPPA: f64 = 1e-4;

    #[test]
    fn the_trpo_floor_lifts_an_eta_at_its_bound_and_the_step_is_still_taken() {
        // A tight entropy bound with a long natural step: the dual puts eta at its lower
        // bound, where w_beta / eta would explode.
        let f = fixture_scaled(SCALE);
        let loose = AlgorithmConfig {
            kl_bound: KL,
            entropy_loss_bound: KAPPA,
            cg_damping: 0.1,
            eta_floor: EtaFloor::None,
            ..AlgorithmConfig::default()
        };
        let p = with_input(&f, |input, h| {
            propose(input, &loose, h, (1.0, 0.0), None).unwrap()
        });
        assert!(p.solution.eta <= 1e-6, "the dual's eta: {}", p.solution.eta);
        let floored = AlgorithmConfig {
            eta_floor: EtaFloor::Trpo,
            ..loose.clone()
        };
        let outcome = step_on(&f, &floored);
        assert!(outcome.eta_floored && outcome.line_search_ok, "{outcome:?}");
        assert!(outcome.step_scale > 0.0, "beta moved too: {outcome:?}");
        assert!(outcome.kl <= KL);
    }

    #[test]
    fn the_copos_eta_search_bisects_a_known_kl_curve_from_a_moving_base() {
        // KL(eta) = 0.04 / eta^2 passes epsilon = 0.01 from eta = 2 up; the surrogate falls
        // as eta grows, so every passing candidate below the best so far becomes the base.
        // The trace is the COPOS code's loop worked by hand from eta = 1.
        let search = eta_search(1.0, 0.01, |eta| Some((0.04 / (eta * eta), -eta)));
        let expected = [
            10.0,
            50.5,
            25.75,
            13.375,
            7.1875,
            2.942_382_812_5,
            0.749_388_122_558_593_8,
            0.976_963_043_212_890_6,
            1.090_750_503_540_039,
            1.147_644_233_703_613_2,
        ];
        assert_eq!(search.tried.len(), expected.len());
        for (got, want) in search.tried.iter().zip(expected) {
            assert!((got - want).abs() < 1e-12 * want, "{:?}", search.tried);
        }
        assert!(search.passed);
        // The moving base stops the search above the curve's crossing at 2.
        assert!((search.eta - 2.942_382_812_5).abs() < 1e-12, "{search:?}");
        // Nothing passes: the starting eta comes back, and a non-finite candidate fails.
        let none = eta_search(3.0, 0.01, |_| Some((1.0, 1.0)));
        assert_eq!((none.eta, none.passed), (3.0, false));
        // Every failure raises the bracket's lower end to 10 itself: r stays at 10.
        assert!(none.tried.iter().all(|&eta| eta == 30.0), "{none:?}");
        let nan = eta_search(3.0, 0.01, |_| None);
        assert_eq!((nan.eta, nan.passed), (3.0, false));
        // A passing candidate with a worse surrogate narrows the bracket but is not kept.
        let flat = eta_search(1.0, 0.01, |eta| {
            Some((0.0, if eta == 10.0 { 1.0 } else { 0.0 }))
        });
        assert_eq!((flat.eta, flat.passed), (10.0, true));
        assert!((flat.tried[1] - 50.5).abs() < 1e-12, "{flat:?}");
    }

    fn copos(kl_bound: f64, kappa: f64) -> AlgorithmConfig {
        AlgorithmConfig {
            kl_bound,
            entropy_loss_bound: kappa,
            line_search: LineSearch::Copos,
            eta_floor: EtaFloor::None,
            ..AlgorithmConfig::default()
        }
    }

    #[test]
    fn the_copos_rule_steps_at_the_searched_eta_with_omega_resolved_there() {
        let f = fixture();
        let c = copos(0.01, 0.005);
        let outcome = step_on(&f, &c);
        assert!(outcome.line_search_ok, "{outcome:?}");
        let params = outcome.params.clone().unwrap();
        // The step is the closed form at the reported multipliers, and omega is the dual's
        // optimum at that eta.
        let (eta, omega) = (outcome.eta, outcome.omega);
        with_input(&f, |input, h| {
            let p = propose(input, &c, h, (1.0, 0.0), None).unwrap();
            let want = at_eta(input.params, f.net.theta_range(), &p.w, eta, omega);
            assert_eq!(params, want);
            let dual = Dual::new(&p.log_old, &p.ftilde, f.net.n_actions(), h, 0.01, 0.005);
            let at = dual.at(eta, omega);
            // KKT in omega at fixed eta: dG/domega = 0 inside, >= 0 at omega = 0.
            assert!(
                (omega > 0.0 && at.grad[1].abs() < 1e-7) || (omega == 0.0 && at.grad[1] >= 0.0),
                "omega {omega}, dG/domega {}",
                at.grad[1]
            );
        });
    }

    #[test]
    fn the_copos_rule_takes_its_step_even_when_no_candidate_passes() {
        // The search is hard to defeat on real batches (10 eta stays inside the bound), so
        // the step after a failed search is checked directly: at a twentieth of the dual's
        // eta the step breaks the bound, and the code takes it anyway.
        let f = fixture();
        let c = copos(0.01, 0.005);
        with_input(&f, |input, h| {
            let p = propose(input, &c, h, (1.0, 0.0), None).unwrap();
            let failed = EtaSearch {
                eta: p.multipliers.theta.0 / 20.0,
                passed: false,
                tried: Vec::new(),
            };
            let outcome = copos_apply(input, &c, &p, h, &failed);
            assert!(!outcome.line_search_ok, "{outcome:?}");
            assert!(outcome.kl > c.kl_bound, "{outcome:?}");
            let params = outcome.params.expect("the step is taken");
            let want = at_eta(
                input.params,
                f.net.theta_range(),
                &p.w,
                failed.eta,
                outcome.omega,
            );
            assert_eq!(params, want);
            assert_eq!(outcome.eta, failed.eta);
        });
        // The default rule rejects a step that breaks the bound instead.
        let beta = step_on(
            &f,
            &AlgorithmConfig {
                line_search: LineSearch::Beta,
                ..c
            },
        );
        assert!(beta.params.is_none() || beta.kl <= 0.01, "{beta:?}");
    }

    #[test]
    fn a_cold_dual_starts_from_the_copos_codes_point_and_a_warm_one_from_the_last_solution() {
        let f = fixture();
        let solve = |start: Option<DualStart>, warm: (f64, f64)| {
            let c = AlgorithmConfig {
                dual_start: start,
                ..copos(0.01, 0.005)
            };
            with_input(&f, |input, h| {
                propose(input, &c, h, warm, None)
                    .unwrap()
                    .solution
                    .iterations
            })
        };
        // From far away the warm solve takes longer; a cold one ignores the warm point.
        let far = (1e4, 1e3);
        assert_eq!(solve(Some(DualStart::Cold), far), solve(None, (1.0, 0.5)));
        assert_ne!(
            solve(Some(DualStart::Warm), far),
            solve(Some(DualStart::Cold), far)
        );
    }
}
