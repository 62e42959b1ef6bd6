"""A Python actor stopped by SIGINT or SIGTERM, while it waits for a learner or while it
serves one: exit 130, one line on stderr, and nothing of the run left in /dev/shm or
/tmp/iceoryx2 once the last process is out (the Rust actor's contract)."""

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from cops_actor.services import run_files

ROOT = Path(__file__).resolve().parents[2]
LEARNER = ROOT / "target" / "release" / "learner"


def actor(run_id):
    return subprocess.Popen(
        [sys.executable, "-m", "cops_actor", "--env", "cops_actor.env:Tiger", "--run-id", run_id,
         "--actor-id", "0"],
        stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "python")})


def stopped(process, sig):
    process.send_signal(sig)
    _, err = process.communicate(timeout=30)
    return process.returncode, err.strip().splitlines()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_waiting_for_a_learner_exits_130_and_leaves_nothing(sig):
    run_id = f"pysig{uuid.uuid4().hex[:8]}"
    a = actor(run_id)
    deadline = time.monotonic() + 30
    while not run_files(run_id) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert run_files(run_id), "the actor never opened its services"
    time.sleep(0.5)
    code, lines = stopped(a, sig)
    assert code == 130 and lines == ["error: actor 0: stopped by a signal"], lines
    assert run_files(run_id) == []


@pytest.mark.skipif(not LEARNER.exists(), reason="needs the release build")
def test_a_signal_while_serving_exits_130_and_the_last_one_out_cleans_up(tmp_path):
    run_id = f"pysig{uuid.uuid4().hex[:8]}"
    learner = subprocess.Popen(
        [str(LEARNER), "--run-id", run_id, "--config", str(ROOT / "tests" / "tiger.toml"),
         "--iterations", "100000", "--run-dir", str(tmp_path), "--log", "-"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    a = actor(run_id)
    try:
        metrics = tmp_path / "metrics.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (
                not metrics.exists() or len(metrics.read_text().splitlines()) < 3):
            time.sleep(0.1)
        assert len(metrics.read_text().splitlines()) >= 3, "no iteration was made"
        code, lines = stopped(a, signal.SIGTERM)
        assert code == 130 and lines[-1] == "error: actor 0: stopped by a signal", lines
    finally:
        learner.send_signal(signal.SIGTERM)
        learner.wait(timeout=60)
        if a.poll() is None:
            a.kill()
    deadline = time.monotonic() + 10
    while run_files(run_id) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert run_files(run_id) == []
