//! Throughput of the policy networks: the actor's per-row kernel (states per second) and the
//! learner's batched forward, JVP and VJP, on the thesis' shapes.
//! Run with `cargo bench -p protocol --bench network`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use protocol::network::CnnConfig;
use protocol::{Draw, Network, NetworkConfig, stream_rng};

fn inputs(net: &Network, n: usize) -> Vec<f32> {
    let mut rng = stream_rng(1, &[]);
    (0..n * net.input_dim())
        .map(|_| [-1.0, 0.0, 1.0][rng.below(3) as usize])
        .collect()
}

fn bench_net(c: &mut Criterion, name: &str, net: Network, n: usize) {
    let params = net.init(&mut stream_rng(2, &[]));
    let x = inputs(&net, n);
    let a = net.n_actions();
    let mut group = c.benchmark_group(name);
    group.sample_size(10);
    group.throughput(Throughput::Elements(n as u64));
    let mut scratch = net.row_scratch();
    let mut probs = vec![0.0; n * a];
    group.bench_function("row_kernel", |b| {
        b.iter(|| net.probabilities_batch(&params, &x, &mut scratch, &mut probs))
    });
    group.bench_function("forward", |b| {
        b.iter(|| black_box(net.forward(&params, &x).len()))
    });
    let mut fwd = net.forward(&params, &x);
    let mut out = vec![0.0; n * a];
    group.bench_function("jvp", |b| b.iter(|| fwd.jvp(&params, &mut out)));
    let cot = vec![0.1; n * a];
    group.bench_function("vjp", |b| b.iter(|| black_box(fwd.vjp(&cot))));
    group.finish();
}

fn networks(c: &mut Criterion) {
    let mlp = NetworkConfig::default();
    bench_net(
        c,
        "mlp_fvrs_7_8_noise",
        Network::new(&mlp, 134, 5).unwrap(),
        5000,
    );
    bench_net(c, "mlp_pocman", Network::new(&mlp, 210, 4).unwrap(), 10000);
    let cnn = NetworkConfig::Cnn(CnnConfig::default());
    bench_net(c, "cnn_pocman", Network::new(&cnn, 210, 4).unwrap(), 10000);
}

criterion_group!(benches, networks);
criterion_main!(benches);
