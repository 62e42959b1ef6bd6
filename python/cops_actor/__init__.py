"""Serve a Python environment to the COPS learner (see docs/wire-protocol.md).

* :mod:`cops_actor.streams`: the run's random streams, value for value as the Rust actors
  draw them, so that a Python actor's batches are the ones a Rust actor would send.
* :mod:`cops_actor.wire`: the payloads and headers as ctypes structures, with their iceoryx2
  type names, and the batch's word layout.
* :mod:`cops_actor.env`: the environment interface, and the Tiger POMDP as an example.
* :mod:`cops_actor.vec_env`: vectorised envs (all copies of a slot in one object), with
  :mod:`cops_actor.vstreams` and :mod:`cops_actor.vec_sampler` behind them.
"""

from .streams import Stream, stream
from .env import Env, EnvSpec, SymbolSpec, Tiger
from .wire import NO_OBSERVATION
from .vstreams import VecStream
from .vec_env import VecTiger

__all__ = ["Stream", "stream", "Env", "EnvSpec", "SymbolSpec", "Tiger", "NO_OBSERVATION",
           "VecStream", "VecTiger"]
