//! Both transport ends over iceoryx2 0.10 shared memory (docs/design.md Section 3).
//!
//! Every service of a run lives under the iceoryx2 prefix `cops_<run_id>_`, and every service
//! is created by [`open_services`] with explicit limits (iceoryx2's defaults are too small).
//! The work exchange is two publish-subscribe services plus events, which a process can block
//! on with a timeout (no busy polling):
//!
//! | service | payload | direction |
//! |---|---|---|
//! | `weights` | `[f32]` + [`WeightsHeader`], history 1, safe overflow | learner -> actors |
//! | `trajectories` | `[u64]` words + [`BatchHeader`], backpressure with a timeout | actors -> learner |
//! | `work_requests` | [`WorkRequestMessage`] | actors -> learner |
//! | `work_answers` | [`WorkAnswerMessage`] (each actor keeps its own) | learner -> actors |
//! | `wake_learner`, `wake_actors` | events | after every message |
//!
//! A batch is written in place into the loaned sample: its arrays sit at 8-byte aligned word
//! offsets recorded in the header, and the learner reads them in place from the sample.

use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use super::{
    ActorTransport, BatchShape, LearnerEvent, LearnerTransport, ReceivedBatch, RunDescription,
    SlotBatchMut, TransportError, Weights, WorkItem, WorkReply,
};
use crate::EnvSpec;
use crate::batch::{BatchMeta, SlotBatchView};

/// The wire protocol's version; a peer with another one is refused. 3: the spec message
/// carries the env's options (`CopsSpec.options`).
pub const PROTOCOL_VERSION: u32 = 3;

/// The header of a weights message: `n_candidates` parameter vectors of `n_params` floats.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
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
enum Array {
    Inputs = 0,
    Actions = 1,
    Rewards = 2,
    Terminated = 3,
    Truncated = 4,
    BehaviourProbs = 5,
    EpisodeStarts = 6,
}

/// The header of a trajectory batch; arrays start at the word offsets in `offsets`.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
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
    /// probabilities and episode starts.
    pub offsets: [u64; 7],
}

/// Bytes of an env id on the wire.
pub const MAX_ENV_ID: usize = 64;
/// Bytes of an env's options text ([`EnvSpec::options`]) on the wire.
pub const MAX_ENV_OPTIONS: usize = 192;

/// An actor announces its environment.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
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
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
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
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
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
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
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
}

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
                let item = WorkItem {
                    iteration: self.iteration,
                    policy_version: self.policy_version,
                    slot: self.slot,
                    copies: self.copies,
                    steps_per_copy: self.steps_per_copy,
                    seed: self.seed,
                    candidates: (self.candidate_end > self.candidate_begin)
                        .then_some((self.candidate_begin, self.candidate_end)),
                };
                item.check()?;
                Ok(WorkReply::Work(item))
            }
            other => Err(format!("unknown kind {other}")),
        }
    }
}

/// The sizes every service of a run is created with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Actor processes at most, restarts included at any one time.
    pub max_actors: usize,
    /// Floats in the largest weights message.
    pub max_weights: usize,
    /// Words (8 bytes) in the largest batch, a starting size (larger loans grow the segment).
    pub initial_batch_words: usize,
    /// Batches the learner may hold at once (read in place until the update is done): an
    /// iteration's slots plus room for rejected and late ones.
    pub max_held_batches: usize,
    /// How long an actor's send may wait for a full learner before it gives up.
    pub backpressure_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_actors: 16,
            max_weights: 1 << 20,
            initial_batch_words: 1 << 18,
            max_held_batches: 72,
            backpressure_timeout: Duration::from_secs(5),
        }
    }
}

fn fail(what: &str) -> impl Fn(&dyn std::fmt::Debug) -> TransportError + '_ {
    move |e| TransportError::Other(format!("iceoryx2 {what}: {e:?}"))
}

/// Keeps iceoryx2's own log to errors (its warnings dump large debug structs), unless
/// `IOX2_LOG_LEVEL` asks for more. Binaries call it once at start.
pub fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// The iceoryx2 config of run `run_id`: its own prefix, so runs never see each other.
pub fn run_config(run_id: &str) -> Result<Config, TransportError> {
    let mut config = Config::default();
    let prefix = format!("cops_{run_id}_");
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| TransportError::Other(format!("run id `{run_id}` is not usable: {e:?}")))?;
    Ok(config)
}

type PubSub<P, H> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, P, H>;
type Event = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// Every service of a run, opened or created with the run's limits.
pub struct Services {
    pub node: Node<ipc::Service>,
    pub weights: PubSub<[f32], WeightsHeader>,
    pub trajectories: PubSub<[u64], BatchHeader>,
    pub work_requests: PubSub<WorkRequestMessage, ()>,
    pub work_answers: PubSub<WorkAnswerMessage, ()>,
    pub wake_learner: Event,
    pub wake_actors: Event,
    pub spec: PubSub<SpecMessage, ()>,
    pub description: PubSub<[u8], DescriptionHeader>,
    pub limits: Limits,
}

/// Opens (or creates) every service of `run_id` for a node named `node_name`.
pub fn open_services(
    run_id: &str,
    node_name: &str,
    limits: Limits,
) -> Result<Services, TransportError> {
    let config = run_config(run_id)?;
    let name = NodeName::new(node_name).map_err(|e| fail("node name")(&e))?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| fail("node")(&e))?;
    let service_name = |s: &str| ServiceName::new(s).map_err(|e| fail("service name")(&e));
    let actors = limits.max_actors;
    // Each process has one node; the launcher's own node counts too.
    let nodes = actors + 4;
    let weights = node
        .service_builder(&service_name("weights")?)
        .publish_subscribe::<[f32]>()
        .user_header::<WeightsHeader>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(actors)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(|e| fail("weights service")(&e))?;
    let trajectories = node
        .service_builder(&service_name("trajectories")?)
        .publish_subscribe::<[u64]>()
        .user_header::<BatchHeader>()
        .history_size(0)
        .subscriber_max_buffer_size(actors.max(2) * 2)
        .subscriber_max_borrowed_samples(limits.max_held_batches)
        .enable_safe_overflow(false)
        .max_publishers(actors)
        .max_subscribers(1)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(|e| fail("trajectories service")(&e))?;
    let work_requests = node
        .service_builder(&service_name("work_requests")?)
        .publish_subscribe::<WorkRequestMessage>()
        .history_size(0)
        .subscriber_max_buffer_size(actors * 4)
        .enable_safe_overflow(true)
        .max_publishers(actors)
        .max_subscribers(1)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(|e| fail("work request service")(&e))?;
    let work_answers = node
        .service_builder(&service_name("work_answers")?)
        .publish_subscribe::<WorkAnswerMessage>()
        .history_size(0)
        .subscriber_max_buffer_size(actors * 4)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(actors)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(|e| fail("work answer service")(&e))?;
    let event = |name: &str| -> Result<Event, TransportError> {
        node.service_builder(&service_name(name)?)
            .event()
            .max_notifiers(actors + 2)
            .max_listeners(actors + 2)
            .max_nodes(nodes)
            .open_or_create()
            .map_err(|e| fail("event service")(&e))
    };
    let wake_learner = event("wake_learner")?;
    let wake_actors = event("wake_actors")?;
    let spec = node
        .service_builder(&service_name("spec")?)
        .publish_subscribe::<SpecMessage>()
        .history_size(1)
        .subscriber_max_buffer_size(actors * 2)
        .enable_safe_overflow(true)
        .max_publishers(actors)
        .max_subscribers(2)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(|e| fail("spec service")(&e))?;
    let description = node
        .service_builder(&service_name("description")?)
        .publish_subscribe::<[u8]>()
        .user_header::<DescriptionHeader>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(actors)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(|e| fail("description service")(&e))?;
    Ok(Services {
        spec,
        description,
        node,
        weights,
        trajectories,
        work_requests,
        work_answers,
        wake_learner,
        wake_actors,
        limits,
    })
}

/// How often a process looks at which nodes of its run are alive: the learner to re-queue
/// the slots of an actor that died, an actor to notice that its learner is gone.
const CENSUS_INTERVAL: Duration = Duration::from_millis(250);

/// The names of the run's live nodes (`learner`, `actor_N`), or `None` if iceoryx2 could
/// not list them. Dead nodes' resources are removed on the way: a dead subscriber would
/// otherwise hold its publishers' memory (pitfall P1).
fn live_nodes(node: &Node<ipc::Service>) -> Option<Vec<String>> {
    let mut names = Vec::new();
    let mut dead = false;
    Node::<ipc::Service>::list(node.config(), |state| {
        match &state {
            NodeState::Alive(view) => {
                if let Some(details) = view.details() {
                    names.push(details.name().as_str().to_string());
                }
            }
            NodeState::Dead(_) => dead = true,
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .ok()?;
    if dead {
        node.try_cleanup_dead_nodes();
    }
    Some(names)
}

/// Call after this process dropped its end of run `run_id`: when no process of the run is
/// left alive, removes every file of the run (iceoryx2 keeps a per-prefix management file by
/// design, and dead nodes leave theirs). The last process out cleans up; returns how many
/// files went.
pub fn leave_run(run_id: &str) -> usize {
    let Ok(config) = run_config(run_id) else {
        return 0;
    };
    let mut alive = false;
    let listed = Node::<ipc::Service>::list(&config, |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive = true;
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    if listed.is_err() || alive {
        return 0;
    }
    remove_run_files(run_id)
}

/// Every file of run `run_id` in `/dev/shm` and `/tmp/iceoryx2` (at any depth).
pub fn run_files(run_id: &str) -> Vec<std::path::PathBuf> {
    fn walk(dir: &std::path::Path, prefix: &str, found: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, prefix, found);
            } else if entry.file_name().to_string_lossy().starts_with(prefix) {
                found.push(path);
            }
        }
    }
    let prefix = format!("cops_{run_id}_");
    let mut found = Vec::new();
    walk(std::path::Path::new("/dev/shm"), &prefix, &mut found);
    walk(std::path::Path::new("/tmp/iceoryx2"), &prefix, &mut found);
    found
}

/// Removes every file run `run_id` left in `/dev/shm` and `/tmp/iceoryx2` (iceoryx2 keeps a
/// per-prefix management file by design), once no process of the run is alive. Returns how
/// many files went.
pub fn remove_run_files(run_id: &str) -> usize {
    fn sweep(dir: &std::path::Path, prefix: &str, removed: &mut usize) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let name = entry.file_name();
            if path.is_dir() {
                sweep(&path, prefix, removed);
                // A node's directory holds only its own files; drop it once empty.
                let _ = std::fs::remove_dir(&path);
            } else if name.to_string_lossy().starts_with(prefix)
                && std::fs::remove_file(&path).is_ok()
            {
                *removed += 1;
            }
        }
    }
    let prefix = format!("cops_{run_id}_");
    let mut removed = 0;
    sweep(std::path::Path::new("/dev/shm"), &prefix, &mut removed);
    sweep(std::path::Path::new("/tmp/iceoryx2"), &prefix, &mut removed);
    removed
}

/// Word layout of a batch of `shape`: each array starts on an 8-byte boundary.
fn layout(shape: &BatchShape) -> ([u64; 7], usize) {
    let words = |bytes: usize| bytes.div_ceil(8);
    let n = shape.n_steps;
    let sizes = [
        words(n * shape.input_dim * 4),
        words(n * 4),
        words(n * 4),
        words(n),
        words(n),
        words(n * 4),
        words(shape.n_episodes * 4),
    ];
    let mut offsets = [0u64; 7];
    let mut at = 0;
    for (o, s) in offsets.iter_mut().zip(sizes) {
        *o = at as u64;
        at += s;
    }
    (offsets, at.max(1))
}

/// Splits the words of a batch into its arrays, mutably.
fn arrays_mut<'a>(words: &'a mut [u64], header: &BatchHeader) -> SlotBatchMut<'a> {
    let n = header.n_steps as usize;
    let d = header.input_dim as usize;
    let e = header.n_episodes as usize;
    let o = header.offsets.map(|x| x as usize);
    let (head, episode) = words.split_at_mut(o[Array::EpisodeStarts as usize]);
    let (head, probs) = head.split_at_mut(o[Array::BehaviourProbs as usize]);
    let (head, truncated) = head.split_at_mut(o[Array::Truncated as usize]);
    let (head, terminated) = head.split_at_mut(o[Array::Terminated as usize]);
    let (head, rewards) = head.split_at_mut(o[Array::Rewards as usize]);
    let (inputs, actions) = head.split_at_mut(o[Array::Actions as usize]);
    SlotBatchMut {
        inputs: &mut bytemuck::cast_slice_mut::<u64, f32>(inputs)[..n * d],
        actions: &mut bytemuck::cast_slice_mut::<u64, u32>(actions)[..n],
        rewards: &mut bytemuck::cast_slice_mut::<u64, f32>(rewards)[..n],
        terminated: &mut bytemuck::cast_slice_mut::<u64, u8>(terminated)[..n],
        truncated: &mut bytemuck::cast_slice_mut::<u64, u8>(truncated)[..n],
        behaviour_probs: &mut bytemuck::cast_slice_mut::<u64, f32>(probs)[..n],
        episode_starts: &mut bytemuck::cast_slice_mut::<u64, u32>(episode)[..e],
    }
}

/// A received batch, read in place from shared memory.
pub struct IceoryxBatch {
    sample: Sample<ipc::Service, [u64], BatchHeader>,
    expected_spec_hash: u64,
}

impl IceoryxBatch {
    pub fn header(&self) -> &BatchHeader {
        self.sample.user_header()
    }
}

/// `words[start..]` reinterpreted, `len` elements, or empty when the header lies.
fn region<T: bytemuck::Pod>(words: &[u64], start: u64, len: u64) -> &[T] {
    let Some(tail) = words.get(start as usize..) else {
        return &[];
    };
    let all: &[T] = bytemuck::cast_slice(tail);
    all.get(..len as usize).unwrap_or(&[])
}

impl ReceivedBatch for IceoryxBatch {
    fn header_error(&self) -> Option<String> {
        let h = self.sample.user_header();
        if h.protocol_version != PROTOCOL_VERSION {
            return Some(format!(
                "protocol version {} (this learner speaks {PROTOCOL_VERSION})",
                h.protocol_version
            ));
        }
        if h.spec_hash != self.expected_spec_hash {
            return Some(format!(
                "spec hash {:#x} (the run's is {:#x})",
                h.spec_hash, self.expected_spec_hash
            ));
        }
        None
    }

    fn view(&self) -> SlotBatchView<'_> {
        batch_view(self.sample.user_header(), self.sample.payload())
    }
}

/// The arrays of a batch with header `h` in its payload words `w`, read in place.
pub fn batch_view<'a>(h: &BatchHeader, w: &'a [u64]) -> SlotBatchView<'a> {
    let n = h.n_steps;
    let o = h.offsets;
    // A header that does not fit its payload yields short arrays, which validation
    // refuses with a "lengths" error: nothing out of bounds is ever read.
    SlotBatchView {
        meta: BatchMeta {
            actor_id: h.actor_id,
            policy_version: h.policy_version,
            iteration: h.iteration,
            slot: h.slot,
        },
        input_dim: h.input_dim as usize,
        n_actions: h.n_actions as usize,
        inputs: region(
            w,
            o[Array::Inputs as usize],
            n.saturating_mul(u64::from(h.input_dim)),
        ),
        actions: region(w, o[Array::Actions as usize], n),
        rewards: region(w, o[Array::Rewards as usize], n),
        terminated: region(w, o[Array::Terminated as usize], n),
        truncated: region(w, o[Array::Truncated as usize], n),
        behaviour_probs: region(w, o[Array::BehaviourProbs as usize], n),
        episode_starts: region(w, o[Array::EpisodeStarts as usize], h.n_episodes),
    }
}

/// The longest a port sleeps before it looks after its connections again: a publisher with
/// history delivers it to a subscriber that joined later only when it looks (pitfall P3).
const TEND_INTERVAL: Duration = Duration::from_millis(100);

/// The shortest wait handed to iceoryx2. Its listener turns a timeout into a socket
/// timeout of whole microseconds, and a zero socket timeout means "no timeout" to Linux: a
/// wait of under 1 us would block until the next event, deaf to SIGINT and SIGTERM (the
/// signal handler restarts the call).
const MIN_WAIT: Duration = Duration::from_millis(1);

/// How long one wait towards `deadline` lasts from `now`: at most one [`TEND_INTERVAL`],
/// at least [`MIN_WAIT`]; `None` once the deadline has passed.
fn wait_slice(deadline: Instant, now: Instant) -> Option<Duration> {
    (now < deadline).then(|| (deadline - now).clamp(MIN_WAIT, TEND_INTERVAL))
}

/// Waits on `listener` until `deadline` (at most one [`TEND_INTERVAL`]), draining what
/// arrived; false once the deadline has passed.
fn wait_until(
    listener: &Listener<ipc::Service>,
    deadline: Instant,
) -> Result<bool, TransportError> {
    let Some(timeout) = wait_slice(deadline, Instant::now()) else {
        return Ok(false);
    };
    match listener.timed_wait(|_| {}, timeout) {
        // A signal (Ctrl-C, SIGTERM) cut the wait short: the caller looks at its stop flag.
        Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(true),
        Err(e) => Err(fail("wait")(&e)),
    }
}

/// The learner's end over iceoryx2.
pub struct IceoryxLearner {
    services: Services,
    spec_hash: u64,
    weights: Publisher<ipc::Service, [f32], WeightsHeader>,
    trajectories: Subscriber<ipc::Service, [u64], BatchHeader>,
    requests: Subscriber<ipc::Service, WorkRequestMessage, ()>,
    answers: Publisher<ipc::Service, WorkAnswerMessage, ()>,
    wake_me: Listener<ipc::Service>,
    wake_actors: Notifier<ipc::Service>,
    specs: Subscriber<ipc::Service, SpecMessage, ()>,
    description: Publisher<ipc::Service, [u8], DescriptionHeader>,
    /// Actor ids that have announced themselves, and how often one came back.
    announced: std::collections::HashSet<u32>,
    restarts: u64,
    /// Actors whose node was alive at the last census (or that announced since).
    live_actors: std::collections::HashSet<u32>,
    /// Actors found gone, not yet reported by [`LearnerTransport::next_event`].
    gone: std::collections::VecDeque<u32>,
    last_census: Instant,
}

impl IceoryxLearner {
    /// The learner of run `run_id`; `spec_hash` goes into every weights message.
    pub fn new(run_id: &str, limits: Limits, spec_hash: u64) -> Result<Self, TransportError> {
        let services = open_services(run_id, "learner", limits)?;
        let weights = services
            .weights
            .publisher_builder()
            .initial_max_slice_len(limits.max_weights)
            // A population larger than the first guess (CEM over a big network) still fits.
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| fail("weights publisher")(&e))?;
        let trajectories = services
            .trajectories
            .subscriber_builder()
            .create()
            .map_err(|e| fail("trajectories subscriber")(&e))?;
        let requests = services
            .work_requests
            .subscriber_builder()
            .create()
            .map_err(|e| fail("request subscriber")(&e))?;
        let answers = services
            .work_answers
            .publisher_builder()
            .create()
            .map_err(|e| fail("answer publisher")(&e))?;
        let wake_me = services
            .wake_learner
            .listener_builder()
            .create()
            .map_err(|e| fail("learner listener")(&e))?;
        let wake_actors = services
            .wake_actors
            .notifier_builder()
            .create()
            .map_err(|e| fail("actor notifier")(&e))?;
        let specs = services
            .spec
            .subscriber_builder()
            .create()
            .map_err(|e| fail("spec subscriber")(&e))?;
        let description = services
            .description
            .publisher_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| fail("description publisher")(&e))?;
        Ok(Self {
            announced: std::collections::HashSet::new(),
            restarts: 0,
            live_actors: std::collections::HashSet::new(),
            gone: std::collections::VecDeque::new(),
            last_census: Instant::now(),
            specs,
            description,
            services,
            spec_hash,
            weights,
            trajectories,
            requests,
            answers,
            wake_me,
            wake_actors,
        })
    }

    pub fn services(&self) -> &Services {
        &self.services
    }

    /// Waits up to `timeout` for an actor's spec: the first valid one is the run's env.
    /// Malformed announcements are logged and skipped.
    pub fn wait_spec(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<(u32, EnvSpec)>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(m) = self.specs.receive().map_err(|e| fail("receive spec")(&e))? {
                if m.protocol_version != PROTOCOL_VERSION {
                    tracing::warn!(
                        "actor {} speaks protocol version {}, this learner {PROTOCOL_VERSION}",
                        m.actor_id,
                        m.protocol_version
                    );
                    continue;
                }
                self.note_announcement(m.actor_id);
                match m.decode() {
                    Ok(spec) => return Ok(Some((m.actor_id, spec))),
                    Err(why) => tracing::warn!("actor {} announced a bad spec: {why}", m.actor_id),
                }
            }
            if !wait_until(&self.wake_me, deadline)? {
                return Ok(None);
            }
        }
    }

    /// Tells every actor, late ones included, which env and network the run uses; batches
    /// and weights then carry `spec_hash`.
    pub fn publish_description(
        &mut self,
        description: &RunDescription,
        spec_hash: u64,
    ) -> Result<(), TransportError> {
        self.spec_hash = spec_hash;
        let text = toml::to_string(description)
            .map_err(|e| TransportError::Other(format!("describe the run: {e}")))?;
        let mut sample = self
            .description
            .loan_slice_uninit(text.len())
            .map_err(|e| fail("loan description")(&e))?;
        *sample.user_header_mut() = DescriptionHeader {
            protocol_version: PROTOCOL_VERSION,
            status: DESCRIPTION_OPEN,
            spec_hash,
        };
        sample
            .write_from_slice(text.as_bytes())
            .send()
            .map_err(|e| fail("send description")(&e))?;
        self.notify_actors()
    }

    /// Ends the run for every actor: those serving it are told to shut down, those still
    /// waiting for the description (and any that arrive now) learn that the run closed and
    /// why. Then waits up to `linger` for the actors to leave, so that the messages are not
    /// lost with this process' memory (pitfall P2). Call it on every way out: the end of
    /// the run, a refusal, an abort, a signal.
    pub fn close_run(&mut self, reason: &str, linger: Duration) -> Result<(), TransportError> {
        self.answers
            .send_copy(WorkAnswerMessage {
                protocol_version: PROTOCOL_VERSION,
                actor_id: ALL_ACTORS,
                kind: ANSWER_SHUTDOWN,
                ..WorkAnswerMessage::default()
            })
            .map_err(|e| fail("send answer")(&e))?;
        let mut sample = self
            .description
            .loan_slice_uninit(reason.len())
            .map_err(|e| fail("loan description")(&e))?;
        *sample.user_header_mut() = DescriptionHeader {
            protocol_version: PROTOCOL_VERSION,
            status: DESCRIPTION_CLOSED,
            spec_hash: self.spec_hash,
        };
        sample
            .write_from_slice(reason.as_bytes())
            .send()
            .map_err(|e| fail("send description")(&e))?;
        self.notify_actors()?;
        let deadline = Instant::now() + linger;
        loop {
            // A late subscriber gets the closed description only once this side looks.
            self.description
                .update_connections()
                .map_err(|e| fail("update connections")(&e))?;
            let actors_left = live_nodes(&self.services.node)
                .is_none_or(|names| names.iter().any(|n| n.starts_with("actor_")));
            if !actors_left || !wait_until(&self.wake_me, deadline)? {
                return Ok(());
            }
        }
    }

    /// Counts an announcement; one under an id seen before is a restarted actor (each
    /// publisher's history holds its own last announcement, so every live actor's first
    /// one reaches a learner that starts late), whose earlier process is gone.
    fn note_announcement(&mut self, actor_id: u32) {
        if !self.announced.insert(actor_id) {
            self.restarts += 1;
            self.gone.push_back(actor_id);
        }
        self.live_actors.insert(actor_id);
    }

    /// At most every [`CENSUS_INTERVAL`]: notes the actors whose node is no longer alive.
    fn census(&mut self) {
        if self.last_census.elapsed() < CENSUS_INTERVAL {
            return;
        }
        self.last_census = Instant::now();
        let Some(names) = live_nodes(&self.services.node) else {
            return;
        };
        let alive: std::collections::HashSet<u32> = names
            .iter()
            .filter_map(|n| n.strip_prefix("actor_")?.parse().ok())
            .collect();
        let mut gone: Vec<u32> = self.live_actors.difference(&alive).copied().collect();
        gone.sort_unstable();
        self.gone.extend(gone);
        self.live_actors = alive;
    }

    /// Counts the announcements that arrived since the last look.
    fn drain_announcements(&mut self) -> Result<(), TransportError> {
        while let Some(m) = self.specs.receive().map_err(|e| fail("receive spec")(&e))? {
            self.note_announcement(m.actor_id);
        }
        Ok(())
    }

    fn notify_actors(&self) -> Result<(), TransportError> {
        self.wake_actors
            .notify()
            .map(|_| ())
            .map_err(|e| fail("notify actors")(&e))
    }
}

impl LearnerTransport for IceoryxLearner {
    type Batch = IceoryxBatch;

    fn publish_weights(&mut self, weights: Weights) -> Result<(), TransportError> {
        let mut sample = self
            .weights
            .loan_slice_uninit(weights.params.len())
            .map_err(|e| fail("loan weights")(&e))?;
        *sample.user_header_mut() = WeightsHeader {
            protocol_version: PROTOCOL_VERSION,
            n_candidates: weights.n_candidates,
            spec_hash: self.spec_hash,
            policy_version: weights.policy_version,
            iteration: weights.iteration,
            n_params: weights.params.len() as u64 / u64::from(weights.n_candidates.max(1)),
        };
        let sample = sample.write_from_slice(&weights.params);
        sample.send().map_err(|e| fail("send weights")(&e))?;
        self.notify_actors()
    }

    fn next_event(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<LearnerEvent<IceoryxBatch>>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            // Late subscribers get the weights history only once the publisher looks.
            self.weights
                .update_connections()
                .map_err(|e| fail("update connections")(&e))?;
            self.description
                .update_connections()
                .map_err(|e| fail("update connections")(&e))?;
            self.drain_announcements()?;
            self.census();
            // Before any request: a restarted actor's old slots go back first.
            if let Some(actor_id) = self.gone.pop_front() {
                return Ok(Some(LearnerEvent::ActorGone { actor_id }));
            }
            if let Some(request) = self
                .requests
                .receive()
                .map_err(|e| fail("receive request")(&e))?
            {
                if request.protocol_version == PROTOCOL_VERSION {
                    return Ok(Some(LearnerEvent::WorkRequested {
                        actor_id: request.actor_id,
                    }));
                }
                tracing::warn!(
                    "ignored a work request from actor {} with protocol version {}",
                    request.actor_id,
                    request.protocol_version
                );
                continue;
            }
            if let Some(sample) = self
                .trajectories
                .receive()
                .map_err(|e| fail("receive batch")(&e))?
            {
                return Ok(Some(LearnerEvent::Batch(IceoryxBatch {
                    sample,
                    expected_spec_hash: self.spec_hash,
                })));
            }
            if !wait_until(&self.wake_me, deadline)? {
                return Ok(None);
            }
        }
    }

    fn reply(&mut self, actor_id: u32, reply: WorkReply) -> Result<(), TransportError> {
        let mut answer = WorkAnswerMessage {
            protocol_version: PROTOCOL_VERSION,
            actor_id,
            ..WorkAnswerMessage::default()
        };
        match reply {
            WorkReply::Wait => answer.kind = ANSWER_WAIT,
            WorkReply::Shutdown => answer.kind = ANSWER_SHUTDOWN,
            WorkReply::Work(item) => {
                answer.kind = ANSWER_WORK;
                answer.iteration = item.iteration;
                answer.policy_version = item.policy_version;
                answer.slot = item.slot;
                answer.copies = item.copies;
                answer.steps_per_copy = item.steps_per_copy;
                answer.seed = item.seed;
                if let Some((begin, end)) = item.candidates {
                    answer.candidate_begin = begin;
                    answer.candidate_end = end;
                }
            }
        }
        self.answers
            .send_copy(answer)
            .map_err(|e| fail("send answer")(&e))?;
        self.notify_actors()
    }

    fn actor_restarts(&self) -> u64 {
        self.restarts
    }
}

/// An actor's end over iceoryx2.
pub struct IceoryxActor {
    services: Services,
    actor_id: u32,
    spec_hash: u64,
    sequence: u64,
    waiting: bool,
    requests: Publisher<ipc::Service, WorkRequestMessage, ()>,
    answers: Subscriber<ipc::Service, WorkAnswerMessage, ()>,
    weights: Subscriber<ipc::Service, [f32], WeightsHeader>,
    latest: Option<Weights>,
    trajectories: Publisher<ipc::Service, [u64], BatchHeader>,
    wake_learner: Notifier<ipc::Service>,
    wake_me: Listener<ipc::Service>,
    spec: Publisher<ipc::Service, SpecMessage, ()>,
    description: Subscriber<ipc::Service, [u8], DescriptionHeader>,
    /// Whether a learner node was ever seen alive: once it was, its absence ends the actor.
    learner_seen: bool,
    last_census: Instant,
}

impl IceoryxActor {
    /// Actor `actor_id` of run `run_id`; `spec_hash` goes into every batch it sends.
    pub fn new(
        run_id: &str,
        actor_id: u32,
        limits: Limits,
        spec_hash: u64,
    ) -> Result<Self, TransportError> {
        let services = open_services(run_id, &format!("actor_{actor_id}"), limits)?;
        let requests = services
            .work_requests
            .publisher_builder()
            .create()
            .map_err(|e| fail("request publisher")(&e))?;
        let answers = services
            .work_answers
            .subscriber_builder()
            .create()
            .map_err(|e| fail("answer subscriber")(&e))?;
        let weights = services
            .weights
            .subscriber_builder()
            .create()
            .map_err(|e| fail("weights subscriber")(&e))?;
        let timeout = limits.backpressure_timeout;
        let trajectories = services
            .trajectories
            .publisher_builder()
            .initial_max_slice_len(limits.initial_batch_words)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            // A learner that stops reading must not hang an actor forever.
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                if info.elapsed_time > timeout {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    BackpressureAction::Retry
                }
            })
            .create()
            .map_err(|e| fail("trajectories publisher")(&e))?;
        let wake_learner = services
            .wake_learner
            .notifier_builder()
            .create()
            .map_err(|e| fail("learner notifier")(&e))?;
        let wake_me = services
            .wake_actors
            .listener_builder()
            .create()
            .map_err(|e| fail("actor listener")(&e))?;
        let spec = services
            .spec
            .publisher_builder()
            .create()
            .map_err(|e| fail("spec publisher")(&e))?;
        let description = services
            .description
            .subscriber_builder()
            .create()
            .map_err(|e| fail("description subscriber")(&e))?;
        Ok(Self {
            spec,
            description,
            services,
            actor_id,
            spec_hash,
            sequence: 0,
            waiting: false,
            requests,
            answers,
            weights,
            latest: None,
            trajectories,
            wake_learner,
            wake_me,
            learner_seen: false,
            last_census: Instant::now() - CENSUS_INTERVAL,
        })
    }

    pub fn services(&self) -> &Services {
        &self.services
    }

    /// Announces this actor's env on the `spec` service (history 1: a learner that starts
    /// later still sees it).
    pub fn announce(&mut self, spec: &EnvSpec) -> Result<(), TransportError> {
        let message = SpecMessage::encode(self.actor_id, spec)?;
        self.spec
            .send_copy(message)
            .map_err(|e| fail("send spec")(&e))?;
        self.notify_learner()
    }

    /// Waits up to `timeout` for the learner's run description and its spec hash, which
    /// this end then puts into every batch and checks on every weights message.
    pub fn wait_description(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<(RunDescription, u64)>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut latest = None;
            while let Some(sample) = self
                .description
                .receive()
                .map_err(|e| fail("receive description")(&e))?
            {
                latest = Some((*sample.user_header(), sample.payload().to_vec()));
            }
            self.tend()?;
            if let Some((header, bytes)) = latest {
                if header.protocol_version != PROTOCOL_VERSION {
                    return Err(TransportError::Other(format!(
                        "the learner speaks protocol version {}, this actor {PROTOCOL_VERSION}",
                        header.protocol_version
                    )));
                }
                let text = String::from_utf8(bytes)
                    .map_err(|_| TransportError::Other("run description is not UTF-8".into()))?;
                match header.status {
                    DESCRIPTION_OPEN => {}
                    DESCRIPTION_CLOSED => return Err(TransportError::Closed(text)),
                    other => {
                        return Err(TransportError::Other(format!(
                            "run description: unknown status {other}"
                        )));
                    }
                }
                let description: RunDescription = toml::from_str(&text).map_err(|e| {
                    TransportError::Other(format!("run description: {}", e.message()))
                })?;
                self.spec_hash = header.spec_hash;
                return Ok(Some((description, header.spec_hash)));
            }
            if !wait_until(&self.wake_me, deadline)? {
                return Ok(None);
            }
        }
    }

    /// What every wait loop does between waits: lets a learner that started after the
    /// announcement see it, stops on SIGINT/SIGTERM, and ends the actor once a learner it
    /// saw is gone (it crashed, or was killed: no answer would ever come).
    fn tend(&mut self) -> Result<(), TransportError> {
        if crate::cli::stop_requested() {
            return Err(TransportError::Stopped);
        }
        self.spec
            .update_connections()
            .map_err(|e| fail("update connections")(&e))?;
        if self.last_census.elapsed() >= CENSUS_INTERVAL {
            self.last_census = Instant::now();
            if let Some(names) = live_nodes(&self.services.node) {
                let learner = names.iter().any(|n| n == "learner");
                if self.learner_seen && !learner {
                    return Err(TransportError::Disconnected(
                        "the learner of the run is gone".into(),
                    ));
                }
                self.learner_seen |= learner;
            }
        }
        Ok(())
    }

    fn notify_learner(&self) -> Result<(), TransportError> {
        self.wake_learner
            .notify()
            .map(|_| ())
            .map_err(|e| fail("notify learner")(&e))
    }

    /// The first answer addressed to this actor, if one has arrived.
    fn my_answer(&mut self) -> Result<Option<WorkReply>, TransportError> {
        while let Some(answer) = self
            .answers
            .receive()
            .map_err(|e| fail("receive answer")(&e))?
        {
            let a = *answer;
            if a.protocol_version != PROTOCOL_VERSION {
                continue;
            }
            if a.actor_id == ALL_ACTORS && a.kind == ANSWER_SHUTDOWN {
                return Ok(Some(WorkReply::Shutdown));
            }
            if a.actor_id != self.actor_id {
                continue;
            }
            return a
                .decode()
                .map(Some)
                .map_err(|why| TransportError::Other(format!("work answer: {why}")));
        }
        Ok(None)
    }

    /// Takes in every weights message that arrived; keeps the newest.
    fn drain_weights(&mut self) -> Result<(), TransportError> {
        while let Some(sample) = self
            .weights
            .receive()
            .map_err(|e| fail("receive weights")(&e))?
        {
            let h = *sample.user_header();
            if h.protocol_version != PROTOCOL_VERSION || h.spec_hash != self.spec_hash {
                return Err(TransportError::Other(format!(
                    "weights of protocol {} / spec hash {:#x} do not match this actor's {} / {:#x}",
                    h.protocol_version, h.spec_hash, PROTOCOL_VERSION, self.spec_hash
                )));
            }
            let payload = sample.payload();
            let expected = h.n_params.checked_mul(u64::from(h.n_candidates.max(1)));
            if expected != Some(payload.len() as u64) {
                return Err(TransportError::Other(format!(
                    "weights message: header says {} parameters x {} candidates, payload holds {} values",
                    h.n_params,
                    h.n_candidates,
                    payload.len()
                )));
            }
            self.latest = Some(Weights {
                policy_version: h.policy_version,
                iteration: h.iteration,
                n_candidates: h.n_candidates,
                params: payload.into(),
            });
        }
        Ok(())
    }
}

impl ActorTransport for IceoryxActor {
    fn request_work(&mut self, timeout: Duration) -> Result<Option<WorkReply>, TransportError> {
        let deadline = Instant::now() + timeout;
        if !self.waiting {
            self.sequence += 1;
            self.requests
                .send_copy(WorkRequestMessage {
                    protocol_version: PROTOCOL_VERSION,
                    actor_id: self.actor_id,
                    sequence: self.sequence,
                })
                .map_err(|e| fail("send request")(&e))?;
            self.notify_learner()?;
            self.waiting = true;
        }
        loop {
            self.tend()?;
            if let Some(reply) = self.my_answer()? {
                self.waiting = false;
                return Ok(Some(reply));
            }
            if !wait_until(&self.wake_me, deadline)? {
                return Ok(None);
            }
        }
    }

    fn wait_for_work(&mut self, timeout: Duration) -> Result<(), TransportError> {
        let deadline = Instant::now() + timeout;
        while wait_until(&self.wake_me, deadline)? {
            self.tend()?;
            if self
                .answers
                .has_samples()
                .map_err(|e| fail("answers")(&e))?
            {
                break;
            }
        }
        Ok(())
    }

    fn weights(
        &mut self,
        policy_version: u64,
        timeout: Duration,
    ) -> Result<Option<Weights>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            self.tend()?;
            self.drain_weights()?;
            if let Some(w) = &self.latest {
                if w.policy_version == policy_version {
                    return Ok(Some(w.clone()));
                }
                if w.policy_version > policy_version {
                    // The answer is stale; the learner has moved on.
                    return Ok(None);
                }
            }
            if !wait_until(&self.wake_me, deadline)? {
                return Ok(None);
            }
        }
    }

    fn send_batch_with(
        &mut self,
        shape: BatchShape,
        fill: &mut dyn FnMut(SlotBatchMut<'_>),
    ) -> Result<(), TransportError> {
        self.send_batch_edited(shape, fill, &mut |_| {})
    }
}

impl IceoryxActor {
    /// [`ActorTransport::send_batch_with`], letting `edit` change the wire header after
    /// `fill` wrote the arrays and before the batch is sent. For fault-injection tests and
    /// bridges that speak for another actor; the learner validates every field anyway.
    pub fn send_batch_edited(
        &mut self,
        shape: BatchShape,
        fill: &mut dyn FnMut(SlotBatchMut<'_>),
        edit: &mut dyn FnMut(&mut BatchHeader),
    ) -> Result<(), TransportError> {
        let (offsets, words) = layout(&shape);
        let header = BatchHeader {
            protocol_version: PROTOCOL_VERSION,
            actor_id: shape.meta.actor_id,
            spec_hash: self.spec_hash,
            policy_version: shape.meta.policy_version,
            iteration: shape.meta.iteration,
            slot: shape.meta.slot,
            input_dim: shape.input_dim as u32,
            n_actions: shape.n_actions as u32,
            reserved: 0,
            n_steps: shape.n_steps as u64,
            n_episodes: shape.n_episodes as u64,
            offsets,
        };
        let mut sample = self
            .trajectories
            .loan_slice(words)
            .map_err(|e| fail("loan batch")(&e))?;
        *sample.user_header_mut() = header;
        fill(arrays_mut(sample.payload_mut(), &header));
        edit(sample.user_header_mut());
        sample.send().map_err(|e| fail("send batch")(&e))?;
        self.notify_learner()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU32, Ordering};

    /// A run id no other test (or process) uses.
    fn unique_run() -> String {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        format!(
            "t{}_{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        )
    }

    /// Removes the run's files when the test ends, passed or failed.
    struct Cleanup(String);
    impl Drop for Cleanup {
        fn drop(&mut self) {
            remove_run_files(&self.0);
        }
    }

    fn tiny_spec() -> EnvSpec {
        EnvSpec {
            id: "custom:tiny".into(),
            input_dim: 2,
            n_actions: 2,
            discount: 0.9,
            horizon: None,
            reward_scale: 1.0,
            options: String::new(),
        }
    }

    #[test]
    fn closing_the_run_stops_the_serving_actors_and_tells_the_waiting_ones_why() {
        let run = unique_run();
        let _cleanup = Cleanup(run.clone());
        let limits = Limits {
            max_actors: 3,
            ..Limits::default()
        };
        let mut learner = IceoryxLearner::new(&run, limits, 0).unwrap();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let serving = {
            let (run, ready) = (run.clone(), ready_tx.clone());
            std::thread::spawn(move || {
                let mut actor = IceoryxActor::new(&run, 1, limits, 0).unwrap();
                ready.send(()).unwrap();
                loop {
                    if let Some(reply) = actor.request_work(Duration::from_secs(10)).unwrap() {
                        return reply;
                    }
                }
            })
        };
        let waiting = {
            let run = run.clone();
            std::thread::spawn(move || {
                let mut actor = IceoryxActor::new(&run, 2, limits, 0).unwrap();
                actor.announce(&tiny_spec()).unwrap();
                ready_tx.send(()).unwrap();
                loop {
                    match actor.wait_description(Duration::from_secs(10)) {
                        Ok(Some(_)) => panic!("the run was closed, not described"),
                        Ok(None) => continue,
                        Err(e) => return e,
                    }
                }
            })
        };
        ready_rx.recv().unwrap();
        ready_rx.recv().unwrap();
        // The serving actor's request is in before the run closes.
        loop {
            if let Some(LearnerEvent::WorkRequested { actor_id: 1 }) =
                learner.next_event(Duration::from_secs(10)).unwrap()
            {
                break;
            }
        }
        learner
            .close_run("refused: a test", Duration::from_secs(10))
            .unwrap();
        assert_eq!(serving.join().unwrap(), WorkReply::Shutdown);
        assert_eq!(
            waiting.join().unwrap(),
            TransportError::Closed("refused: a test".into())
        );
    }

    #[test]
    fn an_actor_that_dies_or_comes_back_is_reported_gone_before_its_next_request() {
        let run = unique_run();
        let _cleanup = Cleanup(run.clone());
        let limits = Limits {
            max_actors: 2,
            ..Limits::default()
        };
        let mut learner = IceoryxLearner::new(&run, limits, 0).unwrap();
        let next = |learner: &mut IceoryxLearner| loop {
            if let Some(event) = learner.next_event(Duration::from_secs(10)).unwrap() {
                return event;
            }
        };
        // Actor 3 announces, asks for work and goes away without a word.
        {
            let mut actor = IceoryxActor::new(&run, 3, limits, 0).unwrap();
            actor.announce(&tiny_spec()).unwrap();
            actor.request_work(Duration::from_millis(1)).unwrap();
            let LearnerEvent::WorkRequested { actor_id: 3 } = next(&mut learner) else {
                panic!("expected actor 3's request");
            };
        }
        let LearnerEvent::ActorGone { actor_id: 3 } = next(&mut learner) else {
            panic!("expected actor 3 to be reported gone");
        };
        // A restarted actor 3: its old incarnation's slots go back before its first request.
        let mut again = IceoryxActor::new(&run, 3, limits, 0).unwrap();
        again.announce(&tiny_spec()).unwrap();
        again.request_work(Duration::from_millis(1)).unwrap();
        let LearnerEvent::ActorGone { actor_id: 3 } = next(&mut learner) else {
            panic!("expected the restart to report actor 3's old process gone");
        };
        let LearnerEvent::WorkRequested { actor_id: 3 } = next(&mut learner) else {
            panic!("expected the restarted actor's request");
        };
    }

    #[test]
    fn the_wire_layouts_are_as_documented() {
        use std::mem::{offset_of, size_of};
        // docs/wire-protocol.md, table by table.
        assert_eq!(size_of::<WeightsHeader>(), 40);
        assert_eq!(
            [
                offset_of!(WeightsHeader, n_candidates),
                offset_of!(WeightsHeader, spec_hash),
                offset_of!(WeightsHeader, policy_version),
                offset_of!(WeightsHeader, iteration),
                offset_of!(WeightsHeader, n_params),
            ],
            [4, 8, 16, 24, 32]
        );
        assert_eq!(size_of::<BatchHeader>(), 120);
        assert_eq!(
            [
                offset_of!(BatchHeader, actor_id),
                offset_of!(BatchHeader, spec_hash),
                offset_of!(BatchHeader, policy_version),
                offset_of!(BatchHeader, iteration),
                offset_of!(BatchHeader, slot),
                offset_of!(BatchHeader, input_dim),
                offset_of!(BatchHeader, n_actions),
                offset_of!(BatchHeader, reserved),
                offset_of!(BatchHeader, n_steps),
                offset_of!(BatchHeader, n_episodes),
                offset_of!(BatchHeader, offsets),
            ],
            [4, 8, 16, 24, 32, 36, 40, 44, 48, 56, 64]
        );
        assert_eq!(size_of::<SpecMessage>(), 312);
        assert_eq!(
            [
                offset_of!(SpecMessage, actor_id),
                offset_of!(SpecMessage, input_dim),
                offset_of!(SpecMessage, n_actions),
                offset_of!(SpecMessage, discount),
                offset_of!(SpecMessage, horizon),
                offset_of!(SpecMessage, reward_scale),
                offset_of!(SpecMessage, id_len),
                offset_of!(SpecMessage, options_len),
                offset_of!(SpecMessage, id),
                offset_of!(SpecMessage, options),
            ],
            [4, 8, 16, 24, 32, 40, 48, 52, 56, 120]
        );
        assert_eq!(size_of::<DescriptionHeader>(), 16);
        assert_eq!(
            [
                offset_of!(DescriptionHeader, status),
                offset_of!(DescriptionHeader, spec_hash)
            ],
            [4, 8]
        );
        assert_eq!(size_of::<WorkRequestMessage>(), 16);
        assert_eq!(offset_of!(WorkRequestMessage, sequence), 8);
        assert_eq!(size_of::<WorkAnswerMessage>(), 56);
        assert_eq!(
            [
                offset_of!(WorkAnswerMessage, actor_id),
                offset_of!(WorkAnswerMessage, kind),
                offset_of!(WorkAnswerMessage, slot),
                offset_of!(WorkAnswerMessage, iteration),
                offset_of!(WorkAnswerMessage, policy_version),
                offset_of!(WorkAnswerMessage, copies),
                offset_of!(WorkAnswerMessage, steps_per_copy),
                offset_of!(WorkAnswerMessage, seed),
                offset_of!(WorkAnswerMessage, candidate_begin),
                offset_of!(WorkAnswerMessage, candidate_end),
            ],
            [4, 8, 12, 16, 24, 32, 36, 40, 48, 52]
        );
        // The batch layout: arrays on word boundaries, in the documented order.
        let shape = BatchShape {
            meta: BatchMeta::default(),
            input_dim: 3,
            n_actions: 2,
            n_steps: 5,
            n_episodes: 2,
        };
        // inputs 60 bytes -> 8 words, actions 20 -> 3, rewards 3, flags 1 and 1, probs 3.
        assert_eq!(layout(&shape), ([0, 8, 11, 14, 15, 16, 19], 20));
        // The description example parses and builds its network.
        let doc = include_str!("../../../docs/wire-protocol.md");
        let example = doc
            .split("```toml\n")
            .nth(1)
            .and_then(|rest| rest.split("```").next())
            .expect("a toml example");
        let d: RunDescription = toml::from_str(example).unwrap();
        assert_eq!(d.spec.validate(), Ok(()));
        crate::Network::new(&d.network, d.spec.input_dim, d.spec.n_actions).unwrap();
        // The spec hash recipe, followed by hand.
        let net = crate::Network::new(&d.network, d.spec.input_dim, d.spec.n_actions).unwrap();
        let mut text = format!(
            "cops|3|{}|{}|{}|{:?}|{:?}|{:?}|options:{}",
            d.spec.id,
            d.spec.input_dim,
            d.spec.n_actions,
            d.spec.discount,
            d.spec.horizon,
            d.spec.reward_scale,
            d.spec.options
        );
        for b in net.blocks() {
            text.push_str(&format!("|{}@{}:{:?}", b.name, b.offset, b.shape));
        }
        let fnv = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, c| {
            (h ^ u64::from(c)).wrapping_mul(0x100_0000_01b3)
        });
        assert_eq!(fnv, crate::spec_hash(&d.spec, &net));
    }

    #[test]
    fn no_wait_is_shorter_than_iceoryx2_can_time() {
        let now = Instant::now();
        // 400 ns left: iceoryx2 would set a socket timeout of 0 us, which blocks for ever.
        for left in [
            Duration::from_nanos(1),
            Duration::from_nanos(400),
            Duration::from_micros(999),
        ] {
            assert_eq!(wait_slice(now + left, now), Some(MIN_WAIT), "{left:?}");
        }
        assert_eq!(
            wait_slice(now + Duration::from_millis(30), now),
            Some(Duration::from_millis(30))
        );
        assert_eq!(
            wait_slice(now + Duration::from_secs(9), now),
            Some(TEND_INTERVAL)
        );
        assert_eq!(wait_slice(now, now), None);
        assert_eq!(wait_slice(now, now + Duration::from_nanos(1)), None);
    }

    #[test]
    fn a_wait_with_a_microsecond_left_returns_instead_of_blocking() {
        // Before MIN_WAIT this blocked until some peer happened to notify.
        let run = unique_run();
        let _cleanup = Cleanup(run.clone());
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let waiter_run = run.clone();
        let waiter = std::thread::spawn(move || {
            let learner = IceoryxLearner::new(&waiter_run, Limits::default(), 0).unwrap();
            ready_tx.send(()).unwrap();
            for _ in 0..200 {
                // The deadline is almost always still ahead when the wait starts.
                let deadline = Instant::now() + Duration::from_nanos(900);
                wait_until(&learner.wake_me, deadline).unwrap();
            }
            done_tx.send(()).unwrap();
        });
        ready_rx.recv().unwrap();
        // A generous bound for 200 waits of 1 ms: a hang, not a slow machine, fails it.
        if done_rx.recv_timeout(Duration::from_secs(60)).is_err() {
            // The blocked thread is left behind: the process ends with the test binary.
            panic!("a wait of under 1 us blocked");
        }
        waiter.join().unwrap();
    }

    #[test]
    fn a_weights_message_whose_header_disagrees_with_its_payload_is_refused() {
        let run = unique_run();
        let _cleanup = Cleanup(run.clone());
        let mut learner = IceoryxLearner::new(&run, Limits::default(), 0).unwrap();
        let mut actor = IceoryxActor::new(&run, 1, Limits::default(), 0).unwrap();
        // 10 values cannot be 3 candidates: the header says 3 parameters each.
        learner
            .publish_weights(Weights {
                policy_version: 1,
                iteration: 0,
                n_candidates: 3,
                params: vec![0.5f32; 10].into(),
            })
            .unwrap();
        let err = actor
            .weights(1, Duration::from_secs(5))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("3 parameters x 3 candidates") && err.contains("10 values"),
            "{err}"
        );
    }

    #[test]
    fn an_actor_announces_its_spec_and_learns_the_network_from_the_learner() {
        use crate::{Network, NetworkConfig, spec_hash};
        let run = unique_run();
        let _cleanup = Cleanup(run.clone());
        let limits = Limits {
            max_actors: 2,
            ..Limits::default()
        };
        let spec = EnvSpec {
            id: "custom:tiger".into(),
            input_dim: 6,
            n_actions: 3,
            discount: 0.95,
            horizon: None,
            reward_scale: 1.0,
            options: "listen_accuracy=0.85".into(),
        };
        // The actor starts first: its announcement waits in the spec history until the
        // learner shows up.
        let (actor_run, actor_spec) = (run.clone(), spec.clone());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let actor = std::thread::spawn(move || {
            let mut actor = IceoryxActor::new(&actor_run, 1, limits, 0).unwrap();
            actor.announce(&actor_spec).unwrap();
            ready_tx.send(()).unwrap();
            let got = loop {
                if let Some(d) = actor.wait_description(Duration::from_secs(10)).unwrap() {
                    break d;
                }
            };
            let long = EnvSpec {
                id: "x".repeat(65),
                ..actor_spec
            };
            // An id too long for the wire is refused before anything is sent.
            assert!(
                actor
                    .announce(&long)
                    .unwrap_err()
                    .to_string()
                    .contains("longer than")
            );
            got
        });
        ready_rx.recv().unwrap();
        let mut learner = IceoryxLearner::new(&run, limits, 0).unwrap();
        let (from, adopted) = learner.wait_spec(Duration::from_secs(10)).unwrap().unwrap();
        assert_eq!((from, &adopted), (1, &spec));
        let network = NetworkConfig::default();
        let hash = spec_hash(&adopted, &Network::new(&network, 6, 3).unwrap());
        let description = RunDescription {
            spec: adopted,
            network,
        };
        learner.publish_description(&description, hash).unwrap();
        let (got, got_hash) = actor.join().unwrap();
        assert_eq!((got, got_hash), (description, hash));
    }
    #[test]
    fn a_batch_with_a_foreign_spec_hash_is_flagged_by_its_header() {
        let run = unique_run();
        let _cleanup = Cleanup(run.clone());
        let limits = Limits {
            max_actors: 2,
            initial_batch_words: 64,
            ..Limits::default()
        };
        let mut learner = IceoryxLearner::new(&run, limits, 0x1111).unwrap();
        let mut actor = IceoryxActor::new(&run, 3, limits, 0x2222).unwrap();
        let shape = BatchShape {
            meta: BatchMeta::default(),
            input_dim: 1,
            n_actions: 2,
            n_steps: 1,
            n_episodes: 1,
        };
        actor
            .send_batch_with(shape, &mut |b| {
                b.terminated[0] = 1;
                b.behaviour_probs[0] = 1.0;
            })
            .unwrap();
        let batch = loop {
            match learner.next_event(Duration::from_secs(5)).unwrap() {
                Some(LearnerEvent::Batch(b)) => break b,
                Some(_) => continue,
                None => panic!("no batch"),
            }
        };
        let why = batch.header_error().expect("a foreign spec hash");
        assert!(why.contains("0x2222") && why.contains("0x1111"), "{why}");
        assert_eq!(
            batch.view().validate(),
            Ok(()),
            "the content itself is fine"
        );
    }

    #[test]
    fn work_weights_and_a_batch_cross_between_two_threads_through_shared_memory() {
        let run = unique_run();
        let _cleanup = Cleanup(run.clone());
        let limits = Limits {
            max_actors: 2,
            max_weights: 1024,
            initial_batch_words: 1024,
            max_held_batches: 4,
            backpressure_timeout: Duration::from_secs(2),
        };
        let mut learner = IceoryxLearner::new(&run, limits, 0xabc).unwrap();
        let actor_run = run.clone();
        let t = std::thread::spawn(move || {
            let mut actor = IceoryxActor::new(&actor_run, 5, limits, 0xabc).unwrap();
            let reply = loop {
                if let Some(r) = actor.request_work(Duration::from_secs(10)).unwrap() {
                    break r;
                }
            };
            let WorkReply::Work(item) = reply else {
                panic!("{reply:?}")
            };
            let w = actor
                .weights(item.policy_version, Duration::from_secs(10))
                .unwrap()
                .unwrap();
            let shape = BatchShape {
                meta: BatchMeta {
                    actor_id: 5,
                    policy_version: w.policy_version,
                    iteration: item.iteration,
                    slot: item.slot,
                },
                input_dim: 3,
                n_actions: 2,
                n_steps: 2,
                n_episodes: 1,
            };
            actor
                .send_batch_with(shape, &mut |b| {
                    b.inputs
                        .copy_from_slice(&[w.params[0], 1.0, -1.0, 0.0, 0.5, 1.0]);
                    b.actions.copy_from_slice(&[1, 0]);
                    b.rewards.copy_from_slice(&[-1.0, 10.0]);
                    b.terminated.copy_from_slice(&[0, 1]);
                    b.behaviour_probs.copy_from_slice(&[0.5, 0.25]);
                    b.episode_starts[0] = 0;
                })
                .unwrap();
            let shutdown = loop {
                if let Some(r) = actor.request_work(Duration::from_secs(10)).unwrap() {
                    break r;
                }
            };
            assert_eq!(shutdown, WorkReply::Shutdown);
        });
        let next = |l: &mut IceoryxLearner| loop {
            if let Some(e) = l.next_event(Duration::from_secs(10)).unwrap() {
                break e;
            }
        };
        let LearnerEvent::WorkRequested { actor_id } = next(&mut learner) else {
            panic!("a request first")
        };
        assert_eq!(actor_id, 5);
        let item = WorkItem {
            iteration: 2,
            policy_version: 9,
            slot: 3,
            copies: 2,
            steps_per_copy: 10,
            seed: 1,
            candidates: None,
        };
        learner
            .publish_weights(Weights {
                policy_version: 9,
                iteration: 2,
                n_candidates: 1,
                params: vec![0.75f32, 2.0].into(),
            })
            .unwrap();
        learner.reply(5, WorkReply::Work(item)).unwrap();
        // The batch and the actor's next request race; take both, in either order.
        let (mut batch, mut asked_again) = (None, false);
        while batch.is_none() || !asked_again {
            match next(&mut learner) {
                LearnerEvent::Batch(b) => batch = Some(b),
                LearnerEvent::WorkRequested { actor_id } => {
                    assert_eq!(actor_id, 5);
                    asked_again = true;
                }
                LearnerEvent::ActorGone { actor_id } => panic!("actor {actor_id} is alive"),
            }
        }
        let batch = batch.unwrap();
        let view = batch.view();
        assert_eq!(view.validate(), Ok(()));
        assert_eq!(
            view.meta,
            BatchMeta {
                actor_id: 5,
                policy_version: 9,
                iteration: 2,
                slot: 3
            }
        );
        assert_eq!(view.inputs, &[0.75, 1.0, -1.0, 0.0, 0.5, 1.0]);
        assert_eq!(view.rewards, &[-1.0, 10.0]);
        assert_eq!(batch.header().spec_hash, 0xabc);
        learner.reply(5, WorkReply::Shutdown).unwrap();
        t.join().unwrap();
        drop(batch);
        drop(learner);
        assert!(remove_run_files(&run) > 0, "the run left files to remove");
        let leftovers = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .filter(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with(&format!("cops_{run}_"))
            })
            .count();
        assert_eq!(leftovers, 0);
    }
}
