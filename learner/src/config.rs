//! The learner's config sections: `[algorithm]` and `[sampling]` (docs/algorithms.md key names).

use serde::{Deserialize, Serialize};

/// `[run]`: how long and from which seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    pub iterations: u64,
    pub seed: u64,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            iterations: 100,
            seed: 0,
        }
    }
}

/// Which update the learner runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    #[default]
    CopsCg,
    CopsGd,
    Trpo,
    TrpoEnt,
    Tnpg,
    Vpg,
    Rwr,
    Cem,
    CmaEs,
}

impl Algo {
    pub const ALL: [Algo; 9] = [
        Algo::CopsCg,
        Algo::CopsGd,
        Algo::Trpo,
        Algo::TrpoEnt,
        Algo::Tnpg,
        Algo::Vpg,
        Algo::Rwr,
        Algo::Cem,
        Algo::CmaEs,
    ];

    /// The `[algorithm]` keys this algorithm never reads (COPS' own): its runs do not depend
    /// on them, so a sweep ignores them when it matches finished runs, and changing a COPS
    /// setting leaves the baselines' runs valid. A test trains every other algorithm with
    /// them changed and finds the same metrics.
    pub fn unread_keys(self) -> &'static [&'static str] {
        match self {
            Algo::CopsCg | Algo::CopsGd => &[],
            _ => &[
                "entropy_loss_bound",
                "line_search",
                "eta_floor",
                "dual_start",
                "entropy_loss_bound_end",
                "entropy_loss_decay_iterations",
            ],
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Algo::CopsCg => "cops-cg",
            Algo::CopsGd => "cops-gd",
            Algo::Trpo => "trpo",
            Algo::TrpoEnt => "trpo-ent",
            Algo::Tnpg => "tnpg",
            Algo::Vpg => "vpg",
            Algo::Rwr => "rwr",
            Algo::Cem => "cem",
            Algo::CmaEs => "cma-es",
        }
    }
}

impl std::str::FromStr for Algo {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Algo::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Algo::ALL.iter().map(|a| a.name()).collect();
                format!("unknown algorithm `{s}`; valid: {}", names.join(", "))
            })
    }
}

/// The learned baseline subtracted from the returns (docs/algorithms.md Section 2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BaselineKind {
    #[default]
    None,
    Linear,
    Compatible,
    /// A value network of the policy's architecture (docs/algorithms.md Section 2).
    Value,
}

/// Which batch the compatible baseline is fitted on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BaselineFit {
    /// The current batch, then predicted on it (docs/algorithms.md Section 2's decision).
    #[default]
    Current,
    /// The previous batch: predict with the v fitted last iteration, then fit on this one.
    Previous,
}

/// Which step scale COPS-CG's backtracking line search applies to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LineSearch {
    /// Scale the beta step only; theta takes its closed-form update (the thesis).
    #[default]
    Beta,
    /// Scale the theta change and the beta step together.
    Joint,
    /// Try eta' = eta / s for both blocks, omega kept (the COPOS code).
    Eta,
    /// `Beta`, and when every one of its candidates fails (theta's closed form alone can
    /// break the KL bound once omega shrinks a peaked policy), `Joint` from s = 0.8 down
    /// instead of a rejected step. Our variant, not the thesis': it breaks the streaks of rejected steps
    /// that `Beta` runs into (docs/findings.md).
    #[serde(rename = "beta-joint")]
    BetaJoint,
    /// The COPOS code's whole rule (`eta_search` in the authors' trpo_mpi fork): 10
    /// bisection steps on a ratio r in [0.1, 10] from r = 10, candidates `eta' = r eta` for
    /// both blocks, keeping the best surrogate among those with KL(old || new) <= epsilon (no
    /// improvement over the old policy asked; a better candidate becomes the base that later
    /// ratios multiply); then omega re-solved at the chosen eta, and that step taken
    /// unconditionally, even when no candidate passed. Our variant, for an experiment
    /// (`results/penalty-scale`). Its dual starts cold unless `dual_start` says otherwise.
    Copos,
}

/// Where COPS' dual solver starts each iteration.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DualStart {
    /// From the previous iteration's solution.
    #[default]
    Warm,
    /// From (eta, omega) = (1, 0.5), as the COPOS code does. Near a uniform policy with
    /// epsilon = kappa the dual depends on eta + omega only, so where the solver lands on
    /// that ridge depends on where it starts.
    Cold,
}

/// The cold start of COPS' dual: the COPOS code's (eta, omega).
pub const DUAL_COLD_START: (f64, f64) = (1.0, 0.5);

/// How COPS-CG keeps eta from collapsing (docs/algorithms.md Section 3.4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EtaFloor {
    /// Floor eta at TRPO's full-step eta and re-solve omega.
    #[default]
    Trpo,
    /// Keep the dual's (eta, omega) for theta; cap the beta step's scale at 1 / eta_min.
    Cap,
    /// The thesis' literal rule: the dual's bounds only.
    None,
    /// `"q"`: the dual's (eta, omega) for theta and the beta step `w_beta / (eta + omega)`,
    /// the scale of theta's closed form; with omega = 0, `cap`. Not a floor, despite the key:
    /// between `cap`'s `1 / eta_min` and the thesis' `1 / eta` when the cap binds (the config
    /// value stays `q`, so the committed runs that used it still resolve). Our variant, for an
    /// experiment (`results/rejected-steps`), not a recommendation: the thesis' `w_beta / eta`
    /// is the consistent one, since the logits' Jacobian in beta scales with theta, which the
    /// closed form shrinks by eta / (eta + omega) (a test shows it).
    #[serde(rename = "q")]
    ThetaScale,
}

/// Where the Monte-Carlo return's discount starts (docs/algorithms.md Section 2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DiscountFrom {
    /// `Qhat_t = sum_{h >= t} gamma^(h-t) r_h`: rllab's `discount_cumsum`, our default.
    #[default]
    Step,
    /// `sum_{h >= t} gamma^h r_h = gamma^t Qhat_t`: the thesis' eq. 2.22 and Algorithm 1
    /// read literally (docs/algorithms.md Section 2 takes it for a typo), the unbiased gradient of the discounted
    /// return. Our variant, for an experiment (`results/discount-from`).
    Start,
}

/// `[algorithm]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlgorithmConfig {
    pub algo: Algo,
    /// epsilon: the bound on the mean KL per step (TRPO's delta).
    pub kl_bound: f64,
    /// kappa: the bound on the entropy loss per step; `inf` turns it off.
    pub entropy_loss_bound: f64,
    pub cg_iters: usize,
    /// lambda, added to the Fisher matrix; shared by COPS, TRPO and TNPG.
    pub cg_damping: f64,
    pub line_search: LineSearch,
    pub eta_floor: EtaFloor,
    pub line_search_ratio: f64,
    pub line_search_max_tries: usize,
    pub baseline: BaselineKind,
    /// L2 weight of the compatible baseline's fit.
    pub baseline_l2: f64,
    /// Which batch the compatible baseline is fitted on.
    pub baseline_fit: BaselineFit,
    pub center_adv: bool,
    /// TRPO with augmented entropy: the entropy bonus weight.
    pub entcoeff: f64,
    /// TRPO+entropy: add the entropy to the reward (thesis eq. 3.19) instead of the objective.
    pub entropy_in_reward: bool,
    /// TNPG: keep a step that violates the KL bound or fails to improve.
    pub accept_violation: bool,
    /// VPG: Adam's learning rate.
    pub learning_rate: f64,
    /// COPS-GD: L2 weight `lambda_reg` of the least-squares fit of (w, v).
    pub cops_gd_l2: f64,
    /// CEM: candidates per generation, the elite fraction, the initial std, and the extra
    /// std that decays linearly to 0 over `cem_extra_decay` generations.
    pub cem_n_samples: usize,
    pub cem_elite_frac: f64,
    pub cem_init_std: f64,
    pub cem_extra_std: f64,
    pub cem_extra_decay: f64,
    /// CMA-ES: the initial step size, the population (0: Hansen's `4 + floor(3 ln P)`), and
    /// the separable (diagonal covariance) variant.
    pub cma_sigma0: f64,
    pub cma_lambda: usize,
    pub cma_separable: bool,
    /// Initial theta (the output layer) uniform in `[-limit, limit]` instead of
    /// Glorot-uniform: the COPOS code's `U(-0.1, 0.1)`, which starts from a nearly uniform
    /// policy. Absent: Glorot, rllab's choice and ours. Not written when absent, so
    /// configs that never set it resolve as before.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub theta_init_limit: Option<f64>,
    /// Where the returns' discount starts. Absent: `step`, the default. Not written when
    /// absent, so configs that never set it resolve as before.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub discount_from: Option<DiscountFrom>,
    /// Where COPS' dual starts. Absent: `cold` with `line_search = "copos"` (the COPOS
    /// code), `warm` otherwise. Not written when absent, so configs that never set it
    /// resolve as before.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dual_start: Option<DualStart>,
    /// kappa's schedule: from `entropy_loss_bound` at iteration 0 linearly to this at
    /// iteration `entropy_loss_decay_iterations`, then constant. Absent (both): constant.
    /// Not written when absent, so configs that never set it resolve as before.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub entropy_loss_bound_end: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub entropy_loss_decay_iterations: Option<u64>,
    /// GAE's lambda: advantages `sum_k (gamma lambda)^k delta_{t+k}` from the baseline's
    /// values. Absent: the returns minus the baseline (lambda = 1 without the recursion's
    /// rounding). Not written when absent, so configs that never set it resolve as before.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gae_lambda: Option<f64>,
}

impl Default for AlgorithmConfig {
    fn default() -> Self {
        Self {
            algo: Algo::CopsCg,
            kl_bound: 0.01,
            entropy_loss_bound: 0.005,
            cg_iters: 10,
            cg_damping: 1e-5,
            line_search: LineSearch::Beta,
            eta_floor: EtaFloor::Trpo,
            line_search_ratio: 0.8,
            line_search_max_tries: 15,
            baseline: BaselineKind::None,
            baseline_l2: 1e-3,
            baseline_fit: BaselineFit::Current,
            center_adv: true,
            entcoeff: 0.01,
            entropy_in_reward: false,
            accept_violation: false,
            learning_rate: 1e-3,
            cops_gd_l2: 1e-3,
            cem_n_samples: 100,
            cem_elite_frac: 0.05,
            cem_init_std: 1.0,
            cem_extra_std: 1.0,
            cem_extra_decay: 100.0,
            cma_sigma0: 1.0,
            cma_lambda: 0,
            cma_separable: false,
            theta_init_limit: None,
            discount_from: None,
            dual_start: None,
            entropy_loss_bound_end: None,
            entropy_loss_decay_iterations: None,
            gae_lambda: None,
        }
    }
}

/// `[sampling]`: how an iteration's batch is cut into slots (docs/design.md Section 4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplingConfig {
    pub steps_per_iteration: usize,
    pub slots: usize,
    pub envs_per_slot: usize,
    /// Keep whole episodes in slot order until `steps_per_iteration` is reached.
    pub truncate_to_steps: bool,
    /// Seconds a slot may stay with an actor before it is handed to another.
    pub slot_lease_s: f64,
}

impl Default for SamplingConfig {
    fn default() -> Self {
        Self {
            steps_per_iteration: 5000,
            slots: 8,
            envs_per_slot: 2,
            truncate_to_steps: true,
            slot_lease_s: 30.0,
        }
    }
}

impl SamplingConfig {
    /// Each copy's step quota: `ceil(steps_per_iteration / (slots * envs_per_slot))`.
    pub fn steps_per_copy(&self) -> usize {
        self.steps_per_iteration
            .div_ceil(self.slots * self.envs_per_slot)
            .max(1)
    }
}

/// Why a config value is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config key `{key}`: {expected}")]
pub struct BadValue {
    pub key: &'static str,
    pub expected: &'static str,
}

impl AlgorithmConfig {
    /// `dual_start` resolved: absent, `cold` for the COPOS line search and `warm` otherwise.
    pub fn dual_start(&self) -> DualStart {
        self.dual_start.unwrap_or(match self.line_search {
            LineSearch::Copos => DualStart::Cold,
            _ => DualStart::Warm,
        })
    }

    /// kappa at `iteration`, on its schedule.
    pub fn entropy_loss_bound_at(&self, iteration: u64) -> f64 {
        match (
            self.entropy_loss_bound_end,
            self.entropy_loss_decay_iterations,
        ) {
            (Some(end), Some(n)) => {
                let done = iteration.min(n) as f64 / n as f64;
                self.entropy_loss_bound + (end - self.entropy_loss_bound) * done
            }
            _ => self.entropy_loss_bound,
        }
    }

    /// This config with kappa at its value for `iteration` (what an update reads).
    pub fn at_iteration(&self, iteration: u64) -> Self {
        Self {
            entropy_loss_bound: self.entropy_loss_bound_at(iteration),
            ..self.clone()
        }
    }

    pub fn validate(&self) -> Result<(), BadValue> {
        let fail = |key, expected| Err(BadValue { key, expected });
        if !(self.kl_bound.is_finite() && self.kl_bound > 0.0) {
            return fail("algorithm.kl_bound", "a finite positive number");
        }
        if self.entropy_loss_bound.is_nan() || self.entropy_loss_bound <= 0.0 {
            return fail("algorithm.entropy_loss_bound", "a positive number or inf");
        }
        match (
            self.entropy_loss_bound_end,
            self.entropy_loss_decay_iterations,
        ) {
            (None, None) => {}
            (Some(end), Some(n)) => {
                if !(end.is_finite() && end > 0.0) {
                    return fail(
                        "algorithm.entropy_loss_bound_end",
                        "a finite positive number",
                    );
                }
                if !self.entropy_loss_bound.is_finite() {
                    return fail(
                        "algorithm.entropy_loss_bound",
                        "a finite number when entropy_loss_bound_end sets a schedule",
                    );
                }
                if n == 0 {
                    return fail("algorithm.entropy_loss_decay_iterations", "at least 1");
                }
            }
            (Some(_), None) => {
                return fail(
                    "algorithm.entropy_loss_decay_iterations",
                    "set with entropy_loss_bound_end (the iterations kappa takes to get there)",
                );
            }
            (None, Some(_)) => {
                return fail(
                    "algorithm.entropy_loss_bound_end",
                    "set with entropy_loss_decay_iterations (kappa's value at its end)",
                );
            }
        }
        if self.cg_iters == 0 {
            return fail("algorithm.cg_iters", "at least 1");
        }
        if !(self.cg_damping.is_finite() && self.cg_damping >= 0.0) {
            return fail("algorithm.cg_damping", "a finite number >= 0");
        }
        if !(self.line_search_ratio > 0.0 && self.line_search_ratio < 1.0) {
            return fail("algorithm.line_search_ratio", "a number in (0, 1)");
        }
        if self.line_search_max_tries == 0 {
            return fail("algorithm.line_search_max_tries", "at least 1");
        }
        // The COPOS rule sets the beta step from its own eta (w_beta / eta'): a floor that
        // only changes the beta step's scale would be silently ignored.
        if self.line_search == LineSearch::Copos
            && matches!(self.eta_floor, EtaFloor::Cap | EtaFloor::ThetaScale)
        {
            return fail(
                "algorithm.eta_floor",
                "`none` or `trpo` with line_search = \"copos\" (its eta search sets the beta step)",
            );
        }
        if !(self.entcoeff.is_finite() && self.entcoeff >= 0.0) {
            return fail("algorithm.entcoeff", "a finite number >= 0");
        }
        if !(self.cops_gd_l2.is_finite() && self.cops_gd_l2 >= 0.0) {
            return fail("algorithm.cops_gd_l2", "a finite number >= 0");
        }
        if let Some(limit) = self.theta_init_limit
            && !(limit.is_finite() && limit > 0.0)
        {
            return fail("algorithm.theta_init_limit", "a finite positive number");
        }
        if self.cem_n_samples == 0 {
            return fail("algorithm.cem_n_samples", "at least 1");
        }
        if !(self.cem_elite_frac > 0.0 && self.cem_elite_frac <= 1.0) {
            return fail("algorithm.cem_elite_frac", "a number in (0, 1]");
        }
        for (key, v) in [
            ("algorithm.cem_init_std", self.cem_init_std),
            ("algorithm.cem_extra_std", self.cem_extra_std),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return fail(key, "a finite number >= 0");
            }
        }
        if !(self.cem_extra_decay.is_finite() && self.cem_extra_decay > 0.0) {
            return fail(
                "algorithm.cem_extra_decay",
                "a finite positive number of generations",
            );
        }
        if !(self.cma_sigma0.is_finite() && self.cma_sigma0 > 0.0) {
            return fail("algorithm.cma_sigma0", "a finite positive number");
        }
        if self.cma_lambda == 1 {
            return fail("algorithm.cma_lambda", "0 (Hansen's default) or at least 2");
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return fail("algorithm.learning_rate", "a finite positive number");
        }
        if !(self.baseline_l2.is_finite() && self.baseline_l2 >= 0.0) {
            return fail("algorithm.baseline_l2", "a finite number >= 0");
        }
        if let Some(lambda) = self.gae_lambda {
            if !(0.0..=1.0).contains(&lambda) {
                return fail("algorithm.gae_lambda", "a number in [0, 1]");
            }
            // Without values GAE would only shorten the discount: say so instead.
            if self.baseline == BaselineKind::None {
                return fail(
                    "algorithm.gae_lambda",
                    "unset with baseline = \"none\" (GAE needs the baseline's values)",
                );
            }
            if self.discount_from == Some(DiscountFrom::Start) {
                return fail(
                    "algorithm.gae_lambda",
                    "unset with discount_from = \"start\" (GAE discounts from each step)",
                );
            }
        }
        Ok(())
    }
}

impl SamplingConfig {
    pub fn validate(&self) -> Result<(), BadValue> {
        let fail = |key, expected| Err(BadValue { key, expected });
        if self.steps_per_iteration == 0 {
            return fail("sampling.steps_per_iteration", "at least 1");
        }
        if self.slots == 0 || self.slots > u32::MAX as usize {
            return fail("sampling.slots", "at least 1");
        }
        if self.envs_per_slot == 0 || self.envs_per_slot > protocol::transport::MAX_COPIES as usize
        {
            return fail("sampling.envs_per_slot", "an integer in 1..=4096");
        }
        // An actor refuses a slot larger than this (protocol::transport::MAX_SLOT_STEPS).
        if (self.steps_per_copy() * self.envs_per_slot) as u64 > protocol::transport::MAX_SLOT_STEPS
        {
            return fail(
                "sampling.steps_per_iteration",
                "at most 16777216 steps a slot (steps_per_iteration / slots)",
            );
        }
        if !(self.slot_lease_s.is_finite() && self.slot_lease_s > 0.0) {
            return fail(
                "sampling.slot_lease_s",
                "a finite positive number of seconds",
            );
        }
        Ok(())
    }
}

/// `[checkpoint]`: how often the learner saves its whole state (docs/design.md Section 5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// A checkpoint after every this many iterations; 0 writes only the final one (at the
    /// end of the run and on Ctrl-C).
    pub every_iterations: u64,
    /// How many checkpoints to keep (the newest).
    pub keep: usize,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self {
            every_iterations: 10,
            keep: 3,
        }
    }
}

impl CheckpointConfig {
    pub fn validate(&self) -> Result<(), BadValue> {
        if self.keep == 0 {
            return Err(BadValue {
                key: "checkpoint.keep",
                expected: "at least 1",
            });
        }
        Ok(())
    }
}

/// `[actors]`: how much misbehaviour an actor is allowed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorsConfig {
    /// Header failures (protocol version, spec hash, stale policy version) after which an
    /// actor gets no more work.
    pub max_rejected: u32,
}

impl Default for ActorsConfig {
    fn default() -> Self {
        Self { max_rejected: 5 }
    }
}

impl ActorsConfig {
    pub fn validate(&self) -> Result<(), BadValue> {
        if self.max_rejected == 0 {
            return Err(BadValue {
                key: "actors.max_rejected",
                expected: "at least 1",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kappa_follows_its_schedule_and_then_stays() {
        let constant = AlgorithmConfig::default();
        assert_eq!(constant.entropy_loss_bound_at(10_000), 0.005);
        let scheduled = AlgorithmConfig {
            entropy_loss_bound: 0.02,
            entropy_loss_bound_end: Some(0.004),
            entropy_loss_decay_iterations: Some(400),
            ..AlgorithmConfig::default()
        };
        assert!(scheduled.validate().is_ok());
        for (k, kappa) in [
            (0, 0.02),
            (100, 0.016),
            (200, 0.012),
            (400, 0.004),
            (3000, 0.004),
        ] {
            let at = scheduled.at_iteration(k);
            assert!((at.entropy_loss_bound - kappa).abs() < 1e-15, "{k}: {at:?}");
            assert_eq!(at.kl_bound, scheduled.kl_bound);
        }
        // Absent, the schedule is not written: configs that never set it resolve as before.
        let table = toml::Table::try_from(&constant).unwrap();
        assert!(!table.contains_key("entropy_loss_bound_end"));
    }
}
