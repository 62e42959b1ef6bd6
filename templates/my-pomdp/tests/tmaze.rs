//! The T-maze's dynamics as its module doc states them, and COPS learning to remember the
//! sign (in one process, through the launcher's library).

use actor::Env;
use actor::rollout::{ActionChoice, MeanStderr, run_network_episodes};
use my_pomdp::*;
use protocol::stream_rng;

fn newest_row(env: &TMaze) -> Vec<f32> {
    let mut input = vec![0.0; env.spec().input_dim];
    env.write_input(&mut input);
    input[..4].to_vec()
}

#[test]
fn the_sign_shows_at_the_start_only_and_the_right_turn_pays() {
    for seed in 0..20 {
        let mut env = TMaze::new();
        let mut rng = stream_rng(seed, &[]);
        env.reset(&mut rng);
        let sign = if env.goal_up() { SIGN_UP } else { SIGN_DOWN };
        assert_eq!(env.symbol().observation, sign);
        assert_eq!(newest_row(&env)[sign as usize], 1.0);
        // A turn in the corridor bumps into a wall: no move, the step's cost.
        env.step(FORWARD, &mut rng);
        let bump = env.step(UP, &mut rng);
        assert_eq!(
            (bump.reward, bump.terminated, env.position()),
            (STEP, false, 1)
        );
        assert_eq!(env.symbol().observation, IN_CORRIDOR);
        for _ in 0..CORRIDOR {
            env.step(FORWARD, &mut rng);
        }
        assert_eq!(env.symbol().observation, AT_JUNCTION);
        // Forward at the junction stays there; the input still shows the sign, oldest.
        env.step(FORWARD, &mut rng);
        assert_eq!(env.position(), CORRIDOR + 1);
        let right = if env.goal_up() { UP } else { DOWN };
        let mut wrong_env = env.clone();
        let end = env.step(right, &mut rng);
        assert_eq!(
            (end.reward, end.terminated, end.truncated),
            (GOAL, true, false)
        );
        let wrong = wrong_env.step(UP + DOWN - right, &mut rng);
        assert_eq!((wrong.reward, wrong.terminated), (WRONG_TURN, true));
    }
}

#[test]
fn the_input_holds_the_window_of_observations_and_the_horizon_cuts() {
    let mut env = TMaze::new();
    let mut rng = stream_rng(7, &[]);
    env.reset(&mut rng);
    for _ in 0..CORRIDOR + 1 {
        env.step(FORWARD, &mut rng);
    }
    // Walking straight, the sign is the oldest of the WINDOW rows at the junction.
    let mut input = vec![0.0; env.spec().input_dim];
    env.write_input(&mut input);
    let rows: Vec<usize> = input
        .chunks(4)
        .map(|r| r.iter().position(|&v| v == 1.0).unwrap())
        .collect();
    let sign = if env.goal_up() { 0 } else { 1 };
    assert_eq!(rows, [3, 2, 2, 2, 2, sign]);
    env.reset(&mut rng);
    let mut steps = 0;
    loop {
        steps += 1;
        let s = env.step(BACK, &mut rng);
        if s.truncated {
            break;
        }
        assert!(!s.terminated);
    }
    assert_eq!(steps, 30);
}

#[test]
fn cops_learns_to_remember_the_sign() {
    use launcher::config::{Overrides, compose_for};
    let env = TMaze::new();
    let dir = std::env::temp_dir().join(format!("my-pomdp-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let overrides = Overrides {
        iterations: Some(150),
        seed: Some(1),
        ..Overrides::default()
    }
    .with_config_file(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("my-pomdp.toml"))
    .unwrap();
    let config = compose_for(&overrides, env.spec()).unwrap();
    launcher::run::create_run_dir(&dir, &config).unwrap();
    let rows =
        launcher::run::train_env_in_process(env.clone(), &config, &dir, 2, |_, _| {}).unwrap();
    assert_eq!(rows.len(), 150);
    assert!(rows[149].exploration.is_some_and(|e| e.bonus_mean > 0.0));
    let (network, policy) = launcher::eval::policy_for(&dir, env.spec()).unwrap();
    let episodes = run_network_episodes(
        &env,
        &network,
        &policy.params,
        1000,
        5,
        ActionChoice::Greedy,
    );
    let greedy = MeanStderr::of(episodes.iter().map(|e| e.undiscounted_return));
    // Forgetting the sign scores 0.5 * 4 - 0.5 * 1 - 0.5 = 1.0 at best; remembering, 3.5.
    assert!(
        greedy.mean > 2.5,
        "greedy return {} +- {}",
        greedy.mean,
        greedy.stderr
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
