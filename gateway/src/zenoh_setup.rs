//! The Zenoh side of a gateway: the run's key expressions, the run token and its files, the
//! two sessions (a router that listens beside the learner, a client on every other host),
//! and the one line a host without the token leaves on the serving side.

use std::net::ToSocketAddrs;
use std::path::{Path, PathBuf};
use std::time::Duration;

use zenoh::Wait;

use crate::{GatewayError, Result};

/// The Zenoh user every host of a run presents; the token is its password.
pub const USER: &str = "cops";

/// The key expressions of run `run`: `cops/<run>/<service>`.
#[derive(Clone, Debug)]
pub struct Keys {
    run: String,
}

impl Keys {
    /// The keys of run `run`; a run id must be a plain word (letters, digits, `_`, `-`),
    /// which both iceoryx2 file names and Zenoh keys accept.
    pub fn new(run: &str) -> Result<Self> {
        let plain = !run.is_empty()
            && run
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !plain {
            return Err(GatewayError::Usage(format!(
                "--run-id `{run}`: expected letters, digits, `_` or `-`"
            )));
        }
        Ok(Self { run: run.into() })
    }

    fn key(&self, service: &str) -> String {
        format!("cops/{}/{service}", self.run)
    }

    pub fn weights(&self) -> String {
        self.key("weights")
    }
    pub fn description(&self) -> String {
        self.key("description")
    }
    pub fn answers(&self) -> String {
        self.key("answers")
    }
    pub fn requests(&self) -> String {
        self.key("requests")
    }
    pub fn specs(&self) -> String {
        self.key("specs")
    }
    pub fn batches(&self) -> String {
        self.key("batches")
    }
    /// Queryable: a host asks to join and gets its actor ids and the run's config.
    pub fn join(&self) -> String {
        self.key("join")
    }
    /// Queryable: the newest run description and weights, for a host that just joined
    /// (a reply's key must lie within the query's, so each has its own below this one).
    pub fn latest(&self) -> String {
        self.key("latest/*")
    }
    pub fn latest_description(&self) -> String {
        self.key("latest/description")
    }
    pub fn latest_weights(&self) -> String {
        self.key("latest/weights")
    }
    /// Liveliness token of the serving gateway (the learner's host).
    pub fn learner(&self) -> String {
        self.key("learner")
    }
    /// Liveliness token of remote actor `id`.
    pub fn actor(&self, id: u32) -> String {
        self.key(&format!("actors/{id}"))
    }
    /// Every remote actor's liveliness token.
    pub fn actors(&self) -> String {
        self.key("actors/*")
    }
    /// The actor id in a key of [`Keys::actors`].
    pub fn actor_id(key: &str) -> Option<u32> {
        key.rsplit('/').next()?.parse().ok()
    }
}

pub use protocol::token::{new_token, read_token, write_private};

/// Settings both kinds of session share: no multicast or gossip discovery (a run's hosts
/// are named, not found), no admin space.
fn common() -> &'static str {
    r#"scouting: { multicast: { enabled: false }, gossip: { enabled: false } },
       adminspace: { enabled: false },
       timestamping: { enabled: false }"#
}

fn json(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// The serving side: a router listening on `endpoint`, accepting only hosts that present a
/// password in `dictionary` (the file [`serve`](crate::serve) writes beside the token).
pub fn router_config(endpoint: &str, dictionary: &Path) -> Result<zenoh::Config> {
    check_endpoint(endpoint, "--listen")?;
    let text = format!(
        r#"{{ mode: "router",
              listen: {{ endpoints: [{}] }},
              transport: {{ auth: {{ usrpwd: {{ dictionary_file: {} }} }} }},
              {} }}"#,
        json(endpoint),
        json(&dictionary.display().to_string()),
        common()
    );
    zenoh::Config::from_json5(&text)
        .map_err(|e| GatewayError::Usage(format!("--listen {endpoint}: {e}")))
}

/// A joining host: a client of the router at `endpoint`, presenting `token`.
pub fn client_config(endpoint: &str, token: &str) -> Result<zenoh::Config> {
    check_endpoint(endpoint, "--connect")?;
    let text = format!(
        r#"{{ mode: "client",
              connect: {{ endpoints: [{}] }},
              transport: {{ auth: {{ usrpwd: {{ user: {}, password: {} }} }} }},
              {} }}"#,
        json(endpoint),
        json(USER),
        json(token),
        common()
    );
    zenoh::Config::from_json5(&text)
        .map_err(|e| GatewayError::Usage(format!("--connect {endpoint}: {e}")))
}

/// Only TCP is built in: `tcp/HOST:PORT`.
fn check_endpoint(endpoint: &str, flag: &str) -> Result<()> {
    protocol::cli::check_tcp_endpoint(flag, endpoint).map_err(GatewayError::Usage)
}

/// How long a joining host waits for the learner's gateway to listen (both may be started
/// at once).
pub const CONNECT_PATIENCE: Duration = Duration::from_secs(20);

/// Opens the client session, telling apart a host that is not there from one that refused
/// this one: a plain TCP connection is tried first (for up to [`CONNECT_PATIENCE`]).
pub fn open_client(endpoint: &str, token: &str) -> Result<zenoh::Session> {
    use zenoh::Wait;
    let config = client_config(endpoint, token)?;
    let address = &endpoint["tcp/".len()..];
    let deadline = std::time::Instant::now() + CONNECT_PATIENCE;
    loop {
        let reachable = address
            .to_socket_addrs()
            .map_err(|e| GatewayError::Refused(format!("--connect {endpoint}: {e}")))?
            .any(|a| std::net::TcpStream::connect_timeout(&a, Duration::from_secs(5)).is_ok());
        if reachable {
            break;
        }
        if std::time::Instant::now() >= deadline {
            return Err(GatewayError::Refused(format!(
                "nothing listens at {endpoint} (is the learner's launcher running with --listen?)"
            )));
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    zenoh::open(config).wait().map_err(|_| {
        GatewayError::Refused(format!(
            "the host at {endpoint} refused this one: the run token does not match"
        ))
    })
}

/// Where [`serve`](crate::serve) keeps the password dictionary of the token in `token_file`.
pub fn dictionary_path(token_file: &Path) -> PathBuf {
    let mut name = token_file.as_os_str().to_owned();
    name.push(".users");
    PathBuf::from(name)
}

/// A tracing layer that turns Zenoh's record of a refused handshake (a host without the
/// run's token) into one line on stderr. Zenoh logs it at debug level, with the rest of
/// its chatter; this layer sees only that target.
pub struct RefusalLine;

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for RefusalLine {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        struct Message(String);
        impl tracing::field::Visit for Message {
            fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
                if field.name() == "message" {
                    self.0 = format!("{value:?}");
                }
            }
        }
        let mut message = Message(String::new());
        event.record(&mut message);
        if message.0.contains("UsrPwd") {
            protocol::tell!(
                "gateway: refused a host: it did not present this run's token ({})",
                message.0.trim_end_matches('.')
            );
        }
    }
}

/// The filter [`RefusalLine`] goes with: Zenoh's handshake on the accepting side.
pub fn refusal_filter() -> tracing_subscriber::filter::Targets {
    tracing_subscriber::filter::Targets::new().with_target(
        "zenoh_transport::unicast::establishment::accept",
        tracing::Level::DEBUG,
    )
}

/// A subscriber on `key` that hands every payload, wrapped by `wrap`, to `tx` (the relay's
/// one queue: Zenoh's callbacks run on its own threads).
pub fn forward<T: Send + 'static>(
    session: &zenoh::Session,
    key: String,
    tx: &std::sync::mpsc::Sender<T>,
    wrap: fn(Vec<u8>) -> T,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let tx = tx.clone();
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let _ = tx.send(wrap(sample.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(crate::zenoh_error("subscriber"))
}

/// A liveliness subscriber on `key` (tokens already up included) that hands `tx` what
/// `event` makes of each token's appearance (`true`) or disappearance, by its key.
pub fn watch<T: Send + 'static>(
    session: &zenoh::Session,
    key: String,
    tx: &std::sync::mpsc::Sender<T>,
    event: impl Fn(&str, bool) -> Option<T> + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let tx = tx.clone();
    session
        .liveliness()
        .declare_subscriber(key)
        .history(true)
        .callback(move |sample| {
            let up = sample.kind() == zenoh::sample::SampleKind::Put;
            if let Some(e) = event(sample.key_expr().as_str(), up) {
                let _ = tx.send(e);
            }
        })
        .wait()
        .map_err(crate::zenoh_error("liveliness subscriber"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_and_endpoints_are_checked() {
        assert!(Keys::new("123abc_x-1").is_ok());
        for bad in ["", "a/b", "a*", "r un", "x$"] {
            let e = Keys::new(bad).unwrap_err().to_string();
            assert!(e.starts_with("--run-id"), "{e}");
        }
        let keys = Keys::new("r1").unwrap();
        assert_eq!(keys.actor(12), "cops/r1/actors/12");
        assert_eq!(Keys::actor_id(&keys.actor(12)), Some(12));
        for bad in [
            "0.0.0.0:7447",
            "udp/1.2.3.4:7",
            "tcp/host",
            "tcp/:7447",
            "tcp/h:x",
        ] {
            let e = router_config(bad, Path::new("/nonexistent")).unwrap_err();
            assert!(e.to_string().contains("expected tcp/HOST:PORT"), "{e}");
        }
        assert!(client_config("tcp/127.0.0.1:7447", "abc").is_ok());
    }
}
