"""Rigid-body pose geometry on 7-D pose vectors.

A pose is a vector ``[qw qx qy qz x y z]`` (MuJoCo's scalar-first quaternion order, position in
metres). Every function accepts arrays with any number of leading axes, ``(..., 7)``, and
broadcasts them. This module validates and normalises; the arithmetic is
:mod:`kopt_gym.quaternion`'s kernels (scipy's :class:`~scipy.spatial.transform.Rotation` costs
30-60 us of set-up per call, which was about a sixth of the grasp planner's control cycle;
tests/test_geometry.py checks these functions against Rotation, MuJoCo and homogeneous
matrices). Quaternions are normalised before use, as Rotation does; a zero quaternion raises
``ValueError``.

Conventions: a pose ``T^{W,A}`` maps points from frame A to frame W, ``p_W = R p_A + t``.
``compose(a, b)`` is ``T^{W,A} T^{A,B}``; ``relative(a, b)`` is ``T^{A,B} = (T^{W,A})^{-1}
T^{W,B}``, the pose of B expressed in A's frame (the paper's ``T^{A,B}``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from kopt_gym import quaternion as Q

__all__ = [
    "IDENTITY_POSE",
    "as_rotation",
    "canonical",
    "compose",
    "inverse",
    "relative",
    "pose_change",
    "apply_change",
    "scale_change",
    "transform_points",
    "align_quaternion_sign",
    "position_error",
    "rotation_error",
    "make_pose",
    "normalize",
    "change_to_vector",
    "vector_to_change",
    "rotation_matrices",
    "fit_rigid_motion",
]

IDENTITY_POSE = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # (7,)


def _flat(pose: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1] != 7:
        raise ValueError(
            f"pose must have a last axis of size 7 [qw qx qy qz x y z], got shape {pose.shape}"
        )
    # A contiguous, writable copy: inputs may be read-only or overlapping broadcast views
    # (np.broadcast_to / np.broadcast_arrays), and compose / inverse normalise in place.
    return np.array(pose.reshape(-1, 7)), pose.shape[:-1]


def as_rotation(quat: np.ndarray) -> Rotation:
    """Scipy Rotation from ``(..., 4)`` scalar-first quaternions (flattened to one stack)."""
    return Rotation.from_quat(np.asarray(quat, dtype=float).reshape(-1, 4), scalar_first=True)


def make_pose(quat: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Stack ``(..., 4)`` quaternions and ``(..., 3)`` positions into ``(..., 7)`` poses."""
    quat, pos = np.asarray(quat, dtype=float), np.asarray(pos, dtype=float)
    lead = np.broadcast_shapes(quat.shape[:-1], pos.shape[:-1])
    return np.concatenate(
        [np.broadcast_to(quat, (*lead, 4)), np.broadcast_to(pos, (*lead, 3))], axis=-1
    )


def normalize(pose: np.ndarray) -> np.ndarray:
    """Renormalise the quaternion part of ``(..., 7)`` poses (position unchanged)."""
    pose = np.array(pose, dtype=float)
    norm = np.linalg.norm(pose[..., :4], axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("pose has a zero quaternion and cannot be normalised")
    pose[..., :4] /= norm
    return pose


def canonical(pose: np.ndarray) -> np.ndarray:
    """Flip quaternion signs so that ``qw >= 0`` (q and -q are the same rotation)."""
    pose = np.array(pose, dtype=float)
    flip = pose[..., :1] < 0.0
    pose[..., :4] = np.where(flip, -pose[..., :4], pose[..., :4])
    return pose


def align_quaternion_sign(pose: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Flip each quaternion of ``pose`` to the hemisphere of ``reference`` (dot product >= 0)."""
    pose = np.array(pose, dtype=float)
    reference = np.asarray(reference, dtype=float)
    dot = np.sum(pose[..., :4] * reference[..., :4], axis=-1, keepdims=True)
    pose[..., :4] = np.where(dot < 0.0, -pose[..., :4], pose[..., :4])
    return pose


def _unit(quat: np.ndarray) -> np.ndarray:
    """``(N, 4)`` quaternions scaled to unit norm (a zero one raises, as scipy's Rotation)."""
    norm = np.sqrt(np.einsum("ij,ij->i", quat, quat))[:, None]
    if np.any(norm == 0.0):
        raise ValueError("pose has a zero quaternion [qw qx qy qz]; it is not a rotation")
    return quat / norm


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``T^{W,A} T^{A,B}``: ``(..., 7) x (..., 7) -> (..., 7)``, broadcast over leading axes."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    fa, shape = _flat(a)
    fb, _ = _flat(b)
    fa[:, :4], fb[:, :4] = _unit(fa[:, :4]), _unit(fb[:, :4])
    return Q.compose(fa, fb).reshape(*shape, 7)


def inverse(a: np.ndarray) -> np.ndarray:
    """``(T^{W,A})^{-1} = T^{A,W}`` for ``(..., 7)`` poses."""
    fa, shape = _flat(a)
    fa[:, :4] = _unit(fa[:, :4])
    return Q.inverse(fa).reshape(*shape, 7)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``T^{A,B}``: pose of frame B expressed in frame A, from world poses of A and B."""
    return compose(inverse(a), b)


def pose_change(previous: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Pose change ``T^{X_{t-1},X_t}`` between two frames of one body, in the body's own frame.

    It does not depend on where the body is in the world: shifting and rotating both poses by the
    same world transform leaves it unchanged. Inverse: :func:`apply_change`.
    """
    return relative(previous, current)


def apply_change(pose: np.ndarray, change: np.ndarray) -> np.ndarray:
    """Apply a body-frame pose change: ``T^{W,X_{t+1}} = T^{W,X_t} T^{X_t,X_{t+1}}``."""
    return compose(pose, change)


def scale_change(change: np.ndarray, factor: float) -> np.ndarray:
    """A ``(7,)`` body-frame pose change ``factor`` times as large: its rotation vector and its
    translation scaled (a constant-velocity extrapolation over ``factor`` periods)."""
    change = np.asarray(change, dtype=float)
    rotvec = Q.to_rotvec(_unit(change[None, :4]))[0] * factor
    return np.concatenate([Q.from_rotvec(rotvec), change[4:] * factor])


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points from the pose's frame to the world.

    Args:
        pose: ``(P, 7)`` or ``(7,)`` poses.
        points: ``(K, 3)`` points in the body frame (the same for every pose).

    Returns:
        ``(P, K, 3)`` (or ``(K, 3)`` for a single pose) points in the world frame.
    """
    pose = np.asarray(pose, dtype=float)
    points = np.asarray(points, dtype=float)
    single = pose.ndim == 1
    fp, _ = _flat(pose)
    mats = rotation_matrices(fp[:, :4])  # (P, 3, 3)
    world = np.einsum("pij,kj->pki", mats, points) + fp[:, None, 4:]
    return world[0] if single else world.reshape(*pose.shape[:-1], *points.shape)


def position_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance between the positions of ``(..., 7)`` poses, in metres."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    _flat(a)  # shape checks: (N, 3) positions would otherwise silently give zero error
    _flat(b)
    return np.linalg.norm(a[..., 4:] - b[..., 4:], axis=-1)


def rotation_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle between the orientations of ``(..., 7)`` poses, in radians, in [0, pi].

    Invariant to the quaternion double cover (q and -q give zero error).
    """
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    shape = a.shape[:-1]
    qa = _unit(_flat(a)[0][:, :4])
    qb = _unit(_flat(b)[0][:, :4])
    return Q.angle_between(qa, qb).reshape(shape)


def change_to_vector(change: np.ndarray) -> np.ndarray:
    """``(..., 7)`` pose changes to ``(..., 6)`` vectors ``[rotation vector (rad), t (m)]``.

    A minimal, continuous parametrisation of small body-frame motions (no ``qw`` that is 1 to
    within 1e-4, no q / -q sign); inverse :func:`vector_to_change`.
    """
    fc, shape = _flat(change)
    rotvec = Q.to_rotvec(_unit(fc[:, :4]))
    return np.concatenate([rotvec, fc[:, 4:]], axis=-1).reshape(*shape, 6)


def vector_to_change(vector: np.ndarray) -> np.ndarray:
    """``(..., 6)`` ``[rotation vector, t]`` to ``(..., 7)`` pose changes (``qw >= 0``)."""
    v = np.asarray(vector, dtype=float)
    if v.shape[-1] != 6:
        raise ValueError(f"vector must have a last axis of size 6 [rotvec t], got {v.shape}")
    flat = v.reshape(-1, 6)
    quat = Q.canonical(Q.from_rotvec(flat[:, :3]))
    return np.concatenate([quat, flat[:, 3:]], axis=-1).reshape(*v.shape[:-1], 7)


def rotation_matrices(quat: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotation matrices of ``(..., 4)`` quaternions (normalised first; flattened
    to one stack, as :func:`as_rotation` ``(quat).as_matrix()``)."""
    return Q.to_matrix(_unit(np.asarray(quat, dtype=float).reshape(-1, 4)))


def fit_rigid_motion(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """``(N, 7)`` world motions ``[qw qx qy qz x y z]`` that best carry point sets ``before``
    onto ``after`` (both ``(N, M, 3)``, world, m) in the least-squares sense (Kabsch, by a
    batched SVD): ``after ~ R before + t``.

    With fewer than 3 points (M < 3) a rotation is not determined and the motion is the mean
    displacement alone. Why by hand: scipy's ``Rotation.align_vectors`` fits one set per call
    and does not translate.
    """
    p, q = np.asarray(before, dtype=float), np.asarray(after, dtype=float)
    if p.ndim != 3 or p.shape != q.shape or p.shape[-1] != 3:
        raise ValueError(
            f"before and after must both be (N, M, 3) point sets, got {p.shape} and {q.shape}"
        )
    p_mean, q_mean = p.mean(axis=1), q.mean(axis=1)  # (N, 3)
    out = np.zeros((len(p), 7))
    out[:, 0] = 1.0
    if p.shape[1] < 3:
        out[:, 4:] = q_mean - p_mean
        return out
    cov = np.einsum("nmi,nmj->nij", p - p_mean[:, None], q - q_mean[:, None])  # (N, 3, 3)
    u, _, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", vt, u)))  # det(V U^T)
    d = np.ones((len(p), 3))
    d[:, 2] = np.where(sign == 0.0, 1.0, sign)
    rot = np.einsum("nji,nj,nkj->nik", vt, d, u)  # V diag(d) U^T
    out[:, :4] = Q.from_matrix(rot)
    out[:, 4:] = q_mean - np.einsum("nij,nj->ni", rot, p_mean)
    return out
