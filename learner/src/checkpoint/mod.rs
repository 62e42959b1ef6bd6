//! Checkpoints: the learner's whole state on disk, so that a run resumed from one continues
//! the same learning curve (docs/design.md Sections 5-6).
//!
//! `checkpoints/iter-000010.safetensors` holds the numbers: the parameters exactly as the
//! learner keeps them (`learner.params`, f64), the same per layer as f32 tensors named after
//! the network's blocks (`policy.<block>`, for numpy/PyTorch users), and the state of the
//! baseline and of the algorithm ([`crate::driver::AlgoState`]: the dual's warm start, VPG's
//! Adam moments, the evolution strategies' distributions), each written and read by its own
//! part through [`TensorWriter`] and [`TensorReader`]; its metadata names the env,
//! algorithm, iteration and spec hash. The sidecar `iter-000010.state.toml` holds the counters. Both are written to a
//! temporary file and renamed, sidecar first, so a checkpoint whose `.safetensors` exists
//! is complete. `iter-K` means K iterations are done: the run continues with iteration K.
//!
//! A policy file (`policy.safetensors`, [`write_policy`]) holds the parameters alone: what
//! a finished sweep run keeps, with no optimiser or search state.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::baseline::Baseline;
use crate::config::Algo;
use crate::driver::{AlgoCounters, AlgoState, Learner, LearnerState};
use crate::exploration::SavedModel;

mod policy;
mod tensors;

pub use policy::{read_policy, write_policy};
pub use tensors::{TensorReader, TensorWriter};

const FORMAT: &str = "cops-checkpoint";
const FORMAT_VERSION: &str = "1";

/// Counters of the process around the learner, saved so that the diagnostics continue.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShellState {
    pub rejected_batches: u64,
    pub slot_retries: u64,
    pub actor_restarts: u64,
    /// Wall-clock seconds of the run so far.
    pub wall_s: f64,
}

/// The sidecar: the integers of the state, readable by eye.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Sidecar {
    iteration: u64,
    policy_version: u64,
    env_steps: u64,
    seed: u64,
    non_finite_updates: u64,
    /// Adam's step count (VPG); its moments are tensors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    adam_steps: Option<u64>,
    /// The evolution strategy's settings and counters; its vectors are tensors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    es: Option<crate::es::Counters>,
    spec_hash: String,
    /// How the learner's random streams are reproduced (they have no other state).
    rng: String,
    shell: ShellState,
}

/// A checkpoint read back.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub path: PathBuf,
    pub learner: LearnerState,
    pub shell: ShellState,
    pub seed: u64,
    pub spec_hash: u64,
    /// Newer checkpoints that could not be read and were passed over (one line each).
    pub skipped: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
#[error("checkpoint {path}: {why}")]
pub struct CheckpointError {
    pub path: PathBuf,
    pub why: String,
}

fn err(path: &Path, why: impl std::fmt::Display) -> CheckpointError {
    // On one line: a TOML parser's message spans several.
    let text = why.to_string();
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    CheckpointError {
        path: path.to_path_buf(),
        why: lines.join("; "),
    }
}

/// The checkpoints of one run directory.
#[derive(Clone, Debug)]
pub struct CheckpointDir {
    dir: PathBuf,
    keep: usize,
}

pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let mut file = std::fs::File::create(&tmp)?;
    file.write_all(bytes)?;
    file.sync_all()?;
    std::fs::rename(&tmp, path)
}

impl CheckpointDir {
    /// The `checkpoints/` folder of run directory `run_dir`, keeping the newest `keep`.
    pub fn new(run_dir: &Path, keep: usize) -> Self {
        Self {
            dir: run_dir.join("checkpoints"),
            keep: keep.max(1),
        }
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    fn stem(iteration: u64) -> String {
        format!("iter-{iteration:06}")
    }

    /// Saves `learner` and `shell`, then deletes all but the newest `keep` checkpoints.
    pub fn write(
        &self,
        learner: &Learner,
        shell: &ShellState,
        spec_hash: u64,
    ) -> Result<PathBuf, CheckpointError> {
        std::fs::create_dir_all(&self.dir).map_err(|e| err(&self.dir, e))?;
        let state = learner.state();
        let stem = Self::stem(state.iteration);
        let sidecar_path = self.dir.join(format!("{stem}.state.toml"));
        let tensors_path = self.dir.join(format!("{stem}.safetensors"));

        let mut out = TensorWriter::default();
        let n = state.params.len();
        out.vector("learner.params", &state.params);
        for block in learner.network().blocks() {
            let values = &state.params[block.offset..block.offset + block.len()];
            out.f32_tensor(
                &format!("policy.{}", block.name),
                block.shape.clone(),
                values,
            );
        }
        debug_assert_eq!(n, learner.network().n_params());
        let baseline_kind = state.baseline.save(&mut out);
        let counters = state.algo.save(&mut out);
        if let Some(model) = &state.exploration {
            model.save(&mut out);
        }
        let sidecar = Sidecar {
            iteration: state.iteration,
            policy_version: state.policy_version,
            env_steps: state.env_steps,
            seed: learner.seed(),
            non_finite_updates: state.non_finite_updates,
            adam_steps: counters.adam_steps,
            es: counters.es,
            spec_hash: format!("{spec_hash:#018x}"),
            rng: "every stream is stream_rng(seed, [purpose, iteration, ...]): no saved state"
                .into(),
            shell: *shell,
        };
        let text = toml::to_string(&sidecar).map_err(|e| err(&sidecar_path, e))?;
        write_atomically(&sidecar_path, text.as_bytes()).map_err(|e| err(&sidecar_path, e))?;

        let named = out.named;
        let views = named
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                TensorView::new(*dtype, shape.clone(), bytes).map(|v| (name.clone(), v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| err(&tensors_path, e))?;
        let metadata = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("format_version".into(), FORMAT_VERSION.into()),
            ("env".into(), learner.spec().id.clone()),
            ("algo".into(), learner.config().algo.name().into()),
            ("baseline".into(), baseline_kind.into()),
            ("iteration".into(), state.iteration.to_string()),
            ("policy_version".into(), state.policy_version.to_string()),
            ("spec_hash".into(), format!("{spec_hash:#018x}")),
            (
                "network".into(),
                format!("{:?}", learner.network().config()),
            ),
        ]);
        let mut metadata = metadata;
        if let Some(model) = &state.exploration {
            metadata.insert("exploration".into(), model.metadata());
        }
        let bytes =
            safetensors::serialize(views, Some(metadata)).map_err(|e| err(&tensors_path, e))?;
        write_atomically(&tensors_path, &bytes).map_err(|e| err(&tensors_path, e))?;
        self.prune().map_err(|e| err(&self.dir, e))?;
        Ok(tensors_path)
    }

    /// The iterations of the complete checkpoints, oldest first.
    pub fn iterations(&self) -> std::io::Result<Vec<u64>> {
        let mut found = Vec::new();
        let entries = match std::fs::read_dir(&self.dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(found),
            Err(e) => return Err(e),
        };
        for entry in entries {
            let name = entry?.file_name();
            let Some(name) = name.to_str() else { continue };
            if let Some(k) = name
                .strip_prefix("iter-")
                .and_then(|rest| rest.strip_suffix(".safetensors"))
                .and_then(|k| k.parse::<u64>().ok())
            {
                found.push(k);
            }
        }
        found.sort_unstable();
        Ok(found)
    }

    fn prune(&self) -> std::io::Result<()> {
        let all = self.iterations()?;
        for &k in all.iter().take(all.len().saturating_sub(self.keep)) {
            let stem = Self::stem(k);
            std::fs::remove_file(self.dir.join(format!("{stem}.safetensors")))?;
            let _ = std::fs::remove_file(self.dir.join(format!("{stem}.state.toml")));
        }
        Ok(())
    }

    /// The newest checkpoint that reads, if any: a damaged newer one (a crash mid-write
    /// leaves none, but a disk or a hand can) is passed over and named in
    /// [`Checkpoint::skipped`]. When none reads, the newest one's error.
    pub fn latest(&self) -> Result<Option<Checkpoint>, CheckpointError> {
        let all = self.iterations().map_err(|e| err(&self.dir, e))?;
        let mut skipped = Vec::new();
        let mut newest_error = None;
        for &k in all.iter().rev() {
            match self.read(k) {
                Ok(mut checkpoint) => {
                    checkpoint.skipped = skipped;
                    return Ok(Some(checkpoint));
                }
                Err(e) => {
                    skipped.push(e.to_string());
                    newest_error.get_or_insert(e);
                }
            }
        }
        newest_error.map_or(Ok(None), Err)
    }

    /// Reads the checkpoint after iteration `k`.
    pub fn read(&self, k: u64) -> Result<Checkpoint, CheckpointError> {
        let stem = Self::stem(k);
        let tensors_path = self.dir.join(format!("{stem}.safetensors"));
        let sidecar_path = self.dir.join(format!("{stem}.state.toml"));
        let text = std::fs::read_to_string(&sidecar_path).map_err(|e| err(&sidecar_path, e))?;
        let sidecar: Sidecar = toml::from_str(&text).map_err(|e| err(&sidecar_path, e))?;
        let bytes = std::fs::read(&tensors_path).map_err(|e| err(&tensors_path, e))?;
        let tensors = SafeTensors::deserialize(&bytes).map_err(|e| err(&tensors_path, e))?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| err(&tensors_path, e))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let field = |key: &str| {
            meta.get(key)
                .map(String::as_str)
                .ok_or_else(|| err(&tensors_path, format!("no `{key}` in its metadata")))
        };
        if field("format")? != FORMAT || field("format_version")? != FORMAT_VERSION {
            return Err(err(&tensors_path, "not a cops checkpoint of format 1"));
        }
        if field("iteration")? != sidecar.iteration.to_string() || sidecar.iteration != k {
            return Err(err(
                &tensors_path,
                "its iteration disagrees with its name or sidecar",
            ));
        }
        let spec_hash = u64::from_str_radix(sidecar.spec_hash.trim_start_matches("0x"), 16)
            .map_err(|_| err(&sidecar_path, "spec_hash is not a hex number"))?;
        if field("spec_hash")? != sidecar.spec_hash {
            return Err(err(
                &tensors_path,
                "its spec hash disagrees with its sidecar",
            ));
        }
        let input = TensorReader {
            tensors: &tensors,
            path: &tensors_path,
        };
        let params = input.required("learner.params")?;
        let baseline = Baseline::load(field("baseline")?, &input)?;
        let algo: Algo = field("algo")?
            .parse()
            .map_err(|e: String| err(&tensors_path, e))?;
        let counters = AlgoCounters {
            adam_steps: sidecar.adam_steps,
            es: sidecar.es,
        };
        let algo = AlgoState::load(algo, counters, &input, params.len())?;
        let exploration = meta
            .get("exploration")
            .map(|config| SavedModel::load(config, &input))
            .transpose()?;
        Ok(Checkpoint {
            path: tensors_path,
            learner: LearnerState {
                params,
                iteration: sidecar.iteration,
                policy_version: sidecar.policy_version,
                env_steps: sidecar.env_steps,
                baseline,
                non_finite_updates: sidecar.non_finite_updates,
                algo,
                exploration,
            },
            shell: sidecar.shell,
            seed: sidecar.seed,
            spec_hash,
            skipped: Vec::new(),
        })
    }
}

#[cfg(test)]
mod tests;
