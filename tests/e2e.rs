//! End-to-end tests that start the real binaries.
//!
//! `cargo test --workspace` builds them: the launcher, actor and learner crates have
//! integration tests (so cargo builds their binaries) and this package's examples are built
//! for its tests. They all sit in the target directory next to this test.

use std::path::PathBuf;
use std::process::Command;

fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().to_path_buf()
}

fn binary(relative: &str) -> PathBuf {
    let path = target_dir().join(relative);
    assert!(
        path.exists(),
        "{} is missing: build the workspace first",
        path.display()
    );
    path
}

#[test]
fn a_custom_actor_serves_the_tiger_pomdp_through_the_launcher() {
    let dir = std::env::temp_dir().join(format!("cops-tiger-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/tiger.toml");
    let out = Command::new(binary("launcher"))
        .args(["--actors", "2", "--iterations", "3"])
        .arg("--actor-cmd")
        .arg(binary("examples/custom_actor"))
        .arg("--config")
        .arg(&config)
        .arg("--run-dir")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("env custom:tiger"), "{stdout}");
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 4);
    let log = std::fs::read_to_string(dir.join("actor-1.log")).unwrap();
    assert!(log.contains("tiger actor 1"), "{log}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_custom_env_without_an_actor_command_is_refused() {
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/tiger.toml");
    let out = Command::new(binary("launcher"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--actor-cmd"));
}
