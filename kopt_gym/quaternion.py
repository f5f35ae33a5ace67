"""The project's quaternion kernels: batched rotation and pose maths on numpy arrays and torch
tensors alike.

The package's quaternion arithmetic is written once, here: :mod:`kopt_gym.geometry` (the pose
API: validated shapes, normalised quaternions, broadcasting) calls these kernels, and so do the
collision checker, the kinematic optimiser, the KDE predictor, the arm's and the hand's forward
kinematics, the grasp planner and the in-hand estimators (training, where the pose update must
be differentiable, and a per-step loop at batch 1). Scipy's ``Rotation`` remains for what it
does and these kernels do not (random rotations, slerp of the person's motions, frames from
orthogonalised axes, ``align_vectors``, symmetry groups). Rotation matrices and Hamilton
products are a couple of products with constant tables rather than dozens of elementwise
operations. On numpy the products are ``einsum``, not BLAS ``@``, so a row's result does not
depend on the batch it is computed in (a batched rollout equals the rollouts one by one, bit
for bit); that costs speed: ``to_matrix`` took 21 / 29 / 123 / 1087 us at 1 / 32 / 400 / 4000
rows against BLAS's 10 / 14 / 59 / 391 (Dec 23, one process, interleaved). Every function
takes ``(..., 4)`` scalar-first unit quaternions ``[w x y z]`` / ``(..., 7)`` poses
``[qw qx qy qz x y z]`` with any leading axes and returns the type it was given (numpy in, numpy
out; torch in, torch out, differentiable).
``tests/test_quaternion.py`` checks it against scipy.

The continuous 6-D rotation representation is Zhou et al., "On the continuity of rotation
representations in neural networks" (CVPR 2019): the first two columns of the rotation matrix,
``[R00 R10 R20 R01 R11 R21]``; unlike a quaternion with ``qw >= 0`` it has no jump anywhere.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "multiply",
    "conjugate",
    "rotate",
    "normalize",
    "canonical",
    "to_matrix",
    "to_sixd",
    "from_matrix",
    "from_rotvec",
    "to_rotvec",
    "angle_between",
    "axis_angle_between",
    "compose",
    "relative_one",
    "inverse",
    "relative",
]

# Hamilton product a b = L(a) b with L(a) linear in a: L(a) = (a @ _LEFT).reshape(4, 4).
_HAMILTON = np.zeros((4, 4, 4))  # (a b)_i = sum_jk _HAMILTON[i, j, k] a_j b_k
for _i, _j, _k, _s in [
    (0, 0, 0, 1), (0, 1, 1, -1), (0, 2, 2, -1), (0, 3, 3, -1),
    (1, 0, 1, 1), (1, 1, 0, 1), (1, 2, 3, 1), (1, 3, 2, -1),
    (2, 0, 2, 1), (2, 1, 3, -1), (2, 2, 0, 1), (2, 3, 1, 1),
    (3, 0, 3, 1), (3, 1, 2, 1), (3, 2, 1, -1), (3, 3, 0, 1),
]:  # fmt: skip
    _HAMILTON[_i, _j, _k] = _s
_LEFT = _HAMILTON.transpose(1, 0, 2).reshape(4, 16)


def _homogeneous_matrix(q: np.ndarray) -> np.ndarray:
    """``|q|^2 R(q)`` for one quaternion: every entry a quadratic form in q."""
    w, x, y, z = q
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


# R(q) as a linear map of the outer product q q^T (16,) -> (9,) for unit q (polarisation of
# the quadratic forms): a couple of matrix products instead of dozens of tiny array operations,
# which dominate the cost at batch 1 (numpy) and in small training batches (torch).
_EYE = np.eye(4)
_ROTATION = np.zeros((4, 4, 9))
for _j in range(4):
    for _k in range(4):
        _m = _homogeneous_matrix(_EYE[_j]) if _j == _k else (
            _homogeneous_matrix(_EYE[_j] + _EYE[_k]) - _homogeneous_matrix(_EYE[_j])
            - _homogeneous_matrix(_EYE[_k])
        ) / 2  # fmt: skip
        _ROTATION[_j, _k] = _m.reshape(9)
_ROTATION = _ROTATION.reshape(16, 9)
_SIXD = _ROTATION[:, [0, 3, 6, 1, 4, 7]]  # (16, 6): the first two columns of R
_TABLES = {"left": _LEFT, "rotation": _ROTATION, "sixd": _SIXD}
_TINY = 1e-24  # inside square roots: keeps autograd finite at exactly zero rotation


def _xp(x: Any):
    """The array namespace of ``x`` (numpy or torch); torch is imported only if used."""
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    return np


def _constant(table: np.ndarray, like: Any):
    """``table`` as an array of ``like``'s kind, dtype and device."""
    if type(like).__module__.startswith("torch"):
        import torch

        return torch.as_tensor(table, dtype=like.dtype, device=like.device)
    return table.astype(like.dtype, copy=False) if like.dtype.kind == "f" else table


_TORCH_TABLES: dict[tuple[str, Any, Any], Any] = {}


def _table(name: str, like: Any):
    """The module constant ``name`` as an array like ``like`` (torch copies are cached: the
    per-step training loop would otherwise copy it on every call)."""
    table = _TABLES[name]
    if type(like).__module__.startswith("torch"):
        key = (name, like.dtype, like.device)
        if key not in _TORCH_TABLES:
            _TORCH_TABLES[key] = _constant(table, like)
        return _TORCH_TABLES[key]
    return _constant(table, like)


def _cross(a, b):  # used off the per-step path only
    xp = _xp(a)
    return xp.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _linear(x, name: str):
    """``x @ table`` over the last axis of ``x`` (``(..., J)`` -> ``(..., K)``).

    numpy: ``einsum``, which sums each row in the same order whatever the batch, unlike a BLAS
    product, whose edge tiles round differently (measured: ``to_matrix`` of 3 or 17 rows
    differed in the last bit from the same rows inside a batch of 1000), so that a batched
    rollout equals the same rollouts one by one bit for bit. torch: ``@`` (autograd, the
    training batches).
    """
    if type(x).__module__.startswith("torch"):
        return x @ _table(name, x)
    return np.einsum("...j,jk->...k", x, _table(name, x))


def _apply(m, v):
    """``m v`` for ``(..., I, J)`` matrices and ``(..., J)`` vectors (broadcast), batch-invariant
    on numpy as :func:`_linear`."""
    if type(m).__module__.startswith("torch"):
        return (m @ v[..., None])[..., 0]
    return np.einsum("...ij,...j->...i", m, v)


def multiply(a, b):
    """Hamilton product ``a b`` of ``(..., 4)`` quaternions (broadcast)."""
    left = _linear(a, "left").reshape(*a.shape[:-1], 4, 4)  # L(a): a b = L(a) b
    return _apply(left, b)


def conjugate(q):
    """``[w, -x, -y, -z]``: the inverse rotation of a unit quaternion."""
    xp = _xp(q)
    return xp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def rotate(q, v):
    """Rotate ``(..., 3)`` vectors by ``(..., 4)`` unit quaternions: ``R(q) v`` (broadcast)."""
    return _apply(to_matrix(q), v)


def normalize(q):
    """Unit quaternions ``q / |q|`` (``(..., 4)``)."""
    return q / ((q * q).sum(-1)[..., None] + _TINY) ** 0.5


def canonical(q):
    """Quaternions flipped to ``w >= 0`` (q and -q are the same rotation)."""
    xp = _xp(q)
    return xp.where(q[..., :1] < 0, -q, q)


def _outer(q):
    return (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)


def to_matrix(q):
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    return _linear(_outer(q), "rotation").reshape(*q.shape[:-1], 3, 3)


def to_sixd(q):
    """The continuous 6-D representation ``(..., 6)``: the first two columns of ``R(q)``,
    ``[R00 R10 R20 R01 R11 R21]``."""
    return _linear(_outer(q), "sixd")


def from_matrix(m):
    """Unit quaternions ``(..., 4)`` with ``w >= 0`` of rotation matrices ``(..., 3, 3)``.

    Shepperd's method: the largest of ``4 w^2, 4 x^2, 4 y^2, 4 z^2`` (``diag`` below) picks the
    row of ``4 q_k q`` that is normalised, so no branch divides by a small number. No
    re-orthogonalisation (scipy's ``from_matrix`` does one, several times slower): pass rotation
    matrices.
    """
    xp = _xp(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    d21, d02, d10 = (
        m[..., 2, 1] - m[..., 1, 2],
        m[..., 0, 2] - m[..., 2, 0],
        m[..., 1, 0] - m[..., 0, 1],
    )
    s01, s02, s12 = (
        m[..., 0, 1] + m[..., 1, 0],
        m[..., 0, 2] + m[..., 2, 0],
        m[..., 1, 2] + m[..., 2, 1],
    )
    rows = (
        xp.stack([1 + tr, d21, d02, d10], -1),  # 4 w q
        xp.stack([d21, 1 + 2 * m00 - tr, s01, s02], -1),  # 4 x q
        xp.stack([d02, s01, 1 + 2 * m11 - tr, s12], -1),  # 4 y q
        xp.stack([d10, s02, s12, 1 + 2 * m22 - tr], -1),  # 4 z q
    )
    diag = xp.stack([1 + tr, 1 + 2 * m00 - tr, 1 + 2 * m11 - tr, 1 + 2 * m22 - tr], -1)
    best = xp.argmax(diag, -1)[..., None]
    q = xp.where(best == 0, rows[0], xp.where(best == 1, rows[1],
                                              xp.where(best == 2, rows[2], rows[3])))  # fmt: skip
    return canonical(q / ((q * q).sum(-1)[..., None]) ** 0.5)


def from_rotvec(r):
    """Unit quaternions of rotation vectors ``(..., 3)`` (axis times angle, rad): the exponential.

    The angle is ``sqrt(|r|^2 + 1e-24)``, so ``sin(θ/2)/θ`` and its gradient stay finite (and
    exact to 1e-12 rad) at the identity.
    """
    xp = _xp(r)
    theta = ((r * r).sum(-1)[..., None] + _TINY) ** 0.5
    half = theta / 2
    return xp.concatenate([xp.cos(half), (xp.sin(half) / theta) * r], axis=-1)


def to_rotvec(q):
    """Rotation vectors ``(..., 3)`` (angle in [0, π] rad times axis) of quaternions: the log."""
    xp = _xp(q)
    q = canonical(q)
    s2 = (q[..., 1:] * q[..., 1:]).sum(-1)[..., None]
    s = (s2 + _TINY) ** 0.5
    angle = 2.0 * xp.arctan2(s, q[..., :1])
    small = s2 < 1e-16
    safe = xp.where(small, xp.ones_like(s), s)
    # angle / s -> 2 / w as s -> 0 (w ~ 1)
    scale = xp.where(small, 2.0 / q[..., :1], angle / safe)
    return scale * q[..., 1:]


def angle_between(a, b):
    """Geodesic angle (rad, in [0, π]) between the rotations of ``(..., 4)`` quaternions."""
    xp = _xp(a)
    d = multiply(conjugate(a), b)
    s = ((d[..., 1:] * d[..., 1:]).sum(-1) + _TINY) ** 0.5
    return 2.0 * xp.arctan2(s, xp.abs(d[..., 0]))


def axis_angle_between(a, b, axis, head_tail: bool = True):
    """Angle (rad) between a body axis ``(3,)`` under rotations ``a`` and ``b`` ``(..., 4)``.

    For an object symmetric about ``axis`` it is the symmetry-aware rotation error: spins about
    the axis cost nothing. With ``head_tail`` the axis is also symmetric end to end (an ellipsoid,
    a capsule), so the angle is in [0, π/2].
    """
    xp = _xp(a)
    e = _constant(np.asarray(axis, dtype=float), a)
    ua, ub = rotate(a, e), rotate(b, e)
    cos = (ua * ub).sum(-1)
    sin = ((_cross(ua, ub) ** 2).sum(-1) + _TINY) ** 0.5
    if head_tail:
        cos = xp.abs(cos)
    return xp.arctan2(sin, cos)


def compose(a, b):
    """Pose product ``T^{W,A} T^{A,B}`` of ``(..., 7)`` poses (broadcast)."""
    xp = _xp(a)
    qa = a[..., :4]
    return xp.concatenate([multiply(qa, b[..., :4]), a[..., 4:] + rotate(qa, b[..., 4:])], -1)


def inverse(a):
    """``(T^{W,A})^{-1}`` of ``(..., 7)`` poses."""
    xp = _xp(a)
    qi = conjugate(a[..., :4])
    return xp.concatenate([qi, -rotate(qi, a[..., 4:])], axis=-1)


def relative(a, b):
    """``T^{A,B} = (T^{W,A})^{-1} T^{W,B}``: pose of B in A's frame."""
    xp = _xp(a)
    qi = conjugate(a[..., :4])
    return xp.concatenate([multiply(qi, b[..., :4]), rotate(qi, b[..., 4:] - a[..., 4:])], axis=-1)


def relative_one(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`relative` of two ``(7,)`` numpy poses on MuJoCo's pose functions (a batch-1 loop's
    version: a fraction of numpy's per-call cost)."""
    import mujoco

    inv_p, inv_q, out = np.empty(3), np.empty(4), np.empty(7)
    mujoco.mju_negPose(inv_p, inv_q, a[4:], a[:4])
    mujoco.mju_mulPose(out[4:], out[:4], inv_p, inv_q, b[4:], b[:4])
    return out
