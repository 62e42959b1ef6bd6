//! `launcher`: the command line. It parses the flags and hands them to the library
//! (`launcher::launch` for a run, `launcher::tools` for the subcommands); every error comes
//! back typed, with its exit code: 0 success, 2 bad input (a flag, config key, env id or
//! path), 130 stopped by a signal, 1 anything else (docs/operations.md Section 3).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;

#[derive(Parser)]
#[command(
    name = "launcher",
    version,
    about = "Trains COPS and its comparison algorithms.",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Tool>,
    #[command(flatten)]
    run: launcher::launch::LaunchArgs,
}

/// What else the launcher does besides training one run.
#[derive(clap::Subcommand)]
enum Tool {
    /// Runs an experiment's grid (`configs/experiments/NAME.toml`, or a file) and writes its
    /// table (table.md, table.csv) and figures (SVG); finished runs are skipped.
    Reproduce(launcher::tools::ReproduceArgs),
    /// Learning curves of any runs (one line each), as SVGs.
    Plot {
        /// Run directories (each holds a metrics.csv).
        #[arg(required = true, value_name = "RUN_DIR")]
        runs: Vec<PathBuf>,
        /// Where the SVGs go [default: the first run's directory].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// metrics.csv columns to plot (repeatable).
        #[arg(long = "metric", default_values_t = ["rollout/disc_return_mean".to_string(), "policy/entropy".to_string()])]
        metrics: Vec<String>,
    },
    /// Draws the Pocman maze with the paths the policy takes, line width by frequency
    /// (thesis Figure 3.6; `--set env.extra_ghost=true` for 3.6 (b)).
    Trace {
        /// A Pocman run directory (its newest checkpoint, or its kept policy.safetensors).
        #[arg(value_name = "RUN_DIR")]
        run: PathBuf,
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Overrides a key of the run's config for the trace, e.g. `env.extra_ghost=true`.
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        sets: Vec<String>,
        /// The SVG to write [default: RUN_DIR/trace.svg].
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// The policy's most probable action instead of a sampled one.
        #[arg(long)]
        greedy: bool,
    },
    /// A run under faults: SIGKILL of random actors at random times, SIGSTOP/SIGCONT of
    /// actors, SIGKILL of the learner followed by a resume; then its deterministic metrics
    /// are compared with the same run undisturbed (`--actors 0`). Exit 0 when they are
    /// identical and no shared memory is left; 1 otherwise.
    Soak(launcher::tools::SoakArgs),
    /// Adds this host's actors to a run whose learner listens on another host
    /// (`launcher --listen ...` printed the command, the run id and the token).
    Join(launcher::join::JoinArgs),
    /// Re-runs finished runs from their own config.toml (in one process) and compares their
    /// deterministic metrics with the recorded ones, value for value. Exit 0 when every run
    /// is identical, 1 otherwise.
    Verify {
        /// Finished run directories (each holds config.toml and metrics.csv or .csv.gz).
        #[arg(required = true, value_name = "RUN_DIR")]
        runs: Vec<PathBuf>,
        /// Iterations to re-run and compare [default: all that each run recorded].
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        iterations: Option<u64>,
    },
    /// The newest checkpoint's stochastic policy on fresh episodes: mean +- stderr (a
    /// sweep's finished run: its kept policy.safetensors); `--greedy`: its most probable
    /// actions. Several runs: one line each, then mean +- std over the runs.
    Eval {
        /// Run directories (each: its newest checkpoint, or its kept policy.safetensors).
        #[arg(value_name = "RUN_DIR", required = true)]
        runs: Vec<PathBuf>,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// Seeds the evaluation episodes (streams no training run uses).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Take the most probable action instead of sampling one (the first of equals).
        #[arg(long)]
        greedy: bool,
        /// Also write one CSV line per run to FILE (replaced if it exists).
        #[arg(long, value_name = "FILE")]
        csv: Option<PathBuf>,
        /// Step the env with this actor binary (called with `--run-id ID --actor-id N
        /// --config RUN_DIR/config.toml`) [default: a custom env's own, from its
        /// launch.toml; a built-in env runs in this process].
        #[arg(long, value_name = "PATH")]
        actor_cmd: Option<PathBuf>,
        /// Actor processes for an evaluation through actors [default: the cores].
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=16))]
        actors: Option<u64>,
    },
}

/// Set by Ctrl-C (or SIGTERM): stop after the current iteration, stop the children, clean up.
static STOP: AtomicBool = AtomicBool::new(false);

fn tool(tool: Tool) -> launcher::Result<()> {
    use launcher::tools;
    match tool {
        Tool::Reproduce(args) => tools::reproduce(args, &STOP),
        Tool::Plot { runs, out, metrics } => tools::plot(runs, out, metrics),
        Tool::Trace {
            run,
            episodes,
            seed,
            sets,
            out,
            greedy,
        } => tools::trace(run, episodes, seed, sets, out, greedy),
        Tool::Soak(args) => tools::soak(args, &STOP),
        Tool::Join(args) => launcher::join::join(&args, &STOP),
        Tool::Verify { runs, iterations } => tools::verify(runs, iterations, &STOP),
        Tool::Eval {
            runs,
            episodes,
            seed,
            greedy,
            csv,
            actor_cmd,
            actors,
        } => tools::eval(
            &runs,
            episodes,
            seed,
            greedy,
            csv.as_deref(),
            &launcher::eval::Runner {
                actor_cmd,
                actors: actors.map(|n| n as usize),
            },
            &STOP,
        ),
    }
}

fn run(cli: Cli) -> launcher::Result<()> {
    if let Some(t) = cli.command {
        return tool(t);
    }
    launcher::launch::launch(&cli.run, &STOP)
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal: a log file gets plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    // Children in the same terminal get the signal too; the launcher outlives them to clean up.
    let _ = ctrlc::set_handler(|| STOP.store(true, Ordering::Relaxed));
    let cli: Cli = match protocol::cli::parse_args() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            protocol::tell!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
