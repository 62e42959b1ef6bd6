//! The same run over the iceoryx2 transport (actor threads with their own nodes) gives the
//! same deterministic metrics as over the in-process transport.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use actor::runtime::{ActorTimeouts, run_actor};
use actor::sampler::SlotSampler;
use launcher::config::{Overrides, compose};
use launcher::run::train_in_process;
use learner::service::WorkQueue;
use learner::{Algo, Learner};
use protocol::Network;
use protocol::transport::ReceivedBatch;
use protocol::transport::iceoryx::{IceoryxActor, IceoryxLearner, Limits, remove_run_files};

/// Removes the run's shared memory when the test ends, passed or failed.
struct Cleanup(String);
impl Drop for Cleanup {
    fn drop(&mut self) {
        remove_run_files(&self.0);
    }
}

fn config(env: &str, algo: Algo, iterations: u64, seed: u64) -> launcher::config::RunConfig {
    compose(&Overrides {
        env: Some(env.into()),
        algo: Some(algo),
        iterations: Some(iterations),
        seed: Some(seed),
        ..Overrides::default()
    })
    .unwrap()
}

/// The metrics rows (as `metrics.csv` writes them) of the same run in one process.
fn in_process_rows(config: &launcher::config::RunConfig, threads: usize) -> Vec<Vec<String>> {
    use std::sync::atomic::{AtomicU32, Ordering};
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let dir = std::env::temp_dir().join(format!(
        "cops-reference-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let rows = train_in_process(config, &dir, threads, |_, _| {})
        .unwrap()
        .iter()
        .map(|r| r.values())
        .collect();
    std::fs::remove_dir_all(&dir).unwrap();
    rows
}

#[test]
fn a_run_over_shared_memory_matches_the_in_process_run_bit_for_bit() {
    let config = config("fvrs-5-5-noise", Algo::CopsCg, 3, 11);
    let expected = in_process_rows(&config, 2);

    let run_id = format!("e2e{}", std::process::id());
    let _cleanup = Cleanup(run_id.clone());
    let limits = Limits {
        max_actors: 2,
        ..Limits::default()
    };
    let env = actor::make_env(&config.env).unwrap();
    let spec = actor::Env::spec(&env).clone();
    let mut learner = Learner::new(
        spec.clone(),
        &config.network,
        config.algorithm.clone(),
        config.sampling.clone(),
        config.run.seed,
    )
    .unwrap();
    let mut transport = IceoryxLearner::new(&run_id, limits, 7).unwrap();
    let actors: Vec<_> = (0..2u32)
        .map(|id| {
            let (env, network, run_id) = (env.clone(), config.network.clone(), run_id.clone());
            let spec = spec.clone();
            std::thread::spawn(move || {
                let mut end = IceoryxActor::new(&run_id, id, limits, 7).unwrap();
                let net = Network::new(&network, spec.input_dim, spec.n_actions).unwrap();
                let mut sampler = SlotSampler::new(env, net);
                run_actor(&mut end, &mut sampler, id, ActorTimeouts::default()).unwrap()
            })
        })
        .collect();
    let mut queue = WorkQueue::default();
    let mut got = Vec::new();
    for _ in 0..3 {
        let batches = queue
            .collect_iteration(
                &mut transport,
                &learner,
                Duration::from_millis(200),
                &AtomicBool::new(false),
            )
            .unwrap();
        let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
        got.push(learner.step(&views).values());
    }
    queue
        .shutdown(&mut transport, 2, Duration::from_secs(30))
        .unwrap();
    let reports: Vec<_> = actors.into_iter().map(|a| a.join().unwrap()).collect();
    assert!(
        reports.iter().all(|r| r.slots > 0),
        "both actors worked: {reports:?}"
    );
    assert_eq!(got, expected);
}

/// FVRS(5,5) over the in-process transport for two iterations with a lease of 300 ms:
/// actor 9 (`misbehave`, on its own thread) beside a good actor 0. Returns the metrics, the
/// queue (its counters) and what actor 9 returned, checked against the clean run's metrics.
fn beside_a_good_actor<T: Send + 'static>(
    misbehave: impl FnOnce(protocol::transport::in_process::InProcessActor) -> T + Send + 'static,
) -> (WorkQueue, T, std::time::Instant) {
    use protocol::transport::in_process::InProcessLearner;
    let config = config("fvrs-5-5-full", Algo::Trpo, 2, 5);
    let expected = in_process_rows(&config, 1);
    let env = actor::make_env(&config.env).unwrap();
    let spec = actor::Env::spec(&env).clone();
    let mut learner = Learner::new(
        spec.clone(),
        &config.network,
        config.algorithm.clone(),
        config.sampling.clone(),
        config.run.seed,
    )
    .unwrap();
    let mut transport = InProcessLearner::new();
    let bad = transport.connect(9);
    let bad = std::thread::spawn(move || misbehave(bad));
    let mut good = transport.connect(0);
    let network = Network::new(&config.network, spec.input_dim, spec.n_actions).unwrap();
    let mut sampler = SlotSampler::new(env.clone(), network);
    let worker = std::thread::spawn(move || {
        run_actor(&mut good, &mut sampler, 0, ActorTimeouts::default()).unwrap()
    });
    let mut queue = WorkQueue::with_lease(Duration::from_millis(300));
    let mut got = Vec::new();
    for _ in 0..2 {
        let batches = queue
            .collect_iteration(
                &mut transport,
                &learner,
                Duration::from_millis(50),
                &AtomicBool::new(false),
            )
            .unwrap();
        let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
        got.push(learner.step(&views).values());
    }
    let collected = std::time::Instant::now();
    queue
        .shutdown(&mut transport, 1, Duration::from_secs(30))
        .unwrap();
    worker.join().unwrap();
    let bad = bad.join().unwrap();
    assert_eq!(got, expected);
    (queue, bad, collected)
}

#[test]
fn a_slot_taken_by_an_actor_that_dies_is_run_again_and_the_metrics_do_not_change() {
    use protocol::transport::{ActorTransport, WorkReply};
    // Actor 9 takes a slot and dies without a word.
    let (queue, (), _) = beside_a_good_actor(|mut doomed| {
        let reply = doomed.request_work(Duration::from_secs(10)).unwrap();
        assert!(matches!(reply, Some(WorkReply::Work(_))));
    });
    assert!(
        queue.counters.slot_retries >= 1,
        "the dead actor's slot was re-queued"
    );
}

#[test]
fn an_actor_whose_batches_never_arrive_is_given_up_while_the_run_goes_on() {
    // A remote host whose link carries its requests but not its batches: it asks, takes a
    // slot, and nothing comes back. It must not be handed slots forever.
    use protocol::transport::{ActorTransport, WorkReply};
    let (queue, (taken, told), collected) = beside_a_good_actor(|mut hole| {
        let mut taken = 0u64;
        loop {
            match hole.request_work(Duration::from_secs(20)).unwrap() {
                Some(WorkReply::Work(_)) => taken += 1,
                Some(WorkReply::Wait) => hole.wait_for_work(Duration::from_millis(50)).unwrap(),
                Some(WorkReply::Shutdown) => return (taken, std::time::Instant::now()),
                None => panic!("the learner went silent"),
            }
        }
    });
    // Given up while the run went on (not merely told at the end), after the slots it took
    // within its first lease.
    assert!(taken >= 1 && told < collected, "{taken} slots");
    assert!(queue.counters.slot_retries >= taken);
}
