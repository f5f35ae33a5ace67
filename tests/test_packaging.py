"""The built wheel carries the assets: the envs work when installed outside the checkout."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

SMOKE = """
import pathlib, sys
import gymnasium as gym, kopt_gym
from kopt_gym.paths import ASSETS_DIR
prefix = pathlib.Path(sys.prefix).resolve()
assert pathlib.Path(kopt_gym.__file__).resolve().is_relative_to(prefix), kopt_gym.__file__
assert ASSETS_DIR.resolve().is_relative_to(prefix), ASSETS_DIR
for name in ("polyflap", "cylinder", "double_cylinder"):
    env = gym.make("kopt_gym/Push-v0", object=name)
    env.reset(seed=0)
    env.step(env.action_space.sample())
env = gym.make("kopt_gym/Handover-v0", object="lego_toy")
env.reset(seed=0)
env.step(env.action_space.sample())
import baselines, predictors
print("ok", kopt_gym.__version__)
"""


@pytest.mark.slow
def test_wheel_installed_outside_the_checkout_runs_the_envs(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation",
         "-w", str(wheels), "-q"],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    (wheel,) = wheels.glob("kopt_gym-*.whl")
    env_dir = tmp_path / "venv"
    # System site-packages give the dependencies; the wheel's own copy of kopt_gym comes first.
    venv.create(env_dir, system_site_packages=True, with_pip=True)
    python = env_dir / "bin" / "python"
    subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    clean_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [str(python), "-c", SMOKE], cwd=run_dir, env=clean_env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("ok 0.1.0")
