//! Checkpoints: the learner's whole state on disk, so that a run resumed from one continues
//! the same learning curve (docs/design.md Sections 5-6).
//!
//! `checkpoints/iter-000010.safetensors` holds the numbers: the parameters exactly as the
//! learner keeps them (`learner.params`, f64), the same per layer as f32 tensors named after
//! the network's blocks (`policy.<block>`, for numpy/PyTorch users), the dual's warm start,
//! the baseline's state, VPG's Adam moments and the evolution strategies' state (CEM's
//! mean and std; CMA-ES's mean, sigma, paths, covariance and its eigendecomposition); its metadata names the env, algorithm, iteration and spec
//! hash. The sidecar `iter-000010.state.toml` holds the counters. Both are written to a
//! temporary file and renamed, sidecar first, so a checkpoint whose `.safetensors` exists
//! is complete. `iter-K` means K iterations are done: the run continues with iteration K.
//!
//! A policy file (`policy.safetensors`, [`write_policy`]) holds the parameters alone: what
//! a finished sweep run keeps, with no optimiser or search state.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::baseline::Baseline;
use crate::config::BaselineFit;
use crate::driver::{Learner, LearnerState};
use crate::es::Strategy;
use crate::es::cem::{Cem, CemSettings};
use crate::es::cmaes::{CmaEs, Constants, Covariance};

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
    es: Option<EsSidecar>,
    spec_hash: String,
    /// How the learner's random streams are reproduced (they have no other state).
    rng: String,
    shell: ShellState,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "kebab-case")]
enum EsSidecar {
    Cem {
        n_samples: usize,
        elite_frac: f64,
        init_std: f64,
        extra_std: f64,
        extra_decay: f64,
        generation: u64,
    },
    CmaEs {
        lambda: usize,
        separable: bool,
        evaluations: u64,
        eigen_evaluations: u64,
        generation: u64,
    },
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

fn f64_bytes(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn f32_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(|v| v.to_le_bytes()).collect()
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename.
fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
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

        let sidecar = Sidecar {
            iteration: state.iteration,
            policy_version: state.policy_version,
            env_steps: state.env_steps,
            seed: learner.seed(),
            non_finite_updates: state.non_finite_updates,
            adam_steps: state.adam.as_ref().map(|a| a.steps),
            es: state.strategy.as_ref().map(|strategy| match strategy {
                Strategy::Cem(c) => EsSidecar::Cem {
                    n_samples: c.settings.n_samples,
                    elite_frac: c.settings.elite_frac,
                    init_std: c.settings.init_std,
                    extra_std: c.settings.extra_std,
                    extra_decay: c.settings.extra_decay,
                    generation: c.generation,
                },
                Strategy::CmaEs(c) => EsSidecar::CmaEs {
                    lambda: c.constants.lambda,
                    separable: matches!(c.covariance, Covariance::Separable { .. }),
                    evaluations: c.evaluations,
                    eigen_evaluations: c.eigen_evaluations,
                    generation: c.generation,
                },
            }),
            spec_hash: format!("{spec_hash:#018x}"),
            rng: "every stream is stream_rng(seed, [purpose, iteration, ...]): no saved state"
                .into(),
            shell: *shell,
        };
        let text = toml::to_string(&sidecar).map_err(|e| err(&sidecar_path, e))?;
        write_atomically(&sidecar_path, text.as_bytes()).map_err(|e| err(&sidecar_path, e))?;

        let mut named: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
        let n = state.params.len();
        named.push((
            "learner.params".into(),
            Dtype::F64,
            vec![n],
            f64_bytes(&state.params),
        ));
        for block in learner.network().blocks() {
            let values = &state.params[block.offset..block.offset + block.len()];
            named.push((
                format!("policy.{}", block.name),
                Dtype::F32,
                block.shape.clone(),
                f32_bytes(values.iter().map(|&v| v as f32)),
            ));
        }
        named.push((
            "dual.warm_start".into(),
            Dtype::F64,
            vec![2],
            f64_bytes(&[state.dual_warm.0, state.dual_warm.1]),
        ));
        let baseline_kind = match &state.baseline {
            Baseline::None => "none",
            Baseline::Linear { coefficients } => {
                if let Some(c) = coefficients {
                    named.push((
                        "baseline.linear".into(),
                        Dtype::F64,
                        vec![c.len()],
                        f64_bytes(c),
                    ));
                }
                "linear"
            }
            Baseline::Compatible { v, fit } => {
                named.push((
                    "baseline.compatible_v".into(),
                    Dtype::F64,
                    vec![v.len()],
                    f64_bytes(v),
                ));
                match fit {
                    BaselineFit::Current => "compatible-current",
                    BaselineFit::Previous => "compatible-previous",
                }
            }
        };
        if let Some(adam) = &state.adam {
            for (name, values) in [("optimizer.adam_m", &adam.m), ("optimizer.adam_v", &adam.v)] {
                named.push((
                    name.into(),
                    Dtype::F64,
                    vec![values.len()],
                    f64_bytes(values),
                ));
            }
        }
        let vector =
            |name: &str, v: &[f64]| (name.to_string(), Dtype::F64, vec![v.len()], f64_bytes(v));
        // Matrices row-major, as numpy reads them.
        let matrix = |name: &str, m: &faer::Mat<f64>| {
            let values: Vec<f64> = (0..m.nrows())
                .flat_map(|r| (0..m.ncols()).map(move |c| m[(r, c)]))
                .collect();
            (
                name.to_string(),
                Dtype::F64,
                vec![m.nrows(), m.ncols()],
                f64_bytes(&values),
            )
        };
        match &state.strategy {
            None => {}
            Some(Strategy::Cem(c)) => {
                named.push(vector("es.cem.mean", &c.mean));
                named.push(vector("es.cem.std", &c.std));
            }
            Some(Strategy::CmaEs(c)) => {
                named.push(vector("es.cma.mean", &c.mean));
                named.push(vector("es.cma.sigma", &[c.sigma]));
                named.push(vector("es.cma.pc", &c.pc));
                named.push(vector("es.cma.ps", &c.ps));
                match &c.covariance {
                    Covariance::Separable { c } => named.push(vector("es.cma.c_diag", c)),
                    Covariance::Full { c, b, d } => {
                        named.push(matrix("es.cma.c", c));
                        named.push(matrix("es.cma.b", b));
                        named.push(vector("es.cma.d", d));
                    }
                }
            }
        }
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
        let vector = |name: &str| -> Result<Option<Vec<f64>>, CheckpointError> {
            match tensors.tensor(name) {
                Err(_) => Ok(None),
                Ok(view) if view.dtype() == Dtype::F64 && view.shape().len() == 1 => Ok(Some(
                    view.data()
                        .chunks_exact(8)
                        .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                        .collect(),
                )),
                Ok(_) => Err(err(&tensors_path, format!("`{name}` is not an f64 vector"))),
            }
        };
        let required = |name: &str| {
            vector(name)?.ok_or_else(|| err(&tensors_path, format!("no tensor `{name}`")))
        };
        let params = required("learner.params")?;
        let warm = required("dual.warm_start")?;
        if warm.len() != 2 {
            return Err(err(&tensors_path, "`dual.warm_start` needs 2 values"));
        }
        let baseline = match field("baseline")? {
            "none" => Baseline::None,
            "linear" => Baseline::Linear {
                coefficients: vector("baseline.linear")?,
            },
            kind @ ("compatible-current" | "compatible-previous") => Baseline::Compatible {
                v: required("baseline.compatible_v")?,
                fit: if kind == "compatible-current" {
                    BaselineFit::Current
                } else {
                    BaselineFit::Previous
                },
            },
            other => return Err(err(&tensors_path, format!("unknown baseline `{other}`"))),
        };
        let matrix = |name: &str, n: usize| -> Result<faer::Mat<f64>, CheckpointError> {
            let view = tensors
                .tensor(name)
                .map_err(|_| err(&tensors_path, format!("no tensor `{name}`")))?;
            if view.dtype() != Dtype::F64 || view.shape() != [n, n] {
                return Err(err(
                    &tensors_path,
                    format!("`{name}` is not an f64 {n} x {n} matrix"),
                ));
            }
            let values: Vec<f64> = view
                .data()
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                .collect();
            Ok(faer::Mat::from_fn(n, n, |r, c| values[r * n + c]))
        };
        let n = params.len();
        let sized = |name: &str, v: Vec<f64>| {
            if v.len() == n {
                Ok(v)
            } else {
                Err(err(
                    &tensors_path,
                    format!("`{name}` has {} values, not {n}", v.len()),
                ))
            }
        };
        let strategy = match sidecar.es {
            None => None,
            Some(EsSidecar::Cem {
                n_samples,
                elite_frac,
                init_std,
                extra_std,
                extra_decay,
                generation,
            }) => Some(Strategy::Cem(Cem {
                settings: CemSettings {
                    n_samples,
                    elite_frac,
                    init_std,
                    extra_std,
                    extra_decay,
                },
                mean: sized("es.cem.mean", required("es.cem.mean")?)?,
                std: sized("es.cem.std", required("es.cem.std")?)?,
                generation,
            })),
            Some(EsSidecar::CmaEs {
                lambda,
                separable,
                evaluations,
                eigen_evaluations,
                generation,
            }) => {
                let sigma = required("es.cma.sigma")?;
                let covariance = if separable {
                    Covariance::Separable {
                        c: sized("es.cma.c_diag", required("es.cma.c_diag")?)?,
                    }
                } else {
                    Covariance::Full {
                        c: matrix("es.cma.c", n)?,
                        b: matrix("es.cma.b", n)?,
                        d: sized("es.cma.d", required("es.cma.d")?)?,
                    }
                };
                Some(Strategy::CmaEs(Box::new(CmaEs {
                    constants: Constants::new(n, Some(lambda), separable),
                    mean: sized("es.cma.mean", required("es.cma.mean")?)?,
                    sigma: *sigma
                        .first()
                        .ok_or_else(|| err(&tensors_path, "`es.cma.sigma` is empty"))?,
                    pc: sized("es.cma.pc", required("es.cma.pc")?)?,
                    ps: sized("es.cma.ps", required("es.cma.ps")?)?,
                    covariance,
                    evaluations,
                    eigen_evaluations,
                    generation,
                })))
            }
        };
        let adam = match sidecar.adam_steps {
            None => None,
            Some(steps) => Some(Adam {
                m: required("optimizer.adam_m")?,
                v: required("optimizer.adam_v")?,
                steps,
            }),
        };
        Ok(Checkpoint {
            path: tensors_path,
            learner: LearnerState {
                params,
                iteration: sidecar.iteration,
                policy_version: sidecar.policy_version,
                env_steps: sidecar.env_steps,
                baseline,
                dual_warm: (warm[0], warm[1]),
                non_finite_updates: sidecar.non_finite_updates,
                adam,
                strategy,
            },
            shell: sidecar.shell,
            seed: sidecar.seed,
            spec_hash,
            skipped: Vec::new(),
        })
    }
}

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
        .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
        .collect();
    Ok((params, iteration))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{AlgorithmConfig, BaselineKind, SamplingConfig};
    use protocol::NetworkConfig;

    fn learner(baseline: BaselineKind) -> Learner {
        crate::driver::tests::learner(AlgorithmConfig {
            baseline,
            ..AlgorithmConfig::default()
        })
        .unwrap()
    }

    fn tempdir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cops-ckpt-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// A state no fresh learner has: every field moved off its default.
    fn moved(learner: &Learner, baseline: Baseline) -> LearnerState {
        let mut state = learner.state();
        for (i, p) in state.params.iter_mut().enumerate() {
            *p = f64::from((*p + i as f64 * 1e-3) as f32);
        }
        state.iteration = 12;
        state.policy_version = 11;
        state.env_steps = 60_123;
        state.baseline = baseline;
        state.dual_warm = (0.123_456_789_012_345_67, 3.0e-7);
        state.non_finite_updates = 2;
        state
    }

    #[test]
    fn a_checkpoint_gives_back_exactly_the_state_it_saved() {
        let cases = [
            (BaselineKind::None, Baseline::None),
            (
                BaselineKind::Linear,
                Baseline::Linear {
                    coefficients: Some((0..14).map(|i| f64::from(i) / 3.0).collect()),
                },
            ),
            (
                BaselineKind::Linear,
                Baseline::Linear { coefficients: None },
            ),
        ];
        for (kind, baseline) in cases {
            let dir = tempdir(&format!("{kind:?}"));
            let mut l = learner(kind);
            let state = moved(&l, baseline);
            l.restore(state.clone()).unwrap();
            let shell = ShellState {
                rejected_batches: 3,
                slot_retries: 4,
                actor_restarts: 1,
                wall_s: 12.5,
            };
            let checkpoints = CheckpointDir::new(&dir, 3);
            checkpoints.write(&l, &shell, 0xfeed).unwrap();
            let back = checkpoints.latest().unwrap().unwrap();
            assert_eq!(back.learner, state, "{kind:?}");
            assert_eq!((back.shell, back.seed, back.spec_hash), (shell, 7, 0xfeed));
            // A fresh learner restored from it is the saved one.
            let mut fresh = learner(kind);
            fresh.restore(back.learner).unwrap();
            assert_eq!(fresh.state(), state);
            std::fs::remove_dir_all(dir).unwrap();
        }
    }

    #[test]
    fn a_policy_file_gives_back_the_exact_parameters_and_is_told_from_a_checkpoint() {
        let dir = tempdir("policy");
        std::fs::create_dir_all(&dir).unwrap();
        let mut l = learner(BaselineKind::None);
        let state = moved(&l, Baseline::None);
        l.restore(state.clone()).unwrap();
        let path = dir.join("policy.safetensors");
        let about = [("env", "test".to_string())];
        write_policy(&path, &state.params, 10, l.network().blocks(), &about).unwrap();
        assert_eq!(read_policy(&path).unwrap(), (state.params.clone(), 10));
        // Other readers see the layout and what made it.
        let bytes = std::fs::read(&path).unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().clone().unwrap();
        assert_eq!(meta["env"], "test");
        let first = &l.network().blocks()[0];
        assert!(
            meta["blocks"].starts_with(&format!("{}{:?} ", first.name, first.shape)),
            "{}",
            meta["blocks"]
        );
        // A checkpoint, or garbage, is not a policy file.
        let checkpoint = CheckpointDir::new(&dir, 1)
            .write(&l, &ShellState::default(), 1)
            .unwrap();
        let e = read_policy(&checkpoint).unwrap_err().to_string();
        assert!(e.contains("not a cops policy file"), "{e}");
        std::fs::write(&path, b"not safetensors").unwrap();
        assert!(read_policy(&path).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn the_compatible_baseline_and_the_policy_tensors_are_saved_for_other_readers() {
        let dir = tempdir("compatible");
        let mut l = learner(BaselineKind::Compatible);
        let n = l.network().n_params();
        let v: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let state = moved(
            &l,
            Baseline::Compatible {
                v: v.clone(),
                fit: BaselineFit::Current,
            },
        );
        l.restore(state.clone()).unwrap();
        let path = CheckpointDir::new(&dir, 1)
            .write(&l, &ShellState::default(), 1)
            .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let tensors = SafeTensors::deserialize(&bytes).unwrap();
        // Every block of the network as an f32 tensor of its shape, equal to the params.
        for block in l.network().blocks() {
            let t = tensors.tensor(&format!("policy.{}", block.name)).unwrap();
            assert_eq!((t.dtype(), t.shape()), (Dtype::F32, block.shape.as_slice()));
            let first = f32::from_le_bytes(t.data()[..4].try_into().unwrap());
            assert_eq!(f64::from(first), state.params[block.offset]);
        }
        let back = CheckpointDir::new(&dir, 1).latest().unwrap().unwrap();
        assert_eq!(back.learner, state);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn vpg_s_adam_moments_are_saved() {
        let dir = tempdir("adam");
        let mut config = AlgorithmConfig::default();
        config.algo = crate::config::Algo::Vpg;
        let spec = learner(BaselineKind::None).spec().clone();
        let mut l = Learner::new(
            spec,
            &NetworkConfig::default(),
            config,
            SamplingConfig::default(),
            7,
        )
        .unwrap();
        let mut state = l.state();
        let n = state.params.len();
        state.adam = Some(Adam {
            m: (0..n).map(|i| i as f64 * 1e-3).collect(),
            v: (0..n).map(|i| i as f64 * 1e-6).collect(),
            steps: 17,
        });
        l.restore(state.clone()).unwrap();
        CheckpointDir::new(&dir, 1)
            .write(&l, &ShellState::default(), 1)
            .unwrap();
        let back = CheckpointDir::new(&dir, 1).latest().unwrap().unwrap();
        assert_eq!(back.learner, state);
        // A learner of another algorithm refuses it.
        let mut other = learner(BaselineKind::None);
        assert!(
            other
                .restore(back.learner)
                .unwrap_err()
                .contains("optimiser")
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    fn learner_for(algo: crate::config::Algo, tweak: impl FnOnce(&mut AlgorithmConfig)) -> Learner {
        let mut config = AlgorithmConfig {
            algo,
            ..AlgorithmConfig::default()
        };
        tweak(&mut config);
        let spec = learner(BaselineKind::None).spec().clone();
        Learner::new(
            spec,
            &NetworkConfig::default(),
            config,
            SamplingConfig::default(),
            7,
        )
        .unwrap()
    }

    #[test]
    fn the_evolution_strategies_state_is_saved_whole() {
        use crate::config::Algo;
        type Tweak = fn(&mut AlgorithmConfig);
        let cases: [(Algo, Tweak); 3] = [
            (Algo::Cem, |c| c.cem_extra_decay = 37.5),
            (Algo::CmaEs, |c| c.cma_separable = true),
            (Algo::CmaEs, |c| c.cma_lambda = 7),
        ];
        for (i, (algo, tweak)) in cases.into_iter().enumerate() {
            let dir = tempdir(&format!("es{i}"));
            let mut l = learner_for(algo, tweak);
            let mut state = l.state();
            let n = state.params.len();
            let wave = |k: f64| -> Vec<f64> { (0..n).map(|j| (j as f64 * k).sin()).collect() };
            match state.strategy.as_mut().unwrap() {
                Strategy::Cem(c) => {
                    c.mean = wave(0.1);
                    c.std = wave(0.2).iter().map(|v| v.abs()).collect();
                    c.generation = 12;
                }
                Strategy::CmaEs(c) => {
                    c.mean = wave(0.3);
                    c.sigma = 0.123_456_789;
                    c.pc = wave(0.4);
                    c.ps = wave(0.5);
                    c.evaluations = 1234;
                    c.eigen_evaluations = 1000;
                    c.generation = 99;
                    match &mut c.covariance {
                        Covariance::Separable { c } => *c = wave(0.6),
                        Covariance::Full { c, b, d } => {
                            *c = faer::Mat::from_fn(n, n, |r, s| ((r * n + s) as f64).cos());
                            *b = faer::Mat::from_fn(n, n, |r, s| ((r + 2 * s) as f64).sin());
                            *d = wave(0.7);
                        }
                    }
                }
            }
            l.restore(state.clone()).unwrap();
            CheckpointDir::new(&dir, 1)
                .write(&l, &ShellState::default(), 1)
                .unwrap();
            let back = CheckpointDir::new(&dir, 1).latest().unwrap().unwrap();
            assert_eq!(back.learner, state, "case {i}");
            let mut fresh = learner_for(algo, tweak);
            fresh.restore(back.learner).unwrap();
            // Another CEM setting refuses it.
            let mut other = learner_for(algo, |c| c.cem_n_samples = 3);
            if algo == Algo::Cem {
                assert!(other.restore(state).is_err());
            }
            std::fs::remove_dir_all(dir).unwrap();
        }
    }

    #[test]
    fn only_the_newest_checkpoints_are_kept() {
        let dir = tempdir("keep");
        let mut l = learner(BaselineKind::None);
        let checkpoints = CheckpointDir::new(&dir, 2);
        for k in [3, 6, 9, 12] {
            let mut state = l.state();
            state.iteration = k;
            l.restore(state).unwrap();
            checkpoints.write(&l, &ShellState::default(), 1).unwrap();
        }
        assert_eq!(checkpoints.iterations().unwrap(), vec![9, 12]);
        let files = std::fs::read_dir(checkpoints.path()).unwrap().count();
        assert_eq!(
            files, 4,
            "two tensors files and two sidecars, no temporaries"
        );
        assert_eq!(checkpoints.latest().unwrap().unwrap().learner.iteration, 12);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[derive(Debug)]
    enum Damage {
        Truncate,
        Random,
        Sidecar(String),
    }

    /// How a fuzz case damages a checkpoint.
    #[derive(Clone, Debug)]
    enum Mutation {
        /// Cut the tensors file at this fraction of its length.
        Truncate(f64),
        /// Flip these bits (byte index fractions and bit numbers) of the tensors file.
        Flip(Vec<(f64, u8)>),
        /// Re-serialize with tensor (index) dropped, renamed, reshaped flat, or retyped.
        Tensor(usize, u8),
        /// Drop line (index) of the sidecar, or replace its value.
        Sidecar(usize, Option<String>),
    }

    fn mutation() -> impl proptest::strategy::Strategy<Value = Mutation> {
        use proptest::prelude::*;
        prop_oneof![
            (0.0f64..1.0).prop_map(Mutation::Truncate),
            prop::collection::vec((0.0f64..1.0, 0u8..8), 1..6).prop_map(Mutation::Flip),
            (0usize..8, 0u8..4).prop_map(|(i, how)| Mutation::Tensor(i, how)),
            (
                0usize..16,
                prop::option::of(prop_oneof![
                    Just("-1".to_string()),
                    Just("\"x\"".to_string()),
                    Just("1e999".to_string()),
                    Just("18446744073709551616".to_string()),
                ])
            )
                .prop_map(|(i, v)| Mutation::Sidecar(i, v)),
        ]
    }

    fn damage(tensors: &Path, sidecar: &Path, m: &Mutation) {
        let bytes = std::fs::read(tensors).unwrap();
        match m {
            Mutation::Truncate(f) => {
                std::fs::write(tensors, &bytes[..(bytes.len() as f64 * f) as usize]).unwrap()
            }
            Mutation::Flip(flips) => {
                let mut bytes = bytes;
                for &(f, bit) in flips {
                    let i = ((bytes.len() - 1) as f64 * f) as usize;
                    bytes[i] ^= 1 << bit;
                }
                std::fs::write(tensors, bytes).unwrap();
            }
            Mutation::Tensor(index, how) => {
                let st = SafeTensors::deserialize(&bytes).unwrap();
                let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
                names.sort();
                let target = names[index % names.len()].clone();
                let mut views = Vec::new();
                for name in &names {
                    let t = st.tensor(name).unwrap();
                    let (mut name, mut dtype, mut shape) =
                        (name.to_string(), t.dtype(), t.shape().to_vec());
                    if *name == target {
                        match how {
                            0 => continue,
                            1 => name.push_str(".renamed"),
                            2 => shape = vec![shape.iter().product()],
                            _ => {
                                dtype = match dtype {
                                    Dtype::F64 => Dtype::I64,
                                    Dtype::F32 => Dtype::I32,
                                    other => other,
                                }
                            }
                        }
                    }
                    views.push((name, TensorView::new(dtype, shape, t.data()).unwrap()));
                }
                let metadata = st_metadata(&bytes);
                std::fs::write(tensors, safetensors::serialize(views, metadata).unwrap()).unwrap();
            }
            Mutation::Sidecar(line, value) => {
                let text = std::fs::read_to_string(sidecar).unwrap();
                let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
                let i = line % lines.len();
                match value {
                    None => {
                        lines.remove(i);
                    }
                    Some(v) => {
                        let key = lines[i].split('=').next().unwrap_or("").trim().to_string();
                        lines[i] = format!("{key} = {v}");
                    }
                }
                std::fs::write(sidecar, lines.join("\n")).unwrap();
            }
        }
    }

    /// The metadata of a safetensors file, to write it back unchanged.
    fn st_metadata(bytes: &[u8]) -> Option<std::collections::HashMap<String, String>> {
        let (_, meta) = SafeTensors::read_metadata(bytes).ok()?;
        meta.metadata().clone()
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 300, ..Default::default() })]

        /// A checkpoint damaged any of these ways is refused with its path on one line, or
        /// reads back as a state the learner either restores or refuses: never a panic.
        #[test]
        fn a_damaged_checkpoint_is_refused_or_restored_never_a_panic(m in mutation()) {
            let dir = tempdir("fuzz");
            let l = learner(BaselineKind::Linear);
            let checkpoints = CheckpointDir::new(&dir, 3);
            let path = checkpoints.write(&l, &ShellState::default(), 1).unwrap();
            damage(&path, &path.with_extension("state.toml"), &m);
            match checkpoints.read(0) {
                Ok(back) => {
                    let mut fresh = learner(BaselineKind::Linear);
                    let _ = fresh.restore(back.learner);
                }
                Err(e) => {
                    let text = e.to_string();
                    proptest::prop_assert!(text.contains("iter-000000"), "{}", text);
                    proptest::prop_assert!(!text.contains('\n'), "{}", text);
                }
            }
            std::fs::remove_dir_all(dir).unwrap();
        }
    }

    #[test]
    fn a_damaged_or_foreign_checkpoint_is_refused_with_its_path() {
        let dir = tempdir("damaged");
        let l = learner(BaselineKind::None);
        let checkpoints = CheckpointDir::new(&dir, 3);
        let path = checkpoints.write(&l, &ShellState::default(), 1).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let e = checkpoints.latest().unwrap_err();
        assert!(e.to_string().contains("iter-000000.safetensors"), "{e}");
        std::fs::write(&path, bytes).unwrap();
        assert!(checkpoints.latest().unwrap().is_some());
        // A damaged newest checkpoint is passed over for the newest sound one, and named.
        let mut l2 = learner(BaselineKind::None);
        let mut state = l2.state();
        state.iteration = 5;
        l2.restore(state).unwrap();
        let newest = checkpoints.write(&l2, &ShellState::default(), 1).unwrap();
        let sidecar = newest.with_extension("state.toml");
        for damage in [
            Damage::Truncate,
            Damage::Random,
            Damage::Sidecar("iteration = [\n".into()),
        ] {
            let (tensors, toml_text) = (
                std::fs::read(&newest).unwrap(),
                std::fs::read(&sidecar).unwrap(),
            );
            match &damage {
                Damage::Truncate => std::fs::write(&newest, &tensors[..tensors.len() / 3]).unwrap(),
                Damage::Random => std::fs::write(&newest, vec![0x5a; tensors.len()]).unwrap(),
                Damage::Sidecar(text) => std::fs::write(&sidecar, text).unwrap(),
            }
            let back = checkpoints.latest().unwrap().unwrap();
            assert_eq!(back.path, path, "{damage:?}");
            assert_eq!(back.skipped.len(), 1, "{damage:?}");
            assert!(
                back.skipped[0].contains("iter-000005"),
                "{:?}",
                back.skipped
            );
            assert!(!back.skipped[0].contains('\n'), "{:?}", back.skipped);
            std::fs::write(&newest, tensors).unwrap();
            std::fs::write(&sidecar, toml_text).unwrap();
        }
        assert!(checkpoints.latest().unwrap().unwrap().skipped.is_empty());
        // A state that does not fit the network is refused by the learner.
        let mut other = learner(BaselineKind::None);
        let mut state = other.state();
        state.params.pop();
        assert!(other.restore(state).unwrap_err().contains("parameters"));
        let mut state = other.state();
        state.baseline = Baseline::Linear { coefficients: None };
        assert!(other.restore(state).unwrap_err().contains("baseline"));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
