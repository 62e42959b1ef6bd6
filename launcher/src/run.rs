//! A run: its directory, and training with actors and the learner in one process.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use actor::runtime::{ActorTimeouts, run_actor};
use actor::sampler::SlotSampler;
use learner::Learner;
use learner::metrics::{Diagnostics, MetricsWriter, TrainMetrics};
use learner::service::WorkQueue;
use protocol::Network;
use protocol::transport::in_process::InProcessLearner;

use crate::config::RunConfig;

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

/// Creates `dir` with the resolved `config.toml`. Refuses a directory that already holds a
/// run, so that nothing is overwritten.
pub fn create_run_dir(dir: &Path, config: &RunConfig) -> anyhow::Result<()> {
    if dir.join("metrics.csv").exists() || dir.join("config.toml").exists() {
        anyhow::bail!(
            "run directory {} already holds a run; choose another --run-dir",
            dir.display()
        );
    }
    std::fs::create_dir_all(dir)?;
    let text = toml::to_string(config)?;
    std::fs::write(dir.join("config.toml"), text)?;
    Ok(())
}

/// Trains for `config.run.iterations` iterations with `actor_threads` in-process actors,
/// appending to `dir/metrics.csv` and calling `on_iteration` after each row.
pub fn train_in_process(
    config: &RunConfig,
    dir: &Path,
    actor_threads: usize,
    mut on_iteration: impl FnMut(&TrainMetrics, &Diagnostics),
) -> anyhow::Result<Vec<TrainMetrics>> {
    let env = actor::make_env(&config.env)?;
    let spec = actor::Env::spec(&env).clone();
    let mut learner = Learner::new(
        spec.clone(),
        &config.network,
        config.algorithm.clone(),
        config.sampling.clone(),
        config.run.seed,
    )?;
    let mut transport = InProcessLearner::new();
    let mut metrics = MetricsWriter::open(&dir.join("metrics.csv"))?;
    let actor_threads = actor_threads.max(1);
    let handles: Vec<_> = (0..actor_threads as u32)
        .map(|id| {
            let mut end = transport.connect(id);
            let network = Network::new(&config.network, spec.input_dim, spec.n_actions)
                .expect("checked by the learner");
            let mut sampler = SlotSampler::new(env.clone(), network);
            std::thread::Builder::new()
                .name(format!("actor-{id}"))
                .spawn(move || run_actor(&mut end, &mut sampler, id, ActorTimeouts::default()))
                .expect("spawn an actor thread")
        })
        .collect();
    let mut queue = WorkQueue::default();
    let started = Instant::now();
    let mut rows = Vec::new();
    for _ in 0..config.run.iterations {
        let t0 = Instant::now();
        let batches =
            queue.collect_iteration(&mut transport, &learner, Duration::from_millis(200))?;
        let t1 = Instant::now();
        let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
        let sampled: usize = views.iter().map(|v| v.n_steps()).sum();
        let row = learner.step(&views);
        let t2 = Instant::now();
        let diagnostics = Diagnostics {
            wall_s: started.elapsed().as_secs_f64(),
            sample_s: (t1 - t0).as_secs_f64(),
            update_s: (t2 - t1).as_secs_f64(),
            steps_per_s: sampled as f64 / (t2 - t0).as_secs_f64(),
            actor_restarts: 0,
            rejected_batches: queue.counters.rejected_batches,
            slot_retries: queue.counters.slot_retries,
        };
        metrics.write(&row, &diagnostics)?;
        on_iteration(&row, &diagnostics);
        rows.push(row);
    }
    queue.shutdown(&mut transport, actor_threads, Duration::from_secs(30))?;
    for h in handles {
        h.join()
            .map_err(|_| anyhow::anyhow!("an actor thread panicked"))??;
    }
    Ok(rows)
}
