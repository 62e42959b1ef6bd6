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
        LineSearch::Eta => {
            let eta_s = eta / s;
            for j in theta.clone() {
                out[j] = (eta_s * out[j] + w[j]) / (eta_s + omega);
            }
            for j in 0..theta.start {
                out[j] += w[j] / eta_s;
            }
        }
    }
    out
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
}
