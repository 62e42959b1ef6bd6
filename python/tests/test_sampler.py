"""The slot sampler's shape rules (the Rust twin's tests state the same)."""

import numpy as np
import pytest

from cops_actor import NO_OBSERVATION, Tiger
from cops_actor.network import Network
from cops_actor.sampler import EnvFault, sample_slot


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


def test_every_step_carries_the_symbol_its_input_shows_newest():
    b = tiger_slot()
    starts = set(int(s) for s in b.episode_starts)
    for t in range(b.n_steps):
        if t in starts:
            assert b.observations[t] == NO_OBSERVATION  # nothing heard yet
        else:
            # Listening (action 0) hears left (input 0) or right (input 1).
            heard = 0 if b.inputs[t][0] > 0 else 1
            assert b.observations[t] == heard and b.actions[t - 1] == 0
    assert not b.visible.any()


class _Broken(Tiger):
    """Tiger with one thing wrong at its third step."""

    def __init__(self, fault):
        super().__init__()
        self.fault = fault

    def step(self, action, rng):
        reward, terminated, truncated = super().step(action, rng)
        if self.steps == 3 and self.fault == "nan":
            reward = float("nan")
        if self.steps == 3 and self.fault == "raise":
            raise KeyError("door")
        return reward, terminated, truncated

    def symbol(self):
        if self.steps == 2 and self.fault == "symbol":
            return 7
        return super().symbol()

    def write_input(self, out):
        if self.steps == 2 and self.fault == "shape":
            out[:] = np.zeros(3)
        super().write_input(out)


@pytest.mark.parametrize("fault,said", [
    ("nan", "reward nan is not finite"),
    ("raise", "step raised KeyError"),
    ("symbol", "observation symbol 7 outside the alphabet 0..3"),
    ("shape", "write_input raised ValueError"),
])
def test_a_broken_env_stops_the_slot_with_one_line_naming_it(fault, said):
    env = _Broken(fault)
    spec = env.spec()
    net = Network({"kind": "mlp", "hidden": [8]}, spec.input_dim, spec.n_actions)
    # Listening always: episodes run to the horizon, so every copy reaches step 3 (the
    # hidden units all near tanh(5), and theta favours action 0 from every unit).
    params = np.zeros(net.n_params)
    blocks = {name: (offset, shape) for name, offset, shape in net.blocks()}
    offset, (units,) = blocks["dense0.bias"]
    params[offset: offset + units] = 5.0
    offset, (features, actions) = blocks["theta"]
    params[offset: offset + features * actions] = np.tile([0.0, -20.0, -20.0], features)
    with pytest.raises(EnvFault) as e:
        sample_slot(env, net, params, 5, iteration=2, slot=0, copies=1, steps_per_copy=25)
    text = str(e.value)
    assert said in text and text.startswith("env `custom:tiger`, copy 0, episode 0, step ")
    assert "\n" not in text
