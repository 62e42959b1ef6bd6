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

use testkit::{deterministic_rows as deterministic, last_value};

fn tempdir(name: &str) -> testkit::ScratchDir {
    testkit::ScratchDir::new("e2e", name)
}

/// A small RockSample run: `extra` flags, in `dir`. 20 iterations of 8 slots: enough that
/// one actor of three, on a loaded machine, still gets the 7 slots plus resends that
/// `COPS_FAULTS=each-once` needs (with 10, one run in about 15 left it 17 slots and 5
/// faults).
fn small_run(dir: &std::path::Path, extra: &[&str]) -> Command {
    let mut command = Command::new(binary("launcher"));
    command
        .args([
            "--env",
            "rocksample-4-4",
            "--iterations",
            "20",
            "--seed",
            "5",
        ])
        .args(["--set", "sampling.steps_per_iteration=2000"])
        .arg("--run-dir")
        .arg(dir)
        .args(extra);
    command
}

#[test]
fn malformed_batches_are_rejected_and_counted_and_the_run_is_unchanged() {
    let (clean, dirty) = (tempdir("clean"), tempdir("dirty"));
    let out = small_run(&clean, &["--actors", "0"]).output().unwrap();
    assert!(out.status.success());
    // Actor 2 sends one batch with each fault, each on another slot, next to two good actors.
    let faulty = binary("examples/faulty_actor");
    let out = small_run(&dirty, &["--actors", "3", "--actor-cmd"])
        .arg(&faulty)
        .env("COPS_FAULTS", "each-once")
        .env("COPS_FAULTY_ACTORS", "2")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let actor_log = std::fs::read_to_string(dirty.join("actor-2.log")).unwrap();
    let damaged: Vec<&str> = actor_log
        .lines()
        .filter(|l| l.starts_with("faulty actor: "))
        .collect();
    assert_eq!(damaged.len(), 7, "{actor_log}");
    let learner_log = std::fs::read_to_string(dirty.join("learner.log")).unwrap();
    for why in [
        "protocol version",
        "spec hash",
        "do not add up",
        "out of range",
        "non-finite reward",
        "stale policy version",
        "behaviour probability",
    ] {
        let hits = learner_log
            .lines()
            .filter(|l| l.contains("rejected batch from actor 2") && l.contains(why))
            .count();
        assert_eq!(hits, 1, "{why}: {learner_log}");
    }
    assert_eq!(last_value(&dirty, "actors/rejected_batches"), "7");
    assert_eq!(deterministic(&clean), deterministic(&dirty));
    for dir in [clean, dirty] {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn a_slot_that_fails_on_three_actors_aborts_the_run_naming_it() {
    let dir = tempdir("abort");
    let out = small_run(&dir, &["--actors", "3", "--actor-cmd"])
        .arg(binary("examples/faulty_actor"))
        .env("COPS_FAULTS", "nan-slot-0")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("the run aborted")
            && stderr.contains("iteration 0 slot 0 (seed 5) failed on")
            && stderr.contains("actor(s)")
            && stderr.contains("non-finite reward"),
        "{stderr}"
    );
    // Resuming would hit the same slot again: no hint to do so.
    assert!(!stderr.contains("--resume"), "{stderr}");
    assert!(!dir.join("metrics.csv").exists() || deterministic(&dir).len() == 1);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn finished_sweep_runs_are_not_ignored_by_git_and_their_work_folders_are() {
    // `results/` is what makes a sweep resumable on another machine: it must be committable.
    let root = env!("CARGO_MANIFEST_DIR");
    let ignored = |path: &str| {
        Command::new("git")
            .args(["-C", root, "check-ignore", "-q", path])
            .status()
            .ok()
            .and_then(|s| s.code())
    };
    match ignored("results/table-3.1/runs/fvrs-5-5-full__trpo__s1/metrics.csv.gz") {
        // No git here, or not a checkout: nothing to check, and the log says so.
        None | Some(128) => {
            eprintln!("skipped: `git check-ignore` is unavailable here (no git, or not a checkout)")
        }
        Some(code) => {
            assert_eq!(code, 1, "finished runs are ignored by git");
            assert_eq!(
                ignored("results/table-3.1/.work/x/checkpoints/a.safetensors"),
                Some(0)
            );
            assert_eq!(ignored("runs/fvrs__cops-cg__s1/metrics.csv"), Some(0));
        }
    }
}

#[test]
fn a_plain_cargo_build_in_the_root_builds_every_binary() {
    // The README's Build command is `cargo build --release`: without default members it
    // builds the root package alone, which holds no binary.
    let manifest =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml")).unwrap();
    let table: toml::Table = toml::from_str(&manifest).unwrap();
    let workspace = table["workspace"].as_table().unwrap();
    let list = |key: &str| -> Vec<String> {
        workspace
            .get(key)
            .and_then(|v| v.as_array())
            .map(|a| a.iter().map(|v| v.as_str().unwrap().to_string()).collect())
            .unwrap_or_default()
    };
    let defaults = list("default-members");
    for member in list("members") {
        assert!(
            defaults.contains(&member),
            "{member} is not a default member"
        );
    }
}
