"""Which grasp trajectory to follow (eq. 10) and which planner takes the arm there (eq. 11)."""

from __future__ import annotations

import math

import numpy as np

from kopt_gym.errors import InvalidArgumentError

__all__ = ["HysteresisSelector", "use_global_planner", "check_threshold"]


def check_threshold(name: str, value: float, low: float = 0.0, high: float | None = None) -> float:
    """``value`` as a float, or an error naming the valid range."""
    ok = isinstance(value, int | float | np.floating) and math.isfinite(value) and value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        bound = f"[{low:g}, {high:g}]" if high is not None else f">= {low:g}"
        raise InvalidArgumentError(f"{name} must be a finite number in {bound}, got {value!r}")
    return float(value)


class HysteresisSelector:
    """Eq. (10): the current trajectory ``r`` changes to the best one ``k = argmin eps_j`` only
    when ``eps_k + delta_w < eps_r``.

    The paper writes ``eps_r^*`` for the current trajectory's error; since every trajectory's
    error is recomputed each cycle (Algorithm 1, steps 9-13), ``eps_r^*`` is read as the current
    trajectory's error of this cycle (Fig. 7 plots exactly that against the best one's), not
    the value stored when ``r`` was chosen. The first call picks the best (``eps_r^* = inf``).

    Args:
        delta_w: the offset (the paper's 2.0, in eq. (8)'s units); 0 switches to any better one.
    """

    def __init__(self, delta_w: float = 2.0) -> None:
        self.delta_w = check_threshold("delta_w", delta_w)
        self.reset()

    def reset(self) -> None:
        self.current: int | None = None
        self.changes = 0

    def select(self, errors: np.ndarray) -> tuple[int, bool]:
        """``(r, changed)`` for trajectory errors ``(N,)`` of this cycle."""
        errors = np.asarray(errors, dtype=float)
        if errors.ndim != 1 or len(errors) == 0:
            raise InvalidArgumentError("errors must be a non-empty (N,) array")
        best = int(np.argmin(errors))
        if self.current is None or self.current >= len(errors):
            self.current = best
            return best, False
        if errors[best] + self.delta_w < errors[self.current]:
            changed = best != self.current
            self.current = best
            self.changes += int(changed)
            return best, changed
        return self.current, False

    def next_best(self, errors: np.ndarray) -> int | None:
        """The best trajectory other than the current one (the paper's blue frame, Fig. 6)."""
        errors = np.asarray(errors, dtype=float)
        if len(errors) < 2:
            return None
        order = np.argsort(errors)
        return int(order[0] if order[0] != self.current else order[1])


def use_global_planner(current: np.ndarray, goal: np.ndarray, delta_c: float = 0.2) -> bool:
    """Eq. (11): the global planner when ``||c^c - c_1r||^2 > delta_c`` (rad^2), else local."""
    diff = np.asarray(current, dtype=float) - np.asarray(goal, dtype=float)
    return bool(np.sum(diff**2) > delta_c)
