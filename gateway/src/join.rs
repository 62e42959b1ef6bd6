//! The gateway on a host that joins a run: a Zenoh client of the learner's gateway.
//!
//! * in (the calling thread): stands in for the learner on this host (its iceoryx2 node is
//!   named `learner`, so the local actors stop when it goes, as they would if their learner
//!   died), publishes the weights, the run description and the answers for this host's
//!   actors, each received once per host, into local shared memory, and wakes the actors.
//! * out (a thread): wakes on `wake_learner` like the learner, sends the local actors'
//!   batches (their words as they are), work requests and announcements to Zenoh, and
//!   holds a liveliness token for every local actor whose node is alive: the learner's host
//!   sees an actor, or this whole host, vanish when its token does.
//!
//! It ends with an error when the learner's host has been gone for [`LEARNER_GRACE`], and on
//! SIGTERM. A gateway there that restarts within it is survived: the learner saw this host's
//! actors vanish with the old gateway's stand-in nodes and forgot what it owed them, so when
//! the learner's host is back this one fetches the newest weights again and repeats the
//! work request of every actor still waiting for its answer.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, mpsc};
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use protocol::transport::iceoryx::{
    ALL_ACTORS, CENSUS_INTERVAL, DESCRIPTION_CLOSED, DescriptionHeader, Limits, PROTOCOL_VERSION,
    WeightsHeader, WorkAnswerMessage, live_nodes, open_services,
};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use crate::serve::{JoinAnswer, JoinRequest};
use crate::wire::{self, BYTE_ORDER_MARK};
use crate::zenoh_setup::{self, Keys};
use crate::{GatewayError, Result, TICK, transport, zenoh_error};

/// How long the learner's host may be unreachable before this host gives up the run.
pub const LEARNER_GRACE: Duration = Duration::from_secs(15);

/// How to join a run.
#[derive(Clone, Debug)]
pub struct JoinOptions {
    /// The run's id (its Zenoh keys).
    pub run_id: String,
    /// The iceoryx2 run id on this host: the run's own, unless two "hosts" share one
    /// machine's shared memory (tests without a mount namespace).
    pub local_id: String,
    /// `tcp/HOST:PORT` of the learner's gateway.
    pub connect: String,
    pub token: String,
    /// Actor ids this host asks for.
    pub actors: u32,
    /// Where the run's config.toml is written for the local actors.
    pub config_out: PathBuf,
    pub limits: Limits,
}

/// The work requests sent for actors that have no answer yet, and whether to send them again
/// (the learner's host came back).
#[derive(Default)]
struct Pending {
    requests: Mutex<HashMap<u32, Vec<u8>>>,
    resend: AtomicBool,
}

enum Incoming {
    Weights(Vec<u8>),
    Description(Vec<u8>),
    Answer(Vec<u8>),
    LearnerUp,
    LearnerDown,
}

/// Joins the run; `joined(first_actor_id)` is called once the config is written, so that
/// the caller can start the actors. Returns when `stop` is raised or the run's learner is
/// gone for good.
pub fn join(o: &JoinOptions, stop: &AtomicBool, joined: impl FnOnce(u32)) -> Result<()> {
    let keys = Keys::new(&o.run_id)?;
    Keys::new(&o.local_id)?;
    let session = zenoh_setup::open_client(&o.connect, &o.token)?;
    let answer = ask_to_join(&session, &keys, o)?;
    std::fs::write(&o.config_out, &answer.config)
        .map_err(|e| GatewayError::Usage(format!("{}: {e}", o.config_out.display())))?;
    let first = answer.first_actor_id;
    let mine = first..first.saturating_add(o.actors);

    let (tx, rx) = mpsc::channel::<Incoming>();
    let forward = |key, wrap| zenoh_setup::forward(&session, key, &tx, wrap);
    let _weights = forward(keys.weights(), Incoming::Weights)?;
    let _description = forward(keys.description(), Incoming::Description)?;
    let _answers = forward(keys.answers(), Incoming::Answer)?;
    let _learner = zenoh_setup::watch(&session, keys.learner(), &tx, |_, up| {
        Some(if up {
            Incoming::LearnerUp
        } else {
            Incoming::LearnerDown
        })
    })?;
    // What the run already said, for actors that start now.
    fetch_latest(&session, &keys, &tx)?;
    joined(first);

    let quit = AtomicBool::new(false);
    let pending = Pending::default();
    let result = std::thread::scope(|scope| {
        let out = scope.spawn(|| relay_out(o, &session, &keys, &pending, stop, &quit));
        let back = || fetch_latest(&session, &keys, &tx);
        let inward = relay_in(o, rx, &mine, &pending, back, stop, &out);
        quit.store(true, Ordering::Relaxed);
        let out = out.join().unwrap_or_else(|_| {
            Err(GatewayError::Transport(
                "the outgoing relay panicked".into(),
            ))
        });
        inward.and(out)
    });
    let _ = session.close().wait();
    protocol::transport::iceoryx::leave_run(&o.local_id);
    result
}

/// The `join` query: this host's actor ids and the run's config, or why it may not join.
fn ask_to_join(session: &zenoh::Session, keys: &Keys, o: &JoinOptions) -> Result<JoinAnswer> {
    let request = JoinRequest {
        protocol_version: PROTOCOL_VERSION,
        byte_order_mark: BYTE_ORDER_MARK,
        actors: o.actors,
    };
    // The learner's gateway may be listening before it answers: ask again for a while.
    let deadline = Instant::now() + zenoh_setup::CONNECT_PATIENCE;
    loop {
        let replies = session
            .get(keys.join())
            .payload(serde_json::to_vec(&request).expect("a request serialises"))
            .timeout(Duration::from_secs(5))
            .wait()
            .map_err(zenoh_error("join query"))?;
        if let Ok(reply) = replies.recv() {
            return match reply.into_result() {
                Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes()).map_err(|e| {
                    GatewayError::Transport(format!(
                        "the learner's host answered the join with {e}"
                    ))
                }),
                Err(err) => Err(GatewayError::Refused(format!(
                    "the learner's host refused this one: {}",
                    String::from_utf8_lossy(&err.payload().to_bytes())
                ))),
            };
        }
        if Instant::now() >= deadline {
            return Err(GatewayError::Refused(format!(
                "no run `{}` is served at {} (its id is in the learner's terminal and run directory)",
                o.run_id, o.connect
            )));
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// The newest description and weights the learner's host has, into `tx`.
fn fetch_latest(session: &zenoh::Session, keys: &Keys, tx: &mpsc::Sender<Incoming>) -> Result<()> {
    let replies = session
        .get(keys.latest())
        .timeout(Duration::from_secs(10))
        .wait()
        .map_err(zenoh_error("latest query"))?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            let bytes = sample.payload().to_bytes().into_owned();
            let key = sample.key_expr().as_str();
            let _ = tx.send(if key == keys.latest_weights() {
                Incoming::Weights(bytes)
            } else {
                Incoming::Description(bytes)
            });
        }
    }
    Ok(())
}

/// The learner's side of this host: weights, descriptions and answers into shared memory.
fn relay_in(
    o: &JoinOptions,
    rx: mpsc::Receiver<Incoming>,
    mine: &std::ops::Range<u32>,
    pending: &Pending,
    back: impl Fn() -> Result<()>,
    stop: &AtomicBool,
    out: &std::thread::ScopedJoinHandle<'_, Result<()>>,
) -> Result<()> {
    let services = open_services(&o.local_id, "learner", o.limits).map_err(transport("open"))?;
    let weights = services
        .weights
        .publisher_builder()
        .initial_max_slice_len(o.limits.max_weights)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(transport("weights publisher"))?;
    let description = services
        .description
        .publisher_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(transport("description publisher"))?;
    let answers = services
        .work_answers
        .publisher_builder()
        .create()
        .map_err(transport("answer publisher"))?;
    let wake = services
        .wake_actors
        .notifier_builder()
        .create()
        .map_err(transport("notifier"))?;
    let mut learner_gone: Option<Instant> = None;
    let mut closed = false;
    while !stop.load(Ordering::Relaxed) && !out.is_finished() {
        // Late subscribers (actors that start or restart) get the history only now.
        weights
            .update_connections()
            .map_err(transport("update connections"))?;
        description
            .update_connections()
            .map_err(transport("update connections"))?;
        if let Some(since) = learner_gone {
            if closed {
                return Ok(());
            }
            if since.elapsed() > LEARNER_GRACE {
                return Err(GatewayError::Refused(format!(
                    "the learner's host at {} is gone",
                    o.connect
                )));
            }
        }
        let message = match rx.recv_timeout(TICK) {
            Ok(m) => m,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let delivered = match message {
            Incoming::Weights(bytes) => wire::weights(&bytes).and_then(|(h, n)| {
                let payload = wire::payload_of::<WeightsHeader>(&bytes);
                let sample = weights
                    .loan_slice_uninit(n)
                    .map_err(|e| format!("loan: {e:?}"))?;
                let mut sample = sample.write_from_fn(|i| {
                    f32::from_ne_bytes(payload[i * 4..i * 4 + 4].try_into().expect("4 bytes"))
                });
                *sample.user_header_mut() = h;
                sample.send().map(|_| ()).map_err(|e| format!("{e:?}"))
            }),
            Incoming::Description(bytes) => wire::description(&bytes).and_then(|(h, n)| {
                closed |= h.status == DESCRIPTION_CLOSED;
                let text = wire::payload_of::<DescriptionHeader>(&bytes);
                let mut sample = description
                    .loan_slice_uninit(n)
                    .map_err(|e| format!("loan: {e:?}"))?;
                *sample.user_header_mut() = h;
                sample
                    .write_from_slice(text)
                    .send()
                    .map(|_| ())
                    .map_err(|e| format!("{e:?}"))
            }),
            Incoming::Answer(bytes) => wire::message::<WorkAnswerMessage>(&bytes, "work answer")
                .and_then(|a| {
                    if a.actor_id != ALL_ACTORS && !mine.contains(&a.actor_id) {
                        return Ok(());
                    }
                    let mut requests = pending.requests.lock().expect("not poisoned");
                    if a.actor_id == ALL_ACTORS {
                        requests.clear();
                    } else {
                        requests.remove(&a.actor_id);
                    }
                    drop(requests);
                    answers
                        .send_copy(a)
                        .map(|_| ())
                        .map_err(|e| format!("{e:?}"))
                }),
            Incoming::LearnerUp => {
                if learner_gone.take().is_some() {
                    tracing::warn!("the learner's host is back");
                    back()?;
                    pending.resend.store(true, Ordering::Relaxed);
                }
                continue;
            }
            Incoming::LearnerDown => {
                tracing::warn!("the learner's host is out of reach");
                learner_gone = Some(Instant::now());
                continue;
            }
        };
        match delivered {
            Ok(()) => {
                let _ = wake.notify();
            }
            Err(why) => tracing::warn!("dropped a message from the learner's host: {why}"),
        }
    }
    Ok(())
}

/// This host's actors' batches, requests and announcements out to Zenoh, and a liveliness
/// token for each live actor.
fn relay_out(
    o: &JoinOptions,
    session: &zenoh::Session,
    keys: &Keys,
    pending: &Pending,
    stop: &AtomicBool,
    quit: &AtomicBool,
) -> Result<()> {
    let services =
        open_services(&o.local_id, "gateway_out", o.limits).map_err(transport("open"))?;
    let batches = services
        .trajectories
        .subscriber_builder()
        .create()
        .map_err(transport("batch subscriber"))?;
    let requests = services
        .work_requests
        .subscriber_builder()
        .create()
        .map_err(transport("request subscriber"))?;
    let specs = services
        .spec
        .subscriber_builder()
        .create()
        .map_err(transport("spec subscriber"))?;
    let wake = services
        .wake_learner
        .listener_builder()
        .create()
        .map_err(transport("listener"))?;
    let publisher = |key: String, priority: Priority| {
        session
            .declare_publisher(key)
            .congestion_control(CongestionControl::Block)
            .priority(priority)
            .wait()
            .map_err(zenoh_error("publisher"))
    };
    let z_batches = publisher(keys.batches(), Priority::Data)?;
    let z_requests = publisher(keys.requests(), Priority::InteractiveHigh)?;
    let z_specs = publisher(keys.specs(), Priority::InteractiveHigh)?;
    let mut tokens: HashMap<u32, zenoh::liveliness::LivelinessToken> = HashMap::new();
    let declare = |id: u32, tokens: &mut HashMap<u32, zenoh::liveliness::LivelinessToken>| {
        if let std::collections::hash_map::Entry::Vacant(slot) = tokens.entry(id) {
            let token = session
                .liveliness()
                .declare_token(keys.actor(id))
                .wait()
                .map_err(zenoh_error("liveliness token"))?;
            slot.insert(token);
        }
        Ok::<(), GatewayError>(())
    };
    let mut last_census = Instant::now() - CENSUS_INTERVAL;
    while !stop.load(Ordering::Relaxed) && !quit.load(Ordering::Relaxed) {
        let _ = wake.timed_wait(|_| {}, TICK);
        if last_census.elapsed() >= CENSUS_INTERVAL {
            last_census = Instant::now();
            if let Some(names) = live_nodes(&services.node) {
                let alive: Vec<u32> = names
                    .iter()
                    .filter_map(|n| n.strip_prefix("actor_")?.parse().ok())
                    .collect();
                tokens.retain(|id, _| alive.contains(id));
                for id in alive {
                    declare(id, &mut tokens)?;
                }
            }
        }
        while let Some(s) = specs.receive().map_err(transport("receive"))? {
            // The token first, so the learner's host never sees the actor without one.
            declare(s.actor_id, &mut tokens)?;
            z_specs
                .put(wire::bytes_of(&*s).to_vec())
                .wait()
                .map_err(zenoh_error("put"))?;
        }
        while let Some(s) = requests.receive().map_err(transport("receive"))? {
            let bytes = wire::bytes_of(&*s).to_vec();
            pending
                .requests
                .lock()
                .expect("not poisoned")
                .insert(s.actor_id, bytes.clone());
            z_requests.put(bytes).wait().map_err(zenoh_error("put"))?;
        }
        if pending.resend.swap(false, Ordering::Relaxed) {
            let again: Vec<Vec<u8>> = {
                let requests = pending.requests.lock().expect("not poisoned");
                let mut ids: Vec<&u32> = requests.keys().collect();
                ids.sort_unstable();
                ids.into_iter().map(|id| requests[id].clone()).collect()
            };
            tracing::info!("repeating {} unanswered work requests", again.len());
            for bytes in again {
                z_requests.put(bytes).wait().map_err(zenoh_error("put"))?;
            }
        }
        while let Some(s) = batches.receive().map_err(transport("receive"))? {
            let bytes = wire::with_payload(s.user_header(), bytemuck::cast_slice(s.payload()));
            z_batches.put(bytes).wait().map_err(zenoh_error("put"))?;
        }
    }
    Ok(())
}
