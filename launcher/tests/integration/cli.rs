use std::process::{Command, Output};

fn launcher(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_launcher"))
        .args(args)
        .output()
        .expect("the launcher binary runs")
}

fn tempdir(name: &str) -> testkit::ScratchDir {
    testkit::ScratchDir::new("cli", name)
}

fn wait_for_rows(metrics: &std::path::Path, lines: usize, seconds: u64) {
    testkit::wait_for_rows(metrics, lines, std::time::Duration::from_secs(seconds));
}

fn assert_usage_error(out: &Output, needle: &str) {
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(needle),
        "{stderr:?} should mention {needle:?}"
    );
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr:?}");
}

#[test]
fn a_run_writes_its_config_and_one_metrics_row_per_iteration() {
    let dir = tempdir("run");
    let out = launcher(&[
        "--actors",
        "0",
        "--env",
        "fvrs-5-5-full",
        "--algo",
        "trpo",
        "--iterations",
        "3",
        "--seed",
        "4",
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("iter ")).count(),
        3,
        "{stdout}"
    );
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = metrics.lines().collect();
    assert_eq!(lines.len(), 4);
    assert!(lines[0].starts_with("iteration,env_steps,rollout/return_mean"));
    let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(
        config.contains("algo = \"trpo\"") && config.contains("seed = 4"),
        "{config}"
    );
    // The resolved config runs again as a --config file, and the directory is not reused.
    let again = launcher(&[
        "--config",
        dir.join("config.toml").to_str().unwrap(),
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert_usage_error(&again, "already holds a run");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_is_a_one_line_error_with_exit_code_2() {
    assert_usage_error(&launcher(&["--env", "pacman"]), "pacman");
    assert_usage_error(
        &launcher(&["--env", "pocman", "--set", "algorithm.kl_bnd=1"]),
        "kl_bnd",
    );
    assert_usage_error(
        &launcher(&["--env", "pocman", "--set", "sampling.slots=x"]),
        "sampling.slots",
    );
    assert_usage_error(&launcher(&["--env", "pocman", "--algo", "ppo"]), "ppo");
    assert_usage_error(&launcher(&["--iterations", "3"]), "--env");
    let bad = tempdir("bad.toml");
    std::fs::write(
        &bad,
        "[env]\nid = \"pocman\"\n[algorithm]\nkl_bound = \"big\"\n",
    )
    .unwrap();
    assert_usage_error(
        &launcher(&["--config", bad.to_str().unwrap()]),
        "algorithm.kl_bound",
    );
    std::fs::remove_file(&bad).unwrap();
    assert_usage_error(
        &launcher(&["--env", "pocman", "--set", "checkpoint.keep=0"]),
        "checkpoint.keep",
    );
    assert_usage_error(
        &launcher(&[
            "--env",
            "pocman",
            "--set",
            "algorithm.theta_init_limit=-0.1",
        ]),
        "algorithm.theta_init_limit",
    );
    assert_usage_error(
        &launcher(&["--env", "pocman", "--set", "actors.max_rejected=0"]),
        "actors.max_rejected",
    );
    // Exploration: an option without a model, a bad value, a model an algorithm cannot take.
    for (sets, needle) in [
        (vec!["exploration.c=0.1"], "[exploration] c"),
        (
            vec!["exploration.model=\"fac-cts\"", "exploration.c=-1"],
            "[exploration] c",
        ),
        (vec!["exploration.model=\"cts\""], "exploration.model"),
        (
            vec!["exploration.model=\"fac-cts\"", "algorithm.algo=\"cem\""],
            "cem",
        ),
    ] {
        let mut args = vec!["--env", "fvrs-5-5-noise"];
        for set in &sets {
            args.extend(["--set", set]);
        }
        assert_usage_error(&launcher(&args), needle);
    }
    // --resume takes the run's own config: a flag that would change it is refused.
    assert_usage_error(
        &launcher(&["--resume", "/nonexistent", "--seed", "3"]),
        "--seed",
    );
    assert_usage_error(&launcher(&["--resume", "/nonexistent"]), "/nonexistent");
    // A missing argument is named on the one line (clap puts it on the next).
    assert_usage_error(&launcher(&["eval"]), "<RUN_DIR>");
    // Numbers out of range name their flag; zero iterations or threads are refused.
    for (flag, value) in [
        ("--iterations", "-5"),
        ("--iterations", "0"),
        ("--actors", "-1"),
        ("--threads", "0"),
        ("--seed", "-2"),
    ] {
        assert_usage_error(&launcher(&["--env", "pocman", flag, value]), flag);
    }
    assert_usage_error(&launcher(&["reproduce"]), "<EXPERIMENT>");
    // Paths: each error names the path and what is wrong with it.
    let file = tempdir("a-file");
    std::fs::write(&file, "not a directory").unwrap();
    let file_s = file.to_str().unwrap();
    let out = launcher(&["--env", "fvrs-5-5-full", "--run-dir", file_s]);
    assert_usage_error(&out, "is not a directory");
    assert_usage_error(&out, file_s);
    assert_usage_error(&launcher(&["--resume", file_s]), "no such directory");
    let empty = tempdir("not-a-run");
    std::fs::create_dir_all(&empty).unwrap();
    let out = launcher(&["--resume", empty.to_str().unwrap()]);
    assert_usage_error(&out, "not a run directory");
    assert_usage_error(&out, "config.toml");
    // A missing actor command is named before anything is created.
    let fresh = tempdir("no-actor-cmd");
    let out = launcher(&[
        "--env",
        "fvrs-5-5-full",
        "--actor-cmd",
        "/nonexistent/my-actor",
        "--run-dir",
        fresh.to_str().unwrap(),
    ]);
    assert_usage_error(&out, "--actor-cmd /nonexistent/my-actor");
    assert!(!fresh.exists(), "nothing was created");
    // A directory that holds a run is a usage error; it is not overwritten.
    let done = tempdir("holds-a-run");
    let one = |dir: &std::path::Path| {
        launcher(&[
            "--env",
            "fvrs-5-5-full",
            "--iterations",
            "1",
            "--run-dir",
            dir.to_str().unwrap(),
        ])
    };
    assert!(one(&done).status.success());
    let before = std::fs::read_to_string(done.join("metrics.csv")).unwrap();
    assert_usage_error(&one(&done), "already holds a run");
    assert_eq!(
        std::fs::read_to_string(done.join("metrics.csv")).unwrap(),
        before
    );
    // What a start that failed before its first iteration left does not block the same
    // command once the cause is gone.
    let half = tempdir("half-made");
    std::fs::create_dir_all(&half).unwrap();
    std::fs::write(half.join("config.toml"), "left by a failed start").unwrap();
    std::fs::write(half.join("learner.log"), "--- learner started ---").unwrap();
    let out = one(&half);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for dir in [empty, done, half] {
        std::fs::remove_dir_all(dir).unwrap();
    }
    std::fs::remove_file(file).unwrap();
}

#[test]
fn a_run_whose_actors_cannot_start_fails_with_one_line_instead_of_hanging() {
    let dir = tempdir("false-actors");
    let out = launcher(&[
        "--actors",
        "2",
        "--actor-cmd",
        "/bin/false",
        "--env",
        "fvrs-5-5-full",
        "--iterations",
        "3",
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success(), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let last = stderr.trim_end().lines().last().unwrap_or_default();
    assert!(
        last.contains("no actor is left") && last.contains("actor-0.log"),
        "{stderr}"
    );
    assert!(stderr.contains("restarting it in 0.1 s"), "{stderr}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_children_of_a_launcher_killed_with_sigkill_do_not_outlive_it() {
    let dir = tempdir("orphans");
    let mut run = testkit::ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_launcher"))
            .args([
                "--actors",
                "1",
                "--env",
                "fvrs-5-5-full",
                "--iterations",
                "100000",
            ])
            .arg("--run-dir")
            .arg(&dir)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null()),
    );
    let metrics = dir.join("metrics.csv");
    wait_for_rows(&metrics, 3, 60);
    let config = dir.join("config.toml");
    let children = || {
        let out = Command::new("pgrep")
            .args(["-f", "--", &format!("--config {}", config.display())])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).lines().count()
    };
    assert_eq!(children(), 2, "the learner and the actor run");
    run.kill().unwrap();
    run.wait().unwrap();
    // A generous bound: the learner checkpoints on its SIGTERM, then exits.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while children() > 0 {
        assert!(
            std::time::Instant::now() < deadline,
            "the launcher's children outlived it"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_closed_stderr_does_not_turn_an_error_into_a_panic() {
    use std::process::Stdio;
    // `launcher ... 2>&1 | head -0`: the reader is gone before the error is written.
    let mut child = testkit::ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_launcher"))
            .args(["--env", "pacman"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    drop(child.stderr.take());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(2), "{status:?}: 101 is a panic");
}

#[test]
fn two_actor_processes_train_pocman_and_the_metrics_match_the_single_process_run() {
    let dirs: Vec<_> = ["0", "2", "3"]
        .iter()
        .map(|n| tempdir(&format!("actors{n}")))
        .collect();
    for (n, dir) in ["0", "2", "3"].iter().zip(&dirs) {
        let out = launcher(&[
            "--actors",
            n,
            "--env",
            "pocman",
            "--iterations",
            "3",
            "--seed",
            "6",
            "--set",
            "sampling.steps_per_iteration=3000",
            "--run-dir",
            dir.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "--actors {n}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let deterministic = |dir: &std::path::Path| -> Vec<String> {
        std::fs::read_to_string(dir.join("metrics.csv"))
            .unwrap()
            .lines()
            .map(|l| l.split(',').take(17).collect::<Vec<_>>().join(","))
            .collect()
    };
    let single = deterministic(&dirs[0]);
    assert_eq!(single.len(), 4);
    assert_eq!(single, deterministic(&dirs[1]), "--actors 2");
    assert_eq!(single, deterministic(&dirs[2]), "--actors 3");
    // The actors ran as separate processes, each with its log.
    for id in 0..2 {
        let log = std::fs::read_to_string(dirs[1].join(format!("actor-{id}.log"))).unwrap();
        assert!(
            log.contains(&format!("actor {id} of run")) && log.contains("slots"),
            "{log}"
        );
    }
    for dir in dirs {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn exploration_over_actor_processes_matches_the_single_process_run() {
    let runs: Vec<_> = ["0", "1", "3"]
        .iter()
        .map(|n| {
            let dir = tempdir(&format!("explore{n}"));
            let out = launcher(&[
                "--actors",
                n,
                "--env",
                "fvrs-5-5-noise",
                "--iterations",
                "3",
                "--seed",
                "4",
                "--set",
                "sampling.steps_per_iteration=2000",
                "--set",
                "exploration.model=\"fac-cts\"",
                "--run-dir",
                dir.to_str().unwrap(),
            ]);
            assert!(
                out.status.success(),
                "--actors {n}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            dir
        })
        .collect();
    let single = testkit::deterministic_rows(&runs[0]);
    assert!(single[0].contains("explore/bonus_mean"), "{}", single[0]);
    assert_eq!(single.len(), 4);
    for (n, dir) in ["1", "3"].iter().zip(&runs[1..]) {
        assert_eq!(single, testkit::deterministic_rows(dir), "--actors {n}");
    }
    for dir in runs {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn an_actor_killed_mid_run_is_restarted_and_the_metrics_match_an_undisturbed_run() {
    let (calm, hit) = (tempdir("calm"), tempdir("hit"));
    let args = |dir: &std::path::Path| {
        vec![
            "--env".to_string(),
            "fvrs-5-5-noise".into(),
            "--iterations".into(),
            "60".into(),
            "--seed".into(),
            "8".into(),
            "--set".into(),
            "sampling.slot_lease_s=1".into(),
            "--run-dir".into(),
            dir.to_str().unwrap().to_string(),
        ]
    };
    let mut calm_args = vec!["--actors".to_string(), "0".into()];
    calm_args.extend(args(&calm));
    let out = Command::new(env!("CARGO_BIN_EXE_launcher"))
        .args(&calm_args)
        .output()
        .unwrap();
    assert!(out.status.success());
    let mut hit_args = vec!["--actors".to_string(), "2".into()];
    hit_args.extend(args(&hit));
    let run = testkit::ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_launcher"))
            .args(&hit_args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    );
    // Wait until the run is under way, then kill actor 0 without warning.
    let metrics = hit.join("metrics.csv");
    wait_for_rows(&metrics, 6, 60);
    // The pattern must not start with "--", or pkill reads it as an option.
    let pattern = format!(
        "actor --run-id [0-9]+ --actor-id 0 --config {}",
        hit.join("config.toml").display()
    );
    let killed = Command::new("pkill")
        .args(["-9", "-f", &pattern])
        .status()
        .unwrap();
    assert!(killed.success(), "actor 0 was running");
    let out = run.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("restarts 1"), "{stdout}");
    // The learner saw the restarted actor announce itself again.
    assert_eq!(last_value(&hit, "actors/restarts"), "1");
    let deterministic = |dir: &std::path::Path| -> Vec<String> {
        std::fs::read_to_string(dir.join("metrics.csv"))
            .unwrap()
            .lines()
            .map(|l| l.split(',').take(17).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_eq!(deterministic(&calm), deterministic(&hit));
    // The restart appended to actor 0's log: both starts are there.
    let log = std::fs::read_to_string(hit.join("actor-0.log")).unwrap();
    assert_eq!(log.matches("--- actor 0 started").count(), 2, "{log}");
    let learner_log = std::fs::read_to_string(hit.join("learner.log")).unwrap();
    assert!(
        learner_log.starts_with("--- learner started"),
        "{learner_log}"
    );
    assert!(
        !learner_log.contains('\u{1b}'),
        "no colour codes: {learner_log}"
    );
    for dir in [calm, hit] {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn a_dead_actors_slot_is_handed_out_again_at_once_not_after_its_lease() {
    let dir = tempdir("gone");
    // A lease the test would never outlive: only the death itself can free the slot.
    let run = testkit::ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_launcher"))
            .args([
                "--actors",
                "2",
                "--env",
                "fvrs-5-5-noise",
                "--iterations",
                "60",
            ])
            .args(["--set", "sampling.slot_lease_s=3600", "--run-dir"])
            .arg(&dir)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    );
    let metrics = dir.join("metrics.csv");
    let pattern = format!(
        "actor --run-id [0-9]+ --actor-id 0 --config {}",
        dir.join("config.toml").display()
    );
    // An actor killed between two slots holds none; three kills make it all but certain
    // that one of them takes a slot with it.
    for rows in [4, 14, 24] {
        wait_for_rows(&metrics, rows, 120);
        let killed = Command::new("pkill")
            .args(["-9", "-f", &pattern])
            .status()
            .unwrap();
        assert!(killed.success(), "actor 0 was running");
    }
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(run.wait_with_output().unwrap()));
    let out = rx
        .recv_timeout(std::time::Duration::from_secs(300))
        .expect("the run waited for the lease of the dead actor's slot");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(&metrics).unwrap().lines().count(),
        61
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn ctrl_c_stops_the_learner_and_the_actors_and_exits_130() {
    let dir = tempdir("ctrl-c");
    let run = testkit::ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_launcher"))
            .args([
                "--actors",
                "2",
                "--env",
                "fvrs-5-5-full",
                "--iterations",
                "100000",
            ])
            .arg("--run-dir")
            .arg(&dir)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    );
    let metrics = dir.join("metrics.csv");
    wait_for_rows(&metrics, 4, 60);
    let sent = Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let out = run.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The final checkpoint holds every iteration metrics.csv has a row for, and the
    // message says how many.
    let rows = std::fs::read_to_string(&metrics).unwrap().lines().count() as u64 - 1;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("(Ctrl-C or SIGTERM) after {rows} iterations")),
        "{stderr}"
    );
    assert!(
        dir.join(format!("checkpoints/iter-{rows:06}.safetensors"))
            .exists(),
        "no checkpoint after iteration {rows}: {:?} {}",
        std::fs::read_dir(dir.join("checkpoints"))
            .map(|d| d.map(|e| e.unwrap().file_name()).collect::<Vec<_>>()),
        std::fs::read_to_string(dir.join("learner.log")).unwrap_or_default()
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("launcher --resume"));
    let run_id = run_id_of(&out.stdout);
    assert_no_shared_memory_of(&run_id);
    // Nothing of the run is left running.
    let pattern = format!("--config {}", dir.join("config.toml").display());
    let alive = Command::new("pgrep")
        .args(["-f", "--", &pattern])
        .output()
        .unwrap();
    // pgrep exits 1 when nothing matches (2 would be a usage error).
    assert_eq!(
        alive.status.code(),
        Some(1),
        "left running: {}",
        String::from_utf8_lossy(&alive.stdout)
    );
    std::fs::remove_dir_all(dir).unwrap();
}

use testkit::{deterministic_rows as deterministic, last_value};

/// The run id the launcher printed ("run id ID: ...").
fn run_id_of(stdout: &[u8]) -> String {
    let text = String::from_utf8_lossy(stdout);
    text.lines()
        .find_map(|l| l.strip_prefix("run id "))
        .and_then(|rest| rest.split(':').next())
        .unwrap_or_else(|| panic!("no run id in {text}"))
        .to_string()
}

fn assert_no_shared_memory_of(run_id: &str) {
    let prefix = format!("cops_{run_id}_");
    let left: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.contains(&prefix))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

#[test]
fn a_learner_killed_mid_run_resumes_from_its_checkpoint_and_ends_with_the_same_metrics() {
    let (calm, hit) = (tempdir("resume-calm"), tempdir("resume-hit"));
    let args = |dir: &std::path::Path, actors: &str| {
        vec![
            "--actors".to_string(),
            actors.into(),
            "--env".into(),
            "fvrs-5-5-noise".into(),
            "--iterations".into(),
            "40".into(),
            "--seed".into(),
            "4".into(),
            "--set".into(),
            "checkpoint.every_iterations=3".into(),
            "--run-dir".into(),
            dir.to_str().unwrap().to_string(),
        ]
    };
    let out = Command::new(env!("CARGO_BIN_EXE_launcher"))
        .args(args(&calm, "0"))
        .output()
        .unwrap();
    assert!(out.status.success());
    let run = testkit::ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_launcher"))
            .args(args(&hit, "2"))
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    );
    let metrics = hit.join("metrics.csv");
    // Past a checkpoint (iteration 6) and in the middle of the next stretch.
    wait_for_rows(&metrics, 9, 60);
    let pattern = format!(
        "learner --run-id [0-9]+ --config {}",
        hit.join("config.toml").display()
    );
    let killed = Command::new("pkill")
        .args(["-9", "-f", &pattern])
        .status()
        .unwrap();
    assert!(killed.success(), "the learner was running");
    let out = run.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("resume with: launcher --resume {}", hit.display())),
        "{stderr}"
    );
    let rows_before = deterministic(&hit).len();
    assert!(
        rows_before < 41,
        "the learner finished before it was killed"
    );
    assert_no_shared_memory_of(&run_id_of(&out.stdout));

    let out = Command::new(env!("CARGO_BIN_EXE_launcher"))
        .arg("--resume")
        .arg(&hit)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("resumed from"), "{stdout}");
    // The resumed run used processes again, as the original did.
    assert!(hit.join("actor-1.log").exists());
    assert_eq!(deterministic(&calm), deterministic(&hit));
    for dir in [calm, hit] {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn two_runs_at_once_do_not_interfere_and_leave_no_shared_memory() {
    let args = |dir: &std::path::Path, actors: &str, seed: &str| {
        vec![
            "--actors".to_string(),
            actors.into(),
            "--env".into(),
            "rocksample-5-5".into(),
            "--iterations".into(),
            "8".into(),
            "--seed".into(),
            seed.into(),
            "--set".into(),
            "sampling.steps_per_iteration=3000".into(),
            "--run-dir".into(),
            dir.to_str().unwrap().to_string(),
        ]
    };
    let seeds = ["1", "2"];
    let together: Vec<_> = seeds
        .iter()
        .map(|s| tempdir(&format!("together-{s}")))
        .collect();
    let runs: Vec<_> = seeds
        .iter()
        .zip(&together)
        .map(|(seed, dir)| {
            testkit::ChildGuard::spawn(
                Command::new(env!("CARGO_BIN_EXE_launcher"))
                    .args(args(dir, "2", seed))
                    .stdout(std::process::Stdio::piped())
                    .stderr(std::process::Stdio::piped()),
            )
        })
        .collect();
    for (run, (seed, dir)) in runs.into_iter().zip(seeds.iter().zip(&together)) {
        let out = run.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "seed {seed}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_no_shared_memory_of(&run_id_of(&out.stdout));
        let alone = tempdir(&format!("alone-{seed}"));
        let out = launcher(
            &args(&alone, "0", seed)
                .iter()
                .map(String::as_str)
                .collect::<Vec<_>>(),
        );
        assert!(out.status.success());
        assert_eq!(deterministic(&alone), deterministic(dir), "seed {seed}");
        std::fs::remove_dir_all(alone).unwrap();
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn evolution_strategies_over_processes_match_the_single_process_run() {
    for algo in ["cem", "cma-es"] {
        let dirs: Vec<_> = ["0", "2"]
            .iter()
            .map(|n| tempdir(&format!("{algo}-actors{n}")))
            .collect();
        for (n, dir) in ["0", "2"].iter().zip(&dirs) {
            let out = launcher(&[
                "--actors",
                n,
                "--env",
                "fvrs-5-5-full",
                "--algo",
                algo,
                "--iterations",
                "4",
                "--seed",
                "3",
                "--run-dir",
                dir.to_str().unwrap(),
            ]);
            assert!(
                out.status.success(),
                "{algo} --actors {n}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let single = deterministic(&dirs[0]);
        assert_eq!(single.len(), 5);
        assert_eq!(single, deterministic(&dirs[1]), "{algo}");
        if algo == "cem" {
            // One episode per candidate.
            assert_eq!(last_value(&dirs[1], "rollout/episodes"), "100");
        }
        for dir in dirs {
            std::fs::remove_dir_all(dir).unwrap();
        }
    }
}

fn tiny_experiment() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/tiny-experiment.toml")
}

/// `launcher reproduce EXPERIMENT --results RESULTS EXTRA...`.
fn reproduce(experiment: &std::path::Path, results: &std::path::Path, extra: &[&str]) -> Output {
    let head = [
        "reproduce",
        experiment.to_str().unwrap(),
        "--results",
        results.to_str().unwrap(),
    ];
    launcher(&[&head[..], extra].concat())
}

fn assert_svg(path: &std::path::Path) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        text.starts_with("<svg") && text.trim_end().ends_with("</svg>"),
        "{} is not an SVG document",
        path.display()
    );
}

#[test]
fn reproduce_runs_a_tiny_experiment_into_a_table_and_figures() {
    let root = tempdir("sweep");
    let out = reproduce(&tiny_experiment(), &root, &["--jobs", "2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Not a terminal: a line per finished run instead of a bar, the last one at 4 of 4.
    let log = String::from_utf8_lossy(&out.stdout);
    let done: Vec<&str> = log.lines().filter(|l| l.contains(" done: ")).collect();
    assert_eq!(done.len(), 4, "{log}");
    assert!(
        done.iter()
            .any(|l| l.starts_with("run 4 of 4 done: fvrs-5-5-full__")),
        "{log}"
    );
    let dir = root.join("tiny-experiment");
    let table = std::fs::read_to_string(dir.join("table.md")).unwrap();
    assert!(
        table.contains("| cops-cg | ") && table.contains("| trpo | "),
        "{table}"
    );
    assert!(table.contains("[thesis 2.14 ± 0.08, p "), "{table}");
    let csv = std::fs::read_to_string(dir.join("table.csv")).unwrap();
    // Two metrics x two rows x one env, each over 2 seeds.
    assert_eq!(csv.lines().count(), 1 + 4, "{csv}");
    assert!(
        csv.lines()
            .skip(1)
            .all(|l| l.split(',').nth(3) == Some("2")),
        "{csv}"
    );
    for svg in ["rollout-disc_return_mean.svg", "policy-entropy.svg"] {
        assert_svg(&dir.join(svg));
    }
    // Each finished run keeps its config and compressed metrics, and no checkpoints.
    let run = dir.join("runs/fvrs-5-5-full__trpo__s2");
    assert!(run.join("config.toml").exists() && run.join("metrics.csv.gz").exists());
    assert!(!dir.join(".work/fvrs-5-5-full__trpo__s2").exists());
    // Its final policy is kept, and `eval` reads it there.
    let eval = launcher(&["eval", run.to_str().unwrap(), "--episodes", "50"]);
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let said = String::from_utf8_lossy(&eval.stdout);
    assert!(
        said.contains("policy.safetensors") && said.contains("after 4 iterations"),
        "{said}"
    );
    // Several runs: a line each, their spread, and a CSV line each; the same episodes give
    // the same figures.
    let other = dir.join("runs/fvrs-5-5-full__trpo__s1");
    let csv_path = root.join("eval.csv");
    let both = launcher(&[
        "eval",
        other.to_str().unwrap(),
        run.to_str().unwrap(),
        "--episodes",
        "50",
        "--csv",
        csv_path.to_str().unwrap(),
    ]);
    assert!(both.status.success(), "{both:?}");
    let said_both = String::from_utf8_lossy(&both.stdout);
    assert_eq!(said_both.lines().count(), 3, "{said_both}");
    assert_eq!(said_both.lines().nth(1), said.lines().next(), "{said_both}");
    assert!(
        said_both
            .lines()
            .nth(2)
            .unwrap()
            .starts_with("over 2 runs "),
        "{said_both}"
    );
    let eval_csv = std::fs::read_to_string(&csv_path).unwrap();
    let rows: Vec<Vec<&str>> = eval_csv.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 3, "{eval_csv}");
    assert_eq!(rows[0][0], "run");
    assert_eq!(rows[2][0], run.to_str().unwrap());
    assert_eq!(
        &rows[2][1..5],
        &["fvrs-5-5-full", "4", "50", "0"],
        "{eval_csv}"
    );
    // A CSV that cannot be written is named on one line before any episode runs.
    let nowhere = root.join("no-such-dir/eval.csv");
    assert_usage_error(
        &launcher(&[
            "eval",
            run.to_str().unwrap(),
            "--csv",
            nowhere.to_str().unwrap(),
        ]),
        "--csv",
    );
    // An evaluation that fails leaves an existing CSV as it was.
    std::fs::write(&csv_path, "kept\n").unwrap();
    let missing = root.join("no-such-run");
    let failed = launcher(&[
        "eval",
        run.to_str().unwrap(),
        missing.to_str().unwrap(),
        "--csv",
        csv_path.to_str().unwrap(),
    ]);
    assert!(!failed.status.success(), "{failed:?}");
    assert_eq!(std::fs::read_to_string(&csv_path).unwrap(), "kept\n");
    // And `plot` reads its compressed metrics.
    let plots = root.join("plots");
    let plot = launcher(&[
        "plot",
        run.to_str().unwrap(),
        "--out",
        plots.to_str().unwrap(),
    ]);
    assert!(
        plot.status.success(),
        "{}",
        String::from_utf8_lossy(&plot.stderr)
    );
    assert_svg(&plots.join("policy-entropy.svg"));
    // Run again: everything is skipped and the table is the same.
    let again = reproduce(&tiny_experiment(), &root, &[]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("0 runs done now, 4 were done before"));
    assert_eq!(
        std::fs::read_to_string(dir.join("table.md")).unwrap(),
        table
    );
    // --report-only with more seeds than have run: the table of what there is, nothing run.
    let partial = reproduce(
        &tiny_experiment(),
        &root,
        &["--seeds", "3", "--report-only"],
    );
    assert!(
        String::from_utf8_lossy(&partial.stdout).contains("0 runs done now, 4 were done before")
    );
    assert!(!dir.join("runs/fvrs-5-5-full__trpo__s3").exists());
    assert_eq!(
        std::fs::read_to_string(dir.join("table.md")).unwrap(),
        table
    );
    std::fs::remove_dir_all(root).unwrap();
}

#[test]
fn reproduce_copies_identical_runs_of_other_experiments_and_refuses_stale_ones() {
    let root = tempdir("sweep-reuse");
    let results = root.join("results");
    let first = reproduce(&tiny_experiment(), &results, &[]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    // A COPS-only key that TRPO never reads does not make its runs stale.
    let trpo = results.join("tiny-experiment/runs/fvrs-5-5-full__trpo__s1/config.toml");
    let config = std::fs::read_to_string(&trpo).unwrap();
    let changed = config.replace("line_search = \"beta\"", "line_search = \"eta\"");
    assert_ne!(config, changed);
    std::fs::write(&trpo, changed).unwrap();
    let again = reproduce(&tiny_experiment(), &results, &[]);
    let stdout = String::from_utf8_lossy(&again.stdout);
    assert!(
        again.status.success() && stdout.contains("0 runs done now, 4 were done before"),
        "{stdout}{}",
        String::from_utf8_lossy(&again.stderr)
    );
    // A second experiment whose COPS-CG cells for seeds 1 and 2 are the first one's.
    let text = std::fs::read_to_string(tiny_experiment())
        .unwrap()
        .replace("seeds = 2", "seeds = 3")
        .replace(r#"algos = ["cops-cg", "trpo"]"#, r#"algos = ["cops-cg"]"#);
    assert!(text.contains("seeds = 3") && !text.contains("\"trpo\""));
    let second = root.join("tiny-subset.toml");
    std::fs::write(&second, text).unwrap();
    let out = reproduce(&second, &results, &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout
            .contains("1 runs done now, 0 were done before, 2 copied from identical finished runs"),
        "{stdout}"
    );
    for seed in [1, 2] {
        let name = format!("fvrs-5-5-full__cops-cg__s{seed}");
        let (from, to) = (
            results.join("tiny-experiment/runs").join(&name),
            results.join("tiny-subset/runs").join(&name),
        );
        for file in ["metrics.csv.gz", "policy.safetensors"] {
            assert_eq!(
                std::fs::read(from.join(file)).unwrap(),
                std::fs::read(to.join(file)).unwrap(),
                "{file}"
            );
        }
        let source = std::fs::read_to_string(to.join("reused-from")).unwrap();
        assert_eq!(source.trim(), from.to_str().unwrap());
    }
    // The run it had to make is its own.
    assert!(
        !results
            .join("tiny-subset/runs/fvrs-5-5-full__cops-cg__s3/reused-from")
            .exists()
    );
    // A finished run made with other settings than the configs now give is refused, by key,
    // and nothing is deleted.
    let stale = results.join("tiny-subset/runs/fvrs-5-5-full__cops-cg__s3/config.toml");
    let config = std::fs::read_to_string(&stale).unwrap();
    let changed = config.replace("kl_bound = 0.005", "kl_bound = 0.02");
    assert_ne!(config, changed);
    std::fs::write(&stale, changed).unwrap();
    for extra in [&[][..], &["--report-only"][..]] {
        let out = reproduce(&second, &results, extra);
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("`algorithm.kl_bound` is 0.02 there, 0.005 now")
                && stderr.contains("move"),
            "{stderr}"
        );
        assert!(stale.exists());
    }
    std::fs::remove_dir_all(root).unwrap();
}

#[test]
fn a_shorter_variant_copies_a_reference_run_of_its_own_length_beside_longer_runs() {
    let root = tempdir("sweep-shorter");
    std::fs::create_dir_all(&root).unwrap();
    let results = root.join("results");
    let base = std::fs::read_to_string(tiny_experiment())
        .unwrap()
        .replace("seeds = 2", "seeds = 1")
        .replace(r#"algos = ["cops-cg", "trpo"]"#, r#"algos = ["cops-cg"]"#);
    let reference = root.join("tiny-reference.toml");
    std::fs::write(&reference, &base).unwrap();
    let first = reproduce(&reference, &results, &[]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    // 6 iterations a run, but the reference keeps its 4: copied, not run again.
    let longer = base
        .replace("iterations = 4", "iterations = 6")
        .replace("[thesis.cops-cg.", "[thesis.\"cops-cg/long\".");
    let variants = "[[variants]]\nname = \"ref\"\niterations = 4\n\
                    [[variants]]\nname = \"long\"\n";
    let file = root.join("tiny-longer.toml");
    std::fs::write(&file, format!("{longer}\n{variants}")).unwrap();
    let status = reproduce(&file, &results, &["--status"]);
    let said = String::from_utf8_lossy(&status.stdout);
    assert!(
        said.contains("0 finished, 0 under way, 1 to run, 1 to copy"),
        "{said}"
    );
    let out = reproduce(&file, &results, &[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("1 runs done now, 0 were done before, 1 copied"),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let runs = results.join("tiny-longer/runs");
    let rows = |run: &str| {
        let gz = std::fs::read(runs.join(run).join("metrics.csv.gz")).unwrap();
        let mut text = String::new();
        std::io::Read::read_to_string(&mut flate2::read::GzDecoder::new(&gz[..]), &mut text)
            .unwrap();
        text.lines().count() - 1
    };
    assert_eq!(rows("fvrs-5-5-full__cops-cg_ref__s1"), 4);
    assert!(
        runs.join("fvrs-5-5-full__cops-cg_ref__s1/reused-from")
            .exists()
    );
    assert_eq!(rows("fvrs-5-5-full__cops-cg_long__s1"), 6);
    let table = std::fs::read_to_string(results.join("tiny-longer/table.md")).unwrap();
    assert!(
        table.contains("6 iterations (ref: 4), 1 seed per cell"),
        "{table}"
    );
    // A variant longer than the experiment is a one-line error naming it.
    let bad = root.join("tiny-bad.toml");
    let text = format!(
        "{longer}\n{}",
        variants.replace("iterations = 4", "iterations = 7")
    );
    std::fs::write(&bad, text).unwrap();
    let out = reproduce(&bad, &results, &[]);
    assert_usage_error(
        &out,
        "variants `ref`: iterations = 7: give 1 to the experiment's 6",
    );
    std::fs::remove_dir_all(root).unwrap();
}

#[test]
fn a_longer_experiment_continues_the_kept_checkpoint_of_a_shorter_run() {
    let root = tempdir("sweep-continue");
    std::fs::create_dir_all(&root).unwrap();
    let results = root.join("results");
    // The value network too: its weights and optimizer must come back with the checkpoint.
    let base = std::fs::read_to_string(tiny_experiment())
        .unwrap()
        .replace("seeds = 2", "seeds = 1")
        .replace(r#"algos = ["cops-cg", "trpo"]"#, r#"algos = ["cops-cg"]"#)
        .replace(
            r#"sets = ["sampling.steps_per_iteration=1000"]"#,
            r#"sets = ["sampling.steps_per_iteration=1000", 'algorithm.baseline="value"', "algorithm.gae_lambda=0.95"]"#,
        );
    let short = format!("keep_checkpoint = true\n{base}");
    let short_file = root.join("tiny-short.toml");
    std::fs::write(&short_file, &short).unwrap();
    let first = reproduce(&short_file, &results, &[]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let cell = "fvrs-5-5-full__cops-cg__s1";
    let kept = results
        .join("tiny-short/runs")
        .join(cell)
        .join("checkpoints");
    assert!(kept.join("iter-000004.safetensors").exists());
    assert!(kept.join("iter-000004.state.toml").exists());
    // The same config for 7 iterations continues it rather than starting again.
    let long_file = root.join("tiny-long.toml");
    std::fs::write(
        &long_file,
        short.replace("iterations = 4", "iterations = 7"),
    )
    .unwrap();
    let status = reproduce(&long_file, &results, &["--status"]);
    let said = String::from_utf8_lossy(&status.stdout);
    assert!(
        said.contains("0 to run, 1 to continue from shorter finished runs")
            && said.contains("to continue: fvrs-5-5-full  cops-cg: seed 1"),
        "{said}"
    );
    let out = reproduce(&long_file, &results, &[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success()
            && stdout.contains("1 runs done now (1 continuing shorter finished runs)"),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The sweep's progress starts at the shorter run's end.
    let run = results.join("tiny-long/runs").join(cell);
    let from = std::fs::read_to_string(run.join("continued-from")).unwrap();
    assert!(
        from.contains("tiny-short") && from.contains("(iteration 4)"),
        "{from}"
    );
    assert!(run.join("checkpoints/iter-000007.safetensors").exists());
    // Its first 4 rows are the shorter run's, wall times included: they were not run again.
    let lines = |dir: &std::path::Path| {
        let gz = std::fs::read(dir.join("metrics.csv.gz")).unwrap();
        let mut text = String::new();
        std::io::Read::read_to_string(&mut flate2::read::GzDecoder::new(&gz[..]), &mut text)
            .unwrap();
        text.lines().map(String::from).collect::<Vec<_>>()
    };
    let (short_rows, long_rows) = (
        lines(&results.join("tiny-short/runs").join(cell)),
        lines(&run),
    );
    assert_eq!((short_rows.len(), long_rows.len()), (5, 8));
    assert_eq!(long_rows[..5], short_rows[..]);
    // What matters: the continued run is the run of 7 iterations from the start, value for
    // value (verify re-runs it from its config.toml in one process).
    let verify = launcher(&["verify", run.to_str().unwrap()]);
    let said = String::from_utf8_lossy(&verify.stdout);
    assert!(
        verify.status.success() && said.contains("7 iterations x"),
        "{said}{}",
        String::from_utf8_lossy(&verify.stderr)
    );
    // Without a kept checkpoint there is nothing to continue: the run starts from 0.
    std::fs::remove_dir_all(results.join("tiny-long")).unwrap();
    std::fs::remove_dir_all(&kept).unwrap();
    let status = reproduce(&long_file, &results, &["--status"]);
    assert!(
        String::from_utf8_lossy(&status.stdout).contains("1 to run"),
        "{}",
        String::from_utf8_lossy(&status.stdout)
    );
    std::fs::remove_dir_all(root).unwrap();
}

#[test]
fn a_variant_added_later_copies_the_cells_of_the_algorithms_that_do_not_read_it() {
    let root = tempdir("sweep-variant");
    std::fs::create_dir_all(&root).unwrap();
    let results = root.join("results");
    let file = root.join("tiny-variants.toml");
    let base = std::fs::read_to_string(tiny_experiment())
        .unwrap()
        .replace("seeds = 2", "seeds = 1")
        .replace("[thesis.cops-cg.", "[thesis.\"cops-cg/a\".");
    let one = format!("{base}\n[[variants]]\nname = \"a\"\nsets = []\n");
    std::fs::write(&file, &one).unwrap();
    let first = reproduce(&file, &results, &[]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    // A second variant changes a key that only COPS reads: TRPO's cell is the first one's.
    let two = format!(
        "{one}\n[[variants]]\nname = \"b\"\nsets = [\"algorithm.line_search=\\\"eta\\\"\"]\n"
    );
    std::fs::write(&file, two).unwrap();
    let status = reproduce(&file, &results, &["--status"]);
    let said = String::from_utf8_lossy(&status.stdout);
    assert!(
        said.contains("2 finished, 0 under way, 1 to run, 1 to copy from identical finished runs")
            && said.contains("to copy: fvrs-5-5-full  trpo/b: seed 1"),
        "{said}"
    );
    let out = reproduce(&file, &results, &[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success()
            && stdout.contains(
                "1 runs done now, 2 were done before, 1 copied from identical finished runs"
            ),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let runs = results.join("tiny-variants/runs");
    let (from, to) = (
        runs.join("fvrs-5-5-full__trpo_a__s1"),
        runs.join("fvrs-5-5-full__trpo_b__s1"),
    );
    assert_eq!(
        std::fs::read(from.join("metrics.csv.gz")).unwrap(),
        std::fs::read(to.join("metrics.csv.gz")).unwrap()
    );
    let source = std::fs::read_to_string(to.join("reused-from")).unwrap();
    assert_eq!(source.trim(), from.to_str().unwrap());
    // COPS-CG reads it, so its cell was run, and differs.
    let cops = runs.join("fvrs-5-5-full__cops-cg_b__s1");
    assert!(cops.join("metrics.csv.gz").exists() && !cops.join("reused-from").exists());
    let config = std::fs::read_to_string(cops.join("config.toml")).unwrap();
    assert!(config.contains("line_search = \"eta\""), "{config}");
    std::fs::remove_dir_all(root).unwrap();
}

#[test]
fn a_sweep_killed_in_the_middle_continues_and_ends_with_the_same_table() {
    let (calm, hit) = (tempdir("sweep-calm"), tempdir("sweep-hit"));
    let args = |root: &std::path::Path| {
        vec![
            "reproduce".to_string(),
            tiny_experiment().to_str().unwrap().to_string(),
            "--iterations".into(),
            "60".into(),
            "--jobs".into(),
            "1".into(),
            "--results".into(),
            root.to_str().unwrap().to_string(),
        ]
    };
    let out = Command::new(env!("CARGO_BIN_EXE_launcher"))
        .args(args(&calm))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut sweep = testkit::ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_launcher"))
            .args(args(&hit))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null()),
    );
    let runs = hit.join("tiny-experiment-it60/runs");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    // Once the first run is done, and the second has begun, kill it without warning.
    loop {
        let done = std::fs::read_dir(&runs).map_or(0, |d| {
            d.filter(|e| e.as_ref().unwrap().path().join("metrics.csv.gz").exists())
                .count()
        });
        let started =
            std::fs::read_dir(hit.join("tiny-experiment-it60/.work")).map_or(0, |d| d.count());
        if done >= 1 && started >= 1 {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the sweep did not get going"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    sweep.kill().unwrap();
    sweep.wait().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_launcher"))
        .args(args(&hit))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!stdout.contains(", 0 were done before"), "{stdout}");
    let table = |root: &std::path::Path| {
        std::fs::read_to_string(root.join("tiny-experiment-it60/table.csv")).unwrap()
    };
    assert_eq!(table(&calm), table(&hit));
    for root in [calm, hit] {
        std::fs::remove_dir_all(root).unwrap();
    }
}

#[test]
fn eval_and_plot_read_a_finished_run() {
    let dir = tempdir("eval");
    let out = launcher(&[
        "--env",
        "fvrs-5-5-full",
        "--iterations",
        "5",
        "--seed",
        "2",
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let eval = |episodes: &str| {
        let out = launcher(&["eval", dir.to_str().unwrap(), "--episodes", episodes]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let first = eval("300");
    assert!(
        first.contains("after 5 iterations")
            && first.contains("300 episodes: return")
            && first.contains("% ended in a terminal state"),
        "{first}"
    );
    assert_eq!(
        first,
        eval("300"),
        "the same seed gives the same evaluation"
    );
    // Through actor processes (what a custom env's evaluation runs): the same episodes,
    // sampled or greedy, over one actor or two.
    let actor = std::path::Path::new(env!("CARGO_BIN_EXE_launcher")).with_file_name("actor");
    let through_actors = |flags: &[&str]| {
        let mut args = vec!["eval", dir.to_str().unwrap(), "--episodes", "300"];
        args.extend(flags);
        let out = launcher(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let cmd = ["--actor-cmd", actor.to_str().unwrap()];
    assert_eq!(through_actors(&cmd), first);
    let greedy = through_actors(&["--greedy"]);
    assert!(greedy.contains("greedy") && greedy != first, "{greedy}");
    assert_eq!(
        through_actors(&[&cmd[..], &["--greedy", "--actors", "1"]].concat()),
        greedy
    );
    let out = launcher(&["plot", dir.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_svg(&dir.join("rollout-disc_return_mean.svg"));
    assert_svg(&dir.join("policy-entropy.svg"));
    // The legend names the run by what it is, not by its directory.
    let svg = std::fs::read_to_string(dir.join("policy-entropy.svg")).unwrap();
    assert!(svg.contains("fvrs-5-5-full cops-cg seed 2"), "legend");
    assert_usage_error(
        &launcher(&["plot", dir.to_str().unwrap(), "--metric", "nope"]),
        "nope",
    );
    let out = launcher(&["eval", "/nonexistent-run"]);
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn trace_draws_the_paths_of_a_pocman_policy() {
    let dir = tempdir("trace");
    let out = launcher(&[
        "--env",
        "pocman",
        "--iterations",
        "1",
        "--set",
        "sampling.steps_per_iteration=1000",
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    for (extra, file) in [
        (None, "trace.svg"),
        (Some("env.extra_ghost=true"), "trace-b.svg"),
    ] {
        let mut args = vec!["trace", dir.to_str().unwrap(), "--episodes", "5"];
        let target = dir.join(file);
        if let Some(set) = extra {
            args.extend(["--set", set]);
        }
        args.extend(["--out", target.to_str().unwrap()]);
        let out = launcher(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(stdout.contains("5 episodes, mean return"));
        // How the episodes went: what was eaten and how each ended.
        assert!(stdout.contains("per episode: ") && stdout.contains(" food eaten"));
        assert!(stdout.contains("ends: ") && stdout.contains("% cut at the horizon"));
        assert_svg(&target);
        // The moves are drawn as paths over the maze's wall rectangles.
        let svg = std::fs::read_to_string(&target).unwrap();
        assert!(
            svg.contains("<polyline") || svg.contains("<path"),
            "no moves drawn"
        );
    }
    let greedy = launcher(&[
        "trace",
        dir.to_str().unwrap(),
        "--episodes",
        "3",
        "--greedy",
        "--out",
        dir.join("greedy.svg").to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&greedy.stdout).contains("3 episodes (greedy), mean return"));
    std::fs::remove_dir_all(&dir).unwrap();
    // Another env is refused by name.
    let fvrs = tempdir("trace-fvrs");
    assert!(
        launcher(&[
            "--env",
            "fvrs-5-5-full",
            "--iterations",
            "1",
            "--run-dir",
            fvrs.to_str().unwrap()
        ])
        .status
        .success()
    );
    let out = launcher(&["trace", fvrs.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("Pocman"));
    std::fs::remove_dir_all(fvrs).unwrap();
}

#[test]
fn every_shipped_experiment_runs_at_tiny_scale() {
    // One seed, one iteration, small batches: the files, their variants and their reports
    // keep working (the thesis-scale runs are `launcher reproduce NAME`).
    let root = tempdir("every-experiment");
    for (name, _) in launcher::experiment::BUILTIN_EXPERIMENTS {
        let out = launcher(&[
            "reproduce",
            name,
            "--seeds",
            "1",
            "--iterations",
            "1",
            "--set",
            "sampling.steps_per_iteration=300",
            "--results",
            root.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        let table = stdout
            .lines()
            .find_map(|l| l.strip_prefix("table: "))
            .unwrap_or_else(|| panic!("{name}: {stdout}"));
        assert!(std::fs::read_to_string(table).unwrap().contains("| "));
        for line in stdout.lines().filter_map(|l| l.strip_prefix("figure: ")) {
            assert_svg(std::path::Path::new(line));
        }
    }
    std::fs::remove_dir_all(root).unwrap();
}

#[test]
fn help_names_every_env_id() {
    let out = launcher(&["--help"]);
    let help = String::from_utf8_lossy(&out.stdout).replace(char::is_whitespace, " ");
    for id in actor::ENV_IDS {
        assert!(
            help.split([' ', ',', '.']).any(|word| word == id),
            "`launcher --help` does not name {id}"
        );
    }
}

#[test]
fn reproduce_help_names_every_shipped_experiment() {
    // The help's list is written by hand beside BUILTIN_EXPERIMENTS; this keeps them together.
    let out = launcher(&["reproduce", "--help"]);
    let help = String::from_utf8_lossy(&out.stdout).replace(char::is_whitespace, " ");
    for (name, _) in launcher::experiment::BUILTIN_EXPERIMENTS {
        assert!(
            help.split([' ', ',']).any(|word| word == name),
            "`reproduce --help` does not name {name}: {help}"
        );
    }
}

#[test]
fn reproduce_only_runs_the_picked_cells_and_names_a_bad_pick() {
    let root = tempdir("sweep-only");
    let picked = reproduce(
        &tiny_experiment(),
        &root,
        &["--only", "algo=trpo", "--only", "seed=2"],
    );
    assert!(
        picked.status.success(),
        "{}",
        String::from_utf8_lossy(&picked.stderr)
    );
    assert!(
        String::from_utf8_lossy(&picked.stdout).contains("4 runs, 1 of them picked by --only"),
        "{}",
        String::from_utf8_lossy(&picked.stdout)
    );
    let runs = root.join("tiny-experiment/runs");
    let names: Vec<String> = std::fs::read_dir(&runs)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["fvrs-5-5-full__trpo__s2"]);
    // The table shows what has run.
    let table = std::fs::read_to_string(root.join("tiny-experiment/table.md")).unwrap();
    assert!(table.contains("| trpo | "), "{table}");
    // --status says what is finished, under way (here a started run's directory with two
    // iterations of metrics) and to run, and changes nothing.
    let started = root.join("tiny-experiment/.work/fvrs-5-5-full__cops-cg__s1");
    std::fs::create_dir_all(&started).unwrap();
    std::fs::write(started.join("config.toml"), "").unwrap();
    std::fs::write(started.join("metrics.csv"), "iteration\n0\n1\n").unwrap();
    let status = reproduce(&tiny_experiment(), &root, &["--status"]);
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(status.status.success(), "{text}");
    for line in [
        ": 4 runs in ",
        ": 1 finished, 1 under way, 2 to run",
        "under way: fvrs-5-5-full__cops-cg__s1 (2 of 4 iterations)",
        "to run: fvrs-5-5-full  cops-cg: seed 2",
        "to run: fvrs-5-5-full  trpo: seed 1",
        // Judged by the one finished run (trpo, seed 2): its own cell for trpo's seed 1,
        // its env for cops-cg's two.
        "3 runs judged by the wall times of finished runs: 1 by their own cell's, 2 by their env's)",
    ] {
        assert!(text.contains(line), "{line:?} in {text}");
    }
    std::fs::remove_dir_all(&started).unwrap();
    assert_eq!(std::fs::read_dir(&runs).unwrap().count(), 1);
    // A value the sweep does not have is a one-line error naming it; nothing runs.
    let bad = reproduce(&tiny_experiment(), &root, &["--only", "algo=tnpg"]);
    assert_usage_error(&bad, "`tnpg` is not in this sweep (it has: cops-cg, trpo)");
    assert_eq!(std::fs::read_dir(&runs).unwrap().count(), 1);
    // The whole sweep later runs only the rest.
    let rest = reproduce(&tiny_experiment(), &root, &[]);
    assert!(
        String::from_utf8_lossy(&rest.stdout).contains("3 runs done now, 1 were done before"),
        "{}",
        String::from_utf8_lossy(&rest.stdout)
    );
    std::fs::remove_dir_all(root).unwrap();
}

#[test]
fn two_short_soaks_at_once_end_identical_to_their_undisturbed_runs_and_leave_nothing() {
    // The short form of `launcher soak` (docs/testing.md reports a full one): about 10 actor
    // kills, a learner kill and a resume, a stop; two at once must not disturb each other.
    let soaks: Vec<_> = [(1, "fvrs-5-5-full"), (2, "fvrs-5-5-noise")]
        .into_iter()
        .map(|(seed, env)| {
            let out = tempdir(&format!("soak-{seed}"));
            let child = testkit::ChildGuard::spawn(
                Command::new(env!("CARGO_BIN_EXE_launcher"))
                    .args(["soak", "--env", env, "--actors", "2", "--iterations", "30"])
                    .args([
                        "--actor-kills",
                        "10",
                        "--learner-kills",
                        "1",
                        "--stops",
                        "1",
                    ])
                    .args(["--seed", &seed.to_string(), "--out"])
                    .arg(&out)
                    .stdout(std::process::Stdio::piped())
                    .stderr(std::process::Stdio::piped()),
            );
            (out, child)
        })
        .collect();
    for (out, child) in soaks {
        let result = child.wait_with_output().unwrap();
        let stdout = String::from_utf8_lossy(&result.stdout);
        assert!(
            result.status.success(),
            "{stdout}\n{}",
            String::from_utf8_lossy(&result.stderr)
        );
        assert!(
            stdout.contains("identical to the undisturbed run: yes (30 iterations"),
            "{stdout}"
        );
        assert!(stdout.contains("1 learner kills (of 1)"), "{stdout}");
        assert!(
            stdout.contains("files left in /dev/shm and /tmp/iceoryx2: 0"),
            "{stdout}"
        );
        std::fs::remove_dir_all(out).unwrap();
    }
}

#[test]
fn verify_finds_a_run_identical_to_its_record_and_names_a_changed_value() {
    let dir = tempdir("verify");
    let out = launcher(&[
        "--env",
        "fvrs-5-5-full",
        "--iterations",
        "4",
        "--seed",
        "3",
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{out:?}");
    let ok = launcher(&["verify", dir.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success(), "{ok:?}");
    assert!(
        stdout.contains("4 iterations x 17 deterministic columns identical"),
        "{stdout}"
    );
    // One deterministic value of the last row changed by one unit in the last place.
    let path = dir.join("metrics.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let header: Vec<&str> = lines[0].split(',').collect();
    let column = header.iter().position(|h| *h == "policy/entropy").unwrap();
    let mut values: Vec<String> = lines[4].split(',').map(String::from).collect();
    let entropy: f64 = values[column].parse().unwrap();
    values[column] = f64::from_bits(entropy.to_bits() + 1).to_string();
    lines[4] = values.join(",");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let bad = launcher(&["verify", dir.to_str().unwrap(), "--iterations", "4"]);
    assert_eq!(bad.status.code(), Some(1), "{bad:?}");
    let stdout = String::from_utf8_lossy(&bad.stdout);
    assert!(
        stdout.contains("differs at iteration 3, `policy/entropy`"),
        "{stdout}"
    );
    // A directory that holds no run is refused on one line.
    let none = launcher(&["verify", dir.join("nope").to_str().unwrap()]);
    assert_usage_error(&none, "not a finished run");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn committed_exploration_runs_still_verify_from_the_symbols_the_actors_send() {
    // Protocol 4 moved the models from reading the policy input to the observation symbols
    // the envs declare; on FVRS and RockSample's timestep model they see what they saw, so
    // the bonuses, and every deterministic value, of the committed runs are unchanged.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let runs = [
        "results/table-4.2/runs/fvrs-5-7-noise__cops-cg_cts-timestep__s1",
        "results/table-4.2/runs/fvrs-5-7-noise__cops-cg_fac-cts__s1",
        "results/table-4.1/runs/rocksample-5-5__cops-cg_cts-timestep__s1",
    ];
    let mut args = vec!["verify", "--iterations", "2"];
    let paths: Vec<String> = runs
        .iter()
        .map(|r| root.join(r).to_string_lossy().into_owned())
        .collect();
    args.extend(paths.iter().map(String::as_str));
    let out = launcher(&args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout} {out:?}");
    assert_eq!(
        stdout
            .matches("2 iterations x 22 deterministic columns identical")
            .count(),
        3,
        "{stdout}"
    );
}
