"""Sphere-to-point collision checker against analytic cases (no simulation, tiny inline MJCF)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kopt_gym import geometry
from kopt_gym.collision import (
    CollisionChecker,
    LinkSpheres,
    SurfacePoints,
    ground_sphere_centres,
    sphere_point_depths,
    sphere_point_distances,
)
from kopt_gym.errors import InvalidArgumentError

TABLE = 0.4  # m


def _model(body_xml: str, assets: str = "") -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(
        f"<mujoco><asset>{assets}</asset><worldbody>"
        f'<body name="obj" pos="0.3 -0.2 1" euler="10 20 30"><freejoint/>{body_xml}</body>'
        "</worldbody></mujoco>"
    )


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    quat = Rotation.random(n, random_state=rng).as_quat(scalar_first=True)
    return geometry.make_pose(quat, rng.uniform(-0.1, 0.1, (n, 3)))


def _to_geom(points: np.ndarray, pos, euler_deg) -> np.ndarray:
    """Body-frame points into a geom frame given the MJCF pos/euler (xyz, degrees)."""
    rot = Rotation.from_euler("XYZ", euler_deg, degrees=True)
    return rot.inv().apply(points - np.asarray(pos))


# ---------------------------------------------------------------------------------- depths


def test_point_depth_in_sphere_is_exact():
    pose = geometry.IDENTITY_POSE[None]
    points = np.array([[0.03, 0.0, 0.0], [0.0, -0.1, 0.0], [0.0, 0.0, 0.25], [0.0, 0.0, 0.0]])
    depth = sphere_point_depths(pose, points, np.zeros((1, 3)), np.array([0.1]))
    assert depth.shape == (1, 4, 1)
    np.testing.assert_allclose(depth[0, :, 0], [0.07, 0.0, 0.0, 0.1], atol=1e-12)


def test_depths_follow_object_pose_and_per_pose_centres():
    rng = np.random.default_rng(0)
    poses = _random_poses(rng, 5)
    points = rng.uniform(-0.05, 0.05, (30, 3))
    centres = rng.uniform(-0.1, 0.1, (5, 2, 3))  # (P, S, 3)
    radii = np.array([0.04, 0.08])
    world = geometry.transform_points(poses, points)  # (P, K, 3)
    dist = np.linalg.norm(world[:, :, None, :] - centres[:, None, :, :], axis=-1)
    np.testing.assert_allclose(sphere_point_distances(poses, points, centres), dist, atol=1e-12)
    depth = sphere_point_depths(poses, points, centres, radii)
    np.testing.assert_allclose(depth, np.maximum(radii - dist, 0.0), atol=1e-12)
    assert depth.max() > 0.0  # the case is not trivially empty
    shared = sphere_point_depths(poses, points, centres[0], radii)  # (S, 3) shared
    np.testing.assert_allclose(shared[0], depth[0], atol=1e-12)


def test_ground_sphere_centres():
    pos = np.array([[0.1, 0.2, 0.5], [-1.0, 3.0, 0.45]])
    centres = ground_sphere_centres(pos, TABLE, radius=1000.0)
    assert centres.shape == (2, 1, 3)
    np.testing.assert_allclose(centres[:, 0, :2], pos[:, :2])
    np.testing.assert_allclose(centres[:, 0, 2], TABLE - 1000.0)


def test_ground_depth_is_distance_below_table_near_object():
    rng = np.random.default_rng(1)
    pose = geometry.make_pose([1.0, 0, 0, 0], [0.2, -0.3, TABLE + 0.02])
    # points within 3 cm horizontally of the object origin, from 5 mm below to 5 mm above
    points = np.column_stack([rng.uniform(-0.03, 0.03, (200, 2)), rng.uniform(-0.025, -0.015, 200)])
    checker = CollisionChecker(points, finger_radius=0.01, table_height=TABLE)
    res = checker.check(pose, np.array([5.0, 5.0, 5.0]))
    below = np.maximum(TABLE - (pose[6] + points[:, 2]), 0.0)
    assert below.max() > 0.004 and np.any(below == 0.0)
    np.testing.assert_allclose(res.ground_depth, below, atol=1e-6)  # curvature: rho^2/2R < 1e-6


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0])
def test_resting_object_then_sinking(yaw_deg):
    half = 0.05
    model = _model(f'<geom type="box" size="{half} {half} {half}"/>')
    surface = SurfacePoints.from_body(model, "obj", spacing=0.01, rng=0)
    checker = CollisionChecker(surface, finger_radius=0.01, table_height=TABLE)
    quat = Rotation.from_euler("z", yaw_deg, degrees=True).as_quat(scalar_first=True)
    far_finger = np.array([10.0, 0.0, 0.0])
    resting = geometry.make_pose(quat, [0.1, 0.2, TABLE + half + 0.001])  # 1 mm above
    res = checker.check(resting, far_finger)
    assert res.max_ground_depth == 0.0 and not res.penetrating.any()
    shifted = resting.copy()
    shifted[6] -= 0.003  # sink the resting object by 3 mm: lowest point 2 mm below the table
    assert checker.check(shifted, far_finger).max_ground_depth == pytest.approx(0.002, abs=1e-6)
    sunk = geometry.make_pose(quat, [0.1, 0.2, TABLE + half - 0.003])  # lowest point 3 mm below
    res = checker.check(sunk, far_finger)
    # the bottom face point closest to the axis is < 1 cm off it: curvature costs < 5e-8 m
    assert res.max_ground_depth == pytest.approx(0.003, abs=1e-6)
    z = surface.points[:, 2]  # body z is world z up to a shift: yaw only
    assert np.all(res.penetrating[z < -half + 0.003 - 1e-6])
    assert not np.any(res.penetrating[z > -half + 0.003 + 1e-6])


def test_finger_contact_switches_at_margin():
    points = np.array([[0.05, 0.0, 0.0], [-0.05, 0.0, 0.0], [0.0, 0.05, 0.0]])
    radius, margin = 0.01, 0.002
    checker = CollisionChecker(points, radius, table_height=-1.0, contact_margin=margin)
    pose = geometry.IDENTITY_POSE
    gaps = np.array([margin - 1e-4, margin + 1e-4, -0.001, 0.0005])  # finger surface to point
    fingers = np.stack([[0.05 + radius + g, 0.0, 0.0] for g in gaps])[:, None, :]  # (P, 1, 3)
    res = checker.check(pose, fingers)
    np.testing.assert_array_equal(res.finger_contact[:, 0], gaps < margin)
    np.testing.assert_allclose(res.max_finger_depth, np.maximum(-gaps, 0.0), atol=1e-12)
    np.testing.assert_allclose(res.finger_clearance[:, 0], gaps, atol=1e-12)
    np.testing.assert_array_equal(res.penetrating[:, 0], gaps < 0)
    assert not res.penetrating[:, 1:].any()


def test_vectorised_check_equals_per_pose_loop():
    rng = np.random.default_rng(2)
    n_poses = 12
    surface = SurfacePoints.from_point_cloud(rng.uniform(-0.04, 0.04, (80, 3)))
    checker = CollisionChecker(surface, np.array([0.02, 0.03]), table_height=-0.05)
    poses = _random_poses(rng, n_poses)
    fingers = rng.uniform(-0.08, 0.08, (n_poses, 2, 3))
    batch = checker.check(poses, fingers)
    assert batch.finger_depth.shape == (n_poses, 80, 2)
    assert batch.ground_depth.shape == (n_poses, 80)
    assert batch.finger_contact.shape == (n_poses, 2)
    assert batch.max_finger_depth.max() > 0 and batch.max_ground_depth.max() > 0
    for i in range(n_poses):
        one = checker.check(poses[i], fingers[i])
        for name, got, want in zip(one._fields, one, batch, strict=True):
            np.testing.assert_allclose(got, want[i], atol=1e-12, err_msg=name)


def test_touching_equals_the_dense_check_contact():
    """The k-d tree contact query (the KDE's switch) flags exactly what check() flags."""
    rng = np.random.default_rng(5)
    surface = SurfacePoints.from_point_cloud(rng.normal(0.0, 0.03, (500, 3)))
    radii = rng.uniform(0.003, 0.012, 9)
    checker = CollisionChecker(surface, radii, table_height=-0.05, contact_margin=0.003)
    poses = _random_poses(rng, 40)
    fingers = rng.normal(0.0, 0.06, (40, 9, 3))
    dense = checker.check(poses, fingers).finger_contact
    assert 0.05 < dense.mean() < 0.95  # both answers occur
    np.testing.assert_array_equal(checker.touching(poses, fingers), dense)
    np.testing.assert_array_equal(
        checker.touching(poses, fingers, radii / 2),
        checker.check(poses, fingers, radii / 2).finger_contact,
    )
    np.testing.assert_array_equal(checker.touching(poses[3], fingers[3]), dense[3])
    assert checker.touching(poses, np.zeros((40, 0, 3)), np.zeros(0)).shape == (40, 0)
    with pytest.raises(InvalidArgumentError, match="finger_radius"):
        checker.touching(poses, fingers, -radii)


def test_single_pose_is_squeezed_and_batch_of_one_is_not():
    checker = CollisionChecker(np.zeros((4, 3)) + [0.01, 0, 0], 0.01, table_height=0.0)
    one = checker.check(geometry.IDENTITY_POSE, np.zeros(3))
    assert one.finger_depth.shape == (4, 1) and one.ground_depth.shape == (4,)
    assert np.ndim(one.max_finger_depth) == 0 and one.finger_contact.shape == (1,)
    batch = checker.check(geometry.IDENTITY_POSE[None], np.zeros(3))
    assert batch.finger_depth.shape == (1, 4, 1) and batch.max_finger_depth.shape == (1,)
    # shared object pose, a batch of finger positions
    swept = checker.check(geometry.IDENTITY_POSE, np.zeros((6, 1, 3)))
    assert swept.finger_depth.shape == (6, 4, 1)


def test_no_fingers():
    checker = CollisionChecker(np.zeros((3, 3)), np.zeros(0), table_height=0.0)
    res = checker.check(geometry.IDENTITY_POSE[None].repeat(2, 0), np.zeros((2, 0, 3)))
    assert res.finger_depth.shape == (2, 3, 0)
    np.testing.assert_array_equal(res.max_finger_depth, 0.0)


@pytest.mark.parametrize(
    ("poses", "fingers"),
    [
        (np.zeros((2, 6)), np.zeros((2, 1, 3))),  # pose of 6 numbers
        (np.full((2, 7), np.nan), np.zeros((2, 1, 3))),  # NaN pose
        (np.zeros((2, 7)), np.zeros((2, 1, 3))),  # zero quaternion
        (np.tile(geometry.IDENTITY_POSE, (2, 1)), np.zeros((2, 1, 2))),  # 2-D finger points
        (np.tile(geometry.IDENTITY_POSE, (2, 1)), np.zeros((3, 1, 3))),  # P mismatch
        (np.tile(geometry.IDENTITY_POSE, (2, 1)), np.full((2, 1, 3), np.inf)),  # inf fingers
        (np.tile(geometry.IDENTITY_POSE, (2, 1)), np.zeros((2, 3, 3))),  # 3 fingers, 2 radii
    ],
)
def test_check_rejects_bad_inputs(poses, fingers):
    checker = CollisionChecker(np.zeros((2, 3)), np.array([0.01, 0.02]), table_height=0.0)
    with pytest.raises(InvalidArgumentError):
        checker.check(poses, fingers)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"finger_radius": -0.01},
        {"finger_radius": np.array([0.01, np.nan])},
        {"table_height": np.nan},
        {"ground_radius": 0.0},
        {"contact_margin": -1e-3},
    ],
)
def test_checker_rejects_bad_parameters(kwargs):
    args = {"finger_radius": 0.01, "table_height": 0.0, **kwargs}
    with pytest.raises(InvalidArgumentError):
        CollisionChecker(np.zeros((2, 3)), **args)


def test_depth_functions_reject_bad_inputs():
    pose = geometry.IDENTITY_POSE[None]
    with pytest.raises(InvalidArgumentError, match="radii"):
        sphere_point_depths(pose, np.zeros((2, 3)), np.zeros((1, 3)), np.array([-0.1]))
    with pytest.raises(InvalidArgumentError, match="centres"):
        sphere_point_depths(pose, np.zeros((2, 3)), np.zeros((3, 1, 3)), np.array([0.1]))
    with pytest.raises(InvalidArgumentError, match="points"):
        sphere_point_depths(pose, np.zeros((2, 4)), np.zeros((1, 3)), np.array([0.1]))


# ---------------------------------------------------------------------------- surface points


@pytest.mark.parametrize(
    "bad", [np.zeros((0, 3)), np.zeros((5, 2)), np.array([[0.0, np.nan, 0.0]]), np.zeros(3)]
)
def test_point_cloud_validation(bad):
    with pytest.raises(InvalidArgumentError):
        SurfacePoints.from_point_cloud(bad)


def test_point_cloud_normals_and_world():
    pts = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.2]])
    surface = SurfacePoints.from_point_cloud(pts, normals=[[2.0, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(surface.normals, [[1.0, 0, 0], [0, 0, 1.0]])
    assert len(surface) == 2 and not surface.points.flags.writeable
    with pytest.raises(InvalidArgumentError, match="normals"):
        SurfacePoints.from_point_cloud(pts, normals=np.zeros((3, 3)))
    poses = _random_poses(np.random.default_rng(3), 4)
    np.testing.assert_allclose(surface.world(poses), geometry.transform_points(poses, pts))
    assert surface.world(poses[0]).shape == (2, 3)


def test_box_grid_lies_on_surface_and_covers_all_faces():
    model = _model('<geom type="box" size="0.5 0.5 0.5"/>')
    surface = SurfacePoints.from_body(model, "obj", spacing=0.1, jitter=0.5, rng=0)
    pts = surface.points
    np.testing.assert_allclose(np.abs(pts).max(axis=1), 0.5, atol=1e-12)
    assert np.all(np.abs(pts) <= 0.5 + 1e-12)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            on_face = np.isclose(pts[:, axis], sign * 0.5)
            assert on_face.sum() >= 100  # 10 x 10 cells per face
            np.testing.assert_allclose(surface.normals[on_face, axis], sign)
    assert len(surface) == 600
    # jitter moved points off the regular grid, but each stays in its own cell
    assert len(np.unique(np.round(pts, 6), axis=0)) == 600


def test_cylinder_points_satisfy_surface_equation():
    pos, euler = [0.01, -0.02, 0.03], [30, 0, 45]
    model = _model(
        f'<geom type="cylinder" size="0.04 0.06" pos="{" ".join(map(str, pos))}" '
        f'euler="{" ".join(map(str, euler))}"/>'
    )
    surface = SurfacePoints.from_body(model, "obj", spacing=0.005, rng=1)
    local = _to_geom(surface.points, pos, euler)
    rho, z = np.hypot(local[:, 0], local[:, 1]), local[:, 2]
    side = np.isclose(rho, 0.04, atol=1e-9) & (np.abs(z) <= 0.06 + 1e-9)
    cap = np.isclose(np.abs(z), 0.06, atol=1e-9) & (rho <= 0.04 + 1e-9)
    assert np.all(side | cap)
    assert side.sum() > 200 and (cap & (z > 0)).sum() > 100 and (cap & (z < 0)).sum() > 100
    normals = _to_geom(surface.normals, [0, 0, 0], euler)
    assert np.all(np.einsum("ij,ij->i", normals, local) > 0)  # outward


def _inside_cylinder(p, radius, half, tol=1e-7):
    """Strictly inside by more than ``tol``."""
    return (np.hypot(p[:, 0], p[:, 1]) < radius - tol) & (np.abs(p[:, 2]) < half - tol)


def test_coaxial_cylinders_keep_only_exposed_surface():
    big, small = (0.05, 0.01), (0.02, 0.03)  # (radius, half-height): a flat disc and a peg
    model = _model(
        f'<geom type="cylinder" size="{big[0]} {big[1]}"/>'
        f'<geom type="cylinder" size="{small[0]} {small[1]}"/>'
    )
    pts = SurfacePoints.from_body(model, "obj", spacing=0.003, rng=2).points
    assert not _inside_cylinder(pts, *big).any()
    assert not _inside_cylinder(pts, *small).any()
    rho, z = np.hypot(pts[:, 0], pts[:, 1]), pts[:, 2]
    on_big_cap = np.isclose(np.abs(z), big[1])
    assert not np.any(on_big_cap & (rho < small[0] - 1e-6))  # covered by the peg
    assert np.any(on_big_cap & (rho > small[0]))  # exposed annulus kept
    peg_side = np.isclose(rho, small[0])
    assert not np.any(peg_side & (np.abs(z) < big[1] - 1e-6))  # peg side inside the disc
    assert np.any(peg_side & (np.abs(z) > big[1]))
    assert np.any(np.isclose(np.abs(z), small[1]))  # peg caps


def test_plates_joined_along_an_edge():
    # two 4 mm plates meeting at 90 degrees along the y axis edge, overlapping in a corner block
    model = _model(
        '<geom type="box" size="0.05 0.04 0.002" pos="0.05 0 0"/>'
        '<geom type="box" size="0.002 0.04 0.05" pos="0 0 0.05"/>'
    )
    pts = SurfacePoints.from_body(model, "obj", spacing=0.004, rng=3).points
    for centre, half in (([0.05, 0, 0], [0.05, 0.04, 0.002]), ([0, 0, 0.05], [0.002, 0.04, 0.05])):
        strictly_inside = np.all(np.abs(pts - centre) < np.asarray(half) - 1e-7, axis=1)
        assert not strictly_inside.any()
    # faces are still covered: the outer face of each plate and the inner corner faces
    assert np.any(np.isclose(pts[:, 2], -0.002)) and np.any(np.isclose(pts[:, 0], -0.002))
    assert np.any(np.isclose(pts[:, 2], 0.002) & (pts[:, 0] > 0.002))


def test_glued_faces_are_dropped_coplanar_faces_kept():
    model = _model(
        '<geom type="box" size="0.02 0.02 0.02" pos="0 0 0"/>'
        '<geom type="box" size="0.02 0.02 0.02" pos="0 0 0.04"/>'  # stacked: z = 0.02 glued
        '<geom type="box" size="0.02 0.02 0.02" pos="0.04 0 0"/>'  # side by side: top coplanar
    )
    pts = SurfacePoints.from_body(model, "obj", spacing=0.005, rng=4).points
    glued = np.isclose(pts[:, 2], 0.02) & (np.abs(pts[:, 0]) < 0.02 - 1e-6)
    assert not glued.any()
    top_of_right = np.isclose(pts[:, 2], 0.02) & (pts[:, 0] > 0.02 + 1e-6)
    assert top_of_right.sum() >= 60  # 8 x 8 cells, minus none
    assert not np.any(np.isclose(pts[:, 0], 0.02) & (np.abs(pts[:, 2]) < 0.02 - 1e-6))


@pytest.mark.parametrize(
    ("geom", "residual"),
    [
        ('<geom type="sphere" size="0.03"/>', lambda p: np.linalg.norm(p, axis=1) - 0.03),
        (
            '<geom type="ellipsoid" size="0.02 0.03 0.05"/>',
            lambda p: np.sum((p / [0.02, 0.03, 0.05]) ** 2, axis=1) - 1.0,
        ),
        (
            '<geom type="capsule" size="0.015 0.04"/>',
            lambda p: (
                np.linalg.norm(
                    p - np.column_stack([0 * p[:, :2], np.clip(p[:, 2], -0.04, 0.04)]), axis=1
                )
                - 0.015
            ),
        ),
    ],
)
def test_curved_primitives_on_surface_with_outward_normals(geom, residual):
    surface = SurfacePoints.from_body(_model(geom), "obj", spacing=0.004, rng=5)
    assert len(surface) > 100
    np.testing.assert_allclose(residual(surface.points), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(surface.normals, axis=1), 1.0)
    assert np.all(np.einsum("ij,ij->i", surface.normals, surface.points) > 0)
    # every octant is covered
    octant = (surface.points > 0) @ [1, 2, 4]
    assert len(np.unique(octant)) == 8


def test_sphere_points_are_roughly_uniform():
    surface = SurfacePoints.from_body(_model('<geom type="sphere" size="0.05"/>'), 1, rng=6)
    area_per_point = 4 * np.pi * 0.05**2 / len(surface)
    assert area_per_point == pytest.approx(0.005**2, rel=0.15)
    z = surface.points[:, 2]
    # Archimedes: equal z bands have equal area, so equal counts
    counts, _ = np.histogram(z, bins=5, range=(-0.05, 0.05))
    assert counts.min() > 0.85 * counts.max()


def test_mesh_geom_samples_faces_in_body_frame():
    half = 0.03
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    assets = f'<mesh name="cube" vertex="{" ".join(map(str, corners.ravel()))}"/>'
    pos = [0.02, 0.0, -0.01]
    model = _model(f'<geom type="mesh" mesh="cube" pos="{" ".join(map(str, pos))}"/>', assets)
    surface = SurfacePoints.from_body(model, "obj", spacing=0.003, rng=7)
    local = surface.points - pos
    np.testing.assert_allclose(np.abs(local).max(axis=1), half, atol=1e-6)
    assert len(surface) == pytest.approx(6 * (2 * half) ** 2 / 0.003**2, rel=0.01)
    np.testing.assert_allclose(np.abs(surface.normals).max(axis=1), 1.0, atol=1e-6)
    assert np.all(np.einsum("ij,ij->i", surface.normals, local) > 0)


def test_mesh_counts_as_convex_hull_for_interior_points():
    half = 0.03
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    assets = f'<mesh name="cube" vertex="{" ".join(map(str, corners.ravel()))}"/>'
    model = _model('<geom type="mesh" mesh="cube"/><geom type="sphere" size="0.02"/>', assets)
    pts = SurfacePoints.from_body(model, "obj", spacing=0.003, rng=8).points
    np.testing.assert_allclose(np.abs(pts).max(axis=1), half, atol=1e-6)  # sphere is hidden


def test_same_seed_same_points():
    model = _model('<geom type="cylinder" size="0.03 0.05"/><geom type="sphere" size="0.04"/>')
    a = SurfacePoints.from_body(model, "obj", rng=11).points
    b = SurfacePoints.from_body(model, "obj", rng=np.random.default_rng(11)).points
    c = SurfacePoints.from_body(model, "obj", rng=12).points
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)
    grid_a = SurfacePoints.from_body(model, "obj", jitter=0.0, rng=1).points
    grid_b = SurfacePoints.from_body(model, "obj", jitter=0.0, rng=2).points
    np.testing.assert_array_equal(grid_a, grid_b)


def test_geom_selection():
    model = _model(
        '<geom type="box" size="0.02 0.02 0.02" group="3" contype="0" conaffinity="0"/>'
        '<geom type="sphere" size="0.01" pos="0.1 0 0"/>'
    )
    collision = SurfacePoints.from_body(model, "obj", rng=0).points
    np.testing.assert_allclose(np.linalg.norm(collision - [0.1, 0, 0], axis=1), 0.01, atol=1e-9)
    visual = SurfacePoints.from_body(model, "obj", rng=0, geom_group=3).points
    np.testing.assert_allclose(np.abs(visual).max(axis=1), 0.02, atol=1e-12)


def test_from_body_rejects_bad_arguments():
    model = _model('<geom type="sphere" size="0.01" contype="0" conaffinity="0"/>')
    with pytest.raises(InvalidArgumentError, match="no geoms"):
        SurfacePoints.from_body(model, "obj")
    with pytest.raises(InvalidArgumentError, match="no body named"):
        SurfacePoints.from_body(model, "missing")
    with pytest.raises(InvalidArgumentError, match="body must be"):
        SurfacePoints.from_body(model, 7)
    with pytest.raises(InvalidArgumentError, match="spacing"):
        SurfacePoints.from_body(model, "obj", spacing=0.0, geom_group=0)
    with pytest.raises(InvalidArgumentError, match="jitter"):
        SurfacePoints.from_body(model, "obj", jitter=-1.0, geom_group=0)
    with pytest.raises(InvalidArgumentError, match="rng"):
        SurfacePoints.from_body(model, "obj", rng="seed", geom_group=0)


# ------------------------------------------------------------------------------ link spheres


def test_link_sphere_centres_follow_the_link_poses():
    rng = np.random.default_rng(7)
    spheres = np.zeros((3, 2, 4))
    spheres[:, 0] = np.column_stack([rng.normal(0, 0.02, (3, 3)), [0.01, 0.008, 0.009]])
    spheres[1, 1] = [0.0, 0.0, 0.03, 0.007]  # links 0 and 2: one sphere and one padding row
    links = LinkSpheres(spheres)
    assert links.n_links == 3 and links.n_spheres == 4
    np.testing.assert_array_equal(links.link_of_sphere, [0, 1, 1, 2])
    poses = _random_poses(rng, 15).reshape(5, 3, 7)  # (P, K, 7)
    centres = links.centres(poses)
    assert centres.shape == (5, 4, 3)
    for p in range(5):
        for m, k in enumerate(links.link_of_sphere):
            rot = Rotation.from_quat(poses[p, k, :4], scalar_first=True)
            expected = rot.apply(np.array(links.offsets[m])) + poses[p, k, 4:]
            np.testing.assert_allclose(centres[p, m], expected, atol=1e-12)
    np.testing.assert_array_equal(links.per_link([[True, False, False, False]]), [[1, 0, 0]])
    np.testing.assert_array_equal(links.per_link([False, False, True, True]), [0, 1, 1])


def test_padding_spheres_never_collide_and_check_links_equals_check():
    # a point 1 mm from link 0's origin, which holds only a padding sphere besides a far one
    checker = CollisionChecker(np.array([[0.001, 0.0, 0.0]]), 0.01, TABLE)
    links = LinkSpheres([[[0.0, 0.0, 0.05, 0.01], [0.0, 0.0, 0.0, 0.0]]])
    identity = np.array([1.0, 0, 0, 0, 0, 0, 0])
    far = checker.check_links(np.r_[1.0, 0, 0, 0, 0, 0, 1.0], identity[None], links)
    assert not far.finger_contact.any() and far.max_finger_depth == 0.0
    one = LinkSpheres.single(0.01, n_links=2)
    link_poses = np.array([[1.0, 0, 0, 0, 0.0, 0.0, 1.005], [1.0, 0, 0, 0, 0.5, 0, 1.0]])
    obj = np.array([1.0, 0, 0, 0, 0.0, 0, 1.0])
    a = checker.check_links(obj, link_poses, one)
    b = checker.check(obj, link_poses[:, 4:])
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.finger_contact.tolist() == [True, False]


@pytest.mark.parametrize(
    "spheres, match",
    [
        (np.zeros((2, 4)), r"\(K, S, 4\)"),
        (np.zeros((1, 0, 4)), r"\(K, S, 4\)"),
        ([[[0, 0, 0, -0.01]]], ">= 0"),
        ([[[0, 0, 0, 0.01]], [[0, 0, 0, 0.0]]], r"links \[1\] have no sphere"),
        ([[[0, 0, np.nan, 0.01]]], "NaN"),
    ],
)
def test_bad_link_spheres_raise(spheres, match):
    with pytest.raises(InvalidArgumentError, match=match):
        LinkSpheres(np.asarray(spheres, dtype=float))


def test_link_poses_of_the_wrong_shape_raise():
    links = LinkSpheres.single(0.01, n_links=3)
    with pytest.raises(InvalidArgumentError, match=r"\(\.\.\., 3, 7\)"):
        links.centres(np.zeros((2, 7)))
