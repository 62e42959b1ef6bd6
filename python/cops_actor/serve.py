"""`serve(env, run_id, actor_id)`: one actor of a run, answering the learner until it says
to stop (docs/wire-protocol.md, "The flow"; the Rust twin is `actor/src/serve.rs` with
`protocol/src/transport/iceoryx/actor_end.rs`)."""

import ctypes
import gc
import signal
import sys
import time
import tomllib
from dataclasses import dataclass

import iceoryx2 as iox2
import numpy as np

from .network import Network
from . import sampler as per_object
from . import vec_sampler
from .sampler import EnvFault
from .services import leave_run, open_services, run_config
from .wire import (CHOICE_GREEDY, CHOICE_SAMPLE, CLOSED, DESCRIPTION, EVERY_ACTOR, HASH_SCHEME,
                   PROTOCOL_VERSION, SHUTDOWN, WAIT, WORK, CopsWorkAnswer, CopsWorkRequest, batch_layout, spec_payload)

CENSUS_SECONDS = 1.0
# Written to standard error after the first slot sent (the Rust twin's `FIRST_SLOT_LINE`):
# the launcher tells an actor that died after doing work from one that cannot work at all.
FIRST_SLOT_LINE = "actor: first slot sent"


class ServeError(RuntimeError):
    """Why an actor stopped before the learner told it to (one line)."""


@dataclass
class Report:
    slots: int = 0
    steps: int = 0


def fnv1a(text: str) -> int:
    h = 0xCBF29CE484222325
    for byte in text.encode():
        h = ((h ^ byte) * 0x100000001B3) & 0xFFFF_FFFF_FFFF_FFFF
    return h


def _debug_f64(v: float) -> str:
    """Rust's `{:?}` of an f64 for the values specs hold (shortest round trip, `.0` kept)."""
    text = repr(float(v))
    if "e" in text:
        raise ServeError(f"spec value {v} needs Rust's exponent format, which is not written here")
    return text


def spec_hash(spec, network: Network) -> int:
    """The spec hash (docs/wire-protocol.md, "The spec hash")."""
    horizon = "None" if spec.horizon is None else f"Some({spec.horizon})"
    text = (f"cops|{HASH_SCHEME}|{spec.id}|{spec.input_dim}|{spec.n_actions}|"
            f"{_debug_f64(spec.discount)}|{horizon}|{_debug_f64(spec.reward_scale)}")
    if spec.options:
        text += f"|options:{spec.options}"
    for name, offset, shape in network.blocks():
        text += f"|{name}@{offset}:[{', '.join(str(s) for s in shape)}]"
    return fnv1a(text)


def _symbols_table(symbols) -> dict:
    """The `[spec.symbols]` table the learner's description writes for ``symbols`` (none when
    nothing is declared; `visible` only when not 0)."""
    if symbols.observations == 0 and symbols.visible == 0 and symbols.window == 0 \
            and not symbols.actions_shown:
        return {}
    table = {"observations": symbols.observations, "window": symbols.window,
             "actions_shown": symbols.actions_shown}
    if symbols.visible:
        table["visible"] = symbols.visible
    return table


class _Stop(Exception):
    pass


class _End:
    """The actor's ports and the waits between them."""

    def __init__(self, run_id, actor_id):
        self.run_id, self.actor_id = run_id, actor_id
        self.s = open_services(run_id, f"actor_{actor_id}")
        self.requests = self.s.work_requests.publisher_builder().create()
        self.answers = self.s.work_answers.subscriber_builder().create()
        self.weights = self.s.weights.subscriber_builder().create()
        self.batches = (self.s.trajectories.publisher_builder()
                        .initial_max_slice_len(1 << 18)
                        .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo).create())
        self.wake_learner = self.s.wake_learner.notifier_builder().create()
        self.wake_me = self.s.wake_actors.listener_builder().create()
        self.spec_pub = self.s.spec.publisher_builder().create()
        self.description = self.s.description.subscriber_builder().create()
        self.sequence, self.spec_hash = 0, 0
        self.latest = None  # (policy_version, n_candidates, params [c, n])
        self.learner_seen, self.last_census = False, 0.0
        self.stop = False

    def close(self):
        for name in ("requests", "answers", "weights", "batches", "wake_learner", "wake_me",
                     "spec_pub", "description", "s"):
            setattr(self, name, None)
        gc.collect()

    def wait(self, seconds):
        """Waits up to ``seconds`` for a wake-up; True if one came. A signal ends the wait
        (iceoryx2 raises for it); the next ``tend`` stops the actor."""
        try:
            got = self.wake_me.timed_wait(iox2.Duration.from_secs_f64(max(seconds, 0.001)))
        except iox2.ListenerWaitError:
            self.stop = True
            return False
        return bool(got)

    def tend(self):
        if self.stop:
            raise _Stop()
        self.spec_pub.update_connections()
        now = time.monotonic()
        if now - self.last_census >= CENSUS_SECONDS:
            self.last_census = now
            names = []
            for state in iox2.Node.list(iox2.ServiceType.Ipc, run_config(self.run_id)):
                if type(state).__name__ == "Alive" and state[0].details is not None:
                    names.append(state[0].details.name.as_str())
            alive = "learner" in names
            if self.learner_seen and not alive:
                raise ServeError("the learner of the run is gone")
            self.learner_seen |= alive

    def notify(self):
        self.wake_learner.notify()

    def announce(self, spec):
        self.spec_pub.send_copy(spec_payload(spec, self.actor_id))
        self.notify()

    def wait_description(self, seconds):
        deadline = time.monotonic() + seconds
        while True:
            latest = None
            while True:
                sample = self.description.receive()
                if sample is None:
                    break
                h = sample.user_header().contents
                n = sample.header.number_of_elements
                text = ctypes.string_at(sample.payload().as_ptr(), n).decode()
                latest = (h.protocol_version, h.status, h.spec_hash, text)
            self.tend()
            if latest is not None:
                version, status, hash_, text = latest
                if version != PROTOCOL_VERSION:
                    raise ServeError(f"the learner speaks protocol version {version}, this "
                                     f"actor {PROTOCOL_VERSION}")
                if status == CLOSED:
                    raise ServeError(f"the learner closed the run: {text}")
                if status != DESCRIPTION:
                    raise ServeError(f"run description: unknown status {status}")
                self.spec_hash = hash_
                return tomllib.loads(text), hash_
            if not self.wait(deadline - time.monotonic()):
                return None

    def request(self, seconds):
        self.sequence += 1
        msg = CopsWorkRequest(PROTOCOL_VERSION, self.actor_id, self.sequence)
        self.requests.send_copy(msg)
        self.notify()
        deadline = time.monotonic() + seconds
        while True:
            self.tend()
            while True:
                sample = self.answers.receive()
                if sample is None:
                    break
                a = sample.payload().contents
                if a.protocol_version != PROTOCOL_VERSION:
                    continue
                if a.actor_id == EVERY_ACTOR and a.kind == SHUTDOWN:
                    return "shutdown", None
                if a.actor_id == self.actor_id:
                    kind = {WORK: "work", WAIT: "wait", SHUTDOWN: "shutdown"}.get(a.kind, "?")
                    return kind, CopsWorkAnswer.from_buffer_copy(a)
            if not self.wait(deadline - time.monotonic()):
                return None, None

    def drain_weights(self):
        while True:
            sample = self.weights.receive()
            if sample is None:
                return
            h = sample.user_header().contents
            if h.protocol_version != PROTOCOL_VERSION or h.spec_hash != self.spec_hash:
                raise ServeError(f"weights of protocol {h.protocol_version} / spec hash "
                                 f"{h.spec_hash:#x} do not match this actor's "
                                 f"{PROTOCOL_VERSION} / {self.spec_hash:#x}")
            n = sample.header.number_of_elements
            candidates = max(h.n_candidates, 1)
            if n != h.n_params * candidates:
                raise ServeError(f"weights message: header says {h.n_params} parameters x "
                                 f"{h.n_candidates} candidates, payload holds {n} values")
            values = np.ctypeslib.as_array((ctypes.c_float * n).from_address(
                sample.payload().as_ptr())).astype(np.float64)
            self.latest = (h.policy_version, candidates, values.reshape(candidates, h.n_params))

    def weights_for(self, version, seconds):
        deadline = time.monotonic() + seconds
        while True:
            self.tend()
            self.drain_weights()
            if self.latest is not None:
                if self.latest[0] == version:
                    return self.latest
                if self.latest[0] > version:
                    return None
            if not self.wait(deadline - time.monotonic()):
                return None

    def send(self, batch, answer, policy_version, spec, edit=None):
        offsets, words = batch_layout(batch.n_steps, len(batch.episode_starts), spec.input_dim)
        sample = self.batches.loan_slice_uninit(words)
        h = sample.user_header().contents
        h.protocol_version, h.actor_id, h.spec_hash = PROTOCOL_VERSION, self.actor_id, self.spec_hash
        h.policy_version, h.iteration, h.slot = policy_version, answer.iteration, answer.slot
        h.input_dim, h.n_actions, h.reserved = spec.input_dim, spec.n_actions, 0
        h.n_steps, h.n_episodes = batch.n_steps, len(batch.episode_starts)
        for i, o in enumerate(offsets):
            h.offsets[i] = o
        raw = np.ctypeslib.as_array((ctypes.c_uint8 * (8 * words)).from_address(
            sample.payload().as_ptr()))
        raw[:] = 0
        arrays = (batch.inputs, batch.actions, batch.rewards, batch.terminated,
                  batch.truncated, batch.behaviour_probs, batch.episode_starts,
                  batch.observations, batch.visible)
        for o, a in zip(offsets, arrays):
            b = np.ascontiguousarray(a).view(np.uint8).ravel()
            raw[8 * o : 8 * o + b.size] = b
        if edit is not None:
            edit(h, raw, offsets)
        sample.assume_init().send()
        self.notify()


def serve(env, run_id: str, actor_id: int, *, learner_wait=600.0, silence=120.0,
          edit_batch=None, vectorised=False) -> Report:
    """Serves ``env`` as actor ``actor_id`` of run ``run_id`` until the learner says stop.
    With ``vectorised``, ``env`` is a vectorised env's class or factory
    (:mod:`cops_actor.vec_env`), called with the number of copies of each slot.
    ``edit_batch(header, raw_bytes, word_offsets)`` may change a batch before it is sent (for
    tests of the learner's checks)."""
    if vectorised:
        make, sampling = env, vec_sampler
        spec = make(1).spec()
    else:
        make, sampling = env, per_object
        spec = env.spec()
    spec.validate()
    end = _End(run_id, actor_id)
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def stop(*_):
        end.stop = True

    for s in previous:
        signal.signal(s, stop)
    report = Report()
    try:
        end.announce(spec)
        started = time.monotonic()
        while True:
            got = end.wait_description(1.0)
            if got is not None:
                break
            if time.monotonic() - started > learner_wait:
                raise ServeError(f"no learner described run `{run_id}` within {learner_wait:.0f} s")
        description, their_hash = got
        theirs = description["spec"]
        mine = {"id": spec.id, "input_dim": spec.input_dim, "n_actions": spec.n_actions,
                "symbols": _symbols_table(spec.symbols)}
        if any(theirs.get(k, {} if k == "symbols" else None) != v for k, v in mine.items()):
            raise ServeError(f"the learner of this run uses env `{theirs.get('id')}` "
                             f"(input {theirs.get('input_dim')}, {theirs.get('n_actions')} "
                             f"actions, symbols {theirs.get('symbols', {})}); this actor's is "
                             f"`{spec.id}` (input {spec.input_dim}, {spec.n_actions} actions, "
                             f"symbols {mine['symbols']})")
        network = Network(description["network"], spec.input_dim, spec.n_actions)
        ours = spec_hash(spec, network)
        if ours != their_hash:
            raise ServeError(f"spec hash {their_hash:#x} of the learner differs from this "
                             f"actor's {ours:#x}")
        quiet = 0.0
        while True:
            t = time.monotonic()
            kind, answer = end.request(0.5)
            if kind is None:
                quiet += time.monotonic() - t
                if quiet > silence:
                    raise ServeError(f"no answer from the learner for {silence:.0f} s")
                continue
            quiet = 0.0
            if kind == "shutdown":
                return report
            if kind == "wait":
                end.wait(0.5)
                continue
            if kind != "work":
                raise ServeError("work answer: unknown kind")
            waited = 0.0
            while end.latest is None or end.latest[0] != answer.policy_version:
                t = time.monotonic()
                got = end.weights_for(answer.policy_version, 0.5)
                if got is not None:
                    break
                if end.latest is not None and end.latest[0] > answer.policy_version:
                    break
                waited += time.monotonic() - t
                if waited > silence:
                    raise ServeError(f"weights version {answer.policy_version} never came")
            if end.latest is None or end.latest[0] != answer.policy_version:
                continue  # a stale answer: ask again
            _, candidates, params = end.latest
            if answer.episode_end > answer.episode_begin:
                if answer.choice not in (CHOICE_SAMPLE, CHOICE_GREEDY):
                    raise ServeError(f"work answer: unknown action choice {answer.choice}")
                if candidates != 1 or answer.candidate_end > answer.candidate_begin:
                    raise ServeError("work answer: evaluation episodes need one policy")
                batch = sampling.sample_episodes(make, network, params[0], answer.seed,
                                                 answer.episode_begin, answer.episode_end,
                                                 answer.choice == CHOICE_GREEDY)
            elif answer.candidate_end > answer.candidate_begin:
                if answer.candidate_end > candidates:
                    raise ServeError(f"work answer: candidates up to {answer.candidate_end}, "
                                     f"the weights hold {candidates}")
                batch = sampling.sample_candidates(make, network, params, answer.seed,
                                                   answer.iteration, answer.candidate_begin,
                                                   answer.candidate_end)
            else:
                batch = sampling.sample_slot(make, network, params[0], answer.seed,
                                             answer.iteration, answer.slot, answer.copies,
                                             answer.steps_per_copy)
            end.send(batch, answer, answer.policy_version, spec, edit_batch)
            report.slots += 1
            report.steps += batch.n_steps
            if report.slots == 1:
                print(FIRST_SLOT_LINE, file=sys.stderr, flush=True)
    except EnvFault as e:
        raise ServeError(str(e)) from None
    except _Stop:
        raise ServeError("stopped by a signal")
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        end.close()
        leave_run(run_id)
