use std::collections::HashMap;

use proptest::prelude::*;

use super::cts::{Cts, Prior};
use super::*;
use protocol::{NO_OBSERVATION, SymbolSpec};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
}

fn assert_recoding(tree: &mut Cts, context: &[u32], x: u32, before: f64, after: f64) {
    let g = tree.update(context, x);
    assert!(
        close(g.before, before) && close(g.after, after),
        "{x} after {context:?}: got ({}, {}), want ({before}, {after})",
        g.before,
        g.after
    );
}

#[test]
fn depth_0_is_the_dirichlet_estimator_under_either_prior() {
    // Perks, K = 3: rho = (n_x + 1/3) / (n + 1).
    let mut perks = Cts::new(0, 3, Prior::Perks, 10);
    assert_recoding(&mut perks, &[], 0, 1.0 / 3.0, 2.0 / 3.0);
    assert_recoding(&mut perks, &[], 0, 2.0 / 3.0, 7.0 / 9.0);
    assert_recoding(&mut perks, &[], 1, 1.0 / 9.0, 1.0 / 3.0);
    // KT, K = 3: rho = (n_x + 1/2) / (n + 3/2).
    let mut kt = Cts::new(0, 3, Prior::Kt, 10);
    assert_recoding(&mut kt, &[], 0, 1.0 / 3.0, 0.6);
    assert_recoding(&mut kt, &[], 0, 0.6, 2.5 / 3.5);
    assert_recoding(&mut kt, &[], 2, 0.5 / 3.5, 1.5 / 4.5);
}

#[test]
fn depth_1_and_2_match_the_recursion_worked_by_hand() {
    // Depth 1, Perks, K = 3. t = 1: every node fresh, the switch rate 1/2 leaves the weights
    // at 1/2 each. t = 2, a new context: the root's estimator says 2/3, the new leaf 1/3;
    // stay' = (2/3 * 1/3 + 1/3 * 1/6) / (1/2) = 5/9, split' = 4/9, and after learning
    // 5/9 * 7/9 + 4/9 * 2/3 = 59/81.
    let mut d1 = Cts::new(1, 3, Prior::Perks, 100);
    assert_recoding(&mut d1, &[0], 0, 1.0 / 3.0, 2.0 / 3.0);
    assert_recoding(&mut d1, &[1], 0, 0.5, 59.0 / 81.0);
    // Depth 2: the middle node repeats depth 1's second step (1/2 -> 59/81); the root mixes
    // its 2/3 with that 1/2: 7/12, weights 11/21 and 10/21, after 11/21 * 7/9 + 10/21 * 59/81.
    let mut d2 = Cts::new(2, 3, Prior::Perks, 100);
    assert_recoding(&mut d2, &[0, 0], 0, 1.0 / 3.0, 2.0 / 3.0);
    assert_recoding(&mut d2, &[0, 1], 0, 7.0 / 12.0, 1283.0 / 1701.0);
    // KT, depth 1: t = 2 with the root at 3/4... (n_x + 1/2) / (n + 1) for K = 2, the leaf 1/2.
    // mixture 1/2 * 3/4 + 1/2 * 1/2 = 5/8; stay' = (2/3 * 3/8 + 1/3 * 1/4) / (5/8) = 8/15,
    // split' = 7/15; after 8/15 * 5/6 + 7/15 * 3/4 = 4/9 + 7/20.
    let mut kt = Cts::new(1, 2, Prior::Kt, 100);
    assert_recoding(&mut kt, &[0], 1, 0.5, 0.75);
    assert_recoding(&mut kt, &[1], 1, 5.0 / 8.0, 4.0 / 9.0 + 7.0 / 20.0);
}

/// The recursion as the paper writes it, in log space with unnormalised weights, nodes made
/// on every visit: the reference the normalised linear-space tree must agree with.
struct LogSpaceReference {
    depth: usize,
    k: f64,
    a: f64,
    time: f64,
    /// Per context prefix: counts, log stay, log split.
    nodes: HashMap<Vec<u32>, (HashMap<u32, f64>, f64, f64)>,
}

fn log_add(a: f64, b: f64) -> f64 {
    let (hi, lo) = if a >= b { (a, b) } else { (b, a) };
    hi + (lo - hi).exp().ln_1p()
}

impl LogSpaceReference {
    fn new(depth: usize, k: u32, prior: Prior) -> Self {
        Self {
            depth,
            k: f64::from(k),
            a: prior.per_symbol(k),
            time: 0.0,
            nodes: HashMap::new(),
        }
    }

    fn estimate(&self, key: &[u32], x: u32) -> f64 {
        let (counts, ..) = &self.nodes[key];
        let n: f64 = counts.values().sum();
        ((counts.get(&x).copied().unwrap_or(0.0) + self.a) / (n + self.k * self.a)).ln()
    }

    /// The node's predictive log-probability of x: (stay rho + split z) / (stay + split).
    fn predict(&self, key: &[u32], context: &[u32], x: u32) -> f64 {
        let est = self.estimate(key, x);
        if key.len() == self.depth {
            return est;
        }
        let mut child = key.to_vec();
        child.push(context[key.len()]);
        let z = if self.nodes.contains_key(&child) {
            self.predict(&child, context, x)
        } else {
            -self.k.ln()
        };
        let (_, stay, split) = self.nodes[key];
        log_add(stay + est, split + z) - log_add(stay, split)
    }

    fn update(&mut self, context: &[u32], x: u32) -> (f64, f64) {
        self.time += 1.0;
        for d in 0..=self.depth {
            let leaf = d == self.depth;
            self.nodes.entry(context[..d].to_vec()).or_insert_with(|| {
                let (stay, split) = if leaf {
                    (0.0, f64::NEG_INFINITY)
                } else {
                    (0.5f64.ln(), 0.5f64.ln())
                };
                (HashMap::new(), stay, split)
            });
        }
        let before = self.predict(&[], context, x);
        // Bottom-up, each node's weights from its old values and the old predictions.
        let mut old: Vec<(f64, f64)> = Vec::new();
        for d in 0..=self.depth {
            let key = &context[..d];
            let z = if d < self.depth {
                self.predict(&context[..=d], context, x)
            } else {
                f64::NEG_INFINITY
            };
            old.push((self.estimate(key, x), z));
        }
        let (keep, switch) = (
            (self.time / (self.time + 1.0)).ln(),
            (1.0 / (self.time + 1.0)).ln(),
        );
        for d in 0..=self.depth {
            let (est, z) = old[d];
            let node = self.nodes.get_mut(&context[..d]).unwrap();
            *node.0.entry(x).or_insert(0.0) += 1.0;
            if d < self.depth {
                let (stay, split) = (node.1, node.2);
                node.1 = log_add(keep + stay + est, switch + split + z);
                node.2 = log_add(keep + split + z, switch + stay + est);
            }
        }
        (before, self.predict(&[], context, x))
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn the_tree_agrees_with_the_papers_log_space_recursion(
        depth in 0usize..4,
        k in 2u32..6,
        kt in any::<bool>(),
        steps in proptest::collection::vec((proptest::collection::vec(0u32..3, 4), 0u32..6), 1..120),
    ) {
        let prior = if kt { Prior::Kt } else { Prior::Perks };
        let mut tree = Cts::new(depth, k, prior, 1 << 20);
        let mut reference = LogSpaceReference::new(depth, k, prior);
        for (context, x) in steps {
            let x = x % k;
            let g = tree.update(&context, x);
            let (before, after) = reference.update(&context, x);
            let (b, a) = (g.before.ln(), g.after.ln());
            prop_assert!((b - before).abs() < 1e-9 && (a - after).abs() < 1e-9,
                "({b}, {a}) against the reference's ({before}, {after})");
        }
    }

    #[test]
    fn learning_never_lowers_the_probability_of_what_was_learnt(
        depth in 0usize..4,
        k in 2u32..9,
        kt in any::<bool>(),
        steps in proptest::collection::vec((proptest::collection::vec(0u32..3, 4), 0u32..9), 1..300),
    ) {
        let prior = if kt { Prior::Kt } else { Prior::Perks };
        let mut tree = Cts::new(depth, k, prior, 1 << 20);
        for (context, x) in steps {
            let g = tree.update(&context, x % k);
            prop_assert!(g.after >= g.before * (1.0 - 1e-12), "rho' {} < rho {}", g.after, g.before);
        }
    }

    #[test]
    fn predictions_sum_to_one_in_seen_and_unseen_contexts(
        depth in 0usize..4,
        budget in 1usize..40,
        steps in proptest::collection::vec((proptest::collection::vec(0u32..3, 4), 0u32..5), 0..200),
        probe in proptest::collection::vec(0u32..4, 4),
    ) {
        let mut tree = Cts::new(depth, 5, Prior::Perks, budget);
        for (context, x) in &steps {
            tree.update(context, *x);
        }
        prop_assert!(tree.nodes() <= budget);
        for context in steps.iter().map(|(c, _)| c.clone()).chain([probe]) {
            let total: f64 = (0..5).map(|x| tree.log_prob(&context, x).exp()).sum();
            prop_assert!((total - 1.0).abs() < 1e-12, "sums to {total}");
        }
    }
}

#[test]
fn a_query_gives_what_the_next_update_reports_as_before() {
    let mut tree = Cts::new(3, 4, Prior::Perks, 1000);
    let mut seed = 7u64;
    for _ in 0..500 {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let context = [
            (seed >> 33) as u32 % 3,
            (seed >> 40) as u32 % 3,
            (seed >> 50) as u32 % 3,
        ];
        let x = (seed >> 60) as u32 % 4;
        let asked = tree.log_prob(&context, x);
        let g = tree.update(&context, x);
        assert_eq!(asked, g.before.ln());
        assert_eq!(tree.log_prob(&context, x), g.after.ln());
    }
}

#[test]
fn the_pseudocount_of_a_count_model_is_its_count() {
    // Depth 0 is a Dirichlet estimator; its pseudocount is the count plus the prior's
    // pseudo-observations: n + a.
    for prior in [Prior::Perks, Prior::Kt] {
        let mut tree = Cts::new(0, 4, prior, 1);
        let a = prior.per_symbol(4);
        for n in 0..50u32 {
            let g = tree.update(&[], 2);
            let want = f64::from(n) + a;
            assert!(
                (pseudocount(g.before.ln(), g.after.ln()) - want).abs() < 1e-9 * (1.0 + want),
                "{prior:?} after {n}: {}",
                pseudocount(g.before.ln(), g.after.ln())
            );
            tree.update(&[], n % 2); // other symbols do not count
        }
    }
}

#[test]
fn a_tree_at_its_budget_stops_growing_and_counts_what_it_refused() {
    let mut tree = Cts::new(4, 3, Prior::Perks, 10);
    for i in 0..200u32 {
        tree.update(&[i % 3, (i / 3) % 3, (i / 9) % 3, (i / 27) % 3], i % 2);
    }
    assert_eq!(tree.nodes(), 10);
    assert!(tree.refused() > 0);
}

fn spec(id: &str, input_dim: usize, n_actions: usize, symbols: SymbolSpec) -> EnvSpec {
    EnvSpec {
        id: id.into(),
        input_dim,
        n_actions,
        discount: 0.95,
        horizon: Some(35),
        reward_scale: 0.1,
        options: String::new(),
        symbols,
    }
}

/// FVRS(5,7) noise as its spec declares it: 7-bit readings, no actions shown, 15 rows, the
/// robot's cell fully observed.
fn fvrs_spec() -> EnvSpec {
    spec(
        "fvrs-5-7-noise",
        115,
        5,
        SymbolSpec {
            observations: 128,
            visible: 25,
            window: 15,
            actions_shown: false,
        },
    )
}

/// One step of a made-up batch: (observation, visible, action).
type StepSymbols = (u32, u32, u32);

/// A batch of `episodes`, each a list of steps (inputs are not read by the models).
fn batch_of(episodes: &[Vec<StepSymbols>]) -> IterationBatch {
    let mut b = IterationBatch {
        input_dim: 1,
        n_actions: 16,
        ..IterationBatch::default()
    };
    for steps in episodes {
        b.episode_starts.push(b.len());
        b.terminated.push(true);
        for &(obs, visible, action) in steps {
            b.inputs.push(0.0);
            b.actions.push(action);
            b.rewards.push(0.0);
            b.behaviour_probs.push(1.0);
            b.observations.push(obs);
            b.visible.push(visible);
        }
    }
    b
}

#[test]
fn the_window_rebuilds_the_rows_the_inputs_held() {
    // FVRS: the newest reading first, the one before it, then empty rows; no actions.
    let fvrs = Window::of(&fvrs_spec()).unwrap();
    assert_eq!((fvrs.rows, fvrs.obs_bits(), fvrs.positions()), (15, 7, 25));
    let b = batch_of(&[
        vec![(0b101_0011, 16, 2), (0, 17, 1), (5, 3, 0)],
        vec![(9, 2, 4)],
    ]);
    let rows = fvrs.rows_of(&b);
    assert_eq!(rows.len(), 4);
    let row = |t: usize, r: usize| rows[t][r];
    assert!(row(1, 0).filled && row(1, 0).obs == 0 && row(1, 0).action == 0);
    assert!(row(1, 1).filled && row(1, 1).obs == 0b101_0011);
    assert!(!row(1, 2).filled);
    // A new episode starts with an empty window.
    assert!(row(3, 0).filled && row(3, 0).obs == 9 && !row(3, 1).filled);

    // Pocman: each row shows the action that led to it, none for the reset observation.
    let pocman = Window::of(&spec(
        "pocman",
        210,
        4,
        SymbolSpec {
            observations: 1024,
            visible: 0,
            window: 15,
            actions_shown: true,
        },
    ))
    .unwrap();
    assert_eq!((pocman.obs_bits(), pocman.row_actions), (10, 4));
    let b = batch_of(&[vec![(0xA0, 0, 2), (0, 0, 3), (7, 0, 1)]]);
    let rows = pocman.rows_of(&b);
    assert_eq!((rows[0][0].obs, rows[0][0].action), (0xA0, 4));
    assert_eq!((rows[2][0].obs, rows[2][0].action), (7, 3));
    assert_eq!((rows[2][1].obs, rows[2][1].action), (0, 2));
    assert_eq!((rows[2][2].obs, rows[2][2].action), (0xA0, 4));

    // RockSample: nothing observed at reset (an empty row, as its all-zero input row was),
    // then Check's result with the action that led to it; 3 symbols take 2 bits.
    let rs = Window::of(&spec(
        "rocksample-5-7",
        205,
        12,
        SymbolSpec {
            observations: 3,
            visible: 25,
            window: 15,
            actions_shown: true,
        },
    ))
    .unwrap();
    assert_eq!(rs.obs_bits(), 2);
    let b = batch_of(&[vec![(NO_OBSERVATION, 2, 8), (1, 2, 0), (0, 7, 1)]]);
    let rows = rs.rows_of(&b);
    assert!(!rows[0][0].filled);
    assert_eq!(
        (rows[1][0].obs, rows[1][0].action, rows[1][0].filled),
        (1, 8, true)
    );
    assert!(!rows[1][1].filled);
    assert_eq!((rs.bit(2, 0), rs.bit(2, 1)), (0, 1));

    // No symbols declared: nothing to model, and the error names the env.
    let plain = Window::of(&spec("custom:tiger", 3, 3, SymbolSpec::default()));
    assert!(plain.unwrap_err().contains("custom:tiger"));
}

fn config(model: ModelKind) -> ExplorationConfig {
    ExplorationConfig {
        model,
        ..ExplorationConfig::default()
    }
}

#[test]
fn a_history_seen_again_earns_less_bonus_in_either_model() {
    for model in [ModelKind::CtsTimestep, ModelKind::FacCts] {
        let mut m = Exploration::new(&config(model), &fvrs_spec())
            .unwrap()
            .unwrap();
        // Three one-step episodes at reading 3 in cell 2, then a new history: 3, 3, 100.
        let a = vec![(3, 2, 0)];
        let b = vec![(3, 24, 0), (3, 24, 0), (100, 24, 0)];
        let (mut bonus, metrics) = m.bonuses(&batch_of(&[a.clone(), a.clone(), a, b]));
        bonus.drain(3..5);
        assert!(
            bonus[0] > bonus[1] && bonus[1] > bonus[2],
            "{model:?}: {bonus:?}"
        );
        assert!(
            bonus[3] > bonus[2],
            "{model:?}: a new history earns more: {bonus:?}"
        );
        assert!(metrics.nodes > 0);
        assert_eq!(metrics.bonus_max, bonus.iter().copied().fold(0.0, f64::max));
    }
}

#[test]
fn options_without_a_model_and_bad_values_are_one_line_errors() {
    let bad = [
        ExplorationConfig {
            c: Some(0.1),
            ..config(ModelKind::None)
        },
        ExplorationConfig {
            prior: Some(Prior::Kt),
            ..config(ModelKind::None)
        },
        ExplorationConfig {
            c: Some(-1.0),
            ..config(ModelKind::FacCts)
        },
        ExplorationConfig {
            c: Some(f64::NAN),
            ..config(ModelKind::FacCts)
        },
        ExplorationConfig {
            node_budget: Some(0),
            ..config(ModelKind::CtsTimestep)
        },
        ExplorationConfig {
            depth: Some(16),
            ..config(ModelKind::CtsTimestep)
        },
    ];
    for c in bad {
        let e = c.validate().unwrap_err();
        assert!(e.starts_with("[exploration] ") && !e.contains('\n'), "{e}");
    }
    let plain = spec("custom:tiger", 3, 3, SymbolSpec::default());
    let custom = Exploration::new(&config(ModelKind::FacCts), &plain);
    let e = custom.unwrap_err();
    assert!(
        e.contains("custom:tiger") && e.contains("declares no observation symbols"),
        "{e}"
    );
    assert!(
        Exploration::new(&config(ModelKind::None), &plain)
            .unwrap()
            .is_none()
    );
}

/// FAC-CTS' rho and rho' are every row's probability under the tree before any of a
/// history's updates and after all of them, as written out here from the trees' own queries
/// (docs/algorithms.md Section 6.3). The chain form (each row's before and after around its
/// own update), which the first version used, gave bonuses a median 29 % and at the 95th
/// percentile 2.7 times off these: a history repeats its rows' symbols, and the chain counts
/// the gain of each repeat once, not once per row.
#[test]
fn fac_cts_bonuses_are_the_exact_pseudocounts_of_the_whole_history() {
    let mut model = Exploration::new(&config(ModelKind::FacCts), &fvrs_spec())
        .unwrap()
        .unwrap();
    let mut seed = 11u64;
    let mut next = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 33) as u32
    };
    // Episodes of 35 steps: a window sliding over readings that mostly repeat (a rock's
    // reading is its type most of the time).
    let mut batch = |episodes: usize| -> IterationBatch {
        let all: Vec<Vec<StepSymbols>> = (0..episodes)
            .map(|_| {
                let types = next() % 128;
                (0..35)
                    .map(|_| {
                        let reading = if next() % 4 == 0 { next() % 128 } else { types };
                        (reading, next() % 25, 0)
                    })
                    .collect()
            })
            .collect();
        batch_of(&all)
    };
    for _ in 0..5 {
        model.bonuses(&batch(29));
    }
    let b = batch(9);
    let (ours, _) = model.clone().bonuses(&b);
    // The exact form, one history at a time.
    let mut exact = Vec::new();
    let every_row = model.window.rows_of(&b);
    for (rows, &position) in every_row.iter().zip(&b.visible) {
        let mut items: Vec<Vec<(Vec<u32>, u32)>> = Vec::new();
        for f in &model.factors {
            let mut list = Vec::new();
            match f.target {
                Target::Position => list.push((vec![], position)),
                Target::Bit(j) => {
                    for r in (0..15).rev().filter(|&r| rows[r].filled) {
                        let mut context: Vec<u32> = (1..=model.depth)
                            .map(|d| {
                                rows.get(r + d)
                                    .filter(|o| o.filled)
                                    .map_or(2, |o| model.window.bit(o.obs, j))
                            })
                            .collect();
                        context.extend((0..j).rev().map(|b| model.window.bit(rows[r].obs, b)));
                        list.push((context, model.window.bit(rows[r].obs, j)));
                    }
                }
                _ => unreachable!("FAC-CTS has only bits and the position"),
            }
            items.push(list);
        }
        let sum = |m: &Exploration| -> f64 {
            m.factors
                .iter()
                .zip(&items)
                .map(|(f, list)| {
                    list.iter()
                        .map(|(c, x)| f.tree.log_prob(c, *x))
                        .sum::<f64>()
                })
                .sum()
        };
        let before = sum(&model);
        for (f, list) in model.factors.iter_mut().zip(&items) {
            for (c, x) in list {
                f.tree.update(c, *x);
            }
        }
        let after = sum(&model);
        exact.push(DEFAULT_C / (pseudocount(before, after) + 0.01).sqrt());
    }
    for (i, (o, e)) in ours.iter().zip(&exact).enumerate() {
        assert!((o / e - 1.0).abs() < 1e-9, "step {i}: {o} against {e}");
    }
}
