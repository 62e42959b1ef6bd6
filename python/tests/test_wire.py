"""The payloads' sizes and offsets as docs/wire-protocol.md gives them (a Rust test checks
the same tables against the Rust types)."""

import ctypes

from cops_actor import EnvSpec, Tiger
from cops_actor.wire import (CopsBatchHeader, CopsDescriptionHeader, CopsSpec,
                             CopsWeightsHeader, CopsWorkAnswer, CopsWorkRequest, batch_layout,
                             spec_payload)


def offsets(cls):
    return {name: getattr(cls, name).offset for name, _ in cls._fields_}


def test_sizes_and_offsets_are_the_documented_ones():
    assert [ctypes.sizeof(c) for c in (CopsWeightsHeader, CopsBatchHeader, CopsSpec,
                                       CopsDescriptionHeader, CopsWorkRequest,
                                       CopsWorkAnswer)] == [40, 136, 328, 16, 16, 72]
    assert offsets(CopsBatchHeader)["offsets"] == 64
    assert offsets(CopsBatchHeader)["n_steps"] == 48
    assert offsets(CopsSpec)["id"] == 56 and offsets(CopsSpec)["options"] == 120
    assert [offsets(CopsSpec)[f] for f in ("observation_symbols", "visible_symbols", "window",
                                           "actions_shown")] == [312, 316, 320, 324]
    assert offsets(CopsWorkAnswer)["seed"] == 40 and offsets(CopsWorkAnswer)["candidate_end"] == 52
    assert offsets(CopsWorkAnswer)["episode_begin"] == 56 and offsets(CopsWorkAnswer)["choice"] == 64
    assert CopsBatchHeader.type_name() == "CopsBatchHeader"


def test_the_batch_arrays_start_on_words():
    # 3 steps of 5 inputs, 2 episodes: 60 bytes -> 8 words, then 12 -> 2, 12 -> 2, 3 -> 1,
    # 3 -> 1, 12 -> 2, 8 -> 1, 12 -> 2, 12 -> 2.
    assert batch_layout(3, 2, 5) == ([0, 8, 10, 12, 13, 14, 16, 17, 19], 21)
    assert batch_layout(0, 0, 5) == ([0] * 9, 1)


def test_the_spec_payload_carries_the_id_and_no_cap_as_zero():
    spec = spec_payload(Tiger().spec(), actor_id=3)
    assert bytes(spec.id[: spec.id_len]).decode() == "custom:tiger"
    assert (spec.actor_id, spec.horizon, spec.input_dim, spec.n_actions) == (3, 20, 20, 3)
    assert (spec.observation_symbols, spec.visible_symbols, spec.window, spec.actions_shown) \
        == (3, 0, 4, 1)
    uncapped = spec_payload(EnvSpec("custom:x", 4, 2, 0.9, None), 0)
    assert uncapped.horizon == 0 and uncapped.observation_symbols == 0
