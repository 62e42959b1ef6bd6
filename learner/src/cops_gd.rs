//! COPS, gradient-descent variant (thesis Algorithm 1; docs/algorithms.md Section 4): instead of
//! `w = (F + lambda I)^{-1} g`, fit the compatible approximation
//! `Ftilde_{w,v}(x, a) = (J(x) w)_a + p(x) . (J(x) v)` to the advantages by least squares with
//! L2 `lambda_reg (|w|^2 + |v|^2)`, with Adam (batch 32, lr 1e-3, 4710 steps, thesis
//! Appendix B), w and v from 0 each iteration and the minibatches drawn from a stream seeded
//! by (seed, iteration). The fitted w then goes through COPS-CG's dual and update.

use protocol::{Draw, Network};

use crate::adam::Adam;

/// The fit's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitSettings {
    pub batch: usize,
    pub learning_rate: f64,
    pub steps: usize,
    pub l2: f64,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            batch: 32,
            learning_rate: 1e-3,
            steps: 4710,
            l2: 1e-3,
        }
    }
}

/// `(w, v)` fitted to `targets` on the states `inputs` with the actions taken, at `params`.
pub fn fit(
    net: &Network,
    params: &[f64],
    inputs: &[f32],
    actions: &[u32],
    targets: &[f64],
    settings: FitSettings,
    rng: &mut impl Draw,
) -> (Vec<f64>, Vec<f64>) {
    let (a, p) = (net.n_actions(), net.n_params());
    let n = actions.len();
    let b = settings.batch;
    // (w, v) as one vector of 2P, with Adam's moments over it.
    let mut x = vec![0.0; 2 * p];
    let mut adam = Adam::new(2 * p);
    let mut g = vec![0.0; 2 * p];
    // The network is evaluated once; each minibatch copies its states' activations.
    let whole = net.forward(params, inputs);
    let mut picked = vec![0usize; b];
    let (mut uw, mut uv) = (vec![0.0; b * a], vec![0.0; b * a]);
    let (mut cot_w, mut cot_v) = (vec![0.0; b * a], vec![0.0; b * a]);
    for _ in 0..settings.steps {
        for k in 0..b {
            let i = rng.below(n as u32) as usize;
            picked[k] = i;
        }
        let mut fwd = whole.select(&picked);
        fwd.jvp(&x[..p], &mut uw);
        fwd.jvp(&x[p..], &mut uv);
        cot_w.fill(0.0);
        for k in 0..b {
            let i = picked[k];
            let probs = &fwd.probs()[k * a..(k + 1) * a];
            let value: f64 = probs
                .iter()
                .zip(&uv[k * a..(k + 1) * a])
                .map(|(p, u)| p * u)
                .sum();
            let prediction = uw[k * a + actions[i] as usize] + value;
            let r = 2.0 * (prediction - targets[i]) / b as f64;
            cot_w[k * a + actions[i] as usize] = r;
            for j in 0..a {
                cot_v[k * a + j] = r * probs[j];
            }
        }
        let gw = fwd.vjp(&cot_w);
        let gv = fwd.vjp(&cot_v);
        for j in 0..2 * p {
            g[j] = if j < p { gw[j] } else { gv[j - p] } + 2.0 * settings.l2 * x[j];
        }
        adam.step(&mut x, &g, -settings.learning_rate);
    }
    let v = x.split_off(p);
    (x, v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::solvers::Solve;
    use faer::{Mat, Side};
    use protocol::network::MlpConfig;
    use protocol::{NetworkConfig, stream_rng};

    #[test]
    fn the_adam_fit_reaches_the_closed_form_least_squares_solution() {
        // A network small enough for the explicit design matrix: 2P columns.
        let net = Network::new(&NetworkConfig::Mlp(MlpConfig { hidden: vec![3] }), 2, 3).unwrap();
        let (p, a) = (net.n_params(), net.n_actions());
        let params = net.init(&mut stream_rng(1, &[]));
        let n = 64;
        let inputs: Vec<f32> = (0..n * 2)
            .map(|i| ((i * 37 % 19) as f32 - 9.0) / 9.0)
            .collect();
        let actions: Vec<u32> = (0..n as u32).map(|i| (i * 7) % 3).collect();
        let targets: Vec<f64> = (0..n).map(|i| ((i * 13 % 7) as f64 - 3.0) / 3.0).collect();
        let settings = FitSettings {
            steps: 20_000,
            ..FitSettings::default()
        };
        let (w, v) = fit(
            &net,
            &params,
            &inputs,
            &actions,
            &targets,
            settings,
            &mut stream_rng(2, &[]),
        );

        // Rows phi_i = [J_i^T e_{a_i}; J_i^T p_i]: the features of Ftilde(x_i, a_i).
        let mut fwd = net.forward(&params, &inputs);
        let mut phi = Mat::<f64>::zeros(n, 2 * p);
        for i in 0..n {
            let mut cot = vec![0.0; n * a];
            cot[i * a + actions[i] as usize] = 1.0;
            let gw = fwd.vjp(&cot);
            let mut cot = vec![0.0; n * a];
            cot[i * a..(i + 1) * a].copy_from_slice(&fwd.probs()[i * a..(i + 1) * a]);
            let gv = fwd.vjp(&cot);
            for j in 0..p {
                phi[(i, j)] = gw[j];
                phi[(i, p + j)] = gv[j];
            }
        }
        // min (1/n)|phi x - y|^2 + l2 |x|^2  <=>  (phi^T phi / n + l2 I) x = phi^T y / n.
        let y = Mat::from_fn(n, 1, |i, _| targets[i]);
        let mut gram = phi.transpose() * &phi * (1.0 / n as f64);
        for j in 0..2 * p {
            gram[(j, j)] += settings.l2;
        }
        let rhs = phi.transpose() * &y * (1.0 / n as f64);
        let exact = gram.llt(Side::Lower).unwrap().solve(&rhs);
        let fitted: Vec<f64> = w.iter().chain(&v).copied().collect();
        // Compare the predictions and the loss, which a near-singular Gram leaves well
        // defined even where single coefficients are not.
        let loss = |x: &dyn Fn(usize) -> f64| {
            let mut total = 0.0;
            for i in 0..n {
                let pred: f64 = (0..2 * p).map(|j| phi[(i, j)] * x(j)).sum();
                total += (pred - targets[i]).powi(2);
            }
            total / n as f64 + settings.l2 * (0..2 * p).map(|j| x(j).powi(2)).sum::<f64>()
        };
        let exact_loss = loss(&|j| exact[(j, 0)]);
        let fitted_loss = loss(&|j| fitted[j]);
        assert!(
            fitted_loss <= exact_loss * 1.02 + 1e-6,
            "Adam's loss {fitted_loss}, closed form {exact_loss}"
        );
        // Minibatch noise at lr 1e-3 keeps Adam near, not at, the optimum: the predictions
        // agree to a few hundredths (targets are of size 1).
        let mut squared = 0.0;
        for i in 0..n {
            let pred =
                |x: &dyn Fn(usize) -> f64| (0..2 * p).map(|j| phi[(i, j)] * x(j)).sum::<f64>();
            squared += (pred(&|j| fitted[j]) - pred(&|j| exact[(j, 0)])).powi(2);
        }
        let rms = (squared / n as f64).sqrt();
        eprintln!("losses: Adam {fitted_loss}, closed form {exact_loss}; prediction rms {rms}");
        assert!(rms < 0.03, "predictions differ by {rms} (rms)");
    }
}
