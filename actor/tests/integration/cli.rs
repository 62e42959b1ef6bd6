use std::process::{Command, Output};

fn actor(args: &[&str]) -> Output {
    actor_with_threads(args, None)
}

fn actor_with_threads(args: &[&str], threads: Option<usize>) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_actor"));
    cmd.args(args);
    if let Some(t) = threads {
        cmd.env("RAYON_NUM_THREADS", t.to_string());
    }
    cmd.output().expect("the actor binary runs")
}

fn json(output: &Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "exit {:?}: {}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("one JSON object")
}

/// Asserts exit code 2 and a one-line error mentioning `needle`.
fn assert_usage_error(output: &Output, needle: &str) {
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(needle),
        "{stderr:?} should mention {needle:?}"
    );
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr:?}");
}

#[test]
fn info_prints_the_spec_as_json() {
    let v = json(&actor(&["info", "--env", "fvrs-7-8-noise", "--json"]));
    assert_eq!(v["env"], "fvrs-7-8-noise");
    assert_eq!(v["input_dim"], 134);
    assert_eq!(v["n_actions"], 5);
    assert_eq!(v["discount"], 0.95);
    assert_eq!(v["horizon"], 50);
    assert_eq!(v["reward_scale"], 0.1);
}

#[test]
fn info_in_text_names_every_field() {
    let out = actor(&["info", "--env", "pocman"]);
    let text = String::from_utf8(out.stdout).unwrap();
    for field in [
        "input_dim",
        "210",
        "n_actions",
        "discount",
        "horizon",
        "reward_scale",
    ] {
        assert!(text.contains(field), "{text}");
    }
}

#[test]
fn an_unknown_env_is_a_one_line_error_listing_the_valid_ids_with_exit_code_2() {
    let out = actor(&["info", "--env", "pacman"]);
    assert_usage_error(&out, "unknown env id `pacman`");
    let stderr = String::from_utf8_lossy(&out.stderr);
    for id in actor::ENV_IDS {
        assert!(stderr.contains(id), "{stderr}");
    }
    assert_usage_error(
        &actor(&[
            "rollout",
            "--env",
            "x",
            "--policy",
            "legal",
            "--episodes",
            "1",
            "--seed",
            "1",
        ]),
        "valid ids",
    );
}

#[test]
fn bad_options_and_flags_are_refused_by_name() {
    assert_usage_error(
        &actor(&["info", "--env", "pocman", "--set", "bogus=1"]),
        "bogus",
    );
    assert_usage_error(
        &actor(&["info", "--env", "pocman", "--set", "edge=stay"]),
        "edge",
    );
    assert_usage_error(
        &actor(&["info", "--env", "pocman", "--set", "ghosts"]),
        "KEY=VALUE",
    );
    assert_usage_error(
        &actor(&["info", "--env", "pocman", "--set", "ghosts=x"]),
        "ghosts",
    );
    let zero = [
        "rollout",
        "--env",
        "pocman",
        "--policy",
        "legal",
        "--episodes",
        "0",
        "--seed",
        "1",
    ];
    assert_eq!(actor(&zero).status.code(), Some(2));
    let bad_policy = [
        "rollout",
        "--env",
        "pocman",
        "--policy",
        "smart",
        "--episodes",
        "1",
        "--seed",
        "1",
    ];
    assert_eq!(actor(&bad_policy).status.code(), Some(2));
}

#[test]
fn options_reach_the_environment() {
    let v = json(&actor(&[
        "info",
        "--env",
        "pocman",
        "--set",
        "history_length=4",
        "--set",
        "smell=manhattan",
        "--set",
        "extra_ghost=true",
        "--json",
    ]));
    assert_eq!(v["input_dim"], 56);
}

#[test]
fn rollout_prints_every_key_and_east_exits_the_grid() {
    let v = json(&actor(&[
        "rollout",
        "--env",
        "fvrs-5-5-full",
        "--policy",
        "east",
        "--episodes",
        "20",
        "--seed",
        "3",
        "--json",
    ]));
    let keys = [
        "env",
        "policy",
        "episodes",
        "seed",
        "horizon",
        "return_mean",
        "return_stderr",
        "disc_return_mean",
        "disc_return_stderr",
        "length_mean",
        "length_stderr",
        "terminated_frac",
    ];
    let object = v.as_object().unwrap();
    assert_eq!(object.len(), keys.len(), "{v}");
    for key in keys {
        assert!(object.contains_key(key), "{key} missing from {v}");
    }
    assert_eq!(v["policy"], "east");
    assert_eq!(v["horizon"], 25);
    assert_eq!(v["length_mean"], 5.0);
    assert_eq!(v["length_stderr"], 0.0);
    assert_eq!(v["terminated_frac"], 1.0);
    // +10 scaled by 0.1, found after 5 steps: 1.0 undiscounted, 0.95^4 discounted.
    assert!((v["return_mean"].as_f64().unwrap() - 1.0).abs() < 1e-6);
    assert!((v["disc_return_mean"].as_f64().unwrap() - 0.95f64.powi(4)).abs() < 1e-6);
}

#[test]
fn the_horizon_flag_caps_episodes_and_zero_removes_the_cap() {
    let capped = json(&actor(&[
        "rollout",
        "--env",
        "fvrs-5-5-full",
        "--policy",
        "random",
        "--episodes",
        "500",
        "--seed",
        "1",
        "--horizon",
        "3",
        "--json",
    ]));
    assert_eq!(capped["horizon"], 3);
    assert!(capped["length_mean"].as_f64().unwrap() <= 3.0);
    assert!(capped["terminated_frac"].as_f64().unwrap() < 1.0);
    let uncapped = json(&actor(&[
        "rollout",
        "--env",
        "pocman",
        "--policy",
        "legal",
        "--episodes",
        "50",
        "--seed",
        "1",
        "--horizon",
        "0",
        "--json",
    ]));
    assert_eq!(uncapped["horizon"], 0);
    assert_eq!(uncapped["terminated_frac"], 1.0);
}

#[test]
fn rollouts_give_the_same_numbers_whatever_the_thread_count() {
    let args = [
        "rollout",
        "--env",
        "pocman",
        "--policy",
        "random",
        "--episodes",
        "3000",
        "--seed",
        "12",
        "--json",
    ];
    let one = actor_with_threads(&args, Some(1));
    let two = actor_with_threads(&args, Some(2));
    let five = actor_with_threads(&args, Some(5));
    assert!(one.status.success());
    assert_eq!(one.stdout, two.stdout);
    assert_eq!(one.stdout, five.stdout);
    let other_seed = actor_with_threads(
        &[
            "rollout",
            "--env",
            "pocman",
            "--policy",
            "random",
            "--episodes",
            "3000",
            "--seed",
            "13",
            "--json",
        ],
        Some(2),
    );
    assert_ne!(one.stdout, other_seed.stdout);
}

#[test]
fn help_lists_every_env_id() {
    let out = actor(&["--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    for id in actor::ENV_IDS {
        assert!(text.contains(id), "actor --help lacks {id}");
    }
}
