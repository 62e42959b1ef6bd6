"""The Gymnasium adapter: episodes follow the copy's stream, and a learner served MiniGrid's
Memory task by Python actors gets the same metrics from one actor or two."""

import copy
import stat
import sys

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("minigrid")

from cops_actor.streams import stream  # noqa: E402
from test_end_to_end import ROOT, deterministic, needs_build, run  # noqa: E402

sys.path.insert(0, str(ROOT / "python"))
from examples.minigrid_memory import MemoryS7  # noqa: E402


def episode(env, seed):
    rng, acts = stream(seed, [0]), stream(seed, [1])
    env.reset(rng)
    out = np.zeros(env.spec().input_dim, dtype=np.float32)
    inputs = []
    for _ in range(30):
        env.write_input(out)
        inputs.append(out.copy())
        reward, terminated, truncated = env.step(acts.below(env.spec().n_actions), rng)
        if terminated or truncated:
            break
    return np.array(inputs)


def test_an_episode_follows_its_stream_and_a_copy_is_a_fresh_env():
    env = MemoryS7()
    assert env.spec().input_dim == 4 * 147 and env.spec().n_actions == 7
    a, b = episode(env, 5), episode(copy.deepcopy(env), 5)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, episode(env, 6))
    assert a.min() >= 0.0 and a.max() <= 1.0


@needs_build
def test_minigrid_over_one_and_two_python_actors_gives_the_same_metrics(tmp_path):
    script = tmp_path / "memory-actor"
    script.write_text(f"#!/bin/sh\ncd {ROOT / 'python'} && exec {sys.executable} -m cops_actor "
                      "--env examples.minigrid_memory:MemoryS7 \"$@\"\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    config = ROOT / "python" / "examples" / "minigrid_memory.toml"
    one = deterministic(run(tmp_path, "one", script, actors=1, iterations=3, config=config))
    two = deterministic(run(tmp_path, "two", script, actors=2, iterations=3, config=config))
    assert len(one) == 4 and one == two


class _Toy(gym.Env):
    """A tiny env whose observation space is ``space``; ``obs`` gives each step's value."""

    def __init__(self, space, obs):
        self.observation_space, self.action_space = space, gym.spaces.Discrete(2)
        self._obs, self.t = obs, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(0), {}

    def step(self, action):
        self.t += 1
        return self._obs(self.t), 1.0, self.t >= 5, False, {}


def _adapter(space, obs, **kwargs):
    from cops_actor.gym import GymEnv
    return GymEnv(lambda: _Toy(space, obs), "toy", history=2, **kwargs)


@pytest.mark.parametrize("space,obs,said", [
    (gym.spaces.Box(0.0, 1.0, (3,)), lambda t: np.zeros(4, np.float32),
     "observation of shape (4,) does not match the space's (3,)"),
    (gym.spaces.Box(0.0, 1.0, (2, 2)), lambda t: np.zeros(4, np.float32),
     "observation of shape (4,) does not match the space's (2, 2)"),
    (gym.spaces.Box(0.0, 1.0, (3,)), lambda t: np.array([0.5, 2.0, 0.0], np.float32),
     "observation value 1 is 2.0, outside the space's [0.0, 1.0]"),
    (gym.spaces.Discrete(3), lambda t: 3, "observation 3 is not in Discrete(3)"),
    (gym.spaces.MultiBinary(3), lambda t: np.array([0, 2, 1]), "values other than 0 and 1"),
])
def test_an_observation_that_does_not_fit_its_space_is_named(space, obs, said):
    with pytest.raises(ValueError, match=".*") as e:
        _adapter(space, obs).reset(stream(1, [0]))
    assert said in str(e.value)


def test_discrete_and_multibinary_observations_carry_symbols_and_a_box_none():
    from cops_actor import NO_OBSERVATION
    env = _adapter(gym.spaces.Discrete(4, start=1), lambda t: 1 + t % 4)
    assert env.spec().symbols.observations == 4 and env.spec().symbols.window == 2
    env.reset(stream(1, [0]))
    env.step(0, stream(1, [0]))
    assert env.symbol() == 1
    bits = _adapter(gym.spaces.MultiBinary(3), lambda t: np.array([1, 0, 1]))
    bits.reset(stream(1, [0]))
    assert bits.spec().symbols.observations == 8 and bits.symbol() == 5
    box = _adapter(gym.spaces.Box(0.0, 1.0, (3,)), lambda t: np.full(3, 0.25, np.float32))
    box.reset(stream(1, [0]))
    assert not box.spec().symbols.declared() and box.symbol() == NO_OBSERVATION
    mapped = _adapter(gym.spaces.Box(0.0, 1.0, (3,)), lambda t: np.full(3, 0.75, np.float32),
                      symbol=(lambda o: int(o[0] > 0.5), 2))
    mapped.reset(stream(1, [0]))
    assert mapped.spec().symbols.observations == 2 and mapped.symbol() == 1
