"""kopt_gym.quaternion against scipy's Rotation (the reference), numpy against torch, and its
gradients where training needs them (at and around the identity)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from kopt_gym import quaternion as Q

RNG = np.random.default_rng(0)
A = Rotation.random(50, rng=1)
B = Rotation.random(50, rng=2)
QA, QB = A.as_quat(scalar_first=True), B.as_quat(scalar_first=True)
V = RNG.normal(size=(50, 3))


def same_rotation(q, r: Rotation) -> None:
    np.testing.assert_allclose(Q.canonical(q), Q.canonical(r.as_quat(scalar_first=True)),
                               atol=1e-12)  # fmt: skip


def test_products_and_rotations_match_scipy():
    same_rotation(Q.multiply(QA, QB), A * B)
    np.testing.assert_allclose(Q.rotate(QA, V), A.apply(V), atol=1e-12)
    np.testing.assert_allclose(Q.to_matrix(QA), A.as_matrix(), atol=1e-12)
    same_rotation(Q.conjugate(QA), A.inv())
    mat = A.as_matrix()
    np.testing.assert_allclose(Q.to_sixd(QA), np.concatenate([mat[:, :, 0], mat[:, :, 1]], 1),
                               atol=1e-12)  # fmt: skip
    # q and -q: the same rotation, the same 6-D representation (no jump at qw = 0)
    np.testing.assert_allclose(Q.to_sixd(-QA), Q.to_sixd(QA), atol=1e-12)


def test_rotation_vectors_match_scipy_including_tiny_angles():
    vecs = np.concatenate([V, 1e-9 * V[:5], np.zeros((1, 3))])
    same_rotation(Q.from_rotvec(vecs), Rotation.from_rotvec(vecs))
    np.testing.assert_allclose(Q.to_rotvec(QA), A.as_rotvec(), atol=1e-10)
    np.testing.assert_allclose(Q.to_rotvec(Q.from_rotvec(vecs[:50] * 0.5)), vecs[:50] * 0.5,
                               atol=1e-10)  # fmt: skip


def test_angles_match_scipy():
    np.testing.assert_allclose(Q.angle_between(QA, QB), (A.inv() * B).magnitude(), atol=1e-9)
    assert Q.angle_between(QA[0], QA[0]) < 1e-11  # the 1e-24 inside the square root: 1e-12 rad
    np.testing.assert_allclose(Q.angle_between(QA, -QA), 0, atol=1e-7)
    # a spin about the axis costs nothing; a tilt costs its angle; end to end is symmetric
    spin = Rotation.from_rotvec([0, 0, 1.3]).as_quat(scalar_first=True)
    tilt = Rotation.from_rotvec([0.4, 0, 0]).as_quat(scalar_first=True)
    flip = Rotation.from_rotvec([np.pi, 0, 0]).as_quat(scalar_first=True)
    ident = np.array([1.0, 0, 0, 0])
    got = Q.axis_angle_between(ident, np.stack([spin, tilt, flip]), (0, 0, 1))
    np.testing.assert_allclose(got, [0, 0.4, 0], atol=1e-7)
    assert Q.axis_angle_between(ident, flip, (0, 0, 1), head_tail=False) == pytest.approx(np.pi)


def test_pose_products_match_scipy():
    pa, pb = np.concatenate([QA, V], 1), np.concatenate([QB, -V], 1)

    def pose(r: Rotation, t):
        return np.concatenate([r.as_quat(scalar_first=True), t], 1)

    for ours, ref in (
        (Q.compose(pa, pb), pose(A * B, V + A.apply(-V))),
        (Q.inverse(pa), pose(A.inv(), -A.inv().apply(V))),
        (Q.relative(pa, pb), pose(A.inv() * B, A.inv().apply(-V - V))),
    ):
        np.testing.assert_allclose(ours[:, 4:], ref[:, 4:], atol=1e-12)
        np.testing.assert_allclose(Q.canonical(ours[:, :4]), Q.canonical(ref[:, :4]), atol=1e-12)


def test_matrices_to_quaternions_on_every_branch():
    """Shepperd's four branches: random rotations, half turns about each axis (w = 0, one of
    x, y, z largest) and the identity; ``w >= 0``; leading axes kept."""
    special = Rotation.from_rotvec(np.pi * np.eye(3) * np.array([[1.0], [0.999999], [1.0]]))
    for r in (Rotation.random(2000, rng=0), special, Rotation.identity(2)):
        q = Q.from_matrix(r.as_matrix())
        np.testing.assert_allclose(np.abs((q * r.as_quat(scalar_first=True)).sum(-1)), 1.0,
                                   atol=1e-12)  # fmt: skip
        assert np.all(q[:, 0] >= 0)
    assert Q.from_matrix(np.broadcast_to(np.eye(3), (2, 5, 3, 3))).shape == (2, 5, 4)
    np.testing.assert_allclose(Q.from_matrix(Q.to_matrix(QA)), Q.canonical(QA), atol=1e-12)


def test_tiny_rotation_vectors_round_trip():
    tiny = np.array([1e-9, -2e-9, 0.0])
    np.testing.assert_allclose(Q.to_rotvec(Q.from_rotvec(tiny)), tiny, atol=1e-18)
    np.testing.assert_allclose(Q.to_rotvec(-Q.from_rotvec(tiny)), tiny, atol=1e-18)


def test_torch_gives_the_numpy_values():
    for fn, args in (
        (Q.multiply, (QA, QB)),
        (Q.rotate, (QA, V)),
        (Q.to_sixd, (QA,)),
        (Q.from_rotvec, (V,)),
        (Q.to_rotvec, (QA,)),
        (Q.angle_between, (QA, QB)),
        (Q.from_matrix, (A.as_matrix(),)),
    ):
        ours = fn(*(torch.as_tensor(a) for a in args))
        assert isinstance(ours, torch.Tensor)
        np.testing.assert_allclose(ours.numpy(), fn(*args), atol=1e-12)


def test_gradients_are_finite_and_right_at_the_identity():
    def f(r):
        q = Q.from_rotvec(r)
        return Q.angle_between(q, torch.tensor([1.0, 0, 0, 0], dtype=r.dtype)) + q[..., 1:].sum(-1)

    for scale in (0.0, 1e-7, 1.0):
        r = (scale * torch.randn(6, 3, dtype=torch.float64)).requires_grad_(True)
        if scale > 0:
            assert torch.autograd.gradcheck(lambda x: Q.from_rotvec(x), (r,))
        value = f(r).sum()
        (grad,) = torch.autograd.grad(value, r)
        assert torch.isfinite(grad).all()
    # d q_xyz / d r at the identity is I / 2
    r = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    jac = torch.autograd.functional.jacobian(lambda x: Q.from_rotvec(x)[0, 1:], r)[:, 0]
    np.testing.assert_allclose(jac.numpy(), 0.5 * np.eye(3), atol=1e-12)


def test_a_row_gives_the_same_bits_alone_as_inside_a_batch():
    """A batched rollout equals the same rollouts one by one bit for bit only if every kernel
    computes a row independently of its batch (a BLAS product's edge tiles round differently:
    ``to_matrix`` of 3 rows once differed in the last bit from the same rows among 1000)."""
    q = Q.normalize(RNG.normal(size=(1000, 4)))
    p = Q.normalize(RNG.normal(size=(1000, 4)))
    v = RNG.normal(size=(1000, 3))
    poses = np.concatenate([q, v], axis=1)
    kernels = {
        "multiply": lambda s: Q.multiply(q[s], p[s]),
        "to_matrix": lambda s: Q.to_matrix(q[s]),
        "to_sixd": lambda s: Q.to_sixd(q[s]),
        "rotate": lambda s: Q.rotate(q[s], v[s]),
        "rotate one by many": lambda s: Q.rotate(q[:1], v[s]),
        "compose": lambda s: Q.compose(poses[s], poses[::-1][s]),
        "relative": lambda s: Q.relative(poses[s], poses[::-1][s]),
    }
    for name, kernel in kernels.items():
        whole = kernel(slice(None))
        for size in (1, 2, 3, 5, 17, 33):
            for start in range(0, 1000 - size, 97):
                part = slice(start, start + size)
                assert np.array_equal(kernel(part), whole[part]), (name, size, start)
