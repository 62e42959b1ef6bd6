//! `learner`: the learner process of a run. Start it and any number of
//! `actor --run-id ID --actor-id N --env E` processes, in any order:
//!
//! ```text
//! learner --run-id R --config configs/fvrs-5-7-noise.toml [--run-dir DIR] [--iterations N]
//! ```
//!
//! It adopts the first actor's env spec, tells the actors the network, runs the iterations,
//! writes `DIR/metrics.csv` and checkpoints, then tells the actors to stop. Exit codes: 0
//! success, 2 bad input, 3 the run aborted (a slot failed on every actor that tried it),
//! 130 stopped by SIGINT/SIGTERM (after a final checkpoint), 1 anything else.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use std::sync::atomic::{AtomicBool, Ordering};

use learner::config::{ActorsConfig, CheckpointConfig, RunSection};
use learner::exploration::ExplorationConfig;
use learner::metrics::ProgressLine;
use learner::service::{ServiceError, WorkQueue};
use learner::session::{Session, SessionError, Start};
use learner::{AlgorithmConfig, Learner, SamplingConfig};
use protocol::transport::RunDescription;
use protocol::transport::iceoryx::{IceoryxLearner, Limits, leave_run};
use protocol::{NetworkConfig, spec_hash};
use serde::Deserialize;

#[derive(Parser)]
#[command(
    name = "learner",
    version,
    about = "The learner process of a COPS run."
)]
struct Cli {
    /// The run (its learner and actors find each other by it: use the id the actors got).
    #[arg(long, value_name = "ID")]
    run_id: String,
    /// The run's config (the `[env]` section, if any, is checked against the actors' spec).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Where metrics.csv goes (default `runs/<run-id>`).
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
    /// Iterations in all (with --resume: the run's new total) [default: the config's].
    #[arg(long, allow_hyphen_values = true, value_parser = clap::value_parser!(u64).range(1..))]
    iterations: Option<u64>,
    /// The run's seed [default: the config's `run.seed`].
    #[arg(long, allow_hyphen_values = true)]
    seed: Option<u64>,
    /// At the end every actor is told to stop at once; the learner then waits up to 3 s for
    /// them to leave, or up to 30 s when this is given (the launcher gives its actor count).
    #[arg(long, value_name = "N")]
    expect_actors: Option<usize>,
    /// Seconds to wait for the first actor.
    #[arg(long, default_value_t = 600)]
    actor_wait_s: u64,
    /// Continue from the newest checkpoint in the run directory (metrics.csv is truncated
    /// to it); with none, start again from iteration 0.
    #[arg(long)]
    resume: bool,
    /// `text` lines or one `json` object per iteration (what the launcher reads).
    #[arg(long, value_enum, default_value_t = Progress::Text)]
    progress: Progress,
    /// Where the log goes besides stderr, appended to with a line marking each start
    /// [default: RUN_DIR/learner.log]; `-` for stderr alone (the launcher, which files the
    /// learner's stderr itself).
    #[arg(long, value_name = "FILE")]
    log: Option<PathBuf>,
}

/// The log file of a learner started by hand: warnings and the final error line go there
/// as well as to stderr, so that a run keeps its evidence however it was started.
static LOG: std::sync::OnceLock<std::sync::Mutex<std::fs::File>> = std::sync::OnceLock::new();

/// Opens the log (appending, with a start line) and routes tracing to stderr and to it.
fn start_logging(cli: &Cli) {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal: a log file gets plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    let path = match &cli.log {
        Some(p) if p.as_os_str() == "-" => None,
        Some(p) => Some(p.clone()),
        None => Some(
            cli.run_dir
                .clone()
                .unwrap_or_else(|| PathBuf::from("runs").join(&cli.run_id))
                .join("learner.log"),
        ),
    };
    let file = path.and_then(|path| {
        use std::io::Write;
        if let Some(dir) = path.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .inspect_err(|e| protocol::tell!("warning: log {}: {e}", path.display()))
            .ok()?;
        let stamp = chrono::Utc::now().format("%Y-%m-%dT%H:%M:%SZ");
        let _ = writeln!(file, "--- learner started {stamp} ---");
        let _ = LOG.set(std::sync::Mutex::new(file.try_clone().ok()?));
        Some(file)
    });
    let file = file.map(|f| {
        tracing_subscriber::fmt::layer()
            .with_writer(std::sync::Mutex::new(f))
            .with_ansi(false)
    });
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::registry()
        .with(filter)
        .with(stderr)
        .with(file)
        .init();
}

/// A line for stderr and the log file.
fn report(line: &str) {
    protocol::tell!("{line}");
    if let Some(log) = LOG.get()
        && let Ok(mut f) = log.lock()
    {
        use std::io::Write;
        let _ = writeln!(f, "{line}");
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Progress {
    Text,
    Json,
}

/// Raised by SIGINT or SIGTERM: stop after the current iteration (or while collecting one),
/// write the final checkpoint, exit 130.
fn stop() -> &'static AtomicBool {
    protocol::cli::stop_flag()
}

/// The exit code of a run aborted because a slot failed everywhere: resuming would only
/// fail again.
const ABORTED: u8 = 3;

/// Stopped by a signal, after writing a checkpoint.
#[derive(Debug, thiserror::Error)]
#[error("stopped by a signal; the last completed iteration is checkpointed")]
struct Stopped;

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
    #[serde(default)]
    checkpoint: CheckpointConfig,
    #[serde(default)]
    actors: ActorsConfig,
    #[serde(default)]
    exploration: ExplorationConfig,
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
    config
        .checkpoint
        .validate()
        .map_err(|e| UsageError(e.to_string()))?;
    config
        .actors
        .validate()
        .map_err(|e| UsageError(e.to_string()))?;
    config.exploration.validate().map_err(UsageError)?;
    let dir = cli
        .run_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(&cli.run_id));
    std::fs::create_dir_all(&dir)?;
    // A resumed run keeps its config; a fresh one records what it ran with.
    let recorded = dir.join("config.toml");
    if !cli.resume
        && std::fs::canonicalize(&cli.config).ok() != std::fs::canonicalize(&recorded).ok()
    {
        std::fs::write(&recorded, &text)?;
    }

    let mut transport = IceoryxLearner::new(&cli.run_id, Limits::default(), 0)?;
    let outcome = serve(&cli, &config, &dir, &mut transport);
    // Every way out tells the actors first (those serving stop, those still waiting learn
    // why), then leaves the run; the last process out removes the run's shared memory.
    let reason = match &outcome {
        Ok(()) => "the run is over".to_string(),
        Err(e) => format!("the learner stopped: {e}"),
    };
    let linger = Duration::from_secs(if cli.expect_actors.is_some() { 30 } else { 3 });
    if let Err(e) = transport.close_run(&reason, linger) {
        tracing::warn!("could not tell the actors that the run closed: {e}");
    }
    drop(transport);
    leave_run(&cli.run_id);
    outcome
}

/// The run itself, from waiting for the first actor to the final checkpoint.
fn serve(
    cli: &Cli,
    config: &FileConfig,
    dir: &std::path::Path,
    transport: &mut IceoryxLearner,
) -> anyhow::Result<()> {
    let started = Instant::now();
    let (first, spec) = loop {
        if let Some(found) = transport.wait_spec(Duration::from_secs(1))? {
            break found;
        }
        // Ctrl-C or SIGTERM before any actor came: nothing to checkpoint.
        if stop().load(Ordering::Relaxed) {
            return Err(Stopped.into());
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
    let learner = Learner::new(
        spec.clone(),
        &config.network,
        config.algorithm.clone(),
        config.sampling.clone(),
        config.run.seed,
    )?
    .with_exploration(&config.exploration)
    .map_err(|e| UsageError(e.to_string()))?;
    let hash = spec_hash(&spec, learner.network());
    transport.publish_description(
        &RunDescription {
            spec: spec.clone(),
            network: config.network.clone(),
        },
        hash,
    )?;
    protocol::say!(
        "learner of run {}: env {} (from actor {first}), {} parameters, {} iterations",
        cli.run_id,
        spec.id,
        learner.network().n_params(),
        config.run.iterations
    );
    let queue = WorkQueue::with_lease(Duration::from_secs_f64(config.sampling.slot_lease_s))
        .with_max_rejected(config.actors.max_rejected);
    let (mut session, start) = Session::start(learner, queue, dir, &config.checkpoint, cli.resume)?;
    match start {
        Start::Fresh => {}
        Start::Resumed {
            path,
            iteration,
            skipped,
        } => {
            for damaged in skipped {
                protocol::say!("passed over a damaged checkpoint: {damaged}");
            }
            protocol::say!(
                "resumed from {} ({iteration} iterations done)",
                path.display()
            )
        }
        Start::NoCheckpoint => {
            protocol::say!("no checkpoint to resume from: starting at iteration 0")
        }
    }
    while session.learner().iteration() < config.run.iterations {
        let (row, d) = match session.iteration(transport, Duration::from_millis(500), stop()) {
            Ok(done) => done,
            Err(SessionError::Service(ServiceError::Stopped { .. })) => break,
            Err(e) => return Err(e.into()),
        };
        let line = ProgressLine::new(&row, &d, config.run.iterations);
        match cli.progress {
            Progress::Json => protocol::say!(
                "{}",
                serde_json::to_string(&line).expect("a progress line serialises")
            ),
            Progress::Text => protocol::say!("{}", line.text()),
        }
        if stop().load(Ordering::Relaxed) {
            break;
        }
    }
    // The final checkpoint: at the end, and on Ctrl-C the last completed iteration.
    if let Some(path) = session.save()? {
        protocol::say!("checkpoint {}", path.display());
    }
    if stop().load(Ordering::Relaxed) {
        return Err(Stopped.into());
    }
    Ok(())
}

fn main() -> ExitCode {
    protocol::transport::iceoryx::quiet_logs();
    let cli: Cli = match protocol::cli::parse_args() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    protocol::cli::stop_on_signals();
    start_logging(&cli);
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            report(&format!("error: {e}"));
            if e.is::<Stopped>() {
                ExitCode::from(130)
            } else if matches!(
                e.downcast_ref::<SessionError>(),
                Some(SessionError::Service(ServiceError::SlotFailed { .. }))
            ) {
                ExitCode::from(ABORTED)
            } else if e.is::<UsageError>() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
