"""The README's Python lines, run as written from a copy of the checkout: a fresh virtual
environment, the package with its `gym` extra, the actor script, and a launcher run of Tiger
over two Python actors."""

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / "target" / "release" / "launcher"


def readme_block(heading: str) -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split(f"## {heading}\n", 1)[1]
    return re.search(r"```sh\n(.*?)```", section, re.S).group(1)


@pytest.mark.skipif(not LAUNCHER.exists(), reason="needs the release build (cargo build --release)")
def test_the_readmes_python_lines_run_as_written(tmp_path):
    block = readme_block("Python actors")
    assert "target/release/launcher" in block and ".venv/bin/pip" in block
    # A checkout as the README's reader has it: its files, and the build in target/.
    for name in ("python", "tests", "target"):
        (tmp_path / name).symlink_to(ROOT / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    out = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = list((tmp_path / "runs").glob("*/metrics.csv"))
    assert len(runs) == 1, list((tmp_path / "runs").iterdir())
    rows = runs[0].read_text().splitlines()
    assert len(rows) == 301  # tests/tiger.toml's 300 iterations and the header
