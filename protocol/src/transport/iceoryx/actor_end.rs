//! An actor's end over iceoryx2: announcing its spec, asking for work, waiting for weights,
//! sending batches, and watching for its learner; with the fault hook the tests use.

use super::*;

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
