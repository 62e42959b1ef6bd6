"""The slot sampler for vectorised envs (:mod:`cops_actor.vec_env`): the same slots, streams
and batches as :mod:`cops_actor.sampler`, with every copy stepped by one call per step and
the streams, the policy, the checks and the bookkeeping in numpy over the copies."""


import numpy as np

from .network import Network
from .sampler import ENV_STREAM, POLICY_STREAM, Batch, EnvFault
from .vstreams import VecStream
from .wire import NO_OBSERVATION


def _array(values, dtype, n):
    """``values`` as an array of ``n`` (a scalar stands for every copy)."""
    a = np.asarray(values, dtype=dtype)
    if a.shape != (n,):
        a = np.broadcast_to(a, (n,))
    return a


class _Run:
    """The copies of one slot while they step."""

    def __init__(self, make, copies: int, env_rng: VecStream, policy_rng: VecStream):
        self.env = make(copies)
        self.spec = self.env.spec()
        self.env_rng, self.policy_rng = env_rng, policy_rng
        self.running = np.ones(copies, dtype=bool)
        self.last_episode = np.zeros(copies, dtype=bool)
        self.steps = np.zeros(copies, dtype=np.int64)  # recorded steps of each copy
        self.episode = np.zeros(copies, dtype=np.int64)  # episodes begun before the current one
        self.episode_step = np.zeros(copies, dtype=np.int64)
        self.records = []

    def fault(self, copy: int, what: str) -> EnvFault:
        return EnvFault(f"env `{self.spec.id}`, copy {copy}, episode {self.episode[copy]}, step "
                        f"{self.episode_step[copy]}: {what}")

    def call(self, copies, what, f, *args):
        """``f(copies, *args)``, with anything it raises turned into an :class:`EnvFault`
        (named after the first copy of the call)."""
        try:
            return f(copies, *args)
        except EnvFault:
            raise
        except Exception as e:  # the user's env: whatever it raises stops the actor, named
            raise self.fault(int(copies[0]), f"{what} raised {type(e).__name__}: {e}") from e

    def symbols(self, copies):
        get = getattr(self.env, "symbols", None)
        if get is None:
            n = len(copies)
            return np.full(n, NO_OBSERVATION, dtype=np.int64), np.zeros(n, dtype=np.int64)
        got = self.call(copies, "symbols", get)
        observation, visible = got if isinstance(got, tuple) else (got, 0)
        return _array(observation, np.int64, len(copies)), _array(visible, np.int64, len(copies))

    def check_symbols(self, copies, observation, visible):
        first = self.episode_step[copies] == 0
        symbols = self.spec.symbols
        none = observation == NO_OBSERVATION
        if not symbols.declared():
            bad = ~none | (visible != 0)
        else:
            bad = (none & ~first) | (~none & ((observation < 0)
                                              | (observation >= symbols.observations)))
            bad |= (visible < 0) | (visible >= max(symbols.visible, 1))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            c = int(copies[k])
            problem = symbols.check_step(int(observation[k]), int(visible[k]),
                                         bool(first[k]))
            raise self.fault(c, problem or f"symbol {observation[k]} / {visible[k]}")

    def run(self, choose, quota=None):
        """Steps until no copy runs. ``choose(copies, rows) -> (actions, probabilities)``;
        with ``quota``, a copy finishes the episode in which it reaches that many steps."""
        spec, d = self.spec, self.spec.input_dim
        everyone = np.arange(len(self.running))
        self.call(everyone, "reset", self.env.reset, self.env_rng)
        while True:
            copies = np.flatnonzero(self.running)
            if not len(copies):
                break
            rows = np.zeros((len(copies), d), dtype=np.float32)
            self.call(copies, "write_inputs", self.env.write_inputs, rows)
            # One sum finds a NaN or an infinity (or a finite overflow, then looked at closely).
            if not np.isfinite(rows.sum()) and not np.isfinite(rows).all():
                k, i = np.argwhere(~np.isfinite(rows))[0]
                raise self.fault(int(copies[k]), f"input value {i} is {rows[k, i]}")
            observation, visible = self.symbols(copies)
            self.check_symbols(copies, observation, visible)
            actions, probs = choose(copies, rows)
            if quota is not None:
                self.last_episode[copies[self.steps[copies] + 1 >= quota]] = True
            got = self.call(copies, "step", self.env.step, actions, self.env_rng)
            try:
                rewards, terminated, truncated = got
                rewards = _array(rewards, np.float64, len(copies))
                terminated = _array(terminated, bool, len(copies))
                truncated = _array(truncated, bool, len(copies))
            except (TypeError, ValueError):
                raise self.fault(int(copies[0]), f"step returned {got!r}, not (rewards, "
                                                 "terminated, truncated) arrays") from None
            scaled = (rewards * spec.reward_scale).astype(np.float32)
            if not np.isfinite(scaled.sum()) and not np.isfinite(scaled).all():
                k = int(np.flatnonzero(~np.isfinite(scaled))[0])
                raise self.fault(int(copies[k]), f"reward {rewards[k]} is not finite")
            self.records.append((copies, rows, actions, scaled, terminated, truncated, probs,
                                 observation, visible, self.episode_step[copies] == 0))
            self.steps[copies] += 1
            self.episode_step[copies] += 1
            ended = copies[terminated | truncated]
            if len(ended):
                done = ended[self.last_episode[ended]]
                self.running[done] = False
                again = ended[~self.last_episode[ended]]
                if len(again):
                    self.episode[again] += 1
                    self.episode_step[again] = 0
                    self.call(again, "reset", self.env.reset, self.env_rng)

    def batch(self) -> Batch:
        """The copies' steps one copy after another, each in time order."""
        field = lambda i: np.concatenate([r[i] for r in self.records])
        order = np.argsort(field(0), kind="stable")
        take = lambda i, dtype: field(i)[order].astype(dtype)
        first = field(9)[order]
        return Batch(
            inputs=field(1)[order],
            actions=take(2, np.uint32),
            rewards=take(3, np.float32),
            terminated=take(4, np.uint8),
            truncated=take(5, np.uint8),
            behaviour_probs=take(6, np.float32),
            episode_starts=np.flatnonzero(first).astype(np.uint32),
            observations=take(7, np.uint32),
            visible=take(8, np.uint32),
        )


def _policy(network, params, rng, greedy=False):
    forward = network.bind(params)

    def choose(copies, rows):
        probs = forward(rows)
        if greedy:
            actions = probs.argmax(axis=1)
        else:
            actions = rng.actions(probs, copies)
        picked = probs[np.arange(len(copies)), actions].astype(np.float32)
        return actions, picked

    return choose


def sample_slot(make, network: Network, params, seed: int, iteration: int, slot: int,
                copies: int, steps_per_copy: int) -> Batch:
    """One slot of gradient work: what :func:`cops_actor.sampler.sample_slot` samples, for a
    vectorised env made by ``make(copies)``."""
    n = max(copies, 1)
    env_rng = VecStream(seed, [[iteration, slot, c, ENV_STREAM] for c in range(n)])
    policy_rng = VecStream(seed, [[iteration, slot, c, POLICY_STREAM] for c in range(n)])
    run = _Run(make, n, env_rng, policy_rng)
    run.run(_policy(network, params, policy_rng), quota=max(steps_per_copy, 1))
    return run.batch()


def sample_episodes(make, network: Network, params, seed: int, begin: int, end: int,
                    greedy: bool) -> Batch:
    """Evaluation episodes ``begin..end``, one copy each (:func:`cops_actor.sampler.
    sample_episodes`)."""
    env_rng = VecStream(seed, [[i, ENV_STREAM] for i in range(begin, end)])
    policy_rng = VecStream(seed, [[i, POLICY_STREAM] for i in range(begin, end)])
    run = _Run(make, end - begin, env_rng, policy_rng)
    run.last_episode[:] = True
    run.run(_policy(network, params, policy_rng, greedy))
    return run.batch()


def sample_candidates(make, network: Network, population, seed: int, iteration: int,
                      begin: int, end: int) -> Batch:
    """Evolution strategies: one episode per candidate ``begin..end`` with its own
    parameters (:func:`cops_actor.sampler.sample_candidates`), a one-copy run each."""
    parts = []
    for i in range(begin, end):
        env_rng = VecStream(seed, [[iteration, i, ENV_STREAM]])
        policy_rng = VecStream(seed, [[iteration, i, POLICY_STREAM]])
        run = _Run(make, 1, env_rng, policy_rng)
        run.last_episode[:] = True
        run.run(_policy(network, population[i], policy_rng))
        parts.append(run.batch())
    offsets = np.cumsum([0] + [p.n_steps for p in parts[:-1]])
    return Batch(
        inputs=np.concatenate([p.inputs for p in parts]),
        actions=np.concatenate([p.actions for p in parts]),
        rewards=np.concatenate([p.rewards for p in parts]),
        terminated=np.concatenate([p.terminated for p in parts]),
        truncated=np.concatenate([p.truncated for p in parts]),
        behaviour_probs=np.concatenate([p.behaviour_probs for p in parts]),
        episode_starts=np.concatenate([p.episode_starts + o for p, o in
                                       zip(parts, offsets)]).astype(np.uint32),
        observations=np.concatenate([p.observations for p in parts]),
        visible=np.concatenate([p.visible for p in parts]),
    )
