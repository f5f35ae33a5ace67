"""The on-the-fly object scan of MultiContactLift-v0: points on the object's surface within the
depth noise, none on the table or the fingers, in the object frame, covering what the camera
sees."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

import kopt_gym  # noqa: F401  (registers the envs)
from kopt_gym import geometry
from kopt_gym.collision import SurfacePoints
from kopt_gym.envs.lift import LIFT_OBJECTS, LiftEnv, hand
from kopt_gym.envs.lift.scene import TABLE_HEIGHT
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.scanner import DepthCamera, DepthNoise, densify_surface

ZERO = np.zeros(7, dtype=np.float32)


def _make(**kwargs) -> LiftEnv:
    return gym.make("kopt_gym/MultiContactLift-v0", **kwargs).unwrapped


def surface_distance(model: mujoco.MjModel, points: np.ndarray) -> np.ndarray:
    """Signed distance (m) of object-frame points ``(N, 3)`` to the union of the object's box and
    cylinder collision geoms (exact, independent of the scanner): < 0 inside."""
    body = model.body("object").id
    per_geom = []
    for g in np.flatnonzero((model.geom_bodyid == body) & (model.geom_contype != 0)):
        pose = np.concatenate([model.geom_quat[g], model.geom_pos[g]])
        local = geometry.transform_points(geometry.inverse(pose), points)
        size = model.geom_size[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            q = np.abs(local) - size
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            radial = np.linalg.norm(local[:, :2], axis=1) - size[0]
            q = np.stack([radial, np.abs(local[:, 2]) - size[1]], axis=1)
        else:
            raise AssertionError(f"unexpected geom type {model.geom_type[g]}")
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        per_geom.append(outside + np.minimum(q.max(axis=1), 0.0))
    return np.min(per_geom, axis=0)


@pytest.mark.parametrize("name", list(LIFT_OBJECTS))
def test_scan_points_lie_on_the_object_surface_within_the_depth_noise(name):
    env = _make(object=name)
    _, info = env.reset(seed=0)
    scan = info["object_scan"]
    assert scan is env.object_scan and len(scan) > 500
    assert (scan.body_ids == env.index.object_body).all()  # segmented: object only
    np.testing.assert_allclose(scan.frame_pose, info["object_pose"])  # object frame
    distance = surface_distance(env.model, scan.points)
    # axial noise sigma(z) at the cameras' 0.5 m (Kinect model): ~1.2 mm; the error along the
    # surface normal is at most the axial one
    sigma = env.depth_camera.noise.std(0.5)
    assert np.abs(distance).max() < 5 * sigma
    assert np.quantile(np.abs(distance), 0.99) < 3 * sigma
    assert np.abs(distance).mean() > 0.2 * sigma  # the noise is there
    # nothing on the table: every point is above the table top, within the noise
    assert scan.world_points()[:, 2].min() > TABLE_HEIGHT - 3 * sigma


def test_densified_scan_lets_a_link_sink_unseen_in_fewer_places_with_edge_points_snapped():
    """The object model the lift predictors use (the scan densified, kopt_gym.scanner): a link
    sphere placed 0.3-2.5 mm into the true surface anywhere the camera saw is more than 0.5 mm
    deeper than the model says in fewer places when points along edges are snapped onto their
    faces than when they are kept as measured, on every object, and a sixth fewer pooled (on this
    seed-10 reset: 18 / 4.4 / 9.7 % of places against 22 / 7.3 / 12.6 % for stapler / box /
    bottle)."""
    radius, rng = hand.FINGER_RADIUS, np.random.default_rng(10)
    unseen = {None: [], 0.002: []}
    for name in LIFT_OBJECTS:
        env = _make(object=name)
        env.reset(seed=10)
        scan = env.object_scan.points
        true = SurfacePoints.from_body(env.model, "object", spacing=0.002, rng=0)
        seen = cKDTree(scan).query(true.points)[0] < 0.004
        depth = rng.uniform(0.0003, 0.0025, seen.sum())
        centres = true.points[seen] + true.normals[seen] * (radius - depth)[:, None]
        true_depth = radius - surface_distance(env.model, centres)
        for snap, share in unseen.items():
            model = densify_surface(scan, 0.005, snap_distance=snap)
            model_depth = radius - cKDTree(model).query(centres)[0]
            share.append(np.mean(true_depth - model_depth > 0.0005))
    snapped, kept = np.array(unseen[0.002]), np.array(unseen[None])
    assert np.all(snapped < kept), (snapped, kept)
    assert snapped.mean() < 0.85 * kept.mean(), (snapped, kept)


def test_noiseless_scan_is_exact_and_the_partial_cloud_misses_the_bottom():
    camera = DepthCamera(noise=DepthNoise.noiseless())
    env = _make(object="box", depth_camera=camera)
    _, info = env.reset(seed=1)
    points = info["object_scan"].points
    np.testing.assert_allclose(surface_distance(env.model, points), 0.0, atol=1e-6)
    half = env.model.geom("object_body").size  # (3,) half sizes of the carton
    # both long sides, both ends and the top are seen; the bottom face (on the table) never
    for axis in range(3):
        assert (points[:, axis] > half[axis] - 1e-4).sum() > 20, axis
        if axis < 2:
            assert (points[:, axis] < -half[axis] + 1e-4).sum() > 20, axis
    assert not (points[:, 2] < -half[2] + 1e-4).any()


def test_a_scan_during_the_grasp_keeps_no_finger_points_and_same_seed_same_scan():
    env = _make(object="stapler")
    env.reset(seed=2)
    for _ in range(int(env.reference.grasp_time / env.dt) + 5):
        _, _, _, _, info = env.step(ZERO)
    assert info["link_contacts"].all()  # the fingers are on the object
    scan = env.scan_object(rng=0)
    assert (scan.body_ids == env.index.object_body).all()
    sigma = env.depth_camera.noise.std(0.5)
    assert np.abs(surface_distance(env.model, scan.points)).max() < 5 * sigma
    # no point near a finger capsule's axis (fingers occlude, they are not scanned)
    world = scan.world_points()
    for k in range(3):
        axis = geometry.transform_points(info["finger_pose"][k], info["link_spheres"][k, :, :3])
        gaps = np.linalg.norm(world[:, None] - axis[None], axis=2).min(axis=1)
        assert gaps.min() > info["link_spheres"][k, 0, 3] - 1e-3
    assert scan == env.scan_object(rng=0)
    assert scan != env.scan_object(rng=1)


def test_scan_voxel_sets_the_cloud_density_and_leaves_the_episode_unchanged():
    coarse, fine = _make(object="box"), _make(object="box", scan_voxel=0.0025)
    _, info_c = coarse.reset(seed=4)
    _, info_f = fine.reset(seed=4)
    n_coarse, n_fine = len(coarse.object_scan.points), len(fine.object_scan.points)
    assert n_fine > 1.5 * n_coarse  # the camera's ~3.5 mm pixels bound it from above
    # the scan draws from its own stream: the tracker and the reference see the same seed
    np.testing.assert_array_equal(info_c["tracked_object_pose"], info_f["tracked_object_pose"])
    np.testing.assert_array_equal(coarse.reference.wrist_poses, fine.reference.wrist_poses)
    everything = _make(object="box", scan_voxel=0.0)
    everything.reset(seed=4)
    assert len(everything.object_scan.points) > n_fine
    with pytest.raises(InvalidArgumentError, match="scan_voxel"):
        _make(object="box", scan_voxel=-0.001)
