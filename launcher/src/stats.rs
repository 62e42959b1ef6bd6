//! Summaries over seeds and Welch's t-test (unequal variances), as the thesis marks its
//! tables: the best result in bold, and every result not significantly different from it
//! (two-sided p >= 0.05) in bold too.

use statrs::distribution::{ContinuousCDF, StudentsT};

/// Mean and sample standard deviation (n - 1) of some values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    pub std: f64,
}

pub fn summarize(values: &[f64]) -> Summary {
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n as f64;
    let std = if n > 1 {
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    Summary { n, mean, std }
}

/// Welch's t statistic, its Welch-Satterthwaite degrees of freedom and the two-sided p.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Welch {
    pub t: f64,
    pub df: f64,
    pub p: f64,
}

/// Welch's test of `a` against `b`; None with fewer than 2 values on a side.
pub fn welch(a: &Summary, b: &Summary) -> Option<Welch> {
    if a.n < 2 || b.n < 2 {
        return None;
    }
    let (va, vb) = (a.std * a.std / a.n as f64, b.std * b.std / b.n as f64);
    let se2 = va + vb;
    if se2 == 0.0 {
        // No spread at all: identical means are the same result, different ones are not.
        let same = a.mean == b.mean;
        return Some(Welch {
            t: if same { 0.0 } else { f64::INFINITY },
            df: f64::INFINITY,
            p: if same { 1.0 } else { 0.0 },
        });
    }
    let t = (a.mean - b.mean) / se2.sqrt();
    let df = se2 * se2 / (va * va / (a.n - 1) as f64 + vb * vb / (b.n - 1) as f64);
    let dist = StudentsT::new(0.0, 1.0, df).ok()?;
    let p = (2.0 * (1.0 - dist.cdf(t.abs()))).clamp(0.0, 1.0);
    Some(Welch { t, df, p })
}

/// Which of `summaries` to print in bold when higher is better: the best mean, and each
/// one whose Welch test against the best gives p >= `alpha`. A cell of one seed has no
/// spread to test, so it takes no part: it is never bold and never the best.
pub fn bold_marks(summaries: &[Option<Summary>], alpha: f64) -> Vec<bool> {
    let best = summaries
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.filter(|s| s.mean.is_finite() && s.n > 1).map(|s| (i, s)))
        .max_by(|a, b| a.1.mean.total_cmp(&b.1.mean));
    let Some((best_i, best)) = best else {
        return vec![false; summaries.len()];
    };
    summaries
        .iter()
        .enumerate()
        .map(|(i, s)| {
            i == best_i
                || s.is_some_and(|s| s.n > 1 && welch(&s, &best).is_some_and(|w| w.p >= alpha))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welch_matches_r_on_the_rosetta_code_test_sets() {
        // Rosetta Code, task "Welch's t-test": R's t.test(x, y, var.equal = FALSE) on these
        // sets (the first three are Wikipedia's examples) gives these two-sided p-values,
        // and t = -9.55949772193266, df = 2.00085234885628 for the last pair.
        let cases: [(&[f64], &[f64], f64); 4] = [
            (
                &[
                    27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1, 21.9, 22.6, 23.1, 19.6, 19.0,
                    21.7, 21.4,
                ],
                &[
                    27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0, 24.8, 20.2, 21.9, 22.1, 22.9,
                    20.5, 24.4,
                ],
                0.021_378_001_462_867,
            ),
            (
                &[17.2, 20.9, 22.6, 18.1, 21.7, 21.4, 23.5, 24.2, 14.7, 21.8],
                &[
                    21.5, 22.8, 21.0, 23.0, 21.6, 23.6, 22.5, 20.7, 23.4, 21.8, 20.7, 21.7, 21.5,
                    22.5, 23.6, 21.5, 22.5, 23.5, 21.5, 21.8,
                ],
                0.148_841_696_605_327,
            ),
            (
                &[19.8, 20.4, 19.6, 17.8, 18.5, 18.9, 18.3, 18.9, 19.5, 22.0],
                &[
                    28.2, 26.6, 20.1, 23.3, 25.2, 22.1, 17.7, 27.6, 20.6, 13.7, 23.2, 17.5, 20.6,
                    18.0, 23.9, 21.6, 24.3, 20.4, 24.0, 13.2,
                ],
                0.035_972_271_029_796_8,
            ),
            (
                &[3.0, 4.0, 1.0, 2.1],
                &[490.2, 340.0, 433.9],
                0.010_751_561_149_784_5,
            ),
        ];
        for (i, (a, b, p)) in cases.iter().enumerate() {
            let w = welch(&summarize(a), &summarize(b)).unwrap();
            assert!((w.p - p).abs() < 1e-9, "set {i}: p = {}, R {p}", w.p);
        }
        let w = welch(&summarize(cases[3].0), &summarize(cases[3].1)).unwrap();
        assert!((w.t - -9.559_497_721_932_66).abs() < 1e-10, "t = {}", w.t);
        assert!((w.df - 2.000_852_348_856_28).abs() < 1e-10, "df = {}", w.df);
    }

    #[test]
    fn the_best_and_the_indistinguishable_are_bold() {
        let s = |mean: f64, std: f64| Some(Summary { n: 10, mean, std });
        // 2.0 is best; 1.95 with the same spread is not significantly worse; 1.0 is.
        let marks = bold_marks(&[s(1.95, 0.1), s(2.0, 0.1), s(1.0, 0.1), None], 0.05);
        assert_eq!(marks, vec![true, true, false, false]);
        // Identical, spread-free results are all best.
        let marks = bold_marks(&[s(1.0, 0.0), s(1.0, 0.0), s(0.5, 0.0)], 0.05);
        assert_eq!(marks, vec![true, true, false]);
        // A single seed (std 0 by convention) is neither bold nor the best it is tested
        // against, however high.
        let one = Some(Summary {
            n: 1,
            mean: 3.0,
            std: 0.0,
        });
        let marks = bold_marks(&[s(1.95, 0.1), one, s(2.0, 0.1)], 0.05);
        assert_eq!(marks, vec![true, false, true]);
        assert_eq!(bold_marks(&[one, one], 0.05), vec![false, false]);
    }

    #[test]
    fn the_summary_uses_the_sample_standard_deviation() {
        let s = summarize(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!((s.n, s.mean), (4, 2.5));
        assert!((s.std - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
    }
}
