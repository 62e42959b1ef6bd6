"""The wire protocol's payloads (version 4) as ctypes structures, each with the iceoryx2
type name the Rust side registers (docs/wire-protocol.md, "Payloads"), and the batch's word
layout."""

import ctypes

PROTOCOL_VERSION = 5
# The version the spec hash's text names (docs/wire-protocol.md, "The spec hash").
HASH_SCHEME = 3
# A step's observation symbol when nothing has been observed yet.
NO_OBSERVATION = 0xFFFF_FFFF
# Answers addressed to every actor (with kind SHUTDOWN).
EVERY_ACTOR = 0xFFFF_FFFF
WORK, WAIT, SHUTDOWN = 0, 1, 2
# How an evaluation work answer chooses actions (``CopsWorkAnswer.choice``).
CHOICE_SAMPLE, CHOICE_GREEDY = 0, 1
DESCRIPTION, CLOSED = 0, 1


class _Payload(ctypes.Structure):
    """A `#[repr(C)]` payload: its fields in order, C alignment, little-endian."""

    @classmethod
    def type_name(cls) -> str:
        return cls.__name__


class CopsWeightsHeader(_Payload):
    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("n_candidates", ctypes.c_uint32),
        ("spec_hash", ctypes.c_uint64),
        ("policy_version", ctypes.c_uint64),
        ("iteration", ctypes.c_uint64),
        ("n_params", ctypes.c_uint64),
    ]


class CopsBatchHeader(_Payload):
    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("actor_id", ctypes.c_uint32),
        ("spec_hash", ctypes.c_uint64),
        ("policy_version", ctypes.c_uint64),
        ("iteration", ctypes.c_uint64),
        ("slot", ctypes.c_uint32),
        ("input_dim", ctypes.c_uint32),
        ("n_actions", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("n_steps", ctypes.c_uint64),
        ("n_episodes", ctypes.c_uint64),
        ("offsets", ctypes.c_uint64 * 9),
    ]


class CopsSpec(_Payload):
    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("actor_id", ctypes.c_uint32),
        ("input_dim", ctypes.c_uint64),
        ("n_actions", ctypes.c_uint64),
        ("discount", ctypes.c_double),
        ("horizon", ctypes.c_uint64),
        ("reward_scale", ctypes.c_double),
        ("id_len", ctypes.c_uint32),
        ("options_len", ctypes.c_uint32),
        ("id", ctypes.c_uint8 * 64),
        ("options", ctypes.c_uint8 * 192),
        ("observation_symbols", ctypes.c_uint32),
        ("visible_symbols", ctypes.c_uint32),
        ("window", ctypes.c_uint32),
        ("actions_shown", ctypes.c_uint32),
    ]


class CopsDescriptionHeader(_Payload):
    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("spec_hash", ctypes.c_uint64),
    ]


class CopsWorkRequest(_Payload):
    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("actor_id", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
    ]


class CopsWorkAnswer(_Payload):
    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("actor_id", ctypes.c_uint32),
        ("kind", ctypes.c_uint32),
        ("slot", ctypes.c_uint32),
        ("iteration", ctypes.c_uint64),
        ("policy_version", ctypes.c_uint64),
        ("copies", ctypes.c_uint32),
        ("steps_per_copy", ctypes.c_uint32),
        ("seed", ctypes.c_uint64),
        ("candidate_begin", ctypes.c_uint32),
        ("candidate_end", ctypes.c_uint32),
        ("episode_begin", ctypes.c_uint32),
        ("episode_end", ctypes.c_uint32),
        ("choice", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]


# The batch's nine arrays, in order.
BATCH_ARRAYS = ("inputs", "actions", "rewards", "terminated", "truncated", "behaviour_probs",
                "episode_starts", "observations", "visible")


def batch_layout(n_steps: int, n_episodes: int, input_dim: int):
    """The word offsets of the nine arrays and the payload's length in 8-byte words: each
    array starts on a word, after the earlier ones rounded up to whole words; at least one
    word in all."""
    sizes = [
        4 * n_steps * input_dim,  # inputs f32
        4 * n_steps,  # actions u32
        4 * n_steps,  # rewards f32
        n_steps,  # terminated u8
        n_steps,  # truncated u8
        4 * n_steps,  # behaviour_probs f32
        4 * n_episodes,  # episode_starts u32
        4 * n_steps,  # observations u32
        4 * n_steps,  # visible u32
    ]
    offsets, words = [], 0
    for size in sizes:
        offsets.append(words)
        words += (size + 7) // 8
    return offsets, max(words, 1)


def spec_payload(spec, actor_id: int) -> CopsSpec:
    """The `CopsSpec` an actor announces."""
    spec.validate()
    out = CopsSpec()
    out.protocol_version = PROTOCOL_VERSION
    out.actor_id = actor_id
    out.input_dim = spec.input_dim
    out.n_actions = spec.n_actions
    out.discount = spec.discount
    out.horizon = spec.horizon or 0
    out.reward_scale = spec.reward_scale
    ident, options = spec.id.encode(), spec.options.encode()
    out.id_len, out.options_len = len(ident), len(options)
    out.id[: len(ident)] = list(ident)
    out.options[: len(options)] = list(options)
    symbols = spec.symbols
    out.observation_symbols = symbols.observations
    out.visible_symbols = symbols.visible
    out.window = symbols.window
    out.actions_shown = int(symbols.actions_shown)
    return out
