//! Baselines subtracted from the Monte-Carlo returns (docs/algorithms.md Section 2).
//!
//! * `none`: the returns themselves (the centring still acts as a constant baseline).
//! * `linear`: rllab's LinearFeatureBaseline, ridge regression on
//!   `[clip(x), clip(x)^2, t/100, (t/100)^2, (t/100)^3, 1]`, fitted on the previous
//!   iteration's batch (zero before the first fit).
//! * `compatible`: the action-independent part of the compatible approximation,
//!   `V_v(x) = p(x) . (J(x) v)`, with v fitted on the current batch by Adam (batch 32,
//!   lr 1e-3, 4710 steps, L2 `baseline_l2`), warm-started from the previous v.
//! * `value`: a value network of the policy's architecture (its own parameters, a linear
//!   output and a bias), predicting with the fit of the previous batch, then fitted on this
//!   batch's returns, standardised, by Adam (minibatches of 64, lr 1e-3, 5 epochs).

use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use protocol::{Draw, Network, StreamRng};

use crate::adam::Adam;
use crate::batch::IterationBatch;
use crate::checkpoint::{CheckpointError, TensorReader, TensorWriter};
use crate::config::{BaselineFit, BaselineKind};

/// A baseline and what it carries from one iteration to the next.
#[derive(Clone, Debug, PartialEq)]
pub enum Baseline {
    None,
    Linear {
        coefficients: Option<Vec<f64>>,
    },
    Compatible {
        v: Vec<f64>,
        fit: BaselineFit,
    },
    /// `params`: the value network's, then its bias; `None` before the first fit.
    /// `scale`: the mean and std of the returns it was fitted to (it predicts
    /// `mean + std * output`).
    Value {
        params: Option<Vec<f64>>,
        scale: [f64; 2],
    },
}

/// Adam settings of the compatible fit (thesis Appendix B).
pub const ADAM_BATCH: usize = 32;
pub const ADAM_LEARNING_RATE: f64 = 1e-3;
pub const ADAM_STEPS: usize = 4710;

/// Adam settings of the value network's fit (OpenAI baselines' TRPO: minibatches of 64,
/// lr 1e-3, 5 epochs over the batch).
pub const VALUE_BATCH: usize = 64;
pub const VALUE_LEARNING_RATE: f64 = 1e-3;
pub const VALUE_EPOCHS: usize = 5;

impl Baseline {
    pub fn new(kind: BaselineKind, fit: BaselineFit, n_params: usize) -> Self {
        match kind {
            BaselineKind::None => Self::None,
            BaselineKind::Linear => Self::Linear { coefficients: None },
            BaselineKind::Compatible => Self::Compatible {
                v: vec![0.0; n_params],
                fit,
            },
            BaselineKind::Value => Self::Value {
                params: None,
                scale: [0.0, 1.0],
            },
        }
    }

    /// The baseline value of every step of `batch`, and the fit for the next iteration.
    /// `returns` are the Monte-Carlo returns; `rng` orders the compatible fit's minibatches.
    pub fn values(
        &mut self,
        batch: &IterationBatch,
        returns: &[f64],
        net: &Network,
        params: &[f64],
        l2: f64,
        rng: &mut StreamRng,
    ) -> Vec<f64> {
        match self {
            Self::None => vec![0.0; batch.len()],
            Self::Linear { coefficients } => {
                let features = linear_features(batch);
                let k = features.ncols();
                let values = match coefficients {
                    None => vec![0.0; batch.len()],
                    Some(c) => (0..batch.len())
                        .map(|i| (0..k).map(|j| features[(i, j)] * c[j]).sum())
                        .collect(),
                };
                *coefficients = fit_ridge(&features, returns).or(coefficients.take());
                values
            }
            Self::Compatible { v, fit } => {
                let predict = |v: &[f64]| -> Vec<f64> {
                    let mut fwd = net.forward(params, &batch.inputs);
                    let a = net.n_actions();
                    let mut u = vec![0.0; batch.len() * a];
                    fwd.jvp(v, &mut u);
                    fwd.probs()
                        .chunks_exact(a)
                        .zip(u.chunks_exact(a))
                        .map(|(p, u)| p.iter().zip(u).map(|(p, u)| p * u).sum())
                        .collect()
                };
                match fit {
                    BaselineFit::Current => {
                        fit_compatible(v, batch, returns, net, params, l2, rng);
                        predict(v)
                    }
                    BaselineFit::Previous => {
                        let values = predict(v);
                        fit_compatible(v, batch, returns, net, params, l2, rng);
                        values
                    }
                }
            }
            Self::Value { params, scale } => {
                let value_net = value_network(net);
                let values = match params {
                    None => vec![0.0; batch.len()],
                    Some(p) => predict_value(&value_net, p, *scale, &batch.inputs),
                };
                let p = params.get_or_insert_with(|| {
                    let mut p = value_net.init(rng);
                    p.push(0.0);
                    p
                });
                *scale = fit_value(&value_net, p, &batch.inputs, returns, rng);
                values
            }
        }
    }
}

/// The value network: the policy's architecture with two outputs, of which the first is
/// the value (a network has at least two); its own parameters follow with a bias.
pub(crate) fn value_network(policy: &Network) -> Network {
    Network::new(policy.config(), policy.input_dim(), 2)
        .expect("the policy's own architecture with two outputs is a valid network")
}

/// `mean + std * (output_0 + bias)` for every state of `inputs`.
fn predict_value(net: &Network, params: &[f64], [mean, std]: [f64; 2], inputs: &[f32]) -> Vec<f64> {
    let (weights, bias) = params.split_at(net.n_params());
    let fwd = net.forward(weights, inputs);
    fwd.logits()
        .chunks_exact(2)
        .map(|l| mean + std * (l[0] + bias[0]))
        .collect()
}

/// Adam on the mean squared error against the standardised returns, in shuffled
/// minibatches; returns the scale the fit used.
fn fit_value(
    net: &Network,
    params: &mut [f64],
    inputs: &[f32],
    returns: &[f64],
    rng: &mut StreamRng,
) -> [f64; 2] {
    let n = returns.len();
    let d = net.input_dim();
    let mean = returns.iter().sum::<f64>() / n as f64;
    let var = returns.iter().map(|q| (q - mean) * (q - mean)).sum::<f64>() / n as f64;
    // A batch of equal returns: any std fits; 1 keeps the network's outputs as they are.
    let std = if var.sqrt() > 1e-8 { var.sqrt() } else { 1.0 };
    let mut adam = Adam::new(params.len());
    let mut order: Vec<usize> = (0..n).collect();
    let mut rows = Vec::with_capacity(VALUE_BATCH * d);
    let mut cot = vec![0.0; VALUE_BATCH * 2];
    let mut g = vec![0.0; params.len()];
    for _ in 0..VALUE_EPOCHS {
        // Fisher-Yates from the iteration's baseline stream.
        for i in (1..n).rev() {
            order.swap(i, rng.below(i as u32 + 1) as usize);
        }
        for picked in order.chunks(VALUE_BATCH) {
            rows.clear();
            for &i in picked {
                rows.extend_from_slice(&inputs[i * d..(i + 1) * d]);
            }
            let (weights, bias) = params.split_at(net.n_params());
            let mut fwd = net.forward(weights, &rows);
            let m = picked.len();
            let mut bias_grad = 0.0;
            for (b, &i) in picked.iter().enumerate() {
                let target = (returns[i] - mean) / std;
                let residual = 2.0 * (fwd.logits()[2 * b] + bias[0] - target) / m as f64;
                cot[2 * b] = residual;
                cot[2 * b + 1] = 0.0;
                bias_grad += residual;
            }
            let grad = fwd.vjp(&cot[..2 * m]);
            g[..grad.len()].copy_from_slice(&grad);
            g[grad.len()] = bias_grad;
            adam.step(params, &g, -VALUE_LEARNING_RATE);
        }
    }
    [mean, std]
}

impl Baseline {
    /// Writes its state into a checkpoint (`baseline.linear` or `baseline.compatible_v`);
    /// returns the kind the checkpoint's metadata records.
    pub fn save(&self, out: &mut TensorWriter) -> &'static str {
        match self {
            Baseline::None => "none",
            Baseline::Linear { coefficients } => {
                if let Some(c) = coefficients {
                    out.vector("baseline.linear", c);
                }
                "linear"
            }
            Baseline::Value { params, scale } => {
                if let Some(p) = params {
                    out.vector("baseline.value", p);
                }
                out.vector("baseline.value_scale", scale);
                "value"
            }
            Baseline::Compatible { v, fit } => {
                out.vector("baseline.compatible_v", v);
                match fit {
                    BaselineFit::Current => "compatible-current",
                    BaselineFit::Previous => "compatible-previous",
                }
            }
        }
    }

    /// The baseline of the kind `kind` a checkpoint holds.
    pub fn load(kind: &str, input: &TensorReader<'_>) -> Result<Self, CheckpointError> {
        Ok(match kind {
            "none" => Baseline::None,
            "linear" => Baseline::Linear {
                coefficients: input.vector("baseline.linear")?,
            },
            "compatible-current" | "compatible-previous" => Baseline::Compatible {
                v: input.required("baseline.compatible_v")?,
                fit: if kind == "compatible-current" {
                    BaselineFit::Current
                } else {
                    BaselineFit::Previous
                },
            },
            "value" => {
                let scale = input.required("baseline.value_scale")?;
                let [mean, std] = scale[..] else {
                    return Err(input.error("baseline.value_scale holds 2 values".to_string()));
                };
                Baseline::Value {
                    params: input.vector("baseline.value")?,
                    scale: [mean, std],
                }
            }
            other => return Err(input.error(format!("unknown baseline `{other}`"))),
        })
    }
}

/// rllab's features, one row per step.
fn linear_features(batch: &IterationBatch) -> Mat<f64> {
    let d = batch.input_dim;
    let t = batch.step_in_episode();
    Mat::from_fn(batch.len(), 2 * d + 4, |i, j| {
        if j < 2 * d {
            let x = f64::from(batch.inputs[i * d + j % d]).clamp(-10.0, 10.0);
            if j < d { x } else { x * x }
        } else {
            let s = t[i] as f64 / 100.0;
            [s, s * s, s * s * s, 1.0][j - 2 * d]
        }
    })
}

/// `(F^T F + reg I) c = F^T y`, the ridge multiplied by 10 (up to 5 tries) while the
/// solution is not finite.
fn fit_ridge(features: &Mat<f64>, targets: &[f64]) -> Option<Vec<f64>> {
    let k = features.ncols();
    let gram = features.transpose() * features;
    let y = Mat::from_fn(targets.len(), 1, |i, _| targets[i]);
    let rhs = features.transpose() * &y;
    let mut reg = 1e-5;
    for _ in 0..5 {
        let mut a = gram.clone();
        for j in 0..k {
            a[(j, j)] += reg;
        }
        if let Ok(llt) = a.llt(Side::Lower) {
            let c = llt.solve(&rhs);
            let c: Vec<f64> = (0..k).map(|j| c[(j, 0)]).collect();
            if c.iter().all(|v| v.is_finite()) {
                return Some(c);
            }
        }
        reg *= 10.0;
    }
    None
}

/// Adam on `mean_i (p_i . J_i v - Qhat_i)^2 + l2 |v|^2` over minibatches of the batch.
fn fit_compatible(
    v: &mut [f64],
    batch: &IterationBatch,
    returns: &[f64],
    net: &Network,
    params: &[f64],
    l2: f64,
    rng: &mut StreamRng,
) {
    let (a, p) = (net.n_actions(), v.len());
    let mut adam = Adam::new(p);
    let mut g = vec![0.0; p];
    // The network is evaluated once; each minibatch copies its states' activations.
    let whole = net.forward(params, &batch.inputs);
    let mut picked = [0usize; ADAM_BATCH];
    let mut targets = vec![0.0; ADAM_BATCH];
    let mut u = vec![0.0; ADAM_BATCH * a];
    let mut cot = vec![0.0; ADAM_BATCH * a];
    for _ in 0..ADAM_STEPS {
        for b in 0..ADAM_BATCH {
            let i = rng.below(batch.len() as u32) as usize;
            picked[b] = i;
            targets[b] = returns[i];
        }
        let mut fwd = whole.select(&picked);
        fwd.jvp(v, &mut u);
        for b in 0..ADAM_BATCH {
            let pb = &fwd.probs()[b * a..(b + 1) * a];
            let value: f64 = pb
                .iter()
                .zip(&u[b * a..(b + 1) * a])
                .map(|(p, u)| p * u)
                .sum();
            let residual = 2.0 * (value - targets[b]) / ADAM_BATCH as f64;
            for k in 0..a {
                cot[b * a + k] = residual * pb[k];
            }
        }
        let grad = fwd.vjp(&cot);
        for j in 0..p {
            g[j] = grad[j] + 2.0 * l2 * v[j];
        }
        adam.step(v, &g, -ADAM_LEARNING_RATE);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{BatchMeta, NetworkConfig, SlotBatch, stream_rng};

    /// One episode over the states `inputs` (`input_dim` values each), rewards unused.
    fn one_episode(inputs: &[f32], input_dim: usize) -> IterationBatch {
        let n = inputs.len() / input_dim;
        let slot = SlotBatch {
            meta: BatchMeta::default(),
            input_dim,
            n_actions: 2,
            inputs: inputs.to_vec(),
            actions: vec![0; n],
            rewards: vec![0.0; n],
            terminated: (0..n).map(|i| u8::from(i == n - 1)).collect(),
            truncated: vec![0; n],
            behaviour_probs: vec![0.5; n],
            episode_starts: vec![0],
            observations: vec![protocol::NO_OBSERVATION; n],
            visible: vec![0; n],
        };
        IterationBatch::assemble(&[slot.view()], None)
    }

    /// `n` values of -1 or +1 from the stream at `seed`.
    fn signs(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = stream_rng(seed, &[]);
        (0..n).map(|_| [-1.0, 1.0][rng.below(2) as usize]).collect()
    }

    #[test]
    fn the_linear_baseline_lags_one_iteration_and_then_fits_a_linear_target() {
        // One state feature x in {-1, 1}; returns 3 + 2x: exactly linear in the features.
        let n = 200;
        let inputs: Vec<f32> = (0..n)
            .map(|i| if i % 3 == 0 { 1.0 } else { -1.0 })
            .collect();
        let batch = one_episode(&inputs, 1);
        let returns: Vec<f64> = inputs.iter().map(|&x| 3.0 + 2.0 * f64::from(x)).collect();
        let net = Network::new(&NetworkConfig::default(), 1, 2).unwrap();
        let params = net.init(&mut stream_rng(1, &[]));
        let mut b = Baseline::new(BaselineKind::Linear, BaselineFit::Current, net.n_params());
        let mut rng = stream_rng(2, &[]);
        let first = b.values(&batch, &returns, &net, &params, 0.0, &mut rng);
        assert!(
            first.iter().all(|&v| v == 0.0),
            "no fit before the first batch"
        );
        let second = b.values(&batch, &returns, &net, &params, 0.0, &mut rng);
        for (v, r) in second.iter().zip(&returns) {
            assert!((v - r).abs() < 1e-3, "{v} vs {r}");
        }
    }

    #[test]
    fn the_value_network_lags_one_batch_then_predicts_the_returns() {
        // Returns a nonlinear function of two binary features, on a large scale: the
        // standardisation has to carry the scale, the network the shape.
        let net = Network::new(&NetworkConfig::default(), 2, 3).unwrap();
        let params = net.init(&mut stream_rng(3, &[]));
        let n = 256;
        let inputs = signs(n * 2, 4);
        let batch = one_episode(&inputs, 2);
        let returns: Vec<f64> = (0..n)
            .map(|i| 300.0 + 100.0 * f64::from(inputs[2 * i] * inputs[2 * i + 1]))
            .collect();
        let mut b = Baseline::new(BaselineKind::Value, BaselineFit::Current, net.n_params());
        let first = b.values(
            &batch,
            &returns,
            &net,
            &params,
            0.0,
            &mut stream_rng(5, &[]),
        );
        assert!(
            first.iter().all(|&v| v == 0.0),
            "no fit before the first batch"
        );
        let mut values = first;
        for k in 0..20u64 {
            values = b.values(
                &batch,
                &returns,
                &net,
                &params,
                0.0,
                &mut stream_rng(6 + k, &[]),
            );
        }
        let error = values
            .iter()
            .zip(&returns)
            .map(|(v, r)| (v - r) * (v - r))
            .sum::<f64>()
            / n as f64;
        // The returns' variance is 100^2; the fit explains over 99 % of it.
        assert!(error < 0.01 * 100.0 * 100.0, "mean squared error {error}");
    }

    #[test]
    fn the_compatible_baseline_reduces_the_squared_error_of_the_returns() {
        let net = Network::new(&NetworkConfig::default(), 3, 2).unwrap();
        let params = net.init(&mut stream_rng(3, &[]));
        let n = 64;
        let inputs = signs(n * 3, 4);
        let batch = one_episode(&inputs, 3);
        let returns: Vec<f64> = (0..n).map(|i| f64::from(inputs[i * 3]) * 0.5).collect();
        let fitted = |fit, seed: u64| {
            let mut b = Baseline::new(BaselineKind::Compatible, fit, net.n_params());
            let mut values = Vec::new();
            for k in 0..2u64 {
                values.push(b.values(
                    &batch,
                    &returns,
                    &net,
                    &params,
                    1e-3,
                    &mut stream_rng(seed + k, &[]),
                ));
            }
            values
        };
        let current = fitted(BaselineFit::Current, 5);
        let error: f64 = current[0]
            .iter()
            .zip(&returns)
            .map(|(v, r)| (v - r) * (v - r))
            .sum();
        let baseline_error: f64 = returns.iter().map(|r| r * r).sum();
        assert!(error < 0.5 * baseline_error, "{error} vs {baseline_error}");
        // Fitted on the previous batch: nothing before the first fit, then the v of that fit.
        let previous = fitted(BaselineFit::Previous, 5);
        assert!(previous[0].iter().all(|&v| v == 0.0));
        assert_eq!(previous[1], current[0]);
    }
}
