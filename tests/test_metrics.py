"""Trajectory metrics against hand-computed values (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kopt_gym import geometry
from kopt_gym.collision import CollisionChecker
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.metrics import (
    HorizonCurve,
    PenetrationStats,
    add_mm,
    adds_mm,
    error_vs_horizon,
    penetration_per_frame,
    plot_error_vs_horizon,
    pose_l1_error,
    pose_l1_per_step,
    position_error_mm,
    rotation_error_deg,
    symmetric_rotation_error_deg,
)


def _random_traj(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    n = int(np.prod(shape))
    quat = Rotation.random(n, random_state=rng).as_quat(scalar_first=True)
    return geometry.make_pose(quat, rng.uniform(-0.2, 0.2, (n, 3))).reshape(*shape, 7)


def _cylinder_points(radius=0.03, half=0.05, n_phi=72, n_z=11) -> np.ndarray:
    phi, z = np.meshgrid(np.arange(n_phi) * 2 * np.pi / n_phi, np.linspace(-half, half, n_z))
    return np.column_stack([radius * np.cos(phi.ravel()), radius * np.sin(phi.ravel()), z.ravel()])


def _sphere_cloud(n=500, radius=0.05, seed=0) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


# ----------------------------------------------------------------------------- eq. (10)


def test_pose_l1_error_two_step_hand_computed():
    s = np.sqrt(0.5)
    ref = np.array([[1.0, 0, 0, 0, 0.0, 0.0, 0.0], [s, 0, 0, s, 0.1, 0.0, 0.0]])
    pred = np.array([[1.0, 0, 0, 0, 0.01, -0.02, 0.0], [1.0, 0, 0, 0, 0.1, 0.0, 0.03]])
    # step 1: |0.01| + |0.02| = 0.03
    # step 2: |s - 1| + |s - 0| + |0.03| = 1 - s + s + 0.03 = 1.03
    np.testing.assert_allclose(pose_l1_per_step(ref, pred), [0.03, 1.03])
    assert pose_l1_error(ref, pred) == pytest.approx((0.03 + 1.03) / 2)


def test_quaternion_sign_flip_changes_nothing():
    rng = np.random.default_rng(0)
    ref, pred = _random_traj(rng, (3, 20)), _random_traj(rng, (3, 20))
    flipped = pred.copy()
    flipped[..., :4] *= np.where(rng.uniform(size=(3, 20, 1)) < 0.5, -1.0, 1.0)
    np.testing.assert_allclose(pose_l1_error(ref, flipped), pose_l1_error(ref, pred))
    np.testing.assert_allclose(pose_l1_per_step(ref, flipped), pose_l1_per_step(ref, pred))
    np.testing.assert_allclose(position_error_mm(ref, flipped), position_error_mm(ref, pred))
    np.testing.assert_allclose(rotation_error_deg(ref, flipped), rotation_error_deg(ref, pred))
    assert pose_l1_error(ref, flipped).shape == (3,)
    np.testing.assert_allclose(pose_l1_error(pred, pred), 0.0)
    neg = pred.copy()
    neg[..., :4] *= -1.0
    np.testing.assert_allclose(pose_l1_error(pred, neg), 0.0)


def test_position_and_rotation_errors():
    quat = Rotation.from_euler("z", 90, degrees=True).as_quat(scalar_first=True)
    ref = np.array([geometry.IDENTITY_POSE, geometry.IDENTITY_POSE])
    pred = np.array([geometry.make_pose(quat, [0.003, 0.004, 0.0]), geometry.IDENTITY_POSE])
    np.testing.assert_allclose(position_error_mm(ref, pred), [5.0, 0.0])
    np.testing.assert_allclose(rotation_error_deg(ref, pred), [90.0, 0.0], atol=1e-9)
    half_turn = geometry.make_pose(
        Rotation.from_euler("x", 180, degrees=True).as_quat(scalar_first=True), [0, 0, 0]
    )
    assert rotation_error_deg(geometry.IDENTITY_POSE, half_turn) == pytest.approx(180.0)


def test_broadcast_reference_against_sample_batch():
    rng = np.random.default_rng(1)
    ref, preds = _random_traj(rng, (10,)), _random_traj(rng, (4, 10))
    batched = pose_l1_error(ref, preds)
    assert batched.shape == (4,)
    np.testing.assert_allclose(batched, [pose_l1_error(ref, p) for p in preds])


@pytest.mark.parametrize(
    ("ref", "pred"),
    [
        (np.zeros((3, 6)), np.zeros((3, 6))),  # not 7-D
        (np.tile(geometry.IDENTITY_POSE, (3, 1)), np.tile(geometry.IDENTITY_POSE, (4, 1))),
        (np.full((3, 7), np.nan), np.tile(geometry.IDENTITY_POSE, (3, 1))),
        (np.zeros((3, 7)), np.tile(geometry.IDENTITY_POSE, (3, 1))),  # zero quaternion
        (geometry.IDENTITY_POSE, geometry.IDENTITY_POSE),  # no time axis
    ],
)
def test_pose_metrics_reject_bad_inputs(ref, pred):
    with pytest.raises(InvalidArgumentError):
        pose_l1_error(ref, pred)


def test_pose_l1_error_needs_a_step():
    with pytest.raises(InvalidArgumentError, match="T >= 1"):
        pose_l1_error(np.zeros((0, 7)), np.zeros((0, 7)))


# --------------------------------------------------------------------------------- ADD-S


def test_adds_identical_poses_is_zero():
    rng = np.random.default_rng(2)
    traj = _random_traj(rng, (50,))
    pts = _sphere_cloud()
    np.testing.assert_allclose(adds_mm(traj, traj, pts), 0.0, atol=1e-9)
    np.testing.assert_allclose(add_mm(traj, traj, pts), 0.0, atol=1e-9)


def test_adds_of_translation_is_bounded_by_it():
    pts = _sphere_cloud()
    ref = geometry.IDENTITY_POSE[None]
    pred = geometry.make_pose([1.0, 0, 0, 0], [0.005, 0.0, 0.0])[None]
    value = adds_mm(ref, pred, pts)[0]
    assert 0.0 < value <= 5.0
    assert add_mm(ref, pred, pts)[0] == pytest.approx(5.0)


def test_adds_of_symmetric_object_rotated_about_axis():
    pts = _cylinder_points()  # 5 degree steps around z
    quat = Rotation.from_euler("z", 45, degrees=True).as_quat(scalar_first=True)
    ref = geometry.make_pose([1.0, 0, 0, 0], [0.1, 0.2, 0.3])[None]
    pred = geometry.make_pose(quat, [0.1, 0.2, 0.3])[None]
    assert adds_mm(ref, pred, pts)[0] < 1e-6
    assert add_mm(ref, pred, pts)[0] == pytest.approx(2 * 30.0 * np.sin(np.radians(22.5)))
    # an off-grid angle: at most half the arc between neighbouring points
    quat = Rotation.from_euler("z", 37, degrees=True).as_quat(scalar_first=True)
    off = geometry.make_pose(quat, [0.1, 0.2, 0.3])[None]
    assert adds_mm(ref, off, pts)[0] < 30.0 * np.radians(2.5) + 1e-9


def test_adds_matches_brute_force_and_keeps_shape():
    rng = np.random.default_rng(3)
    ref, pred = _random_traj(rng, (2, 5)), _random_traj(rng, (2, 5))
    pts = rng.uniform(-0.05, 0.05, (40, 3))
    got = adds_mm(ref, pred, pts)
    assert got.shape == (2, 5)
    a = geometry.transform_points(ref.reshape(-1, 7), pts)  # (F, K, 3)
    b = geometry.transform_points(pred.reshape(-1, 7), pts)
    pair = np.linalg.norm(b[:, :, None, :] - a[:, None, :, :], axis=-1)  # (F, Kpred, Kref)
    np.testing.assert_allclose(got.ravel(), 1000.0 * pair.min(axis=2).mean(axis=1), rtol=1e-9)


def test_adds_rejects_bad_points():
    with pytest.raises(InvalidArgumentError):
        adds_mm(geometry.IDENTITY_POSE[None], geometry.IDENTITY_POSE[None], np.zeros((4, 2)))


# ---------------------------------------------------------------------------- horizon


def test_error_vs_horizon_ragged():
    curve = error_vs_horizon([np.array([1.0, 2.0, 3.0]), np.array([3.0]), np.array([5.0, 6.0])])
    np.testing.assert_array_equal(curve.count, [3, 2, 1])
    np.testing.assert_allclose(curve.mean, [3.0, 4.0, 3.0])
    np.testing.assert_allclose(curve.median, [3.0, 4.0, 3.0])
    np.testing.assert_allclose(curve.q25, [2.0, 3.0, 3.0])
    np.testing.assert_allclose(curve.q75, [4.0, 5.0, 3.0])
    np.testing.assert_array_equal(curve.steps, [1, 2, 3])


@pytest.mark.parametrize("bad", [[], [np.array([1.0, np.nan])], [np.zeros((2, 2))]])
def test_error_vs_horizon_rejects_bad_input(bad):
    with pytest.raises(InvalidArgumentError):
        error_vs_horizon(bad)


def test_plot_writes_png(tmp_path):
    a = error_vs_horizon([np.linspace(0, 1, 30), np.linspace(0, 2, 20)])
    b = error_vs_horizon([np.linspace(0, 0.5, 30)])
    path = tmp_path / "plots" / "horizon.png"
    out = plot_error_vs_horizon({"raw": a, "optimised": b}, path, "position error [mm]", dt=1 / 30)
    assert out == path and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in path.parent.iterdir()) == ["horizon.png"]  # no temp left
    with pytest.raises(InvalidArgumentError):
        plot_error_vs_horizon({}, path, "x")


def test_horizon_curve_is_a_value():
    curve = error_vs_horizon([np.ones(2)])
    assert isinstance(curve, HorizonCurve) and len(curve.mean) == 2


# ------------------------------------------------------------------------- penetration


def test_penetration_per_frame():
    pts = np.array([[0.0, 0.0, -0.05], [0.05, 0.0, 0.0]])  # bottom point, side point
    checker = CollisionChecker(pts, finger_radius=0.01, table_height=0.0)
    z = np.array([0.06, 0.05, 0.048, 0.045])  # bottom at +10, 0, -2, -5 mm
    poses = geometry.make_pose([1.0, 0, 0, 0], np.column_stack([0 * z, 0 * z, z]))
    fingers = np.column_stack([[0.07, 0.059, 0.057, 0.5], 0 * z, z])  # gaps 10, -1, -3, far
    stats = penetration_per_frame(checker, poses, fingers)
    np.testing.assert_allclose(stats.object_table_mm, [0.0, 0.0, 2.0, 5.0], atol=1e-6)
    np.testing.assert_allclose(stats.finger_object_mm, [0.0, 1.0, 3.0, 0.0], atol=1e-9)
    assert stats.share_penetrating(0.5) == pytest.approx(0.75)
    assert stats.share_penetrating(2.5, source="finger_object") == pytest.approx(0.25)
    assert stats.share_penetrating(1e-3, source="object_table") == pytest.approx(0.5)
    assert stats.median("object_table") == pytest.approx(1.0, abs=1e-6)
    assert stats.median("finger_object") == pytest.approx(0.5)
    with pytest.raises(InvalidArgumentError):
        stats.median("hand")
    multi = penetration_per_frame(checker, poses, fingers[:, None, :].repeat(2, axis=1))
    np.testing.assert_allclose(multi.finger_object_mm, stats.finger_object_mm)


def test_penetration_per_frame_chunks_long_trajectories():
    rng = np.random.default_rng(5)
    checker = CollisionChecker(rng.uniform(-0.05, 0.05, (50, 3)), 0.02, table_height=-0.03)
    poses = _random_traj(rng, (600,))
    fingers = rng.uniform(-0.2, 0.2, (600, 2, 3))
    stats = penetration_per_frame(checker, poses, fingers)
    res = checker.check(poses, fingers)
    np.testing.assert_allclose(stats.finger_object_mm, 1000 * res.max_finger_depth)
    np.testing.assert_allclose(stats.object_table_mm, 1000 * res.max_ground_depth)
    assert isinstance(stats, PenetrationStats)


@pytest.mark.parametrize(
    ("poses", "fingers"),
    [
        (np.zeros((3, 6)), np.zeros((3, 3))),
        (np.tile(geometry.IDENTITY_POSE, (3, 1)), np.zeros((4, 3))),
        (np.tile(geometry.IDENTITY_POSE, (3, 1)), np.full((3, 1, 3), np.nan)),
    ],
)
def test_penetration_rejects_bad_inputs(poses, fingers):
    checker = CollisionChecker(np.zeros((2, 3)), 0.01, table_height=0.0)
    with pytest.raises(InvalidArgumentError):
        penetration_per_frame(checker, poses, fingers)


def test_symmetric_rotation_error_ignores_spins_about_the_axis():
    ref = np.array([1.0, 0, 0, 0, 0.1, 0.2, 0.3])
    spin = Rotation.from_rotvec([0, 0, 2.0]) * Rotation.from_rotvec([0.3, 0, 0])
    pred = np.r_[spin.as_quat(scalar_first=True), 0.1, 0.2, 0.3]
    # the full error sees the spin; the symmetric one only the 0.3 rad tilt of the z axis
    assert rotation_error_deg(ref, pred) > 100
    assert symmetric_rotation_error_deg(ref, pred, (0, 0, 1)) == pytest.approx(np.degrees(0.3))
    flip = np.r_[Rotation.from_rotvec([np.pi, 0, 0]).as_quat(scalar_first=True), 0, 0, 0]
    assert symmetric_rotation_error_deg(ref, flip, (0, 0, 1)) == pytest.approx(0, abs=1e-6)
    assert symmetric_rotation_error_deg(ref, flip, (0, 0, 1), head_tail=False) == (
        pytest.approx(180)
    )
    # no symmetry: the full rotation error
    assert symmetric_rotation_error_deg(ref, pred, None) == pytest.approx(
        rotation_error_deg(ref, pred)
    )
    with pytest.raises(InvalidArgumentError, match="axis"):
        symmetric_rotation_error_deg(ref, pred, (0, 0, 0))
