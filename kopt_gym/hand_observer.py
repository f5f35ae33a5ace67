"""Run an in-hand pose estimator beside the Shadow-hand env and draw its estimate as a ghost."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from kopt_gym.errors import InvalidArgumentError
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

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        info = dict(info)
        pose = self._poses(info, "reset")[0]
        self.predictor.reset(pose, info)
        self._prediction = pose
        info[self.info_key] = pose.copy()
        return obs, info

    def step(self, action):
        if self._prediction is None:
            raise ResetNeeded("call reset() before step(): the estimator starts at reset")
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        self._manipulator(info, "step")  # the joint angles are there
        prediction = np.array(self.predictor.predict(info), dtype=float)
        if prediction.shape != (7,):
            raise InvalidArgumentError(
                f"{type(self.predictor).__name__}.predict returned shape {prediction.shape}; "
                "an estimator must return one (7,) [qw qx qy qz x y z] pose"
            )
        self._prediction = prediction
        info[self.info_key] = prediction.copy()
        return obs, reward, terminated, truncated, info
