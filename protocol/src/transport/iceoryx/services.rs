//! The run's services, opened or created with the run's limits (`docs/wire-protocol.md`
//! has every setting).

use super::*;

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

pub(super) type PubSub<P, H> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, P, H>;
pub(super) type Event = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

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
