//! The gateway beside the learner: a Zenoh router for the run's other hosts.
//!
//! Two relays run side by side, each with its own iceoryx2 node:
//!
//! * out (a thread): wakes on `wake_actors` like an actor, and sends every weights message,
//!   run description and work answer it reads to Zenoh, once; it keeps the newest
//!   description and weights for a host that joins later (the `latest` queryable).
//! * in (the calling thread): blocks on one channel fed by the Zenoh subscribers, and
//!   publishes the remote hosts' batches, work requests and announcements into the
//!   learner's services, waking it as an actor would. For every remote actor whose
//!   liveliness token is up it holds an iceoryx2 node named `actor_<id>`: the learner's
//!   census sees a remote actor (or a whole host) vanish exactly as it sees a local one die,
//!   and re-queues its slots at once.
//!
//! The `join` queryable gives a new host its block of actor ids (never handed out twice in
//! a run: the next free id is kept in a file beside the token) and the run's config.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use protocol::transport::iceoryx::{
    BatchHeader, Limits, PROTOCOL_VERSION, SpecMessage, WorkRequestMessage, open_services,
    run_config,
};
use serde::{Deserialize, Serialize};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use crate::wire::{self, BYTE_ORDER_MARK};
use crate::zenoh_setup::{self, Keys};
use crate::{GatewayError, Result, TICK, transport, zenoh_error};

/// What a host asks when it joins.
#[derive(Debug, Serialize, Deserialize)]
pub struct JoinRequest {
    pub protocol_version: u32,
    /// [`BYTE_ORDER_MARK`] as the joining host writes it.
    pub byte_order_mark: u32,
    /// Actor ids it needs.
    pub actors: u32,
}

/// What it is told.
#[derive(Debug, Serialize, Deserialize)]
pub struct JoinAnswer {
    pub first_actor_id: u32,
    /// The run's resolved config.toml: the actors there read their env from it.
    pub config: String,
}

/// How to serve a run to other hosts.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// The run (its iceoryx2 prefix on this host and its Zenoh keys).
    pub run_id: String,
    /// `tcp/ADDRESS:PORT` to listen on.
    pub listen: String,
    /// The run token's file (the password dictionary and the next free actor id are kept
    /// beside it).
    pub token_file: PathBuf,
    /// The run's config.toml, handed to every host that joins.
    pub config_file: PathBuf,
    /// Remote actor ids start here (above the local actors' ids).
    pub first_remote_id: u32,
    pub limits: Limits,
}

/// Something a Zenoh subscriber handed over to the in relay.
enum Incoming {
    Batch(Vec<u8>),
    Request(Vec<u8>),
    Spec(Vec<u8>),
    ActorUp(u32),
    ActorDown(u32),
}

/// The newest description and weights, as they went out.
#[derive(Default)]
struct Latest {
    description: Option<Vec<u8>>,
    weights: Option<Vec<u8>>,
}

/// Serves run `o.run_id` to other hosts until `stop` is raised (SIGTERM from the launcher).
pub fn serve(o: &ServeOptions, stop: &AtomicBool) -> Result<()> {
    let keys = Keys::new(&o.run_id)?;
    let token = zenoh_setup::read_token(&o.token_file)?;
    let dictionary = zenoh_setup::dictionary_path(&o.token_file);
    zenoh_setup::write_private(&dictionary, &format!("{}:{token}\n", zenoh_setup::USER))?;
    let config_text = std::fs::read_to_string(&o.config_file)
        .map_err(|e| GatewayError::Usage(format!("{}: {e}", o.config_file.display())))?;
    let session = zenoh::open(zenoh_setup::router_config(&o.listen, &dictionary)?)
        .wait()
        .map_err(|e| GatewayError::Usage(format!("--listen {}: {e}", o.listen)))?;
    tracing::info!("serving run {} on {}", o.run_id, o.listen);

    let ids_file = {
        let mut name = o.token_file.as_os_str().to_owned();
        name.push(".ids");
        PathBuf::from(name)
    };
    let next_id = Arc::new(AtomicU32::new(
        std::fs::read_to_string(&ids_file)
            .ok()
            .and_then(|t| t.trim().parse().ok())
            .unwrap_or(0)
            .max(o.first_remote_id),
    ));
    let _join = {
        let next_id = next_id.clone();
        session
            .declare_queryable(keys.join())
            .callback(move |query| {
                let request = query
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                match admit(&request, &next_id, &ids_file, &config_text) {
                    Ok(answer) => {
                        let text = serde_json::to_vec(&answer).expect("an answer serialises");
                        let _ = query.reply(query.key_expr().clone(), text).wait();
                    }
                    Err(why) => {
                        tracing::warn!("refused a host's join: {why}");
                        let _ = query.reply_err(why).wait();
                    }
                }
            })
            .wait()
            .map_err(zenoh_error("join queryable"))?
    };
    let latest = Arc::new(Mutex::new(Latest::default()));
    let _latest = {
        let latest = latest.clone();
        let keys = keys.clone();
        session
            .declare_queryable(keys.latest())
            .callback(move |query| {
                let (description, weights) = {
                    let l = latest.lock().expect("not poisoned");
                    (l.description.clone(), l.weights.clone())
                };
                if let Some(d) = description {
                    let _ = query.reply(keys.latest_description(), d).wait();
                }
                if let Some(w) = weights {
                    let _ = query.reply(keys.latest_weights(), w).wait();
                }
            })
            .wait()
            .map_err(zenoh_error("latest queryable"))?
    };

    let (tx, rx) = mpsc::channel::<Incoming>();
    let forward = |key, wrap| zenoh_setup::forward(&session, key, &tx, wrap);
    let _batches = forward(keys.batches(), Incoming::Batch)?;
    let _requests = forward(keys.requests(), Incoming::Request)?;
    let _specs = forward(keys.specs(), Incoming::Spec)?;
    let _actors = zenoh_setup::watch(&session, keys.actors(), &tx, |key, up| {
        Keys::actor_id(key).map(|id| {
            if up {
                Incoming::ActorUp(id)
            } else {
                Incoming::ActorDown(id)
            }
        })
    })?;
    drop(tx);
    // Last: a host that sees this token (again, after a restart) finds every queryable and
    // subscriber above in place when it asks for the latest weights and repeats its requests.
    let _alive = session
        .liveliness()
        .declare_token(keys.learner())
        .wait()
        .map_err(zenoh_error("liveliness token"))?;

    let quit = AtomicBool::new(false);
    let result = std::thread::scope(|scope| {
        let out = scope.spawn(|| relay_out(o, &session, &keys, &latest, stop, &quit));
        let inward = relay_in(o, rx, &next_id, stop, &quit, &out);
        quit.store(true, Ordering::Relaxed);
        let out = out.join().unwrap_or_else(|_| {
            Err(GatewayError::Transport(
                "the outgoing relay panicked".into(),
            ))
        });
        inward.and(out)
    });
    let _ = session.close().wait();
    protocol::transport::iceoryx::leave_run(&o.run_id);
    result
}

/// Checks a host's join request and gives it the next block of actor ids.
fn admit(
    request: &[u8],
    next_id: &AtomicU32,
    ids_file: &std::path::Path,
    config: &str,
) -> std::result::Result<JoinAnswer, String> {
    let r: JoinRequest =
        serde_json::from_slice(request).map_err(|e| format!("a malformed join request: {e}"))?;
    if r.protocol_version != PROTOCOL_VERSION {
        return Err(format!(
            "the joining host speaks protocol version {}, this run {PROTOCOL_VERSION}",
            r.protocol_version
        ));
    }
    if r.byte_order_mark != BYTE_ORDER_MARK {
        return Err("the joining host has another byte order than the learner's".into());
    }
    if r.actors == 0 || r.actors > 4096 {
        return Err(format!("{} actors: expected 1 to 4096", r.actors));
    }
    let first = next_id.fetch_add(r.actors, Ordering::SeqCst);
    let _ = std::fs::write(ids_file, format!("{}\n", first + r.actors));
    tracing::info!("a host joined: actors {first}..{}", first + r.actors);
    Ok(JoinAnswer {
        first_actor_id: first,
        config: config.to_string(),
    })
}

/// The learner's weights, descriptions and answers out to Zenoh, until `stop` or `quit`.
fn relay_out(
    o: &ServeOptions,
    session: &zenoh::Session,
    keys: &Keys,
    latest: &Mutex<Latest>,
    stop: &AtomicBool,
    quit: &AtomicBool,
) -> Result<()> {
    let services = open_services(&o.run_id, "gateway_out", o.limits).map_err(transport("open"))?;
    let weights = services
        .weights
        .subscriber_builder()
        .create()
        .map_err(transport("weights subscriber"))?;
    let description = services
        .description
        .subscriber_builder()
        .create()
        .map_err(transport("description subscriber"))?;
    let answers = services
        .work_answers
        .subscriber_builder()
        .create()
        .map_err(transport("answer subscriber"))?;
    let wake = services
        .wake_actors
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
    let z_weights = publisher(keys.weights(), Priority::Data)?;
    let z_description = publisher(keys.description(), Priority::InteractiveHigh)?;
    let z_answers = publisher(keys.answers(), Priority::InteractiveHigh)?;
    while !stop.load(Ordering::Relaxed) && !quit.load(Ordering::Relaxed) {
        let _ = wake.timed_wait(|_| {}, TICK);
        while let Some(s) = description.receive().map_err(transport("receive"))? {
            let bytes = wire::with_payload(s.user_header(), s.payload());
            latest.lock().expect("not poisoned").description = Some(bytes.clone());
            z_description
                .put(bytes)
                .wait()
                .map_err(zenoh_error("put"))?;
        }
        while let Some(s) = weights.receive().map_err(transport("receive"))? {
            let bytes = wire::with_payload(s.user_header(), bytemuck::cast_slice(s.payload()));
            latest.lock().expect("not poisoned").weights = Some(bytes.clone());
            z_weights.put(bytes).wait().map_err(zenoh_error("put"))?;
        }
        while let Some(s) = answers.receive().map_err(transport("receive"))? {
            z_answers
                .put(wire::bytes_of(&*s).to_vec())
                .wait()
                .map_err(zenoh_error("put"))?;
        }
    }
    Ok(())
}

/// The remote hosts' batches, requests and announcements into the learner's services.
fn relay_in(
    o: &ServeOptions,
    rx: mpsc::Receiver<Incoming>,
    next_id: &AtomicU32,
    stop: &AtomicBool,
    quit: &AtomicBool,
    out: &std::thread::ScopedJoinHandle<'_, Result<()>>,
) -> Result<()> {
    let services = open_services(&o.run_id, "gateway_in", o.limits).map_err(transport("open"))?;
    let timeout = o.limits.backpressure_timeout;
    let batches = services
        .trajectories
        .publisher_builder()
        .initial_max_slice_len(o.limits.initial_batch_words)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .set_backpressure_handler(move |info: &BackpressureInfo| {
            if info.elapsed_time > timeout {
                BackpressureAction::DiscardDataAndFail
            } else {
                BackpressureAction::Retry
            }
        })
        .create()
        .map_err(transport("batch publisher"))?;
    let requests = services
        .work_requests
        .publisher_builder()
        .create()
        .map_err(transport("request publisher"))?;
    let specs = services
        .spec
        .publisher_builder()
        .create()
        .map_err(transport("spec publisher"))?;
    let wake = services
        .wake_learner
        .notifier_builder()
        .create()
        .map_err(transport("notifier"))?;
    let config = run_config(&o.run_id).map_err(transport("config"))?;
    // Stand-ins for the remote actors, by id.
    let mut proxies: HashMap<u32, Node<ipc::Service>> = HashMap::new();
    let stand_in = |id: u32, proxies: &mut HashMap<u32, Node<ipc::Service>>| -> Result<()> {
        if proxies.contains_key(&id) {
            return Ok(());
        }
        let name = NodeName::new(&format!("actor_{id}")).map_err(transport("node name"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(transport("stand-in node"))?;
        tracing::info!("remote actor {id} is up");
        proxies.insert(id, node);
        Ok(())
    };
    while !stop.load(Ordering::Relaxed) && !quit.load(Ordering::Relaxed) {
        if out.is_finished() {
            break;
        }
        specs
            .update_connections()
            .map_err(transport("update connections"))?;
        let message = match rx.recv_timeout(TICK) {
            Ok(m) => m,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        // Only ids handed out to joined hosts speak for remote actors: a host cannot pose as
        // a local actor (or one of another host's that is not yet assigned).
        let remote = |id: u32| {
            if id >= o.first_remote_id && id < next_id.load(Ordering::SeqCst) {
                Ok(id)
            } else {
                Err(format!("actor id {id} was not given to any host"))
            }
        };
        let delivered = match message {
            Incoming::Batch(bytes) => match wire::batch(&bytes) {
                Ok((header, _)) if remote(header.actor_id).is_err() => {
                    remote(header.actor_id).map(|_| ())
                }
                Ok((header, words)) => relay_batch(
                    &batches,
                    header,
                    words,
                    wire::payload_of::<BatchHeader>(&bytes),
                ),
                Err(why) => Err(why),
            },
            Incoming::Request(bytes) => wire::message::<WorkRequestMessage>(&bytes, "work request")
                .and_then(|m| remote(m.actor_id).map(|_| m))
                .and_then(|m| {
                    requests
                        .send_copy(m)
                        .map(|_| ())
                        .map_err(|e| format!("{e:?}"))
                }),
            Incoming::Spec(bytes) => {
                match wire::message::<SpecMessage>(&bytes, "announcement")
                    .and_then(|m| remote(m.actor_id).map(|_| m))
                {
                    Ok(m) => {
                        // The stand-in first: the learner must not find the actor gone
                        // between its announcement and its liveliness token.
                        stand_in(m.actor_id, &mut proxies)?;
                        specs.send_copy(m).map(|_| ()).map_err(|e| format!("{e:?}"))
                    }
                    Err(why) => Err(why),
                }
            }
            Incoming::ActorUp(id) => match remote(id) {
                Ok(id) => {
                    stand_in(id, &mut proxies)?;
                    continue;
                }
                Err(why) => Err(why),
            },
            Incoming::ActorDown(id) => {
                if proxies.remove(&id).is_some() {
                    tracing::info!("remote actor {id} is gone");
                }
                continue;
            }
        };
        match delivered {
            Ok(()) => {
                let _ = wake.notify();
            }
            Err(why) => tracing::warn!("dropped a message from another host: {why}"),
        }
    }
    Ok(())
}

/// One batch into shared memory, its words as they came.
fn relay_batch(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, [u64], BatchHeader>,
    header: BatchHeader,
    words: usize,
    bytes: &[u8],
) -> std::result::Result<(), String> {
    let sample = publisher
        .loan_slice_uninit(words.max(1))
        .map_err(|e| format!("loan: {e:?}"))?;
    let mut sample = sample.write_from_fn(|i| {
        bytes
            .get(i * 8..i * 8 + 8)
            .map_or(0, |w| u64::from_ne_bytes(w.try_into().expect("8 bytes")))
    });
    *sample.user_header_mut() = header;
    sample
        .send()
        .map(|_| ())
        .map_err(|e| format!("send: {e:?}"))
}

/// How long [`serve`]'s caller should give it to leave: its relays look at the stop flag
/// every [`TICK`].
pub const STOP_TIME: Duration = Duration::from_secs(2);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_join_is_refused_for_another_protocol_byte_order_or_size_and_ids_are_never_reused() {
        let dir = std::env::temp_dir().join(format!("cops-admit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ids = dir.join("token.ids");
        let next = AtomicU32::new(2);
        let ask = |version: u32, mark: u32, actors: u32| {
            let r = JoinRequest {
                protocol_version: version,
                byte_order_mark: mark,
                actors,
            };
            admit(&serde_json::to_vec(&r).unwrap(), &next, &ids, "config")
        };
        let e = ask(PROTOCOL_VERSION + 1, BYTE_ORDER_MARK, 1).unwrap_err();
        assert!(e.contains("protocol version"), "{e}");
        let e = ask(PROTOCOL_VERSION, BYTE_ORDER_MARK.swap_bytes(), 1).unwrap_err();
        assert!(e.contains("byte order"), "{e}");
        assert!(ask(PROTOCOL_VERSION, BYTE_ORDER_MARK, 0).is_err());
        assert!(
            admit(b"{not json", &next, &ids, "c")
                .unwrap_err()
                .contains("malformed")
        );
        let a = ask(PROTOCOL_VERSION, BYTE_ORDER_MARK, 3).unwrap();
        let b = ask(PROTOCOL_VERSION, BYTE_ORDER_MARK, 2).unwrap();
        assert_eq!((a.first_actor_id, b.first_actor_id), (2, 5));
        assert_eq!(a.config, "config");
        // A restarted gateway starts from the file.
        assert_eq!(std::fs::read_to_string(&ids).unwrap().trim(), "7");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
