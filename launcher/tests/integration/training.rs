use launcher::config::{Overrides, RunConfig, compose};
use launcher::run::{InProcessRun, train_in_process};
use learner::Algo;
use learner::metrics::TrainMetrics;

fn config(env: &str, algo: Algo, iterations: u64, seed: u64, sets: &[&str]) -> RunConfig {
    compose(&Overrides {
        env: Some(env.into()),
        algo: Some(algo),
        iterations: Some(iterations),
        seed: Some(seed),
        sets: sets.iter().map(|s| s.to_string()).collect(),
        ..Overrides::default()
    })
    .unwrap()
}

/// The rows as `metrics.csv` writes them (NaN compares equal to itself there).
fn text(rows: &[TrainMetrics]) -> Vec<Vec<String>> {
    rows.iter()
        .map(|r| {
            let mut v = r.values();
            v.extend(r.exploration_values().unwrap_or_default());
            v
        })
        .collect()
}

fn train(c: &RunConfig, threads: usize) -> Vec<TrainMetrics> {
    let dir = tempdir();
    train_in_process(c, &dir, threads, |_, _| {}).unwrap()
}

fn tempdir() -> testkit::ScratchDir {
    testkit::ScratchDir::created("training", "run")
}

/// The mean over the last 10 iterations of `rollout/disc_return_mean`.
fn final_return(rows: &[TrainMetrics]) -> f64 {
    let tail = &rows[rows.len() - 10..];
    tail.iter().map(|r| r.disc_return_mean).sum::<f64>() / 10.0
}

#[test]
fn deterministic_metrics_do_not_depend_on_the_number_of_actors() {
    for (env, algo, sets) in [
        (
            "fvrs-5-5-noise",
            Algo::CopsCg,
            vec!["algorithm.baseline=\"linear\""],
        ),
        (
            "pocman",
            Algo::Trpo,
            vec!["sampling.steps_per_iteration=2000"],
        ),
        ("rocksample-5-5", Algo::Vpg, vec![]),
        (
            "rocksample-5-5",
            Algo::Rwr,
            vec!["sampling.steps_per_iteration=2000"],
        ),
        (
            "fvrs-5-5-noise",
            Algo::CopsGd,
            vec!["sampling.steps_per_iteration=2000"],
        ),
        ("fvrs-5-5-full", Algo::Cem, vec![]),
        ("fvrs-5-5-full", Algo::CmaEs, vec![]),
    ] {
        let c = config(env, algo, 4, 7, &sets);
        let one = text(&train(&c, 1));
        assert_eq!(one, text(&train(&c, 3)), "{env}");
        assert_eq!(one, text(&train(&c, 1)), "{env}: the same seed twice");
        assert_ne!(
            one,
            text(&train(&config(env, algo, 4, 8, &sets), 2)),
            "{env}: another seed"
        );
    }
}

#[test]
fn the_keys_an_algorithm_does_not_read_do_not_change_its_run() {
    let changed = [
        "algorithm.entropy_loss_bound=0.5",
        "algorithm.line_search=\"eta\"",
        "algorithm.eta_floor=\"none\"",
        "algorithm.dual_start=\"cold\"",
        "algorithm.entropy_loss_bound_end=0.05",
        "algorithm.entropy_loss_decay_iterations=2",
    ];
    for algo in Algo::ALL {
        let unread = algo.unread_keys();
        if unread.is_empty() {
            continue;
        }
        assert_eq!(unread.len(), changed.len());
        let sets = ["sampling.steps_per_iteration=1000"];
        let plain = config("fvrs-5-5-full", algo, 3, 3, &sets);
        let mut other_sets: Vec<&str> = sets.to_vec();
        other_sets.extend(changed);
        let other = config("fvrs-5-5-full", algo, 3, 3, &other_sets);
        for key in unread {
            // Optional keys are absent from the resolved table when not set.
            let (a, b) = (
                toml::Table::try_from(&plain.algorithm)
                    .unwrap()
                    .get(*key)
                    .cloned(),
                toml::Table::try_from(&other.algorithm)
                    .unwrap()
                    .get(*key)
                    .cloned(),
            );
            assert_ne!(a, b, "{algo:?}: {key} was not changed");
        }
        assert_eq!(
            text(&train(&plain, 1)),
            text(&train(&other, 1)),
            "{algo:?} depends on one of {unread:?}"
        );
    }
    // COPS-CG does read them: the same change changes its run.
    let sets = ["sampling.steps_per_iteration=1000"];
    let mut other_sets: Vec<&str> = sets.to_vec();
    other_sets.extend(changed);
    assert_ne!(
        text(&train(
            &config("fvrs-5-5-full", Algo::CopsCg, 3, 3, &sets),
            1
        )),
        text(&train(
            &config("fvrs-5-5-full", Algo::CopsCg, 3, 3, &other_sets),
            1
        ))
    );
}

#[test]
fn cops_reads_kappa_from_its_schedule_each_iteration() {
    // kappa 0.001 -> 0.05 over 3 iterations against kappa fixed at 0.001: the first
    // iteration is the fixed run's (the schedule starts there), the second is not.
    let sets = [
        "sampling.steps_per_iteration=1000",
        "algorithm.entropy_loss_bound=0.001",
    ];
    let fixed = train(&config("fvrs-5-5-full", Algo::CopsCg, 2, 3, &sets), 1);
    let mut scheduled_sets = sets.to_vec();
    scheduled_sets.extend([
        "algorithm.entropy_loss_bound_end=0.05",
        "algorithm.entropy_loss_decay_iterations=3",
    ]);
    let scheduled = train(
        &config("fvrs-5-5-full", Algo::CopsCg, 2, 3, &scheduled_sets),
        1,
    );
    assert_eq!(text(&fixed[..1]), text(&scheduled[..1]));
    assert_ne!(text(&fixed[1..2]), text(&scheduled[1..2]));
    // The values on the way: the unit test in learner::config.
}

/// The always-East policy's discounted return on fvrs-5-5-full (reward 1 after 5 steps).
const EAST: f64 = 0.81;

#[test]
fn cops_cg_learns_fvrs_5_5_full_beyond_the_east_policy() {
    // 300 of Table 3.1's 600 iterations: COPS-CG starts slowly (docs/findings.md), and by
    // 300 its seeds 1-3 are at 1.35-1.63 in Table 3.1's runs, well past the East policy.
    let finals: Vec<f64> = (1..=3)
        .map(|seed| {
            final_return(&train(
                &config("fvrs-5-5-full", Algo::CopsCg, 300, seed, &[]),
                2,
            ))
        })
        .collect();
    let mean = finals.iter().sum::<f64>() / 3.0;
    assert!(mean >= 1.0, "COPS-CG after 300 iterations: {finals:?}");
}

#[test]
fn trpo_learns_fvrs_5_5_full_beyond_the_east_policy() {
    let finals: Vec<f64> = (1..=3)
        .map(|seed| {
            final_return(&train(
                &config("fvrs-5-5-full", Algo::Trpo, 150, seed, &[]),
                2,
            ))
        })
        .collect();
    let mean = finals.iter().sum::<f64>() / 3.0;
    assert!(mean >= 1.0, "TRPO after 150 iterations: {finals:?}");
}

#[test]
fn returns_discounted_from_the_start_change_the_update_but_not_the_reported_return() {
    // The option reweighs the advantages only: iteration 0 samples the same episodes (the
    // same logged returns), and its update, hence everything after, differs.
    let rows = |sets: &[&str]| train(&config("fvrs-5-5-full", Algo::CopsCg, 3, 1, sets), 1);
    let (step, start) = (rows(&[]), rows(&["algorithm.discount_from=\"start\""]));
    assert_eq!(step[0].disc_return_mean, start[0].disc_return_mean);
    assert!(step[0].kl.is_finite() && start[0].kl.is_finite());
    assert_ne!(step[0].kl, start[0].kl);
    assert_ne!(step[2].disc_return_mean, start[2].disc_return_mean);
}

#[test]
fn when_the_actor_threads_end_the_run_fails_with_their_reason_instead_of_waiting() {
    // Actors that give up on a learner silent for 1 ms end while it is busy elsewhere (here,
    // asleep). Before the in-process transport noticed, the learner then waited forever.
    let c = config("fvrs-5-5-full", Algo::CopsCg, 1, 1, &[]);
    let timeouts = actor::runtime::ActorTimeouts {
        work: std::time::Duration::from_millis(1),
        weights: std::time::Duration::from_millis(1),
        learner_silence: std::time::Duration::ZERO,
    };
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut run = InProcessRun::start_with(&c, 2, timeouts).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(300));
        let _ = tx.send(run.collect().map(|_| ()).map_err(|e| format!("{e:#}")));
    });
    let outcome = rx
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("the run hung after its actors ended");
    let e = outcome.expect_err("no actor was left to sample");
    assert!(
        e.contains("actor-0: ")
            && e.contains("actor-1: ")
            && e.contains("no answer from the learner"),
        "{e}"
    );
}

#[test]
fn cops_cg_with_the_advantages_flipped_learns_to_do_worse() {
    // The same loop as training, but the learner sees negated rewards: returns and centred
    // advantages flip sign, so the update must climb the wrong way, steadily (the true
    // return falls by 19-28 in 75 iterations on seeds 1-3, where the right sign gains). A
    // learner that ignored the advantages' sign would not. The returns compared are the
    // true ones.
    let mut falls = Vec::new();
    for seed in 1..=3 {
        // On the spec's penalty of -100, whose scale the thresholds were measured on.
        let c = config(
            "fvrs-5-5-full",
            Algo::CopsCg,
            75,
            seed,
            &["env.penalty=-100.0"],
        );
        let mut run = InProcessRun::start(&c, 2).unwrap();
        let mut true_returns = Vec::new();
        for _ in 0..c.run.iterations {
            let mut batches = run.collect().unwrap();
            for b in &mut batches {
                for r in &mut b.rewards {
                    *r = -*r;
                }
            }
            let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
            let row = run.learner_mut().step(&views);
            true_returns.push(-row.disc_return_mean);
        }
        run.finish().unwrap();
        let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
        let last = true_returns.len() - 10;
        falls.push(mean(&true_returns[..10]) - mean(&true_returns[last..]));
    }
    assert!(
        falls.iter().all(|&f| f > 15.0),
        "flipped COPS-CG, fall of the true return from iterations 0-9 to 65-74: {falls:?}"
    );
}

#[test]
fn with_a_wide_kl_bound_the_eta_floor_keeps_cops_learning_where_the_literal_rule_stalls() {
    // docs/algorithms.md Section 3.4: with kl_bound = 0.02 the dual's eta reaches its lower bound,
    // w_beta / eta explodes, only theta-only steps pass and push the policy back to uniform.
    // The scenario is the spec's, at its kappa 0.005 (pinned: the config's value is the grid
    // search's winner, 0.007, with which the literal rule limps along instead of stalling).
    // A property over two seeds, not one seed's trajectory: on each, the literal rule's
    // eta reaches its bound and the floored run ends above it; on average the literal rule
    // stays below the East policy and the floored one passes it.
    let run = |floor: &str, seed: u64| {
        let rows = train(
            &config(
                "fvrs-5-5-full",
                Algo::CopsCg,
                200,
                seed,
                &[
                    "algorithm.kl_bound=0.02",
                    "algorithm.entropy_loss_bound=0.005",
                    &format!("algorithm.eta_floor=\"{floor}\""),
                ],
            ),
            2,
        );
        let min_eta = rows
            .iter()
            .map(|r| r.eta)
            .filter(|e| !e.is_nan())
            .fold(f64::INFINITY, f64::min);
        let floored = rows.iter().filter(|r| r.eta_floored).count();
        (final_return(&rows), min_eta, floored)
    };
    let (mut literal_sum, mut floored_sum) = (0.0, 0.0);
    for seed in 1..=2 {
        let (literal, literal_eta, _) = run("none", seed);
        assert!(
            literal_eta <= 1e-7,
            "seed {seed}: the dual's eta reaches its bound: {literal_eta}"
        );
        let (floored, _, count) = run("trpo", seed);
        assert!(count > 0, "seed {seed}: the floor never acted");
        assert!(
            floored > literal,
            "seed {seed}: floored {floored}, literal {literal}"
        );
        literal_sum += literal;
        floored_sum += floored;
    }
    assert!(
        literal_sum / 2.0 < EAST,
        "the literal rule stalls: {literal_sum}"
    );
    assert!(
        floored_sum / 2.0 > EAST,
        "the floor keeps learning: {floored_sum}"
    );
}

#[test]
fn a_run_resumed_from_a_checkpoint_continues_the_same_learning_curve() {
    let never = std::sync::atomic::AtomicBool::new(false);
    // The baselines' states, and VPG's Adam moments, must all survive the checkpoint.
    for (algo, baseline) in [
        (Algo::CopsCg, "linear"),
        (Algo::CopsCg, "compatible"),
        (Algo::Trpo, "value"),
        (Algo::Vpg, "none"),
        (Algo::Cem, "none"),
        (Algo::CmaEs, "none"),
    ] {
        let baseline_key = format!("algorithm.baseline=\"{baseline}\"");
        let mut sets = vec![
            baseline_key.as_str(),
            "sampling.steps_per_iteration=1500",
            "checkpoint.every_iterations=3",
            "checkpoint.keep=5",
        ];
        if baseline == "value" {
            sets.push("algorithm.gae_lambda=0.95");
        }
        let c = config("fvrs-5-5-noise", algo, 8, 3, &sets);
        let whole = train(&c, 2);
        // The same run, then back to its checkpoint after iteration 3 as if the learner had
        // died in iteration 7: metrics.csv still holds rows the resumed run writes again.
        let dir = tempdir();
        train_in_process(&c, &dir, 2, |_, _| {}).unwrap();
        let checkpoints = dir.join("checkpoints");
        for k in [6, 8] {
            for ext in ["safetensors", "state.toml"] {
                std::fs::remove_file(checkpoints.join(format!("iter-{k:06}.{ext}"))).unwrap();
            }
        }
        let resumed =
            launcher::run::train_in_process_until(&c, &dir, 1, true, &never, |_, _| {}).unwrap();
        assert_eq!(resumed.len(), 5, "{baseline}: iterations 3..8 run again");
        assert_eq!(text(&whole[3..]), text(&resumed), "{baseline}");
        let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let iterations: Vec<&str> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap())
            .collect();
        assert_eq!(
            iterations,
            ["0", "1", "2", "3", "4", "5", "6", "7"],
            "{baseline}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn vpg_learns_fvrs_5_5_full() {
    let c = config("fvrs-5-5-full", Algo::Vpg, 100, 1, &["env.penalty=-100.0"]);
    let rows = train(&c, 2);
    let first = rows[0].disc_return_mean;
    let last = final_return(&rows);
    // On the penalty of -100 the random policy scores about -19: a relative threshold.
    assert!(last > first + 10.0, "first {first}, last 10 {last}");
}

#[test]
fn exploration_bonuses_do_not_depend_on_the_number_of_actors_and_change_the_run() {
    for (env, algo, sets) in [
        (
            "fvrs-5-5-noise",
            Algo::CopsCg,
            vec!["exploration.model=\"cts-timestep\""],
        ),
        (
            "pocman",
            Algo::Trpo,
            vec![
                "exploration.model=\"fac-cts\"",
                "exploration.bonus=\"ucb\"",
                "sampling.steps_per_iteration=2000",
            ],
        ),
        (
            "rocksample-5-5",
            Algo::Vpg,
            vec![
                "exploration.model=\"fac-cts\"",
                "exploration.node_budget=3000",
            ],
        ),
    ] {
        let c = config(env, algo, 4, 7, &sets);
        let rows = train(&c, 1);
        assert_eq!(text(&rows), text(&train(&c, 3)), "{env}");
        let e = rows
            .last()
            .unwrap()
            .exploration
            .expect("exploration metrics");
        assert!(
            e.bonus_mean > 0.0 && e.bonus_max >= e.bonus_mean && e.nodes > 1,
            "{env}: {e:?}"
        );
        // The bonus enters the returns, so the first update differs; the rollout of the
        // first iteration, sampled before any update, is the same.
        let plain: Vec<&str> = sets
            .iter()
            .copied()
            .filter(|s| !s.starts_with("exploration."))
            .collect();
        let plain = train(&config(env, algo, 4, 7, &plain), 2);
        assert_eq!(plain[0].return_mean, rows[0].return_mean, "{env}");
        assert_ne!(
            text(&plain[..1])[0][..17],
            text(&rows[..1])[0][..17],
            "{env}"
        );
    }
    // A budget that binds says so.
    let c = config(
        "rocksample-5-5",
        Algo::Vpg,
        2,
        7,
        &[
            "exploration.model=\"fac-cts\"",
            "exploration.node_budget=30",
        ],
    );
    let e = train(&c, 2).last().unwrap().exploration.unwrap();
    assert!(e.nodes <= 30 && e.refused > 0, "{e:?}");
}

#[test]
fn a_run_with_an_exploration_model_resumes_bit_identically() {
    let never = std::sync::atomic::AtomicBool::new(false);
    for model in ["cts-timestep", "fac-cts"] {
        let model_key = format!("exploration.model=\"{model}\"");
        let c = config(
            "fvrs-5-5-noise",
            Algo::CopsCg,
            6,
            3,
            &[
                &model_key,
                "sampling.steps_per_iteration=1500",
                "checkpoint.every_iterations=3",
            ],
        );
        let whole = train(&c, 2);
        let dir = tempdir();
        train_in_process(&c, &dir, 2, |_, _| {}).unwrap();
        for ext in ["safetensors", "state.toml"] {
            std::fs::remove_file(dir.join("checkpoints").join(format!("iter-000006.{ext}")))
                .unwrap();
        }
        let resumed =
            launcher::run::train_in_process_until(&c, &dir, 1, true, &never, |_, _| {}).unwrap();
        assert_eq!(text(&whole[3..]), text(&resumed), "{model}");
        // A checkpoint of one model does not resume a run of the other, or of none.
        for other in ["exploration.model=\"none\"", "exploration.depth=2"] {
            let mut sets = vec![other, "sampling.steps_per_iteration=1500"];
            if other.contains("depth") {
                sets.push(&model_key);
            }
            let changed = config("fvrs-5-5-noise", Algo::CopsCg, 6, 3, &sets);
            let e =
                launcher::run::train_in_process_until(&changed, &dir, 1, true, &never, |_, _| {})
                    .unwrap_err()
                    .to_string();
            assert!(e.contains("exploration"), "{model} {other}: {e}");
        }
        std::fs::remove_dir_all(dir).unwrap();
    }
}

/// A user's own env, registered nowhere: a corridor of 5 cells, start in the middle; the
/// robot sees only whether it stands at an end (symbol 1) or not (0), with the move that led
/// there. +1 for the right end, -1 for the left one, both terminal.
#[derive(Clone)]
struct Corridor {
    spec: protocol::EnvSpec,
    at: usize,
    rows: Vec<(u32, Option<usize>)>,
    clock: actor::EpisodeClock,
}

impl Corridor {
    fn new() -> Self {
        let spec = protocol::EnvSpec {
            id: "custom:corridor".into(),
            input_dim: 2 * 4,
            n_actions: 2,
            discount: 0.95,
            horizon: Some(20),
            reward_scale: 1.0,
            options: String::new(),
            symbols: protocol::SymbolSpec {
                observations: 2,
                visible: 0,
                window: 2,
                actions_shown: true,
            },
        };
        Self {
            clock: actor::EpisodeClock::new(spec.horizon),
            spec,
            at: 2,
            rows: Vec::new(),
        }
    }
}

impl actor::Env for Corridor {
    fn spec(&self) -> &protocol::EnvSpec {
        &self.spec
    }
    fn reset(&mut self, _rng: &mut actor::EnvRng) {
        self.at = 2;
        self.rows = vec![(0, None)];
        self.clock.restart();
    }
    fn step(&mut self, action: usize, rng: &mut actor::EnvRng) -> actor::Step {
        use protocol::Draw;
        // The move slips one time in five.
        let right = (action == 1) != rng.chance(protocol::Chance::new(0.2));
        self.at = if right { self.at + 1 } else { self.at - 1 };
        let end = self.at == 0 || self.at == 4;
        self.rows.insert(0, (u32::from(end), Some(action)));
        self.rows.truncate(2);
        actor::Step {
            reward: if self.at == 4 {
                1.0
            } else if self.at == 0 {
                -1.0
            } else {
                0.0
            },
            terminated: end,
            truncated: self.clock.tick(end),
        }
    }
    fn write_input(&self, input: &mut [f32]) {
        input.fill(0.0);
        for (row, &(seen, action)) in input.chunks_exact_mut(4).zip(&self.rows) {
            row[seen as usize] = 1.0;
            if let Some(a) = action {
                row[2 + a] = 1.0;
            }
        }
    }
    fn symbol(&self) -> actor::Symbol {
        actor::Symbol::observation(self.rows[0].0)
    }
}

#[test]
fn a_users_own_env_trains_in_process_with_the_bonus_and_the_same_metrics_for_any_actors() {
    use launcher::config::compose_for;
    use launcher::run::train_env_in_process;
    let spec = actor::Env::spec(&Corridor::new()).clone();
    let overrides = |id: &str| Overrides {
        config_text: Some((
            "corridor.toml".into(),
            format!(
                "[env]\nid = \"{id}\"\n[network]\nkind = \"mlp\"\nhidden = [8]\n\
                 [sampling]\nsteps_per_iteration = 500\n[exploration]\nmodel = \"cts-timestep\"\n"
            ),
        )),
        iterations: Some(5),
        seed: Some(3),
        ..Overrides::default()
    };
    let config = compose_for(&overrides("custom:corridor"), &spec).unwrap();
    let train = |threads| {
        let dir = tempdir();
        train_env_in_process(Corridor::new(), &config, &dir, threads, |_, _| {}).unwrap()
    };
    let one = train(1);
    assert_eq!(one.len(), 5);
    assert_eq!(text(&one), text(&train(3)));
    let bonus = one[4].exploration.expect("exploration metrics").bonus_mean;
    assert!(bonus > 0.0, "{bonus}");
    // A config for another env is refused on one line.
    let other = compose_for(&overrides("custom:tiger"), &spec).unwrap_err();
    assert!(other.0.contains("custom:corridor"), "{other}");
}
