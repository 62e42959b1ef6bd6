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
