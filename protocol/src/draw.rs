//! The random draws the simulators make, defined on raw generator output.
//!
//! `rand`'s distributions are free to change their values between releases; a recorded run
//! must not. These few draws are simple enough to own: an unbiased integer below `n`
//! (Lemire's multiply-and-reject), a Bernoulli trial against a precomputed 64-bit threshold,
//! a uniform `f64` in [0, 1) with 53 random bits, and fair coin flips taken bit by bit.

use rand_core::Rng;

/// A probability stored as a 64-bit threshold, so that a trial is one compare.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Chance {
    // `None` means certain (p = 1), which no u64 threshold can express.
    threshold: Option<u64>,
}

impl Chance {
    /// The chance `p`, clamped to [0, 1]. Exact for dyadic p such as 0.5, 0.75 and 0.25.
    pub fn new(p: f64) -> Self {
        if p >= 1.0 {
            return Self { threshold: None };
        }
        if p.is_nan() || p <= 0.0 {
            return Self { threshold: Some(0) };
        }
        // p < 1, so p * 2^64 < 2^64 and the cast cannot saturate.
        Self {
            threshold: Some((p * 18_446_744_073_709_551_616.0) as u64),
        }
    }

    /// The probability this chance stands for.
    pub fn probability(self) -> f64 {
        match self.threshold {
            None => 1.0,
            Some(t) => t as f64 / 18_446_744_073_709_551_616.0,
        }
    }
}

/// Draws on any generator.
pub trait Draw: Rng {
    /// Uniform integer in `0..n`, unbiased. `n` must be at least 1.
    #[inline]
    fn below(&mut self, n: u32) -> u32 {
        debug_assert!(n > 0, "below(0) has no values");
        let mut m = u64::from(self.next_u32()) * u64::from(n);
        let mut low = m as u32;
        if low < n {
            let reject_under = n.wrapping_neg() % n;
            while low < reject_under {
                m = u64::from(self.next_u32()) * u64::from(n);
                low = m as u32;
            }
        }
        (m >> 32) as u32
    }

    /// One Bernoulli trial.
    #[inline]
    fn chance(&mut self, chance: Chance) -> bool {
        match chance.threshold {
            None => {
                // Still consume a word, so that a stream's position never depends on p.
                self.next_u64();
                true
            }
            Some(t) => self.next_u64() < t,
        }
    }

    /// Uniform in [0, 1) on the 2^-53 grid.
    #[inline]
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// 64 independent fair coin flips, one per bit.
    #[inline]
    fn coins(&mut self) -> u64 {
        self.next_u64()
    }

    /// A standard normal draw (Box-Muller on two [`Draw::unit`] draws, the cosine branch):
    /// written out so that its values never move with a library release.
    #[inline]
    fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.unit();
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

impl<R: Rng + ?Sized> Draw for R {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stream_rng;

    /// The draws other languages must reproduce: the Python package's
    /// `python/tests/test_streams.py` pins the same values (and the inverse-CDF action that
    /// follows them, `actor/src/sampler.rs`).
    #[test]
    fn the_draws_are_pinned_for_other_languages() {
        let mut s = stream_rng(7, &[3, 1, 4, 1]);
        let below: Vec<u32> = [2, 3, 7, 1000, 1].iter().map(|&n| s.below(n)).collect();
        assert_eq!(below, [1, 1, 3, 664, 0]);
        let unit: Vec<f64> = (0..3).map(|_| s.unit()).collect();
        assert_eq!(
            unit,
            [0.8364207496486694, 0.29983598074616113, 0.4319052741149315]
        );
        let chance: Vec<bool> = [0.85, 0.85, 0.5, 0.0, 1.0, 0.25]
            .iter()
            .map(|&p| s.chance(Chance::new(p)))
            .collect();
        assert_eq!(chance, [true, true, true, false, true, false]);
    }

    #[test]
    fn below_covers_its_range_uniformly() {
        let mut rng = stream_rng(1, &[]);
        for n in [1u32, 2, 3, 4, 7] {
            let mut counts = vec![0u32; n as usize];
            let draws = 70_000;
            for _ in 0..draws {
                counts[rng.below(n) as usize] += 1;
            }
            let expected = f64::from(draws) / f64::from(n);
            for &c in &counts {
                // 5 standard deviations of a binomial count.
                let sd = (expected * (1.0 - 1.0 / f64::from(n))).sqrt();
                assert!(
                    (f64::from(c) - expected).abs() < 5.0 * sd + 1e-9,
                    "{n}: {counts:?}"
                );
            }
        }
    }

    #[test]
    fn normal_draws_have_the_moments_of_a_standard_normal() {
        let mut rng = stream_rng(3, &[]);
        let n = 200_000;
        let draws: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let within_one = draws.iter().filter(|x| x.abs() < 1.0).count() as f64 / n as f64;
        // Standard errors: 1/sqrt(n) = 0.0022 for the mean, sqrt(2/n) = 0.0032 for the variance.
        assert!(mean.abs() < 0.012, "{mean}");
        assert!((var - 1.0).abs() < 0.016, "{var}");
        assert!((within_one - 0.682_689).abs() < 0.006, "{within_one}");
    }

    #[test]
    fn chance_hits_its_probability() {
        let mut rng = stream_rng(2, &[]);
        for p in [0.0, 0.25, 0.5, 0.75, 0.982968, 1.0] {
            let chance = Chance::new(p);
            let n = 100_000;
            let hits = (0..n).filter(|_| rng.chance(chance)).count() as f64;
            let sd = (p * (1.0 - p) / n as f64).sqrt();
            assert!((hits / n as f64 - p).abs() <= 5.0 * sd + 1e-12, "p={p}");
        }
        assert_eq!(Chance::new(0.75).probability(), 0.75);
    }

    #[test]
    fn unit_stays_in_the_half_open_interval() {
        let mut rng = stream_rng(3, &[]);
        let mut sum = 0.0;
        for _ in 0..100_000 {
            let u = rng.unit();
            assert!((0.0..1.0).contains(&u));
            sum += u;
        }
        assert!((sum / 100_000.0 - 0.5).abs() < 0.005);
    }
}
