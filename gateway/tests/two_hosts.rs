//! Two "hosts" on this machine: the learner's (`launcher --listen`, no local actors) and a
//! second one (`launcher join`) in its own mount namespace, with a private /dev/shm and
//! /tmp/iceoryx2, so the two provably share no iceoryx2 file and talk only over
//! 127.0.0.1. Where a namespace cannot be made (not root), the second host uses another
//! iceoryx2 run id instead, and the test says so.
//!
//! The runs' deterministic metrics must be bit-identical to `--actors 0`; a killed remote
//! host is replaced by a new one, a killed gateway on the learner's side is restarted, and
//! the run still ends identical; a host without the run's
//! token is refused with one line on both sides; neither host leaves a file of the run.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use testkit::{ChildGuard, ScratchDir, deterministic_rows, wait_for_rows};

fn binary(name: &str) -> PathBuf {
    let gateway = PathBuf::from(env!("CARGO_BIN_EXE_gateway"));
    let path = gateway.with_file_name(name);
    assert!(
        path.exists(),
        "{} is missing: build the workspace",
        path.display()
    );
    path
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Whether this process may make a mount namespace with its own /dev/shm.
fn namespaces_work() -> bool {
    Command::new("unshare")
        .args(["-m", "sh", "-c", "mount -t tmpfs tmpfs /dev/shm"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn run_args(env: &str, iterations: u32, seed: u32) -> Vec<String> {
    [
        "--env",
        env,
        "--iterations",
        &iterations.to_string(),
        "--seed",
        &seed.to_string(),
        "--set",
        "sampling.steps_per_iteration=2000",
    ]
    .map(String::from)
    .to_vec()
}

/// The same run in one process: the reference.
fn reference(env: &str, iterations: u32, seed: u32, dir: &Path) -> Vec<String> {
    let out = Command::new(binary("launcher"))
        .args(run_args(env, iterations, seed))
        .args(["--actors", "0", "--run-dir"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    deterministic_rows(dir)
}

/// The learner's host: its launcher, the run id and token it printed.
struct LearnerHost {
    launcher: ChildGuard,
    run_id: String,
    endpoint: String,
    dir: PathBuf,
}

fn learner_host(env: &str, iterations: u32, seed: u32, dir: &Path) -> LearnerHost {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut launcher = ChildGuard::spawn(
        Command::new(binary("launcher"))
            .args(run_args(env, iterations, seed))
            .args(["--actors", "0", "--listen", &endpoint, "--run-dir"])
            .arg(dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let stdout = launcher.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    let run_id = loop {
        let line = lines
            .next()
            .expect("the launcher prints its run id")
            .unwrap();
        if let Some(rest) = line.strip_prefix("run id ") {
            break rest.split(':').next().unwrap().to_string();
        }
    };
    // The rest of its stdout is drained so the launcher never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    let stderr = launcher.stderr.take().unwrap();
    std::thread::spawn(move || for _ in BufReader::new(stderr).lines() {});
    LearnerHost {
        launcher,
        run_id,
        endpoint,
        dir: dir.to_path_buf(),
    }
}

/// A second host joining `host`'s run with `actors` actors and the token in `token_file`.
/// In a mount namespace it counts the run's files left in its /dev/shm and /tmp/iceoryx2 at
/// the end into `dir/left`.
fn join(
    host: &LearnerHost,
    actors: u32,
    token_file: &Path,
    dir: &Path,
    isolated: bool,
) -> ChildGuard {
    let mut command = if isolated {
        let script = format!(
            "mount -t tmpfs tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 && \
             mount -t tmpfs tmpfs /tmp/iceoryx2 && \"$0\" \"$@\"; rc=$?; \
             (ls -R /dev/shm /tmp/iceoryx2 | grep -c cops_) > {}/left; exit $rc",
            dir.display()
        );
        let mut c = Command::new("unshare");
        c.args(["-m", "sh", "-c", &script]).arg(binary("launcher"));
        c
    } else {
        let mut c = Command::new(binary("launcher"));
        c.env("COPS_TEST_NOTE", "no namespace");
        c
    };
    std::fs::create_dir_all(dir).unwrap();
    command
        .args([
            "join",
            "--connect",
            &host.endpoint,
            "--run-id",
            &host.run_id,
        ])
        .args(["--actors", &actors.to_string(), "--token-file"])
        .arg(token_file)
        .arg("--run-dir")
        .arg(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if !isolated {
        command.args(["--local-id", &format!("b{}", host.run_id)]);
    }
    ChildGuard::spawn(&mut command)
}

fn finish(mut child: ChildGuard, limit: Duration) -> (Option<i32>, String) {
    let deadline = Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        assert!(
            Instant::now() < deadline,
            "a host did not finish within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn files_left(run_id: &str) -> Vec<PathBuf> {
    protocol::transport::iceoryx::run_files(run_id)
}

/// The pid of the gateway process of `run_id` on the joining side.
fn remote_gateway_pid(run_id: &str) -> Option<i32> {
    pgrep(&format!("gateway join --run-id {run_id} "))
}

/// The pid of the gateway process of `run_id` on the learner's side.
fn serving_gateway_pid(run_id: &str) -> Option<i32> {
    pgrep(&format!("gateway serve --run-id {run_id} "))
}

fn pgrep(pattern: &str) -> Option<i32> {
    let out = Command::new("pgrep").args(["-f", pattern]).output().ok()?;
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .next()?
        .trim()
        .parse()
        .ok()
}

#[test]
fn actors_on_another_host_give_the_same_metrics_and_a_killed_host_is_replaced() {
    let isolated = namespaces_work();
    if !isolated {
        eprintln!(
            "two_hosts: no mount namespace here (not root?): skipped the isolated form; the \
             second host uses another iceoryx2 run id instead"
        );
    }
    for (env, iterations, kill) in [("fvrs-5-7-noise", 16, true), ("pocman", 4, false)] {
        let scratch = ScratchDir::created("two-hosts", env);
        let want = reference(env, iterations, 3, &scratch.join("reference"));
        let host = learner_host(env, iterations, 3, &scratch.join("a"));
        let token = host.dir.join("token");
        testkit::wait_until("the run token", Duration::from_secs(30), || token.exists());
        let mut b = join(&host, 2, &token, &scratch.join("b"), isolated);
        if kill {
            // Mid-run, the whole remote host's gateway dies; its actors follow it out.
            wait_for_rows(&host.dir.join("metrics.csv"), 4, Duration::from_secs(120));
            let pid = remote_gateway_pid(&host.run_id).expect("the remote gateway runs");
            // SAFETY: kill(2) on a process this test's children started.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            let (code, stderr) = finish(b, Duration::from_secs(60));
            assert_eq!(code, Some(1), "{stderr}");
            assert!(stderr.contains("gateway exited"), "{stderr}");
            // A new host joins and the run goes on.
            b = join(&host, 2, &token, &scratch.join("b2"), isolated);
            // Then the learner's own gateway dies: its launcher restarts it, the joined host
            // finds it again, and the run goes on.
            wait_for_rows(&host.dir.join("metrics.csv"), 8, Duration::from_secs(120));
            let pid = serving_gateway_pid(&host.run_id).expect("the serving gateway runs");
            // SAFETY: as above.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        }
        let (code, stderr) = finish(b, Duration::from_secs(300));
        assert_eq!(code, Some(0), "{env}: {stderr}");
        let out = host.launcher.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{env}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(deterministic_rows(&host.dir), want, "{env}");
        assert!(
            files_left(&host.run_id).is_empty(),
            "{:?}",
            files_left(&host.run_id)
        );
        let left_dir = scratch.join(if kill { "b2" } else { "b" });
        if isolated {
            let left = std::fs::read_to_string(left_dir.join("left")).unwrap();
            assert_eq!(
                left.trim(),
                "0",
                "the second host's /dev/shm kept files of the run"
            );
        } else {
            assert!(files_left(&format!("b{}", host.run_id)).is_empty());
        }
    }
}

#[test]
fn a_host_without_the_run_token_is_refused_on_both_sides() {
    let isolated = namespaces_work();
    let scratch = ScratchDir::created("two-hosts", "token");
    let host = learner_host("rocksample-4-4", 1000, 1, &scratch.join("a"));
    let token = host.dir.join("token");
    testkit::wait_until("the run token", Duration::from_secs(30), || token.exists());
    let wrong = scratch.join("wrong-token");
    std::fs::write(&wrong, "0123456789abcdef0123456789abcdef\n").unwrap();
    let (code, stderr) = finish(
        join(&host, 1, &wrong, &scratch.join("b"), isolated),
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(1), "{stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(
        lines[0].contains("refused this one: the run token does not match"),
        "{stderr}"
    );
    let log = host.dir.join("gateway.log");
    testkit::wait_until(
        "the refusal in the gateway's log",
        Duration::from_secs(10),
        || std::fs::read_to_string(&log).is_ok_and(|t| t.contains("refused a host")),
    );
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(
        text.lines()
            .filter(|l| l.contains("refused a host"))
            .count(),
        1,
        "{text}"
    );
    // The token itself is never in a log.
    let secret = std::fs::read_to_string(&token).unwrap();
    for log in ["gateway.log", "learner.log"] {
        let text = std::fs::read_to_string(host.dir.join(log)).unwrap_or_default();
        assert!(!text.contains(secret.trim()), "{log} holds the token");
    }
    // SAFETY: kill(2) on our child.
    unsafe { libc::kill(host.launcher.id() as i32, libc::SIGINT) };
    let _ = host.launcher.wait_with_output();
    assert!(
        files_left(&host.run_id).is_empty(),
        "{:?}",
        files_left(&host.run_id)
    );
}

#[test]
fn a_join_on_the_learners_own_host_is_refused_at_once_and_the_run_goes_on() {
    // The natural first try: join from the learner's own machine. Its shared memory holds
    // the run already; a gateway there would collide with the learner's services.
    let scratch = ScratchDir::created("two-hosts", "same-host");
    let host = learner_host("rocksample-4-4", 1000, 1, &scratch.join("a"));
    let token = host.dir.join("token");
    testkit::wait_until("the learner", Duration::from_secs(30), || {
        token.exists()
            && protocol::transport::iceoryx::live_nodes_of(&host.run_id)
                .iter()
                .any(|n| n == "learner")
    });
    let started = Instant::now();
    let out = Command::new(binary("launcher"))
        .args([
            "join",
            "--connect",
            &host.endpoint,
            "--run-id",
            &host.run_id,
        ])
        .args(["--actors", "2", "--token-file"])
        .arg(&token)
        .arg("--run-dir")
        .arg(scratch.join("b"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains(&format!("run {} has its learner on this host", host.run_id))
            && stderr.contains("--actors"),
        "{stderr}"
    );
    assert!(started.elapsed() < Duration::from_secs(10));
    // Nothing of the join was started: no gateway joined, the run's learner is untouched.
    assert!(remote_gateway_pid(&host.run_id).is_none());
    assert!(!scratch.join("b").join("gateway.log").exists());
    // SAFETY: kill(2) on our child.
    unsafe { libc::kill(host.launcher.id() as i32, libc::SIGINT) };
    let _ = host.launcher.wait_with_output();
    assert!(
        files_left(&host.run_id).is_empty(),
        "{:?}",
        files_left(&host.run_id)
    );
}
