"""Trivial reference predictors: what a learned predictor must beat to be worth anything.

- :class:`ConstantPredictor` (``"constant"``): the object never moves from its current pose.
- :class:`ConstantVelocityPredictor` (``"constant_velocity"``): it keeps the pose change of the
  two start frames for ever (from tracked frames that change is mostly tracker error).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kopt_gym import geometry
from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.errors import InvalidArgumentError
from predictors.base import MotionPredictor, as_trajectories
from predictors.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["ConstantPredictor", "ConstantVelocityPredictor"]


class _Reference(MotionPredictor):
    """Shared plumbing: nothing to learn, a fitted flag, an empty checkpoint."""

    def __init__(self) -> None:
        self._fitted = False
        self._pose: np.ndarray | None = None
        self._change = geometry.IDENTITY_POSE.copy()

    @property
    def is_fitted(self) -> bool:
        return self._fitted

    def fit(self, trajectories: TrajectoryDataset | Sequence[Trajectory]):
        # the same input checks as the learned predictors; K is taken from the data
        self.n_links = as_trajectories(trajectories)[0].n_links
        self._fitted = True
        return self

    def _start(self, object_start: np.ndarray, finger_start: np.ndarray) -> np.ndarray:
        self._require_fitted()
        start, _ = self._check_start(object_start, finger_start)
        return geometry.normalize(start)

    def predict(self, finger_next: np.ndarray) -> np.ndarray:
        self._require_fitted()
        if self._pose is None:
            raise InvalidArgumentError("call reset(object_start, finger_start) before predict")
        self._check_next(finger_next)
        self._pose = geometry.compose(self._pose, self._change)
        return self._pose.copy()

    def save(self, path: str | os.PathLike) -> Path:
        self._require_fitted()
        return save_checkpoint(path, self.name, 1, {"n_links": self.n_links}, {})

    @classmethod
    def load(cls, path: str | os.PathLike):
        config, _ = load_checkpoint(path, cls.name, 1)
        predictor = cls()
        predictor.n_links = int(config.get("n_links", 1))  # files before K links: one finger
        predictor._fitted = True
        return predictor


class ConstantPredictor(_Reference):
    """The object stays where the last start frame puts it."""

    name = "constant"

    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        self._pose = self._start(object_start, finger_start)[-1]
        self._change = geometry.IDENTITY_POSE.copy()


class ConstantVelocityPredictor(_Reference):
    """The object repeats the body-frame pose change between the last two start frames."""

    name = "constant_velocity"

    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        start = self._start(object_start, finger_start)
        self._pose = start[-1]
        self._change = geometry.pose_change(start[-2], start[-1])
