"""The handover scene: world (``assets/handover/world.xml``), Franka Panda, object, person's hand.

Composed with :class:`mujoco.MjSpec`: the Panda (:mod:`.robot`) is attached at the
``robot_base`` site with the name prefix ``robot/``, the object (:mod:`.objects`) as body
``object``, and the person's hand gets geoms sized to the object's bottom. The hand is a mocap
body that holds the object by a weld equality (``person_grip``) at the object's bottom face; hand
and object do not collide with each other.

Hand frame (the "grip frame"): origin at the centre of the object's bottom face, axes those of
the object; the object's pose in it is :func:`grip_offset`.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from kopt_gym.envs.handover import robot
from kopt_gym.envs.handover.objects import HandoverObject, check_object, object_spec
from kopt_gym.paths import HANDOVER_ASSETS_DIR

__all__ = [
    "WORLD_FILE",
    "TABLE_HEIGHT",
    "ROBOT_PREFIX",
    "PersonGeom",
    "person_hand_geoms",
    "grip_offset",
    "build_scene_spec",
    "build_scene",
    "SCANNER_GEOMGROUP",
]

WORLD_FILE = HANDOVER_ASSETS_DIR / "world.xml"
TABLE_HEIGHT = 0.75  # m, z of the table top (world frame); the robot base stands on it
ROBOT_PREFIX = "robot/"
# Geom groups the depth scanner sees: room/table (0) and object/person (1), not the robot.
SCANNER_GEOMGROUP = np.array([1, 1, 0, 0, 0, 0], dtype=np.uint8)


@dataclasses.dataclass(frozen=True)
class PersonGeom:
    """One primitive of the person's hand/forearm in the grip frame (m).

    ``kind`` is ``"box"`` (``size`` = half sizes (3,), centre ``a``) or ``"capsule"``
    (``size`` = (radius,), segment ``a`` -> ``b``)."""

    name: str
    kind: str
    size: tuple[float, ...]
    a: tuple[float, float, float]
    b: tuple[float, float, float] | None = None


def person_hand_geoms(obj: HandoverObject) -> tuple[PersonGeom, ...]:
    """Palm under the object's bottom, four fingers up its +x side (the person's side), the
    thumb up its -x side (the robot's side), and the forearm towards the person (+x, down)."""
    hx = obj.half_extents[0]
    geoms = [PersonGeom("palm", "box", (0.045, 0.042, 0.01), (0.0, 0.0, -0.0105))]
    for i, y in enumerate((-0.027, -0.009, 0.009, 0.027)):
        x = hx + 0.0095
        geoms.append(PersonGeom(f"finger{i}", "capsule", (0.0085,), (x, y, -0.005), (x, y, 0.028)))
    x = -(hx + 0.011)
    geoms.append(PersonGeom("thumb", "capsule", (0.01,), (x, 0.0, -0.005), (x, 0.0, 0.025)))
    geoms.append(PersonGeom("forearm", "capsule", (0.03,), (0.05, 0.0, -0.035), (0.33, 0.0, -0.1)))
    return tuple(geoms)


def grip_offset(obj: HandoverObject) -> np.ndarray:
    """Pose ``(7,)`` of the object in the grip (hand) frame: the bottom face's centre is the
    hand's origin."""
    return np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, obj.half_extents[2]])


def build_scene_spec(object_name: str) -> mujoco.MjSpec:
    """The full scene's MjSpec for one object (see the module docstring)."""
    obj = check_object(object_name)
    spec = mujoco.MjSpec.from_file(str(WORLD_FILE))
    panda = robot.panda_spec()
    panda.option.timestep = spec.option.timestep  # the scene's options win; say so to MjSpec
    spec.attach(panda, site=spec.site("robot_base"), prefix=ROBOT_PREFIX)
    hand = spec.body("person_hand")
    person_class = spec.find_default("person")
    for geom in person_hand_geoms(obj):
        kw: dict = {"name": f"person_{geom.name}", "default": person_class}
        if geom.kind == "box":
            kw.update(type=mujoco.mjtGeom.mjGEOM_BOX, size=geom.size, pos=geom.a)
        else:
            kw.update(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[geom.size[0], 0, 0])
            kw["fromto"] = [*geom.a, *geom.b]
        hand.add_geom(**kw)
    offset = grip_offset(obj)
    start = hand.pos + offset[4:]
    frame = spec.worldbody.add_frame(pos=start)
    body = frame.attach_body(object_spec(object_name).body("object"), prefix="object/")
    body.name = "object"  # the prefix only namespaces the object's geoms
    body.first_joint().name = "object_free"
    # weld data: anchor (3, in the object's frame; its origin), where that anchor sits in the
    # hand's frame (3) and the object's orientation there (quat 4), torquescale, padding
    spec.add_equality(
        type=mujoco.mjtEq.mjEQ_WELD,
        name="person_grip",
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1="person_hand",
        name2="object",
        data=[0.0, 0.0, 0.0, *offset[4:], *offset[:4], 1.0, 0.0],
    )
    spec.add_exclude(bodyname1="person_hand", bodyname2="object")
    return spec


@functools.cache
def _compiled(object_name: str) -> mujoco.MjModel:
    return build_scene_spec(object_name).compile()


def build_scene(object_name: str) -> mujoco.MjModel:
    """A fresh compiled scene for one object (a copy: callers may modify it)."""
    return _compiled(object_name).__copy__()
