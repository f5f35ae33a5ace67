"""Pose geometry against group axioms and an independent MuJoCo implementation (no simulation).

Quaternions q and -q are the same rotation, so poses are compared after aligning signs.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kopt_gym import geometry

SEED = 0
SHAPES = [(5,), (3, 4)]  # leading axes: (N,) and (A, B)


def random_quats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform random unit quaternions ``(*shape, 4)``, both signs of qw (normalised Gaussians)."""
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def random_poses(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random ``(*shape, 7)`` poses, positions uniform in a 2 m cube."""
    return geometry.make_pose(random_quats(rng, shape), rng.uniform(-1.0, 1.0, (*shape, 3)))


def assert_pose_close(a: np.ndarray, b: np.ndarray, atol: float = 1e-10) -> None:
    """Poses equal up to the quaternion double cover: align a's signs to b, then compare."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    np.testing.assert_allclose(geometry.align_quaternion_sign(a, b), b, atol=atol)


def _mj_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """One pose composition with MuJoCo routines (independent of scipy)."""
    quat, rotated = np.zeros(4), np.zeros(3)
    mujoco.mju_mulQuat(quat, a[:4], b[:4])
    mujoco.mju_rotVecQuat(rotated, b[4:], a[:4])
    return np.concatenate([quat, a[4:] + rotated])


def _mj_matrix(pose: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform of one pose, rotation from ``mju_quat2Mat``."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, pose[:4])
    out = np.eye(4)
    out[:3, :3] = mat.reshape(3, 3)
    out[:3, 3] = pose[4:]
    return out


# --- test helpers themselves ------------------------------------------------------------------


def test_assert_pose_close_accepts_negated_quaternion_and_rejects_other_poses():
    pose = random_poses(np.random.default_rng(SEED), (4,))
    flipped = pose.copy()
    flipped[:, :4] *= -1.0
    assert_pose_close(flipped, pose)
    moved = pose.copy()
    moved[:, 4] += 1e-3
    with pytest.raises(AssertionError):
        assert_pose_close(moved, pose)


# --- group axioms -----------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
def test_compose_with_inverse_is_identity(shape):
    a = random_poses(np.random.default_rng(SEED), shape)
    ident = np.broadcast_to(geometry.IDENTITY_POSE, a.shape)
    assert_pose_close(geometry.compose(a, geometry.inverse(a)), ident)
    assert_pose_close(geometry.compose(geometry.inverse(a), a), ident)


@pytest.mark.parametrize("shape", SHAPES)
def test_identity_is_neutral(shape):
    a = random_poses(np.random.default_rng(SEED), shape)
    assert_pose_close(geometry.compose(geometry.IDENTITY_POSE, a), a)
    assert_pose_close(geometry.compose(a, geometry.IDENTITY_POSE), a)


@pytest.mark.parametrize("shape", SHAPES)
def test_compose_is_associative(shape):
    rng = np.random.default_rng(SEED)
    a, b, c = (random_poses(rng, shape) for _ in range(3))
    left = geometry.compose(geometry.compose(a, b), c)
    right = geometry.compose(a, geometry.compose(b, c))
    assert_pose_close(left, right)


@pytest.mark.parametrize("shape", SHAPES)
def test_inverse_of_inverse(shape):
    a = random_poses(np.random.default_rng(SEED), shape)
    assert_pose_close(geometry.inverse(geometry.inverse(a)), a)


@pytest.mark.parametrize("shape", SHAPES)
def test_inverse_of_product_reverses_order(shape):
    rng = np.random.default_rng(SEED)
    a, b = random_poses(rng, shape), random_poses(rng, shape)
    assert_pose_close(
        geometry.inverse(geometry.compose(a, b)),
        geometry.compose(geometry.inverse(b), geometry.inverse(a)),
    )


# --- relative poses and pose changes ----------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
def test_relative_then_compose_recovers_target(shape):
    rng = np.random.default_rng(SEED)
    a, b = random_poses(rng, shape), random_poses(rng, shape)
    assert_pose_close(geometry.compose(a, geometry.relative(a, b)), b)


@pytest.mark.parametrize("shape", SHAPES)
def test_relative_matches_homogeneous_matrices(shape):
    rng = np.random.default_rng(SEED)
    a, b = random_poses(rng, shape), random_poses(rng, shape)
    rel = geometry.relative(a, b)
    for idx in np.ndindex(*shape):
        want = np.linalg.inv(_mj_matrix(a[idx])) @ _mj_matrix(b[idx])
        np.testing.assert_allclose(_mj_matrix(rel[idx]), want, atol=1e-10)


@pytest.mark.parametrize("shape", SHAPES)
def test_pose_change_apply_change_round_trip(shape):
    rng = np.random.default_rng(SEED)
    prev, cur = random_poses(rng, shape), random_poses(rng, shape)
    change = geometry.pose_change(prev, cur)
    assert_pose_close(geometry.apply_change(prev, change), cur)
    # and the other way: a change applied and then measured is the same change
    assert_pose_close(geometry.pose_change(prev, geometry.apply_change(prev, change)), change)


@pytest.mark.parametrize("shape", SHAPES)
def test_pose_change_invariant_to_common_world_transform(shape):
    rng = np.random.default_rng(SEED)
    prev, cur = random_poses(rng, shape), random_poses(rng, shape)
    world = random_poses(rng, ())  # (7,), one transform applied to every pose
    moved = geometry.pose_change(geometry.compose(world, prev), geometry.compose(world, cur))
    assert_pose_close(moved, geometry.pose_change(prev, cur))


def test_pose_change_is_not_invariant_to_right_multiplication():
    # Sanity check that the invariance test above can fail: a body-frame offset changes the delta.
    rng = np.random.default_rng(SEED)
    prev, cur, offset = (random_poses(rng, (6,)) for _ in range(3))
    offset = offset[0]
    moved = geometry.pose_change(geometry.compose(prev, offset), geometry.compose(cur, offset))
    base = geometry.pose_change(prev, cur)
    assert np.max(geometry.position_error(moved, base)) > 1e-3


# --- independent implementation (MuJoCo) ------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
def test_compose_matches_mujoco(shape):
    rng = np.random.default_rng(SEED)
    a, b = random_poses(rng, shape), random_poses(rng, shape)
    got = geometry.compose(a, b)
    want = np.empty_like(got)
    for idx in np.ndindex(*shape):
        want[idx] = _mj_compose(a[idx], b[idx])
    assert_pose_close(got, want)


@pytest.mark.parametrize("shape", SHAPES)
def test_compose_matches_homogeneous_matrices(shape):
    rng = np.random.default_rng(SEED)
    a, b = random_poses(rng, shape), random_poses(rng, shape)
    got = geometry.compose(a, b)
    for idx in np.ndindex(*shape):
        want = _mj_matrix(a[idx]) @ _mj_matrix(b[idx])
        np.testing.assert_allclose(_mj_matrix(got[idx]), want, atol=1e-10)


@pytest.mark.parametrize("shape", SHAPES)
def test_inverse_matches_homogeneous_matrices(shape):
    a = random_poses(np.random.default_rng(SEED), shape)
    inv = geometry.inverse(a)
    for idx in np.ndindex(*shape):
        np.testing.assert_allclose(
            _mj_matrix(inv[idx]), np.linalg.inv(_mj_matrix(a[idx])), atol=1e-10
        )


@pytest.mark.parametrize("shape", SHAPES)
def test_transform_points_matches_mujoco(shape):
    rng = np.random.default_rng(SEED)
    poses = random_poses(rng, shape)
    points = rng.uniform(-0.2, 0.2, (6, 3))  # (K, 3), body frame
    got = geometry.transform_points(poses, points)
    assert got.shape == (*shape, 6, 3)
    homog = np.concatenate([points, np.ones((6, 1))], axis=1)  # (K, 4)
    for idx in np.ndindex(*shape):
        rotated = np.zeros(3)
        for k, point in enumerate(points):
            mujoco.mju_rotVecQuat(rotated, point, poses[idx][:4])
            np.testing.assert_allclose(got[idx][k], rotated + poses[idx][4:], atol=1e-12)
        want = (homog @ _mj_matrix(poses[idx]).T)[:, :3]
        np.testing.assert_allclose(got[idx], want, atol=1e-12)


def test_transform_points_single_pose():
    rng = np.random.default_rng(SEED)
    pose = random_poses(rng, ())  # (7,)
    points = rng.uniform(-0.2, 0.2, (5, 3))
    got = geometry.transform_points(pose, points)
    assert got.shape == (5, 3)
    np.testing.assert_allclose(got, geometry.transform_points(pose[None], points)[0])


def test_transform_points_hand_case():
    # 90 deg about z maps x to y; then translate by (1, 2, 3).
    s = np.sqrt(0.5)
    pose = np.array([s, 0.0, 0.0, s, 1.0, 2.0, 3.0])
    got = geometry.transform_points(pose, [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(got, [[1.0, 3.0, 3.0], [1.0, 2.0, 4.0]], atol=1e-12)


# --- quaternion double cover ------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
def test_negated_quaternion_transforms_points_identically(shape):
    rng = np.random.default_rng(SEED)
    poses = random_poses(rng, shape)
    flipped = poses.copy()
    flipped[..., :4] *= -1.0
    points = rng.uniform(-0.2, 0.2, (4, 3))
    np.testing.assert_allclose(
        geometry.transform_points(flipped, points),
        geometry.transform_points(poses, points),
        atol=1e-12,
    )


@pytest.mark.parametrize("shape", SHAPES)
def test_rotation_error_of_negated_quaternion_is_zero(shape):
    poses = random_poses(np.random.default_rng(SEED), shape)
    flipped = poses.copy()
    flipped[..., :4] *= -1.0
    np.testing.assert_allclose(geometry.rotation_error(poses, flipped), 0.0, atol=1e-7)
    np.testing.assert_allclose(geometry.rotation_error(poses, poses), 0.0, atol=1e-7)


@pytest.mark.parametrize("shape", SHAPES)
def test_canonical_has_non_negative_qw_and_same_rotation(shape):
    rng = np.random.default_rng(SEED)
    poses = random_poses(rng, shape)
    assert np.any(poses[..., 0] < 0.0)  # the fixture exercises the flip
    canon = geometry.canonical(poses)
    assert canon.shape == poses.shape
    assert np.all(canon[..., 0] >= 0.0)
    np.testing.assert_array_equal(canon[..., 4:], poses[..., 4:])
    np.testing.assert_allclose(np.abs(canon), np.abs(poses))
    np.testing.assert_allclose(geometry.rotation_error(canon, poses), 0.0, atol=1e-7)
    points = rng.uniform(-0.2, 0.2, (3, 3))
    np.testing.assert_allclose(
        geometry.transform_points(canon, points),
        geometry.transform_points(poses, points),
        atol=1e-12,
    )
    assert_pose_close(canon, poses)


def test_canonical_does_not_modify_input():
    poses = random_poses(np.random.default_rng(SEED), (8,))
    before = poses.copy()
    geometry.canonical(poses)
    geometry.align_quaternion_sign(poses, -poses)
    np.testing.assert_array_equal(poses, before)


@pytest.mark.parametrize("shape", SHAPES)
def test_align_quaternion_sign_gives_non_negative_dots(shape):
    rng = np.random.default_rng(SEED)
    poses, ref = random_poses(rng, shape), random_poses(rng, shape)
    aligned = geometry.align_quaternion_sign(poses, ref)
    assert np.all(np.sum(aligned[..., :4] * ref[..., :4], axis=-1) >= 0.0)
    np.testing.assert_allclose(np.abs(aligned), np.abs(poses))
    np.testing.assert_allclose(geometry.rotation_error(aligned, poses), 0.0, atol=1e-7)
    # against a single (7,) reference, broadcast over the leading axes
    single = geometry.align_quaternion_sign(poses, ref[(0,) * len(shape)])
    assert single.shape == poses.shape
    assert np.all(single[..., :4] @ ref[(0,) * len(shape)][:4] >= 0.0)


# --- errors -----------------------------------------------------------------------------------


def test_rotation_error_hand_cases():
    s = np.sqrt(0.5)
    quarter_z = np.array([s, 0.0, 0.0, s, 0.0, 0.0, 0.0])
    half_x = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert geometry.rotation_error(geometry.IDENTITY_POSE, quarter_z) == pytest.approx(np.pi / 2)
    assert geometry.rotation_error(quarter_z, geometry.IDENTITY_POSE) == pytest.approx(np.pi / 2)
    assert geometry.rotation_error(geometry.IDENTITY_POSE, half_x) == pytest.approx(np.pi)
    # position does not enter the rotation error
    shifted = quarter_z + np.array([0, 0, 0, 0, 5.0, -1.0, 2.0])
    assert geometry.rotation_error(quarter_z, shifted) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("shape", SHAPES)
def test_rotation_error_symmetric_and_in_range(shape):
    rng = np.random.default_rng(SEED)
    a, b = random_poses(rng, shape), random_poses(rng, shape)
    err = geometry.rotation_error(a, b)
    assert err.shape == shape
    assert np.all((err >= 0.0) & (err <= np.pi))
    np.testing.assert_allclose(err, geometry.rotation_error(b, a), atol=1e-12)
    # independent truth: angle of the relative rotation from the MuJoCo rotation matrices
    for idx in np.ndindex(*shape):
        rel = _mj_matrix(a[idx])[:3, :3].T @ _mj_matrix(b[idx])[:3, :3]
        want = np.arccos(np.clip((np.trace(rel) - 1.0) / 2.0, -1.0, 1.0))
        assert err[idx] == pytest.approx(want, abs=1e-6)


def test_position_error_hand_case():
    a = geometry.make_pose(geometry.IDENTITY_POSE[:4], [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    b = geometry.make_pose([0.0, 1.0, 0.0, 0.0], [[3.0, 4.0, 0.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(geometry.position_error(a, b), [5.0, 0.0])
    np.testing.assert_allclose(geometry.position_error(b, a), [5.0, 0.0])


# --- broadcasting and shapes ------------------------------------------------------------------


def test_broadcast_batch_with_single_pose_matches_per_element():
    rng = np.random.default_rng(SEED)
    batch = random_poses(rng, (3, 4))  # (A, B, 7)
    single = random_poses(rng, ())  # (7,)
    right = geometry.compose(batch, single)
    left = geometry.compose(single, batch)
    rel = geometry.relative(single, batch)
    rot = geometry.rotation_error(batch, single)
    pos = geometry.position_error(batch, single)
    assert right.shape == left.shape == rel.shape == (3, 4, 7)
    assert rot.shape == pos.shape == (3, 4)
    for idx in np.ndindex(3, 4):
        assert_pose_close(right[idx], geometry.compose(batch[idx], single))
        assert_pose_close(left[idx], geometry.compose(single, batch[idx]))
        assert_pose_close(rel[idx], geometry.relative(single, batch[idx]))
        assert rot[idx] == pytest.approx(geometry.rotation_error(batch[idx], single), abs=1e-12)
        assert pos[idx] == pytest.approx(geometry.position_error(batch[idx], single))


def test_broadcast_across_leading_axes():
    rng = np.random.default_rng(SEED)
    a = random_poses(rng, (3, 1))
    b = random_poses(rng, (1, 4))
    out = geometry.compose(a, b)
    assert out.shape == (3, 4, 7)
    for i, j in np.ndindex(3, 4):
        assert_pose_close(out[i, j], _mj_compose(a[i, 0], b[0, j]))


@pytest.mark.parametrize("shape", [(), *SHAPES])
def test_shapes_preserved(shape):
    a = random_poses(np.random.default_rng(SEED), shape)
    assert geometry.compose(a, a).shape == a.shape
    assert geometry.inverse(a).shape == a.shape
    assert geometry.relative(a, a).shape == a.shape
    assert geometry.pose_change(a, a).shape == a.shape
    assert geometry.apply_change(a, a).shape == a.shape
    assert geometry.normalize(a).shape == a.shape
    assert geometry.canonical(a).shape == a.shape
    assert geometry.align_quaternion_sign(a, a).shape == a.shape
    assert np.shape(geometry.rotation_error(a, a)) == shape
    assert np.shape(geometry.position_error(a, a)) == shape


BAD = [np.ones(6), np.ones((5, 3)), np.ones((2, 3, 8))]  # unit-able quaternions: only shape is bad


@pytest.mark.parametrize("bad", BAD, ids=lambda x: str(x.shape))
@pytest.mark.parametrize(
    "fn",
    [
        geometry.inverse,
        lambda p: geometry.compose(p, p),
        lambda p: geometry.relative(p, p),
        lambda p: geometry.pose_change(p, p),
        lambda p: geometry.apply_change(p, p),
        lambda p: geometry.transform_points(p, np.zeros((2, 3))),
        lambda p: geometry.position_error(p, p),
        lambda p: geometry.rotation_error(p, p),
    ],
    ids=[
        "inverse",
        "compose",
        "relative",
        "pose_change",
        "apply_change",
        "transform_points",
        "position_error",
        "rotation_error",
    ],
)
def test_bad_pose_shape_raises(fn, bad):
    with pytest.raises(ValueError):
        fn(bad)


def test_position_error_rejects_bare_positions():
    # (N, 3) positions used to slice to nothing and return a silent zero error
    with pytest.raises(ValueError):
        geometry.position_error(np.zeros((2, 3)), np.ones((2, 3)))


@pytest.mark.filterwarnings("error")
def test_read_only_and_broadcast_inputs():
    # scipy's Cython Rotation.apply rejects read-only buffers (np.broadcast_to views, frozen arrays)
    # and warns on the overlapping views np.broadcast_arrays returns; inputs must not be mutated.
    rng = np.random.default_rng(SEED)
    batch, single = random_poses(rng, (4,)), random_poses(rng, ())
    frozen = batch.copy()
    frozen.setflags(write=False)
    view = np.broadcast_to(single, (4, 7))
    assert_pose_close(geometry.inverse(view), np.broadcast_to(geometry.inverse(single), (4, 7)))
    assert_pose_close(geometry.inverse(frozen), geometry.inverse(batch))
    assert_pose_close(geometry.compose(frozen, single), geometry.compose(batch, view))
    assert_pose_close(geometry.compose(single, frozen), geometry.compose(view, batch))
    assert_pose_close(geometry.relative(view, frozen), geometry.relative(single, batch))
    np.testing.assert_allclose(
        geometry.transform_points(view, np.eye(3)),
        np.broadcast_to(geometry.transform_points(single, np.eye(3)), (4, 3, 3)),
    )
    np.testing.assert_array_equal(frozen, batch)


def test_normalize_rescales_quaternion_only():
    rng = np.random.default_rng(SEED)
    pose = random_poses(rng, (3, 2))
    scaled = pose.copy()
    scaled[..., :4] *= rng.uniform(0.1, 10.0, (3, 2, 1))
    out = geometry.normalize(scaled)
    np.testing.assert_allclose(out, pose, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out[..., :4], axis=-1), 1.0)
    assert not np.shares_memory(out, scaled)


def test_normalize_zero_quaternion_raises():
    with pytest.raises(ValueError):
        geometry.normalize(np.array([0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0]))
    batch = random_poses(np.random.default_rng(SEED), (4,))
    batch[2, :4] = 0.0
    with pytest.raises(ValueError):
        geometry.normalize(batch)


def test_make_pose_broadcasting():
    rng = np.random.default_rng(SEED)
    quat = random_quats(rng, ())  # (4,)
    pos = rng.uniform(size=(5, 3))
    pose = geometry.make_pose(quat, pos)
    assert pose.shape == (5, 7)
    np.testing.assert_array_equal(pose[:, :4], np.broadcast_to(quat, (5, 4)))
    np.testing.assert_array_equal(pose[:, 4:], pos)

    quats = random_quats(rng, (2, 1))
    pose = geometry.make_pose(quats, rng.uniform(size=(1, 3, 3)))
    assert pose.shape == (2, 3, 7)
    np.testing.assert_array_equal(pose[:, 1, :4], quats[:, 0])

    assert geometry.make_pose(quat, np.zeros(3)).shape == (7,)
    with pytest.raises(ValueError):
        geometry.make_pose(random_quats(rng, (2,)), np.zeros((3, 3)))


def test_change_vectors_round_trip():
    rng = np.random.default_rng(0)
    vectors = np.column_stack([rng.normal(0, 0.3, (20, 3)), rng.normal(0, 0.01, (20, 3))])
    np.testing.assert_allclose(
        geometry.change_to_vector(geometry.vector_to_change(vectors)), vectors, atol=1e-12
    )


def test_fit_rigid_motion_recovers_a_known_motion_and_translates_under_three_points():
    rng = np.random.default_rng(3)
    rot = Rotation.random(4, random_state=4)
    shift = rng.normal(size=(4, 3))
    before = rng.normal(size=(4, 18, 3))
    after = np.einsum("nij,nmj->nmi", rot.as_matrix(), before) + shift[:, None]
    motion = geometry.fit_rigid_motion(before, after)
    np.testing.assert_allclose(geometry.rotation_error(motion, np.concatenate(
        [rot.as_quat(scalar_first=True), shift], axis=1)), 0.0, atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(motion[:, 4:], shift, atol=1e-12)
    # noisy points: the least-squares fit is near the truth
    noisy = geometry.fit_rigid_motion(before, after + rng.normal(0, 1e-3, after.shape))
    assert np.abs(noisy[:, 4:] - shift).max() < 3e-3
    # one or two points fix no rotation: the mean displacement
    two = geometry.fit_rigid_motion(before[:, :2], after[:, :2])
    np.testing.assert_allclose(two[:, :4], np.tile([1.0, 0, 0, 0], (4, 1)))
    np.testing.assert_allclose(two[:, 4:], (after[:, :2] - before[:, :2]).mean(axis=1))
    with pytest.raises(ValueError, match=r"\(N, M, 3\)"):
        geometry.fit_rigid_motion(before[0], after[0])


def test_scale_change_extrapolates_at_constant_velocity():
    """Twice a body-frame change turns by its rotation applied twice and moves twice its
    translation (rotation vector and translation scaled apart); once is itself; zero is none."""
    rng = np.random.default_rng(5)
    change = geometry.make_pose(random_quats(rng, ()), np.zeros(3))
    change[:4] = geometry.canonical(change)[:4]
    np.testing.assert_allclose(geometry.canonical(geometry.scale_change(change, 2.0))[:4],
                               geometry.canonical(geometry.compose(change, change))[:4],
                               atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(geometry.scale_change(change, 1.0), change, atol=1e-12)
    np.testing.assert_allclose(geometry.scale_change(change, 0.0), geometry.IDENTITY_POSE)
    moved = np.r_[change[:4], 0.01, -0.02, 0.03]
    np.testing.assert_allclose(geometry.scale_change(moved, 3.0)[4:], [0.03, -0.06, 0.09])
