"""Exact penetration depths of object poses in a push scene, from MuJoCo's geom distances.

The kinematic optimiser removes penetrations measured on the collision checker's surface points.
Measuring its success on those same points would be circular, so the push benchmark measures
penetration here instead: the object's collision geoms (the world's real shape, e.g. the gap
world's cone) are placed at each pose and ``mujoco.mj_geomDistance`` gives the signed distance
to the finger sphere and to the table, exactly, independent of any point set.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from kopt_gym.envs.push.env import PUSH_OBJECTS
from kopt_gym.envs.push.worlds import build_push_model
from kopt_gym.errors import InvalidArgumentError

__all__ = ["ExactPenetration", "PenetrationProbe"]

_DISTMAX = 0.05  # m; distances beyond this are not needed (only penetrations are reported)


class ExactPenetration(NamedTuple):
    """Per-frame penetration depths, mm (0 where the geoms do not overlap).

    Attributes:
        finger_object_mm: ``(T,)`` deepest overlap of the finger sphere with any object geom.
        object_table_mm: ``(T,)`` deepest overlap of any object geom with the table.
    """

    finger_object_mm: np.ndarray
    object_table_mm: np.ndarray

    @property
    def either_mm(self) -> np.ndarray:
        return np.maximum(self.finger_object_mm, self.object_table_mm)


class PenetrationProbe:
    """Places the object of a push scene at given poses and measures exact overlaps.

    Args:
        object_name: push object.
        world: ``"matched"`` or ``"gap"`` (the shape whose penetrations are measured).
    """

    def __init__(self, object_name: str, world: str = "matched") -> None:
        if object_name not in PUSH_OBJECTS:
            raise InvalidArgumentError(
                f"unknown push object {object_name!r}; valid objects: {', '.join(PUSH_OBJECTS)}"
            )
        self.model = build_push_model(PUSH_OBJECTS[object_name].scene, object_name, world)
        self.data = mujoco.MjData(self.model)
        model = self.model
        body = model.body("object").id
        self._object_geoms = np.flatnonzero((model.geom_bodyid == body) & (model.geom_contype != 0))
        self._finger = model.geom("finger_collision").id
        self._table = model.geom("table_collision").id
        self._object_qpos = model.jnt_qposadr[model.joint("object_free").id]
        self._finger_qpos = model.jnt_qposadr[model.joint("finger_x").id]

    def measure(self, object_poses: np.ndarray, finger_positions: np.ndarray) -> ExactPenetration:
        """Depths for ``(T, 7)`` object poses (world) and ``(T, 3)`` finger centres (world, m)."""
        poses = np.asarray(object_poses, dtype=float)
        fingers = np.asarray(finger_positions, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 7 or fingers.shape != (len(poses), 3):
            raise InvalidArgumentError(
                f"need (T, 7) object poses and (T, 3) finger positions, got {poses.shape} and "
                f"{fingers.shape}"
            )
        model, data = self.model, self.data
        finger_mm = np.zeros(len(poses))
        table_mm = np.zeros(len(poses))
        o, f = self._object_qpos, self._finger_qpos
        for t, (pose, finger) in enumerate(zip(poses, fingers, strict=True)):
            data.qpos[o : o + 3] = pose[4:]
            data.qpos[o + 3 : o + 7] = pose[:4] / np.linalg.norm(pose[:4])
            data.qpos[f : f + 3] = finger
            mujoco.mj_kinematics(model, data)
            for g in self._object_geoms:
                d_finger = mujoco.mj_geomDistance(model, data, self._finger, g, _DISTMAX, None)
                d_table = mujoco.mj_geomDistance(model, data, self._table, g, _DISTMAX, None)
                finger_mm[t] = max(finger_mm[t], -1000.0 * d_finger)
                table_mm[t] = max(table_mm[t], -1000.0 * d_table)
        return ExactPenetration(finger_mm, table_mm)
