//! `actor`: serve a run (`actor --run-id R --actor-id N --env ID`), inspect an environment,
//! or roll out a baseline policy in it.
//!
//! Exit codes: 0 success (the learner said the run is over), 2 bad input (an unknown env id,
//! a bad option or flag), 130 stopped by SIGINT or SIGTERM, 1 anything else (among it: the
//! learner refused or aborted the run, or vanished). Every exit removes what the actor put
//! into shared memory.

use std::process::ExitCode;

use actor::rollout::{BaselinePolicy, RolloutReport};
use actor::{AnyEnv, Env, EnvConfig, make_env};
use clap::{Parser, Subcommand};
use serde::Serialize;

#[derive(Parser)]
#[command(
    name = "actor",
    version,
    about = "Steps the COPS environments.",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    serve: ServeArgs,
}

/// Without a subcommand: serve run `--run-id` as actor `--actor-id`.
#[derive(clap::Args)]
struct ServeArgs {
    /// The run to serve (its learner and actors find each other by it).
    #[arg(long, value_name = "ID")]
    run_id: Option<String>,
    /// This actor's id, unique within the run (a restarted actor keeps its id).
    #[arg(long, value_name = "N", default_value_t = 0)]
    actor_id: u32,
    /// Environment id (one of `--env` and `--config` is needed): fvrs-5-5-full, fvrs-5-5-noise, fvrs-5-7-full, fvrs-5-7-noise, fvrs-7-8-full, fvrs-7-8-noise, rocksample-4-4, rocksample-5-5, rocksample-5-7, rocksample-7-8, rocksample-11-11, pocman.
    #[arg(long, value_name = "ID")]
    env: Option<String>,
    /// A run config whose `[env]` section describes the environment.
    #[arg(long, value_name = "FILE")]
    config: Option<std::path::PathBuf>,
    /// Sets an environment option (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    options: Vec<String>,
    /// Seconds to wait for the learner's description of the run before giving up.
    #[arg(long, default_value_t = 600)]
    learner_wait_s: u64,
}

#[derive(clap::Args)]
struct EnvArgs {
    /// Environment id: fvrs-5-5-full, fvrs-5-5-noise, fvrs-5-7-full, fvrs-5-7-noise, fvrs-7-8-full, fvrs-7-8-noise, rocksample-4-4, rocksample-5-5, rocksample-5-7, rocksample-7-8, rocksample-11-11, pocman.
    #[arg(long, value_name = "ID")]
    env: String,
    /// Sets an environment option, e.g. `--set smell=manhattan` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    options: Vec<String>,
}

#[derive(Subcommand)]
enum Command {
    /// Prints the environment's spec: input_dim, n_actions, discount, horizon, reward_scale,
    /// and the options that differ from their defaults.
    #[command(after_help = format!("Environment ids: {}", actor::ENV_IDS.join(", ")))]
    Info {
        #[command(flatten)]
        env: EnvArgs,
        /// Prints one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Runs a baseline policy and prints the mean and standard error of the return, the
    /// discounted return and the episode length, and the fraction of episodes terminated.
    Rollout {
        #[command(flatten)]
        env: EnvArgs,
        #[arg(long, value_enum)]
        policy: BaselinePolicy,
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        episodes: u64,
        #[arg(long)]
        seed: u64,
        /// Episode cap in steps; defaults to the env's own horizon; 0 means no cap.
        #[arg(long)]
        horizon: Option<u32>,
        /// Prints one JSON object.
        #[arg(long)]
        json: bool,
    },
}

/// An error the user made: reported on one line, exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct UsageError(String);

/// Builds the env from `--env`, `--set` and an optional horizon override.
fn build_env(args: &EnvArgs, horizon: Option<u32>) -> Result<AnyEnv, UsageError> {
    let as_config =
        |table: &toml::Table| -> Result<EnvConfig, toml::de::Error> { table.clone().try_into() };
    let mut table = toml::Table::new();
    table.insert("id".into(), toml::Value::String(args.env.clone()));
    for option in &args.options {
        let (key, value) = option
            .split_once('=')
            .ok_or_else(|| UsageError(format!("--set `{option}`: expected KEY=VALUE")))?;
        let key = key.trim();
        // A value is read as TOML (numbers, booleans), or else taken as a string.
        let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_string()));
        table.insert(key.to_string(), value);
        // Checked one at a time, so that the error names the option at fault.
        as_config(&table).map_err(|e| {
            UsageError(format!(
                "--set `{option}`: env option `{key}`: {}",
                e.message().trim()
            ))
        })?;
    }
    if let Some(h) = horizon {
        table.insert("horizon".into(), toml::Value::Integer(i64::from(h)));
    }
    let config = as_config(&table).map_err(|e| UsageError(e.message().trim().to_string()))?;
    make_env(&config).map_err(|e| UsageError(e.to_string()))
}

/// The env of a run config's `[env]` section, with `--set` options on top.
fn env_from_config(path: &std::path::Path, options: &[String]) -> Result<AnyEnv, UsageError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| UsageError(format!("--config {}: {e}", path.display())))?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| {
        UsageError(format!(
            "--config {}: {}",
            path.display(),
            e.message().trim()
        ))
    })?;
    let env = table
        .get("env")
        .and_then(|v| v.as_table())
        .ok_or_else(|| UsageError(format!("--config {}: no [env] section", path.display())))?;
    let id = env
        .get("id")
        .and_then(|v| v.as_str())
        .ok_or_else(|| UsageError(format!("--config {}: [env] has no id", path.display())))?;
    let mut sets: Vec<String> = env
        .iter()
        .filter(|(k, _)| k.as_str() != "id")
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    sets.extend(options.iter().cloned());
    build_env(
        &EnvArgs {
            env: id.to_string(),
            options: sets,
        },
        None,
    )
}

#[derive(Serialize)]
struct InfoReport<'a> {
    env: &'a str,
    input_dim: usize,
    n_actions: usize,
    discount: f64,
    /// 0 means no cap.
    horizon: u32,
    reward_scale: f64,
    /// The dynamics options that differ from their defaults; empty when none do.
    options: &'a str,
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let Some(command) = cli.command else {
        let a = cli.serve;
        let Some(run_id) = a.run_id else {
            return Err(UsageError(
                "give --run-id ID --env ID to serve a run, or a subcommand (info, rollout)".into(),
            )
            .into());
        };
        let env = match (a.env, &a.config) {
            (Some(env), _) => build_env(
                &EnvArgs {
                    env,
                    options: a.options,
                },
                None,
            )?,
            (None, Some(path)) => env_from_config(path, &a.options)?,
            (None, None) => return Err(UsageError("give --env ID or --config FILE".into()).into()),
        };
        let options = actor::serve::ServeOptions {
            learner_wait: std::time::Duration::from_secs(a.learner_wait_s),
            ..Default::default()
        };
        let report = actor::serve::serve(env, &run_id, a.actor_id, options)?;
        protocol::tell!(
            "actor {} of run {run_id}: {} slots, {} steps",
            a.actor_id,
            report.slots,
            report.steps
        );
        return Ok(());
    };
    match command {
        Command::Info { env, json } => {
            let env = build_env(&env, None)?;
            let spec = env.spec();
            let report = InfoReport {
                env: &spec.id,
                input_dim: spec.input_dim,
                n_actions: spec.n_actions,
                discount: spec.discount,
                horizon: spec.horizon.unwrap_or(0),
                reward_scale: spec.reward_scale,
                options: &spec.options,
            };
            if json {
                protocol::say!("{}", serde_json::to_string(&report)?);
            } else {
                protocol::say!("env           {}", report.env);
                protocol::say!("input_dim     {}", report.input_dim);
                protocol::say!("n_actions     {}", report.n_actions);
                protocol::say!("discount      {}", report.discount);
                protocol::say!("horizon       {}", horizon_text(report.horizon));
                protocol::say!("reward_scale  {}", report.reward_scale);
                let options = if report.options.is_empty() {
                    "defaults"
                } else {
                    report.options
                };
                protocol::say!("options       {options}");
            }
        }
        Command::Rollout {
            env,
            policy,
            episodes,
            seed,
            horizon,
            json,
        } => {
            let env = build_env(&env, horizon)?;
            let episodes = usize::try_from(episodes)?;
            let r = RolloutReport::new(&env, policy, episodes, seed);
            if json {
                protocol::say!("{}", serde_json::to_string(&r)?);
            } else {
                protocol::say!(
                    "env {}  policy {}  episodes {}  seed {}  horizon {}",
                    r.env,
                    r.policy.name(),
                    r.episodes,
                    r.seed,
                    horizon_text(r.horizon)
                );
                protocol::say!(
                    "return             {:.4} +- {:.4}",
                    r.return_mean,
                    r.return_stderr
                );
                protocol::say!(
                    "discounted return  {:.4} +- {:.4}",
                    r.disc_return_mean,
                    r.disc_return_stderr
                );
                protocol::say!(
                    "episode length     {:.4} +- {:.4}",
                    r.length_mean,
                    r.length_stderr
                );
                protocol::say!("terminated         {:.4}", r.terminated_frac);
            }
        }
    }
    Ok(())
}

fn horizon_text(horizon: u32) -> String {
    if horizon == 0 {
        "none".into()
    } else {
        horizon.to_string()
    }
}

fn main() -> ExitCode {
    protocol::transport::iceoryx::quiet_logs();
    let cli: Cli = match protocol::cli::parse_args() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            protocol::tell!("error: {e}");
            if e.is::<UsageError>() {
                ExitCode::from(2)
            } else if matches!(
                e.downcast_ref::<actor::serve::ServeError>(),
                Some(actor::serve::ServeError::Transport(
                    protocol::transport::TransportError::Stopped
                ))
            ) {
                ExitCode::from(130)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
