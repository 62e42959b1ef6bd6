//! Training one run from the command line: a new run (its config composed, its directory
//! and `launch.toml` written) or a resumed one (`--resume DIR`), in one process or as
//! supervised processes, with the run directory locked for as long as it runs.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use learner::Algo;
use learner::metrics::ProgressLine;
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, Overrides, RunConfig, compose};
use crate::error::{Result, Stopped};
use crate::processes::{ProcessOptions, run_processes};
use crate::run::{create_run_dir, default_run_dir, train_in_process_until};
use crate::ui::Reporter;

/// What the command line says about the run (the `launcher` flags without a subcommand).
#[derive(Clone, Debug, Default, clap::Args)]
pub struct LaunchArgs {
    /// Actor processes; 0 runs actors and the learner in this process [default: 0, or
    /// what the resumed run used].
    #[arg(long, allow_hyphen_values = true)]
    pub actors: Option<usize>,
    /// Environment id; picks `configs/<ID>.toml` unless --config is given (one of the two is
    /// needed): fvrs-5-5-full, fvrs-5-5-noise, fvrs-5-7-full, fvrs-5-7-noise, fvrs-7-8-full, fvrs-7-8-noise, rocksample-4-4, rocksample-5-5, rocksample-5-7, rocksample-7-8, rocksample-11-11, pocman.
    #[arg(long, value_name = "ID")]
    pub env: Option<String>,
    /// cops-cg, cops-gd, trpo, trpo-ent, tnpg, vpg, rwr, cem or cma-es.
    #[arg(long, value_parser = parse_algo)]
    pub algo: Option<Algo>,
    /// Iterations in all (with --resume: the run's new total) [default: the config's].
    // Hyphen values reach the parser, so `-5` is refused naming the flag.
    #[arg(long, allow_hyphen_values = true, value_parser = clap::value_parser!(u64).range(1..))]
    pub iterations: Option<u64>,
    /// The run's seed [default: the config's, 0 in the shipped ones].
    #[arg(long, allow_hyphen_values = true)]
    pub seed: Option<u64>,
    /// A config file to start from instead of the built-in one.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Overrides a config key, e.g. `--set algorithm.kl_bound=0.02` (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub sets: Vec<String>,
    /// A user's own actor binary, called with `--run-id ID --actor-id N --config FILE`.
    #[arg(long, value_name = "PATH")]
    pub actor_cmd: Option<PathBuf>,
    /// Where the run's files go (default `runs/<env>__<algo>__s<seed>__<time>`).
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Actor threads of the single-process mode [default: the number of cores].
    #[arg(long, value_name = "N", allow_hyphen_values = true, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub threads: Option<u64>,
    /// Lets actors on other hosts join (`launcher join`) through a gateway listening here,
    /// e.g. tcp/0.0.0.0:7447; the run's token goes to RUN_DIR/token and the terminal.
    /// `--actors 0` then means no local actors.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Option<String>,
    /// Continues the run in DIR from its newest checkpoint, with its own config.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["env", "algo", "seed", "config", "sets", "run_dir"])]
    pub resume: Option<PathBuf>,
}

fn parse_algo(s: &str) -> std::result::Result<Algo, String> {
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
    /// Where the gateway for other hosts listens (`--listen`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    listen: Option<String>,
}

const LAUNCH_FILE: &str = "launch.toml";

/// Holds an exclusive `flock` on `DIR/.lock` for as long as the file stays open (the kernel
/// drops it when the process dies), waiting for another holder with a message.
fn lock_run_dir(dir: &Path) -> Result<std::fs::File> {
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
            crate::fail!("cannot lock {}", dir.join(".lock").display());
        }
    }
    Ok(file)
}

/// The last line of `path` that says something, for an error message.
pub(crate) fn last_line(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .map(str::to_string)
}

/// `--actor-cmd` must name an executable file: found out before anything is created, not as
/// an OS error from the first spawn.
pub(crate) fn check_actor_cmd(cmd: &Path) -> std::result::Result<(), ConfigError> {
    use std::os::unix::fs::PermissionsExt;
    let why = match std::fs::metadata(cmd) {
        Err(e) => e.to_string(),
        Ok(m) if !m.is_file() => "not a file".into(),
        Ok(m) if m.permissions().mode() & 0o111 == 0 => "not executable".into(),
        Ok(_) => return Ok(()),
    };
    Err(ConfigError(format!("--actor-cmd {}: {why}", cmd.display())))
}

/// The actor command a run in `dir` was launched with (`launch.toml`), if any.
pub fn recorded_actor_cmd(dir: &Path) -> Option<PathBuf> {
    let text = std::fs::read_to_string(dir.join(LAUNCH_FILE)).ok()?;
    toml::from_str::<Launch>(&text).ok()?.actor_cmd
}

/// A run ready to start: its config, directory and launch settings, and whether it resumes.
struct Prepared {
    config: RunConfig,
    dir: PathBuf,
    launch: Launch,
    resume: bool,
}

/// `--resume DIR`: the run's own config (with `--iterations` as its new total) and
/// `launch.toml` (with `--actors` and `--actor-cmd` over it).
fn prepare_resume(cli: &LaunchArgs, dir: &Path) -> Result<Prepared> {
    if let Some(listen) = &cli.listen {
        check_endpoint("--listen", listen)?;
    }
    let path = dir.join("config.toml");
    if !dir.is_dir() {
        return Err(ConfigError(format!("--resume {}: no such directory", dir.display())).into());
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
        listen: cli.listen.clone().or(launch.listen),
    };
    if let Some(cmd) = &launch.actor_cmd {
        check_actor_cmd(cmd)?;
    }
    Ok(Prepared {
        config,
        dir: dir.to_path_buf(),
        launch,
        resume: true,
    })
}

/// A new run: its config composed from the flags, its directory created with the resolved
/// `config.toml` and `launch.toml`.
fn prepare_new(cli: &LaunchArgs) -> Result<Prepared> {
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
    if let Some(listen) = &cli.listen {
        check_endpoint("--listen", listen)?;
    }
    let config = compose(&overrides)?;
    let dir = cli
        .run_dir
        .clone()
        .unwrap_or_else(|| default_run_dir(&config));
    create_run_dir(&dir, &config)?;
    let actors = cli.actors.unwrap_or(0);
    let launch = Launch {
        // A custom actor always runs as a process.
        actors: if cli.actor_cmd.is_some() {
            actors.max(1)
        } else {
            actors
        },
        actor_cmd: cli
            .actor_cmd
            .as_ref()
            .map(|p| std::path::absolute(p).unwrap_or_else(|_| p.clone())),
        run_id: (actors > 0 || cli.actor_cmd.is_some() || cli.listen.is_some())
            .then(crate::processes::new_run_id),
        listen: cli.listen.clone(),
    };
    let path = dir.join(LAUNCH_FILE);
    std::fs::write(&path, toml::to_string(&launch)?)
        .map_err(|e| crate::Error::failed(format!("{}: {e}", path.display())))?;
    Ok(Prepared {
        config,
        dir,
        launch,
        resume: false,
    })
}

/// Trains the run `cli` describes, new or resumed, in one process or as processes.
pub fn launch(cli: &LaunchArgs, stop: &AtomicBool) -> Result<()> {
    let run = match &cli.resume {
        Some(dir) => prepare_resume(cli, dir)?,
        None => prepare_new(cli)?,
    };
    // One process per run directory: a run resumed while an old learner of it is still
    // writing its last checkpoint (a sweep killed and restarted at once) would interleave.
    let _lock = lock_run_dir(&run.dir)?;
    let config = &run.config;
    protocol::say!(
        "run {}  env {}  algo {}  seed {}  iterations {}{}",
        run.dir.display(),
        config.env.id,
        config.algorithm.algo.name(),
        config.run.seed,
        config.run.iterations,
        if run.resume { "  (resumed)" } else { "" }
    );
    let done = if run.resume {
        learner::checkpoint::CheckpointDir::new(&run.dir, config.checkpoint.keep)
            .iterations()
            .ok()
            .and_then(|all| all.last().copied())
            .unwrap_or(0)
    } else {
        0
    };
    let reporter = Reporter::new(config.run.iterations, done);
    if run.launch.actors > 0 || run.launch.actor_cmd.is_some() || run.launch.listen.is_some() {
        as_processes(&run, &reporter, stop)
    } else {
        in_process(&run, cli.threads, &reporter, stop)
    }
}

fn resume_hint(dir: &Path) -> String {
    format!("resume with: launcher --resume {}", dir.display())
}

/// The learner and the actors as supervised child processes.
fn as_processes(run: &Prepared, reporter: &Reporter, stop: &AtomicBool) -> Result<()> {
    let (dir, launch) = (&run.dir, &run.launch);
    let run_id = launch
        .run_id
        .clone()
        .unwrap_or_else(crate::processes::new_run_id);
    // Listening, the run may have no local actors at all.
    let actors = if launch.listen.is_some() {
        launch.actors
    } else {
        launch.actors.max(1)
    };
    protocol::say!("run id {run_id}: learner and {actors} actor processes");
    if let Some(listen) = &launch.listen {
        invite(dir, &run_id, listen)?;
    }
    let options = ProcessOptions {
        run_id: &run_id,
        actors,
        listen: launch.listen.as_deref(),
        actor_cmd: launch.actor_cmd.as_deref(),
        iterations: run.config.run.iterations,
        resume: run.resume,
        restarts: crate::processes::RestartPolicy::default(),
    };
    let report = run_processes(dir, &options, stop, |r| match r {
        crate::processes::Report::Progress(p) => reporter.report(p),
        crate::processes::Report::Line(line) => reporter.line(line, false),
        crate::processes::Report::Notice(line) => reporter.line(line, true),
    })?;
    reporter.finish();
    if stop.load(Ordering::Relaxed) {
        return Err(stopped_run(dir, &resume_hint(dir)));
    }
    if !report.learner.success() {
        let why = last_line(&dir.join("learner.log"))
            .map(|l| format!(": {l}"))
            .unwrap_or_default();
        // The learner's "aborted" code: the same slot would fail again after a resume.
        if report.learner.code() == Some(3) {
            crate::fail!("the run aborted{why}");
        }
        crate::fail!(
            "the learner exited ({}){why}; the actors are stopped and the run's shared memory removed; {}",
            report.learner,
            resume_hint(dir)
        );
    }
    protocol::say!(
        "metrics in {} (actor processes {:?}, restarts {})",
        dir.join("metrics.csv").display(),
        report.actor_pids,
        report.actor_restarts
    );
    Ok(())
}

/// `--listen` must be `tcp/HOST:PORT` (the only transport the gateway is built with): found
/// out before anything starts.
pub fn check_endpoint(flag: &str, endpoint: &str) -> std::result::Result<(), ConfigError> {
    protocol::cli::check_tcp_endpoint(flag, endpoint).map_err(ConfigError)
}

/// Makes (or keeps, on a resume) the run's token and tells the user how other hosts join.
/// The token goes to the terminal and an owner-only file, never to a log.
fn invite(dir: &Path, run_id: &str, listen: &str) -> Result<()> {
    let path = dir.join(crate::processes::TOKEN_FILE);
    let token = match protocol::token::read_token(&path) {
        Ok(token) => token,
        Err(_) => {
            let token = protocol::token::new_token().map_err(crate::Error::failed)?;
            protocol::token::write_private(&path, &format!("{token}\n"))
                .map_err(crate::Error::failed)?;
            token
        }
    };
    protocol::say!(
        "listening for other hosts on {listen}; run token {token} (also in {})",
        path.display()
    );
    let launcher = std::env::current_exe()
        .map_or_else(|_| "launcher".to_string(), |p| p.display().to_string());
    protocol::say!(
        "{}",
        join_line(listen, run_id, &token, &launcher, &host_addresses())
    );
    Ok(())
}

/// What another host runs to join: the address listened on, or for a wildcard (`0.0.0.0`)
/// the first of this host's addresses `addresses` (the others named), and this launcher.
pub fn join_line(
    listen: &str,
    run_id: &str,
    token: &str,
    launcher: &str,
    addresses: &[String],
) -> String {
    let spec = listen.strip_prefix("tcp/").unwrap_or(listen);
    let (host, port) = spec.rsplit_once(':').unwrap_or((spec, "7447"));
    let wildcard = matches!(host, "0.0.0.0" | "[::]" | "::");
    let (host, also) = match (wildcard, addresses) {
        (false, _) => (host.to_string(), String::new()),
        (true, []) => (
            "THIS_HOST".to_string(),
            " (THIS_HOST: an address of this host the others reach)".to_string(),
        ),
        (true, [one]) => (one.clone(), String::new()),
        (true, [first, rest @ ..]) => (
            first.clone(),
            format!(" (or this host's {})", rest.join(", ")),
        ),
    };
    format!(
        "  join with, on another host: COPS_RUN_TOKEN={token} {launcher} join --connect tcp/{host}:{port} --run-id {run_id} --actors N{also}"
    )
}

/// This host's IPv4 addresses other hosts may reach (loopback left out), sorted.
fn host_addresses() -> Vec<String> {
    let mut out = Vec::new();
    let mut list: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs(3) fills `list` with a linked list that we only read, each node's
    // address checked for null and for its family before it is cast, and free once.
    unsafe {
        if libc::getifaddrs(&mut list) != 0 {
            return out;
        }
        let mut node = list;
        while !node.is_null() {
            let ifa = &*node;
            if !ifa.ifa_addr.is_null() && i32::from((*ifa.ifa_addr).sa_family) == libc::AF_INET {
                let sin = &*(ifa.ifa_addr as *const libc::sockaddr_in);
                let ip = std::net::Ipv4Addr::from(u32::from_be(sin.sin_addr.s_addr));
                if !ip.is_loopback() {
                    out.push(ip.to_string());
                }
            }
            node = ifa.ifa_next;
        }
        libc::freeifaddrs(list);
    }
    out.sort();
    out.dedup();
    out
}

/// Actor threads and the learner in this process (`--actors 0`).
fn in_process(
    run: &Prepared,
    threads: Option<u64>,
    reporter: &Reporter,
    stop: &AtomicBool,
) -> Result<()> {
    let threads = threads.map_or_else(
        || std::thread::available_parallelism().map_or(2, |n| n.get()),
        |n| n as usize,
    );
    let iterations = run.config.run.iterations;
    train_in_process_until(&run.config, &run.dir, threads, run.resume, stop, |m, d| {
        reporter.report(&ProgressLine::new(m, d, iterations))
    })?;
    reporter.finish();
    protocol::say!("metrics in {}", run.dir.join("metrics.csv").display());
    if stop.load(Ordering::Relaxed) {
        return Err(stopped_run(&run.dir, &resume_hint(&run.dir)));
    }
    Ok(())
}

/// The error of a stopped run in `dir`, after printing how to resume it if there is
/// anything to resume.
fn stopped_run(dir: &std::path::Path, resume_hint: &str) -> crate::Error {
    // Rows of metrics.csv after its header: the iterations completed.
    let done = std::fs::read_to_string(dir.join("metrics.csv"))
        .map_or(0, |m| m.lines().count().saturating_sub(1) as u64);
    if done > 0 {
        protocol::say!("{resume_hint}");
    }
    Stopped { done: Some(done) }.into()
}

#[cfg(test)]
mod join_line_tests {
    use super::join_line;

    #[test]
    fn the_join_line_names_the_address_listened_on_or_this_hosts_for_a_wildcard() {
        let line = |listen, addrs: &[&str]| {
            let addrs: Vec<String> = addrs.iter().map(|a| a.to_string()).collect();
            join_line(listen, "R1", "T", "/opt/cops/launcher", &addrs)
        };
        let concrete = line("tcp/10.1.2.3:7447", &["192.168.0.9"]);
        assert!(
            concrete.contains("/opt/cops/launcher join --connect tcp/10.1.2.3:7447 --run-id R1")
                && concrete.starts_with("  join with, on another host: COPS_RUN_TOKEN=T "),
            "{concrete}"
        );
        let wild = line("tcp/0.0.0.0:9000", &["10.0.0.5", "172.17.0.1"]);
        assert!(
            wild.contains("--connect tcp/10.0.0.5:9000")
                && wild.ends_with("(or this host's 172.17.0.1)"),
            "{wild}"
        );
        assert!(line("tcp/0.0.0.0:9000", &[]).contains("tcp/THIS_HOST:9000"));
        assert!(!line("tcp/0.0.0.0:9000", &["10.0.0.5"]).contains("THIS_HOST"));
    }
}
