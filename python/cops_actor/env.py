"""The environment a Python actor serves, and the Tiger POMDP as an example of one.

An environment announces its :class:`EnvSpec` (the learner sizes its network from it and
every process of a run must agree on it: it enters the spec hash), and steps on the random
stream the actor hands it, so that its episodes are the same whichever actor runs the slot.
"""

from dataclasses import dataclass
from typing import Optional, Protocol, Sequence, Tuple

from .streams import Stream


@dataclass(frozen=True)
class EnvSpec:
    """What the learner needs to know of an environment (the `[spec]` of the description)."""

    id: str
    input_dim: int
    n_actions: int
    discount: float
    horizon: Optional[int]
    reward_scale: float = 1.0
    options: str = ""

    def validate(self) -> None:
        fail = lambda what: ValueError(f"env spec `{self.id}`: {what}")
        if not self.id or len(self.id.encode()) > 64:
            raise fail("id must be 1 to 64 bytes")
        if not 1 <= self.input_dim <= 1 << 24:
            raise fail("input_dim must be 1 to 2^24")
        if not 2 <= self.n_actions <= 1 << 16:
            raise fail("n_actions must be 2 to 2^16")
        if not 0.0 < self.discount <= 1.0:
            raise fail("discount must be in (0, 1]")
        if self.horizon is not None and self.horizon < 1:
            raise fail("horizon must be at least 1, or None for no cap")
        if not (self.reward_scale > 0.0 and self.reward_scale < float("inf")):
            raise fail("reward_scale must be finite and positive")
        if len(self.options.encode()) > 192:
            raise fail("options must be at most 192 bytes")


class Env(Protocol):
    """What :func:`cops_actor.serve` steps. ``step`` returns ``(reward, terminated,
    truncated)``, the reward in the env's own units (the actor applies ``reward_scale``);
    exactly the last step of an episode has ``terminated`` or ``truncated`` set."""

    def spec(self) -> EnvSpec: ...

    def reset(self, rng: Stream) -> None: ...

    def step(self, action: int, rng: Stream) -> Tuple[float, bool, bool]: ...

    def write_input(self, out) -> None:
        """Writes the policy input (``spec().input_dim`` floats) into ``out``."""
        ...

    def legal_actions(self) -> Optional[Sequence[int]]:
        """The actions allowed now, or None for all (optional)."""
        ...


class Tiger:
    """A tiger behind one of two doors; listening tells where, right 85 % of the time
    (Kaelbling, Littman & Cassandra 1998). Draw for draw the Rust example
    ``examples/custom_actor.rs``: the same spec, the same use of the stream."""

    LISTEN = 0
    HISTORY = 4
    ROW = 2 + 3
    ACCURACY = 0.85

    def __init__(self):
        self._spec = EnvSpec(
            id="custom:tiger",
            input_dim=self.HISTORY * self.ROW,
            n_actions=3,
            discount=0.95,
            horizon=20,
        )
        self.tiger_left = False
        self.rows = []  # newest first: (heard_left, heard_right, action)
        self.steps = 0

    def spec(self) -> EnvSpec:
        return self._spec

    def reset(self, rng: Stream) -> None:
        self.tiger_left = rng.below(2) == 0
        self.rows = []
        self.steps = 0

    def step(self, action: int, rng: Stream) -> Tuple[float, bool, bool]:
        if action == self.LISTEN:
            right = rng.chance(self.ACCURACY)
            heard_left = self.tiger_left == right
            reward, terminated = -1.0, False
            heard = (1.0, 0.0) if heard_left else (0.0, 1.0)
        else:
            opened_left = action == 1
            reward = -100.0 if opened_left == self.tiger_left else 10.0
            terminated, heard = True, (0.0, 0.0)
        self.rows.insert(0, (heard[0], heard[1], action))
        del self.rows[self.HISTORY :]
        self.steps += 1
        truncated = not terminated and self.steps >= self._spec.horizon
        return reward, terminated, truncated

    def write_input(self, out) -> None:
        out[:] = 0.0
        for r, (left, right, action) in enumerate(self.rows):
            base = r * self.ROW
            out[base] = left
            out[base + 1] = right
            out[base + 2 + action] = 1.0

    def legal_actions(self):
        return None
