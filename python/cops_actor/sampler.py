"""One slot of work: copies of the environment stepped side by side on the streams the run
assigns them, sampled with the policy, into the batch's arrays (docs/wire-protocol.md, "The
random streams"; the Rust twin is `actor/src/sampler.rs`).

Copy c steps its environment on ``stream(seed, [iteration, slot, c, 0])`` and picks actions
on ``stream(seed, [iteration, slot, c, 1])``; it runs whole episodes until it has at least
``steps_per_copy`` steps (it is told to finish before the step that reaches the quota, so an
episode ending on that very step is its last). The batch holds the copies one after another.
"""

import copy
import math
from dataclasses import dataclass, field
from typing import List

import numpy as np

from .network import Network
from .streams import stream
from .wire import NO_OBSERVATION

ENV_STREAM, POLICY_STREAM = 0, 1


@dataclass
class Batch:
    """A sampled slot's arrays, in the wire order."""

    inputs: np.ndarray  # f32 [n, input_dim]
    actions: np.ndarray  # u32 [n]
    rewards: np.ndarray  # f32 [n], after reward_scale
    terminated: np.ndarray  # u8 [n]
    truncated: np.ndarray  # u8 [n]
    behaviour_probs: np.ndarray  # f32 [n]
    episode_starts: np.ndarray  # u32 [e]
    observations: np.ndarray  # u32 [n]
    visible: np.ndarray  # u32 [n]

    @property
    def n_steps(self) -> int:
        return len(self.actions)


@dataclass
class _Copy:
    env: object
    env_rng: object
    policy_rng: object
    running: bool = True
    last_episode: bool = False
    inputs: List[np.ndarray] = field(default_factory=list)
    actions: List[int] = field(default_factory=list)
    rewards: List[float] = field(default_factory=list)
    terminated: List[int] = field(default_factory=list)
    truncated: List[int] = field(default_factory=list)
    probs: List[float] = field(default_factory=list)
    episode_starts: List[int] = field(default_factory=lambda: [0])
    observations: List[int] = field(default_factory=list)
    visible: List[int] = field(default_factory=list)


class EnvFault(RuntimeError):
    """An env gave a step no batch may carry, or raised: one line naming the env, the copy,
    the episode, the step and what was wrong (the Rust twin is ``sampler::EnvFault``)."""


def symbols_of(env):
    """``(observation, visible)`` of ``env``'s newest observation: its ``symbol()`` as an int
    or a pair, or nothing observed for an env without ``symbol``."""
    get = getattr(env, "symbol", None)
    if get is None:
        return NO_OBSERVATION, 0
    got = get()
    if isinstance(got, tuple):
        observation, visible = got
    else:
        observation, visible = got, 0
    return int(observation), int(visible)


def _fault(spec, i, c, what):
    return EnvFault(f"env `{spec.id}`, copy {i}, episode {len(c.episode_starts) - 1}, step "
                    f"{len(c.actions) - c.episode_starts[-1]}: {what}")


def _call(spec, i, c, what, f, *args):
    """``f(*args)``, with anything it raises turned into an :class:`EnvFault`."""
    try:
        return f(*args)
    except EnvFault:
        raise
    except Exception as e:  # the user's env: whatever it raises stops the actor, named
        raise _fault(spec, i, c, f"{what} raised {type(e).__name__}: {e}") from e


def _episodes(copies, spec, step_all):
    """Steps the copies until none runs; ``step_all(rows, active)`` gives one (action,
    probability) per active copy."""
    rows = np.zeros((len(copies), spec.input_dim), dtype=np.float32)
    symbols = [(NO_OBSERVATION, 0)] * len(copies)
    while any(c.running for c in copies):
        active = [i for i, c in enumerate(copies) if c.running]
        for i in active:
            c = copies[i]
            _call(spec, i, c, "write_input", c.env.write_input, rows[i])
            if not np.all(np.isfinite(rows[i])):
                bad = int(np.flatnonzero(~np.isfinite(rows[i]))[0])
                raise _fault(spec, i, c, f"input value {bad} is {rows[i][bad]}")
            symbols[i] = _call(spec, i, c, "symbol", symbols_of, c.env)
            first = len(c.actions) == c.episode_starts[-1]
            problem = spec.symbols.check_step(*symbols[i], first)
            if problem is not None:
                raise _fault(spec, i, c, problem)
        picks = step_all(rows, active)
        for i, (action, prob) in zip(active, picks):
            c = copies[i]
            got = _call(spec, i, c, "step", c.env.step, action, c.env_rng)
            try:
                reward, terminated, truncated = got
                reward = float(reward)
            except (TypeError, ValueError):
                raise _fault(spec, i, c, f"step returned {got!r}, not (reward, terminated, "
                                         "truncated)") from None
            scaled = float(np.float32(reward * spec.reward_scale))
            if not math.isfinite(scaled):
                raise _fault(spec, i, c, f"reward {reward} is not finite")
            c.inputs.append(rows[i].copy())
            c.actions.append(action)
            c.rewards.append(scaled)
            c.terminated.append(int(bool(terminated)))
            c.truncated.append(int(bool(truncated)))
            c.probs.append(prob)
            c.observations.append(symbols[i][0])
            c.visible.append(symbols[i][1])
            if terminated or truncated:
                if c.last_episode:
                    c.running = False
                else:
                    _call(spec, i, c, "reset", c.env.reset, c.env_rng)
                    c.episode_starts.append(len(c.actions))


def _batch(copies, input_dim) -> Batch:
    starts, offset = [], 0
    for c in copies:
        starts.extend(s + offset for s in c.episode_starts)
        offset += len(c.actions)
    cat = lambda name, dtype: np.array([v for c in copies for v in getattr(c, name)], dtype)
    inputs = [row for c in copies for row in c.inputs]
    return Batch(
        inputs=np.array(inputs, dtype=np.float32).reshape(-1, input_dim),
        actions=cat("actions", np.uint32),
        rewards=cat("rewards", np.float32),
        terminated=cat("terminated", np.uint8),
        truncated=cat("truncated", np.uint8),
        behaviour_probs=cat("probs", np.float32),
        episode_starts=np.array(starts, dtype=np.uint32),
        observations=cat("observations", np.uint32),
        visible=cat("visible", np.uint32),
    )


def _run_copies(template, network, params, seed, paths, quota=None, greedy=False) -> Batch:
    """Deep copies of ``template``, copy c on ``stream(seed, paths[c] + [purpose])``, stepped
    with the policy ``params``: with a ``quota``, whole episodes until a copy has that many
    steps; without, one episode each (actions the most probable ones with ``greedy``)."""
    spec = template.spec()
    runs = []
    for path in paths:
        run = _Copy(copy.deepcopy(template), stream(seed, path + [ENV_STREAM]),
                    stream(seed, path + [POLICY_STREAM]), last_episode=quota is None)
        run.env.reset(run.env_rng)
        runs.append(run)

    def step_all(rows, active):
        probs = network.probabilities(params, rows[active])
        picks = []
        for k, i in enumerate(active):
            c = runs[i]
            action = int(np.argmax(probs[k])) if greedy else c.policy_rng.action(probs[k])
            if quota is not None and len(c.actions) + 1 >= quota:
                c.last_episode = True
            picks.append((action, float(np.float32(probs[k][action]))))
        return picks

    _episodes(runs, spec, step_all)
    return _batch(runs, spec.input_dim)


def sample_slot(template, network: Network, params, seed: int, iteration: int, slot: int,
                copies: int, steps_per_copy: int) -> Batch:
    """The batch of one slot of gradient work, from deep copies of ``template``."""
    paths = [[iteration, slot, c] for c in range(max(copies, 1))]
    return _run_copies(template, network, params, seed, paths, quota=max(steps_per_copy, 1))


def sample_candidates(template, network: Network, population, seed: int, iteration: int,
                      begin: int, end: int) -> Batch:
    """Evolution strategies: one whole episode for each candidate ``begin..end``, candidate
    i on ``stream(seed, [iteration, i, purpose])`` with its own parameters (row i of
    ``population``)."""
    spec = template.spec()
    runs = []
    for i in range(begin, end):
        run = _Copy(copy.deepcopy(template), stream(seed, [iteration, i, ENV_STREAM]),
                    stream(seed, [iteration, i, POLICY_STREAM]), last_episode=True)
        run.env.reset(run.env_rng)
        _episodes([run], spec,
                  lambda rows, active, i=i, run=run: [_pick(network, population[i], rows[0], run)])
        runs.append(run)
    return _batch(runs, spec.input_dim)


def sample_episodes(template, network: Network, params, seed: int, begin: int, end: int,
                    greedy: bool) -> Batch:
    """Evaluation: episodes ``begin..end`` of the policy ``params``, episode i on
    ``stream(seed, [i, purpose])``, actions sampled or, with ``greedy``, the most probable
    (the first of equals): the episodes the Rust actor and ``launcher eval`` run."""
    paths = [[i] for i in range(begin, end)]
    return _run_copies(template, network, params, seed, paths, greedy=greedy)


def _pick(network, params, row, run):
    probs = network.probabilities(params, row[None, :])[0]
    action = run.policy_rng.action(probs)
    return action, float(np.float32(probs[action]))
