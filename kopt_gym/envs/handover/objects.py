"""The handover objects: the paper's seven test objects and two training objects (Fig. 3).

Each object is a compound of MuJoCo primitive geoms in ``assets/handover/objects/<name>.xml``
(sizes and masses of the real kind of object, given in the file's header comment), one free body
named ``object`` whose frame has its origin at the centre of the object's bounding box and its z
axis along the axis the person holds it by: the bottom face is at ``z = -height / 2``.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from kopt_gym.collision import SurfacePoints
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.paths import HANDOVER_ASSETS_DIR

__all__ = [
    "HandoverObject",
    "HANDOVER_OBJECTS",
    "TEST_OBJECTS",
    "TRAIN_OBJECTS",
    "object_spec",
    "object_model",
    "object_surface",
    "check_object",
]

OBJECTS_DIR = HANDOVER_ASSETS_DIR / "objects"


@dataclasses.dataclass(frozen=True)
class HandoverObject:
    """A catalogue entry. Lengths in m (object body frame), mass in kg.

    Attributes:
        name: the paper's name (``file`` is ``<name>.xml``).
        role: ``"test"`` (the paper's evaluation set) or ``"train"`` (grasp-model training only).
        description: what the object is.
        half_extents: ``(3,)`` half sizes of the bounding box (origin at its centre).
        mass: total mass.
    """

    name: str
    role: str
    description: str
    half_extents: tuple[float, float, float]
    mass: float

    @property
    def file(self) -> str:
        return str(OBJECTS_DIR / f"{self.name}.xml")

    @property
    def height(self) -> float:
        return 2.0 * self.half_extents[2]


def _entry(name: str, role: str, description: str) -> HandoverObject:
    model = _compiled(name)
    body = model.body("object").id
    lo, hi = _aabb(model, body)
    if not np.allclose(lo, -hi, atol=1e-4):
        raise AssertionError(f"{name}.xml: the body origin is not at the bounding box's centre")
    return HandoverObject(
        name=name,
        role=role,
        description=description,
        half_extents=tuple(float(v) for v in hi),
        mass=float(model.body_subtreemass[body]),
    )


@functools.cache
def _compiled(name: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(OBJECTS_DIR / f"{name}.xml"))


def _aabb(model: mujoco.MjModel, body: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box ``(lo, hi)`` of the body's collision geoms in its frame, from dense surface
    points (exact for boxes, cylinders and capsules up to the point spacing)."""
    points = SurfacePoints.from_body(model, body, spacing=0.002, jitter=0.0).points
    return points.min(axis=0), points.max(axis=0)


_DESCRIPTIONS = {
    "dishwash": ("test", "500 ml dishwashing-liquid bottle: flat body, rounded shoulder, cap"),
    "can": ("test", "slim 250 ml drinks can, d = 53 mm"),
    "coffee_box": ("test", "box of coffee filters, 125 x 55 x 165 mm"),
    "blue_jug": ("test", "plastic jug with a loop handle, body d = 56 mm"),
    "big_can": ("test", "tall food can, d = 60 mm, 175 mm tall"),
    "lego_toy": ("test", "two stacked toy bricks with studs (bumpy)"),
    "bar": ("test", "wooden bar, 30 x 22 x 240 mm (symmetric, featureless)"),
    "wooden_block": ("train", "beech block, 50 x 50 x 150 mm"),
    "train_can": ("train", "food can, d = 50 mm, 100 mm tall"),
}

HANDOVER_OBJECTS: dict[str, HandoverObject] = {
    name: _entry(name, role, text) for name, (role, text) in _DESCRIPTIONS.items()
}
TEST_OBJECTS = tuple(n for n, o in HANDOVER_OBJECTS.items() if o.role == "test")
TRAIN_OBJECTS = tuple(n for n, o in HANDOVER_OBJECTS.items() if o.role == "train")


def check_object(name: str) -> HandoverObject:
    """The catalogue entry, or an error listing the valid names."""
    if name not in HANDOVER_OBJECTS:
        raise InvalidArgumentError(
            f"unknown handover object {name!r}; valid objects: {', '.join(HANDOVER_OBJECTS)}"
        )
    return HANDOVER_OBJECTS[name]


def object_spec(name: str) -> mujoco.MjSpec:
    """A fresh MjSpec of the object alone (body ``object`` with free joint ``object_free``)."""
    return mujoco.MjSpec.from_file(check_object(name).file)


def object_model(name: str) -> mujoco.MjModel:
    """The compiled object alone (shared, do not modify)."""
    check_object(name)
    return _compiled(name)


@functools.cache
def _surface(name: str, spacing: float, seed: int) -> SurfacePoints:
    return SurfacePoints.from_body(_compiled(name), "object", spacing=spacing, rng=seed)


def object_surface(name: str, spacing: float = 0.005, seed: int = 0) -> SurfacePoints:
    """Points on the object's exposed surface in its body frame (m): a jittered grid of
    ``spacing`` (:meth:`SurfacePoints.from_body`); cached per arguments."""
    check_object(name)
    return _surface(name, float(spacing), int(seed))
