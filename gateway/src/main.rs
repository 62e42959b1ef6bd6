//! `gateway`: relays a run between hosts. The launcher starts it (`launcher --listen`,
//! `launcher join`); by hand:
//!
//! ```text
//! gateway serve --run-id R --listen tcp/0.0.0.0:7447 --token-file DIR/token --config DIR/config.toml
//! gateway join --run-id R --connect tcp/HOST:7447 --token-file FILE --actors 8 --config-out FILE
//! ```
//!
//! Exit codes: 0 stopped by SIGTERM or SIGINT, 2 bad input, 1 anything else (among it: the
//! other host refused this one, or is gone).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use gateway::GatewayError;
use protocol::transport::iceoryx::Limits;
use tracing_subscriber::Layer;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

#[derive(Parser)]
#[command(
    name = "gateway",
    version,
    about = "Relays a COPS run between hosts through Zenoh."
)]
enum Cli {
    /// Beside the learner: accept other hosts' actors into run --run-id.
    Serve {
        #[arg(long, value_name = "ID")]
        run_id: String,
        /// Where to listen, e.g. tcp/0.0.0.0:7447.
        #[arg(long, value_name = "ENDPOINT")]
        listen: String,
        /// The run token's file (its first line); hosts that do not present it are refused.
        #[arg(long, value_name = "FILE")]
        token_file: PathBuf,
        /// The run's config.toml, handed to every host that joins.
        #[arg(long, value_name = "FILE")]
        config: PathBuf,
        /// Remote actor ids start here (above the local actors').
        #[arg(long, value_name = "N", default_value_t = 0)]
        first_remote_id: u32,
    },
    /// On another host: relay run --run-id to this host's actors.
    Join {
        #[arg(long, value_name = "ID")]
        run_id: String,
        /// The learner's gateway, e.g. tcp/10.0.0.1:7447.
        #[arg(long, value_name = "ENDPOINT")]
        connect: String,
        /// The run token's file [default: the token in $COPS_RUN_TOKEN].
        #[arg(long, value_name = "FILE")]
        token_file: Option<PathBuf>,
        /// Actor ids to ask for.
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=4096))]
        actors: u32,
        /// Where to write the run's config.toml for the local actors.
        #[arg(long, value_name = "FILE")]
        config_out: PathBuf,
        /// The iceoryx2 run id on this host [default: --run-id]; only for two "hosts" that
        /// share one machine's shared memory.
        #[arg(long, value_name = "ID")]
        local_id: Option<String>,
    },
}

/// The token from `--token-file`, or from `$COPS_RUN_TOKEN`.
fn token(file: Option<&PathBuf>) -> gateway::Result<String> {
    match file {
        Some(f) => Ok(gateway::zenoh_setup::read_token(f)?),
        None => std::env::var("COPS_RUN_TOKEN")
            .ok()
            .map(|t| t.trim().to_string())
            .filter(|t| !t.is_empty())
            .ok_or_else(|| {
                GatewayError::Usage(
                    "no run token: give --token-file FILE or set COPS_RUN_TOKEN".into(),
                )
            }),
    }
}

fn run(cli: Cli) -> gateway::Result<()> {
    let stop = protocol::cli::stop_flag();
    match cli {
        Cli::Serve {
            run_id,
            listen,
            token_file,
            config,
            first_remote_id,
        } => gateway::serve::serve(
            &gateway::serve::ServeOptions {
                run_id,
                listen,
                token_file,
                config_file: config,
                first_remote_id,
                limits: Limits::default(),
            },
            stop,
        ),
        Cli::Join {
            run_id,
            connect,
            token_file,
            actors,
            config_out,
            local_id,
        } => {
            let options = gateway::join::JoinOptions {
                local_id: local_id.unwrap_or_else(|| run_id.clone()),
                run_id,
                connect,
                token: token(token_file.as_ref())?,
                actors,
                config_out,
                limits: Limits::default(),
            };
            gateway::join::join(&options, stop, |first| {
                protocol::say!("{{\"first_actor_id\":{first}}}");
            })
        }
    }
}

fn main() -> ExitCode {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,gateway=info"));
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
                .with_filter(filter),
        )
        .with(gateway::zenoh_setup::RefusalLine.with_filter(gateway::zenoh_setup::refusal_filter()))
        .init();
    protocol::transport::iceoryx::quiet_logs();
    protocol::cli::stop_on_signals();
    let cli: Cli = match protocol::cli::parse_args() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            protocol::tell!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
