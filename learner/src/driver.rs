//! The iteration driver: `Learner::step` turns an iteration's slot batches into an update
//! and its metrics row. Pure: no processes, no transport (those live in the shell around it).

use protocol::transport::{Weights, WorkItem};
use protocol::{EnvSpec, Network, NetworkConfig, SlotBatchView, stream_rng};

use crate::adam::Adam;
use crate::baseline::Baseline;
use crate::batch::{IterationBatch, center};
use crate::checkpoint::{CheckpointError, TensorReader, TensorWriter};
use crate::config::{Algo, AlgorithmConfig, DiscountFrom, SamplingConfig};
use crate::es::Strategy;
use crate::exploration::{Exploration, ExplorationConfig, SavedModel};
use crate::metrics::TrainMetrics;
use crate::natural::entropy;
use crate::update::UpdateInput;
use crate::{cops_cg, cops_gd, rwr, trpo, vpg};

/// Stream purposes below the run seed.
const INIT_STREAM: u64 = 0;
const BASELINE_STREAM: u64 = 1;
const ES_STREAM: u64 = 2;
const COPS_GD_STREAM: u64 = 3;

/// Why a learner cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Network(#[from] protocol::network::NetworkError),
    #[error(transparent)]
    Config(#[from] crate::config::BadValue),
    #[error("{0}")]
    Exploration(String),
}

/// Everything the learner carries from one iteration to the next.
#[derive(Clone)]
pub struct Learner {
    spec: EnvSpec,
    network: Network,
    config: AlgorithmConfig,
    sampling: SamplingConfig,
    seed: u64,
    /// Theta, kept at f32-representable values: the policy the actors sample is exactly
    /// the policy the learner differentiates.
    params: Vec<f64>,
    /// The next iteration to run.
    iteration: u64,
    policy_version: u64,
    env_steps: u64,
    baseline: Baseline,
    non_finite_updates: u64,
    algo: AlgoState,
    /// The density model of the exploration bonus, if the config names one.
    exploration: Option<Exploration>,
    /// Seconds the exploration model took in the last iteration (a diagnostic).
    explore_seconds: f64,
    /// The evolution strategies' current generation (its iteration, and the candidates on
    /// the f32 grid): what the weights message of that iteration carries.
    generation: Option<(u64, Vec<f64>)>,
}

/// What an algorithm carries from one iteration to the next besides the parameters and the
/// baseline: one variant per kind of algorithm, so none sees another's state.
#[derive(Clone, Debug, PartialEq)]
pub enum AlgoState {
    /// The gradient methods' update state.
    Update(UpdateState),
    /// CEM and CMA-ES: the search distribution.
    Search(Strategy),
}

/// The state of a gradient method's update.
#[derive(Clone, Debug, PartialEq)]
pub enum UpdateState {
    /// COPS-CG and COPS-GD: the dual's last solution (eta, omega), its next warm start.
    Cops { dual_warm: (f64, f64) },
    /// TRPO, TRPO+entropy, TNPG and RWR carry nothing.
    Stateless,
    /// VPG: Adam's moments and step count.
    Vpg(Adam),
}

/// What an [`AlgoState`] adds to a checkpoint's sidecar (its vectors are tensors).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AlgoCounters {
    pub adam_steps: Option<u64>,
    pub es: Option<crate::es::Counters>,
}

impl AlgoState {
    /// The state `config`'s algorithm starts from, at `params`.
    fn new(config: &AlgorithmConfig, params: &[f64]) -> Self {
        if let Some(strategy) = Strategy::for_config(config, params) {
            return Self::Search(strategy);
        }
        Self::Update(match config.algo {
            Algo::CopsCg | Algo::CopsGd => UpdateState::Cops {
                dual_warm: (1.0, 0.0),
            },
            Algo::Vpg => UpdateState::Vpg(Adam::new(params.len())),
            // The TRPO family and RWR (CEM and CMA-ES have their strategy).
            _ => UpdateState::Stateless,
        })
    }

    /// Whether `saved` (from a checkpoint) is a state of this one's kind over `n` parameters.
    fn fits(&self, saved: &AlgoState, n: usize) -> bool {
        use UpdateState::*;
        match (self, saved) {
            (Self::Update(Cops { .. }), Self::Update(Cops { dual_warm })) => {
                dual_warm.0.is_finite() && dual_warm.1.is_finite()
            }
            (Self::Update(Stateless), Self::Update(Stateless)) => true,
            (Self::Update(Vpg(_)), Self::Update(Vpg(adam))) => {
                adam.m.len() == n && adam.v.len() == n
            }
            (Self::Search(a), Self::Search(b)) => a.fits(b, n),
            _ => false,
        }
    }

    /// Writes its tensors into a checkpoint; returns what goes into the sidecar.
    pub fn save(&self, out: &mut TensorWriter) -> AlgoCounters {
        match self {
            Self::Update(UpdateState::Cops { dual_warm }) => {
                out.vector("dual.warm_start", &[dual_warm.0, dual_warm.1]);
                AlgoCounters::default()
            }
            Self::Update(UpdateState::Stateless) => AlgoCounters::default(),
            Self::Update(UpdateState::Vpg(adam)) => {
                adam.save(out);
                AlgoCounters {
                    adam_steps: Some(adam.steps),
                    es: None,
                }
            }
            Self::Search(strategy) => AlgoCounters {
                adam_steps: None,
                es: Some(strategy.save(out)),
            },
        }
    }

    /// The state of `algo` over `n` parameters a checkpoint holds.
    pub fn load(
        algo: Algo,
        counters: AlgoCounters,
        input: &TensorReader<'_>,
        n: usize,
    ) -> Result<Self, CheckpointError> {
        Ok(match algo {
            Algo::CopsCg | Algo::CopsGd => {
                let warm = input.required("dual.warm_start")?;
                let [eta, omega] = warm[..] else {
                    return Err(input.error("`dual.warm_start` needs 2 values"));
                };
                Self::Update(UpdateState::Cops {
                    dual_warm: (eta, omega),
                })
            }
            Algo::Trpo | Algo::TrpoEnt | Algo::Tnpg | Algo::Rwr => {
                Self::Update(UpdateState::Stateless)
            }
            Algo::Vpg => {
                let steps = counters
                    .adam_steps
                    .ok_or_else(|| input.error("a VPG checkpoint without `adam_steps`"))?;
                Self::Update(UpdateState::Vpg(Adam::load(steps, input)?))
            }
            Algo::Cem | Algo::CmaEs => {
                let es = counters.es.ok_or_else(|| {
                    input.error("an evolution strategy's checkpoint without `es`")
                })?;
                Self::Search(Strategy::load(es, input, n)?)
            }
        })
    }
}

/// Everything of a [`Learner`] that changes from one iteration to the next: what a
/// checkpoint must hold to continue the same learning curve. The learner's random streams
/// are derived from `(seed, purpose, iteration)` alone, so the iteration is their state.
#[derive(Clone, Debug, PartialEq)]
pub struct LearnerState {
    pub params: Vec<f64>,
    /// The next iteration to run.
    pub iteration: u64,
    pub policy_version: u64,
    pub env_steps: u64,
    pub baseline: Baseline,
    pub non_finite_updates: u64,
    pub algo: AlgoState,
    pub exploration: Option<SavedModel>,
}

/// The returns a gradient method's update sees: the batch's rewards, with TRPO+entropy's
/// bonus when it puts the entropy in the reward and the exploration bonus when the run has a
/// model (which learns the batch's histories here; `seconds` is how long it took).
fn returns(
    config: &AlgorithmConfig,
    spec: &EnvSpec,
    batch: &IterationBatch,
    entropies: &[f64],
    exploration: Option<&mut Exploration>,
    seconds: &mut f64,
) -> (
    Vec<f64>,
    Vec<f64>,
    Option<crate::exploration::ExplorationMetrics>,
) {
    let mut rewards = batch.rewards.clone();
    if config.algo == Algo::TrpoEnt && config.entropy_in_reward {
        for (r, h) in rewards.iter_mut().zip(entropies) {
            *r += config.entcoeff * h;
        }
    }
    let metrics = exploration.map(|model| {
        let started = std::time::Instant::now();
        let (bonuses, metrics) = model.bonuses(batch);
        for (r, b) in rewards.iter_mut().zip(&bonuses) {
            *r += b;
        }
        *seconds = started.elapsed().as_secs_f64();
        metrics
    });
    let returns = match config.discount_from.unwrap_or_default() {
        DiscountFrom::Step => batch.discounted_returns(&rewards, spec.discount),
        DiscountFrom::Start => batch.returns_discounted_from_start(&rewards, spec.discount),
    };
    (rewards, returns, metrics)
}

/// Rounds to the f32 grid the weights message carries.
fn to_f32_grid(params: &mut [f64]) {
    for p in params {
        *p = f64::from(*p as f32);
    }
}

impl Learner {
    pub fn new(
        spec: EnvSpec,
        network: &NetworkConfig,
        config: AlgorithmConfig,
        sampling: SamplingConfig,
        seed: u64,
    ) -> Result<Self, LearnerError> {
        config.validate()?;
        sampling.validate()?;
        let network = Network::new(network, spec.input_dim, spec.n_actions)?;
        let mut params = network.init_with_theta_limit(
            &mut stream_rng(seed, &[INIT_STREAM]),
            config.theta_init_limit,
        );
        to_f32_grid(&mut params);
        let baseline = Baseline::new(config.baseline, config.baseline_fit, network.n_params());
        let algo = AlgoState::new(&config, &params);
        Ok(Self {
            spec,
            sampling,
            seed,
            params,
            iteration: 0,
            policy_version: 0,
            env_steps: 0,
            baseline,
            non_finite_updates: 0,
            algo,
            exploration: None,
            explore_seconds: 0.0,
            generation: None,
            config,
            network,
        })
    }

    /// Adds the exploration bonus `config` names (none for `model = "none"`).
    pub fn with_exploration(mut self, config: &ExplorationConfig) -> Result<Self, LearnerError> {
        self.exploration = Exploration::for_run(config, &self.spec, self.config.algo)
            .map_err(LearnerError::Exploration)?;
        Ok(self)
    }

    pub fn exploration(&self) -> Option<&Exploration> {
        self.exploration.as_ref()
    }

    /// Seconds the exploration model took in the last iteration.
    pub fn explore_seconds(&self) -> f64 {
        self.explore_seconds
    }

    /// The state a checkpoint saves.
    pub fn state(&self) -> LearnerState {
        LearnerState {
            params: self.params.clone(),
            iteration: self.iteration,
            policy_version: self.policy_version,
            env_steps: self.env_steps,
            baseline: self.baseline.clone(),
            non_finite_updates: self.non_finite_updates,
            algo: self.algo.clone(),
            exploration: self.exploration.as_ref().map(Exploration::state),
        }
    }

    /// Continues from a saved state; refuses one that does not fit this learner's network
    /// or baseline.
    pub fn restore(&mut self, state: LearnerState) -> Result<(), String> {
        let n = self.network.n_params();
        if state.params.len() != n {
            return Err(format!(
                "{} parameters, the network has {n}",
                state.params.len()
            ));
        }
        if !state.params.iter().all(|p| p.is_finite()) {
            return Err("non-finite parameters".into());
        }
        let fits = match (&self.baseline, &state.baseline) {
            (Baseline::None, Baseline::None) => true,
            (Baseline::Linear { .. }, Baseline::Linear { coefficients }) => coefficients
                .as_ref()
                .is_none_or(|c| c.len() == 2 * self.network.input_dim() + 4),
            (Baseline::Compatible { fit, .. }, Baseline::Compatible { v, fit: saved }) => {
                v.len() == n && fit == saved
            }
            (Baseline::Value { .. }, Baseline::Value { params, scale }) => {
                let value_params = crate::baseline::value_network(&self.network).n_params() + 1;
                params.as_ref().is_none_or(|p| p.len() == value_params)
                    && scale.iter().all(|v| v.is_finite())
            }
            _ => false,
        };
        if !fits {
            return Err("its baseline does not match the config's".into());
        }
        if !self.algo.fits(&state.algo, n) {
            return Err("its algorithm's state does not match the config's".into());
        }
        match (&mut self.exploration, state.exploration) {
            (None, None) => {}
            (Some(model), Some(saved)) => model.restore(saved)?,
            (None, Some(saved)) => {
                return Err(format!(
                    "it has an exploration model ({}), the config names none",
                    saved.config.describe()
                ));
            }
            (Some(_), None) => {
                return Err("it has no exploration model, the config names one".into());
            }
        }
        self.params = state.params;
        self.iteration = state.iteration;
        self.policy_version = state.policy_version;
        self.env_steps = state.env_steps;
        self.baseline = state.baseline;
        self.non_finite_updates = state.non_finite_updates;
        self.algo = state.algo;
        self.generation = None;
        Ok(())
    }

    pub fn config(&self) -> &AlgorithmConfig {
        &self.config
    }

    pub fn network(&self) -> &Network {
        &self.network
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    pub fn sampling(&self) -> &SamplingConfig {
        &self.sampling
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The next iteration to sample.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// The version of the current parameters (bumped by every accepted update).
    pub fn policy_version(&self) -> u64 {
        self.policy_version
    }

    pub fn params(&self) -> &[f64] {
        &self.params
    }

    /// The current parameters as the weights message carries them.
    pub fn params_f32(&self) -> Vec<f32> {
        self.params.iter().map(|&p| p as f32).collect()
    }

    /// Prepares the iteration about to be collected: the evolution strategies ask their
    /// generation (from the stream at `(seed, ES, iteration)`, so asking again after a
    /// resume gives the same candidates). A no-op for the gradient methods.
    pub fn begin_iteration(&mut self) {
        if let AlgoState::Search(strategy) = &self.algo
            && self.generation.as_ref().map(|g| g.0) != Some(self.iteration)
        {
            let mut population =
                strategy.ask(&mut stream_rng(self.seed, &[ES_STREAM, self.iteration]));
            to_f32_grid(&mut population);
            self.generation = Some((self.iteration, population));
        }
    }

    /// The evolution strategy, if the algorithm is one.
    fn strategy(&self) -> Option<&Strategy> {
        match &self.algo {
            AlgoState::Search(strategy) => Some(strategy),
            AlgoState::Update(_) => None,
        }
    }

    /// The current generation's candidates, back to back (empty before `begin_iteration`).
    fn population(&self) -> &[f64] {
        self.generation.as_ref().map_or(&[], |(_, p)| p)
    }

    /// Slots of the next iteration: `sampling.slots`, or fewer when a population is smaller.
    pub fn slots(&self) -> usize {
        match self.strategy() {
            Some(s) => self.sampling.slots.min(s.population()).max(1),
            None => self.sampling.slots,
        }
    }

    /// The candidates slot `slot` evaluates: contiguous ranges in candidate order.
    fn candidate_range(&self, slot: u32) -> Option<(u32, u32)> {
        let strategy = self.strategy()?;
        let (pop, slots) = (strategy.population(), self.slots());
        let at = |j: usize| (j * pop / slots) as u32;
        Some((at(slot as usize), at(slot as usize + 1)))
    }

    /// The work of slot `slot` of the next iteration.
    pub fn work_item(&self, slot: u32) -> WorkItem {
        WorkItem {
            iteration: self.iteration,
            policy_version: self.policy_version,
            slot,
            copies: self.sampling.envs_per_slot as u32,
            steps_per_copy: self.sampling.steps_per_copy() as u32,
            seed: self.seed,
            candidates: self.candidate_range(slot),
            evaluation: None,
        }
    }

    /// The weights message of the next iteration: the parameters, or the generation.
    pub fn weights(&self) -> Weights {
        match self.strategy() {
            None => Weights {
                policy_version: self.policy_version,
                iteration: self.iteration,
                n_candidates: 1,
                params: self.params_f32().into(),
            },
            Some(strategy) => {
                debug_assert_eq!(
                    self.generation.as_ref().map(|g| g.0),
                    Some(self.iteration),
                    "begin_iteration first"
                );
                Weights {
                    policy_version: self.policy_version,
                    iteration: self.iteration,
                    n_candidates: strategy.population() as u32,
                    params: self.population().iter().map(|&p| p as f32).collect(),
                }
            }
        }
    }

    /// Checks a batch's recorded behaviour probabilities against the policy that should
    /// have produced them (relative 1e-4): catches an actor that sampled with the wrong
    /// weights. For the evolution strategies, episode e of slot j is candidate
    /// `begin_j + e`'s, and the slot must hold exactly one episode per candidate.
    pub fn check_behaviour(&self, batch: &SlotBatchView<'_>) -> Result<(), String> {
        let check = |params: &[f64], from: usize, to: usize| {
            check_probabilities(&self.network, params, batch, from..to, false)
        };
        let Some((begin, end)) = self.candidate_range(batch.meta.slot) else {
            return check(&self.params, 0, batch.actions.len());
        };
        let episodes = batch.episode_starts.len();
        if episodes != (end - begin) as usize {
            return Err(format!(
                "{episodes} episodes for candidates {begin}..{end} (one each)"
            ));
        }
        let p = self.network.n_params();
        for e in 0..episodes {
            let from = batch.episode_starts[e] as usize;
            let to = batch
                .episode_starts
                .get(e + 1)
                .map_or(batch.actions.len(), |&s| s as usize);
            let c = begin as usize + e;
            check(&self.population()[c * p..(c + 1) * p], from, to)
                .map_err(|why| format!("candidate {c}: {why}"))?;
        }
        Ok(())
    }

    /// Runs one iteration's update on `slots` (in slot order) and returns its metrics.
    pub fn step(&mut self, slots: &[SlotBatchView<'_>]) -> TrainMetrics {
        self.env_steps += slots.iter().map(|s| s.n_steps() as u64).sum::<u64>();
        match self.algo {
            AlgoState::Search(_) => self.step_generation(slots),
            AlgoState::Update(_) => self.step_update(slots),
        }
    }

    /// A gradient method's iteration: returns, baseline, advantages, the update.
    fn step_update(&mut self, slots: &[SlotBatchView<'_>]) -> TrainMetrics {
        let AlgoState::Update(state) = &mut self.algo else {
            return self.step_generation(slots);
        };
        let iteration = self.iteration;
        let truncate = self
            .sampling
            .truncate_to_steps
            .then_some(self.sampling.steps_per_iteration);
        let batch = IterationBatch::assemble(slots, truncate);
        let rollout = batch.rollout_stats(self.spec.discount);
        let a = self.network.n_actions();
        let mut forward = self.network.forward(&self.params, &batch.inputs);
        let probs_old = forward.probs().to_vec();
        let entropies: Vec<f64> = probs_old.chunks_exact(a).map(entropy).collect();
        let entropy_old = entropies.iter().sum::<f64>() / entropies.len() as f64;

        // Returns (with the entropy and exploration bonuses in the reward), baseline,
        // centring.
        let (rewards, returns, exploration) = returns(
            &self.config,
            &self.spec,
            &batch,
            &entropies,
            self.exploration.as_mut(),
            &mut self.explore_seconds,
        );
        let mut baseline_rng = stream_rng(self.seed, &[BASELINE_STREAM, iteration]);
        let values = self.baseline.values(
            &batch,
            &returns,
            &self.network,
            &self.params,
            self.config.baseline_l2,
            &mut baseline_rng,
        );
        let mut advantages: Vec<f64> = match self.config.gae_lambda {
            Some(lambda) => batch.gae(&rewards, &values, self.spec.discount, lambda),
            None => returns.iter().zip(&values).map(|(q, b)| q - b).collect(),
        };
        if self.config.center_adv {
            center(&mut advantages);
        }

        let mut input = UpdateInput {
            net: &self.network,
            params: &self.params,
            inputs: &batch.inputs,
            actions: &batch.actions,
            advantages: &advantages,
            forward: &mut forward,
            probs_old: &probs_old,
        };
        let outcome = match state {
            UpdateState::Cops { dual_warm } => {
                // COPS-GD fits w by Adam instead of conjugate gradient.
                let given_w = (self.config.algo == Algo::CopsGd).then(|| {
                    let settings = cops_gd::FitSettings {
                        l2: self.config.cops_gd_l2,
                        ..cops_gd::FitSettings::default()
                    };
                    cops_gd::fit(
                        &self.network,
                        &self.params,
                        &batch.inputs,
                        &batch.actions,
                        &advantages,
                        settings,
                        &mut stream_rng(self.seed, &[COPS_GD_STREAM, iteration]),
                    )
                    .0
                });
                let config = self.config.at_iteration(iteration);
                let (outcome, warm) =
                    cops_cg::step_with(&mut input, &config, &entropies, *dual_warm, given_w);
                if warm.0.is_finite() && warm.1.is_finite() {
                    *dual_warm = warm;
                }
                outcome
            }
            UpdateState::Stateless if self.config.algo == Algo::Rwr => {
                rwr::step(&mut input, entropy_old)
            }
            UpdateState::Stateless => trpo::step(&mut input, &self.config, entropy_old),
            UpdateState::Vpg(adam) => vpg::step(&mut input, &self.config, adam, entropy_old),
        };
        drop(forward);
        if outcome.non_finite {
            self.non_finite_updates += 1;
        }
        let mut accepted = false;
        if let Some(mut params) = outcome.params.clone() {
            to_f32_grid(&mut params);
            if params.iter().all(|p| p.is_finite()) {
                self.params = params;
                accepted = true;
            } else {
                self.non_finite_updates += 1;
            }
        }
        if accepted {
            self.policy_version += 1;
        }
        self.iteration += 1;
        TrainMetrics {
            iteration,
            env_steps: self.env_steps,
            return_mean: rollout.return_mean,
            disc_return_mean: rollout.disc_return_mean,
            ep_len_mean: rollout.ep_len_mean,
            episodes: rollout.episodes as u64,
            entropy: entropy_old,
            kl: outcome.kl,
            kl_dual: outcome.kl_dual,
            entropy_drop: entropy_old - outcome.entropy_new,
            eta: outcome.eta,
            omega: outcome.omega,
            step_scale: outcome.step_scale,
            line_search_ok: outcome.line_search_ok,
            eta_floored: outcome.eta_floored,
            cg_residual: outcome.cg_residual,
            non_finite_updates: self.non_finite_updates,
            exploration,
        }
    }

    /// An evolution strategy's generation: fitness is each candidate's discounted return,
    /// told in candidate order; the policy becomes the distribution's mean.
    fn step_generation(&mut self, slots: &[SlotBatchView<'_>]) -> TrainMetrics {
        let AlgoState::Search(strategy) = &mut self.algo else {
            return self.step_update(slots);
        };
        let population = self
            .generation
            .as_ref()
            .map_or(&[][..], |(_, p)| p.as_slice());
        let iteration = self.iteration;
        let batch = IterationBatch::assemble(slots, None);
        let rollout = batch.rollout_stats(self.spec.discount);
        let returns = batch.discounted_returns(&batch.rewards, self.spec.discount);
        let fitness: Vec<f64> = (0..batch.n_episodes())
            .map(|e| returns[batch.episode(e).start])
            .collect();
        // The mean entropy of each candidate's policy over the states it visited.
        let (p, a, d) = (
            self.network.n_params(),
            self.network.n_actions(),
            self.network.input_dim(),
        );
        let mut entropy_sum = 0.0;
        for e in 0..batch.n_episodes() {
            let steps = batch.episode(e);
            let params = &population[e * p..(e + 1) * p];
            let fwd = self
                .network
                .forward(params, &batch.inputs[steps.start * d..steps.end * d]);
            entropy_sum += fwd.probs().chunks_exact(a).map(entropy).sum::<f64>();
        }
        let entropy_old = entropy_sum / batch.len().max(1) as f64;
        let complete = fitness.len() == strategy.population();
        let mut accepted = false;
        if complete {
            strategy.tell(population, &fitness);
            let mut mean = strategy.mean().to_vec();
            to_f32_grid(&mut mean);
            if mean.iter().all(|v| v.is_finite()) {
                self.params = mean;
                accepted = true;
            }
        }
        if !accepted {
            self.non_finite_updates += 1;
        }
        self.policy_version += 1;
        self.iteration += 1;
        TrainMetrics {
            iteration,
            env_steps: self.env_steps,
            return_mean: rollout.return_mean,
            disc_return_mean: rollout.disc_return_mean,
            ep_len_mean: rollout.ep_len_mean,
            episodes: rollout.episodes as u64,
            entropy: entropy_old,
            kl: f64::NAN,
            kl_dual: f64::NAN,
            entropy_drop: f64::NAN,
            eta: f64::NAN,
            omega: f64::NAN,
            step_scale: f64::NAN,
            line_search_ok: accepted,
            eta_floored: false,
            cg_residual: f64::NAN,
            non_finite_updates: self.non_finite_updates,
            exploration: None,
        }
    }
}

/// Checks the recorded behaviour probabilities of `batch`'s steps `steps` against the
/// policy at `params` (relative 1e-4), and with `greedy` that each action was the most
/// probable one (the first of equals): catches an actor that sampled with other weights.
pub fn check_probabilities(
    network: &protocol::Network,
    params: &[f64],
    batch: &SlotBatchView<'_>,
    steps: std::ops::Range<usize>,
    greedy: bool,
) -> Result<(), String> {
    let (d, a) = (network.input_dim(), network.n_actions());
    let from = steps.start;
    let fwd = network.forward(params, &batch.inputs[from * d..steps.end * d]);
    for t in steps {
        let probs = &fwd.probs()[(t - from) * a..(t - from + 1) * a];
        let (action, recorded) = (batch.actions[t] as usize, batch.behaviour_probs[t]);
        let ours = probs[action];
        if (f64::from(recorded) - ours).abs() > 1e-4 * ours {
            return Err(format!(
                "step {t}: behaviour probability {recorded} differs from the policy's {ours}"
            ));
        }
        // The actor's argmax ran on the per-row kernel, this one on the batched forward:
        // an action within 1e-9 of the best counts as the best.
        let best = probs.iter().copied().fold(f64::MIN, f64::max);
        if greedy && ours < best * (1.0 - 1e-9) {
            return Err(format!(
                "step {t}: action {action} (probability {ours}) is not the policy's most probable ({best})"
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A learner for a small made-up env (5 inputs, 3 actions), seed 7.
    pub(crate) fn learner(config: AlgorithmConfig) -> Result<Learner, LearnerError> {
        let spec = EnvSpec {
            id: "test".into(),
            input_dim: 5,
            n_actions: 3,
            discount: 0.9,
            horizon: Some(10),
            reward_scale: 1.0,
            options: String::new(),
            symbols: protocol::SymbolSpec::default(),
        };
        Learner::new(
            spec,
            &NetworkConfig::default(),
            config,
            SamplingConfig::default(),
            7,
        )
    }

    #[test]
    fn theta_init_limit_sets_only_the_initial_theta() {
        let glorot = learner(AlgorithmConfig::default()).unwrap();
        let small = learner(AlgorithmConfig {
            theta_init_limit: Some(0.05),
            ..AlgorithmConfig::default()
        })
        .unwrap();
        let theta = glorot.network().theta_range();
        assert_eq!(
            glorot.params()[..theta.start],
            small.params()[..theta.start]
        );
        assert!(
            small.params()[theta.clone()]
                .iter()
                .all(|v| v.abs() <= 0.05)
        );
        let glorot_max = glorot.params()[theta]
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(glorot_max > 0.3, "Glorot's theta is wider ({glorot_max})");
        let bad = learner(AlgorithmConfig {
            theta_init_limit: Some(0.0),
            ..AlgorithmConfig::default()
        });
        assert!(
            matches!(bad, Err(e) if e.to_string().contains("algorithm.theta_init_limit")),
            "a zero limit is refused by name"
        );
    }
}
