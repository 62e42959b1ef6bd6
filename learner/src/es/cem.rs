//! The cross-entropy method as rllab's `CEM` runs it (docs/algorithms.md Section 5): a diagonal
//! Gaussian over the parameters; each generation samples `n_samples` candidates with the
//! std widened by an extra std that decays linearly to 0, keeps the best `elite_frac`, and
//! refits mean and std (population std) to them. Fitness is maximised.

use protocol::Draw;

/// CEM's settings (`[algorithm]` keys `cem_*`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CemSettings {
    pub n_samples: usize,
    pub elite_frac: f64,
    pub init_std: f64,
    pub extra_std: f64,
    /// Generations over which the extra std decays to 0.
    pub extra_decay: f64,
}

impl Default for CemSettings {
    fn default() -> Self {
        Self {
            n_samples: 100,
            elite_frac: 0.05,
            init_std: 1.0,
            extra_std: 1.0,
            extra_decay: 100.0,
        }
    }
}

/// CEM's state: what a checkpoint saves.
#[derive(Clone, Debug, PartialEq)]
pub struct Cem {
    pub settings: CemSettings,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Generations told so far.
    pub generation: u64,
}

impl Cem {
    pub fn new(mean: Vec<f64>, settings: CemSettings) -> Self {
        let std = vec![settings.init_std; mean.len()];
        Self {
            settings,
            mean,
            std,
            generation: 0,
        }
    }

    pub fn population(&self) -> usize {
        self.settings.n_samples
    }

    fn elites(&self) -> usize {
        ((self.settings.n_samples as f64 * self.settings.elite_frac) as usize).max(1)
    }

    /// The generation's candidates, `n_samples x n` row-major.
    pub fn ask(&self, rng: &mut impl Draw) -> Vec<f64> {
        let s = &self.settings;
        let extra = (1.0 - self.generation as f64 / s.extra_decay).max(0.0);
        let sample_std: Vec<f64> = self
            .std
            .iter()
            .map(|sd| (sd * sd + s.extra_std * s.extra_std * extra).sqrt())
            .collect();
        let mut out = Vec::with_capacity(s.n_samples * self.mean.len());
        for _ in 0..s.n_samples {
            for (m, sd) in self.mean.iter().zip(&sample_std) {
                out.push(m + sd * rng.normal());
            }
        }
        out
    }

    /// Refits to the best candidates by `fitness` (higher is better; ties by index).
    pub fn tell(&mut self, candidates: &[f64], fitness: &[f64]) {
        let n = self.mean.len();
        let order = rank(fitness);
        let elites = &order[..self.elites()];
        let k = elites.len() as f64;
        for j in 0..n {
            let mean = elites.iter().map(|&i| candidates[i * n + j]).sum::<f64>() / k;
            let var = elites
                .iter()
                .map(|&i| (candidates[i * n + j] - mean).powi(2))
                .sum::<f64>()
                / k;
            self.mean[j] = mean;
            self.std[j] = var.sqrt();
        }
        self.generation += 1;
    }
}

/// Indices by fitness, best first; NaN counts as the worst, ties keep index order.
pub fn rank(fitness: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..fitness.len()).collect();
    let key = |i: usize| {
        if fitness[i].is_nan() {
            f64::NEG_INFINITY
        } else {
            fitness[i]
        }
    };
    order.sort_by(|&a, &b| key(b).total_cmp(&key(a)).then(a.cmp(&b)));
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::es::tests::{rosenbrock, sphere};
    use protocol::stream_rng;

    fn minimise(f: fn(&[f64]) -> f64, start: Vec<f64>, generations: u64) -> (f64, f64) {
        let n = start.len();
        let first = f(&start);
        let mut cem = Cem::new(start, CemSettings::default());
        for g in 0..generations {
            let x = cem.ask(&mut stream_rng(11, &[g]));
            let fitness: Vec<f64> = x.chunks_exact(n).map(|c| -f(c)).collect();
            cem.tell(&x, &fitness);
        }
        (first, f(&cem.mean))
    }

    #[test]
    fn cem_with_the_spec_settings_solves_the_sphere() {
        let (_, last) = minimise(sphere, vec![1.0; 10], 300);
        assert!(last < 1e-3, "sphere after 300 generations: {last}");
    }

    #[test]
    fn cem_reduces_rosenbrock_a_hundredfold() {
        // From -1 (f = 3636) CEM reaches the valley (f about 7.5 here) and stalls there: with
        // 5 elites its std collapses before it can follow the valley to the optimum, which
        // is CEM's known weakness, not a bug (from 0, f = 9, it only gets to 7.8).
        let (first, last) = minimise(rosenbrock, vec![-1.0; 10], 300);
        assert!(last < first / 100.0, "rosenbrock from {first} to {last}");
    }

    #[test]
    fn ranking_puts_the_best_first_and_nan_last() {
        assert_eq!(rank(&[1.0, f64::NAN, 3.0, 1.0, -2.0]), vec![2, 0, 3, 4, 1]);
    }
}
