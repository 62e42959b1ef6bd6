"""Any Gymnasium environment with a ``Discrete`` action space, served as a COPS env.

The observation (``Box``, ``Discrete`` as a one-hot, or ``MultiBinary``) is flattened into
one row; the policy input is the last ``history`` rows, newest first, unfilled rows zero.
A ``Box`` with finite bounds is scaled to [0, 1]; an unbounded one is passed as it is.
Every observation is checked against its space (shape, bounds, values): one that does not
fit stops the actor with a line naming it, never a numpy error or a silent ravel.

Symbols for the exploration bonus (docs/wire-protocol.md, "The symbols"): a ``Discrete``
observation is its own symbol, a ``MultiBinary`` one of at most 30 bits its bits as one
number; a ``Box`` has none unless ``symbol=(function, alphabet)`` maps an observation to a
symbol in ``0..alphabet``.

Determinism: every episode starts with ``env.reset(seed=s)``, s drawn from the copy's
stream, which re-seeds the env's own generator (``np_random``), so an env that draws only
from it gives the same episodes whichever actor runs the slot, and runs are reproducible.
What this cannot control: an env that draws from another generator (Python's ``random``,
numpy's global one), reads the clock, or keeps state across resets outside ``np_random``.
"""

from collections import deque

import numpy as np

from .env import EnvSpec, SymbolSpec


def _flat_size(space):
    from gymnasium import spaces

    if isinstance(space, spaces.Box):
        return int(np.prod(space.shape))
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiBinary):
        return int(np.prod(space.shape))
    raise ValueError(f"observation space {space} is not Box, Discrete or MultiBinary")


class GymEnv:
    """``make()`` builds the Gymnasium env (called once per copy); ``name`` becomes the
    spec id ``custom:<name>``."""

    def __init__(self, make, name, *, history=1, discount=0.99, horizon=None,
                 reward_scale=1.0, symbol=None):
        from gymnasium import spaces

        self._make, self._args = make, dict(name=name, history=history, discount=discount,
                                             horizon=horizon, reward_scale=reward_scale,
                                             symbol=symbol)
        self.env = make()
        if not isinstance(self.env.action_space, spaces.Discrete):
            raise ValueError(f"action space {self.env.action_space} is not Discrete")
        space = self.env.observation_space
        self.width = _flat_size(space)
        self._kind = type(space).__name__
        if isinstance(space, spaces.Box):
            low, high = space.low.astype(np.float64).ravel(), space.high.astype(np.float64).ravel()
            finite = np.isfinite(low).all() and np.isfinite(high).all() and np.all(high > low)
            self._low, self._span = (low, high - low) if finite else (None, None)
        if horizon is None:
            horizon = getattr(self.env.spec, "max_episode_steps", None)
        self._space = space
        self._symbol, alphabet = None, 0
        if symbol is not None:
            self._symbol, alphabet = symbol
        elif self._kind == "Discrete":
            self._symbol, alphabet = int, self.width
        elif self._kind == "MultiBinary" and self.width <= 30:
            weights = 1 << np.arange(self.width)
            self._symbol = lambda obs: int(np.asarray(obs).ravel() @ weights)
            alphabet = 1 << self.width
        symbols = SymbolSpec(observations=alphabet, window=history) if alphabet else SymbolSpec()
        self._spec = EnvSpec(id=f"custom:{name}", input_dim=history * self.width,
                             n_actions=int(self.env.action_space.n), discount=discount,
                             horizon=horizon, reward_scale=reward_scale, symbols=symbols)
        self.rows = deque(maxlen=history)
        self.newest = None
        self.steps = 0

    def __deepcopy__(self, memo):
        # A copy is a new env from the same factory, not a copy of this one's internals.
        return GymEnv(self._make, **self._args)

    def spec(self):
        return self._spec

    def _check(self, obs):
        """Raises ValueError naming what of ``obs`` does not fit the observation space."""
        space = self._space
        if self._kind == "Discrete":
            if not (np.ndim(obs) == 0 and float(obs) == int(obs)
                    and space.start <= int(obs) < space.start + space.n):
                raise ValueError(f"observation {obs!r} is not in {space}")
            return
        x = np.asarray(obs)
        if x.shape != tuple(space.shape):
            raise ValueError(f"observation of shape {x.shape} does not match the space's "
                             f"{tuple(space.shape)}")
        if self._kind == "MultiBinary":
            if not np.isin(x, (0, 1)).all():
                raise ValueError(f"observation {x.ravel()[:8]}... holds values other than 0 and 1")
            return
        if not np.isfinite(x).all():
            raise ValueError("observation holds a value that is not finite")
        low, high = space.low, space.high
        outside = (x < low) | (x > high)
        if outside.any():
            i = int(np.flatnonzero(outside.ravel())[0])
            raise ValueError(f"observation value {i} is {x.ravel()[i]}, outside the space's "
                             f"[{low.ravel()[i]}, {high.ravel()[i]}]")

    def _row(self, obs):
        self._check(obs)
        self.newest = obs
        if self._kind == "Discrete":
            row = np.zeros(self.width, dtype=np.float32)
            row[int(obs) - self._space.start] = 1.0
            return row
        x = np.asarray(obs, dtype=np.float64).ravel()
        if self._kind == "Box" and self._low is not None:
            x = (x - self._low) / self._span
        return x.astype(np.float32)

    def reset(self, rng):
        obs, _ = self.env.reset(seed=rng.next_u64() >> 1)
        self.rows.clear()
        self.rows.appendleft(self._row(obs))
        self.steps = 0

    def step(self, action, rng):
        obs, reward, terminated, truncated, _ = self.env.step(int(action))
        self.steps += 1
        terminated = bool(terminated)
        truncated = not terminated and (bool(truncated) or (
            self._spec.horizon is not None and self.steps >= self._spec.horizon))
        self.rows.appendleft(self._row(obs))
        return float(reward), terminated, truncated

    def write_input(self, out):
        out[:] = 0.0
        for r, row in enumerate(self.rows):
            out[r * self.width : (r + 1) * self.width] = row

    def legal_actions(self):
        return None

    def symbol(self):
        if self._symbol is None:
            from .wire import NO_OBSERVATION
            return NO_OBSERVATION
        if self._kind == "Discrete" and self._args["symbol"] is None:
            return int(self.newest) - self._space.start
        return int(self._symbol(self.newest))
