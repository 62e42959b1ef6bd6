//! VPG / REINFORCE as rllab runs it (docs/algorithms.md Section 5): one Adam step per iteration
//! on `-mean(log pi(a|x) A)`. Adam's moments and step count carry over from iteration to
//! iteration, so they are learner state (and go into checkpoints).

use crate::adam::Adam;
use crate::config::AlgorithmConfig;
use crate::natural::score_gradient;
use crate::update::{UpdateInput, UpdateOutcome};

/// One VPG step. `entropy_old` is the old policy's mean entropy.
pub fn step(
    input: &mut UpdateInput<'_, '_>,
    config: &AlgorithmConfig,
    adam: &mut Adam,
    entropy_old: f64,
) -> UpdateOutcome {
    let g = score_gradient(input.forward, input.actions, input.advantages);
    if !g.iter().all(|v| v.is_finite()) {
        return UpdateOutcome::rejected(entropy_old, f64::NAN, true);
    }
    // Adam's moments only move when the step is taken.
    let mut trial = adam.clone();
    let mut candidate = input.params.to_vec();
    trial.step(&mut candidate, &g, config.learning_rate);
    let e = input.evaluate(&candidate);
    if !e.finite || !candidate.iter().all(|v| v.is_finite()) {
        return UpdateOutcome::rejected(entropy_old, f64::NAN, true);
    }
    *adam = trial;
    UpdateOutcome::plain_step(candidate, &e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::natural::safe_ln;
    use protocol::{Network, NetworkConfig, stream_rng};

    /// A small network, parameters and a batch with made-up advantages.
    fn problem() -> (Network, Vec<f64>, Vec<f32>, Vec<u32>, Vec<f64>) {
        let net = Network::new(&NetworkConfig::default(), 4, 3).unwrap();
        let params = net.init(&mut stream_rng(3, &[9]));
        let n = 6;
        let inputs: Vec<f32> = (0..n * 4)
            .map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0)
            .collect();
        let actions: Vec<u32> = (0..n as u32).map(|i| i % 3).collect();
        let advantages: Vec<f64> = (0..n).map(|i| i as f64 - 2.5).collect();
        (net, params, inputs, actions, advantages)
    }

    /// `mean_i A_i log pi(a_i|x_i)`: VPG's objective.
    fn objective(
        net: &Network,
        params: &[f64],
        inputs: &[f32],
        actions: &[u32],
        adv: &[f64],
    ) -> f64 {
        let fwd = net.forward(params, inputs);
        let a = net.n_actions();
        let n = actions.len();
        (0..n)
            .map(|i| adv[i] * safe_ln(fwd.probs()[i * a + actions[i] as usize]))
            .sum::<f64>()
            / n as f64
    }

    #[test]
    fn the_vpg_gradient_matches_finite_differences_of_its_objective() {
        let (net, params, inputs, actions, adv) = problem();
        let mut fwd = net.forward(&params, &inputs);
        let g = score_gradient(&mut fwd, &actions, &adv);
        let h = 1e-6;
        // Every parameter of the last layers and a spread of the first.
        for j in (0..net.n_params()).step_by(7) {
            let mut up = params.clone();
            let mut down = params.clone();
            up[j] += h;
            down[j] -= h;
            let fd = (objective(&net, &up, &inputs, &actions, &adv)
                - objective(&net, &down, &inputs, &actions, &adv))
                / (2.0 * h);
            assert!(
                (fd - g[j]).abs() <= 1e-6 * (1.0 + fd.abs()),
                "parameter {j}: finite differences {fd}, gradient {}",
                g[j]
            );
        }
    }

    #[test]
    fn one_vpg_step_is_an_adam_step_that_raises_the_objective() {
        let (net, params, inputs, actions, adv) = problem();
        let mut fwd = net.forward(&params, &inputs);
        let probs_old = fwd.probs().to_vec();
        let g = score_gradient(&mut fwd, &actions, &adv);
        let mut input = UpdateInput {
            net: &net,
            params: &params,
            inputs: &inputs,
            actions: &actions,
            advantages: &adv,
            forward: &mut fwd,
            probs_old: &probs_old,
        };
        let config = AlgorithmConfig::default();
        let mut adam = Adam::new(net.n_params());
        let outcome = step(&mut input, &config, &mut adam, 1.0);
        let new = outcome.params.unwrap();
        // Adam's first step moves every parameter by lr * g / (|g| + eps): about lr * sign(g).
        for j in 0..net.n_params() {
            let expected =
                params[j] + config.learning_rate * g[j] / (g[j].abs() + crate::adam::EPSILON);
            assert!((new[j] - expected).abs() < 1e-12, "parameter {j}");
        }
        assert_eq!(adam.steps, 1);
        assert!(
            objective(&net, &new, &inputs, &actions, &adv)
                > objective(&net, &params, &inputs, &actions, &adv)
        );
        assert!(outcome.kl > 0.0 && outcome.kl < 1e-2, "{}", outcome.kl);
    }
}
