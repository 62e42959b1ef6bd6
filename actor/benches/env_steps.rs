//! Environment steps per second on one core, raw and with the policy input written.
//!
//! Actions are uniform over all actions (precomputed, so the policy costs nothing); an
//! episode that ends is reset at once, so reset costs are included at their natural rate.
//! Run with `cargo bench -p actor --bench env_steps`.

use std::hint::black_box;

use actor::{Env, EnvConfig, make_env};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use protocol::{Draw, stream_rng};

const STEPS: usize = 10_000;

fn bench_env(c: &mut Criterion, id: &str) {
    let mut env = make_env(&EnvConfig::new(id)).unwrap();
    let spec = env.spec().clone();
    let mut action_rng = stream_rng(1, &[]);
    let actions: Vec<usize> = (0..4096)
        .map(|_| action_rng.below(spec.n_actions as u32) as usize)
        .collect();
    let mut rng = stream_rng(2, &[]);
    env.reset(&mut rng);
    let mut input = vec![0.0f32; spec.input_dim];
    let mut group = c.benchmark_group(id);
    group.throughput(Throughput::Elements(STEPS as u64));
    let mut t = 0usize;
    group.bench_function("raw", |b| {
        b.iter(|| {
            for _ in 0..STEPS {
                let step = env.step(actions[t & 4095], &mut rng);
                t += 1;
                if step.done() {
                    env.reset(&mut rng);
                }
                black_box(step.reward);
            }
        })
    });
    group.bench_function("with_input", |b| {
        b.iter(|| {
            for _ in 0..STEPS {
                let step = env.step(actions[t & 4095], &mut rng);
                t += 1;
                if step.done() {
                    env.reset(&mut rng);
                }
                env.write_input(&mut input);
                black_box(&input);
            }
        })
    });
    group.finish();
}

fn env_steps(c: &mut Criterion) {
    for id in ["pocman", "fvrs-7-8-noise", "rocksample-7-8"] {
        bench_env(c, id);
    }
}

criterion_group!(benches, env_steps);
criterion_main!(benches);
