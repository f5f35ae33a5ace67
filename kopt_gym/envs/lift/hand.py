"""The three-finger hand of the lift scenes (``assets/lift/lift_common.xml``) and its link spheres.

Why our own hand and not the Shadow hand's thumb, first and middle finger. A force-closure lift
needs fingertips that stay on the object for 15 s; the Shadow hand's fingers are tendon-coupled
chains of four joints with soft position servos, whose tips roll and slide on a small object and
whose 24-joint model costs ~5x the physics per step. The paper's DLR-HIT II hand is used as three
fingers that close on the object and lock. So each finger here is one rigid link on one hinge at
the palm, driven by a torque-limited position servo: once a finger touches the object it presses
with a constant force (the servo saturates), whatever the object's width, the way an impedance-
controlled hand squeezes. The thumb (palm -y edge, x = 0) opposes the first and middle fingers
(+y edge, x = +-2 cm) with twice their torque, so the three tip forces balance (thumb 9.4 N,
each finger 4.7 N at 8 cm): a three-point grasp that holds a 0.3 kg object with friction >= 0.3.

The contact links are the three finger links (K = 3). Their poses are the link bodies' frames:
origin on the hinge axis at the palm, z along the finger from the tip to the hinge (the capsule
runs from the origin to ``(0, 0, -FINGER_LENGTH)``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "LINK_NAMES",
    "N_LINKS",
    "FINGER_LENGTH",
    "FINGER_RADIUS",
    "HINGE_Y",
    "PALM_HALF_THICKNESS",
    "OPEN_ANGLE",
    "MAX_ANGLE",
    "contact_angle",
    "tip_drop",
    "link_spheres",
]

LINK_NAMES = ("thumb", "first", "middle")  # the contact links, in this order everywhere
N_LINKS = len(LINK_NAMES)
FINGER_LENGTH = 0.08  # m, hinge to the end of the capsule's segment
FINGER_RADIUS = 0.009  # m, capsule radius
HINGE_Y = 0.045  # m, |y| of the hinges in the palm frame (thumb at -y, fingers at +y)
PALM_HALF_THICKNESS = 0.008  # m, hinges sit on the palm's lower face
OPEN_ANGLE = -0.3  # rad, joint angle of an open finger (tips outwards)
MAX_ANGLE = 0.9  # rad, upper joint limit


def contact_angle(half_width: float) -> float:
    """Joint angle (rad) at which a fingertip touches a face ``half_width`` (m) from the palm's
    centre plane (tips move inwards by ``FINGER_LENGTH sin(angle)``)."""
    reach = HINGE_Y - half_width - FINGER_RADIUS
    return math.asin(np.clip(reach / FINGER_LENGTH, -1.0, 1.0))


def tip_drop(angle: float) -> float:
    """Height (m) of the palm frame's origin above the tip's segment end at joint ``angle``."""
    return PALM_HALF_THICKNESS + FINGER_LENGTH * math.cos(angle)


def link_spheres(spheres_per_link: int = 5) -> np.ndarray:
    """``(K, S, 4)`` ``[x y z r]`` spheres covering each finger capsule, in that link's frame (m):
    S centres evenly spaced along the capsule's segment, radius ``FINGER_RADIUS``. The same for
    every link (the fingers are identical); the contract's ``LinkSpheres``."""
    if not (isinstance(spheres_per_link, int) and spheres_per_link >= 2):
        from kopt_gym.errors import InvalidArgumentError

        raise InvalidArgumentError(
            f"spheres_per_link must be an int >= 2, got {spheres_per_link!r}"
        )
    z = -np.linspace(0.0, FINGER_LENGTH, spheres_per_link)
    one = np.stack([np.zeros_like(z), np.zeros_like(z), z, np.full_like(z, FINGER_RADIUS)], axis=1)
    return np.repeat(one[None], N_LINKS, axis=0)
