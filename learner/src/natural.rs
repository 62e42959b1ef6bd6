//! The natural-gradient machinery COPS-CG, TRPO and TNPG share (docs/algorithms.md Section 1):
//! the policy gradient, the exact Fisher-vector product, conjugate gradient, and the
//! evaluation of a candidate step (surrogate, KL, entropy) on the batch.
//!
//! Everything is built from the network's three batched primitives at the old parameters:
//! forward, JVP and VJP. Per-state reductions run sequentially in state order, and the VJP
//! sums its chunks in order, so every result is independent of the thread count.

use protocol::Network;
use protocol::network::Forward;

/// `g = (1/N) sum_i J_i^T c_i` with `c_i = weight_i (e_{a_i} - p_i)`: the gradient of
/// `mean_i weight_i log pi(a_i|x_i)` (with `weight = A`, the policy gradient).
pub fn score_gradient(fwd: &mut Forward<'_>, actions: &[u32], weights: &[f64]) -> Vec<f64> {
    let a = fwd.network().n_actions();
    let n = fwd.len();
    let mut cot = vec![0.0; n * a];
    for i in 0..n {
        let p = &fwd.probs()[i * a..(i + 1) * a];
        let c = &mut cot[i * a..(i + 1) * a];
        let w = weights[i] / n as f64;
        for k in 0..a {
            c[k] = -w * p[k];
        }
        c[actions[i] as usize] += w;
    }
    fwd.vjp(&cot)
}

/// The gradient of the mean entropy `(1/N) sum_i H(pi(.|x_i))`:
/// `dH/dz_k = -p_k (log p_k + H)`.
pub fn entropy_gradient(fwd: &mut Forward<'_>) -> Vec<f64> {
    let a = fwd.network().n_actions();
    let n = fwd.len();
    let mut cot = vec![0.0; n * a];
    for (p, c) in fwd.probs().chunks_exact(a).zip(cot.chunks_exact_mut(a)) {
        let h = entropy(p);
        for k in 0..a {
            c[k] = -p[k] * (safe_ln(p[k]) + h) / n as f64;
        }
    }
    fwd.vjp(&cot)
}

/// `(F + damping I) v` with `F = (1/N) sum_i J_i^T (diag p_i - p_i p_i^T) J_i`, exact for a
/// softmax policy (thesis Appendix B).
pub fn fisher_vector_product(fwd: &mut Forward<'_>, v: &[f64], damping: f64) -> Vec<f64> {
    let a = fwd.network().n_actions();
    let n = fwd.len();
    let mut u = vec![0.0; n * a];
    fwd.jvp(v, &mut u);
    for (p, ui) in fwd.probs().chunks_exact(a).zip(u.chunks_exact_mut(a)) {
        let mean: f64 = p.iter().zip(ui.iter()).map(|(p, u)| p * u).sum();
        for k in 0..a {
            ui[k] = p[k] * (ui[k] - mean) / n as f64;
        }
    }
    let mut fv = fwd.vjp(&u);
    for (f, x) in fv.iter_mut().zip(v) {
        *f += damping * x;
    }
    fv
}

/// What conjugate gradient returns: the solution and the final squared residual.
#[derive(Clone, Debug)]
pub struct CgSolution {
    pub x: Vec<f64>,
    pub residual: f64,
    pub iterations: usize,
}

/// Solves `A x = b` for a symmetric positive-definite `A` given as a product, from x0 = 0,
/// for at most `iters` iterations or until `r^T r < 1e-10` (rllab's `krylov.cg`).
pub fn conjugate_gradient(
    mut apply: impl FnMut(&[f64]) -> Vec<f64>,
    b: &[f64],
    iters: usize,
) -> CgSolution {
    const RESIDUAL_TOLERANCE: f64 = 1e-10;
    let mut x = vec![0.0; b.len()];
    let mut r = b.to_vec();
    let mut p = b.to_vec();
    let mut rr = dot(&r, &r);
    let mut iterations = 0;
    while iterations < iters && rr >= RESIDUAL_TOLERANCE {
        let z = apply(&p);
        let pz = dot(&p, &z);
        if pz <= 0.0 || !pz.is_finite() {
            break;
        }
        let alpha = rr / pz;
        for i in 0..x.len() {
            x[i] += alpha * p[i];
            r[i] -= alpha * z[i];
        }
        let rr_new = dot(&r, &r);
        let mu = rr_new / rr;
        for i in 0..p.len() {
            p[i] = r[i] + mu * p[i];
        }
        rr = rr_new;
        iterations += 1;
    }
    CgSolution {
        x,
        residual: rr,
        iterations,
    }
}

/// The natural direction `w = (F + damping I)^{-1} g` by `iters` CG iterations on the
/// Fisher-vector product at the forward pass's parameters.
pub fn natural_direction(
    fwd: &mut Forward<'_>,
    g: &[f64],
    damping: f64,
    iters: usize,
) -> CgSolution {
    conjugate_gradient(|v| fisher_vector_product(fwd, v, damping), g, iters)
}

pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `ln p`, floored so that a probability that underflowed to 0 stays finite.
#[inline]
pub fn safe_ln(p: f64) -> f64 {
    p.max(1e-300).ln()
}

/// The entropy of a distribution.
pub fn entropy(p: &[f64]) -> f64 {
    -p.iter()
        .map(|&q| if q > 0.0 { q * q.ln() } else { 0.0 })
        .sum::<f64>()
}

/// `KL(p || q)`.
pub fn kl(p: &[f64], q: &[f64]) -> f64 {
    p.iter()
        .zip(q)
        .map(|(&a, &b)| {
            if a > 0.0 {
                a * (a.ln() - safe_ln(b))
            } else {
                0.0
            }
        })
        .sum()
}

/// A candidate policy on the batch, against the old one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Evaluation {
    /// `mean_i pi(a_i|x_i) / pi_old(a_i|x_i) * A_i`.
    pub surrogate: f64,
    /// `mean_i KL(pi_old || pi)`.
    pub kl: f64,
    /// `mean_i H(pi(.|x_i))`.
    pub entropy: f64,
    /// Whether every number is finite.
    pub finite: bool,
}

/// Evaluates `params` on the batch: the old probabilities are `probs_old` (`N x A`).
pub fn evaluate(
    net: &Network,
    params: &[f64],
    inputs: &[f32],
    actions: &[u32],
    advantages: &[f64],
    probs_old: &[f64],
) -> Evaluation {
    use rayon::prelude::*;
    const STATES_PER_CHUNK: usize = 512;
    let fwd = net.forward(params, inputs);
    let a = net.n_actions();
    let n = fwd.len();
    // Per-chunk sums, combined in chunk order: the same bits for any thread count.
    let partial: Vec<[f64; 3]> = fwd
        .probs()
        .par_chunks(STATES_PER_CHUNK * a)
        .enumerate()
        .map(|(c, probs)| {
            let mut sums = [0.0; 3];
            for (k, p) in probs.chunks_exact(a).enumerate() {
                let i = c * STATES_PER_CHUNK + k;
                let q = &probs_old[i * a..(i + 1) * a];
                let act = actions[i] as usize;
                sums[0] += p[act] / q[act] * advantages[i];
                sums[1] += kl(q, p);
                sums[2] += entropy(p);
            }
            sums
        })
        .collect();
    let (mut surrogate, mut kl_sum, mut h_sum) = (0.0, 0.0, 0.0);
    for s in &partial {
        surrogate += s[0];
        kl_sum += s[1];
        h_sum += s[2];
    }
    let nf = n as f64;
    let e = Evaluation {
        surrogate: surrogate / nf,
        kl: kl_sum / nf,
        entropy: h_sum / nf,
        finite: true,
    };
    Evaluation {
        finite: e.surrogate.is_finite() && e.kl.is_finite() && e.entropy.is_finite(),
        ..e
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::network::MlpConfig;
    use protocol::{Draw, NetworkConfig, stream_rng};

    fn tiny() -> (Network, Vec<f64>, Vec<f32>) {
        let net =
            Network::new(&NetworkConfig::Mlp(MlpConfig { hidden: vec![4, 3] }), 5, 3).unwrap();
        let mut rng = stream_rng(1, &[]);
        let params = (0..net.n_params())
            .map(|_| rng.unit() * 2.0 - 1.0)
            .collect();
        let inputs = (0..40 * 5)
            .map(|_| [-1.0, 0.0, 1.0][rng.below(3) as usize])
            .collect();
        (net, params, inputs)
    }

    /// The Jacobian of every state's logits, `J_i` (A x P), by JVPs on the unit vectors.
    fn jacobians(net: &Network, params: &[f64], inputs: &[f32]) -> Vec<Vec<f64>> {
        let mut fwd = net.forward(params, inputs);
        let (n, a, p) = (fwd.len(), net.n_actions(), net.n_params());
        let mut jac = vec![vec![0.0; a * p]; n];
        let mut e = vec![0.0; p];
        let mut out = vec![0.0; n * a];
        for k in 0..p {
            e[k] = 1.0;
            fwd.jvp(&e, &mut out);
            e[k] = 0.0;
            for i in 0..n {
                for r in 0..a {
                    jac[i][r * p + k] = out[i * a + r];
                }
            }
        }
        jac
    }

    #[test]
    fn the_fisher_vector_product_equals_the_explicit_fisher_matrix() {
        let (net, params, inputs) = tiny();
        let jac = jacobians(&net, &params, &inputs);
        let fwd_probs = net.forward(&params, &inputs).probs().to_vec();
        let (n, a, p) = (jac.len(), net.n_actions(), net.n_params());
        // F = (1/N) sum_i J_i^T (diag p_i - p_i p_i^T) J_i, formed entry by entry.
        let mut f = vec![0.0; p * p];
        for i in 0..n {
            let pi = &fwd_probs[i * a..(i + 1) * a];
            for r in 0..a {
                for s in 0..a {
                    let m = if r == s { pi[r] } else { 0.0 } - pi[r] * pi[s];
                    for k in 0..p {
                        let jk = jac[i][r * p + k] * m / n as f64;
                        for l in 0..p {
                            f[k * p + l] += jk * jac[i][s * p + l];
                        }
                    }
                }
            }
        }
        let mut rng = stream_rng(2, &[]);
        let v: Vec<f64> = (0..p).map(|_| rng.unit() - 0.5).collect();
        let mut fwd = net.forward(&params, &inputs);
        let fv = fisher_vector_product(&mut fwd, &v, 0.1);
        for k in 0..p {
            let explicit: f64 = (0..p).map(|l| f[k * p + l] * v[l]).sum::<f64>() + 0.1 * v[k];
            assert!(
                (explicit - fv[k]).abs() < 1e-12 * (1.0 + explicit.abs()),
                "{k}"
            );
        }
    }

    #[test]
    fn the_score_gradient_matches_finite_differences_of_the_weighted_log_likelihood() {
        let (net, params, inputs) = tiny();
        let n = inputs.len() / 5;
        let actions: Vec<u32> = (0..n).map(|i| (i % 3) as u32).collect();
        let weights: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let objective = |p: &[f64]| -> f64 {
            let fwd = net.forward(p, &inputs);
            (0..n)
                .map(|i| weights[i] * fwd.probs()[i * 3 + actions[i] as usize].ln())
                .sum::<f64>()
                / n as f64
        };
        let g = score_gradient(&mut net.forward(&params, &inputs), &actions, &weights);
        let h = entropy_gradient(&mut net.forward(&params, &inputs));
        let mean_entropy = |p: &[f64]| -> f64 {
            let fwd = net.forward(p, &inputs);
            fwd.probs().chunks(3).map(entropy).sum::<f64>() / n as f64
        };
        for k in [0, 7, 20, net.n_params() - 1] {
            let mut p = params.clone();
            p[k] += 1e-6;
            let (up, hup) = (objective(&p), mean_entropy(&p));
            p[k] -= 2e-6;
            let (down, hdown) = (objective(&p), mean_entropy(&p));
            assert!(((up - down) / 2e-6 - g[k]).abs() < 1e-7, "score {k}");
            assert!(((hup - hdown) / 2e-6 - h[k]).abs() < 1e-7, "entropy {k}");
        }
    }

    #[test]
    fn conjugate_gradient_solves_a_random_spd_system() {
        let n = 30;
        let mut rng = stream_rng(3, &[]);
        let m: Vec<f64> = (0..n * n).map(|_| rng.unit() - 0.5).collect();
        // A = M^T M + I is SPD.
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = (0..n).map(|k| m[k * n + i] * m[k * n + j]).sum::<f64>()
                    + if i == j { 1.0 } else { 0.0 };
            }
        }
        let b: Vec<f64> = (0..n).map(|_| rng.unit()).collect();
        let apply = |v: &[f64]| {
            (0..n)
                .map(|i| dot(&a[i * n..(i + 1) * n], v))
                .collect::<Vec<f64>>()
        };
        let sol = conjugate_gradient(apply, &b, 200);
        assert!(sol.residual < 1e-10);
        let ax = apply(&sol.x);
        for i in 0..n {
            assert!((ax[i] - b[i]).abs() < 1e-5);
        }
        // Ten iterations stop early with the residual reported.
        let short = conjugate_gradient(apply, &b, 3);
        assert_eq!(short.iterations, 3);
        assert!(short.residual > sol.residual);
    }
}
