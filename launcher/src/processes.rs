//! The distributed mode: the learner and N actors as child processes, supervised.
//!
//! The launcher writes the run's resolved config, starts `learner --run-id R --config FILE`
//! and `actor --run-id R --actor-id i --config FILE` (or the user's `--actor-cmd`), restarts
//! an actor that dies (a bounded number of times, logged), and when the learner exits stops
//! the actors, removes the run's shared memory and returns the learner's exit status.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Restarts allowed per actor before it is left dead.
pub const MAX_RESTARTS_PER_ACTOR: u32 = 5;
const POLL: Duration = Duration::from_millis(200);
const ACTOR_EXIT_GRACE: Duration = Duration::from_secs(10);

/// The binary `name` next to the running launcher.
pub fn sibling_binary(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let path = exe.with_file_name(name);
    anyhow::ensure!(
        path.exists(),
        "cannot find the `{name}` binary next to {} (build the workspace: cargo build --release --workspace)",
        exe.display()
    );
    Ok(path)
}

/// A run id unique on this host: process id and time.
pub fn new_run_id() -> String {
    format!(
        "{}{}",
        std::process::id(),
        chrono::Local::now().format("%H%M%S%3f")
    )
}

struct ActorProcess {
    id: u32,
    child: Child,
    restarts: u32,
    finished: bool,
}

/// What a distributed run did.
#[derive(Clone, Debug)]
pub struct ProcessReport {
    pub learner: ExitStatus,
    pub actor_restarts: u32,
    pub actor_pids: Vec<u32>,
}

fn spawn_actor(
    cmd: &Path,
    run_id: &str,
    id: u32,
    config: &Path,
    dir: &Path,
) -> anyhow::Result<Child> {
    let log = File::create(dir.join(format!("actor-{id}.log")))?;
    Ok(Command::new(cmd)
        .args(["--run-id", run_id, "--actor-id", &id.to_string()])
        .arg("--config")
        .arg(config)
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()?)
}

/// Runs the learner and `actors` actor processes for the run in `dir` (which holds the
/// resolved `config.toml`). When `stop` turns true (Ctrl-C), every child is stopped.
pub fn run_processes(
    dir: &Path,
    run_id: &str,
    actors: usize,
    actor_cmd: Option<&Path>,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<ProcessReport> {
    let config = dir.join("config.toml");
    let actor_bin = match actor_cmd {
        Some(cmd) => cmd.to_path_buf(),
        None => sibling_binary("actor")?,
    };
    let learner_bin = sibling_binary("learner")?;
    let mut team: Vec<ActorProcess> = (0..actors as u32)
        .map(|id| {
            Ok(ActorProcess {
                id,
                child: spawn_actor(&actor_bin, run_id, id, &config, dir)?,
                restarts: 0,
                finished: false,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let mut pids: Vec<u32> = team.iter().map(|a| a.child.id()).collect();
    let learner_log = File::create(dir.join("learner.log"))?;
    let mut learner = Command::new(&learner_bin)
        .args(["--run-id", run_id])
        .arg("--config")
        .arg(&config)
        .arg("--run-dir")
        .arg(dir)
        .args(["--expect-actors", &actors.to_string()])
        .stdout(Stdio::inherit())
        .stderr(learner_log)
        .spawn()?;
    let mut restarts = 0;
    let learner_status = loop {
        if let Some(status) = learner.try_wait()? {
            break status;
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            let _ = learner.kill();
            break learner.wait()?;
        }
        for a in &mut team {
            if a.finished {
                continue;
            }
            if let Some(status) = a.child.try_wait()? {
                if status.success() {
                    a.finished = true;
                } else if a.restarts < MAX_RESTARTS_PER_ACTOR {
                    a.restarts += 1;
                    restarts += 1;
                    eprintln!(
                        "actor {} exited ({status}); restart {} of {MAX_RESTARTS_PER_ACTOR}",
                        a.id, a.restarts
                    );
                    a.child = spawn_actor(&actor_bin, run_id, a.id, &config, dir)?;
                    pids.push(a.child.id());
                } else {
                    eprintln!("actor {} exited ({status}) and has no restarts left", a.id);
                    a.finished = true;
                }
            }
        }
        std::thread::sleep(POLL);
    };
    // The learner told the actors to stop; give them a moment, then make sure.
    let stopped = stop.load(std::sync::atomic::Ordering::Relaxed);
    let deadline = Instant::now()
        + if stopped {
            Duration::ZERO
        } else {
            ACTOR_EXIT_GRACE
        };
    for a in &mut team {
        while a.child.try_wait()?.is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        if a.child.try_wait()?.is_none() {
            let _ = a.child.kill();
            let _ = a.child.wait();
        }
    }
    protocol::transport::iceoryx::remove_run_files(run_id);
    Ok(ProcessReport {
        learner: learner_status,
        actor_restarts: restarts,
        actor_pids: pids,
    })
}
