//! `launcher join`: this host's actors for a run whose learner is on another host.
//!
//! It starts `gateway join` (which connects to the learner's gateway, presents the run
//! token, and gets this host's actor ids and the run's config), then the actors, and
//! supervises them as a local run does: a dead actor is restarted; when the gateway dies the
//! actors stop (its node stands in for the learner), and so does this command, non-zero.
//! When the run ends the actors are told so and leave; then the gateway is stopped.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::error::{Result, Stopped};
use crate::processes::{Report, RestartPolicy, Team, sibling_binary};

/// `launcher join`'s flags.
#[derive(Clone, Debug, clap::Args)]
pub struct JoinArgs {
    /// The learner's gateway, as its launcher printed it: tcp/HOST:PORT.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: String,
    /// The run's id, as its launcher printed it.
    #[arg(long, value_name = "ID")]
    pub run_id: String,
    /// Actor processes on this host.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub actors: u32,
    /// A file holding the run's token [default: the token in $COPS_RUN_TOKEN].
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// A user's own actor binary, called with `--run-id ID --actor-id N --config FILE`.
    #[arg(long, value_name = "PATH")]
    pub actor_cmd: Option<PathBuf>,
    /// Where this host's logs and the run's config go [default: runs/join__<run id>__<time>].
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// The iceoryx2 run id on this host [default: --run-id]. Only for two "hosts" sharing
    /// one machine's shared memory (tests without a mount namespace).
    #[arg(long, value_name = "ID", hide = true)]
    pub local_id: Option<String>,
}

/// How long the gateway may take to connect and join.
const JOIN_TIMEOUT: Duration = Duration::from_secs(30);
const POLL: Duration = Duration::from_millis(200);

/// Runs this host's share of the run until the run ends (Ok), the learner's host is gone
/// or refuses this one (an error), or Ctrl-C.
pub fn join(args: &JoinArgs, stop: &AtomicBool) -> Result<()> {
    crate::launch::check_endpoint("--connect", &args.connect)?;
    let plain = |id: &str| {
        !id.is_empty()
            && id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    };
    if !plain(&args.run_id) {
        return Err(crate::config::ConfigError(format!(
            "--run-id `{}`: expected letters, digits, `_` or `-`",
            args.run_id
        ))
        .into());
    }
    if args.token_file.is_none() && std::env::var_os("COPS_RUN_TOKEN").is_none() {
        return Err(crate::config::ConfigError(
            "no run token: give --token-file FILE or set COPS_RUN_TOKEN".into(),
        )
        .into());
    }
    let local_id = args.local_id.clone().unwrap_or_else(|| args.run_id.clone());
    // On the learner's own host the run's shared memory is already here: a gateway would
    // collide with the learner's services, and its actors would reach the learner directly.
    if protocol::transport::iceoryx::live_nodes_of(&local_id)
        .iter()
        .any(|n| n == "learner")
    {
        return Err(crate::config::ConfigError(format!(
            "run {} has its learner on this host: `launcher join` is for other hosts; here, add actors with `actor --run-id {} --actor-id N --config RUN_DIR/config.toml` (N above the launcher's), or start the run with more `--actors`",
            args.run_id, local_id
        ))
        .into());
    }
    let dir = args.run_dir.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!(
            "join__{}__{}",
            args.run_id,
            chrono::Local::now().format("%Y%m%d-%H%M%S")
        ))
    });
    std::fs::create_dir_all(&dir)
        .map_err(|e| crate::Error::failed(format!("{}: {e}", dir.display())))?;
    let actor_bin = match &args.actor_cmd {
        Some(cmd) => cmd.clone(),
        None => sibling_binary("actor")?,
    };
    let mut command = Command::new(sibling_binary("gateway")?);
    command
        .arg("join")
        .args(["--run-id", &args.run_id, "--connect", &args.connect])
        .args([
            "--actors",
            &args.actors.to_string(),
            "--local-id",
            &local_id,
        ])
        .arg("--config-out")
        .arg(dir.join("config.toml"));
    if let Some(file) = &args.token_file {
        command.arg("--token-file").arg(file);
    }
    let log = dir.join("gateway.log");
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log)?;
    let mut gateway = command.stdout(Stdio::piped()).stderr(file).spawn()?;
    let first = match wait_joined(&mut gateway, stop)? {
        Some(first) => first,
        None => {
            let _ = gateway.kill();
            let _ = gateway.wait();
            let why = last_line(&log).unwrap_or_else(|| "it exited".into());
            crate::fail!("could not join run {}: {why}", args.run_id);
        }
    };
    let ids = first..first + args.actors;
    protocol::say!(
        "joined run {} at {}: actors {}..{} on this host (logs in {})",
        args.run_id,
        args.connect,
        ids.start,
        ids.end - 1,
        dir.display()
    );
    let mut team = Team::start(actor_bin, &dir, &local_id, ids, RestartPolicy::default())?;
    let mut notice = |r: Report<'_>| {
        if let Report::Notice(line) | Report::Line(line) = r {
            protocol::tell!("{line}");
        }
    };
    let outcome = loop {
        std::thread::sleep(POLL);
        if stop.load(Ordering::Relaxed) {
            break Err(Stopped { done: None }.into());
        }
        if let Some(status) = gateway.try_wait()? {
            let why = last_line(&log).unwrap_or_else(|| status.to_string());
            break Err(crate::Error::failed(format!(
                "this host's gateway exited ({status}): {why}"
            )));
        }
        team.tend(Instant::now(), &mut notice)?;
        if let Some(failed) = team.all_gone() {
            break if failed.is_empty() {
                Ok(())
            } else {
                Err(crate::Error::failed(failed.join("; ")))
            };
        }
    };
    team.finish(if outcome.is_ok() {
        Duration::from_secs(10)
    } else {
        Duration::ZERO
    })?;
    // SAFETY: kill(2) on the child we spawned and have not reaped.
    unsafe {
        libc::kill(gateway.id() as libc::pid_t, libc::SIGTERM);
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    while gateway.try_wait()?.is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = gateway.kill();
    let _ = gateway.wait();
    protocol::transport::iceoryx::remove_run_files(&local_id);
    if outcome.is_ok() {
        protocol::say!("run {} is over for this host", args.run_id);
    }
    outcome
}

/// The gateway's `{"first_actor_id":N}` line, or `None` once it exited or took too long.
fn wait_joined(gateway: &mut std::process::Child, stop: &AtomicBool) -> Result<Option<u32>> {
    let stdout = gateway.stdout.take().expect("stdout is piped");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(|l| l.ok()) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + JOIN_TIMEOUT;
    while Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
        match rx.recv_timeout(POLL) {
            Ok(line) => {
                #[derive(serde::Deserialize)]
                struct Joined {
                    first_actor_id: u32,
                }
                if let Ok(j) = serde_json::from_str::<Joined>(&line) {
                    return Ok(Some(j.first_actor_id));
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                // Its stdout closed: it exited, or is about to.
                let _ = gateway.wait();
                return Ok(None);
            }
        }
        if gateway.try_wait()?.is_some() {
            return Ok(None);
        }
    }
    Ok(None)
}

fn last_line(path: &std::path::Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .map(|l| l.trim_start_matches("error: ").to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(connect: &str, run_id: &str) -> JoinArgs {
        JoinArgs {
            connect: connect.into(),
            run_id: run_id.into(),
            actors: 1,
            token_file: Some(PathBuf::from("/nonexistent/token")),
            actor_cmd: None,
            run_dir: Some(std::env::temp_dir().join("cops-join-never-made")),
            local_id: None,
        }
    }

    #[test]
    fn bad_join_flags_are_one_line_errors_before_anything_starts() {
        let stop = AtomicBool::new(false);
        for (a, flag) in [
            (args("0.0.0.0:7447", "r1"), "--connect"),
            (args("tcp/host", "r1"), "--connect"),
            (args("tcp/h:7447", "r/1"), "--run-id"),
        ] {
            let e = join(&a, &stop).unwrap_err();
            assert_eq!(e.exit_code(), 2, "{e}");
            assert!(e.to_string().starts_with(flag), "{e}");
        }
        assert!(!std::env::temp_dir().join("cops-join-never-made").exists());
        assert!(crate::launch::check_endpoint("--listen", "tcp/0.0.0.0:7447").is_ok());
    }
}
