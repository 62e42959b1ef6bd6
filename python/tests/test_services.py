"""The services as this package opens them are the learner's: a learner started after a
Python process created every service of its run opens them all and waits for actors (a
service with other settings would kill it with `DoesNotSupportRequested...`)."""

import gc
import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

import pytest

from cops_actor.services import open_services

ROOT = Path(__file__).resolve().parents[2]
LEARNER = ROOT / "target" / "release" / "learner"


def remove_run_files(run_id):
    """What a process that exits without dropping its iceoryx2 objects leaves behind."""
    prefix = f"cops_{run_id}_"
    for base in (Path("/dev/shm"), Path("/tmp/iceoryx2")):
        for path in base.rglob(f"{prefix}*") if base.exists() else []:
            if path.is_file():
                path.unlink(missing_ok=True)


@pytest.mark.skipif(not LEARNER.exists(), reason="needs target/release/learner (cargo build --release)")
def test_a_learner_opens_the_services_a_python_actor_created(tmp_path):
    run_id = f"py{uuid.uuid4().hex[:10]}"
    services = open_services(run_id, "actor_0")
    learner = subprocess.Popen(
        [str(LEARNER), "--run-id", run_id, "--config", str(ROOT / "tests" / "tiger.toml"),
         "--run-dir", str(tmp_path), "--actor-wait-s", "30", "--log", "-"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)
        alive = learner.poll() is None
    finally:
        learner.send_signal(signal.SIGINT)
        try:
            out, err = learner.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            learner.kill()
            out, err = learner.communicate()
        del services
        gc.collect()
        remove_run_files(run_id)
    assert alive, f"the learner stopped: {err}"
    # Stopped by our SIGINT, and by nothing before it.
    assert learner.returncode == 130 and "stopped by a signal" in err, err
    assert "DoesNotSupport" not in err, err
    assert not any(p.name.startswith(f"cops_{run_id}_") for p in Path("/dev/shm").iterdir())
