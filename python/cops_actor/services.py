"""The run's iceoryx2 services, opened with exactly the settings the learner creates them
with (docs/wire-protocol.md, "Transport, names, limits"): a service opened with other
settings is refused, or refuses the learner."""

import ctypes
import os
from dataclasses import dataclass

import iceoryx2 as iox2

from .wire import (CopsBatchHeader, CopsDescriptionHeader, CopsSpec, CopsWeightsHeader,
                   CopsWorkAnswer, CopsWorkRequest)

# The most actors a run takes; every service allows A + 4 nodes.
MAX_ACTORS = 16
MAX_HELD_BATCHES = 72


@dataclass
class Services:
    node: object
    weights: object
    trajectories: object
    work_requests: object
    work_answers: object
    wake_learner: object
    wake_actors: object
    spec: object
    description: object


def run_config(run_id: str):
    """The iceoryx2 config of run ``run_id``: its own prefix ``cops_<run id>_``."""
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(f"cops_{run_id}_")
    return config


def open_services(run_id: str, node_name: str) -> Services:
    """Opens (or creates) every service of ``run_id`` for a node named ``node_name``
    (``actor_N`` for actor N)."""
    a, nodes = MAX_ACTORS, MAX_ACTORS + 4
    node = (iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(node_name))
            .config(run_config(run_id))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc))

    def pubsub(name, payload, header=None, *, history, buffer, overflow, publishers,
               subscribers, borrowed=None):
        b = node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(payload)
        if header is not None:
            b = b.user_header(header)
        b = (b.history_size(history).subscriber_max_buffer_size(buffer)
             .enable_safe_overflow(overflow).max_publishers(publishers)
             .max_subscribers(subscribers).max_nodes(nodes))
        if borrowed is not None:
            b = b.subscriber_max_borrowed_samples(borrowed)
        return b.open_or_create()

    def event(name):
        return (node.service_builder(iox2.ServiceName.new(name)).event()
                .max_notifiers(a + 2).max_listeners(a + 2).max_nodes(nodes).open_or_create())

    return Services(
        node=node,
        weights=pubsub("weights", iox2.Slice[ctypes.c_float], CopsWeightsHeader, history=1,
                       buffer=1, overflow=True, publishers=1, subscribers=a),
        trajectories=pubsub("trajectories", iox2.Slice[ctypes.c_uint64], CopsBatchHeader,
                            history=0, buffer=2 * a, overflow=False, publishers=a,
                            subscribers=1, borrowed=MAX_HELD_BATCHES),
        work_requests=pubsub("work_requests", CopsWorkRequest, history=0, buffer=4 * a,
                             overflow=True, publishers=a, subscribers=1),
        work_answers=pubsub("work_answers", CopsWorkAnswer, history=0, buffer=4 * a,
                            overflow=True, publishers=1, subscribers=a),
        wake_learner=event("wake_learner"),
        wake_actors=event("wake_actors"),
        spec=pubsub("spec", CopsSpec, history=1, buffer=2 * a, overflow=True, publishers=a,
                    subscribers=2),
        description=pubsub("description", iox2.Slice[ctypes.c_uint8], CopsDescriptionHeader,
                           history=1, buffer=1, overflow=True, publishers=1, subscribers=a),
    )


def run_files(run_id: str):
    """Every file of run ``run_id`` in /dev/shm and /tmp/iceoryx2 (at any depth)."""
    prefix = f"cops_{run_id}_"
    found = []
    for top in ("/dev/shm", "/tmp/iceoryx2"):
        for folder, _, names in os.walk(top):
            found.extend(os.path.join(folder, n) for n in names if n.startswith(prefix))
    return found


def leave_run(run_id: str) -> int:
    """Call after this process dropped its end of run ``run_id``: when no process of the run
    is left alive, removes every file of the run (iceoryx2 keeps a per-prefix management file
    by design, and dead nodes leave theirs); the last process out cleans up. Returns how many
    files went (the Rust twin is ``protocol::transport::iceoryx::leave_run``)."""
    try:
        states = iox2.Node.list(iox2.ServiceType.Ipc, run_config(run_id))
    except Exception:  # nothing to list: nothing of the run is left to judge by
        return 0
    if any(type(state).__name__ == "Alive" for state in states):
        return 0
    removed = 0
    for path in run_files(run_id):
        try:
            os.remove(path)
            removed += 1
        except OSError:
            pass
    return removed
