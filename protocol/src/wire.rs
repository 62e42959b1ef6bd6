//! The wire protocol's payloads (version [`PROTOCOL_VERSION`]): the `#[repr(C)]` headers
//! and messages every transport of this project carries, with their iceoryx2 type names.
//! `docs/wire-protocol.md` gives each field's type and offset; a test holds the two together.
//! Every message is plain old data without padding (`bytemuck::Pod`), so that a relay to
//! another host (the `gateway` crate) carries its bytes as they are.

use iceoryx2::prelude::*;

use crate::EnvSpec;
use crate::transport::{Evaluation, TransportError, WorkItem, WorkReply};

/// The wire protocol's version; a peer with another one is refused. 3: the spec message
/// carries the env's options (`CopsSpec.options`). 4: the spec declares observation
/// symbols and a batch carries each step's (`docs/wire-protocol.md`, "Changes since
/// version 3"). 5: a work answer may ask for evaluation episodes, sampled or greedy
/// ("Changes since version 4").
pub const PROTOCOL_VERSION: u32 = 5;

/// The header of a weights message: `n_candidates` parameter vectors of `n_params` floats.
#[derive(
    Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("CopsWeightsHeader")]
#[repr(C)]
pub struct WeightsHeader {
    pub protocol_version: u32,
    pub n_candidates: u32,
    pub spec_hash: u64,
    pub policy_version: u64,
    pub iteration: u64,
    pub n_params: u64,
}

/// Which array of a batch a [`BatchHeader::offsets`] entry locates.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Array {
    Inputs = 0,
    Actions = 1,
    Rewards = 2,
    Terminated = 3,
    Truncated = 4,
    BehaviourProbs = 5,
    EpisodeStarts = 6,
    Observations = 7,
    Visible = 8,
}

/// The arrays of a batch.
pub const BATCH_ARRAYS: usize = 9;

/// The header of a trajectory batch; arrays start at the word offsets in `offsets`.
#[derive(
    Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("CopsBatchHeader")]
#[repr(C)]
pub struct BatchHeader {
    pub protocol_version: u32,
    pub actor_id: u32,
    pub spec_hash: u64,
    pub policy_version: u64,
    pub iteration: u64,
    pub slot: u32,
    pub input_dim: u32,
    pub n_actions: u32,
    pub reserved: u32,
    pub n_steps: u64,
    pub n_episodes: u64,
    /// Word offsets of inputs, actions, rewards, terminated, truncated, behaviour
    /// probabilities, episode starts, observation symbols and visible symbols.
    pub offsets: [u64; BATCH_ARRAYS],
}

/// Bytes of an env id on the wire.
pub const MAX_ENV_ID: usize = 64;
/// Bytes of an env's options text ([`EnvSpec::options`]) on the wire.
pub const MAX_ENV_OPTIONS: usize = 192;

/// An actor announces its environment.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("CopsSpec")]
#[repr(C)]
pub struct SpecMessage {
    pub protocol_version: u32,
    pub actor_id: u32,
    pub input_dim: u64,
    pub n_actions: u64,
    pub discount: f64,
    /// 0 means no cap.
    pub horizon: u64,
    pub reward_scale: f64,
    pub id_len: u32,
    pub options_len: u32,
    pub id: [u8; MAX_ENV_ID],
    /// UTF-8, `options_len` bytes used; the rest zero.
    pub options: [u8; MAX_ENV_OPTIONS],
    /// [`crate::SymbolSpec`]: the observation alphabet (0: no symbols), the visible part's
    /// values, the input's window, whether it shows actions (0 or 1).
    pub observation_symbols: u32,
    pub visible_symbols: u32,
    pub window: u32,
    pub actions_shown: u32,
}

impl SpecMessage {
    /// The message announcing `spec`; an id or options text too long for the wire is refused.
    pub fn encode(actor_id: u32, spec: &EnvSpec) -> Result<Self, TransportError> {
        let bytes = spec.id.as_bytes();
        if bytes.len() > MAX_ENV_ID {
            return Err(TransportError::Other(format!(
                "env id `{}` is longer than {MAX_ENV_ID} bytes",
                spec.id
            )));
        }
        let mut id = [0u8; MAX_ENV_ID];
        id[..bytes.len()].copy_from_slice(bytes);
        let text = spec.options.as_bytes();
        if text.len() > MAX_ENV_OPTIONS {
            return Err(TransportError::Other(format!(
                "env options `{}` are longer than {MAX_ENV_OPTIONS} bytes",
                spec.options
            )));
        }
        let mut options = [0u8; MAX_ENV_OPTIONS];
        options[..text.len()].copy_from_slice(text);
        Ok(Self {
            protocol_version: PROTOCOL_VERSION,
            actor_id,
            input_dim: spec.input_dim as u64,
            n_actions: spec.n_actions as u64,
            discount: spec.discount,
            horizon: u64::from(spec.horizon.unwrap_or(0)),
            reward_scale: spec.reward_scale,
            id_len: bytes.len() as u32,
            options_len: text.len() as u32,
            id,
            options,
            observation_symbols: spec.symbols.observations,
            visible_symbols: spec.symbols.visible,
            window: spec.symbols.window,
            actions_shown: u32::from(spec.symbols.actions_shown),
        })
    }

    /// The spec the message carries, checked ([`EnvSpec::validate`]); lengths beyond the
    /// arrays are cut to them, bytes that are not UTF-8 are an error.
    pub fn decode(&self) -> Result<EnvSpec, String> {
        let len = (self.id_len as usize).min(MAX_ENV_ID);
        let id = std::str::from_utf8(&self.id[..len]).map_err(|_| "env id is not UTF-8")?;
        let len = (self.options_len as usize).min(MAX_ENV_OPTIONS);
        let options =
            std::str::from_utf8(&self.options[..len]).map_err(|_| "env options are not UTF-8")?;
        let spec = EnvSpec {
            id: id.to_string(),
            input_dim: self.input_dim as usize,
            n_actions: self.n_actions as usize,
            discount: self.discount,
            horizon: (self.horizon > 0).then_some(self.horizon.min(u64::from(u32::MAX)) as u32),
            reward_scale: self.reward_scale,
            options: options.to_string(),
            symbols: crate::SymbolSpec {
                observations: self.observation_symbols,
                visible: self.visible_symbols,
                window: self.window,
                actions_shown: match self.actions_shown {
                    0 => false,
                    1 => true,
                    other => return Err(format!("actions_shown is {other}, not 0 or 1")),
                },
            },
        };
        spec.validate().map_err(|e| e.to_string())?;
        Ok(spec)
    }
}

/// [`DescriptionHeader::status`]: the payload is the run's description as TOML text.
pub const DESCRIPTION_OPEN: u32 = 0;
/// [`DescriptionHeader::status`]: the learner closed the run (it ended, refused it, or
/// aborted); the payload is the reason as UTF-8 text. Actors still waiting for a
/// description stop with it.
pub const DESCRIPTION_CLOSED: u32 = 1;

/// The header of the run description (its payload: the description as TOML text, or the
/// reason the run closed).
#[derive(
    Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("CopsDescriptionHeader")]
#[repr(C)]
pub struct DescriptionHeader {
    pub protocol_version: u32,
    /// [`DESCRIPTION_OPEN`] or [`DESCRIPTION_CLOSED`] (this field was `reserved`, always 0,
    /// before; a peer that does not know it reads a closed run's reason as a bad description).
    pub status: u32,
    pub spec_hash: u64,
}

/// An actor asks for work.
#[derive(
    Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("CopsWorkRequest")]
#[repr(C)]
pub struct WorkRequestMessage {
    pub protocol_version: u32,
    pub actor_id: u32,
    pub sequence: u64,
}

/// What a [`WorkAnswerMessage`] says.
pub const ANSWER_WORK: u32 = 0;
pub const ANSWER_WAIT: u32 = 1;
pub const ANSWER_SHUTDOWN: u32 = 2;
/// A [`WorkAnswerMessage::actor_id`] that addresses every actor (only with
/// [`ANSWER_SHUTDOWN`]: the run is over for everyone).
pub const ALL_ACTORS: u32 = u32::MAX;

/// The learner answers one actor.
#[derive(
    Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[type_name("CopsWorkAnswer")]
#[repr(C)]
pub struct WorkAnswerMessage {
    pub protocol_version: u32,
    pub actor_id: u32,
    pub kind: u32,
    pub slot: u32,
    pub iteration: u64,
    pub policy_version: u64,
    pub copies: u32,
    pub steps_per_copy: u32,
    pub seed: u64,
    /// Evolution strategies: the candidates `begin..end` to evaluate (both 0 otherwise).
    pub candidate_begin: u32,
    pub candidate_end: u32,
    /// Evaluation: the episodes `begin..end` to run with the one policy the weights carry
    /// (both 0 otherwise; never with candidates).
    pub episode_begin: u32,
    pub episode_end: u32,
    /// Evaluation: how actions are chosen, [`CHOICE_SAMPLE`] or [`CHOICE_GREEDY`].
    pub choice: u32,
    pub reserved: u32,
}

/// [`WorkAnswerMessage::choice`]: actions sampled from the policy's softmax.
pub const CHOICE_SAMPLE: u32 = 0;
/// [`WorkAnswerMessage::choice`]: the most probable action (the first of equals).
pub const CHOICE_GREEDY: u32 = 1;

impl WorkAnswerMessage {
    /// The reply this message carries; an unknown kind or a work item no actor could sample
    /// ([`WorkItem::check`]) is an error naming the field.
    pub fn decode(&self) -> Result<WorkReply, String> {
        match self.kind {
            ANSWER_WAIT => Ok(WorkReply::Wait),
            ANSWER_SHUTDOWN => Ok(WorkReply::Shutdown),
            ANSWER_WORK => {
                if self.candidate_begin > self.candidate_end {
                    return Err(format!(
                        "candidates {}..{} are reversed",
                        self.candidate_begin, self.candidate_end
                    ));
                }
                if self.episode_begin > self.episode_end {
                    return Err(format!(
                        "episodes {}..{} are reversed",
                        self.episode_begin, self.episode_end
                    ));
                }
                let greedy = match self.choice {
                    CHOICE_SAMPLE => false,
                    CHOICE_GREEDY => true,
                    other => return Err(format!("unknown action choice {other}")),
                };
                let item = WorkItem {
                    iteration: self.iteration,
                    policy_version: self.policy_version,
                    slot: self.slot,
                    copies: self.copies,
                    steps_per_copy: self.steps_per_copy,
                    seed: self.seed,
                    candidates: (self.candidate_end > self.candidate_begin)
                        .then_some((self.candidate_begin, self.candidate_end)),
                    evaluation: (self.episode_end > self.episode_begin).then_some(Evaluation {
                        episodes: (self.episode_begin, self.episode_end),
                        greedy,
                    }),
                };
                item.check()?;
                Ok(WorkReply::Work(item))
            }
            other => Err(format!("unknown kind {other}")),
        }
    }
}
