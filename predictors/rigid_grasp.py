"""Rigid-grasp reference of the lift: "the object moves with the wrist".

What a learned lift predictor must beat besides ``constant``: the object stays where it is until
every finger link touches it, then moves rigidly with the hand (the palm frame recovered from the
links, :func:`kopt_gym.envs.lift.hand.hand_state_from_links`) until the hand opens (its mean
joint angle falls ``release_angle`` below the one at the grasp; contact is not re-checked while
carrying: a squeezing finger that follows a twisting object is still holding it), then stays
where it was left. "Touches" is decided on the object's scanned cloud
``(M, 3)`` (object frame) and the links' spheres ``(K, S, 4)``: a link touches when one of its
spheres is within ``contact_margin`` of the cloud at the current predicted pose. Nothing is
learned (``fit`` only checks its input).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from kopt_gym import geometry
from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.envs.lift.hand import N_LINKS, hand_state_from_links
from kopt_gym.errors import InvalidArgumentError
from predictors.base import MotionPredictor, as_trajectories
from predictors.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["RigidGraspPredictor"]


class RigidGraspPredictor(MotionPredictor):
    """The object is carried rigidly by the hand from the frame every link touches it until the
    hand opens (else it stays).

    Args:
        points: ``(M, 3)`` object points in the object frame (e.g. the scan), m.
        link_spheres: ``(K, S, 4)`` ``[x y z r]`` spheres in each link's frame, m.
        contact_margin: m between a sphere's surface and the cloud that counts as touching
            (the tracked start pose is a few mm off: its bias, larger in depth).
        release_angle: rad the mean finger joint angle must open by to let go.
    """

    name = "rigid_grasp"
    n_links = N_LINKS

    def __init__(
        self,
        points: np.ndarray,
        link_spheres: np.ndarray,
        contact_margin: float = 0.006,
        release_angle: float = 0.15,
    ) -> None:
        points = np.asarray(points, dtype=float)
        spheres = np.asarray(link_spheres, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise InvalidArgumentError(f"points must be (M, 3) with M >= 1, got {points.shape}")
        if spheres.ndim != 3 or spheres.shape[0] != N_LINKS or spheres.shape[2] != 4:
            raise InvalidArgumentError(
                f"link_spheres must be ({N_LINKS}, S, 4) [x y z r], got {spheres.shape}"
            )
        if not (np.isfinite(points).all() and np.isfinite(spheres).all() and contact_margin >= 0):
            raise InvalidArgumentError("points, link_spheres and contact_margin must be finite")
        self.points = points
        self.link_spheres = spheres
        self.contact_margin = float(contact_margin)
        self.release_angle = float(release_angle)
        self._grasp_angle = 0.0
        self._tree = cKDTree(points)
        self._fitted = False
        self._pose: np.ndarray | None = None
        self._in_hand: np.ndarray | None = None  # object pose in the palm frame while held

    @property
    def is_fitted(self) -> bool:
        return self._fitted

    def fit(self, trajectories: TrajectoryDataset | Sequence[Trajectory]):
        as_trajectories(trajectories)
        self._fitted = True
        return self

    def touching(self, object_pose: np.ndarray, links: np.ndarray) -> np.ndarray:
        """``(K,)`` which links ``(K, 7)`` touch the cloud at ``object_pose`` (7,)."""
        to_object = geometry.relative(object_pose, links)  # (K, 7) links in the object frame
        centres = np.stack(
            [
                geometry.transform_points(to_object[k], self.link_spheres[k, :, :3])
                for k in range(N_LINKS)
            ]
        )  # fmt: skip  (K, S, 3)
        distance, _ = self._tree.query(centres.reshape(-1, 3))
        gap = distance.reshape(centres.shape[:2]) - self.link_spheres[..., 3]
        real = self.link_spheres[..., 3] > 0  # r = 0 pads never touch
        return ((gap <= self.contact_margin) & real).any(axis=1)

    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        self._require_fitted()
        start, links = self._check_start(object_start, finger_start, history=False)
        self._pose = geometry.normalize(start[1])
        self._in_hand = None
        self._update(links[1])

    def predict(self, finger_next: np.ndarray) -> np.ndarray:
        self._require_fitted()
        if self._pose is None:
            raise InvalidArgumentError("call reset(object_start, finger_start) before predict")
        links = self._check_next(finger_next)
        if self._in_hand is not None:
            palm, _ = hand_state_from_links(links)
            self._pose = geometry.compose(palm, self._in_hand)
        self._update(links)
        return self._pose.copy()

    def _update(self, links: np.ndarray) -> None:
        """Grasp when every link touches, release when the hand opens."""
        palm, angles = hand_state_from_links(links)
        if self._in_hand is None:
            if self.touching(self._pose, links).all():
                self._in_hand = geometry.relative(palm, self._pose)
                self._grasp_angle = float(angles.mean())
        elif angles.mean() < self._grasp_angle - self.release_angle:
            self._in_hand = None

    def save(self, path: str | os.PathLike) -> Path:
        self._require_fitted()
        return save_checkpoint(
            path, self.name, 1,
            {"contact_margin": self.contact_margin, "release_angle": self.release_angle},
            {"points": self.points, "link_spheres": self.link_spheres},
        )  # fmt: skip

    @classmethod
    def load(cls, path: str | os.PathLike) -> RigidGraspPredictor:
        config, arrays = load_checkpoint(path, cls.name, 1)
        predictor = cls(
            arrays["points"], arrays["link_spheres"], config["contact_margin"],
            config["release_angle"],
        )  # fmt: skip
        predictor._fitted = True
        return predictor
