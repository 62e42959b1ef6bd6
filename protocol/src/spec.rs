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
        Ok(())
    }
}

/// The fingerprint both sides check before they exchange weights and batches: the protocol
/// version, the env's spec and the network's parameter layout, hashed (FNV-1a, 64 bits) over a
/// canonical text. Equal hashes mean a weights vector means the same policy on both sides.
pub fn spec_hash(spec: &EnvSpec, network: &crate::Network) -> u64 {
    let mut text = format!(
        "cops|{}|{}|{}|{}|{:?}|{:?}|{:?}",
        crate::wire::PROTOCOL_VERSION,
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
        let cases: [(Breaker, &str); 5] = [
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
}
