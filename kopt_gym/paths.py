"""Where the MJCF assets are: ``kopt_gym/assets`` in a wheel, ``<checkout>/assets`` otherwise."""

from __future__ import annotations

from pathlib import Path

__all__ = ["ASSETS_DIR", "PUSH_ASSETS_DIR", "HANDOVER_ASSETS_DIR"]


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
