//! The COPS dual (docs/algorithms.md Section 3.3; thesis Appendix C, equation C.14).
//!
//! With `l_i(a) = log pi_old(a|x_i)`, the compatible advantage `F_i(a)`, the KL bound
//! epsilon and the entropy-loss bound kappa, minimise over eta > 0, omega >= 0
//!
//! ```text
//! G(eta, omega) = eta epsilon + omega kappa - omega mean_i H_i
//!               + (eta + omega) mean_i log sum_a exp((eta l_i(a) + F_i(a)) / (eta + omega))
//! ```
//!
//! With `s_i = (eta l_i + F_i) / (eta + omega)` and `q_i = softmax(s_i)` (the implied new
//! policy), `dG/deta = epsilon - mean KL(q_i || pi_old_i)`, `dG/domega = kappa - mean(H_i -
//! H(q_i))`, and the Hessian is `mean_i Cov_{q_i}(d_i, s_i) / (eta + omega)` over the pair
//! `d_i = s_i - l_i`, `s_i`: positive semi-definite, so G is convex. It is minimised by a
//! projected Newton method with backtracking, in both variables or in one when the other is
//! fixed (`omega = 0` when kappa is infinite; eta fixed after flooring).

use rayon::prelude::*;

/// Bounds of the multipliers.
pub const ETA_MIN: f64 = 1e-8;
pub const ETA_MAX: f64 = 1e8;
pub const OMEGA_MAX: f64 = 1e8;

/// The dual of one batch.
pub struct Dual<'a> {
    /// `log pi_old`, `N x A`.
    log_old: &'a [f64],
    /// The compatible advantage, `N x A`.
    ftilde: &'a [f64],
    n_actions: usize,
    /// `mean_i H(pi_old(.|x_i))`.
    entropy_old: f64,
    kl_bound: f64,
    entropy_loss_bound: f64,
}

/// G and its derivatives at one point, with the implied policy's statistics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DualPoint {
    pub eta: f64,
    pub omega: f64,
    pub value: f64,
    pub grad: [f64; 2],
    pub hessian: [[f64; 2]; 2],
    /// `mean_i KL(q_i || pi_old_i)`.
    pub kl: f64,
    /// `mean_i H(q_i)`.
    pub entropy: f64,
}

/// The dual's solution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DualSolution {
    pub eta: f64,
    pub omega: f64,
    pub kl: f64,
    pub entropy: f64,
    pub value: f64,
    pub iterations: usize,
}

impl<'a> Dual<'a> {
    pub fn new(
        log_old: &'a [f64],
        ftilde: &'a [f64],
        n_actions: usize,
        entropy_old: f64,
        kl_bound: f64,
        entropy_loss_bound: f64,
    ) -> Self {
        assert_eq!(log_old.len(), ftilde.len());
        Self {
            log_old,
            ftilde,
            n_actions,
            entropy_old,
            kl_bound,
            entropy_loss_bound,
        }
    }

    /// Whether the entropy constraint is on (kappa finite).
    pub fn has_entropy_bound(&self) -> bool {
        self.entropy_loss_bound.is_finite()
    }

    /// G, its gradient and Hessian at (eta, omega).
    pub fn at(&self, eta: f64, omega: f64) -> DualPoint {
        let a = self.n_actions;
        let n = self.log_old.len() / a;
        let tau = eta + omega;
        // Per-chunk sums, combined in chunk order: the same bits for any thread count.
        let partial: Vec<[f64; 6]> = self
            .log_old
            .par_chunks(STATES_PER_CHUNK * a)
            .zip(self.ftilde.par_chunks(STATES_PER_CHUNK * a))
            .map(|(l, f)| state_sums(l, f, a, eta, tau))
            .collect();
        let mut sums = [0.0; 6];
        for p in &partial {
            for (s, v) in sums.iter_mut().zip(p) {
                *s += v;
            }
        }
        let [lse_sum, kl_sum, h_sum, var_d, cov_ds, var_s] = sums;
        let nf = n as f64;
        let (lse_mean, kl, entropy) = (lse_sum / nf, kl_sum / nf, h_sum / nf);
        let (value, grad_omega) = if self.has_entropy_bound() {
            (
                eta * self.kl_bound
                    + omega * (self.entropy_loss_bound - self.entropy_old)
                    + tau * lse_mean,
                self.entropy_loss_bound - (self.entropy_old - entropy),
            )
        } else {
            (eta * self.kl_bound + tau * lse_mean, 0.0)
        };
        let scale = 1.0 / (nf * tau);
        DualPoint {
            eta,
            omega,
            value,
            grad: [self.kl_bound - kl, grad_omega],
            hessian: [
                [var_d * scale, cov_ds * scale],
                [cov_ds * scale, var_s * scale],
            ],
            kl,
            entropy,
        }
    }

    /// Minimises G over both multipliers (omega stays 0 when kappa is infinite), starting
    /// from `warm`.
    pub fn solve(&self, warm: (f64, f64)) -> DualSolution {
        let free_omega = self.has_entropy_bound();
        let start = (warm.0, if free_omega { warm.1 } else { 0.0 });
        self.minimise(start, true, free_omega)
    }

    /// Minimises G over omega with eta fixed.
    pub fn solve_omega(&self, eta: f64, warm_omega: f64) -> DualSolution {
        if !self.has_entropy_bound() {
            return self.minimise((eta, 0.0), false, false);
        }
        self.minimise((eta, warm_omega), false, true)
    }

    fn project(x: (f64, f64)) -> (f64, f64) {
        (x.0.clamp(ETA_MIN, ETA_MAX), x.1.clamp(0.0, OMEGA_MAX))
    }

    fn minimise(&self, start: (f64, f64), free_eta: bool, free_omega: bool) -> DualSolution {
        const MAX_ITERATIONS: usize = 200;
        let mut x = Self::project(start);
        if !x.0.is_finite() || !x.1.is_finite() {
            x = (1.0, 0.0);
        }
        let mut point = self.at(x.0, x.1);
        let mut iterations = 0;
        while iterations < MAX_ITERATIONS {
            iterations += 1;
            let g = point.grad;
            let h = point.hessian;
            // Variables at a bound with the gradient pushing outward stay fixed.
            let eta_free =
                free_eta && !((x.0 <= ETA_MIN && g[0] > 0.0) || (x.0 >= ETA_MAX && g[0] < 0.0));
            let omega_free =
                free_omega && !((x.1 <= 0.0 && g[1] > 0.0) || (x.1 >= OMEGA_MAX && g[1] < 0.0));
            let (d0, d1) = newton_direction(g, h, eta_free, omega_free, x);
            if d0 == 0.0 && d1 == 0.0 {
                break;
            }
            // Backtracking on the projected path (Armijo).
            let mut t = 1.0;
            let mut accepted = None;
            for _ in 0..60 {
                let y = Self::project((x.0 + t * d0, x.1 + t * d1));
                let candidate = self.at(y.0, y.1);
                let decrease = g[0] * (y.0 - x.0) + g[1] * (y.1 - x.1);
                if candidate.value.is_finite() && candidate.value <= point.value + 1e-4 * decrease {
                    accepted = Some((y, candidate));
                    break;
                }
                t *= 0.5;
            }
            let Some((y, candidate)) = accepted else {
                break;
            };
            let moved = (y.0 - x.0).abs() / x.0.max(1e-300) + (y.1 - x.1).abs() / (1.0 + x.1);
            let improved = point.value - candidate.value;
            x = y;
            point = candidate;
            if moved < 1e-13 || improved.abs() <= 1e-15 * point.value.abs().max(1e-300) {
                break;
            }
        }
        DualSolution {
            eta: x.0,
            omega: x.1,
            kl: point.kl,
            entropy: point.entropy,
            value: point.value,
            iterations,
        }
    }
}

/// States per parallel chunk of the dual's sums.
const STATES_PER_CHUNK: usize = 512;

/// Sums over the states of one chunk: log-sum-exp, KL(q || pi_old), H(q), and the moments
/// Var d, Cov(d, s), Var s of `d = s - l` and `s` under q.
fn state_sums(log_old: &[f64], ftilde: &[f64], a: usize, eta: f64, tau: f64) -> [f64; 6] {
    let mut s = [0.0f64; MAX_STACK_ACTIONS];
    let mut q = [0.0f64; MAX_STACK_ACTIONS];
    let mut heap_s = Vec::new();
    let mut heap_q = Vec::new();
    let (s, q): (&mut [f64], &mut [f64]) = if a <= MAX_STACK_ACTIONS {
        (&mut s[..a], &mut q[..a])
    } else {
        heap_s.resize(a, 0.0);
        heap_q.resize(a, 0.0);
        (&mut heap_s, &mut heap_q)
    };
    let mut sums = [0.0; 6];
    for (l, f) in log_old.chunks_exact(a).zip(ftilde.chunks_exact(a)) {
        for k in 0..a {
            s[k] = (eta * l[k] + f[k]) / tau;
        }
        let max = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut z = 0.0;
        for k in 0..a {
            q[k] = (s[k] - max).exp();
            z += q[k];
        }
        let lse = max + z.ln();
        for qk in q.iter_mut() {
            *qk /= z;
        }
        // Two-pass moments of d = s - l and s under q.
        let (mut mean_s, mut mean_d) = (0.0, 0.0);
        for k in 0..a {
            mean_s += q[k] * s[k];
            mean_d += q[k] * (s[k] - l[k]);
        }
        for k in 0..a {
            let (ds, dd) = (s[k] - mean_s, s[k] - l[k] - mean_d);
            sums[3] += q[k] * dd * dd;
            sums[4] += q[k] * dd * ds;
            sums[5] += q[k] * ds * ds;
        }
        // KL(q || pi_old) = E_q[log q - l] = E_q[s - l] - lse; H(q) = lse - E_q[s].
        sums[0] += lse;
        sums[1] += mean_d - lse;
        sums[2] += lse - mean_s;
    }
    sums
}

/// Action counts up to this use stack buffers in the dual's inner loop.
const MAX_STACK_ACTIONS: usize = 32;

/// The Newton direction on the free variables, or steepest descent when the Hessian is not
/// positive there. Zero when nothing is free.
fn newton_direction(
    g: [f64; 2],
    h: [[f64; 2]; 2],
    eta_free: bool,
    omega_free: bool,
    x: (f64, f64),
) -> (f64, f64) {
    let one = |g: f64, h: f64, scale: f64| {
        if h > 0.0 && h.is_finite() {
            -g / h
        } else {
            -g * scale.max(1.0)
        }
    };
    match (eta_free, omega_free) {
        (false, false) => (0.0, 0.0),
        (true, false) => (one(g[0], h[0][0], x.0), 0.0),
        (false, true) => (0.0, one(g[1], h[1][1], x.1)),
        (true, true) => {
            let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
            if det > 1e-300 && h[0][0] > 0.0 && det.is_finite() {
                (
                    -(h[1][1] * g[0] - h[0][1] * g[1]) / det,
                    -(h[0][0] * g[1] - h[1][0] * g[0]) / det,
                )
            } else {
                (one(g[0], h[0][0], x.0), one(g[1], h[1][1], x.1))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Draw, stream_rng};

    /// A random problem: N states, A actions, old policies and compatible advantages.
    fn problem(seed: u64, n: usize, a: usize, f_scale: f64) -> (Vec<f64>, Vec<f64>, f64) {
        let mut rng = stream_rng(seed, &[]);
        let mut log_old = vec![0.0; n * a];
        let mut ftilde = vec![0.0; n * a];
        let mut h = 0.0;
        for i in 0..n {
            let z: Vec<f64> = (0..a).map(|_| 2.0 * rng.unit() - 1.0).collect();
            let max = z.iter().copied().fold(f64::MIN, f64::max);
            let lse = max + z.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
            for k in 0..a {
                log_old[i * a + k] = z[k] - lse;
                h -= (z[k] - lse).exp() * (z[k] - lse);
                ftilde[i * a + k] = f_scale * (2.0 * rng.unit() - 1.0);
            }
        }
        (log_old, ftilde, h / n as f64)
    }

    #[test]
    fn the_gradient_and_hessian_match_finite_differences() {
        let (l, f, h) = problem(1, 20, 4, 0.5);
        let dual = Dual::new(&l, &f, 4, h, 0.01, 0.005);
        let (eta, omega) = (0.7, 0.3);
        let p = dual.at(eta, omega);
        let e = 1e-6;
        let ge = (dual.at(eta + e, omega).value - dual.at(eta - e, omega).value) / (2.0 * e);
        let go = (dual.at(eta, omega + e).value - dual.at(eta, omega - e).value) / (2.0 * e);
        assert!((ge - p.grad[0]).abs() < 1e-7, "{ge} vs {}", p.grad[0]);
        assert!((go - p.grad[1]).abs() < 1e-7, "{go} vs {}", p.grad[1]);
        let hee = (dual.at(eta + e, omega).grad[0] - dual.at(eta - e, omega).grad[0]) / (2.0 * e);
        let heo = (dual.at(eta, omega + e).grad[0] - dual.at(eta, omega - e).grad[0]) / (2.0 * e);
        let hoo = (dual.at(eta, omega + e).grad[1] - dual.at(eta, omega - e).grad[1]) / (2.0 * e);
        assert!((hee - p.hessian[0][0]).abs() < 1e-6 * (1.0 + hee.abs()));
        assert!((heo - p.hessian[0][1]).abs() < 1e-6 * (1.0 + heo.abs()));
        assert!((hoo - p.hessian[1][1]).abs() < 1e-6 * (1.0 + hoo.abs()));
    }

    /// The smallest G on a log-spaced grid, for comparison.
    fn grid_minimum(dual: &Dual<'_>, with_omega: bool) -> f64 {
        let mut best = f64::INFINITY;
        for i in 0..=400 {
            let eta = 10f64.powf(-4.0 + 8.0 * i as f64 / 400.0);
            let omegas: Vec<f64> = if with_omega {
                std::iter::once(0.0)
                    .chain((0..=200).map(|j| 10f64.powf(-5.0 + 8.0 * j as f64 / 200.0)))
                    .collect()
            } else {
                vec![0.0]
            };
            for omega in omegas {
                best = best.min(dual.at(eta, omega).value);
            }
        }
        best
    }

    #[test]
    fn the_solution_satisfies_kkt_and_beats_a_brute_force_grid() {
        let mut active = [0usize; 2];
        for seed in 0..24 {
            let (l, f, h) = problem(
                seed,
                30,
                3 + (seed as usize % 3),
                0.2 + 0.3 * (seed % 4) as f64,
            );
            let kappa = [0.002, 0.005, 0.02, 0.1][seed as usize % 4];
            let dual = Dual::new(&l, &f, l.len() / 30, h, 0.01, kappa);
            let sol = dual.solve((1.0, 0.0));
            let p = dual.at(sol.eta, sol.omega);
            // Each constraint is active or its multiplier is at its bound.
            let kl_active = (p.kl - 0.01).abs() < 1e-6 * 0.01;
            assert!(
                kl_active || sol.eta <= ETA_MIN * 1.0001,
                "seed {seed}: {p:?}"
            );
            assert!(p.kl <= 0.01 * (1.0 + 1e-6), "KL feasible");
            let drop = h - p.entropy;
            let h_active = (drop - kappa).abs() < 1e-6 * kappa.max(1e-3);
            assert!(
                h_active || sol.omega == 0.0,
                "seed {seed}: drop {drop} vs {kappa}"
            );
            assert!(drop <= kappa * (1.0 + 1e-6) + 1e-12, "entropy feasible");
            active[usize::from(sol.omega > 0.0)] += 1;
            let grid = grid_minimum(&dual, true);
            assert!(
                sol.value <= grid + 1e-9 * grid.abs(),
                "seed {seed}: {} vs grid {grid}",
                sol.value
            );
        }
        assert!(
            active[0] > 0 && active[1] > 0,
            "both regimes covered: {active:?}"
        );
    }

    #[test]
    fn without_an_entropy_bound_omega_is_exactly_zero_and_the_kl_is_at_its_bound() {
        for seed in 0..8 {
            let (l, f, h) = problem(100 + seed, 25, 4, 0.5);
            let dual = Dual::new(&l, &f, 4, h, 0.01, f64::INFINITY);
            let sol = dual.solve((1.0, 0.3));
            assert_eq!(sol.omega, 0.0);
            assert!(((sol.kl - 0.01) / 0.01).abs() < 1e-6, "{}", sol.kl);
            assert!(sol.value <= grid_minimum(&dual, false) + 1e-12);
        }
    }

    #[test]
    fn omega_alone_is_solved_with_eta_fixed() {
        let (l, f, h) = problem(7, 30, 4, 1.0);
        let dual = Dual::new(&l, &f, 4, h, 0.01, 0.001);
        let full = dual.solve((1.0, 0.0));
        let fixed = dual.solve_omega(full.eta * 3.0, 0.0);
        assert_eq!(fixed.eta, full.eta * 3.0);
        let p = dual.at(fixed.eta, fixed.omega);
        assert!(p.grad[1].abs() < 1e-9 || fixed.omega == 0.0, "{p:?}");
    }

    #[test]
    fn at_a_uniform_policy_with_epsilon_equal_to_kappa_the_dual_sees_only_eta_plus_omega() {
        // l = -ln A and H_old = ln A, so KL(q || pi_old) = H_old - H(q): with epsilon = kappa
        // the two constraints are one, and G = (epsilon - ln A)(eta + omega) + tau lse(F / tau)
        // is flat along eta - omega. How eta and omega split tau is then arbitrary (this
        // solver's Newton steps pick it by rounding; the COPOS code's SLSQP stays near its
        // start), while the update's beta step w_beta / eta depends on it wholly.
        let (n, a) = (30, 4);
        let (_, f, _) = problem(3, n, a, 0.5);
        let l = vec![-(a as f64).ln(); n * a];
        let h = (a as f64).ln();
        let dual = Dual::new(&l, &f, a, h, 0.005, 0.005);
        let tau = 1.5;
        let values: Vec<f64> = [0.1, 0.5, 1.0, 1.4]
            .iter()
            .map(|&eta| dual.at(eta, tau - eta).value)
            .collect();
        for v in &values {
            assert!(
                (v - values[0]).abs() < 1e-12 * values[0].abs(),
                "{values:?}"
            );
        }
        let taus: Vec<f64> = [(1.0, 0.5), (3.0, 0.2), (0.1, 2.0)]
            .iter()
            .map(|&start| {
                let sol = dual.solve(start);
                let p = dual.at(sol.eta, sol.omega);
                assert!((p.kl - 0.005).abs() < 1e-9, "{p:?}");
                assert!((h - p.entropy - 0.005).abs() < 1e-9, "{p:?}");
                sol.eta + sol.omega
            })
            .collect();
        for t in &taus {
            assert!((t - taus[0]).abs() < 1e-6 * taus[0], "{taus:?}");
        }
    }
}
