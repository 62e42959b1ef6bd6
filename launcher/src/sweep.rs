//! `launcher reproduce`: runs an experiment's grid, J runs at a time, and writes its table
//! and figures.
//!
//! Each finished run leaves its resolved `config.toml` and gzip-compressed `metrics.csv.gz`
//! under `results/<experiment>[-it<N>]/runs/<env>__<row>__s<seed>/` (small, meant to be
//! committed; its final checkpoint only where the experiment says `keep_checkpoint`); a run
//! is skipped when that file exists, so a killed sweep, or one continued on another
//! machine, picks up where it stopped. A run that was under way continues from its own
//! checkpoints in `results/<experiment>/.work/` (same curve; git ignores it).
//!
//! A cell whose config equals a finished run's but for more iterations, where that run kept
//! its final checkpoint, continues it (a `continued-from` file names it): a resumed run
//! repeats the uninterrupted one value for value, so only the extra iterations are run.
//!
//! A finished run is only ever reused for the config it was run with: a run in `runs/`
//! whose `config.toml` differs from what the configs now resolve to stops the sweep with
//! the first differing key (nothing is deleted), and a cell whose resolved config equals a
//! finished run under the same results root is copied from it (with a `reused-from` file
//! naming the source) instead of being run again: Table 3.2's and Table 3.3's COPS-CG rows
//! are Table 3.1's runs, and a variant added to an experiment later copies the cells of
//! the algorithms that do not read its settings.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::time::Duration;

use crate::config::compose;
use crate::experiment::{Cell, Experiment};
use crate::report::{self, Curves};
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};

/// What to run and where.
#[derive(Clone, Debug)]
pub struct SweepOptions {
    pub seeds: u64,
    pub iterations: u64,
    /// Runs at a time.
    pub jobs: usize,
    /// Threads the whole sweep may use (each run gets `threads / jobs` actor threads).
    pub threads: usize,
    /// Finished runs (`runs/` inside) and, unless `out` says otherwise, the table.
    pub results: PathBuf,
    /// Where table.md, table.csv and the SVGs go.
    pub out: PathBuf,
    /// Unfinished runs with their checkpoints (`<results>/.work`, ignored by git).
    pub work: PathBuf,
    /// Extra overrides for every run (after the experiment's and the variant's).
    pub sets: Vec<String>,
    /// The `launcher` binary that runs each cell (this one).
    pub launcher: PathBuf,
    /// Write the table and figures from the runs finished so far; run nothing.
    pub report_only: bool,
    /// Which of the missing runs to run (`--only`); the table still shows every finished run.
    pub only: CellFilter,
}

/// `--only KEY=VALUE[,VALUE...]` (repeatable): runs only the cells whose env, algo, variant
/// and seed are among the values given for each key named, e.g. to run Figure 3.7's
/// COPS-CG cells with the linear baseline first. The runs land where the whole sweep puts
/// them, so the full command later skips them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CellFilter {
    keys: Vec<(FilterKey, Vec<String>)>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum FilterKey {
    Env,
    Algo,
    Variant,
    Seed,
}

impl FilterKey {
    fn of(self, cell: &Cell) -> String {
        match self {
            FilterKey::Env => cell.env.clone(),
            FilterKey::Algo => cell.algo.clone(),
            FilterKey::Variant => cell.variant.clone(),
            FilterKey::Seed => cell.seed.to_string(),
        }
    }
}

impl CellFilter {
    /// Parses `--only` flags against `cells`: every value must name one of them.
    pub fn parse(flags: &[String], cells: &[Cell]) -> Result<Self, String> {
        let mut keys = Vec::new();
        for flag in flags {
            let (key, values) = flag
                .split_once('=')
                .ok_or_else(|| format!("--only {flag}: expected KEY=VALUE[,VALUE...]"))?;
            let key = match key.trim() {
                "env" => FilterKey::Env,
                "algo" => FilterKey::Algo,
                "variant" => FilterKey::Variant,
                "seed" => FilterKey::Seed,
                other => {
                    return Err(format!(
                        "--only {flag}: unknown key `{other}` (env, algo, variant or seed)"
                    ));
                }
            };
            let values: Vec<String> = values.split(',').map(|v| v.trim().to_string()).collect();
            for v in &values {
                if !cells.iter().any(|c| key.of(c) == *v) {
                    let mut known: Vec<String> = cells.iter().map(|c| key.of(c)).collect();
                    known.sort_by_key(|k| (k.parse::<u64>().ok(), k.clone()));
                    known.dedup();
                    return Err(format!(
                        "--only {flag}: `{v}` is not in this sweep (it has: {})",
                        known.join(", ")
                    ));
                }
            }
            keys.push((key, values));
        }
        Ok(Self { keys })
    }

    pub fn matches(&self, cell: &Cell) -> bool {
        self.keys
            .iter()
            .all(|(key, values)| values.contains(&key.of(cell)))
    }
}

/// The command line's choices; `None` keeps the experiment's or the default.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct SweepFlags {
    /// Seeds per cell (1..=N) instead of the experiment's.
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Iterations per run instead of the experiment's (kept apart: results/NAME-itN).
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Runs at a time [default: the number of cores].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Where the table and figures go [default: results/NAME].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// The folder that holds results/NAME [default: results].
    #[arg(long, value_name = "DIR")]
    pub results: Option<PathBuf>,
    /// Overrides a config key of every run (repeatable; such runs are kept apart).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub sets: Vec<String>,
    /// Only write the table and figures of the runs finished so far.
    #[arg(long)]
    pub report_only: bool,
}

impl SweepOptions {
    /// The options for `experiment` named `name`, with the flags' overrides.
    pub fn new(name: &str, experiment: &Experiment, flags: SweepFlags) -> Self {
        let SweepFlags {
            seeds,
            iterations,
            jobs,
            out,
            results: results_root,
            sets,
            report_only,
        } = flags;
        let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        let iterations = iterations.unwrap_or(experiment.iterations);
        // "table-3.1" is a name, not a file with extension ".1"; only ".toml" is stripped.
        let path = Path::new(name.strip_suffix(".toml").unwrap_or(name));
        let stem = path
            .file_name()
            .map_or(name.to_string(), |s| s.to_string_lossy().into_owned());
        // Shorter runs are other results: they must not mix with the thesis-length ones.
        let mut label = if iterations == experiment.iterations {
            stem.clone()
        } else {
            format!("{stem}-it{iterations}")
        };
        if !sets.is_empty() {
            // Runs with other settings are other results too: named by a hash of them.
            let text = sets.join("\n");
            let hash = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
            });
            label.push_str(&format!("-set{:08x}", hash as u32));
        }
        let results = results_root
            .unwrap_or_else(|| PathBuf::from("results"))
            .join(&label);
        Self {
            seeds: seeds.unwrap_or(experiment.seeds),
            iterations,
            jobs: jobs.unwrap_or(threads).max(1),
            threads,
            out: out.unwrap_or_else(|| results.clone()),
            work: results.join(".work"),
            results,
            sets,
            launcher: std::env::current_exe().unwrap_or_else(|_| PathBuf::from("launcher")),
            report_only,
            only: CellFilter::default(),
        }
    }
}

/// The resolved config `cell` runs with: what its `config.toml` will hold.
fn cell_config(
    experiment: &Experiment,
    options: &SweepOptions,
    cell: &Cell,
) -> crate::Result<toml::Table> {
    let mut overrides = experiment.overrides(cell)?;
    overrides.sets.extend(options.sets.iter().cloned());
    overrides.iterations = Some(experiment.iterations_of(cell, options.iterations));
    let config = compose(&overrides)?;
    Ok(toml::Table::try_from(&config)?)
}

/// A finished run's `config.toml` as a table.
fn read_config(dir: &Path) -> crate::Result<toml::Table> {
    let path = dir.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| crate::Error::failed(format!("{}: {e}", path.display())))?;
    text.parse::<toml::Table>()
        .map_err(|e| crate::Error::failed(format!("{}: {}", path.display(), e.message())))
}

/// `config` without the `[algorithm]` keys its algorithm never reads
/// ([`learner::Algo::unread_keys`]): what a run's result depends on, and so what matching
/// finished runs compares.
fn identity(config: &toml::Table) -> toml::Table {
    let mut out = config.clone();
    let algo = out
        .get("algorithm")
        .and_then(|a| a.get("algo"))
        .and_then(|v| v.as_str())
        .and_then(|s| s.parse::<learner::Algo>().ok());
    if let (Some(algo), Some(toml::Value::Table(section))) = (algo, out.get_mut("algorithm")) {
        for key in algo.unread_keys() {
            section.remove(*key);
        }
    }
    out
}

/// The first key (dotted) where `a` and `b` differ, with both values (`-` when absent).
fn first_difference(a: &toml::Table, b: &toml::Table, prefix: &str) -> Option<String> {
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    for key in keys {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match (a.get(key), b.get(key)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                if let Some(d) = first_difference(x, y, &path) {
                    return Some(d);
                }
            }
            (x, y) if x != y => {
                let show = |v: Option<&toml::Value>| v.map_or("-".to_string(), |v| v.to_string());
                return Some(format!("`{path}` is {} there, {} now", show(x), show(y)));
            }
            _ => {}
        }
    }
    None
}

/// Refuses finished runs that were made with another config than `cell` now resolves to:
/// mixing them into a table would report settings nobody asked for.
fn check_fresh(
    experiment: &Experiment,
    options: &SweepOptions,
    cells: &[Cell],
) -> crate::Result<()> {
    for cell in cells {
        let path = finished(options, cell);
        if !path.exists() {
            continue;
        }
        let dir = path.parent().expect("a run directory");
        let had = read_config(dir)?;
        let now = cell_config(experiment, options, cell)?;
        if let Some(d) = first_difference(&identity(&had), &identity(&now), "") {
            crate::fail!(
                "{} was run with another config ({d}); move {} away, or delete that run, to run it again",
                dir.display(),
                options.results.display()
            );
        }
    }
    Ok(())
}

/// Finished runs under the same results root, this experiment's first, by the [`identity`]
/// of their resolved config.
fn runs_by_config(options: &SweepOptions) -> Vec<(toml::Table, PathBuf)> {
    let Some(root) = options.results.parent() else {
        return Vec::new();
    };
    let mut found = Vec::new();
    let Ok(experiments) = std::fs::read_dir(root) else {
        return found;
    };
    let mut experiments: Vec<PathBuf> = experiments.flatten().map(|e| e.path()).collect();
    experiments.sort();
    // Its own first, so that a copy names its sibling when both would do.
    experiments.sort_by_key(|dir| *dir != options.results);
    for dir in experiments {
        let Ok(runs) = std::fs::read_dir(dir.join("runs")) else {
            continue;
        };
        let mut runs: Vec<PathBuf> = runs.flatten().map(|e| e.path()).collect();
        runs.sort();
        for run in runs {
            // A copy is not a source: its own source is listed already.
            if !run.join("metrics.csv.gz").exists() || run.join("reused-from").exists() {
                continue;
            }
            if let Ok(config) = read_config(&run) {
                found.push((identity(&config), run));
            }
        }
    }
    found
}

/// Copies a finished run with `config` (of this or another experiment) into `cell`'s place.
fn reuse(
    options: &SweepOptions,
    cell: &Cell,
    config: &toml::Table,
    others: &[(toml::Table, PathBuf)],
) -> crate::Result<bool> {
    let config = identity(config);
    let Some((_, source)) = others.iter().find(|(c, _)| *c == config) else {
        return Ok(false);
    };
    let target = finished(options, cell);
    let keep = target.parent().expect("a run directory");
    std::fs::create_dir_all(keep)?;
    std::fs::copy(source.join("config.toml"), keep.join("config.toml"))?;
    let policy = source.join(crate::eval::POLICY_FILE);
    if policy.exists() {
        std::fs::copy(policy, keep.join(crate::eval::POLICY_FILE))?;
    }
    std::fs::write(keep.join("reused-from"), format!("{}\n", source.display()))?;
    // The metrics last: their presence is what marks the run finished.
    let tmp = target.with_extension("gz.tmp");
    std::fs::copy(source.join("metrics.csv.gz"), &tmp)?;
    std::fs::rename(tmp, target)?;
    Ok(true)
}

/// The iteration of the newest checkpoint a finished run kept in its `checkpoints/` (the run
/// directory's own layout), if any.
fn kept_checkpoint(run: &Path) -> Option<u64> {
    let dir = learner::checkpoint::CheckpointDir::new(run, 1);
    dir.iterations().ok()?.last().copied()
}

/// `config` without `run.iterations`, and that count.
fn without_length(config: &toml::Table) -> (toml::Table, Option<u64>) {
    let mut out = config.clone();
    let length = out
        .get_mut("run")
        .and_then(|run| run.as_table_mut())
        .and_then(|run| run.remove("iterations"))
        .and_then(|v| v.as_integer())
        .and_then(|n| u64::try_from(n).ok());
    (out, length)
}

/// The longest finished run among `others` that a cell of `config` (an [`identity`])
/// continues: the same config but fewer iterations, its final checkpoint kept at its end.
fn shorter_run<'a>(
    config: &toml::Table,
    others: &'a [(toml::Table, PathBuf)],
) -> Option<(&'a Path, u64)> {
    let (key, Some(length)) = without_length(config) else {
        return None;
    };
    others
        .iter()
        .filter_map(|(c, dir)| {
            let (k, n) = without_length(c);
            let n = n?;
            (k == key && n < length && kept_checkpoint(dir) == Some(n))
                .then_some((dir.as_path(), n))
        })
        .max_by_key(|&(_, n)| n)
}

/// Starts `cell`'s work directory from the final checkpoint and metrics of a shorter
/// finished run with the same config, for [`run_cell`] to resume. False when `cell` is
/// under way already or no such run exists.
fn continue_shorter(
    options: &SweepOptions,
    cell: &Cell,
    config: &toml::Table,
    others: &[(toml::Table, PathBuf)],
) -> crate::Result<bool> {
    let work = options.work.join(cell.dir_name());
    if work.join("config.toml").exists() {
        return Ok(false);
    }
    let Some((source, done)) = shorter_run(&identity(config), others) else {
        return Ok(false);
    };
    if work.exists() {
        std::fs::remove_dir_all(&work)?;
    }
    let from = learner::checkpoint::CheckpointDir::new(source, 1);
    let to = learner::checkpoint::CheckpointDir::new(&work, 1);
    std::fs::create_dir_all(to.path())?;
    for entry in std::fs::read_dir(from.path())? {
        let entry = entry?;
        std::fs::copy(entry.path(), to.path().join(entry.file_name()))?;
    }
    std::fs::write(
        work.join("metrics.csv"),
        crate::verify::metrics_text(source)?,
    )?;
    std::fs::write(
        work.join(CONTINUED_FROM),
        format!("{} (iteration {done})\n", source.display()),
    )?;
    // The config last: its presence is what makes the work directory a run to resume.
    std::fs::write(work.join("config.toml"), toml::to_string(config)?)?;
    Ok(true)
}

/// The file naming the shorter run a run continued.
const CONTINUED_FROM: &str = "continued-from";

/// The finished run of `cell`, if any.
fn finished(options: &SweepOptions, cell: &Cell) -> PathBuf {
    options
        .results
        .join("runs")
        .join(cell.dir_name())
        .join("metrics.csv.gz")
}

/// Where a sweep stands (`reproduce --status`), over the cells `--only` picks.
#[derive(Debug, Default)]
pub struct SweepStatus {
    pub finished: usize,
    /// Started, not finished: each with the iterations its metrics hold so far (it resumes
    /// from its last checkpoint, at or before them).
    pub under_way: Vec<(Cell, u64)>,
    /// Missing, and an identical finished run will be copied for it.
    pub to_copy: Vec<Cell>,
    /// Missing, and a shorter finished run of the same config will be continued, each with
    /// the iterations that run has done.
    pub to_continue: Vec<(Cell, u64)>,
    pub to_run: Vec<Cell>,
    /// The wall seconds per iteration of each finished run that has metrics to read.
    pub seconds_per_iteration: Vec<(Cell, f64)>,
}

/// How long the runs still to make take, judged by the finished ones.
#[derive(Debug, Default, PartialEq)]
pub struct Estimate {
    /// Wall seconds of run time left, summed over the runs (divide by the jobs).
    pub run_seconds: f64,
    /// Runs judged by finished runs of their own cell, of their env and algorithm only, or
    /// of their env only.
    pub by_cell: usize,
    pub by_algo: usize,
    pub by_env: usize,
    /// Runs with no finished run of their env to go by (left out of `run_seconds`).
    pub unknown: usize,
}

impl SweepStatus {
    /// The time left for the runs under way and to run, each judged by the mean wall time
    /// per iteration of the finished runs closest to it: of its own cell, else of its env
    /// and algorithm, else of its env. The finished runs' times were taken with however
    /// many jobs they shared the machine with, so the estimate holds for that load.
    /// `iterations` gives each run's length.
    pub fn estimate(&self, iterations: impl Fn(&Cell) -> u64) -> Estimate {
        let mean_where = |pick: &dyn Fn(&Cell) -> bool| {
            let times: Vec<f64> = self
                .seconds_per_iteration
                .iter()
                .filter(|(c, _)| pick(c))
                .map(|(_, t)| *t)
                .collect();
            (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64)
        };
        let mut estimate = Estimate::default();
        let left = self
            .under_way
            .iter()
            .chain(&self.to_continue)
            .map(|(c, done)| (c, iterations(c).saturating_sub(*done)))
            .chain(self.to_run.iter().map(|c| (c, iterations(c))));
        for (cell, iterations_left) in left {
            let per_iteration =
                if let Some(t) = mean_where(&|c| c.env == cell.env && c.row() == cell.row()) {
                    estimate.by_cell += 1;
                    t
                } else if let Some(t) = mean_where(&|c| c.env == cell.env && c.algo == cell.algo) {
                    estimate.by_algo += 1;
                    t
                } else if let Some(t) = mean_where(&|c| c.env == cell.env) {
                    estimate.by_env += 1;
                    t
                } else {
                    estimate.unknown += 1;
                    continue;
                };
            estimate.run_seconds += per_iteration * iterations_left as f64;
        }
        estimate
    }
}

/// What is finished, under way and missing, without running or changing anything.
pub fn status(experiment: &Experiment, options: &SweepOptions) -> crate::Result<SweepStatus> {
    let others = runs_by_config(options);
    let mut status = SweepStatus::default();
    for cell in experiment.cells(options.seeds) {
        if !options.only.matches(&cell) {
            continue;
        }
        let done = finished(options, &cell);
        if done.exists() {
            status.finished += 1;
            // A run whose metrics cannot be read still counts as finished; it only gives
            // no timing.
            if let Ok(curves) = crate::report::Curves::read(&done)
                && let Some(wall) = curves.last("wall_s")
                && wall.is_finite()
                && !curves.is_empty()
            {
                let per_iteration = wall / curves.len() as f64;
                status.seconds_per_iteration.push((cell, per_iteration));
            }
            continue;
        }
        let work = options.work.join(cell.dir_name());
        if work.join("config.toml").exists() {
            let rows = std::fs::read_to_string(work.join("metrics.csv"))
                .map_or(0, |text| text.lines().count().saturating_sub(1));
            status.under_way.push((cell, rows as u64));
            continue;
        }
        let config = identity(&cell_config(experiment, options, &cell)?);
        if others.iter().any(|(c, _)| *c == config) {
            status.to_copy.push(cell);
        } else if let Some((_, done)) = shorter_run(&config, &others) {
            status.to_continue.push((cell, done));
        } else {
            status.to_run.push(cell);
        }
    }
    Ok(status)
}

/// Cells grouped by env and row, in order, with their seeds: `pocman  trpo/linear: seeds
/// 1-3, 5`.
pub fn group_cells(cells: &[Cell]) -> Vec<String> {
    let mut groups: Vec<((String, String), Vec<u64>)> = Vec::new();
    for c in cells {
        let key = (c.env.clone(), c.row());
        match groups.last_mut() {
            Some((k, seeds)) if *k == key => seeds.push(c.seed),
            _ => groups.push((key, vec![c.seed])),
        }
    }
    groups
        .into_iter()
        .map(|((env, row), mut seeds)| {
            seeds.sort_unstable();
            let mut spans: Vec<String> = Vec::new();
            let mut i = 0;
            while i < seeds.len() {
                let mut j = i;
                while j + 1 < seeds.len() && seeds[j + 1] == seeds[j] + 1 {
                    j += 1;
                }
                spans.push(if j > i + 1 {
                    format!("{}-{}", seeds[i], seeds[j])
                } else if j == i + 1 {
                    format!("{}, {}", seeds[i], seeds[j])
                } else {
                    seeds[i].to_string()
                });
                i = j + 1;
            }
            let word = if seeds.len() == 1 { "seed" } else { "seeds" };
            format!("{env}  {row}: {word} {}", spans.join(", "))
        })
        .collect()
}

/// What a sweep did.
#[derive(Debug, Default)]
pub struct SweepReport {
    pub ran: usize,
    pub skipped: usize,
    /// Copied from an identical finished run.
    pub reused: usize,
    /// Of `ran`, those that continued a shorter finished run.
    pub continued: usize,
    pub table: PathBuf,
    pub figures: Vec<PathBuf>,
}

/// Runs `cell` as a child `launcher` process (its own memory and thread pools: learners
/// sharing one process's pool ran several times slower), resuming its checkpoints when it
/// was under way. The child dies with the sweep (PR_SET_PDEATHSIG), after checkpointing.
fn run_cell(
    experiment: &Experiment,
    options: &SweepOptions,
    cell: &Cell,
    threads: usize,
    stop: &AtomicBool,
    progress: &dyn SweepProgress,
) -> crate::Result<bool> {
    let sets: Vec<String> = experiment
        .sets_for(cell)
        .into_iter()
        .chain(options.sets.iter().cloned())
        .collect();
    let dir = options.work.join(cell.dir_name());
    let mut command = Command::new(&options.launcher);
    if dir.join("config.toml").exists() {
        command.arg("--resume").arg(&dir);
    } else {
        if dir.exists() {
            std::fs::remove_dir_all(&dir)?;
        }
        command
            .args(["--env", &cell.env, "--algo", &cell.algo])
            .args(["--seed", &cell.seed.to_string()])
            .arg("--run-dir")
            .arg(&dir);
        for set in &sets {
            command.args(["--set", set]);
        }
    }
    command
        .args([
            "--iterations",
            &experiment
                .iterations_of(cell, options.iterations)
                .to_string(),
        ])
        .args(["--actors", "0", "--threads", &threads.to_string()])
        .env("RAYON_NUM_THREADS", threads.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // SAFETY: prctl in the child between fork and exec only sets its parent-death signal.
    unsafe {
        command.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    let mut child = command.spawn()?;
    let stdout = child.stdout.take().expect("piped");
    let stderr = child.stderr.take().expect("piped");
    let pid = child.id() as libc::pid_t;
    let last_error_line = std::thread::scope(|scope| {
        // Read as it comes, or a chatty child would fill the pipe and block.
        let errors = scope.spawn(move || {
            BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
                .filter(|l| !l.trim().is_empty())
                .last()
        });
        // Ctrl-C reaches the child through this watcher, not through its output: a child
        // that has gone quiet (hung) must be stopped too.
        let (done, finished) = std::sync::mpsc::channel::<()>();
        scope.spawn(move || {
            while let Err(RecvTimeoutError::Timeout) =
                finished.recv_timeout(Duration::from_millis(200))
            {
                if stop.load(Ordering::Relaxed) {
                    // SAFETY: kill(2) on our own child, not yet reaped: it is waited for
                    // only after this thread has ended.
                    unsafe {
                        libc::kill(pid, libc::SIGTERM);
                    }
                    return;
                }
            }
        });
        let mut first = true;
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(iteration) = learner::metrics::ProgressLine::iteration_of_text(&line) {
                // A resumed run's first line numbers the iterations it had done before.
                if std::mem::take(&mut first) && iteration > 0 {
                    progress.resumed(iteration);
                }
                progress.iteration();
            }
        }
        drop(done);
        errors.join().ok().flatten()
    });
    let status = child.wait()?;
    if stop.load(Ordering::Relaxed) {
        return Ok(false);
    }
    if !status.success() {
        crate::fail!(
            "{} ({status}): {}",
            cell.dir_name(),
            last_error_line.unwrap_or_default()
        );
    }
    let target = finished(options, cell);
    let keep = target.parent().expect("a run directory");
    std::fs::create_dir_all(keep)?;
    std::fs::copy(dir.join("config.toml"), keep.join("config.toml"))?;
    // The final policy, for `eval` and `trace` on the committed results.
    crate::eval::save_policy(&dir, &keep.join(crate::eval::POLICY_FILE))?;
    if experiment.keep_checkpoint {
        keep_final_checkpoint(&dir, keep)?;
    }
    if dir.join(CONTINUED_FROM).exists() {
        std::fs::copy(dir.join(CONTINUED_FROM), keep.join(CONTINUED_FROM))?;
    }
    report::gzip_file(&dir.join("metrics.csv"), &target)?;
    std::fs::remove_dir_all(&dir)?;
    Ok(true)
}

/// Copies the newest checkpoint of run directory `dir` into `keep`'s `checkpoints/`.
fn keep_final_checkpoint(dir: &Path, keep: &Path) -> crate::Result<()> {
    let from = learner::checkpoint::CheckpointDir::new(dir, 1);
    let Some(last) = from.iterations()?.last().copied() else {
        crate::fail!("{}: no checkpoint to keep", from.path().display());
    };
    let to = learner::checkpoint::CheckpointDir::new(keep, 1);
    if to.path().exists() {
        std::fs::remove_dir_all(to.path())?;
    }
    std::fs::create_dir_all(to.path())?;
    let stem = format!("iter-{last:06}.");
    for entry in std::fs::read_dir(from.path())? {
        let entry = entry?;
        if entry.file_name().to_string_lossy().starts_with(&stem) {
            std::fs::copy(entry.path(), to.path().join(entry.file_name()))?;
        }
    }
    Ok(())
}

/// What a sweep tells its caller as it goes (a progress bar, or a line per run in a log).
/// Every method has an empty default.
pub trait SweepProgress: Sync {
    /// Before the first run: how many runs the sweep will run, of `iterations` in all.
    fn start(&self, _runs: usize, _iterations: u64) {}
    /// After each iteration of any run.
    fn iteration(&self) {}
    /// A run resumed from its checkpoint with `iterations` already done; they will not be
    /// reported by `iteration`.
    fn resumed(&self, _iterations: u64) {}
    /// A run finished (its metrics are in the results), after `seconds` of wall time.
    fn run_done(&self, _name: &str, _seconds: f64) {}
}

/// Progress nobody watches.
pub struct Silent;

impl SweepProgress for Silent {}

/// Runs what is missing of the grid, then writes the table and figures from every finished
/// run, telling `progress` as it goes.
pub fn reproduce(
    experiment: &Experiment,
    options: &SweepOptions,
    stop: &AtomicBool,
    progress: &dyn SweepProgress,
) -> crate::Result<SweepReport> {
    let cells = experiment.cells(options.seeds);
    check_fresh(experiment, options, &cells)?;
    let mut report = SweepReport {
        skipped: cells
            .iter()
            .filter(|c| finished(options, c).exists())
            .count(),
        ..SweepReport::default()
    };
    let mut todo = VecDeque::new();
    if !options.report_only {
        let others = runs_by_config(options);
        let missing = cells
            .iter()
            .filter(|c| options.only.matches(c) && !finished(options, c).exists());
        for cell in missing {
            let config = cell_config(experiment, options, cell)?;
            if reuse(options, cell, &config, &others)? {
                report.reused += 1;
            } else {
                report.continued += usize::from(continue_shorter(options, cell, &config, &others)?);
                todo.push_back(cell.clone());
            }
        }
    }
    let total = todo
        .iter()
        .map(|c| experiment.iterations_of(c, options.iterations))
        .sum();
    progress.start(todo.len(), total);
    let jobs = options.jobs.min(todo.len()).max(1);
    let threads = (options.threads / jobs).max(1);
    let queue = Mutex::new(todo);
    let failure: Mutex<Option<crate::Error>> = Mutex::new(None);
    let ran = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    if stop.load(Ordering::Relaxed) || failure.lock().unwrap().is_some() {
                        return;
                    }
                    let Some(cell) = queue.lock().unwrap().pop_front() else {
                        return;
                    };
                    let started = std::time::Instant::now();
                    match run_cell(experiment, options, &cell, threads, stop, progress) {
                        Ok(true) => {
                            ran.fetch_add(1, Ordering::Relaxed);
                            progress.run_done(&cell.dir_name(), started.elapsed().as_secs_f64());
                        }
                        Ok(false) => return,
                        Err(e) => {
                            *failure.lock().unwrap() = Some(match e {
                                crate::Error::Failed(why) => {
                                    crate::Error::Failed(format!("run {}: {why}", cell.dir_name()))
                                }
                                other => other,
                            });
                            return;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap() {
        return Err(e);
    }
    if stop.load(Ordering::Relaxed) {
        // The finished runs are kept; the others resume when the command runs again.
        return Err(crate::error::Stopped { done: None }.into());
    }
    report.ran = ran.into_inner();
    let runs = finished_runs(experiment, options)?;
    std::fs::create_dir_all(&options.out)?;
    let table = report::table(experiment, &runs);
    let md = report::markdown(experiment, &table, options.iterations);
    report.table = options.out.join("table.md");
    std::fs::write(&report.table, md)?;
    std::fs::write(
        options.out.join("table.csv"),
        report::csv(experiment, &table),
    )?;
    report.figures = report::experiment_figures(experiment, &runs, &options.out)
        .map_err(crate::Error::Failed)?;
    Ok(report)
}

/// The finished runs of the grid (up to `options.seeds` seeds) with their curves.
pub fn finished_runs(
    experiment: &Experiment,
    options: &SweepOptions,
) -> crate::Result<Vec<(Cell, Curves)>> {
    let mut runs = Vec::new();
    for cell in experiment.cells(options.seeds) {
        let path = finished(options, &cell);
        if path.exists() {
            runs.push((cell, Curves::read(&path).map_err(crate::Error::Failed)?));
        }
    }
    Ok(runs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_grouped_by_env_and_row_with_their_seeds_in_spans() {
        let cell = |env: &str, algo: &str, seed| Cell {
            env: env.into(),
            algo: algo.into(),
            variant: "linear".into(),
            seed,
        };
        let cells = [
            cell("pocman", "trpo", 1),
            cell("pocman", "trpo", 2),
            cell("pocman", "trpo", 3),
            cell("pocman", "trpo", 5),
            cell("pocman", "trpo", 7),
            cell("pocman", "trpo", 8),
            cell("pocman-cnn", "trpo", 4),
        ];
        assert_eq!(
            group_cells(&cells),
            [
                "pocman  trpo/linear: seeds 1-3, 5, 7, 8",
                "pocman-cnn  trpo/linear: seed 4"
            ]
        );
        assert!(group_cells(&[]).is_empty());
    }

    #[test]
    fn the_time_left_goes_by_the_closest_finished_runs() {
        let cell = |env: &str, algo: &str, variant: &str, seed| Cell {
            env: env.into(),
            algo: algo.into(),
            variant: variant.into(),
            seed,
        };
        let status = SweepStatus {
            seconds_per_iteration: vec![
                (cell("pocman", "trpo", "linear", 1), 1.0),
                (cell("pocman", "trpo", "linear", 2), 3.0),
                (cell("pocman", "cops-cg", "linear", 1), 10.0),
            ],
            // 40 of 100 iterations done: 60 left at the cell's mean of 2 s.
            under_way: vec![(cell("pocman", "trpo", "linear", 3), 40)],
            to_run: vec![
                // Another baseline of trpo: trpo's mean on pocman, 2 s.
                cell("pocman", "trpo", "none", 1),
                // No trpo-ent runs: pocman's mean, (1 + 3 + 10) / 3 s.
                cell("pocman", "trpo-ent", "linear", 1),
                // Nothing finished on this env.
                cell("pocman-cnn", "trpo", "linear", 1),
            ],
            ..SweepStatus::default()
        };
        let e = status.estimate(|_| 100);
        assert_eq!((e.by_cell, e.by_algo, e.by_env, e.unknown), (1, 1, 1, 1));
        let expected = 60.0 * 2.0 + 100.0 * 2.0 + 100.0 * 14.0 / 3.0;
        assert!((e.run_seconds - expected).abs() < 1e-9, "{e:?}");
        assert_eq!(
            SweepStatus::default().estimate(|_| 100),
            Estimate::default()
        );
    }

    #[test]
    fn only_picks_the_cells_matching_every_key_named() {
        let e = Experiment::load("figure-3.7").unwrap();
        let cells = e.cells(5);
        let flags = [
            "env=pocman-cnn",
            "algo=cops-cg,trpo",
            "variant=linear",
            "seed=1",
        ];
        let only = CellFilter::parse(&flags.map(String::from), &cells).unwrap();
        let picked: Vec<String> = cells
            .iter()
            .filter(|c| only.matches(c))
            .map(Cell::dir_name)
            .collect();
        assert_eq!(
            picked,
            [
                "pocman-cnn__cops-cg_linear__s1",
                "pocman-cnn__trpo_linear__s1"
            ]
        );
        assert!(cells.iter().all(|c| CellFilter::default().matches(c)));
        for (flag, why) in [
            ("seed=6", "`6` is not in this sweep (it has: 1, 2, 3, 4, 5)"),
            ("variant=cubic", "`cubic` is not in this sweep"),
            ("colour=red", "unknown key `colour`"),
            ("cops-cg", "expected KEY=VALUE"),
        ] {
            let err = CellFilter::parse(&[flag.to_string()], &cells).unwrap_err();
            assert!(err.contains(why), "{flag}: {err}");
        }
    }

    #[test]
    fn results_are_named_after_the_experiment_and_its_settings() {
        let e = Experiment::load("table-3.1").unwrap();
        let o = SweepOptions::new("table-3.1", &e, SweepFlags::default());
        assert_eq!(o.results, PathBuf::from("results/table-3.1"));
        let short = SweepFlags {
            seeds: Some(3),
            iterations: Some(100),
            ..SweepFlags::default()
        };
        let o = SweepOptions::new("table-3.1", &e, short);
        assert_eq!(o.results, PathBuf::from("results/table-3.1-it100"));
        assert_eq!(o.work, PathBuf::from("results/table-3.1-it100/.work"));
        let elsewhere = SweepFlags {
            results: Some("/r".into()),
            ..SweepFlags::default()
        };
        let o = SweepOptions::new("x/y/tiny.toml", &e, elsewhere);
        assert_eq!(o.results, PathBuf::from("/r/tiny"));
        let other = SweepFlags {
            sets: vec!["sampling.steps_per_iteration=100".into()],
            ..SweepFlags::default()
        };
        let o = SweepOptions::new("tiny", &e, other);
        assert!(
            o.results.to_str().unwrap().starts_with("results/tiny-set"),
            "{o:?}"
        );
    }
}
