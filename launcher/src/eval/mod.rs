//! `launcher eval RUN_DIR`: the newest checkpoint's policy (or, in a sweep's finished run,
//! its kept `policy.safetensors`), evaluated on fresh episodes (seeds the training never
//! used): mean +- standard error of the returns. The policy is the stochastic one that was
//! trained, or with `--greedy` its most probable action. For the evolution strategies the
//! policy is the distribution's mean.
//!
//! A built-in env is stepped in this process; an env only its own actor can step (a
//! `custom:` one, or any run given `--actor-cmd`) through actor processes ([`actors`]),
//! with the same episodes, output and CSV.

pub mod actors;

use std::path::{Path, PathBuf};

use actor::rollout::{ActionChoice, MeanStderr, run_network_episodes};
use learner::checkpoint::{CheckpointDir, read_policy, write_policy};
use protocol::Network;
use serde::Serialize;

use crate::config::{ConfigError, RunConfig};

/// The final policy a finished sweep run keeps in its results folder.
pub const POLICY_FILE: &str = "policy.safetensors";

/// Evaluation episodes draw from `(seed, EVAL_STREAM, i)`: not any stream a run uses.
const EVAL_STREAM: u64 = 0x6576_616c;

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub run: PathBuf,
    pub checkpoint: PathBuf,
    pub iteration: u64,
    pub env: String,
    pub episodes: usize,
    pub greedy: bool,
    pub return_mean: f64,
    pub return_stderr: f64,
    pub disc_return_mean: f64,
    pub disc_return_stderr: f64,
    pub ep_len_mean: f64,
    /// The share of episodes that reached a terminal state before the horizon (on Pocman a
    /// death or a cleared level; the rest were cut at the horizon).
    pub terminated_share: f64,
}

/// One CSV line per report, after a header: what `launcher eval --csv` writes.
pub fn csv(reports: &[EvalReport]) -> String {
    let mut out = String::from(
        "run,env,iteration,episodes,greedy,return_mean,return_stderr,disc_return_mean,disc_return_stderr,ep_len_mean,terminated_share\n",
    );
    for r in reports {
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            crate::report::field(&r.run.display().to_string()),
            crate::report::field(&r.env),
            r.iteration,
            r.episodes,
            u8::from(r.greedy),
            r.return_mean,
            r.return_stderr,
            r.disc_return_mean,
            r.disc_return_stderr,
            r.ep_len_mean,
            r.terminated_share,
        ));
    }
    out
}

/// A run directory's resolved config.
pub fn run_config(run_dir: &Path) -> Result<RunConfig, ConfigError> {
    let path = run_dir.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| ConfigError(format!("{}: {e}", path.display())))?;
    toml::from_str(&text)
        .map_err(|e| ConfigError(format!("{}: {}", path.display(), e.message().trim())))
}

/// Where an evaluation's episodes run.
#[derive(Clone, Debug, Default)]
pub struct Runner {
    /// The actor command to step the env with; `None`: the run's own (`launch.toml`) for a
    /// `custom:` env, this process for a built-in one.
    pub actor_cmd: Option<PathBuf>,
    /// Actor processes when actors run the episodes [default: the cores].
    pub actors: Option<usize>,
}

/// A run's policy: its parameters, the file and iteration they come from, and the spec hash
/// they were trained with (a checkpoint knows it; a kept policy file does not).
pub struct Policy {
    pub params: Vec<f64>,
    pub path: PathBuf,
    pub iteration: u64,
    pub spec_hash: Option<u64>,
}

/// Evaluates the newest checkpoint of `run_dir` on `episodes` episodes seeded by `seed`,
/// its actions chosen by `choice`, where `runner` says.
pub fn evaluate(
    run_dir: &Path,
    episodes: usize,
    seed: u64,
    choice: ActionChoice,
    runner: &Runner,
    stop: &'static std::sync::atomic::AtomicBool,
) -> crate::Result<EvalReport> {
    let config = run_config(run_dir)?;
    // Episode i draws from streams below this derived seed, never a training stream.
    let seed = protocol::Draw::coins(&mut protocol::stream_rng(seed, &[EVAL_STREAM]));
    let actor_cmd = runner.actor_cmd.clone().or_else(|| {
        config
            .env
            .id
            .starts_with("custom:")
            .then(|| crate::launch::recorded_actor_cmd(run_dir))
            .flatten()
    });
    let (results, checkpoint, iteration) = match actor_cmd {
        Some(cmd) => {
            crate::launch::check_actor_cmd(&cmd)?;
            let actors = runner.actors.unwrap_or_else(|| {
                std::thread::available_parallelism().map_or(2, std::num::NonZero::get)
            });
            let got = actors::run_episodes(
                &config,
                &run_dir.join("config.toml"),
                &cmd,
                actors,
                episodes,
                seed,
                choice == ActionChoice::Greedy,
                stop,
                |network| load_policy(run_dir, &config, network),
            )?;
            let results = got
                .outcomes
                .iter()
                .map(|o| actor::rollout::Episode {
                    undiscounted_return: o.undiscounted_return,
                    discounted_return: o.discounted_return,
                    length: o.length,
                    terminated: o.terminated,
                })
                .collect::<Vec<_>>();
            (results, got.checkpoint, got.iteration)
        }
        None => {
            if config.env.id.starts_with("custom:") {
                crate::fail!(
                    "env `{}` is served by its own actor and {} names none: give --actor-cmd PATH",
                    config.env.id,
                    run_dir.join("launch.toml").display()
                );
            }
            let (env, network, policy) = policy_of(run_dir, &config)?;
            let results =
                run_network_episodes(&env, &network, &policy.params, episodes, seed, choice);
            (results, policy.path, policy.iteration)
        }
    };
    let returns = MeanStderr::of(results.iter().map(|e| e.undiscounted_return));
    let disc = MeanStderr::of(results.iter().map(|e| e.discounted_return));
    Ok(EvalReport {
        run: run_dir.to_path_buf(),
        checkpoint,
        iteration,
        env: config.env.id.clone(),
        episodes,
        greedy: choice == ActionChoice::Greedy,
        return_mean: returns.mean,
        return_stderr: returns.stderr,
        disc_return_mean: disc.mean,
        disc_return_stderr: disc.stderr,
        ep_len_mean: results.iter().map(|e| f64::from(e.length)).sum::<f64>()
            / results.len().max(1) as f64,
        terminated_share: results.iter().filter(|e| e.terminated).count() as f64
            / results.len().max(1) as f64,
    })
}

/// The env, network and policy of `run_dir`'s newest checkpoint (a built-in env).
pub fn policy_of(
    run_dir: &Path,
    config: &RunConfig,
) -> crate::Result<(actor::AnyEnv, Network, Policy)> {
    if config.env.id.starts_with("custom:") {
        crate::fail!(
            "env `{}` is served by its own actor; this runs the built-in environments only",
            config.env.id
        );
    }
    let env = actor::make_env(&config.env)?;
    let spec = actor::Env::spec(&env).clone();
    let network = Network::new(&config.network, spec.input_dim, spec.n_actions)?;
    let policy = load_policy(run_dir, config, &network)?;
    Ok((env, network, policy))
}

/// The network and policy of `run_dir`'s newest checkpoint for an env the caller holds (a
/// user's own, trained with [`crate::run::train_env_in_process`]): evaluate it with
/// [`actor::rollout::run_network_episodes`].
pub fn policy_for(run_dir: &Path, spec: &protocol::EnvSpec) -> crate::Result<(Network, Policy)> {
    let config = run_config(run_dir)?;
    let network = Network::new(&config.network, spec.input_dim, spec.n_actions)?;
    let policy = load_policy(run_dir, &config, &network)?;
    Ok((network, policy))
}

/// The parameters of `run_dir`'s newest checkpoint, or of its kept policy file, for
/// `network`.
fn load_policy(run_dir: &Path, config: &RunConfig, network: &Network) -> crate::Result<Policy> {
    let dir = CheckpointDir::new(run_dir, config.checkpoint.keep);
    let kept = run_dir.join(POLICY_FILE);
    let (params, path, iteration, spec_hash) = match dir.latest()? {
        Some(saved) => (
            saved.learner.params,
            saved.path,
            saved.learner.iteration,
            Some(saved.spec_hash),
        ),
        // A finished sweep run keeps no checkpoints, only its final policy.
        None if kept.exists() => {
            let (params, iteration) = read_policy(&kept)?;
            (params, kept, iteration, None)
        }
        None => crate::fail!(
            "no checkpoint in {} and no {POLICY_FILE} in {}",
            dir.path().display(),
            run_dir.display()
        ),
    };
    crate::ensure!(
        params.len() == network.n_params(),
        "{}: {} parameters, the config's network has {}",
        path.display(),
        params.len(),
        network.n_params()
    );
    Ok(Policy {
        params,
        path,
        iteration,
        spec_hash,
    })
}

/// Writes the parameters of `run_dir`'s newest checkpoint to `path` as a policy file
/// ([`write_policy`]), named after the run's env, algorithm and network. A user's own env
/// (`custom:`) has no built-in simulator to evaluate the policy on: false, nothing written.
pub fn save_policy(run_dir: &Path, path: &Path) -> crate::Result<bool> {
    let config = run_config(run_dir)?;
    if config.env.id.starts_with("custom:") {
        return Ok(false);
    }
    let (_, network, policy) = policy_of(run_dir, &config)?;
    write_policy(
        path,
        &policy.params,
        policy.iteration,
        network.blocks(),
        &[
            ("env", config.env.id.clone()),
            ("algo", config.algorithm.algo.name().to_string()),
            ("network", format!("{:?}", config.network)),
        ],
    )?;
    Ok(true)
}
