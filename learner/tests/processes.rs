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
    let leftovers = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(&format!("cops_{run_id}_"))
        })
        .count();
    assert_eq!(leftovers, 0, "the run's shared memory is gone");
    std::fs::remove_dir_all(&dir).unwrap();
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
