//! A training session: the loop around [`Learner::step`] that the in-process mode and the
//! learner process both run. Each iteration it collects the slot batches over a transport,
//! updates, appends the metrics row and writes a checkpoint when one is due; it can start
//! from the newest checkpoint of a run directory instead (`--resume`), truncating
//! `metrics.csv` to the checkpoint's iteration so that the curve continues seamlessly.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use protocol::spec_hash;
use protocol::transport::{LearnerTransport, ReceivedBatch};

use crate::checkpoint::{CheckpointDir, CheckpointError, ShellState};
use crate::config::CheckpointConfig;
use crate::driver::Learner;
use crate::metrics::{Diagnostics, MetricsWriter, TrainMetrics};
use crate::service::{ServiceError, WorkQueue};

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot resume from {path}: {why}")]
    Resume { path: PathBuf, why: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SessionError + '_ {
    move |source| SessionError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Where a session started.
#[derive(Clone, Debug, PartialEq)]
pub enum Start {
    Fresh,
    /// From the checkpoint at this path, with this many iterations done.
    Resumed {
        path: PathBuf,
        iteration: u64,
        /// Newer checkpoints that could not be read (one line each).
        skipped: Vec<String>,
    },
    /// `--resume` found no checkpoint: the run starts again from iteration 0.
    NoCheckpoint,
}

/// The learner with its work queue, metrics file and checkpoints.
pub struct Session {
    learner: Learner,
    queue: WorkQueue,
    metrics: MetricsWriter,
    metrics_path: PathBuf,
    checkpoints: CheckpointDir,
    every: u64,
    spec_hash: u64,
    started: Instant,
    /// Wall time and restarts of the run before this process took it over.
    earlier: ShellState,
    restarts_now: u64,
    saved_at: Option<u64>,
}

/// Keeps the header and the rows of iterations before `iteration`: what a resumed run
/// would otherwise write twice.
fn truncate_metrics(path: &Path, iteration: u64) -> Result<(), SessionError> {
    if !path.exists() {
        return Ok(());
    }
    let file = std::fs::File::open(path).map_err(io(path))?;
    let mut kept = Vec::new();
    for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.map_err(io(path))?;
        let row_iteration = line.split(',').next().and_then(|v| v.parse::<u64>().ok());
        match row_iteration {
            Some(k) if k < iteration => kept.push(line),
            Some(_) => break,
            // The header (and nothing else is unnumbered).
            None if i == 0 => kept.push(line),
            None => break,
        }
    }
    let tmp = path.with_extension("csv.tmp");
    let mut out = std::fs::File::create(&tmp).map_err(io(&tmp))?;
    for line in &kept {
        writeln!(out, "{line}").map_err(io(&tmp))?;
    }
    out.sync_all().map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

impl Session {
    /// A session writing into `run_dir`. With `resume`, the learner continues from the
    /// newest checkpoint there (which must fit its spec, network and seed).
    pub fn start(
        mut learner: Learner,
        mut queue: WorkQueue,
        run_dir: &Path,
        checkpoint: &CheckpointConfig,
        resume: bool,
    ) -> Result<(Self, Start), SessionError> {
        let hash = spec_hash(learner.spec(), learner.network());
        let checkpoints = CheckpointDir::new(run_dir, checkpoint.keep);
        let metrics_path = run_dir.join("metrics.csv");
        let mut earlier = ShellState::default();
        let mut start = Start::Fresh;
        if resume {
            match checkpoints.latest()? {
                Some(saved) => {
                    let refuse = |why: String| SessionError::Resume {
                        path: saved.path.clone(),
                        why,
                    };
                    if saved.spec_hash != hash {
                        return Err(refuse(format!(
                            "it was written for spec hash {:#x}, this run's env and network give {hash:#x}",
                            saved.spec_hash
                        )));
                    }
                    if saved.seed != learner.seed() {
                        return Err(refuse(format!(
                            "it was written with seed {}, the config says {}",
                            saved.seed,
                            learner.seed()
                        )));
                    }
                    learner.restore(saved.learner.clone()).map_err(refuse)?;
                    queue.counters.rejected_batches = saved.shell.rejected_batches;
                    queue.counters.slot_retries = saved.shell.slot_retries;
                    earlier = saved.shell;
                    start = Start::Resumed {
                        path: saved.path.clone(),
                        iteration: saved.learner.iteration,
                        skipped: saved.skipped.clone(),
                    };
                }
                None => start = Start::NoCheckpoint,
            }
            truncate_metrics(&metrics_path, learner.iteration())?;
        }
        let exploring = learner.exploration().is_some();
        let metrics = MetricsWriter::open(&metrics_path, exploring).map_err(io(&metrics_path))?;
        Ok((
            Self {
                learner,
                queue,
                metrics,
                metrics_path,
                checkpoints,
                every: checkpoint.every_iterations,
                spec_hash: hash,
                started: Instant::now(),
                earlier,
                restarts_now: 0,
                saved_at: None,
            },
            start,
        ))
    }

    pub fn learner(&self) -> &Learner {
        &self.learner
    }

    fn shell(&self) -> ShellState {
        ShellState {
            rejected_batches: self.queue.counters.rejected_batches,
            slot_retries: self.queue.counters.slot_retries,
            actor_restarts: self.earlier.actor_restarts + self.restarts_now,
            wall_s: self.earlier.wall_s + self.started.elapsed().as_secs_f64(),
        }
    }

    /// Runs the learner's next iteration: collects it over `transport` (polling every
    /// `poll`, giving up once `stop` is set), updates, writes its metrics row and, when
    /// due, a checkpoint.
    pub fn iteration<T: LearnerTransport>(
        &mut self,
        transport: &mut T,
        poll: Duration,
        stop: &AtomicBool,
    ) -> Result<(TrainMetrics, Diagnostics), SessionError> {
        let t0 = Instant::now();
        self.learner.begin_iteration();
        let batches = self
            .queue
            .collect_iteration(transport, &self.learner, poll, stop)?;
        let t1 = Instant::now();
        let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
        let sampled: usize = views.iter().map(|v| v.n_steps()).sum();
        let row = self.learner.step(&views);
        drop(views);
        // Gives the loaned samples back to the actors before anything slow happens.
        drop(batches);
        let t2 = Instant::now();
        self.restarts_now = transport.actor_restarts();
        let shell = self.shell();
        let diagnostics = Diagnostics {
            wall_s: shell.wall_s,
            sample_s: (t1 - t0).as_secs_f64(),
            update_s: (t2 - t1).as_secs_f64(),
            steps_per_s: sampled as f64 / (t2 - t0).as_secs_f64(),
            actor_restarts: shell.actor_restarts,
            rejected_batches: shell.rejected_batches,
            slot_retries: shell.slot_retries,
            explore_s: self
                .learner
                .exploration()
                .map(|_| self.learner.explore_seconds()),
        };
        self.metrics
            .write(&row, &diagnostics)
            .map_err(io(&self.metrics_path))?;
        if self.every > 0 && self.learner.iteration().is_multiple_of(self.every) {
            self.save()?;
        }
        Ok((row, diagnostics))
    }

    /// Writes a checkpoint of the iterations completed so far, unless one exists already.
    pub fn save(&mut self) -> Result<Option<PathBuf>, SessionError> {
        let k = self.learner.iteration();
        if self.saved_at == Some(k) {
            return Ok(None);
        }
        let path = self
            .checkpoints
            .write(&self.learner, &self.shell(), self.spec_hash)?;
        self.saved_at = Some(k);
        Ok(Some(path))
    }

    /// The learner, for what comes after the last iteration.
    pub fn into_parts(self) -> (Learner, WorkQueue) {
        (self.learner, self.queue)
    }
}
