"""The lift scene: ``assets/lift/scene_<object>.xml`` (table, hand, object) and its parts."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from kopt_gym.envs.lift import hand
from kopt_gym.envs.lift.objects import check_object
from kopt_gym.paths import ASSETS_DIR
from kopt_gym.scanner import orbit_viewpoints

__all__ = [
    "LIFT_ASSETS_DIR",
    "TABLE_HEIGHT",
    "SCANNER_GEOMGROUP",
    "scene_path",
    "load_model",
    "scan_viewpoints",
    "SceneIndex",
    "link_contacts",
]

LIFT_ASSETS_DIR = ASSETS_DIR / "lift"
TABLE_HEIGHT = 0.4  # m, z of the table top (world frame)
# The depth scanner sees collision geoms (group 3) only: the physical surfaces, not the visuals.
SCANNER_GEOMGROUP = np.array([0, 0, 0, 1, 0, 0], dtype=np.uint8)
SCAN_DISTANCE = 0.5  # m from the object's centre (the camera's near range is 0.35 m)
SCAN_ELEVATION = math.radians(40.0)
SCAN_AZIMUTHS = np.radians([-135.0, -45.0, 45.0, 135.0])  # from the object's x axis


def scene_path(object_name: str):
    """Path of the scene file of a lift object."""
    return LIFT_ASSETS_DIR / check_object(object_name).scene


def load_model(object_name: str, width: int = 640, height: int = 480) -> mujoco.MjModel:
    """The compiled scene, with an offscreen buffer of at least ``width`` x ``height``."""
    model = mujoco.MjModel.from_xml_path(str(scene_path(object_name)))
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    return model


def scan_viewpoints(object_pose: np.ndarray, yaw: float) -> np.ndarray:
    """``(4, 7)`` world poses of the depth camera for the pre-grasp scan: 0.5 m from the object's
    centre, 40 deg up, at the four diagonals of the object's x-y axes (``yaw`` rad), so both
    long sides and both ends are seen from above; the bottom face is never seen."""
    return orbit_viewpoints(object_pose[4:], SCAN_DISTANCE, SCAN_AZIMUTHS + yaw, SCAN_ELEVATION)


class SceneIndex:
    """Ids and addresses of the scene's parts in a compiled lift model."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.object_body = model.body("object").id
        free = model.joint("object_free")
        self.object_qpos = int(free.qposadr[0])
        self.object_qvel = int(free.dofadr[0])
        self.palm_body = model.body("palm").id
        palm = model.joint("palm_free")
        self.palm_qpos = int(palm.qposadr[0])
        self.palm_qvel = int(palm.dofadr[0])
        self.wrist_mocap = int(model.body_mocapid[model.body("wrist").id])
        self.link_bodies = np.array([model.body(n).id for n in hand.LINK_NAMES])
        joints = [model.joint(f"{n}_joint") for n in hand.LINK_NAMES]
        self.finger_qpos = np.array([int(j.qposadr[0]) for j in joints])
        self.finger_qvel = np.array([int(j.dofadr[0]) for j in joints])
        self.finger_actuators = np.array([model.actuator(f"{n}_servo").id for n in hand.LINK_NAMES])
        self.object_geoms = np.flatnonzero(
            (model.geom_bodyid == self.object_body) & (model.geom_contype != 0)
        )
        self.link_geoms = np.array([model.geom(f"{n}_collision").id for n in hand.LINK_NAMES])
        self.palm_geom = model.geom("palm_collision").id
        self.table_geoms = np.array([model.geom("table_collision").id, model.geom("floor").id])
        # (ngeom,) link index 0..K-1 of each finger geom, K for the palm, -1 otherwise
        self.hand_part = np.full(model.ngeom, -1, dtype=np.int64)
        self.hand_part[self.link_geoms] = np.arange(hand.N_LINKS)
        self.hand_part[self.palm_geom] = hand.N_LINKS
        self.is_object_geom = np.zeros(model.ngeom, dtype=bool)
        self.is_object_geom[self.object_geoms] = True
        self.ctrl_range = model.actuator_ctrlrange[self.finger_actuators].copy()  # (3, 2) rad


def link_contacts(data: mujoco.MjData, index: SceneIndex) -> tuple[np.ndarray, float]:
    """``(K,)`` flags of the finger links touching the object in ``data``'s contacts, and the
    deepest link-object overlap (m, 0 if none)."""
    flags = np.zeros(hand.N_LINKS, dtype=bool)
    ncon = data.ncon
    if ncon == 0:
        return flags, 0.0
    contact = data.contact
    geom = contact.geom[:ncon]
    part, is_object = index.hand_part, index.is_object_geom
    a, b = part[geom[:, 0]], part[geom[:, 1]]
    link = np.where(is_object[geom[:, 1]], a, np.where(is_object[geom[:, 0]], b, -1))
    on = (link >= 0) & (link < hand.N_LINKS)
    if not on.any():
        return flags, 0.0
    flags[link[on]] = True
    return flags, max(0.0, float(-contact.dist[:ncon][on].min()))
