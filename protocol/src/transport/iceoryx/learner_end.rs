//! The learner's end over iceoryx2: the description, work answers, weights, batches, and
//! the census of actors.

use super::*;

/// The learner's end over iceoryx2.
pub struct IceoryxLearner {
    services: Services,
    spec_hash: u64,
    weights: Publisher<ipc::Service, [f32], WeightsHeader>,
    trajectories: Subscriber<ipc::Service, [u64], BatchHeader>,
    requests: Subscriber<ipc::Service, WorkRequestMessage, ()>,
    answers: Publisher<ipc::Service, WorkAnswerMessage, ()>,
    pub(super) wake_me: Listener<ipc::Service>,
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
                if let Some(e) = item.evaluation {
                    (answer.episode_begin, answer.episode_end) = e.episodes;
                    answer.choice = if e.greedy {
                        CHOICE_GREEDY
                    } else {
                        CHOICE_SAMPLE
                    };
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
