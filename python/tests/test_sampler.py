"""The slot sampler's shape rules (the Rust twin's tests state the same)."""

import numpy as np

from cops_actor import Tiger
from cops_actor.network import Network
from cops_actor.sampler import sample_slot


def tiger_slot(slot=0, copies=3, steps=25, seed=5):
    env = Tiger()
    spec = env.spec()
    net = Network({"kind": "mlp", "hidden": [8]}, spec.input_dim, spec.n_actions)
    params = np.random.default_rng(1).uniform(-0.5, 0.5, net.n_params)
    return sample_slot(env, net, params, seed, iteration=2, slot=slot, copies=copies,
                       steps_per_copy=steps)


def test_a_slot_is_whole_episodes_of_every_copy_past_its_quota():
    b = tiger_slot()
    ends = (b.terminated | b.truncated).astype(bool)
    assert b.n_steps >= 3 * 25 and ends[-1]
    # Episodes start at 0 and right after every end but the last.
    assert list(b.episode_starts) == [0] + [i + 1 for i in np.flatnonzero(ends)[:-1]]
    assert not np.any(b.terminated & b.truncated)
    assert np.all((b.behaviour_probs > 0) & (b.behaviour_probs <= 1))


def test_the_same_slot_gives_the_same_batch_and_another_slot_another():
    a, b, c = tiger_slot(), tiger_slot(), tiger_slot(slot=1)
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.inputs, b.inputs)
    assert not np.array_equal(a.actions[:40], c.actions[:40])


def test_a_copy_samples_the_same_steps_whatever_the_number_of_copies():
    one, three = tiger_slot(copies=1), tiger_slot(copies=3)
    assert np.array_equal(one.actions, three.actions[: one.n_steps])
