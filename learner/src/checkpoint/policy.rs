//! A policy file (`policy.safetensors`): a run's final parameters alone, what a finished
//! sweep run keeps beside its metrics so that `eval` and `trace` work on committed results.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::tensors::f64_bytes;
use super::{CheckpointError, FORMAT_VERSION, err, write_atomically};

const POLICY_FORMAT: &str = "cops-policy";

/// Writes a run's final policy alone to `path`: the parameters exactly (`learner.params`,
/// f64, flat, in the order of the network's blocks, which `blocks` in the metadata lists as
/// `name[shape]`) with the metadata `about` (env, algo, network, ...) and the iteration.
/// This is what a finished sweep run keeps beside its metrics (8 bytes a parameter, 150 kB
/// for Pocman's CNN) so that `eval` and `trace` work on committed results.
pub fn write_policy(
    path: &Path,
    params: &[f64],
    iteration: u64,
    blocks: &[protocol::network::ParamBlock],
    about: &[(&str, String)],
) -> Result<(), CheckpointError> {
    let bytes = f64_bytes(params);
    let view = TensorView::new(Dtype::F64, vec![params.len()], &bytes).map_err(|e| err(path, e))?;
    let layout: Vec<String> = blocks
        .iter()
        .map(|b| format!("{}{:?}", b.name, b.shape))
        .collect();
    let mut metadata = HashMap::from([
        ("format".to_string(), POLICY_FORMAT.to_string()),
        ("format_version".into(), FORMAT_VERSION.into()),
        ("iteration".into(), iteration.to_string()),
        ("blocks".into(), layout.join(" ")),
    ]);
    for (key, value) in about {
        metadata.insert((*key).to_string(), value.clone());
    }
    let file = safetensors::serialize([("learner.params", view)], Some(metadata))
        .map_err(|e| err(path, e))?;
    write_atomically(path, &file).map_err(|e| err(path, e))
}

/// Reads what [`write_policy`] wrote: the parameters and the iteration.
pub fn read_policy(path: &Path) -> Result<(Vec<f64>, u64), CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| err(path, e))?;
    let tensors = SafeTensors::deserialize(&bytes).map_err(|e| err(path, e))?;
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| err(path, e))?;
    let meta = header.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(POLICY_FORMAT)
        || meta.get("format_version").map(String::as_str) != Some(FORMAT_VERSION)
    {
        return Err(err(path, "not a cops policy file of format 1"));
    }
    let iteration = meta
        .get("iteration")
        .and_then(|i| i.parse().ok())
        .ok_or_else(|| err(path, "no integer `iteration` in its metadata"))?;
    let view = tensors
        .tensor("learner.params")
        .map_err(|_| err(path, "no tensor `learner.params`"))?;
    if view.dtype() != Dtype::F64 || view.shape().len() != 1 {
        return Err(err(path, "`learner.params` is not an f64 vector"));
    }
    let params = view
        .data()
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
        .collect();
    Ok((params, iteration))
}
