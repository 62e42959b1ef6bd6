//! A run: its directory, and training with actors and the learner in one process.

use std::path::{Path, PathBuf};
use std::time::Duration;

use actor::runtime::{ActorTimeouts, run_actor};
use actor::sampler::SlotSampler;
use learner::Learner;
use learner::metrics::{Diagnostics, TrainMetrics};
use learner::service::{ServiceError, WorkQueue};
use learner::session::{Session, SessionError, Start};
use protocol::Network;
use protocol::transport::in_process::InProcessLearner;

use crate::config::{ConfigError, RunConfig};

/// The default run directory: `runs/<env>__<algo>__s<seed>__<timestamp>`.
pub fn default_run_dir(config: &RunConfig) -> PathBuf {
    let stamp = chrono::Local::now().format("%Y%m%d-%H%M%S");
    PathBuf::from("runs").join(format!(
        "{}__{}__s{}__{stamp}",
        config.env.id.replace(':', "_"),
        config.algorithm.algo.name(),
        config.run.seed
    ))
}

/// Whether `dir` holds a run that got going: a metrics row or a checkpoint. A directory
/// left by a start that failed before its first iteration (a config, a launch file, logs)
/// does not count, so that the same command can be given again once the cause is fixed.
pub fn holds_a_run(dir: &Path) -> bool {
    let rows = std::fs::read_to_string(dir.join("metrics.csv"))
        .map_or(0, |m| m.lines().count().saturating_sub(1));
    let checkpoints =
        std::fs::read_dir(dir.join("checkpoints")).map_or(0, |entries| entries.flatten().count());
    rows > 0 || checkpoints > 0
}

/// Creates `dir` with the resolved `config.toml`. Refuses (as a usage error) a directory
/// that already holds a run, so that nothing is overwritten, and a path that is no directory.
pub fn create_run_dir(dir: &Path, config: &RunConfig) -> crate::Result<()> {
    let usage = |why: String| ConfigError(format!("--run-dir {}: {why}", dir.display()));
    if dir.exists() && !dir.is_dir() {
        return Err(usage("exists and is not a directory".into()).into());
    }
    if holds_a_run(dir) {
        return Err(usage("already holds a run; choose another --run-dir".into()).into());
    }
    std::fs::create_dir_all(dir).map_err(|e| usage(e.to_string()))?;
    let text = toml::to_string(config)?;
    let path = dir.join("config.toml");
    std::fs::write(&path, text)
        .map_err(|e| crate::Error::failed(format!("{}: {e}", path.display())))?;
    Ok(())
}

/// Actor threads and a learner in one process, talking over the in-process transport.
pub struct InProcessRun {
    learner: Learner,
    transport: InProcessLearner,
    queue: WorkQueue,
    actors: Vec<ActorThread>,
}

type ActorThread =
    std::thread::JoinHandle<Result<actor::runtime::ActorReport, actor::runtime::ActorError>>;

impl InProcessRun {
    /// Builds the learner and starts `actor_threads` actors.
    pub fn start(config: &RunConfig, actor_threads: usize) -> crate::Result<Self> {
        Self::start_with(config, actor_threads, ActorTimeouts::default())
    }

    /// [`InProcessRun::start`] with the actors' `timeouts`.
    pub fn start_with(
        config: &RunConfig,
        actor_threads: usize,
        timeouts: ActorTimeouts,
    ) -> crate::Result<Self> {
        Self::start_env(
            actor::make_env(&config.env)?,
            config,
            actor_threads,
            timeouts,
        )
    }

    /// [`InProcessRun::start_with`] for `env`, any [`actor::Env`]: a user's own, registered
    /// nowhere (`config.env.id` must be its spec's).
    pub fn start_env<E: actor::Env + Clone + 'static>(
        env: E,
        config: &RunConfig,
        actor_threads: usize,
        timeouts: ActorTimeouts,
    ) -> crate::Result<Self> {
        let spec = actor::Env::spec(&env).clone();
        crate::ensure!(
            spec.id == config.env.id,
            "the config's env `{}` is not the env given, `{}`",
            config.env.id,
            spec.id
        );
        let learner = Learner::new(
            spec.clone(),
            &config.network,
            config.algorithm.clone(),
            config.sampling.clone(),
            config.run.seed,
        )?
        .with_exploration(&config.exploration)?;
        let transport = InProcessLearner::new();
        let actors = (0..actor_threads.max(1) as u32)
            .map(|id| {
                let mut end = transport.connect(id);
                let network = Network::new(&config.network, spec.input_dim, spec.n_actions)?;
                let mut sampler = SlotSampler::new(env.clone(), network);
                Ok(std::thread::Builder::new()
                    .name(format!("actor-{id}"))
                    .spawn(move || run_actor(&mut end, &mut sampler, id, timeouts))?)
            })
            .collect::<crate::Result<_>>()?;
        Ok(Self {
            learner,
            transport,
            queue: WorkQueue::default(),
            actors,
        })
    }

    pub fn learner(&self) -> &Learner {
        &self.learner
    }

    pub fn learner_mut(&mut self) -> &mut Learner {
        &mut self.learner
    }

    pub fn counters(&self) -> learner::service::ServiceCounters {
        self.queue.counters
    }

    /// Samples the learner's next iteration: the checked slot batches, in slot order.
    pub fn collect(&mut self) -> crate::Result<Vec<protocol::SlotBatch>> {
        let never = std::sync::atomic::AtomicBool::new(false);
        self.learner.begin_iteration();
        self.queue
            .collect_iteration(
                &mut self.transport,
                &self.learner,
                Duration::from_millis(200),
                &never,
            )
            .map_err(|e| with_actor_errors(e.into(), &mut self.actors))
    }

    /// Stops the actors.
    pub fn finish(mut self) -> crate::Result<()> {
        let n = self.actors.len();
        self.queue
            .shutdown(&mut self.transport, n, Duration::from_secs(30))?;
        for h in self.actors {
            h.join()
                .map_err(|_| crate::Error::failed("an actor thread panicked"))??;
        }
        Ok(())
    }
}

/// `error`, preceded by why the actor threads that have ended did so: when the learner
/// fails because its actors are gone, their reason is the one that matters.
/// The ended threads are joined and taken out of `actors`.
fn with_actor_errors(error: crate::Error, actors: &mut Vec<ActorThread>) -> crate::Error {
    let mut reasons = Vec::new();
    let mut running = Vec::new();
    for h in std::mem::take(actors) {
        if !h.is_finished() {
            running.push(h);
            continue;
        }
        let name = h.thread().name().unwrap_or("an actor").to_string();
        match h.join() {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => reasons.push(format!("{name}: {e}")),
            Err(_) => reasons.push(format!("{name} panicked")),
        }
    }
    *actors = running;
    if reasons.is_empty() {
        error
    } else {
        crate::Error::Failed(format!("{}: {error}", reasons.join("; ")))
    }
}

/// Trains for `config.run.iterations` iterations with `actor_threads` in-process actors,
/// appending to `dir/metrics.csv` and calling `on_iteration` after each row.
pub fn train_in_process(
    config: &RunConfig,
    dir: &Path,
    actor_threads: usize,
    on_iteration: impl FnMut(&TrainMetrics, &Diagnostics),
) -> crate::Result<Vec<TrainMetrics>> {
    let never = std::sync::atomic::AtomicBool::new(false);
    train_in_process_until(config, dir, actor_threads, false, &never, on_iteration)
}

/// [`train_in_process`], optionally resuming from `dir`'s newest checkpoint, and stopping
/// (with a final checkpoint) once `stop` turns true. Returns the rows this call wrote.
pub fn train_in_process_until(
    config: &RunConfig,
    dir: &Path,
    actor_threads: usize,
    resume: bool,
    stop: &std::sync::atomic::AtomicBool,
    on_iteration: impl FnMut(&TrainMetrics, &Diagnostics),
) -> crate::Result<Vec<TrainMetrics>> {
    let env = actor::make_env(&config.env)?;
    train_env_until(env, config, dir, actor_threads, resume, stop, on_iteration)
}

/// Trains `env`, any [`actor::Env`] (a user's own, registered nowhere), in this process with
/// `actor_threads` actor threads: what `launcher --actors 0` does for a built-in env, with
/// the same metrics, checkpoints and determinism. `config` is [`crate::config::compose_for`]'s
/// for the env's spec; the run directory must exist ([`create_run_dir`]).
pub fn train_env_in_process<E: actor::Env + Clone + 'static>(
    env: E,
    config: &RunConfig,
    dir: &Path,
    actor_threads: usize,
    on_iteration: impl FnMut(&TrainMetrics, &Diagnostics),
) -> crate::Result<Vec<TrainMetrics>> {
    let never = std::sync::atomic::AtomicBool::new(false);
    train_env_until(env, config, dir, actor_threads, false, &never, on_iteration)
}

/// [`train_env_in_process`], optionally resuming, stopping once `stop` turns true.
pub fn train_env_until<E: actor::Env + Clone + 'static>(
    env: E,
    config: &RunConfig,
    dir: &Path,
    actor_threads: usize,
    resume: bool,
    stop: &std::sync::atomic::AtomicBool,
    mut on_iteration: impl FnMut(&TrainMetrics, &Diagnostics),
) -> crate::Result<Vec<TrainMetrics>> {
    let run = InProcessRun::start_env(env, config, actor_threads, ActorTimeouts::default())?;
    let InProcessRun {
        learner,
        mut transport,
        queue,
        mut actors,
    } = run;
    let queue = queue.with_max_rejected(config.actors.max_rejected);
    let (mut session, start) = Session::start(learner, queue, dir, &config.checkpoint, resume)?;
    if let Start::Resumed {
        path,
        iteration,
        skipped,
    } = &start
    {
        for damaged in skipped {
            tracing::warn!("passed over a damaged checkpoint: {damaged}");
        }
        tracing::info!(
            "resumed from {} ({iteration} iterations done)",
            path.display()
        );
    }
    let mut rows = Vec::new();
    while session.learner().iteration() < config.run.iterations
        && !stop.load(std::sync::atomic::Ordering::Relaxed)
    {
        let (row, diagnostics) =
            match session.iteration(&mut transport, Duration::from_millis(200), stop) {
                Ok(done) => done,
                Err(SessionError::Service(ServiceError::Stopped { .. })) => break,
                Err(e) => return Err(with_actor_errors(e.into(), &mut actors)),
            };
        on_iteration(&row, &diagnostics);
        rows.push(row);
    }
    session.save()?;
    let (learner, queue) = session.into_parts();
    InProcessRun {
        learner,
        transport,
        queue,
        actors,
    }
    .finish()?;
    Ok(rows)
}
