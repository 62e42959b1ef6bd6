//! The learner and two actors as separate processes, started by hand: actors first, learner
//! last. (The `actor` binary sits next to this test's binaries: the actor crate's own
//! integration tests make cargo build it for `cargo test --workspace`.)

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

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

fn config() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/fvrs-5-5-full.toml")
}

#[test]
fn two_actor_processes_started_before_the_learner_complete_a_run() {
    let run_id = format!("hand{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("cops-{run_id}"));
    let _ = std::fs::remove_dir_all(&dir);
    let mut actors: Vec<_> = (0..2)
        .map(|id| {
            Command::new(actor_binary())
                .args([
                    "--run-id",
                    &run_id,
                    "--actor-id",
                    &id.to_string(),
                    "--env",
                    "fvrs-5-5-full",
                ])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let learner = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args([
            "--run-id",
            &run_id,
            "--config",
            config().to_str().unwrap(),
            "--iterations",
            "5",
        ])
        .args(["--seed", "2", "--run-dir", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        learner.status.success(),
        "{}",
        String::from_utf8_lossy(&learner.stderr)
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    for a in &mut actors {
        loop {
            if let Some(status) = a.try_wait().unwrap() {
                assert!(status.success(), "an actor failed");
                break;
            }
            assert!(Instant::now() < deadline, "an actor did not stop");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 6, "{metrics}");
    let stdout = String::from_utf8_lossy(&learner.stdout);
    assert!(stdout.contains("env fvrs-5-5-full (from actor"), "{stdout}");
    assert_no_files_of(&run_id);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn assert_no_files_of(run_id: &str) {
    let left = protocol::transport::iceoryx::run_files(run_id);
    assert!(left.is_empty(), "run {run_id} left {left:?}");
}

fn serving_actor(run_id: &str, env: &str) -> std::process::Child {
    Command::new(actor_binary())
        .args(["--run-id", run_id, "--actor-id", "0", "--env", env])
        .args(["--learner-wait-s", "60"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits (up to `limit`) for `child` to exit; its exit code and stderr.
fn finish(mut child: std::process::Child, limit: Duration) -> (Option<i32>, String) {
    let deadline = Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the process did not stop within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn signal(child: &std::process::Child, name: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{name}"), &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -{name}");
}

/// Waits until the process has opened the run's services (its files exist).
fn wait_for_files(run_id: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while protocol::transport::iceoryx::run_files(run_id).is_empty() {
        assert!(Instant::now() < deadline, "run {run_id} never started");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_learner_that_refuses_the_run_tells_the_waiting_actor_why_and_no_file_is_left() {
    let run_id = format!("refuse{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("cops-{run_id}"));
    let actor = serving_actor(&run_id, "fvrs-5-5-full");
    wait_for_files(&run_id);
    let pocman = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/pocman.toml");
    let learner = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["--run-id", &run_id, "--config", pocman.to_str().unwrap()])
        .args(["--run-dir", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(learner.status.code(), Some(2));
    // Before the fix the actor waited out its 60 s for a learner that had long gone.
    let (code, stderr) = finish(actor, Duration::from_secs(20));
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
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_actor_waiting_for_its_learner_stops_on_sigint_and_sigterm_and_leaves_no_file() {
    for name in ["INT", "TERM"] {
        let run_id = format!("sig{name}{}", std::process::id());
        let actor = serving_actor(&run_id, "fvrs-5-5-full");
        wait_for_files(&run_id);
        signal(&actor, name);
        let (code, stderr) = finish(actor, Duration::from_secs(10));
        assert_eq!(code, Some(130), "SIG{name}: {stderr}");
        assert!(stderr.contains("stopped by a signal"), "{stderr}");
        assert_no_files_of(&run_id);
    }
}

#[test]
fn an_actor_whose_learner_is_killed_stops_and_removes_the_run_files() {
    let run_id = format!("orphan{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("cops-{run_id}"));
    let actor = serving_actor(&run_id, "fvrs-5-5-full");
    let mut learner = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["--run-id", &run_id, "--config", config().to_str().unwrap()])
        .args(["--iterations", "100000", "--run-dir", dir.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill the learner once it is well into the run.
    let metrics = dir.join("metrics.csv");
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::fs::read_to_string(&metrics).map_or(0, |m| m.lines().count()) < 3 {
        assert!(Instant::now() < deadline, "the run did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    learner.kill().unwrap();
    learner.wait().unwrap();
    // Before the fix the actor went on asking for 120 s (its learner-silence limit).
    let (code, stderr) = finish(actor, Duration::from_secs(20));
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("the learner of the run is gone"),
        "{stderr}"
    );
    // The last process out removed the dead learner's files too.
    assert_no_files_of(&run_id);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_actor_of_another_env_is_refused_with_a_clear_message() {
    let run_id = format!("mismatch{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("cops-{run_id}"));
    let mut good = Command::new(actor_binary())
        .args([
            "--run-id",
            &run_id,
            "--actor-id",
            "0",
            "--env",
            "fvrs-5-5-full",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let learner = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args([
            "--run-id",
            &run_id,
            "--config",
            config().to_str().unwrap(),
            "--iterations",
            "300",
        ])
        .args(["--run-dir", dir.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let wrong = Command::new(actor_binary())
        .args([
            "--run-id",
            &run_id,
            "--actor-id",
            "1",
            "--env",
            "pocman",
            "--learner-wait-s",
            "20",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert!(!wrong.status.success());
    assert!(
        stderr.contains("fvrs-5-5-full") && stderr.contains("pocman"),
        "{stderr}"
    );
    let _ = good.kill();
    let _ = good.wait();
    let mut learner = learner;
    let _ = learner.kill();
    let _ = learner.wait();
    protocol::transport::iceoryx::remove_run_files(&run_id);
    let _ = std::fs::remove_dir_all(&dir);
}
