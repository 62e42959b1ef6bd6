//! The tensors of a checkpoint, as the learner's stateful parts write and read them. Each
//! part (the baseline, Adam, the evolution strategies, the dual's warm start) names its own
//! tensors through a [`TensorWriter`] and reads them back through a [`TensorReader`], so the
//! checkpoint file knows the layout of none of them.

use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors};

use super::{CheckpointError, err};

pub(super) fn f64_bytes(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

pub(super) fn f32_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(|v| v.to_le_bytes()).collect()
}

fn f64_values(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
        .collect()
}

/// Named tensors on their way into a checkpoint, in the order written.
#[derive(Debug, Default)]
pub struct TensorWriter {
    pub(super) named: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
}

impl TensorWriter {
    /// An f64 vector.
    pub fn vector(&mut self, name: &str, values: &[f64]) {
        self.named.push((
            name.into(),
            Dtype::F64,
            vec![values.len()],
            f64_bytes(values),
        ));
    }

    /// An f64 matrix, row-major as numpy reads it.
    pub fn matrix(&mut self, name: &str, m: &faer::Mat<f64>) {
        let values: Vec<f64> = (0..m.nrows())
            .flat_map(|r| (0..m.ncols()).map(move |c| m[(r, c)]))
            .collect();
        self.named.push((
            name.into(),
            Dtype::F64,
            vec![m.nrows(), m.ncols()],
            f64_bytes(&values),
        ));
    }

    /// A u32 vector (the density models' counts and tree links).
    pub fn u32_vector(&mut self, name: &str, values: &[u32]) {
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.named
            .push((name.into(), Dtype::U32, vec![values.len()], bytes));
    }

    /// An f32 tensor of any shape (the per-layer copies of the policy, for other readers).
    pub(super) fn f32_tensor(&mut self, name: &str, shape: Vec<usize>, values: &[f64]) {
        let bytes = f32_bytes(values.iter().map(|&v| v as f32));
        self.named.push((name.into(), Dtype::F32, shape, bytes));
    }
}

/// The tensors of a checkpoint being read, each checked for type and shape.
pub struct TensorReader<'a> {
    pub(super) tensors: &'a SafeTensors<'a>,
    pub(super) path: &'a Path,
}

impl TensorReader<'_> {
    /// An error naming the checkpoint file.
    pub fn error(&self, why: impl std::fmt::Display) -> CheckpointError {
        err(self.path, why)
    }

    /// The f64 vector `name`, if the file holds it.
    pub fn vector(&self, name: &str) -> Result<Option<Vec<f64>>, CheckpointError> {
        match self.tensors.tensor(name) {
            Err(_) => Ok(None),
            Ok(view) if view.dtype() == Dtype::F64 && view.shape().len() == 1 => {
                Ok(Some(f64_values(view.data())))
            }
            Ok(_) => Err(self.error(format!("`{name}` is not an f64 vector"))),
        }
    }

    /// The f64 vector `name`, which must be there.
    pub fn required(&self, name: &str) -> Result<Vec<f64>, CheckpointError> {
        self.vector(name)?
            .ok_or_else(|| self.error(format!("no tensor `{name}`")))
    }

    /// The u32 vector `name`, which must be there.
    pub fn required_u32(&self, name: &str) -> Result<Vec<u32>, CheckpointError> {
        match self.tensors.tensor(name) {
            Err(_) => Err(self.error(format!("no tensor `{name}`"))),
            Ok(view) if view.dtype() == Dtype::U32 && view.shape().len() == 1 => Ok(view
                .data()
                .chunks_exact(4)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()),
            Ok(_) => Err(self.error(format!("`{name}` is not a u32 vector"))),
        }
    }

    /// The f64 vector `name` of exactly `n` values.
    pub fn sized(&self, name: &str, n: usize) -> Result<Vec<f64>, CheckpointError> {
        let v = self.required(name)?;
        if v.len() == n {
            Ok(v)
        } else {
            Err(self.error(format!("`{name}` has {} values, not {n}", v.len())))
        }
    }

    /// The f64 `n x n` matrix `name` (row-major).
    pub fn matrix(&self, name: &str, n: usize) -> Result<faer::Mat<f64>, CheckpointError> {
        let view = self
            .tensors
            .tensor(name)
            .map_err(|_| self.error(format!("no tensor `{name}`")))?;
        if view.dtype() != Dtype::F64 || view.shape() != [n, n] {
            return Err(self.error(format!("`{name}` is not an f64 {n} x {n} matrix")));
        }
        let values = f64_values(view.data());
        Ok(faer::Mat::from_fn(n, n, |r, c| values[r * n + c]))
    }
}
