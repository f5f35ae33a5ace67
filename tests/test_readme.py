"""Every ``python`` code block of README.md runs as is, in a fresh directory, in a new process."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from kopt_gym.envs.push.collection import collect_pushes

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def _first_line(block: str) -> str:
    return next(line for line in block.splitlines() if line.strip())[:60]


def test_readme_has_python_blocks():
    assert len(BLOCKS) >= 2


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """A fresh directory holding the small data the README's blocks read."""
    root = tmp_path_factory.mktemp("readme")
    # `runs/push/push_polyflap.h5`, as `scripts/collect.py` writes it (4 pushes, not 60).
    collect_pushes(root / "runs/push/push_polyflap.h5", "polyflap", episodes=4, workers=1,
                   progress=False)  # fmt: skip
    return root


@pytest.mark.slow
@pytest.mark.parametrize("block", BLOCKS, ids=[_first_line(b) for b in BLOCKS])
def test_readme_python_block_runs(block, workdir):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("MUJOCO_GL", "osmesa")
    env.setdefault("PYOPENGL_PLATFORM", env["MUJOCO_GL"])
    out = subprocess.run(
        [sys.executable, "-c", block], cwd=workdir, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, f"README block failed:\n{block}\n{out.stderr[-3000:]}"
