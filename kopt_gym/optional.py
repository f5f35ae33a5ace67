"""Optional dependencies: import one, or raise an error that names the extra installing it."""

from __future__ import annotations

import importlib
from types import ModuleType

from kopt_gym.errors import InvalidArgumentError

__all__ = ["require"]


def require(module: str, *, needed_by: str, extra: str, package: str | None = None,
            alternative: str = "") -> ModuleType:  # fmt: skip
    """The imported ``module`` (e.g. ``"ompl.geometric"``), or :class:`InvalidArgumentError`
    saying that ``needed_by`` needs it, and ``pip install 'kopt-gym[extra]'`` (or ``pip install
    package``, default the top-level module name) installs it; ``alternative`` is appended (what
    to do instead)."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        package = package or module.split(".")[0]
        raise InvalidArgumentError(
            f"{needed_by} needs {package}, which is not installed: `pip install "
            f"'kopt-gym[{extra}]'` (or `pip install {package}`){alternative}"
        ) from exc
