"""The planner's interfaces: batched forward kinematics and the batched collision query."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from kopt_gym import geometry
from kopt_gym.collision import SurfacePoints
from kopt_gym.envs.handover import robot
from kopt_gym.envs.handover.arm import ArmKinematics, make_arm_checker
from kopt_gym.envs.handover.kernels import nearest_distances, point_tree
from kopt_gym.envs.handover.scene import ROBOT_PREFIX, build_scene
from kopt_gym.errors import InvalidArgumentError


@pytest.fixture(scope="module")
def scene():
    model = build_scene("can")
    return model, ArmKinematics(model, ROBOT_PREFIX)


def _random_configurations(kinematics, n, seed):
    rng = np.random.default_rng(seed)
    low, high = kinematics.joint_limits.T
    return rng.uniform(low, high, (n, 7)), rng.uniform(0, kinematics.max_opening, n)


@pytest.mark.parametrize("where", ["scene", "arm alone"])
def test_forward_kinematics_matches_mj_kinematics(scene, where):
    model, kinematics = scene
    if where == "arm alone":
        model = robot.panda_model()
        kinematics = ArmKinematics(model)
    data = mujoco.MjData(model)
    q, opening = _random_configurations(kinematics, 50, seed=1)
    fk = kinematics.forward(q, opening)
    site = model.site(kinematics.prefix + robot.TOOL_SITE).id
    for i in range(len(q)):
        data.qpos[kinematics.qpos_index] = np.r_[q[i], opening[i] / 2, opening[i] / 2]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(fk.positions[i], data.xpos[kinematics.body_ids], atol=1e-12)
        rotations = data.xmat[kinematics.body_ids].reshape(-1, 3, 3)
        np.testing.assert_allclose(fk.rotations[i], rotations, atol=1e-12)
        np.testing.assert_allclose(fk.tool[i, 4:], data.site_xpos[site], atol=1e-12)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[site])
        assert abs(quat @ fk.tool[i, :4]) == pytest.approx(1.0, abs=1e-12)  # q or -q


def test_tool_frame_limits_and_gripper_stroke(scene):
    model, kinematics = scene
    assert kinematics.max_opening == pytest.approx(0.068)  # the paper's Schunk PG 70
    assert kinematics.joint_limits.shape == (7, 2)
    assert np.all(kinematics.joint_limits[:, 0] < kinematics.joint_limits[:, 1])
    np.testing.assert_allclose(kinematics.base_pose[4:], [0, 0, 0.75])
    tool = kinematics.tool_pose(robot.HOME_QPOS)
    assert tool.shape == (7,)
    # the ready posture points the tool (z axis) down
    axis = geometry.as_rotation(tool[:4]).as_matrix()[0][:, 2]
    assert axis[2] < -0.99
    # the tool centre sits between the finger pads: equidistant from the two finger bodies
    fk = kinematics.forward(robot.HOME_QPOS, 0.05)
    left, right = fk.positions[0, 7], fk.positions[0, 8]
    assert np.linalg.norm(left - right) == pytest.approx(0.05, abs=1e-9)
    assert kinematics.within_limits(robot.HOME_QPOS[None])[0]
    with pytest.raises(InvalidArgumentError, match=r"\(B, 7\)"):
        kinematics.forward(np.zeros((3, 6)))
    with pytest.raises(InvalidArgumentError, match="prefix"):
        ArmKinematics(model, "nope/")


def test_link_spheres_cover_the_collision_geometry(scene):
    model, kinematics = scene
    checker = make_arm_checker("can")
    spheres = checker.spheres
    for index, body in enumerate(kinematics.body_ids):
        points = SurfacePoints.from_body(model, int(body), spacing=0.004, rng=0).points
        centres, radii = (
            spheres.centre[spheres.body == index],
            spheres.radius[spheres.body == index],
        )
        gap = (np.linalg.norm(points[:, None] - centres[None], axis=2) - radii).min(axis=1)
        assert gap.max() <= 0.0, kinematics.bodies[index]


def test_collision_query_is_conservative_against_mujoco_contacts(scene):
    """Every contact MuJoCo finds between the moving arm and the table, the person's hand or
    the object is flagged by the query (spheres over-approximate the links)."""
    model, kinematics = scene
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    body = model.body("object").id
    object_pose = np.concatenate([data.xquat[body], data.xpos[body]])
    checker = make_arm_checker("can")
    q, opening = _random_configurations(kinematics, 400, seed=2)
    # add configurations reaching around the object, where person and object contacts happen
    rng = np.random.default_rng(3)
    near = np.clip(robot.HOME_QPOS + rng.normal(0, 0.5, (400, 7)), *kinematics.joint_limits.T)
    q, opening = np.concatenate([q, near]), np.concatenate([opening, np.full(400, 0.068)])
    clearance = checker.check(q, object_pose, opening)
    robot_geoms = set(np.flatnonzero(np.isin(model.geom_bodyid, kinematics.body_ids)))
    groups = {
        "table": {model.geom("table").id, model.geom("floor").id},
        "person": set(np.flatnonzero(model.geom_bodyid == model.body("person_hand").id)),
        "object": set(np.flatnonzero(model.geom_bodyid == body)),
    }
    flagged = {
        "table": clearance.min_table() < 0,
        "person": clearance.min_person() < 0,
        "object": clearance.min_object() < 0,
    }
    seen = dict.fromkeys(groups, 0)
    for i in range(len(q)):
        data.qpos[kinematics.qpos_index] = np.r_[q[i], opening[i] / 2, opening[i] / 2]
        mujoco.mj_forward(model, data)
        for contact in (data.contact[j] for j in range(data.ncon)):
            a, b = int(contact.geom[0]), int(contact.geom[1])
            other = b if a in robot_geoms else a if b in robot_geoms else None
            for name, geoms in groups.items():
                if other in geoms and contact.dist < -1e-4:
                    seen[name] += 1
                    assert flagged[name][i], (name, i)
    assert seen["table"] > 20 and seen["person"] > 0 and seen["object"] > 0
    # and it is not hopelessly conservative: the ready posture is free
    free = checker.check(robot.HOME_QPOS[None], object_pose, 0.068)
    assert not free.collides(margin=0.0)[0]


def test_collision_query_follows_the_object_pose_and_uses_the_given_cloud(scene):
    _, kinematics = scene
    checker = make_arm_checker("can")
    tool = kinematics.tool_pose(robot.HOME_QPOS, 0.068)
    # the object just below the open gripper, then moved far away
    below = np.array([1.0, 0, 0, 0, *(tool[4:] - [0, 0, 0.03])])
    close = checker.check(robot.HOME_QPOS[None], below, 0.068)
    assert close.min_object()[0] < 0  # the can's top is between the fingers: the pads touch it
    assert close.min_person()[0] > 0.0
    away = below.copy()
    away[4] += 0.5
    assert np.isinf(checker.check(robot.HOME_QPOS[None], away, 0.068).min_object()[0])
    one_point = make_arm_checker("can", np.zeros((1, 3)))
    assert one_point.check(robot.HOME_QPOS[None], away, 0.068).min_object()[0] == np.inf
    batch = np.repeat(robot.HOME_QPOS[None], 3, axis=0)
    poses = np.stack([below, away, below])
    result = checker.check(batch, poses, 0.068)
    assert result.table.shape == (3, 9)
    assert result.min_object()[1] == np.inf and result.min_object()[0] == result.min_object()[2]
    assert np.isinf(checker.check(batch, poses, 0.068, self_collision=False).self_collision).all()
    # the fingers can be left out of the object check (a planner checking a grip does that)
    assert result.min_object(bodies=range(7))[0] > result.min_object()[0]
    with pytest.raises(InvalidArgumentError, match="object_pose"):
        checker.check(batch, poses[:2], 0.068)
    with pytest.raises(InvalidArgumentError, match="object points"):
        make_arm_checker("can", np.zeros((0, 3)))


def test_person_distance_agrees_with_a_float64_reference_inside_and_outside():
    """The compiled SDF of the person's hand against the primitives' textbook distances
    (segment distance minus radius; box SDF), on points from inside the palm to 20 cm away."""
    checker = make_arm_checker("can")
    grip = geometry.inverse(checker.hand_in_object)  # object frame -> grip frame
    rng = np.random.default_rng(4)
    centre = np.mean([g.a for g in checker.person], axis=0)
    in_grip = centre + rng.normal(0, 0.08, (2000, 3))
    in_object = geometry.transform_points(geometry.inverse(grip), in_grip)
    expected = np.full(len(in_grip), np.inf)
    for g in checker.person:
        a = np.asarray(g.a, dtype=float)
        if g.kind == "capsule":
            ab = np.asarray(g.b, dtype=float) - a
            t = np.clip((in_grip - a) @ ab / (ab @ ab), 0, 1)
            d = np.linalg.norm(in_grip - (a + t[:, None] * ab), axis=1) - g.size[0]
        else:
            q = np.abs(in_grip - a) - np.asarray(g.size)
            d = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        expected = np.minimum(expected, d)
    got = checker.person_distance(in_object)
    assert got.dtype == np.float64 and (expected < 0).sum() > 20
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_collision_query_reuses_a_given_forward_pass(scene):
    """``check(..., frames=kinematics.joint_frames(q))`` gives exactly the clearances of a
    check that runs its own forward pass; a kinematics of another arm is refused."""
    model, kinematics = scene
    checker = make_arm_checker("can", kinematics=kinematics)
    assert checker.kinematics is kinematics
    q, opening = _random_configurations(kinematics, 64, seed=5)
    pose = np.array([1.0, 0, 0, 0, 0.6, 0.0, 1.0])
    own = checker.check(q, pose, opening)
    shared = checker.check(q, pose, opening, frames=kinematics.joint_frames(q, opening))
    for a, b in zip(own, shared, strict=True):
        np.testing.assert_array_equal(a, b)
    other = build_scene("can")
    other.body_pos[model.body(kinematics.bodies[2]).id] += [0.0, 0.0, 0.05]
    with pytest.raises(InvalidArgumentError, match="kinematics"):
        make_arm_checker("can", kinematics=ArmKinematics(other, ROBOT_PREFIX))


@pytest.mark.parametrize("cloud", ["surface", "one point", "duplicates"])
def test_compiled_nearest_point_search_is_exact(cloud):
    """The kd-tree searched inside the compiled query gives scipy's ``cKDTree`` distances, for
    queries on, near and far from the cloud."""
    rng = np.random.default_rng(11)
    if cloud == "surface":  # a cylinder's mantle, as a scanned object
        angle, z = rng.uniform(0, 2 * np.pi, 1500), rng.uniform(0, 0.2, 1500)
        points = np.column_stack([0.04 * np.cos(angle), 0.04 * np.sin(angle), z])
    elif cloud == "one point":
        points = np.array([[0.01, -0.02, 0.03]])
    else:
        points = np.repeat(rng.normal(0, 0.05, (40, 3)), 5, axis=0)
    queries = np.concatenate(
        [
            points[:50] + rng.normal(0, 0.002, (min(50, len(points)), 3)),
            rng.normal(0, 0.1, (500, 3)),
            rng.normal(0, 2.0, (20, 3)),
        ]
    )
    expected = cKDTree(points).query(queries)[0]
    got = nearest_distances(queries, *point_tree(points))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_compiled_collision_query_matches_a_numpy_reference(scene):
    """Every clearance of the compiled query against the same spheres and scene evaluated in
    plain numpy (body frames from ``forward``, textbook box distance, ``cKDTree`` for the
    object, every kept self pair), on configurations around a grasp of the can, so the table,
    the person's hand, the object and the arm itself all come within reach."""
    _, kinematics = scene
    checker = make_arm_checker("can", kinematics=kinematics)
    tool = kinematics.tool_pose(robot.HOME_QPOS, 0.068)
    pose = np.array([1.0, 0, 0, 0, *(tool[4:] - [0, 0, 0.05])])
    rng = np.random.default_rng(12)
    low, high = kinematics.joint_limits.T
    q = np.clip(robot.HOME_QPOS + rng.normal(0, 0.5, (400, 7)), low, high)
    opening = rng.uniform(0, kinematics.max_opening, 400)
    got = checker.check(q, pose, opening)

    fk = kinematics.forward(q, opening)
    spheres = checker.spheres
    rot = fk.rotations[:, spheres.body]  # (B, S, 3, 3)
    centres = np.einsum("bsij,sj->bsi", rot, spheres.centre) + fk.positions[:, spheres.body]
    r = spheres.radius
    half = checker.table_half
    gap = np.abs(centres - checker.table_centre) - half
    table = np.linalg.norm(np.maximum(gap, 0), axis=-1) + np.minimum(gap.max(axis=-1), 0)
    table = np.minimum(table, centres[..., 2] - checker.floor_height) - r
    in_object = geometry.transform_points(geometry.inverse(pose), centres.reshape(-1, 3))
    person = checker.person_distance(in_object).reshape(centres.shape[:2]) - r
    grip = geometry.transform_points(geometry.inverse(checker.hand_in_object), in_object)
    near_person = np.linalg.norm(grip - checker._person_centre, axis=1).reshape(person.shape)
    person[near_person >= checker._person_radius + r] = np.inf
    obj = cKDTree(checker.object_points).query(in_object)[0].reshape(person.shape) - r
    near_object = np.linalg.norm(in_object - checker.object_points.mean(axis=0), axis=1)
    obj[near_object.reshape(obj.shape) >= checker._object_radius + r] = np.inf
    pair_gap = np.linalg.norm(centres[:, checker._pair_a] - centres[:, checker._pair_b], axis=-1)
    self_collision = (pair_gap - checker._pair_r).min(axis=1)

    def per_body(values):
        out = np.full((len(q), len(kinematics.bodies)), np.inf)
        for body in np.unique(spheres.body):
            out[:, body] = values[:, spheres.body == body].min(axis=1)
        return out

    for name, expected in (
        ("table", per_body(table)),
        ("person", per_body(person)),
        ("object", per_body(obj)),
        ("self_collision", self_collision),
    ):
        value = getattr(got, name)
        assert np.isfinite(value).any() and value.min() < 0.01, name  # the term is exercised
        np.testing.assert_allclose(value, expected, rtol=0, atol=1e-9, err_msg=name)
