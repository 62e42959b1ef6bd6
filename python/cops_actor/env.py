"""The environment a Python actor serves, and the Tiger POMDP as an example of one.

An environment announces its :class:`EnvSpec` (the learner sizes its network from it and
every process of a run must agree on it: it enters the spec hash), and steps on the random
stream the actor hands it, so that its episodes are the same whichever actor runs the slot.
"""

from dataclasses import dataclass, field
from typing import Optional, Protocol, Sequence, Tuple, Union

from .streams import Stream
from .wire import NO_OBSERVATION


@dataclass(frozen=True)
class SymbolSpec:
    """What an env says of its observations, for the exploration bonus (docs/wire-protocol.md,
    "The symbols"): ``observations`` distinct symbols (0: none declared), the values of a
    fully observed part of the state (``visible``, 0 for none), how many of the latest
    observations the input shows (``window``) and whether it shows the action that led to
    each (``actions_shown``)."""

    observations: int = 0
    visible: int = 0
    window: int = 0
    actions_shown: bool = False

    def declared(self) -> bool:
        return self.observations > 0

    def validate(self, env_id: str) -> None:
        fail = lambda what: ValueError(f"env spec `{env_id}`: {what}")
        if self == SymbolSpec():
            return
        if not 0 <= self.observations < NO_OBSERVATION or self.observations == 0:
            raise fail("symbols.observations must be 1 to 2^32 - 2 (or the whole "
                       "SymbolSpec left at its default: no symbols)")
        if not 0 <= self.visible < NO_OBSERVATION:
            raise fail("symbols.visible must be 0 to 2^32 - 2")
        if not 1 <= self.window < 1 << 32:
            raise fail("symbols.window must be at least 1")

    def check_step(self, observation: int, visible: int, first: bool) -> Optional[str]:
        """What is wrong with a step's symbols, or None (the Rust twin is
        ``SymbolSpec::check_step``)."""
        shown = "none" if observation == NO_OBSERVATION else observation
        if not self.declared():
            if observation != NO_OBSERVATION or visible != 0:
                return (f"observation symbol {shown} / visible {visible}, but the spec "
                        "declares no symbols")
            return None
        if observation == NO_OBSERVATION:
            if not first:
                return "no observation symbol, which only an episode's first step may have"
        elif not 0 <= observation < self.observations:
            return f"observation symbol {observation} outside the alphabet 0..{self.observations}"
        if not 0 <= visible < max(self.visible, 1):
            return f"visible symbol {visible} outside 0..{max(self.visible, 1)}"
        return None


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
    symbols: SymbolSpec = field(default_factory=SymbolSpec)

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
        self.symbols.validate(self.id)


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

    def symbol(self) -> Union[int, Tuple[int, int]]:
        """The symbol of the observation ``write_input`` shows newest, as ``spec().symbols``
        declares them: an int in ``0..observations``, ``NO_OBSERVATION`` before anything is
        observed, or ``(observation, visible)`` for an env with a fully observed part
        (optional: an env without it gives no symbols)."""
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
            # Heard left, heard right, a door opened; each shown with the action before it.
            symbols=SymbolSpec(observations=3, window=self.HISTORY, actions_shown=True),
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

    def symbol(self):
        if not self.rows:
            return NO_OBSERVATION  # nothing is heard before the first listen
        left, right, _ = self.rows[0]
        return 0 if left > 0 else 1 if right > 0 else 2
