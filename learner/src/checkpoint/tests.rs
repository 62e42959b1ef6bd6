use super::*;
use crate::adam::Adam;
use crate::config::BaselineFit;
use crate::config::{AlgorithmConfig, BaselineKind, SamplingConfig};
use crate::driver::UpdateState;
use crate::es::Strategy;
use crate::es::cmaes::Covariance;
use protocol::NetworkConfig;
use safetensors::tensor::Dtype;

fn learner(baseline: BaselineKind) -> Learner {
    crate::driver::tests::learner(AlgorithmConfig {
        baseline,
        ..AlgorithmConfig::default()
    })
    .unwrap()
}

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cops-ckpt-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A state no fresh learner has: every field moved off its default.
fn moved(learner: &Learner, baseline: Baseline) -> LearnerState {
    let mut state = learner.state();
    for (i, p) in state.params.iter_mut().enumerate() {
        *p = f64::from((*p + i as f64 * 1e-3) as f32);
    }
    state.iteration = 12;
    state.policy_version = 11;
    state.env_steps = 60_123;
    state.baseline = baseline;
    state.algo = AlgoState::Update(UpdateState::Cops {
        dual_warm: (0.123_456_789_012_345_67, 3.0e-7),
    });
    state.non_finite_updates = 2;
    state
}

#[test]
fn a_checkpoint_gives_back_exactly_the_state_it_saved() {
    let cases = [
        (BaselineKind::None, Baseline::None),
        (
            BaselineKind::Linear,
            Baseline::Linear {
                coefficients: Some((0..14).map(|i| f64::from(i) / 3.0).collect()),
            },
        ),
        (
            BaselineKind::Linear,
            Baseline::Linear { coefficients: None },
        ),
    ];
    for (kind, baseline) in cases {
        let dir = tempdir(&format!("{kind:?}"));
        let mut l = learner(kind);
        let state = moved(&l, baseline);
        l.restore(state.clone()).unwrap();
        let shell = ShellState {
            rejected_batches: 3,
            slot_retries: 4,
            actor_restarts: 1,
            wall_s: 12.5,
        };
        let checkpoints = CheckpointDir::new(&dir, 3);
        checkpoints.write(&l, &shell, 0xfeed).unwrap();
        let back = checkpoints.latest().unwrap().unwrap();
        assert_eq!(back.learner, state, "{kind:?}");
        assert_eq!((back.shell, back.seed, back.spec_hash), (shell, 7, 0xfeed));
        // A fresh learner restored from it is the saved one.
        let mut fresh = learner(kind);
        fresh.restore(back.learner).unwrap();
        assert_eq!(fresh.state(), state);
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn a_policy_file_gives_back_the_exact_parameters_and_is_told_from_a_checkpoint() {
    let dir = tempdir("policy");
    std::fs::create_dir_all(&dir).unwrap();
    let mut l = learner(BaselineKind::None);
    let state = moved(&l, Baseline::None);
    l.restore(state.clone()).unwrap();
    let path = dir.join("policy.safetensors");
    let about = [("env", "test".to_string())];
    write_policy(&path, &state.params, 10, l.network().blocks(), &about).unwrap();
    assert_eq!(read_policy(&path).unwrap(), (state.params.clone(), 10));
    // Other readers see the layout and what made it.
    let bytes = std::fs::read(&path).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert_eq!(meta["env"], "test");
    let first = &l.network().blocks()[0];
    assert!(
        meta["blocks"].starts_with(&format!("{}{:?} ", first.name, first.shape)),
        "{}",
        meta["blocks"]
    );
    // A checkpoint, or garbage, is not a policy file.
    let checkpoint = CheckpointDir::new(&dir, 1)
        .write(&l, &ShellState::default(), 1)
        .unwrap();
    let e = read_policy(&checkpoint).unwrap_err().to_string();
    assert!(e.contains("not a cops policy file"), "{e}");
    std::fs::write(&path, b"not safetensors").unwrap();
    assert!(read_policy(&path).is_err());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_compatible_baseline_and_the_policy_tensors_are_saved_for_other_readers() {
    let dir = tempdir("compatible");
    let mut l = learner(BaselineKind::Compatible);
    let n = l.network().n_params();
    let v: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
    let state = moved(
        &l,
        Baseline::Compatible {
            v: v.clone(),
            fit: BaselineFit::Current,
        },
    );
    l.restore(state.clone()).unwrap();
    let path = CheckpointDir::new(&dir, 1)
        .write(&l, &ShellState::default(), 1)
        .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let tensors = SafeTensors::deserialize(&bytes).unwrap();
    // Every block of the network as an f32 tensor of its shape, equal to the params.
    for block in l.network().blocks() {
        let t = tensors.tensor(&format!("policy.{}", block.name)).unwrap();
        assert_eq!((t.dtype(), t.shape()), (Dtype::F32, block.shape.as_slice()));
        let first = f32::from_le_bytes(t.data()[..4].try_into().unwrap());
        assert_eq!(f64::from(first), state.params[block.offset]);
    }
    let back = CheckpointDir::new(&dir, 1).latest().unwrap().unwrap();
    assert_eq!(back.learner, state);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn vpg_s_adam_moments_are_saved() {
    let dir = tempdir("adam");
    let mut config = AlgorithmConfig::default();
    config.algo = crate::config::Algo::Vpg;
    let spec = learner(BaselineKind::None).spec().clone();
    let mut l = Learner::new(
        spec,
        &NetworkConfig::default(),
        config,
        SamplingConfig::default(),
        7,
    )
    .unwrap();
    let mut state = l.state();
    let n = state.params.len();
    state.algo = AlgoState::Update(UpdateState::Vpg(Adam {
        m: (0..n).map(|i| i as f64 * 1e-3).collect(),
        v: (0..n).map(|i| i as f64 * 1e-6).collect(),
        steps: 17,
    }));
    l.restore(state.clone()).unwrap();
    CheckpointDir::new(&dir, 1)
        .write(&l, &ShellState::default(), 1)
        .unwrap();
    let back = CheckpointDir::new(&dir, 1).latest().unwrap().unwrap();
    assert_eq!(back.learner, state);
    // A learner of another algorithm refuses it.
    let mut other = learner(BaselineKind::None);
    assert!(
        other
            .restore(back.learner)
            .unwrap_err()
            .contains("algorithm's state")
    );
    std::fs::remove_dir_all(dir).unwrap();
}

fn learner_for(algo: crate::config::Algo, tweak: impl FnOnce(&mut AlgorithmConfig)) -> Learner {
    let mut config = AlgorithmConfig {
        algo,
        ..AlgorithmConfig::default()
    };
    tweak(&mut config);
    let spec = learner(BaselineKind::None).spec().clone();
    Learner::new(
        spec,
        &NetworkConfig::default(),
        config,
        SamplingConfig::default(),
        7,
    )
    .unwrap()
}

#[test]
fn the_evolution_strategies_state_is_saved_whole() {
    use crate::config::Algo;
    type Tweak = fn(&mut AlgorithmConfig);
    let cases: [(Algo, Tweak); 3] = [
        (Algo::Cem, |c| c.cem_extra_decay = 37.5),
        (Algo::CmaEs, |c| c.cma_separable = true),
        (Algo::CmaEs, |c| c.cma_lambda = 7),
    ];
    for (i, (algo, tweak)) in cases.into_iter().enumerate() {
        let dir = tempdir(&format!("es{i}"));
        let mut l = learner_for(algo, tweak);
        let mut state = l.state();
        let n = state.params.len();
        let wave = |k: f64| -> Vec<f64> { (0..n).map(|j| (j as f64 * k).sin()).collect() };
        let AlgoState::Search(strategy) = &mut state.algo else {
            panic!("{algo:?} has no strategy")
        };
        match strategy {
            Strategy::Cem(c) => {
                c.mean = wave(0.1);
                c.std = wave(0.2).iter().map(|v| v.abs()).collect();
                c.generation = 12;
            }
            Strategy::CmaEs(c) => {
                c.mean = wave(0.3);
                c.sigma = 0.123_456_789;
                c.pc = wave(0.4);
                c.ps = wave(0.5);
                c.evaluations = 1234;
                c.eigen_evaluations = 1000;
                c.generation = 99;
                match &mut c.covariance {
                    Covariance::Separable { c } => *c = wave(0.6),
                    Covariance::Full { c, b, d } => {
                        *c = faer::Mat::from_fn(n, n, |r, s| ((r * n + s) as f64).cos());
                        *b = faer::Mat::from_fn(n, n, |r, s| ((r + 2 * s) as f64).sin());
                        *d = wave(0.7);
                    }
                }
            }
        }
        l.restore(state.clone()).unwrap();
        CheckpointDir::new(&dir, 1)
            .write(&l, &ShellState::default(), 1)
            .unwrap();
        let back = CheckpointDir::new(&dir, 1).latest().unwrap().unwrap();
        assert_eq!(back.learner, state, "case {i}");
        let mut fresh = learner_for(algo, tweak);
        fresh.restore(back.learner).unwrap();
        // Another CEM setting refuses it.
        let mut other = learner_for(algo, |c| c.cem_n_samples = 3);
        if algo == Algo::Cem {
            assert!(other.restore(state).is_err());
        }
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn only_the_newest_checkpoints_are_kept() {
    let dir = tempdir("keep");
    let mut l = learner(BaselineKind::None);
    let checkpoints = CheckpointDir::new(&dir, 2);
    for k in [3, 6, 9, 12] {
        let mut state = l.state();
        state.iteration = k;
        l.restore(state).unwrap();
        checkpoints.write(&l, &ShellState::default(), 1).unwrap();
    }
    assert_eq!(checkpoints.iterations().unwrap(), vec![9, 12]);
    let files = std::fs::read_dir(checkpoints.path()).unwrap().count();
    assert_eq!(
        files, 4,
        "two tensors files and two sidecars, no temporaries"
    );
    assert_eq!(checkpoints.latest().unwrap().unwrap().learner.iteration, 12);
    std::fs::remove_dir_all(dir).unwrap();
}

#[derive(Debug)]
enum Damage {
    Truncate,
    Random,
    Sidecar(String),
}

/// How a fuzz case damages a checkpoint.
#[derive(Clone, Debug)]
enum Mutation {
    /// Cut the tensors file at this fraction of its length.
    Truncate(f64),
    /// Flip these bits (byte index fractions and bit numbers) of the tensors file.
    Flip(Vec<(f64, u8)>),
    /// Re-serialize with tensor (index) dropped, renamed, reshaped flat, or retyped.
    Tensor(usize, u8),
    /// Drop line (index) of the sidecar, or replace its value.
    Sidecar(usize, Option<String>),
}

fn mutation() -> impl proptest::strategy::Strategy<Value = Mutation> {
    use proptest::prelude::*;
    prop_oneof![
        (0.0f64..1.0).prop_map(Mutation::Truncate),
        prop::collection::vec((0.0f64..1.0, 0u8..8), 1..6).prop_map(Mutation::Flip),
        (0usize..8, 0u8..4).prop_map(|(i, how)| Mutation::Tensor(i, how)),
        (
            0usize..16,
            prop::option::of(prop_oneof![
                Just("-1".to_string()),
                Just("\"x\"".to_string()),
                Just("1e999".to_string()),
                Just("18446744073709551616".to_string()),
            ])
        )
            .prop_map(|(i, v)| Mutation::Sidecar(i, v)),
    ]
}

fn damage(tensors: &Path, sidecar: &Path, m: &Mutation) {
    let bytes = std::fs::read(tensors).unwrap();
    match m {
        Mutation::Truncate(f) => {
            std::fs::write(tensors, &bytes[..(bytes.len() as f64 * f) as usize]).unwrap()
        }
        Mutation::Flip(flips) => {
            let mut bytes = bytes;
            for &(f, bit) in flips {
                let i = ((bytes.len() - 1) as f64 * f) as usize;
                bytes[i] ^= 1 << bit;
            }
            std::fs::write(tensors, bytes).unwrap();
        }
        Mutation::Tensor(index, how) => {
            let st = SafeTensors::deserialize(&bytes).unwrap();
            let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
            names.sort();
            let target = names[index % names.len()].clone();
            let mut views = Vec::new();
            for name in &names {
                let t = st.tensor(name).unwrap();
                let (mut name, mut dtype, mut shape) =
                    (name.to_string(), t.dtype(), t.shape().to_vec());
                if *name == target {
                    match how {
                        0 => continue,
                        1 => name.push_str(".renamed"),
                        2 => shape = vec![shape.iter().product()],
                        _ => {
                            dtype = match dtype {
                                Dtype::F64 => Dtype::I64,
                                Dtype::F32 => Dtype::I32,
                                other => other,
                            }
                        }
                    }
                }
                views.push((name, TensorView::new(dtype, shape, t.data()).unwrap()));
            }
            let metadata = st_metadata(&bytes);
            std::fs::write(tensors, safetensors::serialize(views, metadata).unwrap()).unwrap();
        }
        Mutation::Sidecar(line, value) => {
            let text = std::fs::read_to_string(sidecar).unwrap();
            let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
            let i = line % lines.len();
            match value {
                None => {
                    lines.remove(i);
                }
                Some(v) => {
                    let key = lines[i].split('=').next().unwrap_or("").trim().to_string();
                    lines[i] = format!("{key} = {v}");
                }
            }
            std::fs::write(sidecar, lines.join("\n")).unwrap();
        }
    }
}

/// The metadata of a safetensors file, to write it back unchanged.
fn st_metadata(bytes: &[u8]) -> Option<std::collections::HashMap<String, String>> {
    let (_, meta) = SafeTensors::read_metadata(bytes).ok()?;
    meta.metadata().clone()
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 300, ..Default::default() })]

    /// A checkpoint damaged any of these ways is refused with its path on one line, or
    /// reads back as a state the learner either restores or refuses: never a panic.
    #[test]
    fn a_damaged_checkpoint_is_refused_or_restored_never_a_panic(m in mutation()) {
        let dir = tempdir("fuzz");
        let l = learner(BaselineKind::Linear);
        let checkpoints = CheckpointDir::new(&dir, 3);
        let path = checkpoints.write(&l, &ShellState::default(), 1).unwrap();
        damage(&path, &path.with_extension("state.toml"), &m);
        match checkpoints.read(0) {
            Ok(back) => {
                let mut fresh = learner(BaselineKind::Linear);
                let _ = fresh.restore(back.learner);
            }
            Err(e) => {
                let text = e.to_string();
                proptest::prop_assert!(text.contains("iter-000000"), "{}", text);
                proptest::prop_assert!(!text.contains('\n'), "{}", text);
            }
        }
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn a_damaged_or_foreign_checkpoint_is_refused_with_its_path() {
    let dir = tempdir("damaged");
    let l = learner(BaselineKind::None);
    let checkpoints = CheckpointDir::new(&dir, 3);
    let path = checkpoints.write(&l, &ShellState::default(), 1).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = checkpoints.latest().unwrap_err();
    assert!(e.to_string().contains("iter-000000.safetensors"), "{e}");
    std::fs::write(&path, bytes).unwrap();
    assert!(checkpoints.latest().unwrap().is_some());
    // A damaged newest checkpoint is passed over for the newest sound one, and named.
    let mut l2 = learner(BaselineKind::None);
    let mut state = l2.state();
    state.iteration = 5;
    l2.restore(state).unwrap();
    let newest = checkpoints.write(&l2, &ShellState::default(), 1).unwrap();
    let sidecar = newest.with_extension("state.toml");
    for damage in [
        Damage::Truncate,
        Damage::Random,
        Damage::Sidecar("iteration = [\n".into()),
    ] {
        let (tensors, toml_text) = (
            std::fs::read(&newest).unwrap(),
            std::fs::read(&sidecar).unwrap(),
        );
        match &damage {
            Damage::Truncate => std::fs::write(&newest, &tensors[..tensors.len() / 3]).unwrap(),
            Damage::Random => std::fs::write(&newest, vec![0x5a; tensors.len()]).unwrap(),
            Damage::Sidecar(text) => std::fs::write(&sidecar, text).unwrap(),
        }
        let back = checkpoints.latest().unwrap().unwrap();
        assert_eq!(back.path, path, "{damage:?}");
        assert_eq!(back.skipped.len(), 1, "{damage:?}");
        assert!(
            back.skipped[0].contains("iter-000005"),
            "{:?}",
            back.skipped
        );
        assert!(!back.skipped[0].contains('\n'), "{:?}", back.skipped);
        std::fs::write(&newest, tensors).unwrap();
        std::fs::write(&sidecar, toml_text).unwrap();
    }
    assert!(checkpoints.latest().unwrap().unwrap().skipped.is_empty());
    // A state that does not fit the network is refused by the learner.
    let mut other = learner(BaselineKind::None);
    let mut state = other.state();
    state.params.pop();
    assert!(other.restore(state).unwrap_err().contains("parameters"));
    let mut state = other.state();
    state.baseline = Baseline::Linear { coefficients: None };
    assert!(other.restore(state).unwrap_err().contains("baseline"));
    std::fs::remove_dir_all(dir).unwrap();
}
