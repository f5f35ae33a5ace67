"""Exact finger-link / object penetration of given poses in a lift scene (MuJoCo geom distances).

The kinematic optimiser removes penetrations measured on the scanned cloud and the link spheres;
measuring its success on those would be circular. This probe places the true object geoms at a
predicted pose and the hand at the given link poses (palm and joints recovered from the links)
and asks ``mujoco.mj_geomDistance`` for the signed distance of every finger capsule to every
object geom: independent of any point set (as :mod:`kopt_gym.envs.push.contact` for pushes).
"""

from __future__ import annotations

import mujoco
import numpy as np

from kopt_gym.envs.lift.hand import hand_state_from_links
from kopt_gym.envs.lift.scene import SceneIndex, load_model
from kopt_gym.errors import InvalidArgumentError

__all__ = ["LinkPenetrationProbe"]

_DISTMAX = 0.05  # m; only overlaps are reported


class LinkPenetrationProbe:
    """Per-frame deepest link-object and object-table overlap (mm) of a lift object's poses."""

    def __init__(self, object_name: str) -> None:
        self.model = load_model(object_name)
        self.data = mujoco.MjData(self.model)
        self.index = SceneIndex(self.model)

    def measure(self, object_poses: np.ndarray, link_poses: np.ndarray) -> np.ndarray:
        """``(T,)`` deepest overlap (mm, 0 where none) of any finger link with the object for
        ``(T, 7)`` object poses and ``(T, K, 7)`` link poses (world frame)."""
        poses = np.asarray(object_poses, dtype=float)
        links = np.asarray(link_poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 7 or links.shape[:1] != poses.shape[:1]:
            raise InvalidArgumentError(
                f"need (T, 7) object poses and (T, K, 7) link poses, got {poses.shape} and "
                f"{links.shape}"
            )
        palms, angles = hand_state_from_links(links)
        model, data, idx = self.model, self.data, self.index
        out = np.zeros(len(poses))
        o, p = idx.object_qpos, idx.palm_qpos
        for t in range(len(poses)):
            data.qpos[o : o + 3] = poses[t, 4:]
            data.qpos[o + 3 : o + 7] = poses[t, :4] / np.linalg.norm(poses[t, :4])
            data.qpos[p : p + 3] = palms[t, 4:]
            data.qpos[p + 3 : p + 7] = palms[t, :4]
            data.qpos[idx.finger_qpos] = angles[t]
            mujoco.mj_kinematics(model, data)
            for link in idx.link_geoms:
                for g in idx.object_geoms:
                    d = mujoco.mj_geomDistance(model, data, int(link), int(g), _DISTMAX, None)
                    out[t] = max(out[t], -1000.0 * d)
        return out
