"""MiniGrid's Memory task (a partially observable one: the agent sees a 7 x 7 view, must
remember the object at the start and pick the matching one at the end) served as a COPS
env: `python -m cops_actor --env examples.minigrid_memory:MemoryS7 ...` from `python/`, or
see `tests/test_gym.py` for a whole run."""

import gymnasium as gym
import minigrid  # noqa: F401  (registers the MiniGrid envs)
from minigrid.wrappers import ImgObsWrapper

from cops_actor.gym import GymEnv


def MemoryS7():
    return GymEnv(lambda: ImgObsWrapper(gym.make("MiniGrid-MemoryS7-v0")), "minigrid-memory-s7",
                  history=4, discount=0.99)
