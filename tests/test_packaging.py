"""The built wheel carries the assets: the envs work when installed outside the checkout."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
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
from baselines.rl import experiment_ids, load_experiment  # configs shipped as package data
for env_id in experiment_ids():
    assert load_experiment(env_id).n_timesteps > 0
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
    venv.create(env_dir, with_pip=True)
    python = env_dir / "bin" / "python"
    _see_this_environments_packages(python)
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


def _see_this_environments_packages(python: Path) -> None:
    """Give the new venv the dependencies installed for the interpreter running the tests
    (a venv, or the system Python), behind its own site-packages: a ``.pth`` file listing this
    interpreter's site directories. ``system_site_packages=True`` would instead expose the
    base Python's packages, which inside a venv lack the dependencies. Directories named in a
    ``.pth`` file are not scanned for ``.pth`` files themselves, so an editable install of
    kopt_gym here does not shadow the wheel."""
    dirs = [*site.getsitepackages(), sysconfig.get_paths()["purelib"]]
    if site.ENABLE_USER_SITE:
        dirs.append(site.getusersitepackages())
    target = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True,
    ).stdout.strip()  # fmt: skip
    existing = [d for d in dict.fromkeys(dirs) if Path(d).is_dir()]
    (Path(target) / "_kopt_gym_test_parent.pth").write_text("\n".join(existing) + "\n")


def _make_python(path: str) -> str:
    """The interpreter `make -n test` would run with ``path`` as PATH."""
    out = subprocess.run(
        ["make", "-n", "-s", "test"], cwd=REPO, capture_output=True, text=True, check=True,
        env={k: v for k, v in os.environ.items() if k not in ("PYTHON", "VIRTUAL_ENV")}
        | {"PATH": path},
    )  # fmt: skip
    return out.stdout.strip().splitlines()[-1].split(" -m pytest")[0]


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_uses_the_active_venv_else_creates_dot_venv(tmp_path):
    system_path = os.environ.get("PATH", "/usr/bin:/bin")
    base_bin = tmp_path / "base-bin"
    base_bin.mkdir()
    (base_bin / "python3").symlink_to(getattr(sys, "_base_executable", sys.executable))
    # Outside a virtual environment: ./.venv (created by `make setup`), never the system Python.
    assert _make_python(f"{base_bin}:{system_path}") == ".venv/bin/python"
    # Inside one (its bin/ first on PATH, as `activate` does): that environment's python3.
    env_dir = tmp_path / "active"
    venv.create(env_dir, with_pip=False)
    assert _make_python(f"{env_dir / 'bin'}:{system_path}") == "python3"
