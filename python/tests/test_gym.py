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
