"""Vectorised environments: one object steps all of an actor's copies at once with numpy
arrays, so that the interpreter is paid once per step of the whole slot instead of once per
copy (``cops-actor --vec-env MODULE:NAME``).

A vectorised env is a class (or factory) called with the number of copies, whose objects
have:

* ``spec()``: the :class:`~cops_actor.env.EnvSpec`, as a single env's;
* ``reset(copies, rng)``: starts a new episode in each copy of the index array ``copies``;
* ``step(copies, actions, rng) -> (rewards, terminated, truncated)``: one step of each copy
  in ``copies`` (arrays of the same length, ``actions`` int);
* ``write_inputs(copies, out)``: the policy input of each copy in ``copies`` into the rows of
  ``out`` (``float32 [len(copies), input_dim]``);
* optionally ``symbols(copies)``: the observation symbols (an int array, or a pair of arrays
  with the visible symbols), as a single env's ``symbol()``.

``rng`` is a :class:`~cops_actor.vstreams.VecStream` holding one stream per copy;
``rng.below(n, copies)``, ``rng.chance(p, copies)``, ``rng.unit(copies)`` and
``rng.next_u64(copies)`` draw once from each stream named. A copy must draw from its own
stream exactly what the single env draws, in the same order: then batches are bit-identical
to the per-object env's and to a Rust actor's (:class:`VecTiger` and ``Tiger`` are, a test
holds them together).
"""

import numpy as np

from .env import EnvSpec, Tiger
from .wire import NO_OBSERVATION


class VecTiger:
    """:class:`~cops_actor.env.Tiger`, all copies at once, draw for draw."""

    LISTEN, HISTORY, ROW, ACCURACY = Tiger.LISTEN, Tiger.HISTORY, Tiger.ROW, Tiger.ACCURACY

    def __init__(self, copies: int):
        self._spec: EnvSpec = Tiger().spec()
        self.tiger_left = np.zeros(copies, dtype=bool)
        # Newest first: heard left, heard right, action (-1: no row yet).
        self.heard = np.zeros((copies, self.HISTORY, 2), dtype=np.float32)
        self.acted = np.full((copies, self.HISTORY), -1, dtype=np.int64)
        self.steps = np.zeros(copies, dtype=np.int64)

    def spec(self) -> EnvSpec:
        return self._spec

    def reset(self, copies, rng) -> None:
        self.tiger_left[copies] = rng.below(2, copies) == 0
        self.heard[copies] = 0.0
        self.acted[copies] = -1
        self.steps[copies] = 0

    def step(self, copies, actions, rng):
        listen = actions == self.LISTEN
        n = len(copies)
        heard = np.zeros((n, 2), dtype=np.float32)
        rewards = np.full(n, -1.0)
        # Only the listening copies draw, as the single Tiger does.
        listening = copies[listen]
        if len(listening):
            right = rng.chance(self.ACCURACY, listening)
            heard_left = self.tiger_left[listening] == right
            heard[listen, 0] = heard_left
            heard[listen, 1] = ~heard_left
        opened = ~listen
        opened_left = actions[opened] == 1
        rewards[opened] = np.where(opened_left == self.tiger_left[copies[opened]], -100.0, 10.0)
        self.heard[copies, 1:] = self.heard[copies, :-1]
        self.acted[copies, 1:] = self.acted[copies, :-1]
        self.heard[copies, 0] = heard
        self.acted[copies, 0] = actions
        self.steps[copies] += 1
        terminated = opened
        truncated = ~terminated & (self.steps[copies] >= self._spec.horizon)
        return rewards, terminated, truncated

    def write_inputs(self, copies, out) -> None:
        out[:] = 0.0
        rows = out.reshape(len(copies), self.HISTORY, self.ROW)
        rows[:, :, :2] = self.heard[copies]
        acted = self.acted[copies]
        k, r = np.nonzero(acted >= 0)
        rows[k, r, 2 + acted[k, r]] = 1.0

    def symbols(self, copies):
        heard = self.heard[copies, 0]
        symbols = np.where(heard[:, 0] > 0, 0, np.where(heard[:, 1] > 0, 1, 2))
        # Nothing is heard before the first listen.
        return np.where(self.acted[copies, 0] < 0, NO_OBSERVATION, symbols).astype(np.int64)
