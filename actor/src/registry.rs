//! Environment ids, their options, and the factory that builds them.
//!
//! An environment is named by an id (`pocman`, `fvrs-5-7-noise`, `rocksample-7-8`, ...) and
//! tuned by the options the spec names. [`EnvConfig`] is the `[env]` section of a run's
//! config; [`make_env`] checks it (an unknown id or an option that does not apply is a
//! one-line error) and builds an [`AnyEnv`], the closed set of built-in simulators.

use std::sync::Arc;

use protocol::EnvSpec;
use serde::{Deserialize, Serialize};

use crate::env::{Env, EnvRng, Step};
use crate::fvrs::{Fvrs, Variant};
use crate::pocman::{Pocman, PocmanOptions, SmellRule};
use crate::rocks::{EdgeRule, Layout, RockGrid, reward};
use crate::rocksample::RockSample;

/// Every built-in environment id.
pub const ENV_IDS: [&str; 12] = [
    "fvrs-5-5-full",
    "fvrs-5-5-noise",
    "fvrs-5-7-full",
    "fvrs-5-7-noise",
    "fvrs-7-8-full",
    "fvrs-7-8-noise",
    "rocksample-4-4",
    "rocksample-5-5",
    "rocksample-5-7",
    "rocksample-7-8",
    "rocksample-11-11",
    "pocman",
];

/// The `[env]` section: an id and the options the spec names. An option left out takes the
/// environment's default (thesis Tables B.1, B.2 and docs/environments.md Section 4.1).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    pub id: String,
    /// Steps after which an episode is truncated; 0 means no cap.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub horizon: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub discount: Option<f64>,
    /// Factor applied to every reward before it leaves the actor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reward_scale: Option<f64>,
    /// Observation rows in the policy input (FVRS noise, RockSample, Pocman; 1 for FVRS full).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub history_length: Option<usize>,
    /// RockSample/FVRS: what a move across the N, S or W edge does.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub edge: Option<EdgeRule>,
    /// RockSample/FVRS: the sensor's half-efficiency distance d0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub half_efficiency_distance: Option<f64>,
    /// RockSample/FVRS: the reward, in standard units, of a move across the N, S or W edge
    /// and of a Sample on an empty cell or a collected rock (default -100).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub penalty: Option<f64>,
    /// Pocman: which cells pocman smells food in.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub smell: Option<SmellRule>,
    /// Pocman: add the fifth ghost of thesis Figure 3.6 (b).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub extra_ghost: Option<bool>,
    /// Pocman: the number of standard ghosts (0 to 4).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ghosts: Option<usize>,
}

impl EnvConfig {
    /// The config of `id` with every option at its default.
    pub fn new(id: &str) -> Self {
        Self {
            id: id.to_string(),
            ..Self::default()
        }
    }
}

/// Why an environment could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("unknown env id `{id}`; valid ids: {}", ENV_IDS.join(", "))]
    UnknownId { id: String },
    #[error("env option `{option}` does not apply to `{id}`")]
    NotApplicable { id: String, option: &'static str },
    #[error("env option `{option}` of `{id}`: {expected}")]
    BadValue {
        id: String,
        option: &'static str,
        expected: &'static str,
    },
}

/// Any built-in environment.
#[derive(Clone, Debug)]
pub enum AnyEnv {
    Pocman(Box<Pocman>),
    RockSample(RockSample),
    Fvrs(Fvrs),
}

macro_rules! dispatch {
    ($self:expr, $env:ident => $call:expr) => {
        match $self {
            AnyEnv::Pocman($env) => $call,
            AnyEnv::RockSample($env) => $call,
            AnyEnv::Fvrs($env) => $call,
        }
    };
}

impl Env for AnyEnv {
    fn spec(&self) -> &EnvSpec {
        dispatch!(self, e => e.spec())
    }
    #[inline]
    fn reset(&mut self, rng: &mut EnvRng) {
        dispatch!(self, e => e.reset(rng))
    }
    #[inline]
    fn step(&mut self, action: usize, rng: &mut EnvRng) -> Step {
        dispatch!(self, e => e.step(action, rng))
    }
    #[inline]
    fn legal_actions(&self, legal: &mut [bool]) {
        dispatch!(self, e => e.legal_actions(legal))
    }
    #[inline]
    fn write_input(&self, input: &mut [f32]) {
        dispatch!(self, e => e.write_input(input))
    }
    #[inline]
    fn symbol(&self) -> crate::env::Symbol {
        dispatch!(self, e => e.symbol())
    }
}

/// The family an id names, with its grid size where it has one.
enum Family {
    Pocman,
    RockSample {
        n: usize,
        k: usize,
    },
    Fvrs {
        n: usize,
        k: usize,
        variant: Variant,
    },
}

fn parse_id(id: &str) -> Option<Family> {
    if !ENV_IDS.contains(&id) {
        return None;
    }
    if id == "pocman" {
        return Some(Family::Pocman);
    }
    let parts: Vec<&str> = id.split('-').collect();
    let n = parts.get(1)?.parse().ok()?;
    let k = parts.get(2)?.parse().ok()?;
    match (parts[0], parts.get(3)) {
        ("rocksample", None) => Some(Family::RockSample { n, k }),
        ("fvrs", Some(&"full")) => Some(Family::Fvrs {
            n,
            k,
            variant: Variant::Full,
        }),
        ("fvrs", Some(&"noise")) => Some(Family::Fvrs {
            n,
            k,
            variant: Variant::Noise,
        }),
        _ => None,
    }
}

/// Thesis Table B.1 horizons (FVRS) and docs/environments.md Section 4.1 (RockSample).
fn rock_horizon(n: usize, k: usize) -> u32 {
    match (n, k) {
        (4, 4) | (5, 5) => 25,
        (5, 7) => 35,
        (7, 8) => 50,
        _ => 100,
    }
}

/// RockSample's sensor half-efficiency distance (docs/environments.md Section 1.3).
pub const ROCKSAMPLE_HALF_EFFICIENCY_DISTANCE: f64 = 20.0;
/// The discount of RockSample and FVRS.
pub const ROCK_DISCOUNT: f64 = 0.95;
/// The reward scale of the thesis' FVRS tables.
pub const FVRS_REWARD_SCALE: f64 = 0.1;
/// History rows of FVRS noise, RockSample and Pocman (Tables B.1, B.2, Section 4.1).
pub const DEFAULT_HISTORY_LENGTH: usize = 15;
/// Pocman's horizon and discount (Table B.2).
pub const POCMAN_HORIZON: u32 = 400;
pub const POCMAN_DISCOUNT: f64 = 0.99;

/// FVRS's half-efficiency distance: a quarter of the grid diagonal (docs/environments.md Section 2).
pub fn fvrs_half_efficiency_distance(n: usize) -> f64 {
    (n as f64 - 1.0) * std::f64::consts::SQRT_2 / 4.0
}

/// The canonical text of the dynamics options that differ from their defaults (`key=value`,
/// in a fixed order, joined by `,`): [`EnvSpec::options`], which enters the spec hash.
fn options_text(options: &[(&str, String)]) -> String {
    let parts: Vec<String> = options.iter().map(|(k, v)| format!("{k}={v}")).collect();
    parts.join(",")
}

/// Builds the environment `config` describes.
pub fn make_env(config: &EnvConfig) -> Result<AnyEnv, EnvError> {
    let id = config.id.as_str();
    let family = parse_id(id).ok_or_else(|| EnvError::UnknownId { id: id.to_string() })?;
    let options = Options { config, id };
    match family {
        Family::Pocman => options.pocman(),
        Family::RockSample { n, k } => options.rocks(n, k, None),
        Family::Fvrs { n, k, variant } => options.rocks(n, k, Some(variant)),
    }
}

/// The `[env]` options of one id, checked as they are read.
struct Options<'a> {
    config: &'a EnvConfig,
    id: &'a str,
}

impl Options<'_> {
    fn not_for(&self, option: &'static str) -> EnvError {
        EnvError::NotApplicable {
            id: self.id.to_string(),
            option,
        }
    }

    fn bad(&self, option: &'static str, expected: &'static str) -> EnvError {
        EnvError::BadValue {
            id: self.id.to_string(),
            option,
            expected,
        }
    }

    /// Fails on the first option of `options` that is set: they do not apply to this id.
    fn refuse(&self, options: &[(bool, &'static str)]) -> Result<(), EnvError> {
        match options.iter().find(|(set, _)| *set) {
            Some((_, option)) => Err(self.not_for(option)),
            None => Ok(()),
        }
    }

    fn discount(&self, default: f64) -> Result<f64, EnvError> {
        match self.config.discount {
            None => Ok(default),
            Some(d) if d > 0.0 && d <= 1.0 => Ok(d),
            Some(_) => Err(self.bad("discount", "expected a number in (0, 1]")),
        }
    }

    fn reward_scale(&self, default: f64) -> Result<f64, EnvError> {
        match self.config.reward_scale {
            None => Ok(default),
            Some(s) if s.is_finite() && s > 0.0 => Ok(s),
            Some(_) => Err(self.bad("reward_scale", "expected a finite positive number")),
        }
    }

    /// `horizon = 0` means no cap.
    fn horizon(&self, default: u32) -> Option<u32> {
        match self.config.horizon {
            None => Some(default),
            Some(0) => None,
            Some(h) => Some(h),
        }
    }

    fn history(&self, default: usize) -> Result<usize, EnvError> {
        match self.config.history_length {
            None => Ok(default),
            Some(h) if (1..=1024).contains(&h) => Ok(h),
            Some(_) => Err(self.bad("history_length", "expected an integer in 1..=1024")),
        }
    }

    fn pocman(&self) -> Result<AnyEnv, EnvError> {
        let config = self.config;
        self.refuse(&[
            (config.edge.is_some(), "edge"),
            (
                config.half_efficiency_distance.is_some(),
                "half_efficiency_distance",
            ),
            (config.penalty.is_some(), "penalty"),
        ])?;
        let ghosts = match config.ghosts {
            None => 4,
            Some(g) if g <= 4 => g,
            Some(_) => return Err(self.bad("ghosts", "expected an integer in 0..=4")),
        };
        let options = PocmanOptions {
            ghosts,
            extra_ghost: config.extra_ghost.unwrap_or(false),
            smell: config.smell.unwrap_or_default(),
            history_length: self.history(DEFAULT_HISTORY_LENGTH)?,
        };
        let mut spec = Pocman::spec_for(
            self.id,
            options.history_length,
            self.discount(POCMAN_DISCOUNT)?,
            self.horizon(POCMAN_HORIZON),
            self.reward_scale(1.0)?,
        );
        let defaults = PocmanOptions::default();
        let mut changed = Vec::new();
        if options.ghosts != defaults.ghosts {
            changed.push(("ghosts", options.ghosts.to_string()));
        }
        if options.extra_ghost {
            changed.push(("extra_ghost", "true".to_string()));
        }
        if options.smell != defaults.smell {
            changed.push(("smell", format!("{:?}", options.smell).to_lowercase()));
        }
        spec.options = options_text(&changed);
        Ok(AnyEnv::Pocman(Box::new(Pocman::new(spec, options))))
    }

    /// RockSample(n, k) (`fvrs = None`) or FVRS(n, k) of a variant.
    fn rocks(&self, n: usize, k: usize, fvrs: Option<Variant>) -> Result<AnyEnv, EnvError> {
        let config = self.config;
        self.refuse(&[
            (config.smell.is_some(), "smell"),
            (config.extra_ghost.is_some(), "extra_ghost"),
            (config.ghosts.is_some(), "ghosts"),
        ])?;
        let layout = Layout::standard(n, k).expect("every listed id has a layout");
        let default_d0 = match fvrs {
            Some(_) => fvrs_half_efficiency_distance(n),
            None => ROCKSAMPLE_HALF_EFFICIENCY_DISTANCE,
        };
        let d0 = match config.half_efficiency_distance {
            None => default_d0,
            Some(d) if d.is_finite() && d > 0.0 => d,
            Some(_) => {
                return Err(self.bad(
                    "half_efficiency_distance",
                    "expected a finite positive number",
                ));
            }
        };
        let penalty = match config.penalty {
            None => reward::DEFAULT_PENALTY,
            Some(p) if p.is_finite() && p <= 0.0 => p,
            Some(_) => return Err(self.bad("penalty", "expected a finite number <= 0")),
        };
        let edge = config.edge.unwrap_or_default();
        let mut changed = Vec::new();
        if edge != EdgeRule::default() {
            changed.push(("edge", "stay".to_string()));
        }
        if d0 != default_d0 {
            changed.push(("half_efficiency_distance", format!("{d0:?}")));
        }
        if penalty != reward::DEFAULT_PENALTY {
            changed.push(("penalty", format!("{penalty:?}")));
        }
        let grid = Arc::new(RockGrid::new(layout, edge, d0).with_penalty(penalty));
        let discount = self.discount(ROCK_DISCOUNT)?;
        let horizon = self.horizon(rock_horizon(n, k));
        let Some(variant) = fvrs else {
            let h = self.history(DEFAULT_HISTORY_LENGTH)?;
            let scale = self.reward_scale(1.0)?;
            let mut spec = RockSample::spec_for(self.id, &grid, h, discount, horizon, scale);
            spec.options = options_text(&changed);
            return Ok(AnyEnv::RockSample(RockSample::new(grid, spec, h)));
        };
        let h = match variant {
            Variant::Noise => self.history(DEFAULT_HISTORY_LENGTH)?,
            Variant::Full => match config.history_length {
                None | Some(1) => 1,
                Some(_) => {
                    return Err(self.bad(
                        "history_length",
                        "the full variant sees the current rock states: only 1",
                    ));
                }
            },
        };
        let scale = self.reward_scale(FVRS_REWARD_SCALE)?;
        let mut spec = Fvrs::spec_for(self.id, &grid, variant, h, discount, horizon, scale);
        spec.options = options_text(&changed);
        Ok(AnyEnv::Fvrs(Fvrs::new(grid, spec, variant, h)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_dimensions_match_the_thesis_tables() {
        let expected = [
            ("fvrs-5-5-full", 15, 5),
            ("fvrs-5-5-noise", 85, 5),
            ("fvrs-5-7-full", 17, 5),
            ("fvrs-5-7-noise", 115, 5),
            ("fvrs-7-8-full", 22, 5),
            ("fvrs-7-8-noise", 134, 5),
            ("rocksample-4-4", 158, 9),
            ("rocksample-5-5", 175, 10),
            ("rocksample-5-7", 205, 12),
            ("rocksample-7-8", 224, 13),
            ("rocksample-11-11", 277, 16),
            ("pocman", 210, 4),
        ];
        for (id, input_dim, n_actions) in expected {
            let env = make_env(&EnvConfig::new(id)).unwrap();
            let spec = env.spec();
            assert_eq!(
                (spec.input_dim, spec.n_actions),
                (input_dim, n_actions),
                "{id}"
            );
            assert_eq!(spec.id, id);
            spec.validate().unwrap();
        }
    }

    #[test]
    fn defaults_follow_the_thesis_appendix() {
        let spec = |id| make_env(&EnvConfig::new(id)).unwrap().spec().clone();
        let p = spec("pocman");
        assert_eq!(
            (p.discount, p.horizon, p.reward_scale),
            (0.99, Some(400), 1.0)
        );
        let f = spec("fvrs-5-7-noise");
        assert_eq!(
            (f.discount, f.horizon, f.reward_scale),
            (0.95, Some(35), 0.1)
        );
        assert_eq!(spec("fvrs-5-5-full").horizon, Some(25));
        assert_eq!(spec("fvrs-7-8-full").horizon, Some(50));
        let r = spec("rocksample-11-11");
        assert_eq!(
            (r.discount, r.horizon, r.reward_scale),
            (0.95, Some(100), 1.0)
        );
        assert_eq!(spec("rocksample-4-4").horizon, Some(25));
    }

    #[test]
    fn options_change_the_spec() {
        let config = EnvConfig {
            horizon: Some(0),
            discount: Some(0.9),
            history_length: Some(3),
            reward_scale: Some(2.0),
            ..EnvConfig::new("pocman")
        };
        let spec = make_env(&config).unwrap().spec().clone();
        assert_eq!(spec.horizon, None);
        assert_eq!(spec.input_dim, 42);
        assert_eq!((spec.discount, spec.reward_scale), (0.9, 2.0));
    }

    #[test]
    fn an_unknown_id_lists_the_valid_ones() {
        let err = make_env(&EnvConfig::new("pacman")).unwrap_err().to_string();
        assert!(err.contains("`pacman`"), "{err}");
        for id in ENV_IDS {
            assert!(err.contains(id), "{err} should list {id}");
        }
        assert!(!err.contains('\n'));
    }

    #[test]
    fn options_that_do_not_apply_are_refused_by_name() {
        let cases = [
            (
                EnvConfig {
                    smell: Some(SmellRule::Manhattan),
                    ..EnvConfig::new("fvrs-5-5-full")
                },
                "smell",
            ),
            (
                EnvConfig {
                    edge: Some(EdgeRule::Stay),
                    ..EnvConfig::new("pocman")
                },
                "edge",
            ),
            (
                EnvConfig {
                    ghosts: Some(5),
                    ..EnvConfig::new("pocman")
                },
                "ghosts",
            ),
            (
                EnvConfig {
                    history_length: Some(15),
                    ..EnvConfig::new("fvrs-5-5-full")
                },
                "history_length",
            ),
            (
                EnvConfig {
                    discount: Some(0.0),
                    ..EnvConfig::new("rocksample-4-4")
                },
                "discount",
            ),
            (
                EnvConfig {
                    half_efficiency_distance: Some(-1.0),
                    ..EnvConfig::new("rocksample-4-4")
                },
                "half_efficiency_distance",
            ),
            (
                EnvConfig {
                    penalty: Some(-10.0),
                    ..EnvConfig::new("pocman")
                },
                "penalty",
            ),
            (
                EnvConfig {
                    penalty: Some(10.0),
                    ..EnvConfig::new("fvrs-5-7-noise")
                },
                "penalty",
            ),
            (
                EnvConfig {
                    penalty: Some(f64::NAN),
                    ..EnvConfig::new("rocksample-5-5")
                },
                "penalty",
            ),
        ];
        for (config, option) in cases {
            let err = make_env(&config).unwrap_err().to_string();
            assert!(
                err.contains(&format!("`{option}`")),
                "{err} should name {option}"
            );
        }
    }

    #[test]
    fn options_away_from_their_defaults_are_in_the_spec_and_defaults_are_not() {
        let options = |config: EnvConfig| make_env(&config).unwrap().spec().options.clone();
        assert_eq!(options(EnvConfig::new("fvrs-5-7-noise")), "");
        // Set to their defaults, options leave the spec (and its hash) as it was.
        let defaults = EnvConfig {
            penalty: Some(-100.0),
            edge: Some(EdgeRule::Terminate),
            half_efficiency_distance: Some(fvrs_half_efficiency_distance(5)),
            ..EnvConfig::new("fvrs-5-7-noise")
        };
        assert_eq!(options(defaults), "");
        let changed = EnvConfig {
            penalty: Some(-10.0),
            edge: Some(EdgeRule::Stay),
            half_efficiency_distance: Some(20.0),
            ..EnvConfig::new("fvrs-5-7-noise")
        };
        assert_eq!(
            options(changed),
            "edge=stay,half_efficiency_distance=20.0,penalty=-10.0"
        );
        let pocman = EnvConfig {
            ghosts: Some(2),
            extra_ghost: Some(true),
            smell: Some(SmellRule::Manhattan),
            ..EnvConfig::new("pocman")
        };
        assert_eq!(options(pocman), "ghosts=2,extra_ghost=true,smell=manhattan");
        assert_eq!(options(EnvConfig::new("pocman")), "");
    }

    #[test]
    fn the_penalty_reaches_the_simulator() {
        let mut env = make_env(&EnvConfig {
            penalty: Some(-10.0),
            ..EnvConfig::new("fvrs-5-5-full")
        })
        .unwrap();
        let mut rng = protocol::stream_rng(1, &[]);
        env.reset(&mut rng);
        // West from the start cell (0, 2): the edge, -10 in standard units, x 0.1.
        let step = env.step(crate::rocks::action::WEST, &mut rng);
        assert!((step.reward - -1.0).abs() < 1e-6, "{step:?}");
        assert!(step.terminated);
    }

    #[test]
    fn the_config_section_rejects_unknown_keys() {
        let err = toml::from_str::<EnvConfig>("id = \"pocman\"\nghost = 3\n").unwrap_err();
        assert!(err.to_string().contains("ghost"), "{err}");
        let ok: EnvConfig = toml::from_str("id = \"pocman\"\nsmell = \"manhattan\"\n").unwrap();
        assert_eq!(ok.smell, Some(SmellRule::Manhattan));
    }
}
