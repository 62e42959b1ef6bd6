use super::*;
use crate::stream_rng;

fn tiny_mlp() -> Network {
    let config = NetworkConfig::Mlp(MlpConfig { hidden: vec![4, 3] });
    Network::new(&config, 5, 3).unwrap()
}

fn tiny_cnn() -> Network {
    let config = NetworkConfig::Cnn(CnnConfig {
        row_width: 3,
        kernel_rows: 2,
        filters: 2,
        hidden: vec![3],
    });
    Network::new(&config, 12, 3).unwrap()
}

/// Parameters and inputs in a range where tanh is neither linear nor saturated.
fn random_params(net: &Network, seed: u64) -> Vec<f64> {
    let mut rng = stream_rng(seed, &[1]);
    (0..net.n_params())
        .map(|_| 1.5 * (2.0 * rng.unit() - 1.0))
        .collect()
}

fn random_inputs(net: &Network, n: usize, seed: u64) -> Vec<f32> {
    let mut rng = stream_rng(seed, &[2]);
    (0..n * net.input_dim())
        .map(|_| [-1.0, 0.0, 1.0][rng.below(3) as usize])
        .collect()
}

fn logits(net: &Network, params: &[f64], inputs: &[f32]) -> Vec<f64> {
    net.forward(params, inputs).logits().to_vec()
}

#[test]
fn parameter_counts_match_the_thesis() {
    let mlp = NetworkConfig::default();
    let cnn = NetworkConfig::Cnn(CnnConfig::default());
    assert_eq!(Network::new(&mlp, 210, 4).unwrap().n_params(), 7380);
    assert_eq!(Network::new(&cnn, 210, 4).unwrap().n_params(), 18820);
    // docs/environments.md Section 4: the FVRS MLPs.
    for (input_dim, params) in [
        (15, 1560),
        (85, 3660),
        (17, 1620),
        (115, 4560),
        (22, 1770),
        (134, 5130),
    ] {
        assert_eq!(Network::new(&mlp, input_dim, 5).unwrap().n_params(), params);
    }
}

#[test]
fn theta_is_the_last_block_and_blocks_tile_the_vector() {
    for net in [
        tiny_mlp(),
        tiny_cnn(),
        Network::new(&NetworkConfig::Cnn(CnnConfig::default()), 210, 4).unwrap(),
    ] {
        let blocks = net.blocks();
        let mut offset = 0;
        for b in blocks {
            assert_eq!(b.offset, offset, "{}", b.name);
            offset += b.len();
        }
        assert_eq!(offset, net.n_params());
        let theta = blocks.last().unwrap();
        assert_eq!(theta.name, "theta");
        assert_eq!(theta.shape, [net.n_features(), net.n_actions()]);
        assert_eq!(net.theta_range(), theta.offset..net.n_params());
    }
}

#[test]
fn init_is_glorot_uniform_with_zero_biases() {
    let net = Network::new(&NetworkConfig::default(), 210, 4).unwrap();
    let params = net.init(&mut stream_rng(5, &[]));
    for b in net.blocks() {
        let values = &params[b.offset..b.offset + b.len()];
        if b.name.ends_with("bias") {
            assert!(values.iter().all(|&v| v == 0.0), "{}", b.name);
        } else {
            let limit = (6.0 / (b.shape[0] + b.shape[1]) as f64).sqrt();
            assert!(values.iter().all(|v| v.abs() <= limit), "{}", b.name);
            let max = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(max > 0.9 * limit, "{} spans its range", b.name);
        }
    }
    assert_eq!(params, net.init(&mut stream_rng(5, &[])));
    assert_ne!(params, net.init(&mut stream_rng(6, &[])));
}

#[test]
fn a_theta_limit_changes_only_theta_and_keeps_it_in_range() {
    let net = Network::new(&NetworkConfig::default(), 210, 4).unwrap();
    let glorot = net.init(&mut stream_rng(5, &[]));
    let small = net.init_with_theta_limit(&mut stream_rng(5, &[]), Some(0.1));
    let theta = net.theta_range();
    assert_eq!(
        glorot[..theta.start],
        small[..theta.start],
        "the body is the same"
    );
    let values = &small[theta.clone()];
    assert!(values.iter().all(|v| v.abs() <= 0.1));
    let max = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(max > 0.09, "theta spans its range");
    assert_ne!(glorot[theta.clone()], small[theta]);
}

#[test]
fn jvp_matches_finite_differences_of_the_logits() {
    for net in [tiny_mlp(), tiny_cnn()] {
        let params = random_params(&net, 1);
        let inputs = random_inputs(&net, 9, 1);
        let mut rng = stream_rng(3, &[]);
        let v: Vec<f64> = (0..net.n_params()).map(|_| rng.unit() - 0.5).collect();
        let mut fwd = net.forward(&params, &inputs);
        let mut jv = vec![0.0; 9 * net.n_actions()];
        fwd.jvp(&v, &mut jv);
        let eps = 1e-6;
        let shifted = |sign: f64| -> Vec<f64> {
            let p: Vec<f64> = params
                .iter()
                .zip(&v)
                .map(|(p, d)| p + sign * eps * d)
                .collect();
            logits(&net, &p, &inputs)
        };
        let (plus, minus) = (shifted(1.0), shifted(-1.0));
        for i in 0..jv.len() {
            let fd = (plus[i] - minus[i]) / (2.0 * eps);
            assert!(
                (fd - jv[i]).abs() < 1e-7 * (1.0 + fd.abs()),
                "{i}: fd {fd} vs jvp {}",
                jv[i]
            );
        }
    }
}

#[test]
fn vjp_matches_finite_differences_coordinate_by_coordinate() {
    for net in [tiny_mlp(), tiny_cnn()] {
        let params = random_params(&net, 2);
        let inputs = random_inputs(&net, 7, 2);
        let mut rng = stream_rng(4, &[]);
        let cot: Vec<f64> = (0..7 * net.n_actions()).map(|_| rng.unit() - 0.5).collect();
        let grad = net.forward(&params, &inputs).vjp(&cot);
        // f(params) = sum_i c_i . z_i, whose gradient is sum_i J_i^T c_i.
        let f = |p: &[f64]| -> f64 {
            logits(&net, p, &inputs)
                .iter()
                .zip(&cot)
                .map(|(z, c)| z * c)
                .sum()
        };
        let eps = 1e-6;
        for k in 0..net.n_params() {
            let mut p = params.clone();
            p[k] += eps;
            let up = f(&p);
            p[k] -= 2.0 * eps;
            let down = f(&p);
            let fd = (up - down) / (2.0 * eps);
            assert!(
                (fd - grad[k]).abs() < 1e-7 * (1.0 + fd.abs()),
                "param {k}: fd {fd} vs vjp {}",
                grad[k]
            );
        }
    }
}

#[test]
fn forward_probabilities_match_the_softmax_of_finite_difference_checked_logits() {
    for net in [tiny_mlp(), tiny_cnn()] {
        let params = random_params(&net, 3);
        let inputs = random_inputs(&net, 5, 3);
        let fwd = net.forward(&params, &inputs);
        let a = net.n_actions();
        for (z, p) in fwd.logits().chunks(a).zip(fwd.probs().chunks(a)) {
            let sum: f64 = z.iter().map(|v| v.exp()).sum();
            for (zi, pi) in z.iter().zip(p) {
                assert!((zi.exp() / sum - pi).abs() < 1e-14);
            }
        }
    }
}

#[test]
fn the_row_kernel_agrees_with_the_batched_forward() {
    for net in [
        tiny_mlp(),
        tiny_cnn(),
        Network::new(&NetworkConfig::Cnn(CnnConfig::default()), 210, 4).unwrap(),
    ] {
        let params = net.init(&mut stream_rng(7, &[]));
        let inputs = random_inputs(&net, 300, 7);
        let fwd = net.forward(&params, &inputs);
        let mut scratch = net.row_scratch();
        let mut probs = vec![0.0; 300 * net.n_actions()];
        net.probabilities_batch(&params, &inputs, &mut scratch, &mut probs);
        for (a, b) in probs.iter().zip(fwd.probs()) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }
}

#[test]
fn a_states_probabilities_are_bit_identical_in_batches_of_1_7_and_64() {
    for net in [
        Network::new(&NetworkConfig::default(), 210, 4).unwrap(),
        Network::new(&NetworkConfig::Cnn(CnnConfig::default()), 210, 4).unwrap(),
    ] {
        let params = net.init(&mut stream_rng(8, &[]));
        let inputs = random_inputs(&net, 64, 8);
        let (d, a) = (net.input_dim(), net.n_actions());
        let mut scratch = net.row_scratch();
        let mut in_64 = vec![0.0; 64 * a];
        net.probabilities_batch(&params, &inputs, &mut scratch, &mut in_64);
        // State 5 alone, and as row 3 of a batch of 7 that starts at state 2.
        let mut alone = vec![0.0; a];
        net.probabilities_batch(
            &params,
            &inputs[5 * d..6 * d],
            &mut net.row_scratch(),
            &mut alone,
        );
        let mut in_7 = vec![0.0; 7 * a];
        net.probabilities_batch(&params, &inputs[2 * d..9 * d], &mut scratch, &mut in_7);
        assert_eq!(alone, in_64[5 * a..6 * a]);
        assert_eq!(alone, in_7[3 * a..4 * a]);
    }
}

#[test]
fn batched_results_do_not_depend_on_the_thread_count() {
    let net = Network::new(&NetworkConfig::default(), 134, 5).unwrap();
    let params = net.init(&mut stream_rng(9, &[]));
    let inputs = random_inputs(&net, 1000, 9);
    let cot: Vec<f64> = (0..1000 * 5)
        .map(|i| ((i * 7919) % 13) as f64 - 6.0)
        .collect();
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut fwd = net.forward(&params, &inputs);
                let mut jv = vec![0.0; 5000];
                fwd.jvp(&params, &mut jv);
                (fwd.probs().to_vec(), jv, fwd.vjp(&cot))
            })
    };
    assert_eq!(run(1), run(2));
    assert_eq!(run(1), run(3));
}

#[test]
fn shapes_that_cannot_work_are_refused() {
    let cnn = |row_width, kernel_rows| {
        NetworkConfig::Cnn(CnnConfig {
            row_width,
            kernel_rows,
            ..CnnConfig::default()
        })
    };
    assert!(
        Network::new(&cnn(13, 2), 210, 4)
            .unwrap_err()
            .to_string()
            .contains("row_width")
    );
    assert!(
        Network::new(&cnn(14, 16), 210, 4)
            .unwrap_err()
            .to_string()
            .contains("kernel_rows")
    );
    let empty = NetworkConfig::Mlp(MlpConfig { hidden: vec![] });
    assert!(Network::new(&empty, 10, 4).is_err());
    assert!(Network::new(&NetworkConfig::default(), 10, 1).is_err());
}

#[test]
fn the_config_section_reads_from_toml() {
    let cnn: NetworkConfig = toml::from_str("kind = \"cnn\"\nfilters = 20\n").unwrap();
    assert_eq!(cnn, NetworkConfig::Cnn(CnnConfig::default()));
    let mlp: NetworkConfig = toml::from_str("kind = \"mlp\"\nhidden = [64, 64]\n").unwrap();
    assert_eq!(
        mlp,
        NetworkConfig::Mlp(MlpConfig {
            hidden: vec![64, 64]
        })
    );
    assert!(toml::from_str::<NetworkConfig>("kind = \"mlp\"\nlayers = 2\n").is_err());
}

#[test]
fn a_selection_of_a_batch_is_bit_identical_to_evaluating_its_states_anew() {
    for net in [
        Network::new(&NetworkConfig::default(), 134, 5).unwrap(),
        Network::new(&NetworkConfig::Cnn(CnnConfig::default()), 210, 4).unwrap(),
        tiny_cnn(),
    ] {
        let (d, a, p) = (net.input_dim(), net.n_actions(), net.n_params());
        let params = random_params(&net, 3);
        // More than one chunk, and a selection that spans them, with a repeat.
        let n = 3 * CHUNK + 17;
        let inputs = random_inputs(&net, n, 4);
        let full = net.forward(&params, &inputs);
        let picks: Vec<usize> = (0..40).map(|k| (k * 977 + 13) % n).chain([5, 5]).collect();
        let mut rows = vec![0.0f32; picks.len() * d];
        for (k, &i) in picks.iter().enumerate() {
            rows[k * d..(k + 1) * d].copy_from_slice(&inputs[i * d..(i + 1) * d]);
        }
        let mut anew = net.forward(&params, &rows);
        let mut picked = full.select(&picks);
        assert_eq!(picked.len(), picks.len());
        assert_eq!(picked.logits(), anew.logits());
        assert_eq!(picked.probs(), anew.probs());
        let v = random_params(&net, 5);
        let (mut u1, mut u2) = (vec![0.0; picks.len() * a], vec![0.0; picks.len() * a]);
        picked.jvp(&v, &mut u1);
        anew.jvp(&v, &mut u2);
        assert_eq!(u1, u2);
        let cot: Vec<f64> = (0..picks.len() * a).map(|i| (i % 7) as f64 - 3.0).collect();
        let g = picked.vjp(&cot);
        assert_eq!(g.len(), p);
        assert_eq!(g, anew.vjp(&cot));
    }
}

/// The forward pass other languages must reproduce: `python/tests/fixtures/networks.json`
/// holds, for a small MLP and a small CNN, parameters, inputs and the probabilities
/// [`Network::probabilities`] gives (the Python package's forward pass is tested against
/// it). This test fails when the file no longer matches; `COPS_WRITE_FIXTURES=1` rewrites it.
#[test]
fn the_forward_pass_fixture_for_other_languages_is_current() {
    let list =
        |v: &mut dyn Iterator<Item = String>| format!("[{}]", v.collect::<Vec<_>>().join(", "));
    let mut entries = Vec::new();
    for (net, config) in [
        (tiny_mlp(), r#"{"kind": "mlp", "hidden": [4, 3]}"#),
        (
            tiny_cnn(),
            r#"{"kind": "cnn", "row_width": 3, "kernel_rows": 2, "filters": 2, "hidden": [3]}"#,
        ),
    ] {
        let params = random_params(&net, 5);
        let inputs = random_inputs(&net, 4, 6);
        let mut scratch = net.row_scratch();
        let rows: Vec<String> = inputs
            .chunks_exact(net.input_dim())
            .map(|x| {
                let mut p = vec![0.0; net.n_actions()];
                net.probabilities(&params, x, &mut scratch, &mut p);
                list(&mut p.iter().map(|v| format!("{v:?}")))
            })
            .collect();
        entries.push(format!(
            "{{\"network\": {config}, \"input_dim\": {}, \"n_actions\": {},\n \"params\": {},\n \"inputs\": {},\n \"probs\": [{}]}}",
            net.input_dim(),
            net.n_actions(),
            list(&mut params.iter().map(|v| format!("{v:?}"))),
            list(&mut inputs.chunks_exact(net.input_dim()).map(|x| list(&mut x.iter().map(|v| format!("{v:?}"))))),
            rows.join(", ")
        ));
    }
    let text = format!("[\n{}\n]\n", entries.join(",\n"));
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../python/tests/fixtures/networks.json");
    if std::env::var_os("COPS_WRITE_FIXTURES").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &text).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == text,
        "{} is not what the network computes now: rerun with COPS_WRITE_FIXTURES=1",
        path.display()
    );
}
