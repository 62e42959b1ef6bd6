//! `launcher eval` for an env only its own actor can step (a user's `custom:` env, or any
//! run given `--actor-cmd`): the launcher plays the learner of a short-lived run of its own,
//! starts the actor command, and collects evaluation episodes from it with the training
//! run's machinery ([`learner::evaluation::EvalRound`] over the iceoryx2 transport: leases,
//! re-queues, the same batch checks). Episode i is the same whichever actor runs it, and for
//! a built-in env the same as [`super::evaluate`] computes in one process.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use learner::evaluation::{EpisodeOutcome, EvalRound};
use learner::service::{ServiceError, WorkQueue};
use protocol::transport::RunDescription;
use protocol::transport::iceoryx::{IceoryxLearner, Limits, leave_run};
use protocol::{Network, spec_hash};

use super::Policy;
use crate::config::RunConfig;

/// How long the actors may take to announce their env.
const SPEC_WAIT: Duration = Duration::from_secs(120);
/// How often the watcher looks at the actors and the stop flag.
const WATCH: Duration = Duration::from_millis(200);

/// What an evaluation through actors found.
pub struct ActorEpisodes {
    pub outcomes: Vec<EpisodeOutcome>,
    pub checkpoint: PathBuf,
    pub iteration: u64,
}

/// The actors of one evaluation and the logs they write, removed once it succeeds.
struct Team {
    children: Arc<Mutex<Vec<Child>>>,
    logs: PathBuf,
}

impl Team {
    fn start(cmd: &Path, run_id: &str, config: &Path, actors: usize) -> crate::Result<Self> {
        let logs = std::env::temp_dir().join(format!("cops-eval-{run_id}"));
        std::fs::create_dir_all(&logs)?;
        let mut children = Vec::with_capacity(actors);
        for id in 0..actors {
            let log = std::fs::File::create(logs.join(format!("actor-{id}.log")))?;
            let child = crate::processes::die_with_launcher(&mut Command::new(cmd))
                .args(["--run-id", run_id, "--actor-id", &id.to_string()])
                .arg("--config")
                .arg(config)
                .stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log)
                .spawn()
                .map_err(|e| crate::Error::failed(format!("--actor-cmd {}: {e}", cmd.display())))?;
            children.push(child);
        }
        Ok(Self {
            children: Arc::new(Mutex::new(children)),
            logs,
        })
    }

    /// Whether every actor has exited.
    fn all_gone(children: &Mutex<Vec<Child>>) -> bool {
        let mut children = children.lock().expect("the watcher does not panic");
        children
            .iter_mut()
            .all(|c| c.try_wait().ok().flatten().is_some())
    }

    /// Why the actors are gone, in their own words: each one's last line.
    fn last_words(&self) -> String {
        let mut words = Vec::new();
        let n = self.children.lock().map_or(0, |c| c.len());
        for id in 0..n {
            let log = self.logs.join(format!("actor-{id}.log"));
            if let Some(line) = crate::launch::last_line(&log) {
                words.push(format!("actor {id}: {line}"));
            }
        }
        if words.is_empty() {
            format!("they wrote nothing (logs in {})", self.logs.display())
        } else {
            format!("{} (logs in {})", words.join("; "), self.logs.display())
        }
    }

    /// Waits a moment for the actors (told to stop) to leave, then kills the rest.
    fn stop(&self, grace: Duration) {
        let deadline = Instant::now() + grace;
        while !Self::all_gone(&self.children) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        if let Ok(mut children) = self.children.lock() {
            for c in children.iter_mut() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// Runs `episodes` evaluation episodes of the policy `params` (from `checkpoint`) of the
/// run whose config is `config` (written at `config_path`), seeded by `seed`, through
/// `actors` processes of `cmd`. `load` gives the policy once the actors' spec has told the
/// network's shape.
#[allow(clippy::too_many_arguments)]
pub fn run_episodes(
    config: &RunConfig,
    config_path: &Path,
    cmd: &Path,
    actors: usize,
    episodes: usize,
    seed: u64,
    greedy: bool,
    stop: &'static AtomicBool,
    load: impl FnOnce(&Network) -> crate::Result<Policy>,
) -> crate::Result<ActorEpisodes> {
    let run_id = format!("eval{}", crate::processes::new_run_id());
    let mut transport = IceoryxLearner::new(&run_id, Limits::default(), 0)?;
    let team = Team::start(cmd, &run_id, config_path, actors.max(1))?;
    // Set when every actor has exited or a signal came: the collection gives up.
    let give_up = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (children, give_up) = (team.children.clone(), give_up.clone());
        std::thread::spawn(move || {
            while !give_up.load(Ordering::Relaxed) {
                if stop.load(Ordering::Relaxed) || Team::all_gone(&children) {
                    give_up.store(true, Ordering::Relaxed);
                }
                std::thread::sleep(WATCH);
            }
        })
    };
    let outcome = collect(
        config,
        &mut transport,
        &team,
        episodes,
        seed,
        greedy,
        &give_up,
        stop,
        load,
    );
    let reason = match &outcome {
        Ok(_) => "the evaluation is over".to_string(),
        Err(e) => format!("the evaluation stopped: {e}"),
    };
    let _ = transport.close_run(&reason, Duration::from_secs(3));
    give_up.store(true, Ordering::Relaxed);
    let _ = watcher.join();
    team.stop(Duration::from_secs(10));
    drop(transport);
    leave_run(&run_id);
    if outcome.is_ok() {
        let _ = std::fs::remove_dir_all(&team.logs);
    }
    outcome
}

#[allow(clippy::too_many_arguments)]
fn collect(
    config: &RunConfig,
    transport: &mut IceoryxLearner,
    team: &Team,
    episodes: usize,
    seed: u64,
    greedy: bool,
    give_up: &AtomicBool,
    stop: &AtomicBool,
    load: impl FnOnce(&Network) -> crate::Result<Policy>,
) -> crate::Result<ActorEpisodes> {
    let signalled = || stop.load(Ordering::Relaxed);
    let started = Instant::now();
    let (first, spec) = loop {
        if let Some(found) = transport.wait_spec(Duration::from_secs(1))? {
            break found;
        }
        if signalled() {
            return Err(crate::error::Stopped { done: None }.into());
        }
        if give_up.load(Ordering::Relaxed) {
            crate::fail!(
                "the actors exited before announcing their env: {}",
                team.last_words()
            );
        }
        crate::ensure!(
            started.elapsed() < SPEC_WAIT,
            "no actor announced its env within {} s: {}",
            SPEC_WAIT.as_secs(),
            team.last_words()
        );
    };
    crate::ensure!(
        spec.id == config.env.id,
        "the run trained env `{}` but actor {first} runs `{}`",
        config.env.id,
        spec.id
    );
    let network = Network::new(&config.network, spec.input_dim, spec.n_actions)?;
    let Policy {
        params,
        path: checkpoint,
        iteration,
        spec_hash: trained_hash,
    } = load(&network)?;
    let hash = spec_hash(&spec, &network);
    if let Some(trained) = trained_hash {
        crate::ensure!(
            trained == hash,
            "actor {first}'s env `{}` differs from the one the run trained (spec hash {hash:#018x}, the checkpoint's {trained:#018x}): another version of the env, or other options",
            spec.id
        );
    }
    transport.publish_description(
        &RunDescription {
            spec: spec.clone(),
            network: config.network.clone(),
        },
        hash,
    )?;
    let episodes = u32::try_from(episodes.max(1))
        .map_err(|_| crate::Error::failed("--episodes: at most 4294967295"))?;
    let mut queue = WorkQueue::with_lease(Duration::from_secs_f64(config.sampling.slot_lease_s));
    let mut outcomes = Vec::with_capacity(episodes as usize);
    for round in EvalRound::rounds(spec, network, &params, seed, episodes, greedy) {
        match queue.collect_iteration(transport, &round, Duration::from_millis(200), give_up) {
            Ok(batches) => outcomes.extend(round.outcomes(&batches)),
            Err(ServiceError::Stopped { .. }) if signalled() => {
                return Err(crate::error::Stopped { done: None }.into());
            }
            Err(ServiceError::Stopped { .. }) => {
                crate::fail!(
                    "every actor exited during the evaluation: {}",
                    team.last_words()
                )
            }
            Err(e) => return Err(e.into()),
        }
    }
    queue.shutdown(
        transport,
        team.children.lock().map_or(0, |c| c.len()),
        Duration::from_secs(5),
    )?;
    Ok(ActorEpisodes {
        outcomes,
        checkpoint,
        iteration,
    })
}
