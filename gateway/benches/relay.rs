//! A batch's way from an actor on one host to the learner on another, over loopback: the
//! actor writes a slot into its host's shared memory, the joining host's gateway sends it
//! through Zenoh (TCP on 127.0.0.1), the serving gateway writes it into the learner's
//! shared memory, the learner receives it and reads every array. Both gateways run in this
//! process as threads, on two iceoryx2 run ids (two "hosts"); the figure is the time from
//! the actor's send to the learner holding the batch, against `protocol`'s `transport`
//! bench (the same slot within one host).

use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use protocol::BatchMeta;
use protocol::transport::iceoryx::{IceoryxActor, IceoryxLearner, Limits, remove_run_files};
use protocol::transport::{
    ActorTransport, BatchShape, LearnerEvent, LearnerTransport, ReceivedBatch,
};

static STOP: AtomicBool = AtomicBool::new(false);

fn relay(c: &mut Criterion) {
    protocol::transport::iceoryx::quiet_logs();
    let mut group = c.benchmark_group("relay_batch");
    group.measurement_time(Duration::from_secs(10));
    let mut runs = Vec::new();
    // One slot of the thesis' batches: fvrs-7-8-noise (5000 steps / 8 slots, input 134) and
    // Pocman (10000 / 8, input 210).
    for (name, n_steps, input_dim, port) in [
        ("fvrs-7-8-noise", 625, 134, 27461u16),
        ("pocman", 1250, 210, 27462),
    ] {
        let run = format!("relay{}{}", std::process::id(), name.replace('-', ""));
        let remote = format!("b{run}");
        let dir = std::env::temp_dir().join(format!("cops-relay-bench-{run}"));
        std::fs::create_dir_all(&dir).unwrap();
        let token = dir.join("token");
        protocol::token::write_private(&token, "0123456789abcdef\n").unwrap();
        std::fs::write(dir.join("config.toml"), "# bench\n").unwrap();
        let limits = Limits {
            max_actors: 2,
            initial_batch_words: n_steps * input_dim,
            ..Limits::default()
        };
        let mut learner = IceoryxLearner::new(&run, limits, 7).unwrap();
        let serve = gateway::serve::ServeOptions {
            run_id: run.clone(),
            listen: format!("tcp/127.0.0.1:{port}"),
            token_file: token.clone(),
            config_file: dir.join("config.toml"),
            first_remote_id: 0,
            limits,
        };
        std::thread::spawn(move || gateway::serve::serve(&serve, &STOP).unwrap());
        let join = gateway::join::JoinOptions {
            run_id: run.clone(),
            local_id: remote.clone(),
            connect: format!("tcp/127.0.0.1:{port}"),
            token: "0123456789abcdef".into(),
            actors: 1,
            config_out: dir.join("joined.toml"),
            limits,
        };
        let (joined_tx, joined) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            gateway::join::join(&join, &STOP, |first| joined_tx.send(first).unwrap()).unwrap()
        });
        let first = joined.recv_timeout(Duration::from_secs(30)).unwrap();
        let mut actor = IceoryxActor::new(&remote, first, limits, 7).unwrap();
        let shape = BatchShape {
            meta: BatchMeta::default(),
            input_dim,
            n_actions: 4,
            n_steps,
            n_episodes: 10,
        };
        let bytes = n_steps * (input_dim * 4 + 4 + 4 + 1 + 1 + 4);
        group.throughput(Throughput::Bytes(bytes as u64));
        let mut one = || {
            let start = Instant::now();
            actor
                .send_batch_with(shape, &mut |batch| {
                    batch.inputs.fill(0.5);
                    batch.actions.fill(1);
                    batch.rewards.fill(-1.0);
                    batch.behaviour_probs.fill(0.25);
                    for (e, s) in batch.episode_starts.iter_mut().enumerate() {
                        *s = (e * n_steps / 10) as u32;
                    }
                })
                .unwrap();
            let batch = loop {
                match learner.next_event(Duration::from_secs(10)).unwrap() {
                    Some(LearnerEvent::Batch(batch)) => break batch,
                    Some(_) => {}
                    None => panic!("no batch came through the gateways"),
                }
            };
            let view = batch.view();
            let sum: f32 = view.inputs.iter().sum::<f32>() + view.rewards.iter().sum::<f32>();
            std::hint::black_box(sum);
            start.elapsed()
        };
        // The first batches set up the connections (loans grow the segments).
        for _ in 0..5 {
            one();
        }
        group.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter_custom(|iterations| (0..iterations).map(|_| one()).sum())
        });
        drop(actor);
        drop(learner);
        let _ = std::fs::remove_dir_all(&dir);
        runs.push(run);
        runs.push(remote);
    }
    group.finish();
    // The gateways see the flag within a tick and leave; then the runs' files go.
    STOP.store(true, std::sync::atomic::Ordering::Relaxed);
    std::thread::sleep(Duration::from_millis(500));
    for run in runs {
        remove_run_files(&run);
    }
}

criterion_group!(benches, relay);
criterion_main!(benches);
