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
from scipy.spatial.transform import Rotation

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
    "HINGE_POSITIONS",
    "HINGE_SIGNS",
    "hand_state_from_links",
    "sphere_dent",
    "SPHERES_PER_LINK",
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


# Spheres of radius r with centres s apart cover a capsule of radius r up to a dent of
# r - sqrt(r^2 - (s/2)^2) midway between centres: 20 spheres on the 80 mm segment (s = 4.2 mm)
# dent 0.25 mm; 6 spheres (s = 16 mm) dented 4.9 mm, and a link could sink that deep into the
# cloud unseen by the checker and the optimiser (the probe, which measures the capsule, saw it).
SPHERES_PER_LINK = 20


def sphere_dent(spheres_per_link: int) -> float:
    """Deepest gap (m) between the union of ``spheres_per_link`` link spheres and the capsule."""
    half = FINGER_LENGTH / (spheres_per_link - 1) / 2
    return FINGER_RADIUS - math.sqrt(max(FINGER_RADIUS**2 - half**2, 0.0))


def link_spheres(spheres_per_link: int = SPHERES_PER_LINK) -> np.ndarray:
    """``(K, S, 4)`` ``[x y z r]`` spheres covering each finger capsule, in that link's frame (m):
    S centres evenly spaced along the capsule's segment, radius ``FINGER_RADIUS`` (the union
    lies within :func:`sphere_dent` of the capsule's surface). The same for every link (the
    fingers are identical); the contract's ``LinkSpheres``."""
    if not (isinstance(spheres_per_link, int) and spheres_per_link >= 2):
        from kopt_gym.errors import InvalidArgumentError

        raise InvalidArgumentError(
            f"spheres_per_link must be an int >= 2, got {spheres_per_link!r}"
        )
    z = -np.linspace(0.0, FINGER_LENGTH, spheres_per_link)
    one = np.stack([np.zeros_like(z), np.zeros_like(z), z, np.full_like(z, FINGER_RADIUS)], axis=1)
    return np.repeat(one[None], N_LINKS, axis=0)


# Hinge positions (m) in the palm frame and the sign of each hinge axis along the palm's x axis
# (lift_common.xml): a link's frame is palm * translate(HINGE_POSITIONS[k]) * Rx(sign_k q_k).
HINGE_POSITIONS = np.array(
    [[0.0, -HINGE_Y, -PALM_HALF_THICKNESS], [0.02, HINGE_Y, -PALM_HALF_THICKNESS],
     [-0.02, HINGE_Y, -PALM_HALF_THICKNESS]]
)  # fmt: skip
HINGE_SIGNS = np.array([1.0, -1.0, -1.0])


def hand_state_from_links(link_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Palm poses ``(..., 7)`` and joint angles ``(..., 3)`` (rad) of the hand whose finger links
    are at ``link_poses`` ``(..., K, 7)`` (world frame): the inverse of the hand's kinematics.

    The three hinge points lie on the palm, so they fix its frame: x from the middle to the first
    finger's hinge, y from the thumb's hinge to the fingers', z = x cross y; each joint angle is
    the link's rotation about its hinge axis relative to that frame.
    """
    links = np.asarray(link_poses, dtype=float)
    if links.shape[-2:] != (N_LINKS, 7):
        from kopt_gym.errors import InvalidArgumentError

        raise InvalidArgumentError(
            f"link_poses must have shape (..., {N_LINKS}, 7), got {links.shape}"
        )
    p = links[..., 4:]  # (..., K, 3) hinge points
    x = p[..., 1, :] - p[..., 2, :]
    y = 0.5 * (p[..., 1, :] + p[..., 2, :]) - p[..., 0, :]
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = y - (y * x).sum(-1, keepdims=True) * x
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    z = np.cross(x, y)
    rotation = np.stack([x, y, z], axis=-1)  # (..., 3, 3) columns: palm axes in the world
    position = p.mean(axis=-2) - np.einsum("...ij,j->...i", rotation, HINGE_POSITIONS.mean(0))
    quat = Rotation.from_matrix(rotation.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    palm = np.concatenate([quat.reshape(*rotation.shape[:-2], 4), position], axis=-1)
    link_rot = Rotation.from_quat(links[..., :4].reshape(-1, 4), scalar_first=True).as_matrix()
    relative = np.einsum(
        "...ji,...kjl->...kil", rotation, link_rot.reshape(*links.shape[:-1], 3, 3)
    )  # (..., K, 3, 3) link rotations in the palm frame: Rx(sign q)
    angles = np.arctan2(relative[..., 2, 1], relative[..., 1, 1]) * HINGE_SIGNS
    return palm, angles
