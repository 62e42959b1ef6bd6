//! `launcher`: trains a policy on an environment.
//!
//! Exit codes: 0 success, 2 bad input (flag, config key, env id), 1 anything else.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use std::path::Path;

use clap::Parser;
use launcher::config::{ConfigError, Overrides, RunConfig, compose};
use launcher::error::Stopped;
use launcher::experiment::Experiment;
use launcher::processes::{ProcessOptions, run_processes};
use launcher::report::{self, Curves};
use launcher::run::{create_run_dir, default_run_dir, train_in_process_until};
use launcher::sweep::{CellFilter, SweepFlags, SweepOptions, reproduce};
use learner::Algo;
use learner::metrics::ProgressLine;
use serde::{Deserialize, Serialize};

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

/// How a run was launched, kept in its directory so that `--resume` can do it again.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Launch {
    actors: usize,
    actor_cmd: Option<PathBuf>,
    /// The iceoryx2 run id of the multi-process mode.
    run_id: Option<String>,
}

const LAUNCH_FILE: &str = "launch.toml";

/// A sweep's progress: one bar on a terminal; otherwise (a log file, CI) one line per
/// finished run with the time left, so a long sweep is never silent. The time left comes
/// from the iterations done so far across all jobs, not from whole runs, which finish in
/// bursts when several run at once.
struct SweepLog {
    started: std::time::Instant,
    bar: std::sync::OnceLock<indicatif::ProgressBar>,
    runs: std::sync::atomic::AtomicUsize,
    iterations: std::sync::atomic::AtomicU64,
    done: std::sync::atomic::AtomicUsize,
    iterations_done: std::sync::atomic::AtomicU64,
}

impl SweepLog {
    fn new(started: std::time::Instant) -> Self {
        Self {
            started,
            bar: std::sync::OnceLock::new(),
            runs: 0.into(),
            iterations: 0.into(),
            done: 0.into(),
            iterations_done: 0.into(),
        }
    }

    fn finish(&self) {
        if let Some(b) = self.bar.get() {
            b.abandon();
        }
    }
}

impl launcher::sweep::SweepProgress for SweepLog {
    fn start(&self, runs: usize, iterations: u64) {
        self.runs.store(runs, std::sync::atomic::Ordering::Relaxed);
        self.iterations.store(
            runs as u64 * iterations,
            std::sync::atomic::Ordering::Relaxed,
        );
        if std::io::stdout().is_terminal() {
            let b = indicatif::ProgressBar::new(runs as u64 * iterations);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} iterations of the sweep  [{elapsed_precise} < {eta}]",
                )
                .expect("a valid template"),
            );
            let _ = self.bar.set(b);
        }
    }

    fn iteration(&self) {
        self.iterations_done
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if let Some(b) = self.bar.get() {
            b.inc(1);
        }
    }

    fn resumed(&self, iterations: u64) {
        // Done before this sweep started: neither work left nor this sweep's pace.
        let _ = self.iterations.fetch_update(
            std::sync::atomic::Ordering::Relaxed,
            std::sync::atomic::Ordering::Relaxed,
            |total| Some(total.saturating_sub(iterations)),
        );
        if let Some(b) = self.bar.get() {
            b.dec_length(iterations);
        }
    }

    fn run_done(&self, name: &str, seconds: f64) {
        if self.bar.get().is_some() {
            return;
        }
        let done = self.done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        let runs = self.runs.load(std::sync::atomic::Ordering::Relaxed);
        let total = self.iterations.load(std::sync::atomic::Ordering::Relaxed);
        let so_far = self
            .iterations_done
            .load(std::sync::atomic::Ordering::Relaxed)
            .max(1);
        let left = self.started.elapsed().as_secs_f64() / so_far as f64
            * total.saturating_sub(so_far) as f64;
        protocol::say!(
            "run {done} of {runs} done: {name} in {}; about {} left",
            duration(seconds),
            duration(left)
        );
    }
}

/// `reproduce --status`: counts, then the runs under way and the missing ones by cell.
fn sweep_status(e: &Experiment, options: &SweepOptions, picked: usize) -> launcher::Result<()> {
    let s = launcher::sweep::status(e, options)?;
    let copy = if s.to_copy.is_empty() {
        String::new()
    } else {
        format!(", {} to copy from identical finished runs", s.to_copy.len())
    };
    protocol::say!(
        "{}: {picked} runs in {}: {} finished, {} under way, {} to run{copy}",
        e.title,
        options.results.display(),
        s.finished,
        s.under_way.len(),
        s.to_run.len()
    );
    for (cell, rows) in &s.under_way {
        protocol::say!(
            "under way: {} ({rows} of {} iterations)",
            cell.dir_name(),
            options.iterations
        );
    }
    for (what, cells) in [("to run", &s.to_run), ("to copy", &s.to_copy)] {
        for line in launcher::sweep::group_cells(cells) {
            protocol::say!("{what}: {line}");
        }
    }
    let left = s.estimate(options.iterations);
    let judged = left.by_cell + left.by_algo + left.by_env;
    if judged > 0 {
        let basis: Vec<String> = [
            (left.by_cell, "by their own cell's"),
            (left.by_algo, "by their env and algorithm's"),
            (left.by_env, "by their env's"),
        ]
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, what)| format!("{n} {what}"))
        .collect();
        protocol::say!(
            "time left: about {} of run time, {} with {} jobs ({judged} runs judged by the wall times of finished runs: {}){}",
            duration(left.run_seconds),
            duration(left.run_seconds / options.jobs as f64),
            options.jobs,
            basis.join(", "),
            if left.unknown > 0 {
                format!(
                    "; {} runs have no finished run of their env to go by",
                    left.unknown
                )
            } else {
                String::new()
            }
        );
    }
    Ok(())
}

/// `42 s`, `9.4 min` or `2.3 h`.
fn duration(seconds: f64) -> String {
    if seconds < 90.0 {
        format!("{seconds:.0} s")
    } else if seconds < 5400.0 {
        format!("{:.1} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

/// The progress bar on a terminal, one plain line per iteration otherwise (logs, pipes).
struct Reporter {
    iterations: u64,
    done: u64,
    terminal: bool,
    /// Made at the first iteration, so that what comes before it (the learner's greeting,
    /// a resume) is not drawn over.
    bar: std::cell::OnceCell<indicatif::ProgressBar>,
}

impl Reporter {
    fn new(iterations: u64, done: u64) -> Self {
        Self {
            iterations,
            done,
            terminal: std::io::stdout().is_terminal(),
            bar: std::cell::OnceCell::new(),
        }
    }

    fn bar(&self) -> &indicatif::ProgressBar {
        self.bar.get_or_init(|| {
            let bar = indicatif::ProgressBar::new(self.iterations);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} iterations  {msg}  [{elapsed_precise} < {eta}]",
                )
                .expect("a valid template"),
            );
            bar.set_position(self.done);
            bar
        })
    }

    fn report(&self, p: &ProgressLine) {
        if !self.terminal {
            protocol::say!("{}", p.text());
            return;
        }
        let bar = self.bar();
        bar.set_message(format!(
            "steps {}  return {:.3}  disc {:.3}  entropy {:.3}  {:.0} steps/s",
            p.env_steps, p.return_mean, p.disc_return_mean, p.entropy, p.steps_per_s
        ));
        bar.set_position(p.iteration + 1);
    }

    /// A line above the bar (a bar drawn over by plain output leaves stale copies behind);
    /// without a bar, on stdout or (a notice) stderr.
    fn line(&self, line: &str, notice: bool) {
        match self.bar.get() {
            Some(bar) => bar.println(line),
            None if notice => protocol::tell!("{line}"),
            None => protocol::say!("{line}"),
        }
    }

    /// Leaves the bar's last state on screen, once.
    fn finish(&self) {
        if let Some(bar) = self.bar.get() {
            bar.abandon();
        }
    }
}

/// Holds an exclusive `flock` on `DIR/.lock` for as long as the file stays open (the kernel
/// drops it when the process dies), waiting for another holder with a message.
fn lock_run_dir(dir: &Path) -> launcher::Result<std::fs::File> {
    use std::os::fd::AsRawFd;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(dir.join(".lock"))?;
    // SAFETY: flock(2) on a descriptor we own.
    let free = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0;
    if !free {
        protocol::tell!("waiting for the process still using {}", dir.display());
        // SAFETY: as above, blocking.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) } != 0 {
            launcher::fail!("cannot lock {}", dir.join(".lock").display());
        }
    }
    Ok(file)
}

/// The last line of `path` that says something, for an error message.
fn last_line(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .map(str::to_string)
}

/// A run's legend: env, algorithm and seed from its config, or its directory's name.
fn run_label(dir: &Path) -> String {
    let name = || {
        dir.file_name().map_or(dir.display().to_string(), |n| {
            n.to_string_lossy().into_owned()
        })
    };
    let Some(config) = std::fs::read_to_string(dir.join("config.toml"))
        .ok()
        .and_then(|t| toml::from_str::<RunConfig>(&t).ok())
    else {
        return name();
    };
    format!(
        "{} {} seed {}",
        config.env.id,
        config.algorithm.algo.name(),
        config.run.seed
    )
}

fn tool(tool: Tool) -> launcher::Result<()> {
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
        } => {
            let e = Experiment::load(&experiment)?;
            let flags = SweepFlags {
                seeds,
                iterations,
                jobs,
                out,
                results,
                sets,
                report_only,
            };
            let mut options = SweepOptions::new(&experiment, &e, flags);
            let cells = e.cells(options.seeds);
            options.only = CellFilter::parse(&only, &cells).map_err(ConfigError)?;
            let picked = cells.iter().filter(|c| options.only.matches(c)).count();
            if status {
                return sweep_status(&e, &options, picked);
            }
            protocol::say!(
                "{}: {} runs{} ({} seeds, {} iterations), {} at a time; results in {}",
                e.title,
                cells.len(),
                if only.is_empty() {
                    String::new()
                } else {
                    format!(", {picked} of them picked by --only")
                },
                options.seeds,
                options.iterations,
                options.jobs,
                options.results.display()
            );
            let started = std::time::Instant::now();
            let progress = SweepLog::new(started);
            let report = reproduce(&e, &options, &STOP, &progress);
            progress.finish();
            let report = report?;
            protocol::say!(
                "{} runs done now, {} were done before{}; {:.1} s",
                report.ran,
                report.skipped,
                if report.reused > 0 {
                    format!(", {} copied from identical finished runs", report.reused)
                } else {
                    String::new()
                },
                started.elapsed().as_secs_f64()
            );
            protocol::say!("table: {}", report.table.display());
            for f in &report.figures {
                protocol::say!("figure: {}", f.display());
            }
            Ok(())
        }
        Tool::Plot { runs, out, metrics } => {
            let curves: Vec<(String, Curves)> = runs
                .iter()
                .map(|dir| {
                    // A sweep's finished run keeps its metrics compressed.
                    let plain = dir.join("metrics.csv");
                    let path = if plain.exists() {
                        plain
                    } else {
                        dir.join("metrics.csv.gz")
                    };
                    Curves::read(&path)
                        .map(|c| (run_label(dir), c))
                        .map_err(|e| ConfigError(e).into())
                })
                .collect::<launcher::Result<_>>()?;
            // Runs that read alike (the same cell twice) are told apart by their directory.
            let curves: Vec<(String, Curves)> = curves
                .iter()
                .zip(&runs)
                .map(|((label, c), dir)| {
                    let twins = curves.iter().filter(|(l, _)| l == label).count();
                    let name = dir.file_name().map_or(dir.display().to_string(), |n| {
                        n.to_string_lossy().into_owned()
                    });
                    let label = if twins > 1 {
                        format!("{label} ({name})")
                    } else {
                        label.clone()
                    };
                    (label, c.clone())
                })
                .collect();
            let out = out.unwrap_or_else(|| runs[0].clone());
            std::fs::create_dir_all(&out)?;
            for metric in &metrics {
                let bands: Vec<report::Band> = curves
                    .iter()
                    .enumerate()
                    .filter_map(|(i, (label, c))| {
                        report::band(label, &[c], metric).map(|b| report::Band { color: i, ..b })
                    })
                    .collect();
                if bands.is_empty() {
                    return Err(ConfigError(format!(
                        "--metric `{metric}`: no such column in the runs' metrics.csv"
                    ))
                    .into());
                }
                let path = out.join(format!("{}.svg", report::metric_file(metric)));
                report::figure(
                    &path,
                    metric,
                    &[(metric.clone(), bands)],
                    0,
                    Default::default(),
                )
                .map_err(launcher::Error::Failed)?;
                protocol::say!("figure: {}", path.display());
            }
            Ok(())
        }
        Tool::Trace {
            run,
            episodes,
            seed,
            sets,
            out,
        } => {
            let t = launcher::trace::trace(&run, episodes.max(1), seed, &sets)?;
            let path = out.unwrap_or_else(|| run.join("trace.svg"));
            let title = format!(
                "{} episodes, mean return {:.1}{}",
                t.episodes,
                t.return_mean,
                if sets.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", sets.join(", "))
                }
            );
            launcher::trace::draw(&t, &title, &path).map_err(launcher::Error::Failed)?;
            protocol::say!("{title}: {}", path.display());
            Ok(())
        }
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
        } => {
            let config = compose(&Overrides {
                env: Some(env.clone()),
                sets,
                iterations: Some(iterations),
                seed: Some(seed),
                ..Overrides::default()
            })?;
            let out = out.unwrap_or_else(|| {
                let stamp = chrono::Local::now().format("%Y%m%d-%H%M%S");
                PathBuf::from("runs")
                    .join(format!("soak-{}-s{seed}-{stamp}", env.replace(':', "_")))
            });
            let options = launcher::soak::SoakOptions {
                config,
                actors: actors as usize,
                actor_kills,
                learner_kills,
                stops: stops.unwrap_or(actor_kills / 10),
                seed,
                out: out.clone(),
            };
            protocol::say!(
                "soak: the undisturbed run, then the same with faults, in {}",
                out.display()
            );
            let report = launcher::soak::soak(&options, &STOP)?;
            protocol::say!("{}", report.summary(&options));
            launcher::ensure!(report.passed(), "the soak failed: see {}", out.display());
            Ok(())
        }
        Tool::Verify { runs, iterations } => {
            let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
            let mut differ = 0;
            for (i, run) in runs.iter().enumerate() {
                let scratch =
                    std::env::temp_dir().join(format!("cops-verify-{}-{i}", std::process::id()));
                let verdict = launcher::verify::verify(run, iterations, &scratch, threads, &STOP);
                let _ = std::fs::remove_dir_all(&scratch);
                if STOP.load(Ordering::Relaxed) {
                    return Err(Stopped { done: None }.into());
                }
                let verdict = verdict?;
                differ += usize::from(verdict.difference.is_some());
                protocol::say!("{}", verdict.summary());
            }
            launcher::ensure!(differ == 0, "{differ} of {} runs differ", runs.len());
            Ok(())
        }
        Tool::Eval {
            run,
            episodes,
            seed,
            greedy,
        } => {
            let choice = if greedy {
                actor::rollout::ActionChoice::Greedy
            } else {
                actor::rollout::ActionChoice::Sample
            };
            let r = launcher::eval::evaluate(&run, episodes.max(1), seed, choice)?;
            protocol::say!(
                "{} after {} iterations ({}), {} episodes{}: return {:.4} +- {:.4}, discounted {:.4} +- {:.4}, length {:.1}",
                r.env,
                r.iteration,
                r.checkpoint.display(),
                r.episodes,
                if r.greedy { ", greedy" } else { "" },
                r.return_mean,
                r.return_stderr,
                r.disc_return_mean,
                r.disc_return_stderr,
                r.ep_len_mean
            );
            Ok(())
        }
    }
}

/// `--actor-cmd` must name an executable file: found out before anything is created, not as
/// an OS error from the first spawn.
fn check_actor_cmd(cmd: &Path) -> Result<(), ConfigError> {
    use std::os::unix::fs::PermissionsExt;
    let why = match std::fs::metadata(cmd) {
        Err(e) => e.to_string(),
        Ok(m) if !m.is_file() => "not a file".into(),
        Ok(m) if m.permissions().mode() & 0o111 == 0 => "not executable".into(),
        Ok(_) => return Ok(()),
    };
    Err(ConfigError(format!("--actor-cmd {}: {why}", cmd.display())))
}

fn run(cli: Cli) -> launcher::Result<()> {
    if let Some(t) = cli.command {
        return tool(t);
    }
    let (config, dir, launch, resume) = match &cli.resume {
        Some(dir) => {
            let path = dir.join("config.toml");
            if !dir.is_dir() {
                return Err(
                    ConfigError(format!("--resume {}: no such directory", dir.display())).into(),
                );
            }
            let text = std::fs::read_to_string(&path).map_err(|e| {
                ConfigError(format!(
                    "--resume {}: not a run directory ({}: {e})",
                    dir.display(),
                    path.display()
                ))
            })?;
            let mut config: RunConfig = toml::from_str(&text)
                .map_err(|e| ConfigError(format!("{}: {}", path.display(), e.message().trim())))?;
            if let Some(n) = cli.iterations {
                config.run.iterations = n;
            }
            let launch: Launch = match std::fs::read_to_string(dir.join(LAUNCH_FILE)) {
                Ok(text) => toml::from_str(&text).map_err(|e| {
                    ConfigError(format!(
                        "{}: {}",
                        dir.join(LAUNCH_FILE).display(),
                        e.message().trim()
                    ))
                })?,
                Err(_) => Launch::default(),
            };
            let launch = Launch {
                actors: cli.actors.unwrap_or(launch.actors),
                actor_cmd: cli.actor_cmd.clone().or(launch.actor_cmd),
                run_id: launch.run_id,
            };
            if let Some(cmd) = &launch.actor_cmd {
                check_actor_cmd(cmd)?;
            }
            (config, dir.clone(), launch, true)
        }
        None => {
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
            if let Some(cmd) = &cli.actor_cmd {
                check_actor_cmd(cmd)?;
            }
            let config = compose(&overrides)?;
            let dir = cli
                .run_dir
                .clone()
                .unwrap_or_else(|| default_run_dir(&config));
            create_run_dir(&dir, &config)?;
            let actors = cli.actors.unwrap_or(0);
            let launch = Launch {
                actors: if cli.actor_cmd.is_some() {
                    actors.max(1)
                } else {
                    actors
                },
                actor_cmd: cli
                    .actor_cmd
                    .as_ref()
                    .map(|p| std::path::absolute(p).unwrap_or_else(|_| p.clone())),
                run_id: (actors > 0 || cli.actor_cmd.is_some())
                    .then(launcher::processes::new_run_id),
            };
            let path = dir.join(LAUNCH_FILE);
            std::fs::write(&path, toml::to_string(&launch)?)
                .map_err(|e| launcher::Error::failed(format!("{}: {e}", path.display())))?;
            (config, dir, launch, false)
        }
    };
    // One process per run directory: a run resumed while an old learner of it is still
    // writing its last checkpoint (a sweep killed and restarted at once) would interleave.
    let _lock = lock_run_dir(&dir)?;
    let resume_hint = format!("resume with: launcher --resume {}", dir.display());
    protocol::say!(
        "run {}  env {}  algo {}  seed {}  iterations {}{}",
        dir.display(),
        config.env.id,
        config.algorithm.algo.name(),
        config.run.seed,
        config.run.iterations,
        if resume { "  (resumed)" } else { "" }
    );
    let done = if resume {
        learner::checkpoint::CheckpointDir::new(&dir, config.checkpoint.keep)
            .iterations()
            .ok()
            .and_then(|all| all.last().copied())
            .unwrap_or(0)
    } else {
        0
    };
    let reporter = Reporter::new(config.run.iterations, done);
    if launch.actors > 0 || launch.actor_cmd.is_some() {
        let run_id = launch
            .run_id
            .clone()
            .unwrap_or_else(launcher::processes::new_run_id);
        protocol::say!(
            "run id {run_id}: learner and {} actor processes",
            launch.actors.max(1)
        );
        let options = ProcessOptions {
            run_id: &run_id,
            actors: launch.actors.max(1),
            actor_cmd: launch.actor_cmd.as_deref(),
            iterations: config.run.iterations,
            resume,
            restarts: launcher::processes::RestartPolicy::default(),
        };
        let report = run_processes(&dir, &options, &STOP, |r| match r {
            launcher::processes::Report::Progress(p) => reporter.report(p),
            launcher::processes::Report::Line(line) => reporter.line(line, false),
            launcher::processes::Report::Notice(line) => reporter.line(line, true),
        })?;
        reporter.finish();
        if STOP.load(Ordering::Relaxed) {
            return Err(stopped_run(&dir, &resume_hint));
        }
        if !report.learner.success() {
            let why = last_line(&dir.join("learner.log"))
                .map(|l| format!(": {l}"))
                .unwrap_or_default();
            // The learner's "aborted" code: the same slot would fail again after a resume.
            if report.learner.code() == Some(3) {
                launcher::fail!("the run aborted{why}");
            }
            launcher::fail!(
                "the learner exited ({}){why}; the actors are stopped and the run's shared memory removed; {resume_hint}",
                report.learner,
            );
        }
        protocol::say!(
            "metrics in {} (actor processes {:?}, restarts {})",
            dir.join("metrics.csv").display(),
            report.actor_pids,
            report.actor_restarts
        );
        return Ok(());
    }
    let threads = cli.threads.map_or_else(
        || std::thread::available_parallelism().map_or(2, |n| n.get()),
        |n| n as usize,
    );
    let iterations = config.run.iterations;
    train_in_process_until(&config, &dir, threads, resume, &STOP, |m, d| {
        reporter.report(&ProgressLine::new(m, d, iterations))
    })?;
    reporter.finish();
    protocol::say!("metrics in {}", dir.join("metrics.csv").display());
    if STOP.load(Ordering::Relaxed) {
        return Err(stopped_run(&dir, &resume_hint));
    }
    Ok(())
}


/// The error of a stopped run in `dir`, after printing how to resume it if there is
/// anything to resume.
fn stopped_run(dir: &std::path::Path, resume_hint: &str) -> launcher::Error {
    // Rows of metrics.csv after its header: the iterations completed.
    let done = std::fs::read_to_string(dir.join("metrics.csv"))
        .map_or(0, |m| m.lines().count().saturating_sub(1) as u64);
    if done > 0 {
        protocol::say!("{resume_hint}");
    }
    Stopped { done: Some(done) }.into()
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
