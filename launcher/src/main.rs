//! `launcher`: trains a policy on an environment.
//!
//! Exit codes: 0 success, 2 bad input (flag, config key, env id), 1 anything else.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use launcher::config::{ConfigError, Overrides, compose};
use launcher::run::{create_run_dir, default_run_dir, train_in_process_until};
use learner::Algo;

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
    name = "launcher",
    version,
    about = "Trains COPS and its comparison algorithms."
)]
struct Cli {
    /// Actor processes; 0 runs actors and the learner in this process.
    #[arg(long, default_value_t = 0)]
    actors: usize,
    /// Environment id; picks `configs/<ID>.toml` unless --config is given.
    #[arg(long, value_name = "ID")]
    env: Option<String>,
    /// cops-cg, trpo, trpo-ent or tnpg.
    #[arg(long, value_parser = parse_algo)]
    algo: Option<Algo>,
    #[arg(long)]
    iterations: Option<u64>,
    #[arg(long)]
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
}

/// Set by Ctrl-C (or SIGTERM): stop after the current iteration, stop the children, clean up.
static STOP: AtomicBool = AtomicBool::new(false);

fn parse_algo(s: &str) -> Result<Algo, String> {
    s.parse()
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let mut overrides = Overrides {
        env: cli.env.clone(),
        sets: cli.sets.clone(),
        algo: cli.algo,
        iterations: cli.iterations,
        seed: cli.seed,
        custom_actor: cli.actor_cmd.is_some(),
        ..Overrides::default()
    };
    if let Some(path) = &cli.config {
        overrides = overrides.with_config_file(path)?;
    }
    let config = compose(&overrides)?;

    let dir = cli
        .run_dir
        .clone()
        .unwrap_or_else(|| default_run_dir(&config));
    create_run_dir(&dir, &config)?;
    say!(
        "run {}  env {}  algo {}  seed {}  iterations {}",
        dir.display(),
        config.env.id,
        config.algorithm.algo.name(),
        config.run.seed,
        config.run.iterations
    );
    if cli.actors > 0 || cli.actor_cmd.is_some() {
        let run_id = launcher::processes::new_run_id();
        let actors = cli.actors.max(1);
        say!("run id {run_id}: learner and {actors} actor processes");
        let report = launcher::processes::run_processes(
            &dir,
            &run_id,
            actors,
            cli.actor_cmd.as_deref(),
            &STOP,
        )?;
        if STOP.load(Ordering::Relaxed) {
            return Err(Stopped.into());
        }
        if !report.learner.success() {
            anyhow::bail!(
                "the learner exited ({}); see {}",
                report.learner,
                dir.join("learner.log").display()
            );
        }
        say!(
            "metrics in {} (actor processes {:?}, restarts {})",
            dir.join("metrics.csv").display(),
            report.actor_pids,
            report.actor_restarts
        );
        return Ok(());
    }
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    // A progress bar on a terminal, one plain line per iteration otherwise (logs, pipes).
    let bar = std::io::stdout().is_terminal().then(|| {
        let bar = indicatif::ProgressBar::new(config.run.iterations);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} iterations  {msg}  [{elapsed_precise} < {eta}]",
            )
            .expect("a valid template"),
        );
        bar
    });
    train_in_process_until(&config, &dir, threads, &STOP, |m, d| match &bar {
        Some(bar) => {
            bar.set_message(format!(
                "steps {}  return {:.3}  disc {:.3}  entropy {:.3}  {:.0} steps/s",
                m.env_steps, m.return_mean, m.disc_return_mean, m.entropy, d.steps_per_s
            ));
            bar.inc(1);
        }
        None => say!(
            "iter {:>4}  steps {:>9}  return {:>9.4}  disc {:>8.4}  entropy {:.4}  kl {:.5}  {:.2}s",
            m.iteration,
            m.env_steps,
            m.return_mean,
            m.disc_return_mean,
            m.entropy,
            m.kl,
            d.sample_s + d.update_s
        ),
    })?;
    if let Some(bar) = bar {
        bar.finish();
    }
    say!("metrics in {}", dir.join("metrics.csv").display());
    if STOP.load(Ordering::Relaxed) {
        return Err(Stopped.into());
    }
    Ok(())
}

/// The run was stopped by Ctrl-C: exit code 130, as shells expect.
#[derive(Debug, thiserror::Error)]
#[error(
    "stopped by Ctrl-C; metrics.csv holds the iterations completed, and the run's shared memory is removed"
)]
struct Stopped;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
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
            eprintln!("{}", text.lines().next().unwrap_or("error: bad arguments"));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            if e.is::<Stopped>() {
                ExitCode::from(130)
            } else if e.is::<ConfigError>() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
