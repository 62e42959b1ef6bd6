//! `launcher soak`: a run under faults, against the same run undisturbed.
//!
//! It trains the config once in this process (`--actors 0`), then again as real processes
//! (a learner and N actors) while a chaos thread, driven by the learner's progress and the
//! soak's seed, kills actors with SIGKILL, freezes them with SIGSTOP for a while, and kills
//! the learner, after which the run is resumed from its checkpoint as `launcher --resume`
//! would. At the end the deterministic metrics of both runs must be identical and the run
//! must have left nothing in shared memory. Restarts are not rationed here (the supervisor's
//! rate limit is what `launcher` uses; a soak is about what happens after a death).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use learner::metrics::DETERMINISTIC_COLUMNS;
use protocol::Draw;

use crate::config::RunConfig;
use crate::processes::{ProcessOptions, Report, RestartPolicy, new_run_id, run_processes};
use crate::run::{create_run_dir, train_in_process_until};

/// What a soak does.
#[derive(Clone, Debug)]
pub struct SoakOptions {
    pub config: RunConfig,
    pub actors: usize,
    pub actor_kills: usize,
    pub learner_kills: usize,
    /// SIGSTOP, a pause of 0.5-5 s, SIGCONT, of a random actor.
    pub stops: usize,
    /// Seeds the chaos (which actor, when); the run's own seed is the config's.
    pub seed: u64,
    /// Holds `calm/` and `soak/`, the two run directories.
    pub out: PathBuf,
}

/// What a soak saw.
#[derive(Clone, Debug, PartialEq)]
pub struct SoakReport {
    pub iterations: u64,
    pub actor_kills: usize,
    pub learner_kills: usize,
    pub stops: usize,
    /// Faults asked for that found no process to hit (the run ended first).
    pub missed: usize,
    /// Actor processes the launcher started again, over all the run's segments.
    pub restarts: usize,
    /// The learner's own counters at the end (a resume rolls them back to the checkpoint).
    pub slot_retries: String,
    pub rejected_batches: String,
    /// The first iteration whose deterministic metrics differ, if any.
    pub first_difference: Option<usize>,
    pub rows: usize,
    pub calm_s: f64,
    pub soak_s: f64,
    pub files_left: Vec<PathBuf>,
}

impl SoakReport {
    pub fn passed(&self) -> bool {
        self.first_difference.is_none() && self.files_left.is_empty()
    }

    pub fn summary(&self, options: &SoakOptions) -> String {
        let identical = match self.first_difference {
            None => format!(
                "yes ({} iterations x {} columns)",
                self.rows,
                DETERMINISTIC_COLUMNS.len()
            ),
            Some(row) => format!("NO: first difference at iteration {row}"),
        };
        format!(
            "soak {}, {} actors, {} iterations, chaos seed {}\n\
             \x20 faults: {} actor kills (of {} asked), {} learner kills (of {}), {} stops (of {}), {} missed\n\
             \x20 actor restarts {}, slots re-run {}, batches rejected {} (the learner's counts since its last resume's checkpoint)\n\
             \x20 deterministic metrics identical to the undisturbed run: {identical}\n\
             \x20 wall time {:.1} s against {:.1} s undisturbed ({:.1}x)\n\
             \x20 files left in /dev/shm and /tmp/iceoryx2: {}",
            options.config.env.id,
            options.actors,
            self.iterations,
            options.seed,
            self.actor_kills,
            options.actor_kills,
            self.learner_kills,
            options.learner_kills,
            self.stops,
            options.stops,
            self.missed,
            self.restarts,
            self.slot_retries,
            self.rejected_batches,
            self.soak_s,
            self.calm_s,
            self.soak_s / self.calm_s.max(1e-9),
            self.files_left.len()
        )
    }
}

/// A fault, due once the learner has reported `at` iterations.
#[derive(Clone, Copy, Debug)]
enum Fault {
    KillActor,
    KillLearner,
    Stop(Duration),
}

/// The faults of a soak in the order they strike: actor kills and stops at random
/// iterations, learner kills evenly spread.
fn schedule(options: &SoakOptions) -> Vec<(u64, Fault)> {
    let iterations = options.config.run.iterations.max(2);
    let mut rng = protocol::stream_rng(options.seed, &[0x50a4]);
    let at = |rng: &mut protocol::StreamRng| 1 + (rng.unit() * (iterations - 1) as f64) as u64;
    let mut faults = Vec::new();
    for _ in 0..options.actor_kills {
        faults.push((at(&mut rng), Fault::KillActor));
    }
    for _ in 0..options.stops {
        let pause = Duration::from_millis(500 + u64::from(rng.below(4500)));
        faults.push((at(&mut rng), Fault::Stop(pause)));
    }
    for j in 1..=options.learner_kills as u64 {
        faults.push((
            j * iterations / (options.learner_kills as u64 + 1),
            Fault::KillLearner,
        ));
    }
    faults.sort_by_key(|&(at, _)| at);
    faults
}

/// The live (not zombie) processes of run `run_id`: actors, and the learner.
fn processes_of(run_id: &str) -> (Vec<i32>, Option<i32>) {
    let (mut actors, mut learner) = (Vec::new(), None);
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
        let ours = args
            .windows(2)
            .any(|w| w[0] == b"--run-id" && w[1] == run_id.as_bytes());
        let zombie = std::fs::read_to_string(entry.path().join("stat"))
            .ok()
            .and_then(|s| {
                s.rsplit(')')
                    .next()
                    .map(|r| r.trim_start().starts_with('Z'))
            })
            .unwrap_or(true);
        if !ours || zombie {
            continue;
        }
        if args.iter().any(|a| *a == b"--actor-id") {
            actors.push(pid);
        } else if args.first().is_some_and(|a| a.ends_with(b"learner")) {
            learner = Some(pid);
        }
    }
    actors.sort_unstable();
    (actors, learner)
}

fn signal(pid: i32, sig: libc::c_int) {
    // SAFETY: kill(2) on a pid of this soak's run; no memory is touched.
    unsafe {
        libc::kill(pid, sig);
    }
}

/// Counts of what the chaos thread did.
#[derive(Default)]
struct Struck {
    actor_kills: AtomicUsize,
    learner_kills: AtomicUsize,
    stops: AtomicUsize,
    missed: AtomicUsize,
}

/// Strikes each fault once the run has come that far; waits (sleeping) for a process to
/// strike when none is alive (an actor being restarted, a learner being resumed).
fn chaos(
    run_id: String,
    faults: Vec<(u64, Fault)>,
    seed: u64,
    progress: Arc<AtomicU64>,
    done: Arc<AtomicBool>,
    struck: Arc<Struck>,
) {
    let mut rng = protocol::stream_rng(seed, &[0xc4a0]);
    let tick = Duration::from_millis(20);
    for (at, fault) in faults {
        while progress.load(Ordering::Relaxed) < at && !done.load(Ordering::Relaxed) {
            std::thread::sleep(tick);
        }
        // Somewhere inside the iteration, not at its boundary.
        std::thread::sleep(Duration::from_millis(u64::from(rng.below(150))));
        let deadline = Instant::now() + Duration::from_secs(20);
        let hit = loop {
            let (actors, learner) = processes_of(&run_id);
            let target = match fault {
                Fault::KillLearner => learner,
                _ if actors.is_empty() => None,
                _ => Some(actors[rng.below(actors.len() as u32) as usize]),
            };
            if let Some(pid) = target {
                break Some(pid);
            }
            if done.load(Ordering::Relaxed) || Instant::now() > deadline {
                break None;
            }
            std::thread::sleep(tick);
        };
        let Some(pid) = hit else {
            struck.missed.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        match fault {
            Fault::KillActor => {
                signal(pid, libc::SIGKILL);
                struck.actor_kills.fetch_add(1, Ordering::Relaxed);
            }
            Fault::KillLearner => {
                signal(pid, libc::SIGKILL);
                struck.learner_kills.fetch_add(1, Ordering::Relaxed);
                // The next faults wait for the resumed learner to get past this point.
                progress.store(0, Ordering::Relaxed);
            }
            Fault::Stop(pause) => {
                signal(pid, libc::SIGSTOP);
                std::thread::sleep(pause);
                signal(pid, libc::SIGCONT);
                struck.stops.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The last value of `column` in a run's metrics.
fn last_value(dir: &Path, column: &str) -> String {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap_or_default();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let Some(i) = header.iter().position(|h| *h == column) else {
        return "?".into();
    };
    lines
        .last()
        .and_then(|l| l.split(',').nth(i))
        .unwrap_or("?")
        .to_string()
}

/// Runs the soak: the undisturbed run, then the disturbed one; compares them.
pub fn soak(options: &SoakOptions, stop: &AtomicBool) -> crate::Result<SoakReport> {
    let (calm, hit) = (options.out.join("calm"), options.out.join("soak"));
    let config = &options.config;
    create_run_dir(&calm, config)?;
    let started = Instant::now();
    train_in_process_until(config, &calm, options.actors.max(1), false, stop, |_, _| {})?;
    let calm_s = started.elapsed().as_secs_f64();

    create_run_dir(&hit, config)?;
    let run_id = new_run_id();
    let progress = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let struck = Arc::new(Struck::default());
    let chaos_thread = {
        let (run_id, faults) = (run_id.clone(), schedule(options));
        let (progress, done, struck) = (progress.clone(), done.clone(), struck.clone());
        let seed = options.seed;
        std::thread::spawn(move || chaos(run_id, faults, seed, progress, done, struck))
    };
    let restarts = RestartPolicy {
        max_in_window: 1000,
        max_fruitless: 1000,
        max_backoff: Duration::from_secs(1),
        ..RestartPolicy::default()
    };
    let started = Instant::now();
    let mut resume = false;
    let mut restarted = 0;
    let outcome = loop {
        let kills_before = struck.learner_kills.load(Ordering::Relaxed);
        let process_options = ProcessOptions {
            run_id: &run_id,
            actors: options.actors.max(1),
            actor_cmd: None,
            iterations: config.run.iterations,
            resume,
            restarts,
            listen: None,
        };
        let report = match run_processes(&hit, &process_options, stop, |r| match r {
            Report::Progress(p) => progress.store(p.iteration + 1, Ordering::Relaxed),
            Report::Line(line) | Report::Notice(line) => protocol::tell!("{line}"),
        }) {
            Ok(report) => report,
            Err(e) => break Err(e),
        };
        restarted += report.actor_restarts as usize;
        if report.learner.success() {
            break Ok(());
        }
        if stop.load(Ordering::Relaxed) {
            break Err(crate::Error::Stopped(crate::error::Stopped { done: None }));
        }
        if struck.learner_kills.load(Ordering::Relaxed) == kills_before {
            break Err(crate::Error::failed(format!(
                "the learner failed on its own ({}); see {}",
                report.learner,
                hit.join("learner.log").display()
            )));
        }
        resume = true;
    };
    done.store(true, Ordering::Relaxed);
    let _ = chaos_thread.join();
    outcome?;
    let soak_s = started.elapsed().as_secs_f64();

    // The same comparison as `launcher verify`: every deterministic value, as text.
    let (a, b) = (
        crate::verify::metrics_text(&calm)?,
        crate::verify::metrics_text(&hit)?,
    );
    let rows = |t: &str| t.lines().count().saturating_sub(1);
    let (_, difference) = crate::verify::compare(&a, &b, rows(&a).max(rows(&b)));
    let first_difference = difference.map(|d| d.iteration);
    Ok(SoakReport {
        iterations: config.run.iterations,
        actor_kills: struck.actor_kills.load(Ordering::Relaxed),
        learner_kills: struck.learner_kills.load(Ordering::Relaxed),
        stops: struck.stops.load(Ordering::Relaxed),
        missed: struck.missed.load(Ordering::Relaxed),
        restarts: restarted,
        slot_retries: last_value(&hit, "actors/slot_retries"),
        rejected_batches: last_value(&hit, "actors/rejected_batches"),
        first_difference,
        rows: rows(&b),
        calm_s,
        soak_s,
        files_left: protocol::transport::iceoryx::run_files(&run_id),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_holds_every_fault_in_order_within_the_run() {
        let config = crate::config::compose(&crate::config::Overrides {
            env: Some("fvrs-5-5-full".into()),
            iterations: Some(40),
            ..Default::default()
        })
        .unwrap();
        let options = SoakOptions {
            config,
            actors: 2,
            actor_kills: 30,
            learner_kills: 3,
            stops: 5,
            seed: 9,
            out: PathBuf::new(),
        };
        let faults = schedule(&options);
        assert_eq!(faults.len(), 38);
        assert!(faults.windows(2).all(|w| w[0].0 <= w[1].0));
        assert!(faults.iter().all(|&(at, _)| (1..40).contains(&at)));
        let learner: Vec<u64> = faults
            .iter()
            .filter(|(_, f)| matches!(f, Fault::KillLearner))
            .map(|&(at, _)| at)
            .collect();
        assert_eq!(learner, [10, 20, 30]);
        // The same seed, the same chaos.
        assert_eq!(format!("{faults:?}"), format!("{:?}", schedule(&options)));
    }
}
