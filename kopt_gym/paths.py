"""Where the MJCF assets are: ``kopt_gym/assets`` in a wheel, ``<checkout>/assets`` otherwise."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from kopt_gym.errors import InvalidArgumentError

__all__ = ["ASSETS_DIR", "PUSH_ASSETS_DIR", "HANDOVER_ASSETS_DIR", "gymnasium_robotics_assets"]


def _find_assets_dir() -> Path:
    package_dir = Path(__file__).resolve().parent
    # Installed wheel: pyproject maps the top-level assets/ folder to kopt_gym/assets.
    # Checkout or editable install: the folder sits beside the package.
    for candidate in (package_dir / "assets", package_dir.parent / "assets"):
        if (candidate / "push" / "push_common.xml").is_file():
            return candidate
    raise FileNotFoundError(
        f"kopt-gym's MJCF assets were not found next to {package_dir}; reinstall the package "
        "(`pip install -e .` from the checkout, or the wheel) so that assets/ is installed."
    )


ASSETS_DIR = _find_assets_dir()
PUSH_ASSETS_DIR = ASSETS_DIR / "push"
HANDOVER_ASSETS_DIR = ASSETS_DIR / "handover"


def gymnasium_robotics_assets(folder: str, used_by: str) -> Path:
    """``gymnasium_robotics/envs/assets/<folder>`` of the installed package (MJCF we read, never
    copy); ``used_by`` names the env in the error when the package is missing."""
    # find_spec locates the installed package without running its __init__ (which registers
    # gymnasium-robotics' own envs and prints deprecation notices).
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise InvalidArgumentError(
            f"gymnasium-robotics is not installed; `pip install gymnasium-robotics` (its assets "
            f"are used by {used_by})"
        )
    return Path(spec.submodule_search_locations[0]) / "envs" / "assets" / folder
