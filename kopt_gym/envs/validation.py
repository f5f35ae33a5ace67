"""Argument checks the envs share: each raises :class:`~kopt_gym.errors.InvalidArgumentError`
naming the argument, the valid values and what it got."""

from __future__ import annotations

import math

import numpy as np

from kopt_gym.errors import InvalidArgumentError

__all__ = ["is_number", "check_number", "check_range", "validated_vector", "reset_options"]


def is_number(value) -> bool:
    """A finite Python or numpy number (not a bool-like string or an array)."""
    return isinstance(value, int | float | np.integer | np.floating) and math.isfinite(value)


def check_number(name: str, value, low: float, strict: bool = False) -> float:
    """``value`` as a float if it is a finite number ``>= low`` (``> low`` if ``strict``)."""
    if not (is_number(value) and (value > low if strict else value >= low)):
        bound = f"> {low:g}" if strict else f">= {low:g}"
        raise InvalidArgumentError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def check_range(name: str, value, low: float) -> None:
    """A ``(low, high)`` pair of finite numbers with ``low_bound <= low <= high``."""
    ok = (
        isinstance(value, tuple | list)
        and len(value) == 2
        and all(is_number(v) for v in value)
        and low <= value[0] <= value[1]
    )
    if not ok:
        raise InvalidArgumentError(
            f"{name} must be a (low, high) pair with {low:g} <= low <= high, got {value!r}"
        )


def validated_vector(name: str, value, size: int) -> np.ndarray:
    """``value`` as a ``(size,)`` float array of finite numbers."""
    array = np.array(value, dtype=float).reshape(-1)
    if array.shape != (size,) or not np.isfinite(array).all():
        raise InvalidArgumentError(f"{name} must be {size} finite numbers, got {value!r}")
    return array


def validated_action(action, size: int, layout: str) -> np.ndarray:
    """``action`` as a float64 ``(size,)`` array, or an error that gives the shape expected with
    ``layout`` (what the entries mean) or names the non-finite entries."""
    action = np.asarray(action, dtype=np.float64)
    if action.shape != (size,):
        raise InvalidArgumentError(
            f"action must have shape ({size},) ({layout}), got shape {action.shape}"
        )
    if not np.isfinite(action).all():
        raise InvalidArgumentError(f"action must be finite, got {action}")
    return action


def reset_options(options: dict | None, valid) -> dict:
    """A copy of ``env.reset``'s ``options`` after checking every key is one of ``valid``."""
    options = dict(options or {})
    unknown = set(options) - set(valid)
    if unknown:
        raise InvalidArgumentError(
            f"unknown reset options {sorted(unknown)}; valid options: {list(valid)}"
        )
    return options
