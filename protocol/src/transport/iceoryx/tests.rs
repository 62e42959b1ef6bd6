use super::*;
use crate::transport::WorkItem;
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
        symbols: crate::SymbolSpec::default(),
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
    assert_eq!(size_of::<BatchHeader>(), 136);
    assert_eq!(size_of::<SpecMessage>(), 328);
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
            offset_of!(SpecMessage, observation_symbols),
            offset_of!(SpecMessage, visible_symbols),
            offset_of!(SpecMessage, window),
            offset_of!(SpecMessage, actions_shown),
        ],
        [4, 8, 16, 24, 32, 40, 48, 52, 56, 120, 312, 316, 320, 324]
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
    assert_eq!(size_of::<WorkAnswerMessage>(), 72);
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
            offset_of!(WorkAnswerMessage, episode_begin),
            offset_of!(WorkAnswerMessage, episode_end),
            offset_of!(WorkAnswerMessage, choice),
        ],
        [4, 8, 12, 16, 24, 32, 36, 40, 48, 52, 56, 60, 64]
    );
    // The batch layout: arrays on word boundaries, in the documented order.
    let shape = BatchShape {
        meta: BatchMeta::default(),
        input_dim: 3,
        n_actions: 2,
        n_steps: 5,
        n_episodes: 2,
    };
    // inputs 60 bytes -> 8 words, actions 20 -> 3, rewards 3, flags 1 and 1, probs 3,
    // episode starts 1, observations 3, visible 3.
    assert_eq!(layout(&shape), ([0, 8, 11, 14, 15, 16, 19, 20, 23], 26));
    // The description example parses and builds its network.
    let doc = include_str!("../../../../docs/wire-protocol.md");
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
        symbols: crate::SymbolSpec {
            observations: 3,
            visible: 0,
            window: 2,
            actions_shown: true,
        },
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
        evaluation: None,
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
