"""The task-space error of an IK solution (eq. 8) and of a grasp trajectory (eq. 9).

Marturi, Kopicki et al. (sec. 3.3.2) compare a desired wrist pose with the pose forward
kinematics gives for an approximate joint solution:

    eps_ij = (1 - a) ||lin(sv_ij) - lin(K(c_ij))||^2 + a (1 - |ang(sv_ij) . ang(K(c_ij))^-1|)

The angular term is read as one minus the absolute scalar part of the relative rotation
``q_d q_k^-1``, which for unit quaternions equals ``1 - |q_d . q_k|`` (the quaternion dot
product, ``|cos(theta / 2)|``; invariant to the double cover q / -q).

The paper does not give the length unit of the linear term. Positions are divided by
``length_unit`` (default 0.1 m, decimetres): in that unit the paper's ``a = 0.4`` balances the
terms (1.8 cm of position error weighs as much as 30 deg of rotation) and its reported average
errors (0.3-1.4, Tables 2-3) and hysteresis offset ``delta_w = 2.0`` are of the same order. In
metres the rotation term would dwarf any position error, in centimetres the reverse.
"""

from __future__ import annotations

import numpy as np

from kopt_gym.errors import InvalidArgumentError

__all__ = ["DEFAULT_A", "DEFAULT_LENGTH_UNIT", "task_space_error", "trajectory_error"]

DEFAULT_A = 0.4  # the paper's weighting coefficient (sec. 4.3)
DEFAULT_LENGTH_UNIT = 0.1  # m per unit of the linear term (see the module docstring)


def task_space_error(
    desired: np.ndarray,
    achieved: np.ndarray,
    a: float = DEFAULT_A,
    length_unit: float = DEFAULT_LENGTH_UNIT,
) -> np.ndarray:
    """Eq. (8) for ``(..., 7)`` poses ``[qw qx qy qz x y z]`` (broadcast); returns ``(...)``.

    Args:
        desired: the wanted wrist (tool) poses ``sv^w`` (world frame, m).
        achieved: forward-kinematics poses ``K(c)`` of the IK solutions.
        a: weight of the angular term, in [0, 1].
        length_unit: m per unit of the linear term (> 0).
    """
    if not (0.0 <= a <= 1.0):
        raise InvalidArgumentError(f"a must be in [0, 1] (the paper uses 0.4), got {a!r}")
    if not (length_unit > 0):
        raise InvalidArgumentError(f"length_unit must be > 0 m, got {length_unit!r}")
    desired = np.asarray(desired, dtype=float)
    achieved = np.asarray(achieved, dtype=float)
    if desired.shape[-1] != 7 or achieved.shape[-1] != 7:
        raise InvalidArgumentError("poses must have a last axis of 7 [qw qx qy qz x y z]")
    linear = np.sum(((desired[..., 4:] - achieved[..., 4:]) / length_unit) ** 2, axis=-1)
    qd = desired[..., :4] / np.linalg.norm(desired[..., :4], axis=-1, keepdims=True)
    qk = achieved[..., :4] / np.linalg.norm(achieved[..., :4], axis=-1, keepdims=True)
    dot = np.abs(np.sum(qd * qk, axis=-1))
    return (1.0 - a) * linear + a * (1.0 - np.minimum(dot, 1.0))


def trajectory_error(waypoint_errors: np.ndarray, axis: int = -1) -> np.ndarray:
    """Eq. (9): the mean of the waypoint errors ``eps_ij`` over a trajectory's waypoints."""
    return np.mean(np.asarray(waypoint_errors, dtype=float), axis=axis)
