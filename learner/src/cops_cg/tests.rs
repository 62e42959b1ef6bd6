use super::variants::{EtaSearch, at_eta, copos_apply, eta_search};
use super::*;
use crate::batch::center;
use crate::config::EtaFloor;
use crate::natural::dot;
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
    let new = beta_candidate(&f.params, f.net.theta_range(), &p, 1.0);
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
            let (eta, omega) = (p.multipliers.eta, p.multipliers.omega);
            assert!(omega > 0.05 * eta, "{rule:?}: omega {omega}, eta {eta}");
            let mut ftilde = vec![0.0; input.probs_old.len()];
            input.forward.jvp(&p.w, &mut ftilde);
            let new = beta_candidate(input.params, f.net.theta_range(), &p, 1.0);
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
    let (q, cap, none) = (
        gap(EtaFloor::ThetaScale),
        gap(EtaFloor::Cap),
        gap(EtaFloor::None),
    );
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
            eta: p.multipliers.eta / 20.0,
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
