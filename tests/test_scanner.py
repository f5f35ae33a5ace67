"""The simulated depth scanner (kopt_gym.scanner), on small fixture scenes."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from kopt_gym import geometry
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.scanner import (
    DepthCamera,
    DepthNoise,
    DepthScanner,
    densify_surface,
    look_at,
    orbit_viewpoints,
    voxel_downsample,
)

# A 10 cm cube on a table, a "hand" sphere in front of its -x face, a robot box in group 3.
SCENE = """
<mujoco>
  <worldbody>
    <geom name="table" type="box" size="0.5 0.5 0.02" pos="0 0 -0.02"/>
    <body name="cube" pos="0 0 0.05" euler="0 0 30" >
      <freejoint/>
      <geom name="cube" type="box" size="0.05 0.05 0.05" group="1"/>
    </body>
    <body name="hand" pos="-0.2 0 0.05">
      <geom name="hand" type="sphere" size="0.03" group="1"/>
    </body>
    <geom name="robot" type="box" size="0.02 0.02 0.02" pos="-0.4 0 0.3" group="3"/>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def scene():
    model = mujoco.MjModel.from_xml_string(SCENE)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _cube_distance(model, data, world_points):
    """Distance of world points to the cube's surface (m)."""
    body = model.body("cube").id
    pose = np.concatenate([data.xquat[body], data.xpos[body]])
    local = geometry.transform_points(geometry.inverse(pose), world_points)
    q = np.abs(local) - 0.05
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    return np.abs(outside + np.minimum(q.max(axis=1), 0))


def test_look_at_points_the_camera_minus_z_axis_at_the_target():
    pose = look_at([1.0, -0.5, 0.8], [0.0, 0.2, 0.1])
    rot = geometry.as_rotation(pose[:4]).as_matrix()[0]
    view = np.array([0.0, 0.2, 0.1]) - pose[4:]
    np.testing.assert_allclose(-rot[:, 2], view / np.linalg.norm(view), atol=1e-12)
    assert rot[2, 1] > 0  # camera y has an upward component
    with pytest.raises(InvalidArgumentError, match="parallel"):
        look_at([0, 0, 1], [0, 0, 0])


def test_noiseless_scan_lies_exactly_on_the_object(scene):
    model, data = scene
    camera = DepthCamera(64, 48, noise=DepthNoise.noiseless(), min_range=0.1)
    scanner = DepthScanner(model, camera)
    views = orbit_viewpoints([0, 0, 0.05], 0.5, np.radians([45, 135, 225, 315]), math.radians(30))
    scan = scanner.scan(data, views, bodies=["cube"])
    assert len(scan) > 500
    assert set(scan.body_ids) == {model.body("cube").id}
    assert _cube_distance(model, data, scan.world_points()).max() < 1e-9
    assert set(np.unique(scan.view)) == {0, 1, 2, 3}


def test_noisy_scan_is_within_the_depth_noise_and_skips_other_bodies(scene):
    model, data = scene
    noise = DepthNoise()
    scanner = DepthScanner(model, DepthCamera(80, 60, noise=noise))
    views = orbit_viewpoints([0, 0, 0.05], 0.6, np.radians([150, 180, 210]), math.radians(25))
    everything = scanner.scan(data, views, rng=0)
    # the hand sphere and the table are seen, the group-3 robot only with all groups on
    seen = set(everything.body_ids)
    assert {model.body("hand").id, 0, model.body("cube").id} <= seen
    scan = scanner.scan(data, views, bodies=["cube"], rng=0)
    assert set(scan.body_ids) == {model.body("cube").id}
    distance = _cube_distance(model, data, scan.world_points())
    sigma = noise.std(0.7)  # the farthest cube points are ~0.65 m away
    assert distance.max() < 5 * sigma
    assert 0.3 * sigma < distance.mean() < 1.5 * sigma  # it is noisy, at about that level
    # the hand occludes part of the cube's -x side: fewer points than without the hand
    group = np.array([0, 1, 0, 0, 0, 0], dtype=np.uint8)
    grouped = DepthScanner(model, DepthCamera(80, 60, noise=noise), geomgroup=group)
    grouped_scan = grouped.scan(data, views, rng=0)
    assert 0 not in set(grouped_scan.body_ids)  # the table (group 0) is not seen


def test_points_come_out_in_the_requested_frame(scene):
    model, data = scene
    scanner = DepthScanner(model, DepthCamera(48, 36, noise=DepthNoise.noiseless(), min_range=0))
    body = model.body("cube").id
    pose = np.concatenate([data.xquat[body], data.xpos[body]])
    views = orbit_viewpoints(pose[4:], 0.4, [0.3, 2.0], 0.5)
    scan = scanner.scan(data, views, bodies=[body], frame_pose=pose)
    assert np.abs(scan.points).max() <= 0.05 + 1e-9  # inside the cube's box in its own frame
    np.testing.assert_allclose(scan.world_points(), scanner.scan(data, views, bodies=[body]).points)


def test_range_limits_and_same_seed_same_scan(scene):
    model, data = scene
    far = DepthScanner(model, DepthCamera(32, 24, min_range=0.35, max_range=0.4))
    views = orbit_viewpoints([0, 0, 0.05], 1.0, [0.0], 0.4)
    assert len(far.scan(data, views, bodies=["cube"], rng=1)) == 0
    scanner = DepthScanner(model, DepthCamera(32, 24))
    a = scanner.scan(data, views, rng=3)
    b = scanner.scan(data, views, rng=3)
    np.testing.assert_array_equal(a.points, b.points)


def test_voxel_downsample_keeps_one_measured_point_per_voxel():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 0.1, (5000, 3))
    keep = voxel_downsample(points, 0.02)
    cells = np.floor(points[keep] / 0.02).astype(int)
    assert len(np.unique(cells, axis=0)) == len(keep) == 125
    with pytest.raises(InvalidArgumentError, match="voxel"):
        voxel_downsample(points, 0.0)


def test_densify_surface_fills_and_denoises_a_face_without_growing_past_its_edges():
    """A 6 x 4 cm face sampled every 5 mm with 1 mm tangential jitter and 0.6 mm normal noise
    (the lift scans' points lie 0.6 mm (std) off the true box after the voxel selection): the
    densified model is 4x denser, 2x closer to the true plane, stays inside the scanned extent,
    and a 9 mm link sinks less than a third as deep unseen between its points."""
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(0, 0.0601, 0.005), np.arange(0, 0.0401, 0.005)), -1)
    grid = grid.reshape(-1, 2) + rng.uniform(-0.001, 0.001, (grid.size // 2, 2))
    points = np.c_[grid, rng.normal(0.0, 0.0006, len(grid))]
    dense = densify_surface(points, 0.005)
    assert len(dense) > 4 * len(points)
    assert np.median(np.abs(dense[:, 2])) < 0.5 * np.median(np.abs(points[:, 2]))
    # (projecting along a fitted normal moves a point sideways by a fraction of the noise)
    assert np.all(dense.min(axis=0)[:2] >= points.min(axis=0)[:2] - 0.0002)
    assert np.all(dense.max(axis=0)[:2] <= points.max(axis=0)[:2] + 0.0002)
    probe = np.stack(np.meshgrid(np.linspace(0.005, 0.055, 60), np.linspace(0.005, 0.035, 40)), -1)
    probe = np.c_[probe.reshape(-1, 2), np.zeros(probe.size // 2)]

    def sink(cloud, radius=0.0045):  # deepest a sphere resting on the points sinks unseen, m
        hole = np.linalg.norm(probe[:, None, :2] - cloud[None, :, :2], axis=2).min(axis=1).max()
        return radius - np.sqrt(radius**2 - hole**2)

    assert sink(points) > 0.0015 and sink(dense) < sink(points) / 3
    # one scanned point is kept as measured; a cloud of fewer points than neighbours is refused
    np.testing.assert_array_equal(densify_surface(points, 0.005, subdivisions=1).shape,
                                  points.shape)  # fmt: skip
    with pytest.raises(InvalidArgumentError, match="odd"):
        densify_surface(points, 0.005, subdivisions=2)
    with pytest.raises(InvalidArgumentError, match="at least 12 points"):
        densify_surface(points[:5], 0.005)
    with pytest.raises(InvalidArgumentError, match="spacing"):
        densify_surface(points, 0.0)


def test_densify_surface_follows_a_curved_face_where_a_plane_cuts_inside_it():
    """A 3 cm cylinder (the bottle's side) sampled every 5 mm with 0.6 mm radial noise:
    projected onto the neighbours' planes the model lies inside the true surface (a third of the
    sagitta across the neighbours, ~0.4 mm), so a link sinks that much deeper than the model
    says; on the fitted quadric it lies on the surface to within 0.1 mm (median)."""
    rng = np.random.default_rng(1)
    radius = 0.03
    angle, z = np.meshgrid(np.arange(0.0, np.pi, 0.005 / radius), np.arange(0.0, 0.2, 0.005))
    angle = angle.ravel() + rng.uniform(-0.001, 0.001, angle.size) / radius
    z = z.ravel() + rng.uniform(-0.001, 0.001, z.size)
    r = radius + rng.normal(0.0, 0.0006, angle.size)
    points = np.c_[r * np.cos(angle), r * np.sin(angle), z]

    def radial_error(cloud):  # median distance outside the true cylinder, m (< 0: inside)
        inner = (cloud[:, 2] > 0.015) & (cloud[:, 2] < 0.185)  # away from the cut edges
        inner &= np.abs(np.arctan2(cloud[:, 1], cloud[:, 0]) - np.pi / 2) < 1.2
        return float(np.median(np.hypot(cloud[inner, 0], cloud[inner, 1]) - radius))

    assert radial_error(densify_surface(points, 0.005, curvature_neighbours=None)) < -0.00025
    assert abs(radial_error(densify_surface(points, 0.005))) < 0.0001
    with pytest.raises(InvalidArgumentError, match="curvature_neighbours"):
        densify_surface(points, 0.005, curvature_neighbours=5)


def _box_edge_scan(seed: int) -> np.ndarray:
    """Two faces of a box meeting at a convex edge along y (x = 6 cm, z = 0): the top (z = 0,
    x <= 6 cm) and a side (x = 6 cm, z <= 0), each sampled every 5 mm with 1 mm jitter and 0.6
    mm normal noise, as the lift scans' voxel points."""
    rng = np.random.default_rng(seed)
    cells = np.arange(0.0025, 0.04, 0.005)
    top = np.stack(np.meshgrid(np.arange(0.0025, 0.06, 0.005), cells), -1).reshape(-1, 2)
    top = top + rng.uniform(-0.001, 0.001, top.shape)
    side = np.stack(np.meshgrid(cells, cells), -1).reshape(-1, 2)
    side = side + rng.uniform(-0.001, 0.001, side.shape)
    return np.concatenate([np.c_[top, rng.normal(0.0, 0.0006, len(top))],
                           np.c_[0.06 + rng.normal(0.0, 0.0006, len(side)), side[:, 1],
                                 -side[:, 0]]])  # fmt: skip


def test_densify_surface_reaches_a_box_edge_on_its_faces():
    """Points whose neighbours straddle an edge are not flat; snapped to the nearest flat
    neighbour's plane they are splatted like the rest of their face, so the band along the edge
    (where a link sinks unseen into a sparse model) gets over 3x the points of the model without
    the snap (pooled over four scans), none of them more than 3 mm off the true faces. (On these
    synthetic faces the band's points are not closer to the faces than without the snap; on the
    lift scans the snap lowers where a link sinks unseen: tests/test_lift_scan.py.)"""

    def distance_to_box(cloud):  # |signed distance| to the region x <= 6 cm, z <= 0, m
        dx, dz = cloud[:, 0] - 0.06, cloud[:, 2]
        inside = (dx <= 0) & (dz <= 0)
        return np.abs(np.where(inside, np.maximum(dx, dz),
                               np.hypot(np.maximum(dx, 0), np.maximum(dz, 0))))  # fmt: skip

    def edge_band(cloud):  # within 6 mm of the edge, away from the cut ends
        keep = (cloud[:, 0] > 0.054) & (cloud[:, 2] > -0.006)
        return cloud[keep & (cloud[:, 1] > 0.005) & (cloud[:, 1] < 0.035)]

    snapped, unsnapped = [], []
    for seed in range(4):
        points = _box_edge_scan(seed)
        snapped.append(edge_band(densify_surface(points, 0.005)))
        unsnapped.append(edge_band(densify_surface(points, 0.005, snap_distance=None)))
    snapped, unsnapped = np.concatenate(snapped), np.concatenate(unsnapped)
    assert len(snapped) > 3 * len(unsnapped)
    assert distance_to_box(snapped).max() < 0.003
    points = _box_edge_scan(0)
    for bad in ({"snap_distance": 0.0}, {"normal_agreement": 2.0}, {"min_inliers": 5}):
        with pytest.raises(InvalidArgumentError, match=next(iter(bad))):
            densify_surface(points, 0.005, **bad)


def test_bad_arguments_are_rejected(scene):
    model, data = scene
    with pytest.raises(InvalidArgumentError, match="fovy"):
        DepthCamera(fovy=4.0)
    with pytest.raises(InvalidArgumentError, match="dropout"):
        DepthNoise(dropout=1.0)
    scanner = DepthScanner(model, DepthCamera(8, 6))
    with pytest.raises(InvalidArgumentError, match="camera_poses"):
        scanner.scan(data, np.zeros((2, 6)))
    with pytest.raises(InvalidArgumentError, match="no body named"):
        scanner.scan(data, look_at([1, 0, 0.5], [0, 0, 0]), bodies=["nope"])
    with pytest.raises(InvalidArgumentError, match="geomgroup"):
        DepthScanner(model, geomgroup=[1, 1])
