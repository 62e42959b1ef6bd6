//! Pocman under the baseline policies against docs/environments.md Section 3.11 (an independent
//! C++ implementation of the same spec, 200 000 episodes each).

use actor::rollout::{BaselinePolicy, RolloutReport};
use actor::{EnvConfig, make_env};

const EPISODES: usize = 200_000;

fn check(policy: BaselinePolicy, spec_return: (f64, f64), spec_length: (f64, f64)) {
    let config = EnvConfig {
        horizon: Some(0),
        ..EnvConfig::new("pocman")
    };
    let env = make_env(&config).unwrap();
    let r = RolloutReport::new(&env, policy, EPISODES, 20_261_214);
    assert_eq!(
        r.terminated_frac, 1.0,
        "no cap: every episode ends in a terminal state"
    );
    let within = |ours: f64, ours_se: f64, (spec, spec_se): (f64, f64)| {
        (ours - spec).abs() <= 4.0 * (ours_se * ours_se + spec_se * spec_se).sqrt()
    };
    assert!(
        within(r.return_mean, r.return_stderr, spec_return),
        "{policy:?} return {} +- {} vs {spec_return:?}",
        r.return_mean,
        r.return_stderr
    );
    assert!(
        within(r.length_mean, r.length_stderr, spec_length),
        "{policy:?} length {} +- {} vs {spec_length:?}",
        r.length_mean,
        r.length_stderr
    );
}

#[test]
fn pocman_under_the_uniform_policy_matches_the_reference_statistics() {
    check(BaselinePolicy::Random, (-428.2, 0.6), (32.48, 0.05));
}

#[test]
fn pocman_under_the_uniform_legal_policy_matches_the_reference_statistics() {
    check(BaselinePolicy::Legal, (-77.47, 0.05), (34.01, 0.06));
}
