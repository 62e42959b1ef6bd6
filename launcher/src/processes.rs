//! The distributed mode: the learner and N actors as child processes, supervised.
//!
//! The launcher writes the run's resolved config, starts `learner --run-id R --config FILE`
//! and `actor --run-id R --actor-id i --config FILE` (or the user's `--actor-cmd`), restarts
//! an actor that dies (with backoff; an actor that had sent a slot since its last start is
//! restarted however often, one that had not is given up after
//! [`RestartPolicy::max_fruitless`] such starts in a row), fails the run when no actor is
//! left (quoting the last line the actor wrote), and when the
//! learner exits stops the actors, removes the run's shared memory and returns the learner's
//! exit status.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use learner::metrics::ProgressLine;

/// When a dead process is started again. Actors are judged by progress: one killed after it
/// had sent a slot is restarted however often (a chaos run, a machine's OOM killer), one
/// that cannot work (a broken env, a bad command) is given up after `max_fruitless` starts
/// in a row that sent nothing. A helper without slots (a gateway) is judged by rate.
#[derive(Clone, Copy, Debug)]
pub struct RestartPolicy {
    /// Restarts of a helper allowed within `window`; one more and it is left dead.
    pub max_in_window: usize,
    pub window: Duration,
    /// Restarts of an actor in a row after which it had sent no slot; one more death
    /// without a slot and it is left dead.
    pub max_fruitless: usize,
    /// The wait before the first restart in a window, doubled for each further one.
    pub first_backoff: Duration,
    pub max_backoff: Duration,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        Self {
            max_in_window: 5,
            window: Duration::from_secs(60),
            max_fruitless: 2,
            first_backoff: Duration::from_millis(100),
            max_backoff: Duration::from_secs(5),
        }
    }
}

impl RestartPolicy {
    /// After a death at `now` with the earlier restarts `recent` (times, oldest first):
    /// the wait before the restart, or `None` when the actor has used up its window.
    /// Restarts older than the window are forgotten.
    pub fn next(
        &self,
        recent: &mut std::collections::VecDeque<Instant>,
        now: Instant,
    ) -> Option<Duration> {
        while recent
            .front()
            .is_some_and(|&t| now.duration_since(t) > self.window)
        {
            recent.pop_front();
        }
        if recent.len() >= self.max_in_window {
            return None;
        }
        Some(self.backoff(recent.len()))
    }

    /// The wait before a restart that follows `earlier` ones.
    fn backoff(&self, earlier: usize) -> Duration {
        let doubled = self.first_backoff.saturating_mul(1 << earlier.min(20));
        doubled.min(self.max_backoff)
    }

    /// After an actor's death that ended `fruitless` starts in a row without a slot (this
    /// one included; 0 when it had sent one): the wait before its restart, or `None` when
    /// it is given up.
    pub fn next_actor(&self, fruitless: usize) -> Option<Duration> {
        if fruitless > self.max_fruitless {
            return None;
        }
        Some(self.backoff(fruitless.saturating_sub(1)))
    }
}

/// What an actor's log says of its latest start: whether it sent a slot
/// (`actor::serve::FIRST_SLOT_LINE`), and the last line it wrote.
fn latest_start(log: &Path) -> (bool, Option<String>) {
    let Ok(text) = std::fs::read_to_string(log) else {
        return (false, None);
    };
    let start = text.rfind("\n--- ").map_or(0, |i| i + 1);
    let lines: Vec<&str> = text[start..]
        .lines()
        .skip(1)
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let worked = lines.contains(&actor::serve::FIRST_SLOT_LINE);
    (worked, lines.last().map(|l| l.to_string()))
}

/// How long the learner may run on once every actor has exited cleanly (it tells them to
/// stop at its end, then exits itself): longer, and the actors went on their own.
const ALL_ACTORS_GONE_GRACE: Duration = Duration::from_secs(15);
const POLL: Duration = Duration::from_millis(200);
const ACTOR_EXIT_GRACE: Duration = Duration::from_secs(10);
/// How long a learner asked to stop may take for its last update and checkpoint.
const LEARNER_STOP_GRACE: Duration = Duration::from_secs(60);

/// The binary `name` next to the running launcher.
pub fn sibling_binary(name: &str) -> crate::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let path = exe.with_file_name(name);
    crate::ensure!(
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
    /// Starts in a row that ended without sending a slot.
    fruitless: usize,
    /// A restart waiting out its backoff.
    restart_at: Option<Instant>,
    finished: bool,
    /// Why it was left dead, when it was.
    gave_up: Option<String>,
}

/// What a distributed run did.
#[derive(Clone, Debug)]
pub struct ProcessReport {
    pub learner: ExitStatus,
    pub actor_restarts: u32,
    pub actor_pids: Vec<u32>,
}

/// Opens a process's log for appending (a restart or a resume must not wipe the evidence of
/// what came before) and marks where this start begins.
fn open_log(path: &Path, what: &str) -> crate::Result<File> {
    use std::io::Write;
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| crate::Error::failed(format!("{}: {e}", path.display())))?;
    writeln!(
        log,
        "--- {what} started {} ---",
        chrono::Utc::now().format("%Y-%m-%dT%H:%M:%SZ")
    )?;
    Ok(log)
}

/// Appends `line` to a process's log, marked as the launcher's (best effort: the log is
/// evidence, not a place a failure may hide).
fn note_in_log(path: &Path, line: &str) {
    use std::io::Write;
    if let Ok(mut log) = std::fs::OpenOptions::new().append(true).open(path) {
        let _ = writeln!(log, "--- launcher: {line} ---");
    }
}

/// Removes a metrics file that holds no iteration (its header alone): a run that failed
/// before its first iteration leaves no empty table to be mistaken for a result.
fn remove_if_headers_only(metrics: &Path) {
    if std::fs::read_to_string(metrics).is_ok_and(|t| t.lines().count() <= 1) {
        let _ = std::fs::remove_file(metrics);
    }
}

/// Makes `command`'s child get SIGTERM when the launcher dies, however it dies (a `kill -9`
/// leaves no chance to clean up otherwise): the learner then checkpoints and removes the
/// run's shared memory, and no actor outlives the run. Linux's parent-death signal fires
/// when the spawning thread ends, so children are spawned from the supervising thread,
/// which outlives them.
pub(crate) fn die_with_launcher(command: &mut Command) -> &mut Command {
    use std::os::unix::process::CommandExt;
    // SAFETY: the closure runs in the child between fork and exec and calls only
    // async-signal-safe functions (getpid, getppid, prctl, kill).
    let parent = unsafe { libc::getpid() };
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher died before the signal was armed.
            if libc::getppid() != parent {
                libc::kill(libc::getpid(), libc::SIGTERM);
            }
            Ok(())
        })
    }
}

fn spawn_actor(
    cmd: &Path,
    run_id: &str,
    id: u32,
    config: &Path,
    dir: &Path,
) -> crate::Result<Child> {
    let log = open_log(&dir.join(format!("actor-{id}.log")), &format!("actor {id}"))?;
    Ok(die_with_launcher(&mut Command::new(cmd))
        .args(["--run-id", run_id, "--actor-id", &id.to_string()])
        .arg("--config")
        .arg(config)
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()?)
}

/// How to run the processes of one run.
pub struct ProcessOptions<'a> {
    pub run_id: &'a str,
    pub actors: usize,
    /// The user's own actor binary instead of the built-in `actor`.
    pub actor_cmd: Option<&'a Path>,
    pub iterations: u64,
    /// The learner continues from the newest checkpoint in the run directory.
    pub resume: bool,
    /// When a dead actor is started again.
    pub restarts: RestartPolicy,
    /// Other hosts' actors join through a gateway listening here (`tcp/ADDRESS:PORT`); the
    /// run's token is `DIR/token`.
    pub listen: Option<&'a str>,
}

/// The gateway that serves run `run_id` to other hosts on `listen`; remote actor ids start
/// above the `local_actors`.
fn gateway_command(
    dir: &Path,
    run_id: &str,
    listen: &str,
    local_actors: usize,
) -> crate::Result<Command> {
    let mut command = Command::new(sibling_binary("gateway")?);
    command
        .arg("serve")
        .args(["--run-id", run_id, "--listen", listen])
        .arg("--token-file")
        .arg(dir.join(TOKEN_FILE))
        .arg("--config")
        .arg(dir.join("config.toml"))
        .args(["--first-remote-id", &local_actors.to_string()]);
    Ok(command)
}

/// The run token's file in a run directory (owner-only; never logged).
pub const TOKEN_FILE: &str = "token";

/// A helper process (a gateway) that is restarted when it dies, by the same policy as an
/// actor.
pub(crate) struct Supervised {
    command: Command,
    log: PathBuf,
    what: &'static str,
    policy: RestartPolicy,
    pub(crate) child: Child,
    recent: std::collections::VecDeque<Instant>,
    restart_at: Option<Instant>,
    gave_up: bool,
}

impl Supervised {
    pub(crate) fn start(
        mut command: Command,
        log: PathBuf,
        what: &'static str,
        policy: RestartPolicy,
    ) -> crate::Result<Self> {
        let child = Self::spawn(&mut command, &log, what)?;
        Ok(Self {
            command,
            log,
            what,
            policy,
            child,
            recent: std::collections::VecDeque::new(),
            restart_at: None,
            gave_up: false,
        })
    }

    fn spawn(command: &mut Command, log: &Path, what: &str) -> crate::Result<Child> {
        let file = open_log(log, what)?;
        Ok(die_with_launcher(command)
            .stdout(file.try_clone()?)
            .stderr(file)
            .spawn()?)
    }

    /// Restarts it when it died and its backoff is over.
    fn tend(&mut self, now: Instant, on_report: &mut dyn FnMut(Report<'_>)) -> crate::Result<()> {
        if self.gave_up {
            return Ok(());
        }
        if let Some(at) = self.restart_at {
            if now >= at {
                self.restart_at = None;
                self.recent.push_back(now);
                self.child = Self::spawn(&mut self.command, &self.log, self.what)?;
            }
            return Ok(());
        }
        let Some(status) = self.child.try_wait()? else {
            return Ok(());
        };
        match self.policy.next(&mut self.recent, now) {
            Some(wait) => {
                on_report(Report::Notice(&format!(
                    "the {} exited ({status}); restarting it in {:.1} s (see {})",
                    self.what,
                    wait.as_secs_f64(),
                    self.log.display()
                )));
                self.restart_at = Some(now + wait);
            }
            None => {
                on_report(Report::Notice(&format!(
                    "the {} exited ({status}) {} times within {} s; it is not restarted again (see {})",
                    self.what,
                    self.policy.max_in_window + 1,
                    self.policy.window.as_secs(),
                    self.log.display()
                )));
                self.gave_up = true;
            }
        }
        Ok(())
    }

    /// SIGTERM, a moment to leave, then SIGKILL.
    pub(crate) fn stop(&mut self) -> crate::Result<()> {
        if self.child.try_wait()?.is_none() {
            terminate(&self.child);
            let deadline = Instant::now() + Duration::from_secs(5);
            while self.child.try_wait()?.is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        Ok(())
    }
}

/// Sends SIGTERM: the learner writes its final checkpoint and exits.
fn terminate(child: &Child) {
    // SAFETY: kill(2) with a pid we spawned and have not reaped; no memory is touched.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
}

/// What a run of processes has to say while it runs.
pub enum Report<'a> {
    /// The learner finished an iteration.
    Progress(&'a ProgressLine),
    /// A line the learner printed.
    Line(&'a str),
    /// What the supervision did (an actor restarted, or given up): for stderr.
    Notice(&'a str),
}

/// Runs the learner and the actor processes for the run in `dir` (which holds the resolved
/// `config.toml`), calling `on_report` for every iteration the learner reports and every
/// line it or the supervision has for the user (so that a progress bar can keep them apart). When
/// `stop` turns true (Ctrl-C) the learner is asked to stop (it checkpoints), then the
/// actors are stopped.
pub fn run_processes(
    dir: &Path,
    options: &ProcessOptions<'_>,
    stop: &std::sync::atomic::AtomicBool,
    mut on_report: impl FnMut(Report<'_>),
) -> crate::Result<ProcessReport> {
    let actor_bin = match options.actor_cmd {
        Some(cmd) => cmd.to_path_buf(),
        None => sibling_binary("actor")?,
    };
    // Both binaries are found before anything starts.
    let learner_bin = sibling_binary("learner")?;
    let mut gateway = match options.listen {
        Some(listen) => Some(Supervised::start(
            gateway_command(dir, options.run_id, listen, options.actors)?,
            dir.join("gateway.log"),
            "gateway",
            options.restarts,
        )?),
        None => None,
    };
    let mut team = Team::start(
        actor_bin,
        dir,
        options.run_id,
        0..options.actors as u32,
        options.restarts,
    )?;
    let mut learner = spawn_learner(&learner_bin, dir, options)?;
    // The learner's stdout: progress objects for the caller, anything else passed through.
    let (lines_tx, lines) = std::sync::mpsc::channel::<String>();
    let stdout = learner.stdout.take().expect("stdout is piped");
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if lines_tx.send(line).is_err() {
                break;
            }
        }
    });
    let handle = |line: String, on_report: &mut dyn FnMut(Report<'_>)| match serde_json::from_str::<
        ProgressLine,
    >(&line)
    {
        Ok(progress) => on_report(Report::Progress(&progress)),
        Err(_) => on_report(Report::Line(&line)),
    };
    let mut asked_to_stop: Option<Instant> = None;
    let mut all_gone_since: Option<Instant> = None;
    let learner_status = loop {
        // Blocks for the next line or one supervision tick, whichever comes first.
        match lines.recv_timeout(POLL) {
            Ok(line) => handle(line, &mut on_report),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => std::thread::sleep(POLL),
        }
        if let Some(status) = learner.try_wait()? {
            break status;
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            match asked_to_stop {
                None => {
                    terminate(&learner);
                    asked_to_stop = Some(Instant::now());
                }
                Some(since) if since.elapsed() > LEARNER_STOP_GRACE => {
                    let _ = learner.kill();
                    break learner.wait()?;
                }
                Some(_) => {}
            }
            continue;
        }
        let now = Instant::now();
        team.tend(now, &mut on_report)?;
        if let Some(g) = &mut gateway {
            g.tend(now, &mut on_report)?;
        }
        // No actor left: the learner would wait for work that never comes (unless other
        // hosts may still join).
        if let Some(failed) = team.all_gone().filter(|_| options.listen.is_none()) {
            let since = *all_gone_since.get_or_insert(now);
            if !failed.is_empty() || since.elapsed() > ALL_ACTORS_GONE_GRACE {
                let reason = if failed.is_empty() {
                    format!(
                        "every actor exited on its own while the learner still waited for work (see {})",
                        dir.join("actor-0.log").display()
                    )
                } else {
                    failed.join("; ")
                };
                // The learner's own log would say only "stopped by a signal".
                note_in_log(
                    &dir.join("learner.log"),
                    &format!("stopping the learner: no actor is left: {reason}"),
                );
                stop_learner(&mut learner)?;
                protocol::transport::iceoryx::remove_run_files(options.run_id);
                remove_if_headers_only(&dir.join("metrics.csv"));
                crate::fail!("no actor is left: {reason}");
            }
        }
    };
    let _ = reader.join();
    for line in lines.try_iter() {
        handle(line, &mut on_report);
    }
    // A learner that finished told the actors to stop; give them a moment, then make sure.
    team.finish(if learner_status.success() {
        ACTOR_EXIT_GRACE
    } else {
        Duration::ZERO
    })?;
    if let Some(g) = &mut gateway {
        g.stop()?;
    }
    protocol::transport::iceoryx::remove_run_files(options.run_id);
    Ok(ProcessReport {
        learner: learner_status,
        actor_restarts: team.restarts,
        actor_pids: team.pids,
    })
}

/// The learner process of the run, its stdout piped (progress lines), its stderr filed in
/// `learner.log`.
fn spawn_learner(
    learner_bin: &Path,
    dir: &Path,
    options: &ProcessOptions<'_>,
) -> crate::Result<Child> {
    let what = if options.resume {
        "learner (resume)"
    } else {
        "learner"
    };
    let learner_log = open_log(&dir.join("learner.log"), what)?;
    let mut command = Command::new(learner_bin);
    die_with_launcher(&mut command)
        .args(["--run-id", options.run_id])
        .arg("--config")
        .arg(dir.join("config.toml"))
        .arg("--run-dir")
        .arg(dir)
        .args(["--expect-actors", &options.actors.to_string()])
        .args(["--iterations", &options.iterations.to_string()])
        .args(["--progress", "json"]);
    if options.resume {
        command.arg("--resume");
    }
    // The launcher files the learner's stderr in learner.log itself.
    command.args(["--log", "-"]);
    Ok(command.stdout(Stdio::piped()).stderr(learner_log).spawn()?)
}

/// SIGTERM, up to [`LEARNER_STOP_GRACE`] to checkpoint and leave, then SIGKILL.
fn stop_learner(learner: &mut Child) -> crate::Result<()> {
    terminate(learner);
    let deadline = Instant::now() + LEARNER_STOP_GRACE;
    while learner.try_wait()?.is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = learner.kill();
    let _ = learner.wait();
    Ok(())
}

/// The actor processes of a run, restarted by the restart policy when they die.
pub(crate) struct Team<'a> {
    bin: PathBuf,
    dir: &'a Path,
    run_id: &'a str,
    policy: RestartPolicy,
    actors: Vec<ActorProcess>,
    /// Restarts so far, and every pid an actor of the run had.
    restarts: u32,
    pids: Vec<u32>,
}

impl<'a> Team<'a> {
    /// Actors `ids` of run `run_id` (its iceoryx2 id on this host), configured by
    /// `dir/config.toml`.
    pub(crate) fn start(
        bin: PathBuf,
        dir: &'a Path,
        run_id: &'a str,
        ids: std::ops::Range<u32>,
        policy: RestartPolicy,
    ) -> crate::Result<Self> {
        let config = dir.join("config.toml");
        let actors: Vec<ActorProcess> = ids
            .map(|id| {
                Ok(ActorProcess {
                    id,
                    child: spawn_actor(&bin, run_id, id, &config, dir)?,
                    fruitless: 0,
                    restart_at: None,
                    finished: false,
                    gave_up: None,
                })
            })
            .collect::<crate::Result<_>>()?;
        let pids = actors.iter().map(|a| a.child.id()).collect();
        Ok(Self {
            bin,
            dir,
            run_id,
            policy,
            actors,
            restarts: 0,
            pids,
        })
    }

    /// Starts the actors whose restart is due and notices those that died: a restart is
    /// scheduled after the policy's backoff, or the actor is given up.
    pub(crate) fn tend(
        &mut self,
        now: Instant,
        on_report: &mut dyn FnMut(Report<'_>),
    ) -> crate::Result<()> {
        let config = self.dir.join("config.toml");
        let policy = self.policy;
        for a in &mut self.actors {
            if a.finished {
                continue;
            }
            if let Some(at) = a.restart_at {
                if now >= at {
                    a.restart_at = None;
                    self.restarts += 1;
                    a.child = spawn_actor(&self.bin, self.run_id, a.id, &config, self.dir)?;
                    self.pids.push(a.child.id());
                }
                continue;
            }
            let Some(status) = a.child.try_wait()? else {
                continue;
            };
            if status.success() {
                a.finished = true;
                continue;
            }
            let log = self.dir.join(format!("actor-{}.log", a.id));
            let (worked, last_line) = latest_start(&log);
            a.fruitless = if worked { 0 } else { a.fruitless + 1 };
            let said = last_line.map_or(String::new(), |l| format!("; it said: {l}"));
            match policy.next_actor(a.fruitless) {
                Some(wait) => {
                    on_report(Report::Notice(&format!(
                        "actor {} exited ({status}){said}; restarting it in {:.1} s{}",
                        a.id,
                        wait.as_secs_f64(),
                        if worked {
                            String::new()
                        } else {
                            format!(
                                " (start {} of {} that sent no slot)",
                                a.fruitless,
                                policy.max_fruitless + 1
                            )
                        }
                    )));
                    a.restart_at = Some(now + wait);
                }
                None => {
                    let why = format!(
                        "actor {} exited ({status}) {} times in a row without sending a slot \
                         (see {}){said}",
                        a.id,
                        a.fruitless,
                        log.display()
                    );
                    on_report(Report::Notice(&format!("{why}; it is not restarted again")));
                    a.gave_up = Some(why);
                    a.finished = true;
                }
            }
        }
        Ok(())
    }

    /// When no actor is left: why those given up were (empty if all exited on their own).
    pub(crate) fn all_gone(&self) -> Option<Vec<&str>> {
        self.actors.iter().all(|a| a.finished).then(|| {
            self.actors
                .iter()
                .filter_map(|a| a.gave_up.as_deref())
                .collect()
        })
    }

    /// Gives the actors up to `grace` to leave, then kills those still there.
    pub(crate) fn finish(&mut self, grace: Duration) -> crate::Result<()> {
        let deadline = Instant::now() + grace;
        for a in &mut self.actors {
            while a.child.try_wait()?.is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(50));
            }
            if a.child.try_wait()?.is_none() {
                let _ = a.child.kill();
                let _ = a.child.wait();
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_actor_that_works_is_restarted_always_and_one_that_cannot_a_few_times() {
        let policy = RestartPolicy::default();
        // Deaths after doing work never use up the budget.
        assert!((0..1000).all(|_| policy.next_actor(0) == Some(policy.first_backoff)));
        // Deaths without a slot back off and end the actor after max_fruitless restarts.
        let waits: Vec<_> = (1..=4).map(|n| policy.next_actor(n)).collect();
        assert_eq!(
            waits,
            [
                Some(policy.first_backoff),
                Some(policy.first_backoff * 2),
                None,
                None
            ]
        );
    }

    #[test]
    fn the_log_of_the_latest_start_says_whether_it_worked_and_its_last_line() {
        let dir = testkit::ScratchDir::created("processes", "log");
        let log = dir.join("actor-0.log");
        std::fs::write(
            &log,
            format!(
                "--- actor 0 started x ---\n{}\nerror: killed\n--- actor 0 started y ---\n\
                 error: env `custom:x`, copy 0, episode 0, step 3: reward NaN is not finite\n\n",
                actor::serve::FIRST_SLOT_LINE
            ),
        )
        .unwrap();
        let (worked, last) = latest_start(&log);
        assert!(!worked);
        assert_eq!(
            last.as_deref(),
            Some("error: env `custom:x`, copy 0, episode 0, step 3: reward NaN is not finite")
        );
        std::fs::write(
            &log,
            format!(
                "--- actor 0 started x ---\n{}\n",
                actor::serve::FIRST_SLOT_LINE
            ),
        )
        .unwrap();
        assert!(latest_start(&log).0);
        assert_eq!(latest_start(&dir.join("none.log")), (false, None));
    }

    #[test]
    fn restarts_back_off_and_stop_within_a_window_and_come_back_after_it() {
        let policy = RestartPolicy::default();
        let t0 = Instant::now();
        let mut recent = std::collections::VecDeque::new();
        let mut waits = Vec::new();
        let mut now = t0;
        while let Some(wait) = policy.next(&mut recent, now) {
            waits.push(wait.as_millis());
            now += wait;
            recent.push_back(now);
        }
        assert_eq!(waits, [100, 200, 400, 800, 1600]);
        // A minute after those restarts the window is clear again.
        let later = now + policy.window + Duration::from_secs(1);
        assert_eq!(policy.next(&mut recent, later), Some(policy.first_backoff));
        assert!(recent.is_empty());
        // The backoff is capped.
        let slow = RestartPolicy {
            max_in_window: 30,
            ..policy
        };
        let mut many: std::collections::VecDeque<Instant> = (0..20).map(|_| t0).collect();
        assert_eq!(slow.next(&mut many, t0), Some(slow.max_backoff));
    }
}
