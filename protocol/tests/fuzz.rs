//! Arbitrary and mutated wire input for every parser and validator a learner or an actor
//! runs on what another process sent: batch headers and arrays, work answers, spec
//! announcements, run descriptions, network sizes. The property each time: no panic, and
//! whatever is accepted is well-formed; what is refused says which field.

use proptest::prelude::*;
use protocol::batch::SlotBatchView;
use protocol::transport::RunDescription;
use protocol::transport::iceoryx::{
    ANSWER_SHUTDOWN, ANSWER_WAIT, ANSWER_WORK, BatchHeader, MAX_ENV_ID, MAX_ENV_OPTIONS,
    SpecMessage, WorkAnswerMessage, batch_view,
};
use protocol::{EnvSpec, NO_OBSERVATION, Network, NetworkConfig, SymbolSpec};

/// Cases per property: the parsers are cheap, so many.
fn cases() -> ProptestConfig {
    ProptestConfig {
        cases: 2000,
        ..ProptestConfig::default()
    }
}

/// The symbols [`encode`]'s batches declare.
const SYMBOLS: SymbolSpec = SymbolSpec {
    observations: 3,
    visible: 0,
    window: 2,
    actions_shown: true,
};

/// A well-formed batch: `lengths` episodes of those many steps, laid out as the wire
/// protocol says (arrays in fixed order, each starting on an 8-byte word).
fn encode(lengths: &[usize], input_dim: usize, n_actions: usize) -> (BatchHeader, Vec<u64>) {
    let n: usize = lengths.iter().sum();
    let words = |bytes: usize| bytes.div_ceil(8);
    let sizes = [
        words(n * input_dim * 4),
        words(n * 4),
        words(n * 4),
        words(n),
        words(n),
        words(n * 4),
        words(lengths.len() * 4),
        words(n * 4),
        words(n * 4),
    ];
    let mut offsets = [0u64; 9];
    let mut at = 0;
    for (o, s) in offsets.iter_mut().zip(sizes) {
        *o = at as u64;
        at += s;
    }
    let mut bytes = vec![0u8; at * 8];
    let mut put = |array: usize, index: usize, value: &[u8]| {
        let start = offsets[array] as usize * 8 + index * value.len();
        bytes[start..start + value.len()].copy_from_slice(value);
    };
    let mut t = 0;
    for (e, &len) in lengths.iter().enumerate() {
        put(6, e, &(t as u32).to_le_bytes());
        for k in 0..len {
            for i in 0..input_dim {
                put(0, t * input_dim + i, &0.5f32.to_le_bytes());
            }
            put(1, t, &((t % n_actions) as u32).to_le_bytes());
            put(2, t, &(-1.0f32).to_le_bytes());
            put(3, t, &[u8::from(k + 1 == len)]);
            put(4, t, &[0]);
            put(5, t, &0.5f32.to_le_bytes());
            put(
                7,
                t,
                &((t % SYMBOLS.observations as usize) as u32).to_le_bytes(),
            );
            put(8, t, &0u32.to_le_bytes());
            t += 1;
        }
    }
    let header = BatchHeader {
        protocol_version: protocol::transport::iceoryx::PROTOCOL_VERSION,
        n_steps: n as u64,
        n_episodes: lengths.len() as u64,
        input_dim: input_dim as u32,
        n_actions: n_actions as u32,
        offsets,
        ..BatchHeader::default()
    };
    let payload = bytes
        .chunks(8)
        .map(|c| u64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    (header, payload)
}

/// What a batch that passed validation must be.
fn assert_well_formed(view: &SlotBatchView<'_>) {
    let n = view.n_steps();
    assert!(n > 0);
    assert_eq!(view.inputs.len(), n * view.input_dim);
    assert!(view.actions.iter().all(|&a| (a as usize) < view.n_actions));
    assert!(view.rewards.iter().all(|r| r.is_finite()));
    assert!(view.behaviour_probs.iter().all(|&p| p > 0.0 && p <= 1.0));
    assert_eq!(view.episode_starts.first(), Some(&0));
    for e in 0..view.n_episodes() {
        let last = view.episode(e).end - 1;
        assert!(view.terminated[last] + view.truncated[last] == 1);
    }
    assert_eq!(view.observations.len(), n);
    assert_eq!(view.visible.len(), n);
}

fn header_strategy() -> impl Strategy<Value = BatchHeader> {
    (
        (0u64..80, 0u64..20, 0u32..6, 0u32..5),
        prop::array::uniform9(prop_oneof![0u64..200, any::<u64>()]),
    )
        .prop_map(
            |((n_steps, n_episodes, input_dim, n_actions), offsets)| BatchHeader {
                n_steps,
                n_episodes,
                input_dim,
                n_actions,
                offsets,
                ..BatchHeader::default()
            },
        )
}

proptest! {
    #![proptest_config(cases())]

    /// Any header over any words: reading never goes out of bounds, and validation either
    /// refuses or hands over a well-formed batch.
    #[test]
    fn any_header_over_any_words_is_refused_or_well_formed(
        header in header_strategy(),
        words in prop::collection::vec(any::<u64>(), 0..300),
    ) {
        let view = batch_view(&header, &words);
        if view.validate().is_ok() {
            assert_well_formed(&view);
        }
    }

    /// A good batch with one header field or some payload bits changed: refused with the
    /// kind of error that names what broke, or still well-formed.
    #[test]
    fn a_mutated_good_batch_is_refused_or_still_well_formed(
        lengths in prop::collection::vec(1usize..6, 1..5),
        input_dim in 1usize..4,
        n_actions in 2usize..5,
        field in 0usize..5,
        value in any::<u64>(),
        flips in prop::collection::vec((any::<prop::sample::Index>(), 0u32..64), 0..4),
    ) {
        let (mut header, mut words) = encode(&lengths, input_dim, n_actions);
        prop_assert_eq!(batch_view(&header, &words).validate(), Ok(()));
        match field {
            0 => header.n_steps = value % 64,
            1 => header.n_episodes = value % 16,
            2 => header.input_dim = (value % 8) as u32,
            3 => header.offsets[(value % 9) as usize] = value % 128,
            _ => {}
        }
        for (index, bit) in flips {
            let i = index.index(words.len());
            words[i] ^= 1 << bit;
        }
        let view = batch_view(&header, &words);
        match view.validate() {
            Ok(()) => {
                assert_well_formed(&view);
                // Symbols: in the alphabet, "none" only first in an episode, or refused
                // naming the step.
                match view.validate_symbols(&SYMBOLS) {
                    Ok(()) => {
                        for e in 0..view.n_episodes() {
                            for t in view.episode(e) {
                                let o = view.observations[t];
                                prop_assert!(o < SYMBOLS.observations
                                    || (o == NO_OBSERVATION && t == view.episode(e).start));
                                prop_assert_eq!(view.visible[t], 0);
                            }
                        }
                    }
                    Err(e) => prop_assert!(e.to_string().starts_with("step "), "{}", e),
                }
            }
            Err(e) => {
                let text = e.to_string();
                prop_assert!(
                    ["arrays", "action", "non-finite", "episodes"]
                        .iter()
                        .any(|w| text.contains(w)),
                    "{}", text
                );
            }
        }
    }

    /// Any work answer: an accepted work item is one an actor can sample; anything else is
    /// refused naming the field.
    #[test]
    fn any_work_answer_decodes_to_a_usable_reply_or_names_its_fault(
        kind in prop_oneof![Just(ANSWER_WORK), Just(ANSWER_WAIT), Just(ANSWER_SHUTDOWN), any::<u32>()],
        copies in prop_oneof![0u32..10, any::<u32>()],
        steps_per_copy in prop_oneof![0u32..10, any::<u32>()],
        candidates in (prop_oneof![0u32..5, any::<u32>()], prop_oneof![0u32..5, any::<u32>()]),
        episodes in (prop_oneof![0u32..5, any::<u32>()], prop_oneof![0u32..5, any::<u32>()]),
        choice in prop_oneof![0u32..3, any::<u32>()],
    ) {
        let message = WorkAnswerMessage {
            kind,
            copies,
            steps_per_copy,
            candidate_begin: candidates.0,
            candidate_end: candidates.1,
            episode_begin: episodes.0,
            episode_end: episodes.1,
            choice,
            ..WorkAnswerMessage::default()
        };
        match message.decode() {
            Ok(protocol::transport::WorkReply::Work(item)) => {
                prop_assert_eq!(kind, ANSWER_WORK);
                prop_assert_eq!(item.check(), Ok(()));
            }
            Ok(_) => prop_assert!(kind == ANSWER_WAIT || kind == ANSWER_SHUTDOWN),
            Err(why) => prop_assert!(
                ["kind", "copies", "steps", "candidates", "episodes", "choice"].iter().any(|w| why.contains(w)),
                "{}", why
            ),
        }
    }

    /// Any spec announcement: what decodes is a valid spec that survives a round trip.
    #[test]
    fn any_spec_message_decodes_to_a_valid_spec_or_is_refused(
        id in prop::collection::vec(any::<u8>(), MAX_ENV_ID),
        id_len in prop_oneof![0u32..70, any::<u32>()],
        options in prop::collection::vec(any::<u8>(), MAX_ENV_OPTIONS),
        options_len in prop_oneof![0u32..200, any::<u32>()],
        input_dim in prop_oneof![0u64..300, any::<u64>()],
        n_actions in prop_oneof![0u64..10, any::<u64>()],
        discount in prop_oneof![0.0f64..1.5, any::<f64>()],
        horizon in any::<u64>(),
        reward_scale in any::<f64>(),
        symbols in (
            prop_oneof![0u32..5, any::<u32>()],
            prop_oneof![0u32..5, any::<u32>()],
            prop_oneof![0u32..5, any::<u32>()],
            prop_oneof![0u32..3, any::<u32>()],
        ),
    ) {
        let message = SpecMessage {
            protocol_version: 0,
            actor_id: 0,
            input_dim,
            n_actions,
            discount,
            horizon,
            reward_scale,
            id_len,
            options_len,
            id: id.try_into().unwrap(),
            options: options.try_into().unwrap(),
            observation_symbols: symbols.0,
            visible_symbols: symbols.1,
            window: symbols.2,
            actions_shown: symbols.3,
        };
        if let Ok(spec) = message.decode() {
            prop_assert!(spec.validate().is_ok());
            let again = SpecMessage::encode(0, &spec).unwrap().decode().unwrap();
            prop_assert_eq!(again, spec);
        }
    }

    /// A run description with its text damaged: parsed or refused, and a network built from
    /// what parsed is within the limits (no size from the wire allocates without end).
    #[test]
    fn a_damaged_run_description_is_refused_or_builds_a_bounded_network(
        cut in any::<prop::sample::Index>(),
        insert in prop_oneof![
            Just(String::new()),
            Just("99999999999999999999".to_string()),
            Just("-1".to_string()),
            Just("1e308".to_string()),
            "[a-z_\\[\\]=\" 0-9,.]{0,12}",
        ],
        replace in 0usize..4,
    ) {
        let spec = EnvSpec {
            id: "custom:fuzz".into(),
            input_dim: 12,
            n_actions: 3,
            discount: 0.95,
            horizon: Some(100),
            reward_scale: 1.0,
            options: String::new(),
            symbols: SYMBOLS,
        };
        let network = [
            NetworkConfig::default(),
            toml::from_str("kind = \"cnn\"\nrow_width = 4\nkernel_rows = 2\nfilters = 3\nhidden = [5]").unwrap(),
        ][replace % 2].clone();
        let text = toml::to_string(&RunDescription { spec, network }).unwrap();
        let at = cut.index(text.len() + 1);
        let mut damaged = String::from(&text[..at]);
        damaged.push_str(&insert);
        if replace >= 2 {
            // Drop what the insert replaces, up to the end of the line.
            let rest = &text[at..];
            damaged.push_str(rest.find('\n').map_or("", |i| &rest[i..]));
        } else {
            damaged.push_str(&text[at..]);
        }
        if let Ok(d) = toml::from_str::<RunDescription>(&damaged)
            && let Ok(net) = Network::new(&d.network, d.spec.input_dim, d.spec.n_actions)
        {
            prop_assert!(net.n_params() <= protocol::network::MAX_PARAMS);
        }
    }

    /// Network sizes far beyond any real one are refused, never overflowed or allocated.
    #[test]
    fn huge_network_sizes_are_refused_not_allocated(
        input_dim in prop_oneof![1usize..64, any::<usize>()],
        n_actions in prop_oneof![2usize..8, any::<usize>()],
        widths in prop::collection::vec(prop_oneof![1usize..64, any::<usize>()], 1..4),
        cnn in any::<bool>(),
        row_width in prop_oneof![1usize..8, any::<usize>()],
    ) {
        let config = if cnn {
            toml::from_str::<NetworkConfig>(&format!(
                "kind = \"cnn\"\nrow_width = {row_width}\nkernel_rows = 1\nfilters = {}\nhidden = {:?}",
                widths[0], &widths[1..]
            ))
        } else {
            toml::from_str::<NetworkConfig>(&format!("kind = \"mlp\"\nhidden = {widths:?}"))
        };
        // TOML integers are i64: the largest sizes do not even parse.
        if let Ok(config) = config
            && let Ok(net) = Network::new(&config, input_dim, n_actions)
        {
            prop_assert!(net.n_params() <= protocol::network::MAX_PARAMS);
        }
    }
}
