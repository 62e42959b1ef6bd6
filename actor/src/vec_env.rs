//! Many copies of an environment stepped in lockstep.
//!
//! The policy's forward pass is cheapest as one matrix product over all copies, so the
//! copies move together: [`VecEnv::write_inputs`] fills one row per copy of a flat `f32`
//! buffer the caller owns, the caller picks one action per copy, [`VecEnv::step`] applies
//! them. Each copy draws from its own stream, so its trajectory does not depend on how many
//! copies run beside it.
//!
//! A copy runs whole episodes one after another: when an episode ends the copy is reset at
//! once (its next input row is the new episode's first), unless it was told to
//! [`finish`](VecEnv::finish_after_episode), in which case it stops and its rows are left
//! alone. Nothing here allocates after construction.

use crate::env::{Env, EnvRng, Step};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Running,
    LastEpisode,
    Stopped,
}

/// What one copy did in a lockstep step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CopyStep {
    /// Whether the copy was stepped at all (false once it has stopped).
    pub stepped: bool,
    pub step: Step,
    /// The length of the episode that this step ended, if it ended one.
    pub episode_length: Option<u32>,
}

impl Default for CopyStep {
    fn default() -> Self {
        Self {
            stepped: false,
            step: Step {
                reward: 0.0,
                terminated: false,
                truncated: false,
            },
            episode_length: None,
        }
    }
}

/// Copies of one environment, each with its own random stream.
pub struct VecEnv<E> {
    envs: Vec<E>,
    rngs: Vec<EnvRng>,
    phases: Vec<Phase>,
    episode_steps: Vec<u32>,
    input_dim: usize,
}

impl<E: Env> VecEnv<E> {
    /// Copies `envs`, all of one spec, each reset from its stream in `rngs`.
    pub fn new(mut envs: Vec<E>, mut rngs: Vec<EnvRng>) -> Self {
        assert_eq!(envs.len(), rngs.len(), "one stream per copy");
        assert!(!envs.is_empty(), "a VecEnv needs at least one copy");
        let spec = envs[0].spec().clone();
        for (env, rng) in envs.iter_mut().zip(&mut rngs) {
            assert_eq!(env.spec(), &spec, "copies share one spec");
            env.reset(rng);
        }
        let input_dim = spec.input_dim;
        let n = envs.len();
        Self {
            envs,
            rngs,
            phases: vec![Phase::Running; n],
            episode_steps: vec![0; n],
            input_dim,
        }
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// Copy `c`, for reading its state or its spec.
    pub fn env(&self, c: usize) -> &E {
        &self.envs[c]
    }

    /// Whether copy `c` is still stepping.
    pub fn is_active(&self, c: usize) -> bool {
        self.phases[c] != Phase::Stopped
    }

    /// How many copies are still stepping.
    pub fn active(&self) -> usize {
        self.phases.iter().filter(|p| **p != Phase::Stopped).count()
    }

    /// Steps copy `c` has taken in its current episode.
    pub fn episode_steps(&self, c: usize) -> u32 {
        self.episode_steps[c]
    }

    /// Lets copy `c` finish the episode it is in, then stop.
    pub fn finish_after_episode(&mut self, c: usize) {
        if self.phases[c] == Phase::Running {
            self.phases[c] = Phase::LastEpisode;
        }
    }

    /// Marks the legal actions of copy `c` in `legal` (length `n_actions`).
    pub fn legal_actions(&self, c: usize, legal: &mut [bool]) {
        self.envs[c].legal_actions(legal);
    }

    /// Writes the policy input of every active copy into row `c` of `inputs`
    /// (`len() x input_dim`, row-major). Rows of stopped copies are left as they are.
    pub fn write_inputs(&self, inputs: &mut [f32]) {
        assert_eq!(
            inputs.len(),
            self.len() * self.input_dim,
            "inputs is len x input_dim"
        );
        for (c, row) in inputs.chunks_exact_mut(self.input_dim).enumerate() {
            if self.is_active(c) {
                self.envs[c].write_input(row);
            }
        }
    }

    /// Applies `actions[c]` to every active copy; `out[c]` says what happened. A copy whose
    /// episode ends is reset, or stopped if it was told to finish.
    pub fn step(&mut self, actions: &[usize], out: &mut [CopyStep]) {
        assert_eq!(actions.len(), self.len(), "one action per copy");
        assert_eq!(out.len(), self.len(), "one outcome per copy");
        for c in 0..self.envs.len() {
            if self.phases[c] == Phase::Stopped {
                out[c] = CopyStep::default();
                continue;
            }
            let step = self.envs[c].step(actions[c], &mut self.rngs[c]);
            self.episode_steps[c] += 1;
            let mut episode_length = None;
            if step.done() {
                episode_length = Some(self.episode_steps[c]);
                self.episode_steps[c] = 0;
                if self.phases[c] == Phase::LastEpisode {
                    self.phases[c] = Phase::Stopped;
                } else {
                    self.envs[c].reset(&mut self.rngs[c]);
                }
            }
            out[c] = CopyStep {
                stepped: true,
                step,
                episode_length,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{EnvConfig, make_env};
    use protocol::stream_rng;

    fn copies(id: &str, n: usize, seed: u64) -> VecEnv<crate::registry::AnyEnv> {
        let env = make_env(&EnvConfig::new(id)).unwrap();
        let rngs = (0..n as u64).map(|c| stream_rng(seed, &[c])).collect();
        VecEnv::new(vec![env; n], rngs)
    }

    /// Runs copy streams with a fixed action rule and returns each copy's rewards.
    fn rewards_of(v: &mut VecEnv<crate::registry::AnyEnv>, steps: usize) -> Vec<Vec<f32>> {
        let n = v.len();
        let mut out = vec![CopyStep::default(); n];
        let mut inputs = vec![0.0; n * v.input_dim()];
        let mut rewards = vec![Vec::new(); n];
        for t in 0..steps {
            v.write_inputs(&mut inputs);
            let actions: Vec<usize> = (0..n).map(|c| (t + c) % 4).collect();
            v.step(&actions, &mut out);
            for c in 0..n {
                if out[c].stepped {
                    rewards[c].push(out[c].step.reward);
                }
            }
        }
        rewards
    }

    #[test]
    fn a_copy_does_not_depend_on_how_many_copies_run_beside_it() {
        let mut three = copies("pocman", 3, 11);
        let mut one = copies("pocman", 1, 11);
        let r3 = rewards_of(&mut three, 500);
        let r1 = rewards_of(&mut one, 500);
        assert_eq!(r3[0], r1[0]);
        assert_ne!(r3[0], r3[1]);
    }

    #[test]
    fn a_finishing_copy_stops_at_its_episode_end_and_the_rest_go_on() {
        let mut v = copies("fvrs-5-5-full", 2, 5);
        v.finish_after_episode(0);
        let mut out = vec![CopyStep::default(); 2];
        let mut ended = None;
        for t in 0..200 {
            // East until the grid is left: every episode lasts 5 steps.
            v.step(&[1, 1], &mut out);
            if ended.is_none() {
                if let Some(len) = out[0].episode_length {
                    assert_eq!(len, 5);
                    ended = Some(t);
                }
            } else {
                assert!(!out[0].stepped);
            }
            assert!(out[1].stepped);
        }
        assert_eq!(ended, Some(4));
        assert!(!v.is_active(0) && v.is_active(1));
        assert_eq!(v.active(), 1);
    }

    #[test]
    fn the_input_rows_are_each_copys_own() {
        let v = copies("pocman", 4, 3);
        let mut inputs = vec![9.0; 4 * v.input_dim()];
        v.write_inputs(&mut inputs);
        for (c, row) in inputs.chunks_exact(v.input_dim()).enumerate() {
            let mut own = vec![0.0; v.input_dim()];
            v.env(c).write_input(&mut own);
            assert_eq!(row, own.as_slice());
        }
    }
}
