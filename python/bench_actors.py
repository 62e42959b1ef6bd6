"""Sampling speed of the Tiger actors, Rust against Python (per-object and vectorised), in
one run of this script on one machine (a benchmark, not a test: it asserts nothing).

    cargo build --release && cargo build --release --example custom_actor
    target/python-venv/bin/python python/bench_actors.py [--copies 32] [--iterations 12]

Each variant trains Tiger with two actor processes (the learner and the launcher as for any
run), 2 slots of COPIES copies an iteration; the figure is env steps over the median
iteration's sampling time (`time/sample_s`: from the weights' publication to the last
batch), so the learner's update is not counted. The first two iterations (start-up) are
left out.
"""

import argparse
import csv
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCHER = ROOT / "target" / "release" / "launcher"
RUST_TIGER = ROOT / "target" / "release" / "examples" / "custom_actor"


def cpu() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def script(tmp: Path, name: str, flag: str, target: str) -> Path:
    path = tmp / name
    path.write_text(f"#!/bin/sh\nexec {sys.executable} -m cops_actor {flag} {target} \"$@\"\n")
    path.chmod(0o755)
    return path


def steps_per_second(tmp: Path, name: str, actor: Path, copies: int, iterations: int) -> float:
    run_dir = tmp / name
    steps = 2 * copies * 256
    out = subprocess.run(
        [str(LAUNCHER), "--actors", "2", "--actor-cmd", str(actor), "--config",
         str(ROOT / "tests" / "tiger.toml"), "--iterations", str(iterations), "--run-dir",
         str(run_dir), "--set", "sampling.slots=2", "--set", f"sampling.envs_per_slot={copies}",
         "--set", f"sampling.steps_per_iteration={steps}"],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "python")})
    if out.returncode != 0:
        sys.exit(f"{name}: {out.stderr.strip().splitlines()[-1]}")
    rows = list(csv.DictReader(open(run_dir / "metrics.csv")))[2:]
    previous = 0
    rates = []
    for row in list(csv.DictReader(open(run_dir / "metrics.csv"))):
        done = int(row["env_steps"])
        rates.append((done - previous, float(row["time/sample_s"])))
        previous = done
    rates = rates[2:]
    return statistics.median(n / s for n, s in rates if s > 0), len(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=32)
    parser.add_argument("--iterations", type=int, default=12)
    args = parser.parse_args()
    for binary in (LAUNCHER, RUST_TIGER):
        if not binary.exists():
            sys.exit(f"{binary} is missing: cargo build --release && cargo build --release --example custom_actor")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        variants = [
            ("rust", RUST_TIGER),
            ("python-vectorised", script(tmp, "vec", "--vec-env", "cops_actor.vec_env:VecTiger")),
            ("python-per-object", script(tmp, "obj", "--env", "cops_actor.env:Tiger")),
        ]
        print(f"Tiger, 2 actors, 2 slots of {args.copies} copies, {os.cpu_count()} cores, {cpu()}")
        rust = None
        for name, actor in variants:
            rate, n = steps_per_second(tmp, name, actor, args.copies, args.iterations)
            rust = rust or rate
            print(f"{name:18} {rate / 1000:8.1f} k steps/s  ({rate / rust:.2f} of rust; "
                  f"median of {n} iterations)")


if __name__ == "__main__":
    main()
