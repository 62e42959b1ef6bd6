"""The streams against the values the Rust side pins (protocol/src/seeding.rs and
protocol/src/draw.rs assert the same numbers)."""

from cops_actor.streams import stream


def test_the_pinned_outputs_of_stream_42_0_1_2():
    s = stream(42, [0, 1, 2])
    assert [s.next_u64(), s.next_u64()] == [0xDCD2BF45F0BB1337, 0x210EB877DD60C306]


def test_the_draws_match_the_rust_draws():
    s = stream(7, [3, 1, 4, 1])
    assert [s.below(n) for n in (2, 3, 7, 1000, 1)] == PINNED_BELOW
    assert [s.unit() for _ in range(3)] == PINNED_UNIT
    assert [s.chance(p) for p in (0.85, 0.85, 0.5, 0.0, 1.0, 0.25)] == PINNED_CHANCE
    assert [s.action([0.2, 0.5, 0.3]) for _ in range(6)] == PINNED_ACTION


def test_a_path_element_and_the_path_length_both_matter():
    firsts = {stream(1, p).next_u64() for p in ([], [0], [0, 0], [1], [0, 1])}
    assert len(firsts) == 5


PINNED_BELOW = [1, 1, 3, 664, 0]
PINNED_UNIT = [0.8364207496486694, 0.29983598074616113, 0.4319052741149315]
PINNED_CHANCE = [True, True, True, False, True, False]
PINNED_ACTION = [2, 1, 1, 1, 2, 1]
