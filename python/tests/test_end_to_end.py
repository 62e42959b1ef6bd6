"""A learner served by Python Tiger actors: the deterministic metrics are bit-identical to
the same run served by the Rust Tiger (`examples/custom_actor.rs`), with two Python actors
and with one Python and one Rust actor."""

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / "target" / "release" / "launcher"
RUST_TIGER = ROOT / "target" / "release" / "examples" / "custom_actor"

needs_build = pytest.mark.skipif(
    not (LAUNCHER.exists() and RUST_TIGER.exists()),
    reason="needs the release build (cargo build --release --workspace --examples)")


def python_actor(tmp_path, name="tiger-actor"):
    """An executable the launcher can start: this interpreter serving Tiger."""
    script = tmp_path / name
    script.write_text(f"#!/bin/sh\nexec {sys.executable} -m cops_actor --env cops_actor.env:Tiger \"$@\"\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def mixed_actor(tmp_path):
    """Actor 0 in Python, every other one the Rust example."""
    script = tmp_path / "mixed-actor"
    script.write_text(
        "#!/bin/sh\n"
        "for a in \"$@\"; do [ \"$prev\" = --actor-id ] && id=$a; prev=$a; done\n"
        f"if [ \"$id\" = 0 ]; then exec {sys.executable} -m cops_actor --env cops_actor.env:Tiger \"$@\"; fi\n"
        f"exec {RUST_TIGER} \"$@\"\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def run(tmp_path, name, actor_cmd, actors=2, iterations=20, config=ROOT / "tests" / "tiger.toml",
        sets=("sampling.steps_per_iteration=1000",)):
    run_dir = tmp_path / name
    flags = [f for s in sets for f in ("--set", s)]
    out = subprocess.run(
        [str(LAUNCHER), "--actors", str(actors), "--actor-cmd", str(actor_cmd), "--config",
         str(config), "--iterations", str(iterations), "--seed", "3", *flags,
         "--run-dir", str(run_dir)],
        capture_output=True, text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT / "python")})
    assert out.returncode == 0, out.stderr
    return run_dir


def deterministic(run_dir):
    lines = (run_dir / "metrics.csv").read_text().splitlines()
    n = lines[0].split(",").index("wall_s")
    return [",".join(l.split(",")[:n]) for l in lines]


@needs_build
def test_python_actors_give_the_rust_actors_metrics(tmp_path):
    rust = deterministic(run(tmp_path, "rust", RUST_TIGER))
    assert len(rust) == 21
    assert deterministic(run(tmp_path, "python", python_actor(tmp_path))) == rust
    assert deterministic(run(tmp_path, "mixed", mixed_actor(tmp_path))) == rust
    rejected = (tmp_path / "python" / "metrics.csv").read_text().splitlines()
    header = rejected[0].split(",")
    assert all(l.split(",")[header.index("actors/rejected_batches")] == "0" for l in rejected[1:])


def faulty_actor(tmp_path):
    """Serves Tiger, but its first batch claims probabilities twice the true ones."""
    module = tmp_path / "faulty_tiger.py"
    module.write_text(
        "import sys\n"
        "import numpy as np\n"
        "from cops_actor import Tiger\n"
        "from cops_actor.serve import serve\n"
        "sent = []\n"
        "def edit(header, raw, offsets):\n"
        "    if not sent:\n"
        "        n = header.n_steps\n"
        "        p = raw[8 * offsets[5]: 8 * offsets[5] + 4 * n].view(np.float32)\n"
        "        p *= 0.5\n"
        "    sent.append(1)\n"
        "args = dict(zip(sys.argv[1::2], sys.argv[2::2]))\n"
        "serve(Tiger(), args['--run-id'], int(args['--actor-id']), edit_batch=edit)\n")
    script = tmp_path / "faulty-actor"
    script.write_text(f"#!/bin/sh\nexec {sys.executable} {module} \"$@\"\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


@needs_build
def test_a_batch_with_wrong_probabilities_is_rejected_and_counted(tmp_path):
    run_dir = run(tmp_path, "faulty", faulty_actor(tmp_path), actors=1, iterations=3)
    lines = (run_dir / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert len(lines) == 4
    assert lines[-1].split(",")[header.index("actors/rejected_batches")] == "1"
    # The slot was sampled again and the run's metrics are the undisturbed ones.
    assert deterministic(run_dir) == deterministic(run(tmp_path, "clean", python_actor(tmp_path),
                                                       actors=1, iterations=3))


@needs_build
def test_evolution_strategies_over_python_actors_give_the_rust_actors_metrics(tmp_path):
    # CEM: every candidate's episode sampled on its own streams, by whichever actor.
    sets = ('algorithm.algo="cem"',)
    rust = deterministic(run(tmp_path, "rust-cem", RUST_TIGER, iterations=4, sets=sets))
    assert len(rust) == 5
    assert deterministic(run(tmp_path, "python-cem", python_actor(tmp_path), iterations=4,
                             sets=sets)) == rust
