//! `learner`: the learner process of a run. Start it and any number of
//! `actor --run-id ID --actor-id N --env E` processes, in any order:
//!
//! ```text
//! learner --run-id R --config configs/fvrs-5-7-noise.toml [--run-dir DIR] [--iterations N]
//! ```
//!
//! It adopts the first actor's env spec, tells the actors the network, runs the iterations,
//! writes `DIR/metrics.csv`, then tells the actors to stop. Exit codes: 0 success, 2 bad
//! input, 1 anything else.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use learner::config::RunSection;
use learner::metrics::{Diagnostics, MetricsWriter};
use learner::service::WorkQueue;
use learner::{AlgorithmConfig, Learner, SamplingConfig};
use protocol::transport::iceoryx::{IceoryxLearner, Limits, remove_run_files};
use protocol::transport::{ReceivedBatch, RunDescription};
use protocol::{NetworkConfig, spec_hash};
use serde::Deserialize;

/// `println!` that ignores a closed stdout (a pipe whose reader went away must not kill
/// the process mid-run).
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

#[derive(Parser)]
#[command(
    name = "learner",
    version,
    about = "The learner process of a COPS run."
)]
struct Cli {
    #[arg(long, value_name = "ID")]
    run_id: String,
    /// The run's config (the `[env]` section, if any, is checked against the actors' spec).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Where metrics.csv goes (default `runs/<run-id>`).
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
    #[arg(long)]
    iterations: Option<u64>,
    #[arg(long)]
    seed: Option<u64>,
    /// How many actors to tell to stop at the end (by default everyone who asks within 3 s).
    #[arg(long, value_name = "N")]
    expect_actors: Option<usize>,
    /// Seconds to wait for the first actor.
    #[arg(long, default_value_t = 600)]
    actor_wait_s: u64,
}

/// The sections the learner reads; `[env]` is only checked.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    #[serde(default)]
    run: RunSection,
    env: Option<toml::Table>,
    #[serde(default)]
    network: NetworkConfig,
    #[serde(default)]
    sampling: SamplingConfig,
    #[serde(default)]
    algorithm: AlgorithmConfig,
}

#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct UsageError(String);

fn run(cli: Cli) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&cli.config)
        .map_err(|e| UsageError(format!("--config {}: {e}", cli.config.display())))?;
    let mut config: FileConfig = toml::from_str(&text).map_err(|e| {
        UsageError(format!(
            "--config {}: {}",
            cli.config.display(),
            e.message().trim()
        ))
    })?;
    if let Some(n) = cli.iterations {
        config.run.iterations = n;
    }
    if let Some(s) = cli.seed {
        config.run.seed = s;
    }
    config
        .algorithm
        .validate()
        .map_err(|e| UsageError(e.to_string()))?;
    config
        .sampling
        .validate()
        .map_err(|e| UsageError(e.to_string()))?;
    let dir = cli
        .run_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(&cli.run_id));
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join("config.toml"), &text)?;

    let mut transport = IceoryxLearner::new(&cli.run_id, Limits::default(), 0)?;
    let started = Instant::now();
    let (first, spec) = loop {
        if let Some(found) = transport.wait_spec(Duration::from_secs(1))? {
            break found;
        }
        if started.elapsed().as_secs() > cli.actor_wait_s {
            anyhow::bail!(
                "no actor announced itself on run `{}` within {} s",
                cli.run_id,
                cli.actor_wait_s
            );
        }
    };
    if let Some(id) = config
        .env
        .as_ref()
        .and_then(|e| e.get("id"))
        .and_then(|v| v.as_str())
        && id != spec.id
    {
        return Err(UsageError(format!(
            "the config names env `{id}` but actor {first} runs `{}`",
            spec.id
        ))
        .into());
    }
    let mut learner = Learner::new(
        spec.clone(),
        &config.network,
        config.algorithm.clone(),
        config.sampling.clone(),
        config.run.seed,
    )?;
    let hash = spec_hash(&spec, learner.network());
    transport.publish_description(
        &RunDescription {
            spec: spec.clone(),
            network: config.network.clone(),
        },
        hash,
    )?;
    say!(
        "learner of run {}: env {} (from actor {first}), {} parameters, {} iterations",
        cli.run_id,
        spec.id,
        learner.network().n_params(),
        config.run.iterations
    );
    let mut metrics = MetricsWriter::open(&dir.join("metrics.csv"))?;
    let mut queue = WorkQueue::with_lease(Duration::from_secs_f64(config.sampling.slot_lease_s));
    let run_started = Instant::now();
    for _ in 0..config.run.iterations {
        let t0 = Instant::now();
        let batches =
            queue.collect_iteration(&mut transport, &learner, Duration::from_millis(500))?;
        let t1 = Instant::now();
        let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
        let sampled: usize = views.iter().map(|v| v.n_steps()).sum();
        let row = learner.step(&views);
        drop(views);
        drop(batches);
        let t2 = Instant::now();
        let d = Diagnostics {
            wall_s: run_started.elapsed().as_secs_f64(),
            sample_s: (t1 - t0).as_secs_f64(),
            update_s: (t2 - t1).as_secs_f64(),
            steps_per_s: sampled as f64 / (t2 - t0).as_secs_f64(),
            actor_restarts: 0,
            rejected_batches: queue.counters.rejected_batches,
            slot_retries: queue.counters.slot_retries,
        };
        metrics.write(&row, &d)?;
        say!(
            "iter {:>4}  steps {:>9}  return {:>9.4}  disc {:>8.4}  entropy {:.4}  kl {:.5}  {:.2}s",
            row.iteration,
            row.env_steps,
            row.return_mean,
            row.disc_return_mean,
            row.entropy,
            row.kl,
            d.sample_s + d.update_s
        );
    }
    // Every actor that asks within the grace period is told to stop.
    match cli.expect_actors {
        Some(n) => queue.shutdown(&mut transport, n, Duration::from_secs(30))?,
        None => queue.shutdown(&mut transport, usize::MAX, Duration::from_secs(3))?,
    }
    drop(transport);
    remove_run_files(&cli.run_id);
    Ok(())
}

fn main() -> ExitCode {
    protocol::transport::iceoryx::quiet_logs();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            let text = e.render().to_string();
            eprintln!("{}", text.lines().next().unwrap_or("error: bad arguments"));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            if e.is::<UsageError>() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
