//! Baseline policies and the statistics of their episodes.
//!
//! `actor rollout` answers "what does this environment pay a trivial policy?", the first
//! sanity check of any simulator (docs/environments.md Section 3.11 gives Pocman's figures). The
//! episodes run in blocks through [`VecEnv`], in parallel over both cores; episode `i` draws
//! from the streams at `(seed, i)` only and the statistics are summed in episode order, so
//! the numbers are the same whatever the thread count.

use protocol::{Draw, StreamRng, stream_rng};
use rayon::prelude::*;
use serde::Serialize;

use crate::env::Env;
use crate::vec_env::{CopyStep, VecEnv};

/// The action index of East in every built-in environment (N=0, E=1, S=2, W=3).
pub const EAST: usize = 1;

/// A fixed, weight-free policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BaselinePolicy {
    /// Uniform over all actions.
    Random,
    /// Uniform over the actions the environment's legality rule allows.
    Legal,
    /// Always East.
    East,
}

impl BaselinePolicy {
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Legal => "legal",
            Self::East => "east",
        }
    }
}

/// Episodes processed together by one task; a block is one `VecEnv`.
const BLOCK: usize = 64;
/// Stream purposes below an episode's seed path.
const ENV_STREAM: u64 = 0;
const POLICY_STREAM: u64 = 1;

/// The env's and the policy's streams of evaluation episode `i` below `seed`: what
/// [`run_network_episodes`] and an actor given evaluation work both draw from.
pub fn episode_streams(seed: u64, i: u64) -> (StreamRng, StreamRng) {
    (
        stream_rng(seed, &[i, ENV_STREAM]),
        stream_rng(seed, &[i, POLICY_STREAM]),
    )
}

/// One finished episode.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Episode {
    pub undiscounted_return: f64,
    pub discounted_return: f64,
    pub length: u32,
    pub terminated: bool,
}

/// Runs `episodes` episodes of `policy` on copies of `env`, episode `i` seeded by
/// `(seed, i)`. The env's own horizon applies.
pub fn run_episodes<E: Env + Clone + Sync>(
    env: &E,
    policy: BaselinePolicy,
    episodes: usize,
    seed: u64,
) -> Vec<Episode> {
    let n_actions = env.spec().n_actions;
    run_in_blocks(
        env,
        episodes,
        seed,
        |_| vec![true; n_actions],
        |legal, copies, rngs, actions| {
            for c in 0..actions.len() {
                if !copies.is_active(c) {
                    continue;
                }
                actions[c] = match policy {
                    BaselinePolicy::Random => rngs[c].below(n_actions as u32) as usize,
                    BaselinePolicy::East => EAST,
                    BaselinePolicy::Legal => {
                        copies.legal_actions(c, legal);
                        uniform_legal(legal, &mut rngs[c])
                    }
                };
            }
        },
    )
}

/// Runs `episodes` episodes on copies of `env` in parallel blocks of [`BLOCK`], episode `i`
/// drawing from the streams at `(seed, i)` only, and returns them in episode order.
/// `scratch(count)` makes a block's working memory; `choose` sets the action of every active
/// copy of the block, given the copies' policy streams.
fn run_in_blocks<E, S, M, C>(
    env: &E,
    episodes: usize,
    seed: u64,
    scratch: M,
    choose: C,
) -> Vec<Episode>
where
    E: Env + Clone + Sync,
    M: Fn(usize) -> S + Sync,
    C: Fn(&mut S, &mut VecEnv<E>, &mut [StreamRng], &mut [usize]) + Sync,
{
    let discount = env.spec().discount;
    let blocks: Vec<(usize, usize)> = (0..episodes)
        .step_by(BLOCK)
        .map(|first| (first, BLOCK.min(episodes - first)))
        .collect();
    blocks
        .into_par_iter()
        .flat_map_iter(|(first, count)| {
            let (env_rngs, mut policy_rngs): (Vec<_>, Vec<StreamRng>) = (first..first + count)
                .map(|i| episode_streams(seed, i as u64))
                .unzip();
            let mut copies = VecEnv::new(vec![env.clone(); count], env_rngs);
            for c in 0..count {
                copies.finish_after_episode(c);
            }
            let mut state = scratch(count);
            let mut results = vec![Episode::default(); count];
            let mut weights = vec![1.0f64; count];
            let mut actions = vec![0usize; count];
            let mut outcomes = vec![CopyStep::default(); count];
            while copies.active() > 0 {
                choose(&mut state, &mut copies, &mut policy_rngs, &mut actions);
                copies.step(&actions, &mut outcomes);
                record(&outcomes, discount, &mut weights, &mut results);
            }
            results
        })
        .collect()
}

/// How an evaluation picks a policy's action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ActionChoice {
    /// Sampled from the softmax: the policy that was trained and whose returns the
    /// training metrics (and the thesis' tables) report.
    #[default]
    Sample,
    /// The most probable action (the first of equals): the policy's mode.
    Greedy,
}

impl ActionChoice {
    /// The choice a `--greedy` flag asks for.
    pub fn greedy_if(greedy: bool) -> Self {
        if greedy {
            ActionChoice::Greedy
        } else {
            ActionChoice::Sample
        }
    }

    /// The action this choice takes from the policy's probabilities.
    pub fn pick(self, probs: &[f64], rng: &mut impl protocol::Draw) -> usize {
        match self {
            ActionChoice::Sample => crate::sampler::sample_action(probs, rng),
            ActionChoice::Greedy => most_probable(probs),
        }
    }
}

/// The index of the largest probability, the first of equals.
fn most_probable(probs: &[f64]) -> usize {
    let mut best = 0;
    for (a, &p) in probs.iter().enumerate() {
        if p > probs[best] {
            best = a;
        }
    }
    best
}

/// Runs `episodes` episodes of the policy `network` at `params` (actions sampled from its
/// softmax, or its most probable ones), episode `i` seeded by `(seed, i)`, in parallel
/// blocks: what `launcher eval` reports for a checkpoint.
pub fn run_network_episodes<E: Env + Clone + Sync>(
    env: &E,
    network: &protocol::Network,
    params: &[f64],
    episodes: usize,
    seed: u64,
    choice: ActionChoice,
) -> Vec<Episode> {
    let (d, a) = (network.input_dim(), network.n_actions());
    run_in_blocks(
        env,
        episodes,
        seed,
        |count| {
            (
                network.row_scratch(),
                vec![0.0f32; count * d],
                vec![0.0f64; a],
            )
        },
        |(scratch, inputs, probs), copies, rngs, actions| {
            copies.write_inputs(inputs);
            for c in 0..actions.len() {
                if !copies.is_active(c) {
                    continue;
                }
                network.probabilities(params, &inputs[c * d..(c + 1) * d], scratch, probs);
                actions[c] = choice.pick(probs, &mut rngs[c]);
            }
        },
    )
}

/// Adds one lockstep step's outcomes to the copies' episodes; `weights` hold each copy's
/// current discount factor.
fn record(outcomes: &[CopyStep], discount: f64, weights: &mut [f64], results: &mut [Episode]) {
    for (c, out) in outcomes.iter().enumerate() {
        if !out.stepped {
            continue;
        }
        let r = f64::from(out.step.reward);
        let e = &mut results[c];
        e.undiscounted_return += r;
        e.discounted_return += weights[c] * r;
        weights[c] *= discount;
        if let Some(length) = out.episode_length {
            e.length = length;
            e.terminated = out.step.terminated;
        }
    }
}

/// Uniform over the legal actions; uniform over all when none is legal.
fn uniform_legal(legal: &[bool], rng: &mut impl Draw) -> usize {
    let count = legal.iter().filter(|l| **l).count();
    if count == 0 {
        return rng.below(legal.len() as u32) as usize;
    }
    let pick = rng.below(count as u32) as usize;
    legal
        .iter()
        .enumerate()
        .filter(|(_, l)| **l)
        .nth(pick)
        .map(|(a, _)| a)
        .expect("pick < count")
}

/// Mean and standard error of the mean (sample standard deviation / sqrt(n); NaN for n < 2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeanStderr {
    pub mean: f64,
    pub stderr: f64,
}

impl MeanStderr {
    /// Two-pass, in order: deterministic for a given sequence.
    pub fn of(values: impl Iterator<Item = f64> + Clone) -> Self {
        let (n, sum) = values
            .clone()
            .fold((0usize, 0.0), |(n, s), v| (n + 1, s + v));
        let mean = sum / n as f64;
        let squares: f64 = values.map(|v| (v - mean) * (v - mean)).sum();
        let stderr = if n < 2 {
            f64::NAN
        } else {
            (squares / (n - 1) as f64 / n as f64).sqrt()
        };
        Self { mean, stderr }
    }
}

/// What `actor rollout --json` prints.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RolloutReport {
    pub env: String,
    pub policy: BaselinePolicy,
    pub episodes: usize,
    pub seed: u64,
    /// The horizon that applied; 0 means no cap.
    pub horizon: u32,
    pub return_mean: f64,
    pub return_stderr: f64,
    pub disc_return_mean: f64,
    pub disc_return_stderr: f64,
    pub length_mean: f64,
    pub length_stderr: f64,
    pub terminated_frac: f64,
}

impl RolloutReport {
    pub fn new<E: Env + Clone + Sync>(
        env: &E,
        policy: BaselinePolicy,
        episodes: usize,
        seed: u64,
    ) -> Self {
        let results = run_episodes(env, policy, episodes, seed);
        let returns = MeanStderr::of(results.iter().map(|e| e.undiscounted_return));
        let discounted = MeanStderr::of(results.iter().map(|e| e.discounted_return));
        let lengths = MeanStderr::of(results.iter().map(|e| f64::from(e.length)));
        let terminated = results.iter().filter(|e| e.terminated).count();
        Self {
            env: env.spec().id.clone(),
            policy,
            episodes,
            seed,
            horizon: env.spec().horizon.unwrap_or(0),
            return_mean: returns.mean,
            return_stderr: returns.stderr,
            disc_return_mean: discounted.mean,
            disc_return_stderr: discounted.stderr,
            length_mean: lengths.mean,
            length_stderr: lengths.stderr,
            terminated_frac: terminated as f64 / episodes as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{EnvConfig, make_env};

    #[test]
    fn mean_and_stderr_are_the_textbook_ones() {
        let m = MeanStderr::of([1.0, 2.0, 3.0, 4.0].into_iter());
        assert_eq!(m.mean, 2.5);
        // Sample variance 5/3, over n = 4.
        assert!((m.stderr - (5.0f64 / 3.0 / 4.0).sqrt()).abs() < 1e-15);
        assert!(MeanStderr::of([1.0].into_iter()).stderr.is_nan());
    }

    #[test]
    fn east_leaves_every_rock_grid_in_n_steps() {
        for (id, n, reward) in [("fvrs-7-8-full", 7, 1.0), ("rocksample-5-7", 5, 10.0)] {
            let env = make_env(&EnvConfig::new(id)).unwrap();
            let report = RolloutReport::new(&env, BaselinePolicy::East, 10, 1);
            assert_eq!(report.length_mean, n as f64, "{id}");
            assert_eq!(report.terminated_frac, 1.0);
            assert!(
                (report.return_mean - reward).abs() < 1e-6,
                "{id}: {report:?}"
            );
            let discounted = reward * 0.95f64.powi(n - 1);
            assert!((report.disc_return_mean - discounted).abs() < 1e-5, "{id}");
        }
    }

    #[test]
    fn greedy_takes_the_most_probable_action_and_sampling_does_not() {
        assert_eq!(
            most_probable(&[0.2, 0.4, 0.4, 0.0]),
            1,
            "the first of equals"
        );
        let env = make_env(&EnvConfig::new("fvrs-7-8-full")).unwrap();
        let spec = env.spec().clone();
        let net = protocol::Network::new(
            &protocol::NetworkConfig::default(),
            spec.input_dim,
            spec.n_actions,
        )
        .unwrap();
        // A zero body gives features tanh(bias); with a large last bias and theta's EAST
        // column at 1 the policy is east with probability 1 - 4e-26.
        let mut east = vec![0.0; net.n_params()];
        let blocks = net.blocks();
        let (bias, theta) = (&blocks[blocks.len() - 2], &blocks[blocks.len() - 1]);
        east[bias.offset..bias.offset + bias.len()].fill(5.0);
        for f in 0..net.n_features() {
            east[theta.offset + f * spec.n_actions + EAST] = 2.0;
        }
        let walk = RolloutReport::new(&env, BaselinePolicy::East, 50, 3);
        for choice in [ActionChoice::Greedy, ActionChoice::Sample] {
            let episodes = run_network_episodes(&env, &net, &east, 50, 3, choice);
            assert!(
                episodes
                    .iter()
                    .all(|e| e.length == 7
                        && (e.undiscounted_return - walk.return_mean).abs() < 1e-6),
                "{choice:?}"
            );
        }
        // The uniform policy: greedy always takes action 0, so every episode is the same
        // walk; sampled episodes differ.
        let uniform = vec![0.0; net.n_params()];
        let lengths = |choice| -> Vec<u32> {
            run_network_episodes(&env, &net, &uniform, 50, 3, choice)
                .iter()
                .map(|e| e.length)
                .collect()
        };
        let greedy = lengths(ActionChoice::Greedy);
        assert!(greedy.iter().all(|&l| l == greedy[0]), "{greedy:?}");
        let sampled = lengths(ActionChoice::Sample);
        assert!(sampled.iter().any(|&l| l != sampled[0]), "{sampled:?}");
    }

    #[test]
    fn the_numbers_do_not_depend_on_the_thread_count() {
        let env = make_env(&EnvConfig::new("pocman")).unwrap();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| RolloutReport::new(&env, BaselinePolicy::Legal, 1000, 9))
        };
        assert_eq!(run(1), run(3));
    }
}
