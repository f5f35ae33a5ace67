"""Run an in-hand pose estimator beside the Shadow-hand env and draw its estimate as a ghost."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from kopt_gym.wrappers import PredictionObserver

if TYPE_CHECKING:  # at run time predictors would be a cyclic import (predictors -> kopt_gym)
    from predictors.pose_estimator import InHandEstimator

__all__ = ["HandTrackingObserver"]


class HandTrackingObserver(PredictionObserver):
    """:class:`~kopt_gym.wrappers.PredictionObserver` for an in-hand estimator.

    At ``reset`` the estimator starts from the object pose in the reset info (the true
    ``info["object_pose"]`` by default) and the hand's reading there; after every ``step`` it is
    given the env's ``info`` (joint angles, joint velocities and actuator targets of
    ``kopt_gym/ShadowHandTrack-v0``) and its open-loop estimate goes to ``info[info_key]``
    (and to the green ghost of ``render()``). Nothing is fed back from the true object pose.

    Args:
        env: ``kopt_gym/ShadowHandTrack-v0`` (or an env with the same info keys).
        estimator: a fitted :class:`predictors.pose_estimator.InHandEstimator`.
        source: ``"true"`` (start from the true pose) or ``"tracked"``.
        ghost, ghost_rgba, info_key: as for :class:`~kopt_gym.wrappers.PredictionObserver`.
    """

    def __init__(
        self,
        env: gym.Env,
        estimator: InHandEstimator,
        source: str = "true",
        ghost: bool = True,
        ghost_rgba: Sequence[float] = (0.1, 0.8, 0.2, 0.35),
        info_key: str = "predicted_object_pose",
    ) -> None:
        super().__init__(env, estimator, source=source, ghost=ghost, ghost_rgba=ghost_rgba,
                         info_key=info_key, manipulator_key="joint_angles")  # fmt: skip

    def _start(self, object_pose: np.ndarray, manipulator: np.ndarray, info: dict) -> None:
        self.predictor.reset(object_pose, info)  # the reading: joints, velocities, targets

    def _estimate(self, manipulator: np.ndarray, info: dict) -> np.ndarray:
        return self.predictor.predict(info)
