//! The trust-region core COPS-CG, TRPO and TNPG share (docs/algorithms.md Sections 3.4, 3.5
//! and 5): how long the full natural step is, and one backtracking search over candidate
//! steps. The algorithms differ only in the candidates they offer and the test they accept.

use crate::natural::{Evaluation, dot, fisher_vector_product};
use crate::update::UpdateInput;

use protocol::network::Forward;

/// The second-order model of the KL along a natural direction w:
/// `KL(Theta + s w) ~ s^2 w^T (F + lambda I) w / 2`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FullStep {
    /// `w^T (F + lambda I) w`.
    pub w_fisher_w: f64,
    pub kl_bound: f64,
}

impl FullStep {
    pub fn new(forward: &mut Forward<'_>, w: &[f64], damping: f64, kl_bound: f64) -> Self {
        let fw = fisher_vector_product(forward, w, damping);
        Self {
            w_fisher_w: dot(w, &fw),
            kl_bound,
        }
    }

    /// TRPO's full step is `scale() w`: `sqrt(2 delta / (w^T F w + 1e-8))`, with rllab's
    /// guard against w = 0.
    pub fn scale(&self) -> f64 {
        (2.0 * self.kl_bound / (self.w_fisher_w + 1e-8)).sqrt()
    }

    /// The multiplier eta whose step `w / eta` is TRPO's full step, `sqrt(w^T F w / (2 delta))`:
    /// COPS' floor on eta. It is the reciprocal of [`FullStep::scale`] without the guard (a
    /// zero w gives 0, which no floor acts on); the two are kept as they were written so that
    /// every committed run stays reproducible to the bit.
    pub fn eta(&self) -> f64 {
        (self.w_fisher_w / (2.0 * self.kl_bound)).sqrt()
    }
}

/// One candidate the search evaluated: its scale, KL and surrogate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trial {
    pub scale: f64,
    pub kl: f64,
    pub surrogate: f64,
}

/// The accepted candidate.
#[derive(Clone, Debug, PartialEq)]
pub struct Accepted {
    pub scale: f64,
    pub params: Vec<f64>,
    pub evaluation: Evaluation,
}

/// What a backtracking search found.
#[derive(Clone, Debug, PartialEq)]
pub struct Search {
    pub accepted: Option<Accepted>,
    /// Whether any candidate was finite (none: the step is rejected as non-finite).
    pub any_finite: bool,
    /// The first and the last finite candidates, for the debug log of a rejected step.
    pub first: Option<Trial>,
    pub last: Option<Trial>,
}

/// Evaluates `candidates` (a scale and the parameters at it) in order on the batch and takes
/// the first that `accept` passes. Candidates with a non-finite parameter or evaluation are
/// skipped. The candidates are built lazily, so a search that accepts early builds no more.
pub fn backtrack(
    input: &UpdateInput<'_, '_>,
    candidates: impl IntoIterator<Item = (f64, Vec<f64>)>,
    mut accept: impl FnMut(&Evaluation) -> bool,
) -> Search {
    let mut search = Search {
        accepted: None,
        any_finite: false,
        first: None,
        last: None,
    };
    for (scale, params) in candidates {
        if !params.iter().all(|v| v.is_finite()) {
            continue;
        }
        let evaluation = input.evaluate(&params);
        if !evaluation.finite {
            continue;
        }
        search.any_finite = true;
        search.last = Some(Trial {
            scale,
            kl: evaluation.kl,
            surrogate: evaluation.surrogate,
        });
        search.first = search.first.or(search.last);
        if accept(&evaluation) {
            search.accepted = Some(Accepted {
                scale,
                params,
                evaluation,
            });
            return search;
        }
    }
    search
}

/// The scales `1, r, r^2, ..., r^(tries - 1)` of a backtracking search with ratio `r`.
pub fn scales(ratio: f64, tries: usize) -> impl Iterator<Item = f64> {
    (0..tries).map(move |k| ratio.powi(k as i32))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::center;
    use crate::config::{Algo, AlgorithmConfig};
    use crate::natural::{evaluate, natural_direction, score_gradient};
    use protocol::{Draw, Network, NetworkConfig, stream_rng};

    /// A small network and a batch with a learnable signal.
    struct Problem {
        net: Network,
        params: Vec<f64>,
        inputs: Vec<f32>,
        actions: Vec<u32>,
        advantages: Vec<f64>,
    }

    fn problem() -> Problem {
        let net = Network::new(&NetworkConfig::default(), 6, 3).unwrap();
        let params = net.init(&mut stream_rng(5, &[]));
        let mut rng = stream_rng(6, &[]);
        let n = 400;
        let inputs: Vec<f32> = (0..n * 6).map(|_| rng.unit() as f32 * 2.0 - 1.0).collect();
        let actions: Vec<u32> = (0..n).map(|_| rng.below(3)).collect();
        let mut advantages: Vec<f64> = (0..n)
            .map(|i| {
                if (actions[i] == 0) == (inputs[i * 6] > 0.0) {
                    1.0
                } else {
                    -1.0
                }
            })
            .collect();
        center(&mut advantages);
        Problem {
            net,
            params,
            inputs,
            actions,
            advantages,
        }
    }

    fn with_input<R>(p: &Problem, run: impl FnOnce(&mut UpdateInput<'_, '_>) -> R) -> R {
        let mut forward = p.net.forward(&p.params, &p.inputs);
        let probs_old = forward.probs().to_vec();
        let mut input = UpdateInput {
            net: &p.net,
            params: &p.params,
            inputs: &p.inputs,
            actions: &p.actions,
            advantages: &p.advantages,
            forward: &mut forward,
            probs_old: &probs_old,
        };
        run(&mut input)
    }

    /// The natural direction of the problem, and candidates `params + s * 8 * w` that begin
    /// far outside any small KL bound.
    fn long_candidates(input: &mut UpdateInput<'_, '_>) -> Vec<(f64, Vec<f64>)> {
        let g = score_gradient(input.forward, input.actions, input.advantages);
        let w = natural_direction(input.forward, &g, 1e-5, 10).x;
        scales(0.5, 12)
            .map(|s| {
                let params = input
                    .params
                    .iter()
                    .zip(&w)
                    .map(|(p, d)| p + s * 8.0 * d)
                    .collect();
                (s, params)
            })
            .collect()
    }

    #[test]
    fn the_search_rejects_candidates_over_the_bound_and_takes_the_first_inside_it() {
        let p = problem();
        let bound = 1e-3;
        with_input(&p, |input| {
            let candidates = long_candidates(input);
            // Measured independently of the search: the first candidates break the bound.
            let kls: Vec<f64> = candidates
                .iter()
                .map(|(_, c)| {
                    evaluate(
                        &p.net,
                        c,
                        &p.inputs,
                        &p.actions,
                        &p.advantages,
                        input.probs_old,
                    )
                    .kl
                })
                .collect();
            let first_inside = kls.iter().position(|&kl| kl <= bound).expect("some fit");
            assert!(
                first_inside >= 2,
                "the fixture should start outside: {kls:?}"
            );
            let search = backtrack(input, candidates.clone(), |e| e.kl <= bound);
            let accepted = search.accepted.expect("a candidate inside the bound");
            assert_eq!(accepted.scale, candidates[first_inside].0);
            assert_eq!(accepted.params, candidates[first_inside].1);
            assert!(accepted.evaluation.kl <= bound);
            assert_eq!(search.first.unwrap().kl, kls[0]);
            // Only candidates over the bound: nothing is accepted, and the search says the
            // candidates were finite (a rejected step, not a non-finite one).
            let over: Vec<_> = candidates[..first_inside].to_vec();
            let search = backtrack(input, over, |e| e.kl <= bound);
            assert!(search.accepted.is_none() && search.any_finite);
        });
    }

    #[test]
    fn non_finite_candidates_are_skipped() {
        let p = problem();
        with_input(&p, |input| {
            let mut bad = p.params.clone();
            bad[0] = f64::NAN;
            let search = backtrack(input, [(1.0, bad), (0.5, p.params.clone())], |_| true);
            assert_eq!(search.accepted.unwrap().scale, 0.5);
            let mut inf = p.params.clone();
            inf[1] = f64::INFINITY;
            let search = backtrack(input, [(1.0, inf)], |_| true);
            assert!(search.accepted.is_none() && !search.any_finite);
        });
    }

    /// The KL of the full natural step of `bound` on `p`, measured outside any algorithm.
    fn full_step_kl(p: &Problem, input: &mut UpdateInput<'_, '_>, bound: f64) -> f64 {
        let g = score_gradient(input.forward, input.actions, input.advantages);
        let w = natural_direction(input.forward, &g, 1e-5, 10).x;
        let scale = FullStep::new(input.forward, &w, 1e-5, bound).scale();
        let full: Vec<f64> = input
            .params
            .iter()
            .zip(&w)
            .map(|(p, d)| p + scale * d)
            .collect();
        evaluate(
            &p.net,
            &full,
            &p.inputs,
            &p.actions,
            &p.advantages,
            input.probs_old,
        )
        .kl
    }

    #[test]
    fn trpo_backtracks_past_an_over_bound_full_step_and_tnpg_rejects_it() {
        let p = problem();
        // A bound large enough that the second-order model underestimates the full step's
        // KL on this batch: the full step breaks it.
        let bound = [0.05, 0.1, 0.2, 0.5, 1.0, 2.0]
            .into_iter()
            .find(|&b| with_input(&p, |input| full_step_kl(&p, input, b)) > b)
            .expect("some full step breaks its bound");
        for algo in [Algo::Trpo, Algo::Tnpg] {
            let config = AlgorithmConfig {
                algo,
                kl_bound: bound,
                ..AlgorithmConfig::default()
            };
            with_input(&p, |input| {
                let outcome = crate::trpo::step(input, &config, 1.0);
                match algo {
                    Algo::Trpo => {
                        assert!(
                            outcome.line_search_ok && outcome.step_scale < 1.0,
                            "{outcome:?}"
                        );
                        let params = outcome.params.unwrap();
                        let kl = evaluate(
                            &p.net,
                            &params,
                            &p.inputs,
                            &p.actions,
                            &p.advantages,
                            input.probs_old,
                        )
                        .kl;
                        assert!(kl <= bound, "{kl}");
                    }
                    _ => assert!(
                        outcome.params.is_none() && !outcome.line_search_ok,
                        "{outcome:?}"
                    ),
                }
            });
        }
    }

    #[test]
    fn the_full_step_eta_is_the_reciprocal_of_the_scale_up_to_the_guard() {
        let step = FullStep {
            w_fisher_w: 0.37,
            kl_bound: 0.01,
        };
        assert!((step.eta() * step.scale() - 1.0).abs() < 1e-7);
        let zero = FullStep {
            w_fisher_w: 0.0,
            kl_bound: 0.01,
        };
        assert_eq!(zero.eta(), 0.0);
        assert!(zero.scale().is_finite());
    }
}
