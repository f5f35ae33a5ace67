"""Grasp trajectories (eq. 3) and their per-cycle update by the tracked pose change (eqs. 4-6).

A grasp trajectory is a sequence of ``m`` waypoints from the *approach* waypoint (index 1, the
pre-grasp) to the *grip* waypoint (index m): each a tool (wrist) pose and a gripper opening (the
parallel gripper's one hand joint, ``c^h``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from kopt_gym import geometry
from kopt_gym.errors import InvalidArgumentError

__all__ = ["GraspHypotheses", "pose_update", "backed_off"]


def backed_off(poses: np.ndarray, distance: np.ndarray | float) -> np.ndarray:
    """Tool poses ``(..., 7)`` moved ``distance`` (m) back along their approach (tool z) axis."""
    poses = np.asarray(poses, dtype=float)
    shift = np.zeros((*np.shape(distance), 7)) if np.ndim(distance) else np.zeros(7)
    shift[..., 0] = 1.0
    shift[..., 6] = -np.asarray(distance, dtype=float)
    return geometry.compose(poses, shift)


def pose_update(current: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Eq. (5): the object pose update ``s = v^C (v^{C^I})^-1`` (world frame, (7,))."""
    return geometry.compose(current, geometry.inverse(reference))


@dataclasses.dataclass(frozen=True, eq=False)
class GraspHypotheses:
    """``N`` grasp trajectories of ``m`` waypoints, ranked (most likely first).

    Attributes:
        local: ``(N, m, 7)`` tool poses in the object's body frame (m).
        openings: ``(N, m)`` gripper openings (m) at the waypoints.
        scores: ``(N,)`` log-likelihood under the contact model (higher first).
        kinds: ``(N,)`` the grasp type each was generated from (``"pinch"`` / ``"power"``).
        antipodal: ``(N,)`` bool, the jaws' faces are both on the scanned cloud and opposed
            (:func:`.contact_model._fit_jaws`); None: unknown, treated as antipodal.
        reference_pose: ``(7,)`` object pose ``v^{C^I}`` (world) the trajectories were planned
            at (the pose of the scan); :meth:`world` applies eqs. (4)-(6) from it.
    """

    local: np.ndarray
    openings: np.ndarray
    scores: np.ndarray
    kinds: tuple[str, ...]
    reference_pose: np.ndarray = dataclasses.field(
        default_factory=lambda: geometry.IDENTITY_POSE.copy()
    )
    antipodal: np.ndarray | None = None

    def __post_init__(self) -> None:
        local = np.asarray(self.local, dtype=float)
        if local.ndim != 3 or local.shape[2] != 7 or local.shape[1] < 1:
            raise InvalidArgumentError(f"local must be (N, m, 7) poses, got {local.shape}")
        if np.shape(self.openings) != local.shape[:2] or len(self.scores) != len(local):
            raise InvalidArgumentError("openings must be (N, m) and scores (N,)")
        if len(self.kinds) != len(local):
            raise InvalidArgumentError("kinds must have one entry per trajectory")
        if self.antipodal is not None and np.shape(self.antipodal) != (len(local),):
            raise InvalidArgumentError("antipodal must have one entry per trajectory")

    def __len__(self) -> int:
        return len(self.local)

    @property
    def waypoints(self) -> int:
        return self.local.shape[1]

    def antipodal_mask(self) -> np.ndarray:
        """``(N,)`` bool: :attr:`antipodal`, all True where unknown."""
        if self.antipodal is None:
            return np.ones(len(self), dtype=bool)
        return np.asarray(self.antipodal, dtype=bool)

    def take(self, index: np.ndarray) -> GraspHypotheses:
        """The trajectories at ``index`` (int array or slice), in that order."""
        index = np.arange(len(self))[index]
        return dataclasses.replace(
            self, local=self.local[index], openings=self.openings[index],
            scores=self.scores[index], kinds=tuple(self.kinds[i] for i in index),
            antipodal=None if self.antipodal is None else self.antipodal_mask()[index],
        )  # fmt: skip

    def first(self, n: int) -> GraspHypotheses:
        """The ``n`` most likely trajectories (the paper's "first N")."""
        if not (isinstance(n, int | np.integer) and n >= 1):
            raise InvalidArgumentError(f"n must be an int >= 1, got {n!r}")
        return self.take(slice(0, n))

    def with_reference(self, pose: np.ndarray) -> GraspHypotheses:
        return dataclasses.replace(self, reference_pose=np.asarray(pose, dtype=float).copy())

    def initial_world(self) -> np.ndarray:
        """``(N, m, 7)`` the wrist poses ``v^w`` in the world at the reference pose."""
        return geometry.compose(self.reference_pose, self.local)

    def world(self, object_pose: np.ndarray) -> np.ndarray:
        """Eqs. (4)-(6): ``s (x) T_j^{v^w}`` with ``s = v^C (v^{C^I})^-1``: the ``(N, m, 7)``
        wrist poses in the world for the object at ``object_pose`` (7,)."""
        s = pose_update(np.asarray(object_pose, dtype=float), self.reference_pose)
        return geometry.compose(s, self.initial_world())
