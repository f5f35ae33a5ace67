"""The lift objects: a stapler (the paper's, sec. V) and two more shapes, their sizes and grasps.

Each object is one free body ``object`` in ``assets/lift/objects/<name>.xml`` (origin at the
centre of its bounding box, x along its length, z up at rest). The hand grasps it across its
width (the object's y axis) at a height and an offset along x that the reference trajectory
draws per episode from the ranges here.
"""

from __future__ import annotations

import dataclasses

from kopt_gym.errors import InvalidArgumentError

__all__ = ["LiftObject", "LIFT_OBJECTS", "check_object"]


@dataclasses.dataclass(frozen=True)
class LiftObject:
    """A liftable object (m).

    Attributes:
        name: catalogue name.
        scene: file in ``assets/lift``.
        rest_height: height of the body origin above the table top at rest.
        grasp_half_width: half the object's width (y) where the fingertips meet it.
        grasp_height: (low, high) fingertip height above the table top.
        grasp_offset: (low, high) offset of the grasp centre along the object's x axis.
        height: overall height.
        symmetry_axis: body-frame axis the shape is a body of revolution about (a spin about it
            changes nothing one can see or touch), or None.
    """

    name: str
    scene: str
    rest_height: float
    grasp_half_width: float
    grasp_height: tuple[float, float]
    grasp_offset: tuple[float, float]
    height: float
    symmetry_axis: tuple[float, float, float] | None = None


LIFT_OBJECTS: dict[str, LiftObject] = {
    # the top arm (3.6 cm wide, 2.6-6 cm above the table) between the fingertips
    "stapler": LiftObject(
        "stapler", "scene_stapler.xml", 0.03, 0.018, (0.036, 0.048), (-0.03, 0.035), 0.06
    ),
    "box": LiftObject("box", "scene_box.xml", 0.05, 0.0225, (0.045, 0.07), (-0.008, 0.008), 0.1),
    # the palm's lower face must clear the top: tips at least 6.6 cm up
    "bottle": LiftObject(
        "bottle",
        "scene_bottle.xml",
        0.07,
        0.03,
        (0.068, 0.09),
        (-0.004, 0.004),
        0.14,
        symmetry_axis=(0.0, 0.0, 1.0),  # three coaxial cylinders: body, shoulder, neck
    ),
}


def check_object(name: str) -> LiftObject:
    """The catalogue entry of ``name``; an unknown name raises InvalidArgumentError."""
    if name not in LIFT_OBJECTS:
        raise InvalidArgumentError(
            f"unknown lift object {name!r}; valid objects: {', '.join(LIFT_OBJECTS)}"
        )
    return LIFT_OBJECTS[name]
