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
        return self._symbol_of(self.newest)

    def _symbol_of(self, obs):
        if self._symbol is None:
            from .wire import NO_OBSERVATION
            return NO_OBSERVATION
        if self._kind == "Discrete" and self._args["symbol"] is None:
            return int(obs) - self._space.start
        return int(self._symbol(obs))


class GymVecEnv:
    """A Gymnasium vector env as a vectorised COPS env (:mod:`cops_actor.vec_env`): the
    copies are its sub-environments, stepped by one ``step`` of the vector env.

    ``make`` builds one Gymnasium env; the vector env is ``SyncVectorEnv`` (or, with
    ``asynchronous``, ``AsyncVectorEnv``: each sub-env in its own process) of ``copies`` of
    it with ``autoreset_mode=DISABLED``, or whatever ``make_vector(copies)`` builds (it must
    have that autoreset mode). Observations, inputs, symbols, horizon and seeding are
    :class:`GymEnv`'s: a copy's episode starts with ``reset(seed=s)``, s drawn from its
    stream, so the batches are those of :class:`GymEnv` copies, value for value.

    A vector env steps every sub-env together, but a slot's copies stop one by one; a copy
    that has stopped is stepped with the first action and its result dropped (after a
    reset, so that a terminated sub-env is never stepped). For ``--vec-env``, give
    ``GymVecEnv.factory(make, name, ...)``.
    """

    def __init__(self, make, copies, name, *, asynchronous=False, make_vector=None,
                 **options):
        from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

        # One env of its own for the spec and the observation's codec.
        self.codec = GymEnv(make, name, **options)
        if make_vector is None:
            kind = AsyncVectorEnv if asynchronous else SyncVectorEnv
            self.vec = kind([make] * copies, autoreset_mode=AutoresetMode.DISABLED)
        else:
            self.vec = make_vector(copies)
        mode = self.vec.metadata.get("autoreset_mode")
        if mode != AutoresetMode.DISABLED:
            raise ValueError(f"the vector env's autoreset_mode is {mode}, not DISABLED")
        if self.vec.num_envs != copies:
            raise ValueError(f"the vector env has {self.vec.num_envs} sub-envs, not {copies}")
        self.copies = copies
        self.rows = [deque(maxlen=options.get("history", 1)) for _ in range(copies)]
        self.newest = [None] * copies
        self.steps = np.zeros(copies, dtype=np.int64)
        # Sub-envs whose episode ended and that were not reset since.
        self.ended = np.zeros(copies, dtype=bool)
        self.idle_action = int(self.codec.env.action_space.start)

    @classmethod
    def factory(cls, make, name, **options):
        """``copies -> GymVecEnv``: what ``cops-actor --vec-env`` calls."""
        return lambda copies: cls(make, copies, name, **options)

    def spec(self):
        return self.codec.spec()

    def close(self):
        self.vec.close()

    def _observe(self, c, obs):
        self.rows[c].appendleft(self.codec._row(obs))
        self.newest[c] = obs

    def _reset(self, mask, seeds):
        obs, _ = self.vec.reset(seed=seeds, options={"reset_mask": mask})
        self.ended[mask] = False
        return obs

    def reset(self, copies, rng):
        seeds = [None] * self.copies
        for c, s in zip(copies, rng.next_u64(copies) >> np.uint64(1)):
            seeds[c] = int(s)
        mask = np.zeros(self.copies, dtype=bool)
        mask[copies] = True
        obs = self._reset(mask, seeds)
        for c in copies:
            self.rows[c].clear()
            self._observe(c, obs[c])
        self.steps[copies] = 0

    def step(self, copies, actions, rng):
        if self.ended.any():
            # Stopped copies whose last episode ended: fresh, never stepped while terminated.
            self._reset(self.ended.copy(), [0] * self.copies)
        full = np.full(self.copies, self.idle_action, dtype=np.int64)
        full[copies] = actions
        obs, reward, terminated, truncated, _ = self.vec.step(full)
        self.steps[copies] += 1
        horizon = self.codec.spec().horizon
        term = np.asarray(terminated, dtype=bool)[copies]
        cut = np.asarray(truncated, dtype=bool)[copies]
        if horizon is not None:
            cut |= self.steps[copies] >= horizon
        cut &= ~term
        self.ended |= np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool)
        self.ended[copies] |= cut
        for c in copies:
            self._observe(c, obs[c])
        return np.asarray(reward, dtype=np.float64)[copies], term, cut

    def write_inputs(self, copies, out):
        out[:] = 0.0
        w = self.codec.width
        for k, c in enumerate(copies):
            for r, row in enumerate(self.rows[c]):
                out[k, r * w : (r + 1) * w] = row

    def symbols(self, copies):
        return np.array([self.codec._symbol_of(self.newest[c]) for c in copies], dtype=np.int64)
