//! Random action sequences on every environment: no panic, inputs in {-1, 0, 1}, rewards
//! from the environment's own set.

use actor::{ENV_IDS, Env, EnvConfig, make_env};
use proptest::prelude::*;
use protocol::stream_rng;

/// Every reward an environment may emit, after its reward scale.
fn allowed_rewards(id: &str, scale: f64) -> Vec<f32> {
    let standard: Vec<f64> = if id == "pocman" {
        let mut set = Vec::new();
        for bump in [0.0, -25.0] {
            for ghost in [0.0, 25.0, -100.0] {
                let foods: &[f64] = if ghost == -100.0 {
                    &[0.0]
                } else {
                    &[0.0, 10.0, 1000.0]
                };
                for food in foods {
                    set.push(-1.0 + bump + ghost + food);
                }
            }
        }
        set
    } else {
        vec![0.0, 10.0, -10.0, -100.0]
    };
    standard.into_iter().map(|r| (r * scale) as f32).collect()
}

fn run(id: &str, seed: u64, actions: &[u32]) -> Result<(), TestCaseError> {
    let mut env = make_env(&EnvConfig::new(id)).unwrap();
    let spec = env.spec().clone();
    let allowed = allowed_rewards(id, spec.reward_scale);
    let mut rng = stream_rng(seed, &[]);
    let mut input = vec![0.0f32; spec.input_dim];
    env.reset(&mut rng);
    let mut steps = 0u32;
    for &a in actions {
        env.write_input(&mut input);
        prop_assert!(
            input.iter().all(|v| [-1.0, 0.0, 1.0].contains(v)),
            "{id}: {input:?}"
        );
        let step = env.step(a as usize % spec.n_actions, &mut rng);
        steps += 1;
        prop_assert!(
            allowed.contains(&step.reward),
            "{id}: reward {}",
            step.reward
        );
        prop_assert!(!(step.terminated && step.truncated));
        prop_assert!(step.truncated == (!step.terminated && Some(steps) == spec.horizon));
        if step.done() {
            env.reset(&mut rng);
            steps = 0;
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn random_action_sequences_keep_every_env_within_its_contract(
        seed in any::<u64>(),
        actions in prop::collection::vec(any::<u32>(), 1..600),
    ) {
        for id in ENV_IDS {
            run(id, seed, &actions)?;
        }
    }

    #[test]
    fn legal_action_sequences_on_pocman_never_bump_into_walls(
        seed in any::<u64>(),
        picks in prop::collection::vec(any::<u32>(), 1..400),
    ) {
        let mut env = make_env(&EnvConfig::new("pocman")).unwrap();
        let mut rng = stream_rng(seed, &[]);
        env.reset(&mut rng);
        let mut legal = [false; 4];
        for pick in picks {
            env.legal_actions(&mut legal);
            let choices: Vec<usize> = (0..4).filter(|&a| legal[a]).collect();
            prop_assert!(choices.len() >= 2, "no dead ends");
            let step = env.step(choices[pick as usize % choices.len()], &mut rng);
            // A legal move never costs the -25 bump: -1 + {0, 25, -100} + {0, 10, 1000}.
            prop_assert!(![-26.0f32, -1.0 - 25.0 + 10.0].contains(&step.reward));
            if step.done() {
                env.reset(&mut rng);
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    /// Any weights message: adopted only when it holds exactly the parameters of whole
    /// candidates and every value is finite; refused otherwise, with the weights held before
    /// left as they were.
    #[test]
    fn a_weights_message_is_adopted_only_when_it_fits_and_is_finite(
        n_candidates in prop_oneof![0u32..4, any::<u32>()],
        extra in -3i64..3,
        poison in prop::option::of((any::<prop::sample::Index>(), prop_oneof![
            Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY)
        ])),
    ) {
        use actor::sampler::SlotSampler;
        use protocol::transport::Weights;
        let env = make_env(&EnvConfig::new("fvrs-5-5-full")).unwrap();
        let spec = env.spec().clone();
        let net = protocol::Network::new(&protocol::NetworkConfig::default(), spec.input_dim, spec.n_actions).unwrap();
        let p = net.n_params();
        let mut sampler = SlotSampler::new(env, net);
        // Some weights held first, to see that a refusal leaves them.
        sampler.set_weights(&Weights { policy_version: 1, iteration: 0, n_candidates: 1, params: vec![0.25; p].into() }).unwrap();
        let whole = p as i64 * i64::from(n_candidates.clamp(1, 3));
        let len = (whole + extra).max(0) as usize;
        let mut params = vec![0.5f32; len];
        if let Some((i, v)) = poison && !params.is_empty() {
            let i = i.index(params.len());
            params[i] = v;
        }
        let fits = n_candidates <= 3 && extra == 0 && poison.is_none();
        let result = sampler.set_weights(&Weights { policy_version: 2, iteration: 1, n_candidates, params: params.into() });
        prop_assert_eq!(result.is_ok(), fits, "{:?}", result);
        prop_assert_eq!(sampler.policy_version(), Some(if fits { 2 } else { 1 }));
    }
}
