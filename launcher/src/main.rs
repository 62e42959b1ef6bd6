//! `launcher`: the command line. It parses the flags and hands them to the library
//! (`launcher::launch` for a run, `launcher::tools` for the subcommands); every error comes
//! back typed, with its exit code: 0 success, 2 bad input (a flag, config key, env id or
//! path), 130 stopped by a signal, 1 anything else (docs/operations.md Section 3).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use learner::Algo;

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
    /// Actor processes; 0 runs actors and the learner in this process [default: 0, or
    /// what the resumed run used].
    #[arg(long, allow_hyphen_values = true)]
    actors: Option<usize>,
    /// Environment id; picks `configs/<ID>.toml` unless --config is given (one of the two is
    /// needed): fvrs-5-5-full, fvrs-5-5-noise, fvrs-5-7-full, fvrs-5-7-noise, fvrs-7-8-full, fvrs-7-8-noise, rocksample-4-4, rocksample-5-5, rocksample-5-7, rocksample-7-8, rocksample-11-11, pocman.
    #[arg(long, value_name = "ID")]
    env: Option<String>,
    /// cops-cg, cops-gd, trpo, trpo-ent, tnpg, vpg, rwr, cem or cma-es.
    #[arg(long, value_parser = parse_algo)]
    algo: Option<Algo>,
    /// Iterations in all (with --resume: the run's new total) [default: the config's].
    // Hyphen values reach the parser, so `-5` is refused naming the flag.
    #[arg(long, allow_hyphen_values = true, value_parser = clap::value_parser!(u64).range(1..))]
    iterations: Option<u64>,
    /// The run's seed [default: the config's, 0 in the shipped ones].
    #[arg(long, allow_hyphen_values = true)]
    seed: Option<u64>,
    /// A config file to start from instead of the built-in one.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Overrides a config key, e.g. `--set algorithm.kl_bound=0.02` (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    sets: Vec<String>,
    /// A user's own actor binary, called with `--run-id ID --actor-id N --config FILE`.
    #[arg(long, value_name = "PATH")]
    actor_cmd: Option<PathBuf>,
    /// Where the run's files go (default `runs/<env>__<algo>__s<seed>__<time>`).
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
    /// Actor threads of the single-process mode [default: the number of cores].
    #[arg(long, value_name = "N", allow_hyphen_values = true, value_parser = clap::value_parser!(u64).range(1..=4096))]
    threads: Option<u64>,
    /// Continues the run in DIR from its newest checkpoint, with its own config.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["env", "algo", "seed", "config", "sets", "run_dir"])]
    resume: Option<PathBuf>,
}

/// What else the launcher does besides training one run.
#[derive(clap::Subcommand)]
enum Tool {
    /// Runs an experiment's grid (`configs/experiments/NAME.toml`, or a file) and writes its
    /// table (table.md, table.csv) and figures (SVG); finished runs are skipped.
    Reproduce {
        /// table-3.1, table-3.2, table-3.3, figure-3.2, figure-3.7, grid-search,
        /// grid-floors, spec-choices, cops-longer, sensor-range, rejected-steps, cg-damping,
        /// gd-settings, kappa-noise, pocman-cops, cops-probes, edge-rule, trpo-step,
        /// trpo-baseline, discount-from, penalty-scale, grid-search-p10, table-3.1-p100,
        /// table-3.2-p100, table-3.3-p100, figure-3.2-p100 (those four: the tables under the
        /// penalty of -100), or a file.
        experiment: String,
        /// Seeds per cell (1..=N) instead of the experiment's.
        #[arg(long)]
        seeds: Option<u64>,
        /// Iterations per run instead of the experiment's (kept apart: results/NAME-itN).
        #[arg(long)]
        iterations: Option<u64>,
        /// Runs at a time [default: the number of cores].
        #[arg(long)]
        jobs: Option<usize>,
        /// Where the table and figures go [default: results/NAME].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// The folder that holds results/NAME [default: results].
        #[arg(long, value_name = "DIR")]
        results: Option<PathBuf>,
        /// Overrides a config key of every run (repeatable; such runs are kept apart).
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        sets: Vec<String>,
        /// Only write the table and figures of the runs finished so far.
        #[arg(long)]
        report_only: bool,
        /// Only say which runs are finished, under way and still to run; change nothing.
        #[arg(long, conflicts_with = "report_only")]
        status: bool,
        /// Runs only the matching cells, e.g. `--only env=pocman-cnn --only variant=linear`
        /// (keys env, algo, variant, seed; comma-separated values; repeatable).
        #[arg(long, value_name = "KEY=VALUE")]
        only: Vec<String>,
    },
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
    },
    /// A run under faults: SIGKILL of random actors at random times, SIGSTOP/SIGCONT of
    /// actors, SIGKILL of the learner followed by a resume; then its deterministic metrics
    /// are compared with the same run undisturbed (`--actors 0`). Exit 0 when they are
    /// identical and no shared memory is left; 1 otherwise.
    Soak {
        /// Environment id (its `configs/<ID>.toml`).
        #[arg(long, value_name = "ID", default_value = "fvrs-5-7-noise")]
        env: String,
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=16))]
        actors: u64,
        #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(2..))]
        iterations: u64,
        /// SIGKILLs of a random actor, at random iterations.
        #[arg(long, default_value_t = 100)]
        actor_kills: usize,
        /// SIGKILLs of the learner, spread evenly; each is followed by a resume.
        #[arg(long, default_value_t = 3)]
        learner_kills: usize,
        /// SIGSTOPs of a random actor for 0.5-5 s each [default: a tenth of the kills].
        #[arg(long)]
        stops: Option<usize>,
        /// The run's seed, and the chaos' (which process, when).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Overrides a config key of the run (repeatable).
        #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
        sets: Vec<String>,
        /// Where the two runs go [default: runs/soak-<env>-s<seed>-<time>].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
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
    /// actions.
    Eval {
        /// A run directory (its newest checkpoint, or its kept policy.safetensors).
        #[arg(value_name = "RUN_DIR")]
        run: PathBuf,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// Seeds the evaluation episodes (streams no training run uses).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Take the most probable action instead of sampling one (the first of equals).
        #[arg(long)]
        greedy: bool,
    },
}

/// Set by Ctrl-C (or SIGTERM): stop after the current iteration, stop the children, clean up.
static STOP: AtomicBool = AtomicBool::new(false);

fn parse_algo(s: &str) -> Result<Algo, String> {
    s.parse()
}

fn tool(tool: Tool) -> launcher::Result<()> {
    use launcher::tools;
    match tool {
        Tool::Reproduce {
            experiment,
            seeds,
            iterations,
            jobs,
            out,
            results,
            sets,
            report_only,
            status,
            only,
        } => tools::reproduce(
            tools::ReproduceArgs {
                experiment,
                seeds,
                iterations,
                jobs,
                out,
                results,
                sets,
                report_only,
                status,
                only,
            },
            &STOP,
        ),
        Tool::Plot { runs, out, metrics } => tools::plot(runs, out, metrics),
        Tool::Trace {
            run,
            episodes,
            seed,
            sets,
            out,
        } => tools::trace(run, episodes, seed, sets, out),
        Tool::Soak {
            env,
            actors,
            iterations,
            actor_kills,
            learner_kills,
            stops,
            seed,
            sets,
            out,
        } => tools::soak(
            tools::SoakArgs {
                env,
                actors,
                iterations,
                actor_kills,
                learner_kills,
                stops,
                seed,
                sets,
                out,
            },
            &STOP,
        ),
        Tool::Verify { runs, iterations } => tools::verify(runs, iterations, &STOP),
        Tool::Eval {
            run,
            episodes,
            seed,
            greedy,
        } => tools::eval(run, episodes, seed, greedy),
    }
}

fn run(cli: Cli) -> launcher::Result<()> {
    if let Some(t) = cli.command {
        return tool(t);
    }
    let args = launcher::launch::LaunchArgs {
        actors: cli.actors,
        env: cli.env,
        algo: cli.algo,
        iterations: cli.iterations,
        seed: cli.seed,
        config: cli.config,
        sets: cli.sets,
        actor_cmd: cli.actor_cmd,
        run_dir: cli.run_dir,
        threads: cli.threads,
        resume: cli.resume,
    };
    launcher::launch::launch(&args, &STOP)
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
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // clap's own message, on one line: the first line names the flag at fault.
            let text = e.render().to_string();
            protocol::tell!("{}", protocol::cli::one_line_error(&text));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            protocol::tell!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
