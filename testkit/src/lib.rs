//! Helpers the test suites share, so that each suite says what it checks and not how it
//! waits or cleans up:
//!
//! * [`ScratchDir`]: a fresh directory per test, removed when dropped.
//! * [`deterministic_rows`], [`last_value`]: a run's `metrics.csv`, read as tests compare it.
//! * [`wait_until`] and its forms: readiness waits on a condition, with a deadline, instead of
//!   sleeps of a guessed length.
//! * [`Processes`]: the children a test starts, killed and waited for, and the run's shared
//!   memory removed, when the guard drops, also when an assertion fails half-way.

pub use libc::{SIGCONT, SIGINT, SIGKILL, SIGSTOP, SIGTERM};

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// A directory of its own for one test, removed when dropped.
#[derive(Debug)]
pub struct ScratchDir(PathBuf);

impl ScratchDir {
    /// `$TMPDIR/cops-<suite>-<pid>-<n>-<name>`, empty; `suite` and `name` keep it readable.
    pub fn new(suite: &str, name: &str) -> Self {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let dir = std::env::temp_dir().join(format!(
            "cops-{suite}-{}-{}-{name}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        Self(dir)
    }

    /// The same, created.
    pub fn created(suite: &str, name: &str) -> Self {
        let dir = Self::new(suite, name);
        std::fs::create_dir_all(&dir.0).expect("a scratch directory");
        dir
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl std::ops::Deref for ScratchDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for ScratchDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for ScratchDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `dir/metrics.csv` as text.
pub fn metrics(dir: &Path) -> String {
    let path = dir.join("metrics.csv");
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The deterministic columns of a run's `metrics.csv`, row by row, header first. They are
/// the columns before `wall_s`, the first diagnostic one (the learner writes them first).
pub fn deterministic_rows(dir: &Path) -> Vec<String> {
    let text = metrics(dir);
    let header: Vec<&str> = text.lines().next().unwrap_or("").split(',').collect();
    let n = header
        .iter()
        .position(|c| *c == "wall_s")
        .expect("metrics.csv has a wall_s column");
    text.lines()
        .map(|l| l.split(',').take(n).collect::<Vec<_>>().join(","))
        .collect()
}

/// The value of `column` in the last row of a run's `metrics.csv`.
pub fn last_value(dir: &Path, column: &str) -> String {
    let text = metrics(dir);
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let at = header
        .iter()
        .position(|c| *c == column)
        .unwrap_or_else(|| panic!("no column {column} in {}", dir.display()));
    lines
        .last()
        .and_then(|l| l.split(',').nth(at))
        .unwrap_or_else(|| panic!("no rows in {}", dir.display()))
        .to_string()
}

/// Waits until `ready` holds, checking every 10 ms; panics naming `what` after `limit`.
pub fn wait_until(what: &str, limit: Duration, mut ready: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !ready() {
        assert!(Instant::now() < deadline, "{what}: not within {limit:?}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Waits until `metrics` (a run's metrics.csv) has `lines` lines, header included.
pub fn wait_for_rows(metrics: &Path, lines: usize, limit: Duration) {
    wait_until(
        &format!("{} reaching {lines} lines", metrics.display()),
        limit,
        || std::fs::read_to_string(metrics).map_or(0, |m| m.lines().count()) >= lines,
    );
}

/// Waits until some process has opened run `run_id`'s services (its files exist).
pub fn wait_for_run_files(run_id: &str, limit: Duration) {
    wait_until(&format!("run {run_id} opening its services"), limit, || {
        !protocol::transport::iceoryx::run_files(run_id).is_empty()
    });
}

/// The children a test starts for one run. Dropping the guard kills and reaps every child
/// still running and removes the run's iceoryx2 files, so a failing assertion leaks neither
/// processes nor shared memory.
#[derive(Debug)]
pub struct Processes {
    run_id: String,
    children: Vec<Option<Child>>,
}

/// A child's index in its [`Processes`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Started(usize);

impl Processes {
    pub fn new(run_id: &str) -> Self {
        Self {
            run_id: run_id.to_string(),
            children: Vec::new(),
        }
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    pub fn spawn(&mut self, command: &mut Command) -> Started {
        let child = command
            .spawn()
            .unwrap_or_else(|e| panic!("{command:?}: {e}"));
        self.children.push(Some(child));
        Started(self.children.len() - 1)
    }

    fn child(&mut self, which: Started) -> &mut Child {
        self.children[which.0]
            .as_mut()
            .expect("a child not yet finished")
    }

    pub fn pid(&mut self, which: Started) -> u32 {
        self.child(which).id()
    }

    /// Sends `signal` (e.g. `libc::SIGINT`).
    pub fn signal(&mut self, which: Started, signal: i32) {
        let pid = self.pid(which) as i32;
        // SAFETY: kill(2) on a child we started and have not reaped.
        assert_eq!(unsafe { libc::kill(pid, signal) }, 0, "kill {pid}");
    }

    /// SIGKILL, and reap it.
    pub fn kill(&mut self, which: Started) {
        let mut child = self.children[which.0].take().expect("a running child");
        let _ = child.kill();
        let _ = child.wait();
    }

    /// Whether it has exited (and its exit code then), without waiting.
    pub fn exited(&mut self, which: Started) -> Option<Option<i32>> {
        self.child(which)
            .try_wait()
            .expect("try_wait")
            .map(|s| s.code())
    }

    /// Waits up to `limit` for it to exit: its exit code and what it wrote to a piped
    /// stderr. Panics (and the guard then kills it) when it does not exit in time.
    pub fn finish(&mut self, which: Started, limit: Duration) -> (Option<i32>, String) {
        // Drained while it runs: a child that fills the pipe would otherwise never exit.
        let reader = self.child(which).stderr.take().map(|mut pipe| {
            std::thread::spawn(move || {
                let mut text = String::new();
                let _ = pipe.read_to_string(&mut text);
                text
            })
        });
        let deadline = Instant::now() + limit;
        let code = loop {
            if let Some(code) = self.exited(which) {
                break code;
            }
            assert!(
                Instant::now() < deadline,
                "the process did not stop within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        };
        let mut child = self.children[which.0].take().expect("a child");
        // Reaped by `try_wait` already; this returns its status at once.
        let _ = child.wait();
        let stderr = reader.map_or_else(String::new, |r| r.join().unwrap_or_default());
        (code, stderr)
    }
}

impl Drop for Processes {
    fn drop(&mut self) {
        for child in self.children.iter_mut().filter_map(Option::take) {
            let mut child = child;
            let _ = child.kill();
            let _ = child.wait();
        }
        protocol::transport::iceoryx::remove_run_files(&self.run_id);
    }
}

/// One child, killed and reaped when dropped unless it was waited for: for tests that start
/// a `launcher`, whose own children follow it out (the parent-death signal) and clean up.
#[derive(Debug)]
pub struct ChildGuard(Option<Child>);

impl ChildGuard {
    pub fn spawn(command: &mut Command) -> Self {
        Self(Some(
            command
                .spawn()
                .unwrap_or_else(|e| panic!("{command:?}: {e}")),
        ))
    }

    /// Waits for it and collects what it wrote to piped stdout and stderr (as
    /// [`Child::wait_with_output`]).
    pub fn wait_with_output(mut self) -> std::io::Result<std::process::Output> {
        let child = self.0.take().expect("a child not yet waited for");
        child.wait_with_output()
    }
}

impl std::ops::Deref for ChildGuard {
    type Target = Child;
    fn deref(&self) -> &Child {
        self.0.as_ref().expect("a child not yet waited for")
    }
}

impl std::ops::DerefMut for ChildGuard {
    fn deref_mut(&mut self) -> &mut Child {
        self.0.as_mut().expect("a child not yet waited for")
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
