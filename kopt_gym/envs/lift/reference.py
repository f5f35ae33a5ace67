"""The reference trajectory of a lift: reach, close, lift, carry, hold, put down, open, retreat.

Drawn per episode from the env's seed (:func:`sample_reference`) and handed to the agent and to
predictors (the paper's predictor is "given the reference trajectory of the robot's hand",
sec. V). It is a wrist (palm) pose per frame, world frame, and a joint-angle target per finger;
the fingers are torque-limited, so a closed target beyond contact means "squeeze".

Randomised per episode: the grasp location (offset along the object's x axis, fingertip height),
the approach height, the squeeze (how far past contact the targets go), the lift height, a carry
move (shift in x-y and a yaw turn) while lifted, and the duration of every phase.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from kopt_gym import geometry, quaternion
from kopt_gym.envs.handover.motions import min_jerk
from kopt_gym.envs.lift import hand
from kopt_gym.envs.lift.objects import LiftObject

__all__ = ["PHASES", "LiftReference", "sample_reference", "yaw_of"]

PHASES = ("reach", "close", "settle", "lift", "carry", "hold", "put_down", "open", "retreat")
_PUT_DOWN_CLEARANCE = 0.003  # m the put-down target stays above the grasp height


@dataclasses.dataclass(frozen=True, eq=False)
class LiftReference:
    """One episode's reference, sampled at the env's frames ``t_k = k dt``, k = 0..T.

    Attributes:
        dt: s between frames.
        wrist_poses: ``(T + 1, 7)`` palm poses, world frame (the mocap's).
        finger_targets: ``(T + 1, 3)`` joint-angle targets (rad) of thumb, first, middle.
        closing: ``(T + 1,)`` in [0, 1]: 0 open, 1 closed.
        phase_ends: ``(len(PHASES),)`` end time (s) of each phase of :data:`PHASES`.
        grasp_offset: m along the object's x axis of the grasp centre.
        grasp_height: m above the table of the fingertips at the grasp.
        lift_height: m the wrist rises.
        carry: ``(3,)`` shift x, y (m, world) and yaw turn (rad) while lifted.
        squeeze: rad the closed targets go past the contact angle.
    """

    dt: float
    wrist_poses: np.ndarray
    finger_targets: np.ndarray
    closing: np.ndarray
    phase_ends: np.ndarray
    grasp_offset: float
    grasp_height: float
    lift_height: float
    carry: np.ndarray
    squeeze: float

    def __len__(self) -> int:
        return len(self.wrist_poses)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LiftReference):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name))
            for f in dataclasses.fields(self)
        )

    __hash__ = None  # type: ignore[assignment]  (holds arrays)

    @property
    def grasp_time(self) -> float:
        """s at which the fingers have closed (end of ``close``)."""
        return float(self.phase_ends[PHASES.index("close")])

    @property
    def release_time(self) -> float:
        """s at which the fingers start to open (end of ``put_down``)."""
        return float(self.phase_ends[PHASES.index("put_down")])

    def phase(self, time: float) -> str:
        """Name of the phase at ``time`` (s); after the last, ``"retreat"``."""
        index = int(np.searchsorted(self.phase_ends, time, side="right"))
        return PHASES[min(index, len(PHASES) - 1)]

    def rigid_object_poses(self, object_start: np.ndarray) -> np.ndarray:
        """``(T + 1, 7)`` object poses if the object stayed at ``object_start`` (7,) until the
        grasp closed, then moved rigidly with the wrist until the fingers opened, then stayed:
        the "object moves with the wrist" reference."""
        start = geometry.normalize(np.asarray(object_start, dtype=float))
        k0 = int(round(self.grasp_time / self.dt))
        k1 = int(round(self.release_time / self.dt))
        out = np.repeat(start[None], len(self), axis=0)
        in_hand = geometry.relative(self.wrist_poses[k0], start)
        out[k0 : k1 + 1] = geometry.compose(self.wrist_poses[k0 : k1 + 1], in_hand)
        out[k1 + 1 :] = out[k1]
        return out


def yaw_of(quat: np.ndarray) -> float:
    """Yaw (rad, about world z) of a ``(4,)`` quaternion's x axis."""
    x_axis = quaternion.to_matrix(np.asarray(quat, dtype=float))[..., :, 0]
    return float(math.atan2(x_axis[1], x_axis[0]))


def sample_reference(
    obj: LiftObject,
    object_pose: np.ndarray,
    table_height: float,
    dt: float,
    steps: int,
    rng: np.random.Generator,
) -> LiftReference:
    """Draw a reference for a lift of ``obj`` resting at ``object_pose`` (7,) (world frame).

    The wrist's yaw follows the object's (palm x along the object's x axis, so the fingers close
    across its width); positions and yaw move with minimum-jerk profiles between waypoints.
    """
    u = rng.uniform
    offset = u(*obj.grasp_offset)
    grasp_height = u(*obj.grasp_height)
    approach = u(0.08, 0.12)
    lift_height = u(0.05, 0.12)
    carry = np.array([u(-0.05, 0.05), u(-0.05, 0.05), u(-0.3, 0.3)])
    squeeze = u(0.25, 0.4)
    durations = {
        "reach": u(1.5, 2.5),
        "close": u(0.6, 1.0),
        "settle": 0.4,
        "lift": u(1.5, 2.5),
        "carry": u(1.5, 2.5),
        "hold": u(0.5, 1.5),
        "put_down": u(1.5, 2.5),
        "open": 0.6,
        "retreat": 1.0,
    }
    # a 0.2 s pause before closing and before opening, inside reach and put_down
    ends = np.cumsum([durations[p] for p in PHASES])
    total = steps * dt
    if ends[-1] > total:
        raise ValueError(f"the phases need {ends[-1]:.2f} s but the episode has {total:.2f} s")

    contact = hand.contact_angle(obj.grasp_half_width)
    yaw0 = yaw_of(object_pose[:4])
    along = np.array([math.cos(yaw0), math.sin(yaw0), 0.0])
    grasp = object_pose[4:] + offset * along
    grasp[2] = table_height + grasp_height + hand.tip_drop(contact)
    # waypoints (position (3,), yaw) at the end of each phase
    above = grasp + [0.0, 0.0, approach]
    lifted = grasp + [0.0, 0.0, lift_height]
    carried = lifted + [carry[0], carry[1], 0.0]
    down = grasp + [carry[0], carry[1], _PUT_DOWN_CLEARANCE]
    retreat = down + [0.0, 0.0, approach]
    e = dict(zip(PHASES, ends, strict=True))
    moves = [  # (t0, t1, from, to, yaw0, yaw1)
        (0.0, e["reach"] - 0.2, above, grasp, yaw0, yaw0),
        (e["settle"], e["lift"], grasp, lifted, yaw0, yaw0),
        (e["lift"], e["carry"], lifted, carried, yaw0, yaw0 + carry[2]),
        (e["hold"], e["put_down"] - 0.2, carried, down, yaw0 + carry[2], yaw0 + carry[2]),
        (e["open"], e["retreat"], down, retreat, yaw0 + carry[2], yaw0 + carry[2]),
    ]
    times = np.arange(steps + 1) * dt
    position = np.repeat(above[None], len(times), axis=0)
    yaw = np.full(len(times), yaw0)
    for t0, t1, a, b, y0, y1 in moves:
        s = min_jerk((times - t0) / (t1 - t0))
        after = times >= t0
        position[after] = a + s[after, None] * (b - a)
        yaw[after] = y0 + s[after] * (y1 - y0)
    half = yaw / 2
    quat = np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], 1)

    closing = min_jerk((times - e["reach"]) / durations["close"]) - min_jerk(
        (times - e["put_down"]) / durations["open"]
    )
    closed = min(contact + squeeze, hand.MAX_ANGLE)
    targets = hand.OPEN_ANGLE + closing * (closed - hand.OPEN_ANGLE)
    return LiftReference(
        dt=float(dt),
        wrist_poses=np.concatenate([quat, position], axis=1),
        finger_targets=np.repeat(targets[:, None], hand.N_LINKS, axis=1),
        closing=closing,
        phase_ends=ends,
        grasp_offset=float(offset),
        grasp_height=float(grasp_height),
        lift_height=float(lift_height),
        carry=carry,
        squeeze=float(squeeze),
    )
