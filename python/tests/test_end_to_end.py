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
    reason="needs the release build (cargo build --release && cargo build --release --example custom_actor)")


def python_actor(tmp_path, name="tiger-actor"):
    """An executable the launcher can start: this interpreter serving Tiger."""
    script = tmp_path / name
    script.write_text(f"#!/bin/sh\nexec {sys.executable} -m cops_actor --env cops_actor.env:Tiger \"$@\"\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def vec_actor(tmp_path):
    """This interpreter serving the vectorised Tiger."""
    script = tmp_path / "vec-tiger-actor"
    script.write_text(f"#!/bin/sh\nexec {sys.executable} -m cops_actor --vec-env "
                      "cops_actor.vec_env:VecTiger \"$@\"\n")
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


DIAGNOSTIC = {"wall_s", "time/sample_s", "time/update_s", "time/sps", "actors/restarts",
              "actors/rejected_batches", "actors/slot_retries", "time/explore_s"}


def deterministic(run_dir):
    """The rows' deterministic columns (the exploration model's too), as text."""
    lines = (run_dir / "metrics.csv").read_text().splitlines()
    keep = [i for i, name in enumerate(lines[0].split(",")) if name not in DIAGNOSTIC]
    return [",".join(l.split(",")[i] for i in keep) for l in lines]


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
def test_with_the_exploration_bonus_python_and_rust_tigers_give_one_run_whatever_the_actors(
        tmp_path):
    # The bonus counts the histories of the symbols the actors send: the Python Tiger must
    # send the Rust Tiger's, and the counts must not depend on who sampled which slot.
    sets = ("sampling.steps_per_iteration=1000", 'exploration.model="cts-timestep"',
            "exploration.c=0.5")
    rust = deterministic(run(tmp_path, "rust-x", RUST_TIGER, iterations=6, sets=sets))
    plain = deterministic(run(tmp_path, "rust-plain", RUST_TIGER, iterations=6,
                              sets=sets[:1]))
    assert len(rust) == 7 and rust[1:] != plain[1:]
    header = rust[0].split(",")
    bonus = float(rust[-1].split(",")[header.index("explore/bonus_mean")])
    assert bonus > 0
    assert deterministic(run(tmp_path, "rust-1", RUST_TIGER, actors=1, iterations=6,
                             sets=sets)) == rust
    assert deterministic(run(tmp_path, "python-x", python_actor(tmp_path), iterations=6,
                             sets=sets)) == rust
    assert deterministic(run(tmp_path, "mixed-x", mixed_actor(tmp_path), actors=3,
                             iterations=6, sets=sets)) == rust
    assert deterministic(run(tmp_path, "vec-x", vec_actor(tmp_path), iterations=6,
                             sets=sets)) == rust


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
    assert deterministic(run(tmp_path, "vec-cem", vec_actor(tmp_path), iterations=4,
                             sets=sets)) == rust


def broken_actor(tmp_path):
    """Serves a Tiger whose second step raises, every time."""
    module = tmp_path / "broken_tiger.py"
    module.write_text(
        "from cops_actor import Tiger\n"
        "class Broken(Tiger):\n"
        "    def step(self, action, rng):\n"
        "        if self.steps == 1:\n"
        "            raise ValueError('the door is stuck')\n"
        "        return super().step(action, rng)\n")
    script = tmp_path / "broken-actor"
    script.write_text(f"#!/bin/sh\nexec {sys.executable} -m cops_actor --env broken_tiger:Broken "
                      "\"$@\"\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


@needs_build
def test_an_env_that_always_fails_is_given_up_after_three_starts_and_quoted(tmp_path):
    run_dir = tmp_path / "broken"
    out = subprocess.run(
        [str(LAUNCHER), "--actors", "1", "--actor-cmd", str(broken_actor(tmp_path)),
         "--config", str(ROOT / "tests" / "tiger.toml"), "--iterations", "3",
         "--run-dir", str(run_dir)],
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "PYTHONPATH": f"{ROOT / 'python'}:{tmp_path}"})
    assert out.returncode == 1, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert "3 times in a row without sending a slot" in last, out.stderr
    assert "it said: error: actor 0: env `custom:tiger`, copy " in last, out.stderr
    assert "step 1: step raised ValueError: the door is stuck" in last, out.stderr
    log = (run_dir / "actor-0.log").read_text()
    assert log.count("--- actor 0 started") == 3
    # The learner's log says why it stopped, and no header-only metrics table is left.
    assert "--- launcher: stopping the learner: no actor is left: actor 0 exited" \
        in (run_dir / "learner.log").read_text()
    assert not (run_dir / "metrics.csv").exists()


def evaluate(run_dir, *flags):
    out = subprocess.run(
        [str(LAUNCHER), "eval", str(run_dir), "--episodes", "150", *flags], capture_output=True,
        text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT / "python")})
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


@needs_build
def test_a_python_envs_run_is_evaluated_by_its_own_actor_like_by_the_rust_one(tmp_path):
    # `launcher eval` starts the run's own actor command (launch.toml): the Python Tiger's
    # episodes are the Rust Tiger's, sampled and greedy, whatever the actor count.
    sets = ("sampling.steps_per_iteration=1000", 'exploration.model="cts-timestep"',
            "exploration.c=0.5")
    run_dir = run(tmp_path, "python-eval", python_actor(tmp_path), iterations=4, sets=sets)
    for greedy in ((), ("--greedy",)):
        own = evaluate(run_dir, *greedy)
        assert "custom:tiger after 4 iterations" in own and "150 episodes" in own, own
        assert evaluate(run_dir, "--actors", "1", *greedy) == own
        assert evaluate(run_dir, "--actor-cmd", str(RUST_TIGER), *greedy) == own
        assert evaluate(run_dir, "--actor-cmd", str(vec_actor(tmp_path)), *greedy) == own
    assert evaluate(run_dir) != evaluate(run_dir, "--greedy")


@needs_build
def test_an_actor_that_cannot_evaluate_is_named_and_leaves_nothing(tmp_path):
    run_dir = run(tmp_path, "python-broken", python_actor(tmp_path), iterations=1)
    broken = tmp_path / "broken-actor"
    broken.write_text("#!/bin/sh\necho 'cannot open my simulator' >&2\nexit 4\n")
    broken.chmod(broken.stat().st_mode | stat.S_IEXEC)
    out = subprocess.run([str(LAUNCHER), "eval", str(run_dir), "--actor-cmd", str(broken)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    last = out.stderr.strip().splitlines()[-1]
    assert "exited before announcing their env" in last and "cannot open my simulator" in last
