//! The launcher's tools besides training one run, as the `launcher` subcommands call them:
//! `reproduce` (with `--status`), `plot`, `trace`, `soak`, `verify` and `eval`. Each prints
//! what it did and returns a typed error whose exit code the binary passes on.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use crate::config::{ConfigError, Overrides, RunConfig, compose};
use crate::error::{Result, Stopped};
use crate::experiment::Experiment;
use crate::report::{self, Curves};
use crate::sweep::{CellFilter, SweepFlags, SweepOptions};
use crate::ui::{SweepLog, duration};

/// `launcher reproduce`: which experiment, and how.
#[derive(Clone, Debug, clap::Args)]
pub struct ReproduceArgs {
    /// table-3.1, table-3.2, table-3.3, figure-3.2, figure-3.7, grid-search,
    /// grid-floors, spec-choices, cops-longer, sensor-range, rejected-steps, cg-damping,
    /// gd-settings, kappa-noise, pocman-cops, cops-probes, edge-rule, trpo-step,
    /// trpo-baseline, discount-from, penalty-scale, grid-search-p10, table-3.1-p100,
    /// table-3.2-p100, table-3.3-p100, figure-3.2-p100 (those four: the tables under the
    /// penalty of -100), table-4.1, table-4.2, figure-4.4, explore-c (Chapter 4's bonus
    /// scale), pocman-levers, pocman-long, pocman-4000 and pocman-combined (Pocman
    /// beyond the thesis), or a file.
    pub experiment: String,
    #[command(flatten)]
    pub flags: SweepFlags,
    /// Only say which runs are finished, under way and still to run; change nothing.
    #[arg(long, conflicts_with = "report_only")]
    pub status: bool,
    /// Runs only the matching cells, e.g. `--only env=pocman-cnn --only variant=linear`
    /// (keys env, algo, variant, seed; comma-separated values; repeatable).
    #[arg(long, value_name = "KEY=VALUE")]
    pub only: Vec<String>,
}

/// `launcher reproduce`: runs the experiment's missing cells and writes its table and figures
/// (or, with `status`, only says how far it is).
pub fn reproduce(args: ReproduceArgs, stop: &AtomicBool) -> Result<()> {
    let ReproduceArgs {
        experiment,
        flags,
        status,
        only,
    } = args;
    let e = Experiment::load(&experiment)?;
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
    let report = crate::sweep::reproduce(&e, &options, stop, &progress);
    progress.finish();
    let report = report?;
    protocol::say!(
        "{} runs done now{}, {} were done before{}; {:.1} s",
        report.ran,
        if report.continued > 0 {
            format!(" ({} continuing shorter finished runs)", report.continued)
        } else {
            String::new()
        },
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

/// `launcher plot`: learning curves of any runs, one line each.
pub fn plot(runs: Vec<PathBuf>, out: Option<PathBuf>, metrics: Vec<String>) -> Result<()> {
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
        .collect::<crate::Result<_>>()?;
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
        .map_err(crate::Error::Failed)?;
        protocol::say!("figure: {}", path.display());
    }
    Ok(())
}

/// `launcher trace`: a Pocman policy's paths drawn on the maze.
pub fn trace(
    run: PathBuf,
    episodes: usize,
    seed: u64,
    sets: Vec<String>,
    out: Option<PathBuf>,
    greedy: bool,
) -> Result<()> {
    let choice = actor::rollout::ActionChoice::greedy_if(greedy);
    let t = crate::trace::trace(&run, episodes.max(1), seed, &sets, choice)?;
    let path = out.unwrap_or_else(|| run.join("trace.svg"));
    let title = format!(
        "{} episodes{}, mean return {:.1}{}",
        t.episodes,
        if greedy { " (greedy)" } else { "" },
        t.return_mean,
        if sets.is_empty() {
            String::new()
        } else {
            format!(" ({})", sets.join(", "))
        }
    );
    crate::trace::draw(&t, &title, &path).map_err(crate::Error::Failed)?;
    protocol::say!("{title}: {}", path.display());
    for line in t.outcomes.summary() {
        protocol::say!("{line}");
    }
    Ok(())
}

/// `launcher soak`: the run and the faults.
#[derive(Clone, Debug, clap::Args)]
pub struct SoakArgs {
    /// Environment id (its `configs/<ID>.toml`).
    #[arg(long, value_name = "ID", default_value = "fvrs-5-7-noise")]
    pub env: String,
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=16))]
    pub actors: u64,
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(2..))]
    pub iterations: u64,
    /// SIGKILLs of a random actor, at random iterations.
    #[arg(long, default_value_t = 100)]
    pub actor_kills: usize,
    /// SIGKILLs of the learner, spread evenly; each is followed by a resume.
    #[arg(long, default_value_t = 3)]
    pub learner_kills: usize,
    /// SIGSTOPs of a random actor for 0.5-5 s each [default: a tenth of the kills].
    #[arg(long)]
    pub stops: Option<usize>,
    /// The run's seed, and the chaos' (which process, when).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Overrides a config key of the run (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub sets: Vec<String>,
    /// Where the two runs go [default: runs/soak-<env>-s<seed>-<time>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `launcher soak`: a run under faults against the same run undisturbed.
pub fn soak(args: SoakArgs, stop: &AtomicBool) -> Result<()> {
    let SoakArgs {
        env,
        actors,
        iterations,
        actor_kills,
        learner_kills,
        stops,
        seed,
        sets,
        out,
    } = args;
    let config = compose(&Overrides {
        env: Some(env.clone()),
        sets,
        iterations: Some(iterations),
        seed: Some(seed),
        ..Overrides::default()
    })?;
    let out = out.unwrap_or_else(|| {
        let stamp = chrono::Local::now().format("%Y%m%d-%H%M%S");
        PathBuf::from("runs").join(format!("soak-{}-s{seed}-{stamp}", env.replace(':', "_")))
    });
    let options = crate::soak::SoakOptions {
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
    let report = crate::soak::soak(&options, stop)?;
    protocol::say!("{}", report.summary(&options));
    crate::ensure!(report.passed(), "the soak failed: see {}", out.display());
    Ok(())
}

/// `launcher verify`: finished runs re-run from their own configs and compared.
pub fn verify(runs: Vec<PathBuf>, iterations: Option<u64>, stop: &AtomicBool) -> Result<()> {
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    let mut differ = 0;
    for (i, run) in runs.iter().enumerate() {
        let scratch = std::env::temp_dir().join(format!("cops-verify-{}-{i}", std::process::id()));
        let verdict = crate::verify::verify(run, iterations, &scratch, threads, stop);
        let _ = std::fs::remove_dir_all(&scratch);
        if stop.load(Ordering::Relaxed) {
            return Err(Stopped { done: None }.into());
        }
        let verdict = verdict?;
        differ += usize::from(verdict.difference.is_some());
        protocol::say!("{}", verdict.summary());
    }
    crate::ensure!(differ == 0, "{differ} of {} runs differ", runs.len());
    Ok(())
}

/// `launcher eval`: runs' policies on fresh episodes; with several runs, their spread.
pub fn eval(
    runs: &[PathBuf],
    episodes: usize,
    seed: u64,
    greedy: bool,
    csv: Option<&Path>,
    runner: &crate::eval::Runner,
    stop: &'static std::sync::atomic::AtomicBool,
) -> Result<()> {
    let choice = actor::rollout::ActionChoice::greedy_if(greedy);
    // A file that cannot be written is named before any episode runs.
    let unwritable =
        |path: &Path, e: std::io::Error| ConfigError(format!("--csv {}: {e}", path.display()));
    // Opened for appending, not truncated: an evaluation that fails later leaves an
    // existing file as it was. It is replaced only once every run has been evaluated.
    if let Some(path) = csv {
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| unwritable(path, e))?;
    }
    let mut reports = Vec::with_capacity(runs.len());
    for run in runs {
        let r = crate::eval::evaluate(run, episodes.max(1), seed, choice, runner, stop)?;
        protocol::say!(
            "{} after {} iterations ({}), {} episodes{}: return {:.4} +- {:.4}, discounted {:.4} +- {:.4}, length {:.1}, {:.1} % ended in a terminal state",
            r.env,
            r.iteration,
            r.checkpoint.display(),
            r.episodes,
            if r.greedy { ", greedy" } else { "" },
            r.return_mean,
            r.return_stderr,
            r.disc_return_mean,
            r.disc_return_stderr,
            r.ep_len_mean,
            100.0 * r.terminated_share
        );
        reports.push(r);
    }
    if reports.len() > 1 {
        let over = |f: fn(&crate::eval::EvalReport) -> f64| {
            crate::stats::summarize(&reports.iter().map(f).collect::<Vec<_>>())
        };
        let (ret, disc, len, term) = (
            over(|r| r.return_mean),
            over(|r| r.disc_return_mean),
            over(|r| r.ep_len_mean),
            over(|r| r.terminated_share),
        );
        protocol::say!(
            "over {} runs (mean +- std of the runs' means): return {:.2} +- {:.2}, discounted {:.2} +- {:.2}, length {:.1} +- {:.1}, {:.1} % ended in a terminal state",
            ret.n,
            ret.mean,
            ret.std,
            disc.mean,
            disc.std,
            len.mean,
            len.std,
            100.0 * term.mean
        );
    }
    if let Some(path) = csv {
        std::fs::write(path, crate::eval::csv(&reports)).map_err(|e| unwritable(path, e))?;
    }
    Ok(())
}

/// `reproduce --status`: counts, then the runs under way and the missing ones by cell.
fn sweep_status(e: &Experiment, options: &SweepOptions, picked: usize) -> Result<()> {
    let s = crate::sweep::status(e, options)?;
    let copy = if s.to_copy.is_empty() {
        String::new()
    } else {
        format!(", {} to copy from identical finished runs", s.to_copy.len())
    };
    let copy = if s.to_continue.is_empty() {
        copy
    } else {
        format!(
            "{copy}, {} to continue from shorter finished runs",
            s.to_continue.len()
        )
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
            e.iterations_of(cell, options.iterations)
        );
    }
    let continuing: Vec<_> = s.to_continue.iter().map(|(c, _)| c.clone()).collect();
    for (what, cells) in [
        ("to run", &s.to_run),
        ("to copy", &s.to_copy),
        ("to continue", &continuing),
    ] {
        for line in crate::sweep::group_cells(cells) {
            protocol::say!("{what}: {line}");
        }
    }
    let left = s.estimate(|c| e.iterations_of(c, options.iterations));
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
