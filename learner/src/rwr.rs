//! Reward-weighted regression as rllab's episodic RWR runs it (docs/algorithms.md Section 5):
//! weights `A - min(A) + 1e-8` of the centred advantages, then 20 L-BFGS iterations that
//! maximise the weighted log-likelihood `mean_i w_i log pi(a_i|x_i)`, starting from the
//! current parameters. L-BFGS with the More-Thuente line search comes from `argmin`.

use argmin::core::{CostFunction, Error, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use protocol::Network;

use crate::natural::{safe_ln, score_gradient};
use crate::update::{UpdateInput, UpdateOutcome};

/// L-BFGS iterations per policy iteration, and its memory.
pub const ITERATIONS: u64 = 20;
const MEMORY: usize = 10;

/// The weights RWR puts on the samples.
pub fn sample_weights(advantages: &[f64]) -> Vec<f64> {
    let min = advantages.iter().copied().fold(f64::INFINITY, f64::min);
    advantages.iter().map(|a| a - min + 1e-8).collect()
}

/// `-mean_i w_i log pi_theta(a_i|x_i)` and its gradient, for argmin (which minimises).
struct WeightedLikelihood<'a> {
    net: &'a Network,
    inputs: &'a [f32],
    actions: &'a [u32],
    weights: &'a [f64],
}

impl WeightedLikelihood<'_> {
    /// `mean_i w_i log pi(a_i|x_i)` at `params`.
    pub fn value(&self, params: &[f64]) -> f64 {
        let fwd = self.net.forward(params, self.inputs);
        let a = self.net.n_actions();
        let n = self.actions.len();
        (0..n)
            .map(|i| self.weights[i] * safe_ln(fwd.probs()[i * a + self.actions[i] as usize]))
            .sum::<f64>()
            / n as f64
    }
}

impl CostFunction for WeightedLikelihood<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, params: &Self::Param) -> Result<f64, Error> {
        Ok(-self.value(params))
    }
}

impl Gradient for WeightedLikelihood<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;

    fn gradient(&self, params: &Self::Param) -> Result<Vec<f64>, Error> {
        let mut fwd = self.net.forward(params, self.inputs);
        let g = score_gradient(&mut fwd, self.actions, self.weights);
        Ok(g.into_iter().map(|v| -v).collect())
    }
}

/// One RWR step. `entropy_old` is the old policy's mean entropy.
pub fn step(input: &mut UpdateInput<'_, '_>, entropy_old: f64) -> UpdateOutcome {
    let weights = sample_weights(input.advantages);
    let problem = WeightedLikelihood {
        net: input.net,
        inputs: input.inputs,
        actions: input.actions,
        weights: &weights,
    };
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), MEMORY);
    let result = Executor::new(problem, solver)
        .configure(|state| state.param(input.params.to_vec()).max_iters(ITERATIONS))
        .run();
    let Ok(result) = result else {
        return UpdateOutcome::rejected(entropy_old, f64::NAN, true);
    };
    let Some(candidate) = result.state.best_param.clone() else {
        return UpdateOutcome::rejected(entropy_old, f64::NAN, true);
    };
    let e = input.evaluate(&candidate);
    if !e.finite || !candidate.iter().all(|v| v.is_finite()) {
        return UpdateOutcome::rejected(entropy_old, f64::NAN, true);
    }
    UpdateOutcome::plain_step(candidate, &e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{NetworkConfig, stream_rng};

    #[test]
    fn the_weights_are_non_negative_and_keep_the_order_of_the_advantages() {
        let w = sample_weights(&[0.5, -2.0, 1.0]);
        assert_eq!(w, vec![2.5 + 1e-8, 1e-8, 3.0 + 1e-8]);
    }

    #[test]
    fn an_rwr_step_increases_the_weighted_log_likelihood() {
        let net = Network::new(&NetworkConfig::default(), 4, 3).unwrap();
        let params = net.init(&mut stream_rng(3, &[9]));
        let n = 40;
        let inputs: Vec<f32> = (0..n * 4)
            .map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0)
            .collect();
        let actions: Vec<u32> = (0..n as u32).map(|i| (i * 5) % 3).collect();
        let advantages: Vec<f64> = (0..n).map(|i| ((i * 3 % 7) as f64 - 3.0) / 2.0).collect();
        let mut fwd = net.forward(&params, &inputs);
        let probs_old = fwd.probs().to_vec();
        let mut input = UpdateInput {
            net: &net,
            params: &params,
            inputs: &inputs,
            actions: &actions,
            advantages: &advantages,
            forward: &mut fwd,
            probs_old: &probs_old,
        };
        let outcome = step(&mut input, 1.0);
        let new = outcome.params.expect("a step");
        let weights = sample_weights(&advantages);
        let objective = WeightedLikelihood {
            net: &net,
            inputs: &inputs,
            actions: &actions,
            weights: &weights,
        };
        let (before, after) = (objective.value(&params), objective.value(&new));
        assert!(after > before + 1e-3, "{before} -> {after}");
    }
}
