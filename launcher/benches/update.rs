//! One learner update on a real batch, and one whole in-process iteration.
//! Run with `cargo bench -p launcher --bench update`.

use criterion::{Criterion, criterion_group, criterion_main};
use launcher::config::{Overrides, RunConfig, compose};
use launcher::run::InProcessRun;
use learner::Algo;
use learner::batch::IterationBatch;
use learner::exploration::{Exploration, ExplorationConfig, ModelKind};

fn config(name: &str, algo: Algo, sets: &[&str]) -> RunConfig {
    compose(&Overrides {
        env: Some(name.into()),
        algo: Some(algo),
        iterations: Some(1),
        seed: Some(1),
        sets: sets.iter().map(|s| s.to_string()).collect(),
        ..Overrides::default()
    })
    .unwrap()
}

fn bench_update(c: &mut Criterion, label: &str, cfg: &RunConfig) {
    let mut run = InProcessRun::start(cfg, 2).unwrap();
    let batches = run.collect().unwrap();
    let learner = run.learner().clone();
    run.finish().unwrap();
    let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
    let mut group = c.benchmark_group("update");
    group.sample_size(10);
    group.bench_function(label, |b| {
        b.iter_batched(
            || learner.clone(),
            |mut l| l.step(&views),
            criterion::BatchSize::LargeInput,
        )
    });
    group.finish();
}

fn bench_iteration(c: &mut Criterion, label: &str, cfg: &RunConfig) {
    let mut run = InProcessRun::start(cfg, 2).unwrap();
    let mut group = c.benchmark_group("iteration");
    group.sample_size(10);
    group.bench_function(label, |b| {
        b.iter(|| {
            let batches = run.collect().unwrap();
            let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
            run.learner_mut().step(&views)
        })
    });
    group.finish();
    run.finish().unwrap();
}

fn updates(c: &mut Criterion) {
    bench_update(
        c,
        "cops-cg/fvrs-7-8-noise",
        &config("fvrs-7-8-noise", Algo::CopsCg, &[]),
    );
    bench_update(
        c,
        "trpo/fvrs-7-8-noise",
        &config("fvrs-7-8-noise", Algo::Trpo, &[]),
    );
    // The two Adam fits of 4710 minibatch steps (thesis Appendix B).
    bench_update(
        c,
        "cops-cg+compatible-baseline/fvrs-5-7-noise",
        &config(
            "fvrs-5-7-noise",
            Algo::CopsCg,
            &["algorithm.baseline=\"compatible\""],
        ),
    );
    bench_update(
        c,
        "cops-gd/fvrs-5-7-noise",
        &config("fvrs-5-7-noise", Algo::CopsGd, &[]),
    );
    bench_update(
        c,
        "cops-cg/pocman-mlp",
        &config("pocman", Algo::CopsCg, &[]),
    );
    bench_update(
        c,
        "cops-cg/pocman-cnn",
        &config("pocman-cnn", Algo::CopsCg, &[]),
    );
    bench_iteration(
        c,
        "cops-cg/fvrs-5-7-full",
        &config("fvrs-5-7-full", Algo::CopsCg, &[]),
    );
    bench_iteration(
        c,
        "cops-cg/fvrs-5-7-noise",
        &config("fvrs-5-7-noise", Algo::CopsCg, &[]),
    );
    bench_iteration(
        c,
        "cops-cg/pocman-cnn",
        &config("pocman-cnn", Algo::CopsCg, &[]),
    );
}

/// The exploration models' cost per iteration (docs/performance.md): one batch's bonuses
/// from a model that has learnt 10 batches before, beside the COPS-CG update of that batch.
fn exploration(c: &mut Criterion) {
    for env in ["fvrs-5-7-noise", "fvrs-7-8-noise"] {
        let plain = config(env, Algo::CopsCg, &[]);
        bench_update(c, &format!("cops-cg/{env}"), &plain);
        let mut run = InProcessRun::start(&plain, 2).unwrap();
        let batches: Vec<IterationBatch> = (0..11)
            .map(|_| {
                let slots = run.collect().unwrap();
                let views: Vec<_> = slots.iter().map(|b| b.view()).collect();
                IterationBatch::assemble(&views, None)
            })
            .collect();
        let spec = run.learner().spec().clone();
        run.finish().unwrap();
        let mut group = c.benchmark_group("exploration");
        group.sample_size(10);
        for model in [ModelKind::CtsTimestep, ModelKind::FacCts] {
            let settings = ExplorationConfig {
                model,
                ..ExplorationConfig::default()
            };
            let mut warm = Exploration::new(&settings, &spec).unwrap().unwrap();
            for b in &batches[..10] {
                warm.bonuses(b);
            }
            let last = &batches[10];
            group.bench_function(format!("{model:?}/{env}"), |b| {
                b.iter_batched(
                    || warm.clone(),
                    |mut m| m.bonuses(last),
                    criterion::BatchSize::LargeInput,
                )
            });
        }
        group.finish();
    }
}

criterion_group!(benches, updates, exploration);
criterion_main!(benches);
