//! Adam (Kingma & Ba 2015) with the constants every fit here uses (beta1 0.9, beta2 0.999,
//! epsilon 1e-8; thesis Appendix B): VPG's policy step, COPS-GD's least-squares fit of (w, v)
//! and the compatible baseline's fit of v.

use crate::checkpoint::{CheckpointError, TensorReader, TensorWriter};

pub const BETA1: f64 = 0.9;
pub const BETA2: f64 = 0.999;
pub const EPSILON: f64 = 1e-8;

/// Adam's moments over a parameter vector, and the steps taken so far.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub m: Vec<f64>,
    pub v: Vec<f64>,
    /// Steps taken so far.
    pub steps: u64,
}

impl Adam {
    pub fn new(n: usize) -> Self {
        Self {
            m: vec![0.0; n],
            v: vec![0.0; n],
            steps: 0,
        }
    }

    /// One step on `x` along `gradient`: `x += rate m_hat / (sqrt(v_hat) + epsilon)` with the
    /// bias-corrected moments; a positive `rate` ascends, a negative one descends.
    pub fn step(&mut self, x: &mut [f64], gradient: &[f64], rate: f64) {
        self.steps += 1;
        let t = self.steps as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        for (((x, &g), m), v) in x
            .iter_mut()
            .zip(gradient)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m = BETA1 * *m + (1.0 - BETA1) * g;
            *v = BETA2 * *v + (1.0 - BETA2) * g * g;
            *x += rate * (*m / c1) / ((*v / c2).sqrt() + EPSILON);
        }
    }
}

impl Adam {
    /// Writes its moments into a checkpoint; the step count goes into the sidecar.
    pub fn save(&self, out: &mut TensorWriter) {
        out.vector("optimizer.adam_m", &self.m);
        out.vector("optimizer.adam_v", &self.v);
    }

    /// The Adam a checkpoint holds, after `steps` steps.
    pub fn load(steps: u64, input: &TensorReader<'_>) -> Result<Self, CheckpointError> {
        Ok(Self {
            m: input.required("optimizer.adam_m")?,
            v: input.required("optimizer.adam_v")?,
            steps,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_step_moves_each_coordinate_by_the_rate_against_its_gradients_sign() {
        // Bias correction makes the first step rate * g / (|g| + epsilon).
        let mut adam = Adam::new(3);
        let mut x = vec![1.0, 1.0, 1.0];
        adam.step(&mut x, &[2.0, -0.5, 0.0], -0.1);
        assert!(
            (x[0] - 0.9).abs() < 1e-8 && (x[1] - 1.1).abs() < 1e-8,
            "{x:?}"
        );
        assert_eq!(x[2], 1.0);
        assert_eq!(adam.steps, 1);
    }

    #[test]
    fn descending_minimises_a_quadratic() {
        let mut adam = Adam::new(2);
        let mut x = vec![3.0, -2.0];
        for _ in 0..5000 {
            let g: Vec<f64> = x.iter().map(|x| 2.0 * (x - 1.0)).collect();
            adam.step(&mut x, &g, -0.01);
        }
        assert!(x.iter().all(|x| (x - 1.0).abs() < 1e-3), "{x:?}");
    }
}
