"""Project exception classes: every bad input raises one of these with the problem and the fix."""

from __future__ import annotations

__all__ = [
    "KoptGymError",
    "InvalidArgumentError",
    "DatasetError",
    "NotFittedError",
    "CheckpointError",
]


class KoptGymError(Exception):
    """Base class of every error kopt-gym raises on purpose."""


class InvalidArgumentError(KoptGymError, ValueError):
    """A constructor or function argument has a bad value (unknown name, wrong shape, NaN)."""


class DatasetError(KoptGymError, OSError):
    """A dataset file is missing, of another format version, truncated or corrupt."""


class CheckpointError(KoptGymError, OSError):
    """A saved model file is missing, of another format version, truncated or corrupt."""


class NotFittedError(KoptGymError, RuntimeError):
    """A predictor was used before ``fit`` (or ``load``)."""
