//! (mu/mu_w, lambda)-CMA-ES with Hansen's default constants (N. Hansen, "The CMA Evolution
//! Strategy: A Tutorial", 2016, Table 1 and the pseudo-code of its Appendix C), in two
//! forms: the full covariance (P x P, its eigendecomposition refreshed lazily, every
//! `lambda / (c1 + cmu) / P / 10` evaluations, as the tutorial's code does), and the
//! separable variant (diagonal covariance, Ros & Hansen 2008, learning rates scaled by
//! `(P + 2) / 3`), which is what thousands of policy parameters can afford. Fitness is
//! maximised. Every product is sequential: the results do not depend on a thread count.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par, Side};
use protocol::Draw;

/// Hansen's constants for dimension `n` and population `lambda`.
#[derive(Clone, Debug, PartialEq)]
pub struct Constants {
    pub lambda: usize,
    pub mu: usize,
    pub weights: Vec<f64>,
    pub mueff: f64,
    pub cc: f64,
    pub cs: f64,
    pub c1: f64,
    pub cmu: f64,
    pub damps: f64,
    pub chi_n: f64,
}

impl Constants {
    pub fn new(n: usize, lambda: Option<usize>, separable: bool) -> Self {
        let nf = n as f64;
        let lambda = lambda
            .unwrap_or(4 + (3.0 * nf.ln()).floor() as usize)
            .max(2);
        let mu = lambda / 2;
        let raw: Vec<f64> = (1..=mu)
            .map(|i| (mu as f64 + 0.5).ln() - (i as f64).ln())
            .collect();
        let total: f64 = raw.iter().sum();
        let weights: Vec<f64> = raw.iter().map(|w| w / total).collect();
        let mueff = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
        let cc = (4.0 + mueff / nf) / (nf + 4.0 + 2.0 * mueff / nf);
        let cs = (mueff + 2.0) / (nf + mueff + 5.0);
        let mut c1 = 2.0 / ((nf + 1.3).powi(2) + mueff);
        let mut cmu =
            (2.0 * (mueff - 2.0 + 1.0 / mueff) / ((nf + 2.0).powi(2) + mueff)).min(1.0 - c1);
        if separable {
            let scale = (nf + 2.0) / 3.0;
            c1 = (c1 * scale).min(1.0);
            cmu = (cmu * scale).min(1.0 - c1);
        }
        let damps = 1.0 + 2.0 * (((mueff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + cs;
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        Self {
            lambda,
            mu,
            weights,
            mueff,
            cc,
            cs,
            c1,
            cmu,
            damps,
            chi_n,
        }
    }
}

/// The covariance and what is derived from it.
#[derive(Clone, Debug, PartialEq)]
pub enum Covariance {
    /// `C = B diag(d)^2 B^T`; `b` and `d` as of the last eigendecomposition.
    Full {
        c: Mat<f64>,
        b: Mat<f64>,
        d: Vec<f64>,
    },
    /// `C = diag(c)`.
    Separable { c: Vec<f64> },
}

/// CMA-ES's whole state: what a checkpoint saves.
#[derive(Clone, Debug, PartialEq)]
pub struct CmaEs {
    pub constants: Constants,
    pub mean: Vec<f64>,
    pub sigma: f64,
    pub pc: Vec<f64>,
    pub ps: Vec<f64>,
    pub covariance: Covariance,
    /// Candidates evaluated so far, and at the last eigendecomposition.
    pub evaluations: u64,
    pub eigen_evaluations: u64,
    pub generation: u64,
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

impl CmaEs {
    pub fn new(mean: Vec<f64>, sigma: f64, lambda: Option<usize>, separable: bool) -> Self {
        let n = mean.len();
        let constants = Constants::new(n, lambda, separable);
        let covariance = if separable {
            Covariance::Separable { c: vec![1.0; n] }
        } else {
            Covariance::Full {
                c: Mat::identity(n, n),
                b: Mat::identity(n, n),
                d: vec![1.0; n],
            }
        };
        Self {
            constants,
            mean,
            sigma,
            pc: vec![0.0; n],
            ps: vec![0.0; n],
            covariance,
            evaluations: 0,
            eigen_evaluations: 0,
            generation: 0,
        }
    }

    pub fn population(&self) -> usize {
        self.constants.lambda
    }

    /// The generation's candidates, `lambda x n` row-major: `m + sigma B (d .* z)`.
    pub fn ask(&self, rng: &mut impl Draw) -> Vec<f64> {
        let n = self.mean.len();
        let lambda = self.constants.lambda;
        // z is drawn candidate by candidate, so its values do not depend on the variant.
        let z: Vec<f64> = (0..lambda * n).map(|_| rng.normal()).collect();
        let mut out = vec![0.0; lambda * n];
        match &self.covariance {
            Covariance::Separable { c } => {
                for k in 0..lambda {
                    for j in 0..n {
                        out[k * n + j] = self.mean[j] + self.sigma * c[j].sqrt() * z[k * n + j];
                    }
                }
            }
            Covariance::Full { b, d, .. } => {
                let dz = Mat::from_fn(n, lambda, |j, k| d[j] * z[k * n + j]);
                let mut y = Mat::<f64>::zeros(n, lambda);
                matmul(
                    y.as_mut(),
                    Accum::Replace,
                    b.as_ref(),
                    dz.as_ref(),
                    1.0,
                    Par::Seq,
                );
                for k in 0..lambda {
                    for j in 0..n {
                        out[k * n + j] = self.mean[j] + self.sigma * y[(j, k)];
                    }
                }
            }
        }
        out
    }

    /// `C^{-1/2} v`.
    fn inverse_sqrt_times(&self, v: &[f64]) -> Vec<f64> {
        match &self.covariance {
            Covariance::Separable { c } => v.iter().zip(c).map(|(x, c)| x / c.sqrt()).collect(),
            Covariance::Full { b, d, .. } => {
                let n = v.len();
                // B diag(1/d) B^T v, reading B column by column (it is column-major; a
                // row walk is a cache miss per element at thousands of parameters). Each
                // output is still summed in the order i = 0, 1, .. from -0.0, as
                // `Iterator::sum` does, so the values are those of the row-wise loop.
                let bt_v: Vec<f64> = (0..n)
                    .map(|i| {
                        let column = b.col_as_slice(i);
                        column.iter().zip(v).map(|(b, v)| b * v).sum::<f64>() / d[i]
                    })
                    .collect();
                let mut out = vec![-0.0; n];
                for (i, scale) in bt_v.iter().enumerate() {
                    for (o, b) in out.iter_mut().zip(b.col_as_slice(i)) {
                        *o += b * scale;
                    }
                }
                out
            }
        }
    }

    /// Updates mean, paths, covariance and step size from the generation's `fitness`
    /// (higher is better).
    pub fn tell(&mut self, candidates: &[f64], fitness: &[f64]) {
        let n = self.mean.len();
        let k = &self.constants;
        let (lambda, mu) = (k.lambda, k.mu);
        let order = super::cem::rank(fitness);
        let old = self.mean.clone();
        // y_i = (x_{i:lambda} - m_old) / sigma for the mu best.
        let ys: Vec<Vec<f64>> = order[..mu]
            .iter()
            .map(|&i| {
                (0..n)
                    .map(|j| (candidates[i * n + j] - old[j]) / self.sigma)
                    .collect()
            })
            .collect();
        let mut step = vec![0.0; n];
        for (w, y) in k.weights.iter().zip(&ys) {
            for j in 0..n {
                step[j] += w * y[j];
            }
        }
        for j in 0..n {
            self.mean[j] = old[j] + self.sigma * step[j];
        }
        self.evaluations += lambda as u64;
        self.generation += 1;

        let whitened = self.inverse_sqrt_times(&step);
        let cs_factor = (k.cs * (2.0 - k.cs) * k.mueff).sqrt();
        for j in 0..n {
            self.ps[j] = (1.0 - k.cs) * self.ps[j] + cs_factor * whitened[j];
        }
        let ps_norm = norm(&self.ps);
        let decay = 1.0 - (1.0 - k.cs).powf(2.0 * self.evaluations as f64 / lambda as f64);
        let hsig = ps_norm / decay.sqrt() / k.chi_n < 1.4 + 2.0 / (n as f64 + 1.0);
        let cc_factor = (k.cc * (2.0 - k.cc) * k.mueff).sqrt();
        for j in 0..n {
            self.pc[j] = (1.0 - k.cc) * self.pc[j] + if hsig { cc_factor * step[j] } else { 0.0 };
        }
        let (c1, cmu, cc) = (k.c1, k.cmu, k.cc);
        let lost = if hsig { 0.0 } else { c1 * cc * (2.0 - cc) };
        let keep = 1.0 - c1 - cmu;
        match &mut self.covariance {
            Covariance::Separable { c } => {
                for j in 0..n {
                    let rank_mu: f64 = k
                        .weights
                        .iter()
                        .zip(&ys)
                        .map(|(w, y)| w * y[j] * y[j])
                        .sum();
                    c[j] = keep * c[j] + c1 * self.pc[j] * self.pc[j] + lost * c[j] + cmu * rank_mu;
                }
            }
            Covariance::Full { c, b, d } => {
                // C = keep C + c1 (pc pc^T + lost' C) + cmu Y W Y^T
                let yw = Mat::from_fn(n, mu, |j, i| ys[i][j] * k.weights[i]);
                let y = Mat::from_fn(n, mu, |j, i| ys[i][j]);
                // In place: a fresh P x P matrix a generation is mostly page faults.
                for s in 0..n {
                    let pc_s = self.pc[s];
                    for (r, x) in c.col_as_slice_mut(s).iter_mut().enumerate() {
                        *x = (keep + lost) * *x + c1 * self.pc[r] * pc_s;
                    }
                }
                matmul(
                    c.as_mut(),
                    Accum::Add,
                    yw.as_ref(),
                    y.transpose(),
                    cmu,
                    Par::Seq,
                );
                let interval = lambda as f64 / (c1 + cmu) / n as f64 / 10.0;
                if (self.evaluations - self.eigen_evaluations) as f64 > interval {
                    self.eigen_evaluations = self.evaluations;
                    let sym = Mat::from_fn(n, n, |r, s| 0.5 * (c[(r, s)] + c[(s, r)]));
                    if let Ok(eig) = sym.self_adjoint_eigen(Side::Lower) {
                        let values = eig.S().column_vector();
                        let fine = (0..n).all(|j| values[j].is_finite() && values[j] > 0.0);
                        if fine {
                            *b = eig.U().to_owned();
                            *d = (0..n).map(|j| values[j].sqrt()).collect();
                            *c = sym;
                        }
                    }
                }
            }
        }
        self.sigma *= ((k.cs / k.damps) * (ps_norm / k.chi_n - 1.0)).exp();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::es::tests::{rosenbrock, sphere};
    use protocol::stream_rng;

    /// Minimises `f` from `start` with `sigma0` until `target` or `budget` evaluations;
    /// returns the best value seen and the evaluations used.
    fn minimise(
        f: fn(&[f64]) -> f64,
        start: Vec<f64>,
        sigma0: f64,
        separable: bool,
        target: f64,
        budget: u64,
    ) -> (f64, u64) {
        let n = start.len();
        let mut es = CmaEs::new(start, sigma0, None, separable);
        let mut best = f64::INFINITY;
        while es.evaluations < budget && best >= target {
            let x = es.ask(&mut stream_rng(5, &[es.generation]));
            let values: Vec<f64> = x.chunks_exact(n).map(f).collect();
            best = values.iter().copied().fold(best, f64::min);
            let fitness: Vec<f64> = values.iter().map(|v| -v).collect();
            es.tell(&x, &fitness);
        }
        (best, es.evaluations)
    }

    const CMU_10: f64 = 0.020_154_282_761_208_37;
    const CC_10: f64 = 0.294_990_383_035_622_25;
    const DAMPS_10: f64 = 1.284_428_587_946_367_5;

    #[test]
    fn hansen_s_constants_for_ten_dimensions() {
        let k = Constants::new(10, None, false);
        assert_eq!((k.lambda, k.mu), (10, 5));
        assert!((k.weights.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        // The tutorial's Table 1 formulas at n = 10, evaluated independently (Python).
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9 * b.abs();
        assert!(close(k.mueff, 3.167_299_281_410_701_7), "{}", k.mueff);
        assert!(close(k.cs, 0.284_428_587_946_367_44), "{}", k.cs);
        assert!(close(k.c1, 0.015_283_824_524_751_714), "{}", k.c1);
        assert!(close(k.cmu, CMU_10), "{}", k.cmu);
        assert!(close(k.cc, CC_10), "{}", k.cc);
        assert!(close(k.damps, DAMPS_10), "{}", k.damps);
    }

    #[test]
    fn cma_es_solves_the_30_dimensional_sphere() {
        let (best, used) = minimise(sphere, vec![1.0; 30], 0.5, false, 1e-10, 200_000);
        assert!(best < 1e-10, "f = {best} after {used} evaluations");
    }

    #[test]
    fn cma_es_solves_the_20_dimensional_rosenbrock() {
        let (best, used) = minimise(rosenbrock, vec![0.0; 20], 0.5, false, 1e-8, 200_000);
        assert!(best < 1e-8, "f = {best} after {used} evaluations");
    }

    #[test]
    fn separable_cma_es_solves_the_30_dimensional_sphere() {
        let (best, used) = minimise(sphere, vec![1.0; 30], 0.5, true, 1e-10, 200_000);
        assert!(best < 1e-10, "f = {best} after {used} evaluations");
    }
}
