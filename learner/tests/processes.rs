//! The learner and actors as separate processes, started by hand. (The `actor` binary sits
//! next to this test's binaries: the actor crate's own integration tests make cargo build it
//! for `cargo test --workspace`.) Every test holds its children in a `Processes` guard, so a
//! failing assertion leaks neither processes nor shared memory, and waits for readiness
//! (files, metrics rows) instead of sleeping.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use testkit::{Processes, ScratchDir, wait_for_rows, wait_for_run_files};

fn actor_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap();
    let actor = dir.join("actor");
    assert!(
        actor.exists(),
        "build the workspace first: {} is missing",
        actor.display()
    );
    actor
}

fn config(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/{name}.toml"))
}

/// Actor `id` of run `run_id` on `env`, stderr piped, waiting up to `wait_s` for a learner.
fn actor(run_id: &str, id: u32, env: &str, wait_s: u32) -> Command {
    let mut c = Command::new(actor_binary());
    c.args([
        "--run-id",
        run_id,
        "--actor-id",
        &id.to_string(),
        "--env",
        env,
    ])
    .args(["--learner-wait-s", &wait_s.to_string()])
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    c
}

/// The learner of run `run_id` on `config`, writing into `dir`.
fn learner(run_id: &str, config: &std::path::Path, dir: &ScratchDir) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_learner"));
    c.args(["--run-id", run_id, "--config", config.to_str().unwrap()])
        .args(["--run-dir", dir.to_str().unwrap()]);
    c
}

fn assert_no_files_of(run_id: &str) {
    let left = protocol::transport::iceoryx::run_files(run_id);
    assert!(left.is_empty(), "run {run_id} left {left:?}");
}

const STOP: Duration = Duration::from_secs(20);

#[test]
fn two_actor_processes_started_before_the_learner_complete_a_run() {
    let run_id = format!("hand{}", std::process::id());
    let dir = ScratchDir::new("processes", "hand");
    let mut p = Processes::new(&run_id);
    let actors: Vec<_> = (0..2)
        .map(|id| p.spawn(&mut actor(&run_id, id, "fvrs-5-5-full", 60)))
        .collect();
    // The actors are up (they opened the run's services) before the learner starts.
    wait_for_run_files(&run_id, STOP);
    let out = learner(&run_id, &config("fvrs-5-5-full"), &dir)
        .args(["--iterations", "5", "--seed", "2"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for a in actors {
        let (code, stderr) = p.finish(a, Duration::from_secs(30));
        assert_eq!(code, Some(0), "an actor failed: {stderr}");
    }
    let metrics = testkit::metrics(&dir);
    assert_eq!(metrics.lines().count(), 6, "{metrics}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("env fvrs-5-5-full (from actor"), "{stdout}");
    assert_no_files_of(&run_id);
}

#[test]
fn a_learner_that_refuses_the_run_tells_the_waiting_actor_why_and_no_file_is_left() {
    let run_id = format!("refuse{}", std::process::id());
    let dir = ScratchDir::new("processes", "refuse");
    let mut p = Processes::new(&run_id);
    let a = p.spawn(&mut actor(&run_id, 0, "fvrs-5-5-full", 60));
    wait_for_run_files(&run_id, STOP);
    let out = learner(&run_id, &config("pocman"), &dir).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    // Before the fix the actor waited out its 60 s for a learner that had long gone.
    let (code, stderr) = p.finish(a, STOP);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("the learner closed the run")
            && stderr.contains("the config names env `pocman`"),
        "{stderr}"
    );
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert_no_files_of(&run_id);
    // A learner started by hand keeps its own log, with the reason it stopped.
    let log = std::fs::read_to_string(dir.join("learner.log")).unwrap();
    assert!(log.starts_with("--- learner started "), "{log}");
    assert!(
        log.contains("error: the config names env `pocman`"),
        "{log}"
    );
}

#[test]
fn an_actor_waiting_for_its_learner_stops_on_sigint_and_sigterm_and_leaves_no_file() {
    for (name, signal) in [("INT", testkit::SIGINT), ("TERM", testkit::SIGTERM)] {
        let run_id = format!("sig{name}{}", std::process::id());
        let mut p = Processes::new(&run_id);
        let a = p.spawn(&mut actor(&run_id, 0, "fvrs-5-5-full", 60));
        wait_for_run_files(&run_id, STOP);
        p.signal(a, signal);
        let (code, stderr) = p.finish(a, Duration::from_secs(10));
        assert_eq!(code, Some(130), "SIG{name}: {stderr}");
        assert!(stderr.contains("stopped by a signal"), "{stderr}");
        assert_no_files_of(&run_id);
    }
}

#[test]
fn an_actor_whose_learner_is_killed_stops_and_removes_the_run_files() {
    let run_id = format!("orphan{}", std::process::id());
    let dir = ScratchDir::new("processes", "orphan");
    let mut p = Processes::new(&run_id);
    let a = p.spawn(&mut actor(&run_id, 0, "fvrs-5-5-full", 60));
    let l = p.spawn(
        learner(&run_id, &config("fvrs-5-5-full"), &dir)
            .args(["--iterations", "100000"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    // Kill the learner once it is well into the run.
    wait_for_rows(&dir.join("metrics.csv"), 3, Duration::from_secs(60));
    p.kill(l);
    // Before the fix the actor went on asking for 120 s (its learner-silence limit).
    let (code, stderr) = p.finish(a, STOP);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("the learner of the run is gone"),
        "{stderr}"
    );
    // The last process out removed the dead learner's files too.
    assert_no_files_of(&run_id);
}

#[test]
fn an_actor_of_another_env_is_refused_with_a_clear_message() {
    let run_id = format!("mismatch{}", std::process::id());
    let dir = ScratchDir::new("processes", "mismatch");
    let mut p = Processes::new(&run_id);
    p.spawn(actor(&run_id, 0, "fvrs-5-5-full", 60).stderr(Stdio::null()));
    p.spawn(
        learner(&run_id, &config("fvrs-5-5-full"), &dir)
            .args(["--iterations", "300"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    // The run is under way (the learner adopted actor 0's spec) before the wrong actor comes.
    wait_for_rows(&dir.join("metrics.csv"), 2, Duration::from_secs(60));
    let wrong = actor(&run_id, 1, "pocman", 20).output().unwrap();
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert!(!wrong.status.success());
    assert!(
        stderr.contains("fvrs-5-5-full") && stderr.contains("pocman"),
        "{stderr}"
    );
    // The guard stops actor 0 and the learner and removes the run's files.
}
