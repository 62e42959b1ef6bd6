//! The environment spec: everything the learner needs to know about an environment.

use serde::{Deserialize, Serialize};

/// What an environment looks like from the outside.
///
/// The actor announces it; the learner sizes its network from `input_dim` and `n_actions`,
/// discounts with `discount`, and reports returns in the units the actor emits (rewards have
/// already been multiplied by `reward_scale` when they leave the actor).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvSpec {
    /// The environment id, e.g. `pocman`, `fvrs-5-5-noise`, or `custom:NAME`.
    pub id: String,
    /// Length of the flat `f32` policy input.
    pub input_dim: usize,
    /// Number of discrete actions, indexed `0..n_actions`.
    pub n_actions: usize,
    /// Discount factor gamma in (0, 1].
    pub discount: f64,
    /// Steps after which an episode is truncated; `None` means no cap.
    pub horizon: Option<u32>,
    /// Factor applied to every reward before it leaves the actor.
    pub reward_scale: f64,
    /// The env's dynamics options that differ from their defaults, as canonical text
    /// (`penalty=-10.0,edge=stay`); empty when there are none, as for every custom env that
    /// does not set it. It enters the spec hash, so a learner and an actor (or a checkpoint
    /// and a resumed run) that disagree on, say, the penalty refuse each other.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub options: String,
    /// What the env says of its observations (for the exploration models; nothing of the
    /// policy depends on it). Absent when the env declares no symbols.
    #[serde(default, skip_serializing_if = "SymbolSpec::is_none")]
    pub symbols: SymbolSpec,
}

/// The symbol a step carries when nothing has been observed yet: an episode's first step
/// of an env that observes nothing at reset (RockSample, Tiger). Any later step carries a
/// symbol of the alphabet.
pub const NO_OBSERVATION: u32 = u32::MAX;

/// An env's declaration of its observations, in terms no consumer needs the env's input
/// encoding to read: how many distinct observations there are, and what of them the policy
/// input shows. Every step of a batch carries the symbol of the observation its input shows
/// newest, and the value of the env's fully observed part, if it has one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SymbolSpec {
    /// Distinct observations (the alphabet); symbols are `0..observations`. 0: the env
    /// gives no symbols (a continuous observation, or none declared).
    pub observations: u32,
    /// Distinct values of a fully observed part of the state, reported beside each
    /// observation (a mixed-observability POMDP's visible variable: RockSample's and FVRS'
    /// robot cell); 0 when there is none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub visible: u32,
    /// How many of the latest observations the policy input shows (its history window).
    pub window: u32,
    /// Whether the input shows, beside each observation, the action that led to it.
    pub actions_shown: bool,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}

impl SymbolSpec {
    /// No symbols declared.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Whether the env declares an observation alphabet.
    pub fn declared(&self) -> bool {
        self.observations > 0
    }

    /// Checks a declaration; `None` when it is usable.
    fn problem(&self) -> Option<&'static str> {
        if self.is_none() {
            return None;
        }
        if self.observations == 0 {
            return Some("symbols: a window, visible part or shown actions without observations");
        }
        if self.observations == NO_OBSERVATION {
            return Some("symbols.observations must be below 2^32 - 1");
        }
        if self.window == 0 {
            return Some("symbols.window must be at least 1");
        }
        if self.visible == NO_OBSERVATION {
            return Some("symbols.visible must be below 2^32 - 1");
        }
        None
    }

    /// What is wrong with the symbols of step `step` (the `first` of its episode), if
    /// anything: an observation outside the alphabet (or none past an episode's first step),
    /// a visible value outside its range.
    pub fn check_step(&self, observation: u32, visible: u32, first: bool) -> Option<String> {
        if !self.declared() {
            if observation != NO_OBSERVATION || visible != 0 {
                return Some(format!(
                    "observation symbol {} / visible {visible}, but the spec declares no symbols",
                    show(observation)
                ));
            }
            return None;
        }
        if observation == NO_OBSERVATION {
            if !first {
                return Some(
                    "no observation symbol, which only an episode's first step may have".into(),
                );
            }
        } else if observation >= self.observations {
            return Some(format!(
                "observation symbol {observation} outside the alphabet 0..{}",
                self.observations
            ));
        }
        if visible >= self.visible.max(1) {
            return Some(format!(
                "visible symbol {visible} outside 0..{}",
                self.visible.max(1)
            ));
        }
        None
    }
}

fn show(observation: u32) -> String {
    if observation == NO_OBSERVATION {
        "none".into()
    } else {
        observation.to_string()
    }
}

/// Why a spec is not usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    #[error("env spec `{id}`: {what}")]
    Invalid { id: String, what: String },
}

impl EnvSpec {
    /// Checks the invariants every consumer relies on.
    pub fn validate(&self) -> Result<(), SpecError> {
        let fail = |what: &str| {
            Err(SpecError::Invalid {
                id: self.id.clone(),
                what: what.to_string(),
            })
        };
        if self.id.is_empty() {
            return fail("id is empty");
        }
        if self.input_dim == 0 {
            return fail("input_dim must be at least 1");
        }
        if self.n_actions < 2 {
            return fail("n_actions must be at least 2");
        }
        if self.input_dim > crate::network::MAX_INPUT_DIM {
            return fail("input_dim must be at most 16777216");
        }
        if self.n_actions > crate::network::MAX_ACTIONS {
            return fail("n_actions must be at most 65536");
        }
        if !(self.discount > 0.0 && self.discount <= 1.0) {
            return fail("discount must be in (0, 1]");
        }
        if self.horizon == Some(0) {
            return fail("horizon must be at least 1 (use no horizon for no cap)");
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0) {
            return fail("reward_scale must be finite and positive");
        }
        if let Some(what) = self.symbols.problem() {
            return fail(what);
        }
        Ok(())
    }
}

/// The version of the spec hash's text (the wire protocol's when it was last changed).
pub const HASH_SCHEME: u32 = 3;

/// The fingerprint both sides check before they exchange weights and batches: the protocol
/// version, the env's spec and the network's parameter layout, hashed (FNV-1a, 64 bits) over a
/// canonical text. Equal hashes mean a weights vector means the same policy on both sides.
///
/// The symbols declaration does not enter it (it changes nothing of what the weights mean;
/// the description's `[spec]` carries it, and actors must match that), and the text keeps
/// the version of its scheme, [`HASH_SCHEME`], not the wire's: so the checkpoints made under
/// protocol version 3 still resume.
pub fn spec_hash(spec: &EnvSpec, network: &crate::Network) -> u64 {
    let mut text = format!(
        "cops|{}|{}|{}|{}|{:?}|{:?}|{:?}",
        HASH_SCHEME,
        spec.id,
        spec.input_dim,
        spec.n_actions,
        spec.discount,
        spec.horizon,
        spec.reward_scale
    );
    // No options add nothing: a custom env that never sets them hashes as it did before.
    if !spec.options.is_empty() {
        text.push_str(&format!("|options:{}", spec.options));
    }
    for b in network.blocks() {
        text.push_str(&format!("|{}@{}:{:?}", b.name, b.offset, b.shape));
    }
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, byte| {
        (h ^ u64::from(byte)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pocman_like() -> EnvSpec {
        EnvSpec {
            id: "pocman".into(),
            input_dim: 210,
            n_actions: 4,
            discount: 0.99,
            horizon: Some(400),
            reward_scale: 1.0,
            options: String::new(),
            symbols: SymbolSpec {
                observations: 1024,
                visible: 0,
                window: 15,
                actions_shown: true,
            },
        }
    }

    #[test]
    fn the_hash_changes_with_the_spec_and_the_network_and_nothing_else() {
        use crate::network::{MlpConfig, NetworkConfig};
        let mlp = crate::Network::new(&NetworkConfig::default(), 210, 4).unwrap();
        let h = spec_hash(&pocman_like(), &mlp);
        assert_eq!(h, spec_hash(&pocman_like(), &mlp.clone()));
        let mut other = pocman_like();
        other.discount = 0.95;
        assert_ne!(h, spec_hash(&other, &mlp));
        let wider = NetworkConfig::Mlp(MlpConfig {
            hidden: vec![30, 31],
        });
        let wider = crate::Network::new(&wider, 210, 4).unwrap();
        assert_ne!(h, spec_hash(&pocman_like(), &wider));
        let mut penalised = pocman_like();
        penalised.options = "penalty=-10.0".into();
        let p = spec_hash(&penalised, &mlp);
        assert_ne!(h, p);
        penalised.options = "penalty=-20.0".into();
        assert_ne!(p, spec_hash(&penalised, &mlp));
    }

    #[test]
    fn a_sensible_spec_validates() {
        assert_eq!(pocman_like().validate(), Ok(()));
    }

    #[test]
    fn each_broken_field_is_named_in_the_error() {
        type Breaker = fn(&mut EnvSpec);
        let cases: [(Breaker, &str); 8] = [
            (|s| s.symbols.window = 0, "symbols.window"),
            (|s| s.symbols.observations = 0, "symbols"),
            (|s| s.symbols.visible = NO_OBSERVATION, "symbols.visible"),
            (|s| s.input_dim = 0, "input_dim"),
            (|s| s.n_actions = 1, "n_actions"),
            (|s| s.discount = 1.5, "discount"),
            (|s| s.horizon = Some(0), "horizon"),
            (|s| s.reward_scale = f64::NAN, "reward_scale"),
        ];
        for (break_it, field) in cases {
            let mut spec = pocman_like();
            break_it(&mut spec);
            let err = spec.validate().unwrap_err().to_string();
            assert!(err.contains(field), "{err} should name {field}");
        }
    }

    #[test]
    fn step_symbols_are_checked_against_the_declaration() {
        let declared = pocman_like().symbols;
        assert_eq!(declared.check_step(1023, 0, false), None);
        assert_eq!(declared.check_step(NO_OBSERVATION, 0, true), None);
        let cases = [
            (
                declared.check_step(1024, 0, false),
                "outside the alphabet 0..1024",
            ),
            (declared.check_step(NO_OBSERVATION, 0, false), "first step"),
            (
                declared.check_step(3, 1, false),
                "visible symbol 1 outside 0..1",
            ),
            (
                SymbolSpec::default().check_step(3, 0, false),
                "declares no symbols",
            ),
        ];
        for (got, want) in cases {
            let got = got.unwrap_or_default();
            assert!(got.contains(want), "{got:?} should say {want:?}");
        }
        let rocks = SymbolSpec {
            observations: 3,
            visible: 25,
            window: 15,
            actions_shown: true,
        };
        assert_eq!(rocks.check_step(2, 24, false), None);
        assert!(rocks.check_step(2, 25, false).is_some());
    }

    #[test]
    fn the_symbols_declaration_leaves_the_hash_alone() {
        let mlp = crate::Network::new(&crate::NetworkConfig::default(), 210, 4).unwrap();
        let mut plain = pocman_like();
        plain.symbols = SymbolSpec::default();
        assert_eq!(spec_hash(&plain, &mlp), spec_hash(&pocman_like(), &mlp));
    }

    #[test]
    fn a_spec_without_symbols_reads_and_writes_as_before() {
        let mut plain = pocman_like();
        plain.symbols = SymbolSpec::default();
        let text = toml::to_string(&plain).unwrap();
        assert!(!text.contains("symbols"), "{text}");
        let back: EnvSpec = toml::from_str(&text).unwrap();
        assert_eq!(back, plain);
        let declared = toml::to_string(&pocman_like()).unwrap();
        assert_eq!(toml::from_str::<EnvSpec>(&declared).unwrap(), pocman_like());
    }
}
