"""The moving-object grasp planner (baselines/grasp_planner): eqs. (8)-(11), the DE IK, the PRM,
the grasp generator and a short handover."""

from __future__ import annotations

import dataclasses
import math
import os

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import kopt_gym  # noqa: F401  (registers the envs)
from baselines.grasp_planner.contact_model import (
    PADS,
    default_generator,
    scan_features,
    scripted_demonstrations,
)
from baselines.grasp_planner.hypotheses import GraspHypotheses, pose_update
from baselines.grasp_planner.ik import DifferentialEvolutionIK, IKSettings
from baselines.grasp_planner.planners import (
    LocalPlanner,
    PRMPlanner,
    densify,
    least_clearance,
    segment_free,
)
from baselines.grasp_planner.roadmap import RoadmapPlanner, edge_states
from baselines.grasp_planner.selection import HysteresisSelector, use_global_planner
from baselines.grasp_planner.task_space import task_space_error, trajectory_error
from kopt_gym import geometry
from kopt_gym.envs.handover.env import OBS_SLICES
from kopt_gym.errors import InvalidArgumentError

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


@pytest.fixture(scope="module")
def scene():
    env = gym.make("kopt_gym/Handover-v0", object="big_can", motion="track_rotate")
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    yield base, obs, info, base.arm_kinematics(), base.collision_checker()
    env.close()


# ---------------------------------------------------------------------- eqs. (8)-(11)
def test_task_space_error_matches_hand_computed_values():
    desired = np.array([1.0, 0, 0, 0, 0.5, 0.0, 1.0])
    # 3 cm off along x, rotated by 60 deg about z: q = [cos 30, 0, 0, sin 30]
    achieved = np.array([math.cos(math.pi / 6), 0, 0, math.sin(math.pi / 6), 0.53, 0.0, 1.0])
    # (1 - 0.4) * (0.03 / 0.1)^2 + 0.4 * (1 - cos 30deg) = 0.054 + 0.05359
    expected = 0.6 * 0.09 + 0.4 * (1 - math.cos(math.pi / 6))
    assert task_space_error(desired, achieved) == pytest.approx(expected, rel=1e-12)
    # metres as the unit, a = 1: rotation only; q and -q are the same rotation
    flipped = achieved.copy()
    flipped[:4] *= -1
    assert task_space_error(desired, flipped, a=1.0, length_unit=1.0) == pytest.approx(
        1 - math.cos(math.pi / 6)
    )
    assert task_space_error(desired, desired) == 0.0
    assert trajectory_error(np.array([[0.2, 0.4], [1.0, 3.0]])) == pytest.approx([0.3, 2.0])
    with pytest.raises(InvalidArgumentError, match="a must be in"):
        task_space_error(desired, achieved, a=1.5)


def test_hysteresis_does_not_switch_for_a_gain_below_delta_w():
    selector = HysteresisSelector(delta_w=2.0)
    assert selector.select(np.array([3.0, 1.0, 2.0])) == (1, False)  # first: the best
    # trajectory 0 is now 1.9 better than the current one: below delta_w, no switch
    assert selector.select(np.array([0.5, 2.4, 2.0])) == (1, False)
    # 2.1 better: switch
    assert selector.select(np.array([0.3, 2.4, 2.0])) == (0, True)
    assert selector.changes == 1
    assert selector.next_best(np.array([0.3, 2.4, 2.0])) == 2
    always = HysteresisSelector(delta_w=0.0)
    always.select(np.array([1.0, 2.0]))
    assert always.select(np.array([1.0, 0.99])) == (1, True)
    with pytest.raises(InvalidArgumentError, match="delta_w"):
        HysteresisSelector(delta_w=-1.0)


def test_planner_switch_threshold_eq_11():
    c = np.zeros(7)
    assert not use_global_planner(c, np.full(7, 0.16), 0.2)  # 7 * 0.0256 = 0.179
    assert use_global_planner(c, np.full(7, 0.17), 0.2)  # 0.202


def test_pose_update_carries_hypotheses_with_the_object():
    rng = np.random.default_rng(0)
    reference = geometry.make_pose(Rotation.random(random_state=1).as_quat(scalar_first=True),
                                   [0.5, 0.0, 1.0])  # fmt: skip
    current = geometry.make_pose(Rotation.random(random_state=2).as_quat(scalar_first=True),
                                 [0.6, 0.1, 0.9])  # fmt: skip
    local = geometry.make_pose(Rotation.random(6, random_state=3).as_quat(scalar_first=True),
                               rng.normal(0, 0.05, (6, 3))).reshape(3, 2, 7)  # fmt: skip
    hyp = GraspHypotheses(local, np.full((3, 2), 0.05), np.zeros(3), ("pinch",) * 3, reference)
    world = hyp.world(current)
    expected = geometry.compose(current, local)
    assert np.allclose(geometry.position_error(world, expected), 0, atol=1e-12)
    assert np.allclose(geometry.rotation_error(world, expected), 0, atol=1e-7)
    s = pose_update(current, reference)
    assert np.allclose(geometry.compose(s, reference)[4:], current[4:])
    assert len(hyp.first(2)) == 2


# ---------------------------------------------------------------------- IK
def test_de_ik_reaches_a_reachable_pose_and_reports_more_error_for_an_unreachable_one(scene):
    base, obs, info, kinematics, checker = scene
    current = obs["observation"][:7].astype(float)
    goal_q = current + np.array([0.3, 0.2, -0.2, 0.3, 0.2, -0.3, 0.4])
    reachable = kinematics.tool_pose(goal_q[None])[0]
    unreachable = reachable.copy()
    unreachable[4:] = [1.6, 0.0, 1.2]  # 1.6 m in front of the base: beyond the Panda's reach
    ik = DifferentialEvolutionIK(kinematics, checker, IKSettings(polish_steps=1), seed=0)
    result = None
    for _ in range(40):  # 40 anytime cycles, each resuming the last
        result = ik.solve(np.stack([reachable, unreachable]), current, info["object_pose"],
                          0.068, warm=None if result is None else result.state)  # fmt: skip
    assert geometry.position_error(result.tool[0], reachable) < 0.01
    assert geometry.rotation_error(result.tool[0], reachable) < math.radians(5)
    assert not result.collides[0]
    assert result.error[1] > 10 * result.error[0] and result.error[1] > 1.0


def test_de_ik_is_batched_and_deterministic(scene):
    base, obs, info, kinematics, checker = scene
    current = obs["observation"][:7].astype(float)
    targets = kinematics.tool_pose(current + np.random.default_rng(0).normal(0, 0.3, (6, 7)))
    a = DifferentialEvolutionIK(kinematics, checker, seed=3).solve(targets, current)
    b = DifferentialEvolutionIK(kinematics, checker, seed=3).solve(targets, current)
    assert np.array_equal(a.q, b.q) and a.q.shape == (6, 7) and a.error.shape == (6,)
    with pytest.raises(InvalidArgumentError, match="targets"):
        a_ik = DifferentialEvolutionIK(kinematics)
        a_ik.solve(np.zeros((2, 6)), current)


# ---------------------------------------------------------------------- PRM
@pytest.fixture(scope="module")
def blocked_queries(scene):
    """Start and goal configurations (each 1 cm clear of everything) whose straight segment
    hits something, in the big can's reset scene."""
    from baselines.planner_benchmark import blocked_queries

    base, obs, info, kinematics, checker = scene
    rng = np.random.default_rng(0)
    queries = blocked_queries(checker, kinematics.joint_limits, info["object_pose"], 5, rng)
    for start, goal in queries:
        assert not segment_free(checker, np.stack([start, goal]), info["object_pose"], 0.0)
        assert not checker.check(np.stack([start, goal]), info["object_pose"]).collides(0.01).any()
    return queries


def _assert_free_path(plan, start, goal, checker, pose):
    assert plan.method == "prm" and plan.path is not None
    assert np.allclose(plan.path[0], start) and np.allclose(plan.path[-1], goal)
    states = densify(plan.path, 0.005)  # four times finer than the planner's own check
    assert not checker.check(states, pose).collides(0.0).any()


@pytest.mark.parametrize("planner_name", ["roadmap", "ompl"])
def test_prm_path_is_collision_free_at_a_fine_resolution(scene, blocked_queries, planner_name):
    base, obs, info, kinematics, checker = scene
    pose = info["object_pose"]
    # a 5 mm margin: what the planner's 0.02 rad sampling guarantees is that margin at its
    # states, not zero clearance everywhere (at margin 0, 1 of 150 OMPL paths dipped 2e-7 m
    # into an obstacle between them)
    if planner_name == "ompl":
        pytest.importorskip("ompl")
        planner = PRMPlanner(checker, kinematics.joint_limits, planning_time=2.0, margin=0.005)
    else:
        planner = RoadmapPlanner(checker, kinematics.joint_limits, margin=0.005)
    # every one of several blocked queries must succeed (with OMPL's own, coarser motion
    # check about one query in 20-40 returned a path the fine re-check rejected)
    for start, goal in blocked_queries:
        _assert_free_path(planner.plan(start, goal, pose, 0.0), start, goal, checker, pose)


def test_the_roadmap_gives_the_same_path_for_the_same_seed_and_query_order(scene, blocked_queries):
    base, obs, info, kinematics, checker = scene
    pose = info["object_pose"]

    def paths(seed):
        planner = RoadmapPlanner(checker, kinematics.joint_limits, margin=0.005, seed=seed)
        return [planner.plan(a, b, pose, 0.0).path for a, b in blocked_queries]

    first, again, other = paths(3), paths(3), paths(4)
    assert all(np.array_equal(p, q) for p, q in zip(first, again, strict=True))
    # another seed samples another roadmap (the shortcut may still meet the same corners)
    assert any(p.shape != q.shape or not np.array_equal(p, q)
               for p, q in zip(first, other, strict=True))  # fmt: skip
    # a free straight segment needs no roadmap
    start, goal = blocked_queries[0]
    planner = RoadmapPlanner(checker, kinematics.joint_limits)
    plan = planner.plan(start, start + 0.01, pose, 0.0)
    assert plan.method == "direct" and planner.queries == 0


def test_the_global_planner_comparison_finds_the_roadmap_repeatable_and_free():
    from baselines.planner_benchmark import global_planner_comparison

    out = global_planner_comparison(("big_can",), queries_per_object=2, seed=1)
    assert out["queries"] == 2 and out["env_step_ms"] > 0
    row = out["roadmap"]
    assert row["solved"] == 1.0 and row["fine_free"] == 1.0 and row["repeatable"] == 1.0
    assert 0 < row["seconds_median"] <= row["seconds_max"] and row["path_rad_median"] > 0


def test_the_roadmap_edge_states_match_densify():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(-1, 1, (4, 7)), rng.uniform(-1, 1, (4, 7))
    b[2] = a[2] + 0.001  # one step: no interior state
    states, edge = edge_states(a, b, 0.05)
    for e in range(4):
        assert np.allclose(states[edge == e], densify(np.stack([a[e], b[e]]), 0.05)[1:-1])


def test_the_roadmap_refuses_bad_settings(scene):
    base, obs, info, kinematics, checker = scene
    with pytest.raises(InvalidArgumentError, match="samples_per_round"):
        RoadmapPlanner(checker, kinematics.joint_limits, samples_per_round=0)
    with pytest.raises(InvalidArgumentError, match="joint_limits"):
        RoadmapPlanner(checker, kinematics.joint_limits[:6])
    with pytest.raises(InvalidArgumentError, match="resolution"):
        RoadmapPlanner(checker, kinematics.joint_limits, resolution=0.0)
    with pytest.raises(InvalidArgumentError, match="start and goal"):
        RoadmapPlanner(checker, kinematics.joint_limits).plan(np.zeros(6), np.zeros(7),
                                                              info["object_pose"], 0.0)  # fmt: skip


def test_the_guarded_grip_step_lets_the_jaws_reach_the_object_but_not_the_persons_hand(scene):
    """The approach and the grip step towards an IK goal with the object not an obstacle
    (``touch_object``): a goal with the jaws in the object is reached, one in the person's
    hand is not (the step stops short, as far as the hand allows)."""
    base, obs, info, kinematics, checker = scene
    pose, opening = info["object_pose"], 0.04
    start = obs["observation"][:7].astype(float)
    rng = np.random.default_rng(0)
    samples = start + rng.normal(0.0, 0.4, (4000, 7))
    low, high = kinematics.joint_limits.T
    samples = np.clip(samples, low, high)
    c = checker.check(samples, pose, opening)
    others = np.minimum.reduce([c.min_table(), c.self_collision])
    assert least_clearance(checker.check(start[None], pose, opening))[0] > 0.0

    def clear_way(goal):  # the straight segment keeps clear of all but the object
        states = densify(np.stack([start, goal]), 0.02)
        return least_clearance(checker.check(states, pose, opening), True).min() > 0.005

    wanted = (c.min_object() < -0.005) & (c.min_person() > 0.01) & (others > 0.01)
    into_object = [samples[k] for k in np.flatnonzero(wanted) if clear_way(samples[k])]
    into_person = samples[(c.min_person() < -0.01) & (others > 0.01)]
    assert len(into_object) and len(into_person), (len(into_object), len(into_person))
    planner = LocalPlanner(checker, np.full(7, 10.0))  # one step reaches any goal
    nxt, blocked = planner.step(start, into_object[0], pose, opening, touch_object=True)
    assert not blocked and np.allclose(nxt, into_object[0])
    nxt, blocked = planner.step(start, into_object[0], pose, opening)  # the tracking planner
    assert not np.allclose(nxt, into_object[0])
    nxt, blocked = planner.step(start, into_person[0], pose, opening, touch_object=True)
    assert not np.allclose(nxt, into_person[0])
    path = densify(np.stack([start, nxt]), 0.02)
    assert checker.check(path, pose, opening).min_person().min() >= 0.0


# ---------------------------------------------------------------------- grasp generation
def test_hypotheses_on_a_test_object_lie_on_its_cloud_with_the_jaws_around_it(scene):
    base, obs, info, kinematics, checker = scene
    scan = info["object_scan"]
    hyp = default_generator().generate(scan_features(scan), 10)
    assert len(hyp) == 10 and hyp.local.shape == (10, 2, 7)
    assert np.all(np.diff(hyp.scores) <= 1e-12)  # ranked
    grip = hyp.local[:, -1]
    rot = geometry.as_rotation(grip[:, :4]).as_matrix()
    local = np.einsum("cji,ckj->cki", rot, scan.points[None] - grip[:, None, 4:])
    for c in range(len(hyp)):
        half = hyp.openings[c, -1] / 2
        slab = (
            (np.abs(local[c, :, 0]) < PADS.half_width)
            & (local[c, :, 2] > PADS.z_range[0])
            & (local[c, :, 2] < PADS.z_range[1])
        )
        y = local[c, slab, 1]
        assert slab.sum() >= 4  # the cloud is between the pads ...
        assert np.abs(y).max() <= half + 1e-9  # ... and within the opening
        assert y.max() > half - PADS.contact_distance and y.min() < -half + PADS.contact_distance
        # the grip centre is near the cloud (a few cm at most: a pinch sits at its rim)
        assert np.min(np.linalg.norm(scan.points - grip[c, 4:], axis=1)) < 0.04
    assert np.all(hyp.openings[:, 0] >= hyp.openings[:, -1])  # open at the approach


def test_generated_grips_are_antipodal_and_executable_grasps_keep_off_the_persons_hand():
    from baselines.grasp_planner.contact_model import GraspGenerator
    from baselines.grasp_planner.feasibility import executable_hypotheses, gripper_spheres

    env = gym.make("kopt_gym/Handover-v0", object="can", motion="random")
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    kinematics, checker = base.arm_kinematics(), base.collision_checker()
    features = scan_features(info["object_scan"])
    generator = default_generator()
    model = generator.model
    paper = GraspGenerator(model, antipodal=False).generate(features, None)
    ours = generator.generate(features, None)
    assert 0 < len(ours) < len(paper)  # the antipodal test rejects some grips

    def person_clearance(hyp, k):
        out = []
        for j in range(len(hyp)):
            spheres, radii, _ = gripper_spheres(kinematics, checker, float(hyp.openings[j, k]))
            pose = hyp.local[j, k]
            rot = geometry.as_rotation(pose[:4]).as_matrix()[0]
            out.append(np.min(checker.person_distance(spheres @ rot.T + pose[4:]) - radii))
        return np.array(out)

    first = ours.first(20)
    kept, report = executable_hypotheses(ours, 20, kinematics, checker)
    assert len(kept) == 20 and report.feasible >= 20 and report.candidates == len(ours)
    # the generator alone puts grasps on the person's fingers; the executable ones keep 2 cm
    assert (person_clearance(first, -1) < 0.02).any()
    assert (person_clearance(kept, -1) >= 0.02 - 1e-9).all()
    assert (person_clearance(kept, 0) >= 0.02 - 1e-9).all()
    with pytest.raises(InvalidArgumentError, match="n must be"):
        executable_hypotheses(ours, 0, kinematics, checker)
    env.close()


def test_ik_polish_steps_converge_where_pure_de_stalls(scene):
    base, obs, info, kinematics, _ = scene
    current = obs["observation"][:7].astype(float)
    far = current + np.array([0.8, -0.6, 0.6, 0.9, -1.0, 1.0, 1.5])  # 154 deg of tool rotation
    goal = kinematics.tool_pose(far[None])
    final = {}
    for polish in (0, 1):
        settings = IKSettings(population=4, max_generations=1, polish_steps=polish)
        ik = DifferentialEvolutionIK(kinematics, None, settings, seed=0)
        result = None
        for _ in range(25):  # 25 anytime cycles
            result = ik.solve(goal, current, warm=None if result is None else result.state)
        final[polish] = geometry.rotation_error(result.tool[0], goal[0])
    assert final[1] < math.radians(1) and final[0] > math.radians(5), np.degrees(final)


def test_a_one_sided_scan_falls_back_to_the_learned_ranking(scene):
    base, obs, info, kinematics, checker = scene
    scan = info["object_scan"]
    features = scan_features(scan)
    generator = default_generator()
    generator.generate(features, 5)
    assert not generator.antipodal_fallback
    # the points whose normals face the cameras' mean direction: one wall, no opposite face
    facing = features.normals @ np.array([1.0, 0.0, 0.0]) < -0.7
    one_sided = dataclasses.replace(features, **{
        k: getattr(features, k)[facing] for k in ("points", "normals", "tangents", "curvature")
    })  # fmt: skip
    hyp = generator.generate(one_sided, 5)
    assert generator.antipodal_fallback and len(hyp) >= 1


def test_non_antipodal_grips_follow_the_few_antipodal_ones_a_partial_scan_shows():
    """A lego toy held at this angle shows one antipodal grip in its scan: the generator ranks
    it first and the non-antipodal ones after it (each group by score) instead of dropping
    them, so the planner follows its 20 trajectories (it had 1 and timed out: seed 24's Table
    1, episode 24002), and selects a non-antipodal one only where no antipodal one is usable."""
    from baselines.grasp_planner.policy import GraspPlannerPolicy

    env = gym.make("kopt_gym/Handover-v0", object="lego_toy", motion="random", speed=0.1,
                   angular_speed=0.5)  # fmt: skip
    obs, info = env.reset(seed=24002)
    generator = default_generator()
    hyp = generator.generate(scan_features(info["object_scan"]), None)
    flags = hyp.antipodal_mask()
    assert not generator.antipodal_fallback and 1 <= flags.sum() < 20 <= len(hyp)
    assert np.all(np.diff(flags.astype(int)) <= 0)  # antipodal first
    for group in (flags, ~flags):
        assert np.all(np.diff(hyp.scores[group]) <= 0)  # each by the learned ranking
    policy = GraspPlannerPolicy(env)
    policy.reset(obs, info)
    assert len(policy.hypotheses) == 20
    np.testing.assert_array_equal(policy._antipodal, policy.hypotheses.antipodal_mask())
    policy.act(obs)
    errors, chosen = policy.last_errors, policy._antipodal
    assert np.all(errors[~chosen] >= 0.5 * policy.unreachable_penalty)
    env.close()


def test_demonstrations_only_on_training_objects():
    assert {d.kind for d in scripted_demonstrations("train_can")} == {"pinch", "power"}
    with pytest.raises(InvalidArgumentError, match="training objects"):
        scripted_demonstrations("big_can")


# ---------------------------------------------------------------------- the policy
def test_bad_input_gives_clear_errors():
    from baselines.grasp_planner.policy import GraspPlannerPolicy

    with pytest.raises(InvalidArgumentError, match="valid objects"):
        GraspPlannerPolicy({"object": "teapot"})
    env = gym.make("kopt_gym/Handover-v0", object="can")
    with pytest.raises(InvalidArgumentError, match="n_hypotheses"):
        GraspPlannerPolicy(env, n_hypotheses=0)
    with pytest.raises(InvalidArgumentError, match="delta_c"):
        GraspPlannerPolicy(env, delta_c=-0.2)
    with pytest.raises(InvalidArgumentError, match="delta_c"):
        GraspPlannerPolicy(env, delta_c=20.0)
    with pytest.raises(InvalidArgumentError, match="delta_w"):
        GraspPlannerPolicy(env, delta_w=-1.0)
    with pytest.raises(InvalidArgumentError, match="ik"):
        GraspPlannerPolicy(env, ik="newton")
    with pytest.raises(InvalidArgumentError, match="global_planner 'rrt'; valid: roadmap, ompl"):
        GraspPlannerPolicy(env, global_planner="rrt")
    with pytest.raises(InvalidArgumentError, match="grip_settle_time"):
        GraspPlannerPolicy(env, grip_settle_time=-0.1)
    with pytest.raises(InvalidArgumentError, match="regrasp_distance"):
        GraspPlannerPolicy(env, regrasp_distance=0.0)
    with pytest.raises(InvalidArgumentError, match="grip_width_tolerance"):
        GraspPlannerPolicy(env, grip_width_tolerance=-0.01)
    with pytest.raises(InvalidArgumentError, match="person_margin"):
        GraspPlannerPolicy(env, person_margin=-0.01)
    for fraction in (0.0, 1.5):
        with pytest.raises(InvalidArgumentError, match="speed_fraction"):
            GraspPlannerPolicy(env, speed_fraction=fraction)
    env.close()


def test_the_sustained_joint_speed_is_the_simulated_arms_top_speed():
    from kopt_gym.envs.handover import robot

    env = gym.make("kopt_gym/Handover-v0", object="can", motion="linear", speed=0.01)
    env.reset(seed=0)
    data = env.unwrapped.data
    sustained = robot.sustained_joint_speed(env.unwrapped.model)
    assert np.allclose(sustained, [0.87] * 4 + [1.2] * 3)
    assert np.all(sustained < robot.MAX_JOINT_SPEED)
    # joint 4 (elbow) and joint 6 driven with targets at the datasheet speed for 0.6 s: the
    # arm tops out at the sustained speed, the targets run away from it
    action = np.zeros(9, dtype=np.float32)
    action[[3, 5]] = 1.0
    action[7] = 1.0  # gripper open
    start = data.qpos[:7].copy()
    top = np.zeros(7)
    for _ in range(18):
        env.step(action)
        top = np.maximum(top, np.abs(data.qvel[:7]))
    assert top[3] == pytest.approx(sustained[3], rel=0.05)
    assert top[5] == pytest.approx(sustained[5], rel=0.05)
    lag = env.unwrapped._targets - data.qpos[:7]
    assert lag[3] > 0.5 and lag[5] > 0.5  # 18 steps x 0.0725 rad of target, the arm ~0.5 rad
    assert np.all(np.abs(data.qpos[:7] - start)[[0, 1, 2, 4, 6]] < 0.05)
    env.close()


def test_the_hold_reopens_when_the_tracked_object_keeps_moving():
    """Holding still with the jaws closed: a still object is kept; one the tracker sees move
    more than regrasp_distance (the person never let go) makes the planner open and replan."""
    from baselines.grasp_planner.policy import GraspPlannerPolicy

    env = gym.make("kopt_gym/Handover-v0", object="can")
    policy = GraspPlannerPolicy(env, regrasp_distance=0.02)
    obs, info = env.reset(seed=0)
    _reset_following_first(policy, obs, info)
    policy._enter("hold")  # as after a close whose opening settled
    cycles = int(math.ceil(policy._anchor_delay / policy.dt)) + 3
    for _ in range(cycles):
        action = policy.act(obs, info)
        assert policy.phase == "hold" and action[7] == -1.0 and action[8] == 1.0
    moved = {**obs, "desired_goal": obs["desired_goal"] + np.array([0, 0, 0, 0, 0.015, 0, 0])}
    policy.act(moved, info)
    assert policy.phase == "hold"  # 15 mm: within regrasp_distance
    moved["desired_goal"] = obs["desired_goal"] + np.array([0, 0, 0, 0, 0.03, 0, 0])
    policy.act(moved, info)
    assert policy.phase == "retreat" and policy.summary()["regrasps"] == 1
    assert policy.act(moved, info)[7] == 1.0  # the gripper opens again
    for _ in range(int(math.ceil(policy.approach_time / policy.dt)) + 1):
        policy.act(moved, info)
    assert policy.phase == "track"  # backed out along the grasp trajectory: track again
    env.close()


def _reset_following_first(policy, obs, info) -> None:
    """Reset ``policy`` and make it follow trajectory r = 0."""
    policy.reset(obs, info)
    policy.selector.select(np.arange(len(policy.hypotheses), dtype=float))


def _closed_at(policy, obs, info, opening: float) -> np.ndarray:
    """Run the close phase with the gripper reporting ``opening`` (m) until it has settled."""
    policy._enter("close")
    observation = obs["observation"].copy()
    observation[OBS_SLICES["gripper_opening"]] = opening
    closed = {**obs, "observation": observation}
    action = None
    for _ in range(int(math.ceil(policy.grip_settle_time / policy.dt)) + 2):
        action = policy.act(closed, info)
        if policy.phase != "close":
            break
    return action


def test_a_grip_that_closes_off_its_expected_width_or_never_settles_is_rejected():
    """The gripper settles at the trajectory's expected width: release and hold. Settled
    2 cm narrower (a corner caught): no release, the trajectory is marked and the arm backs out;
    2 cm wider counts only when the scan saw both jaw faces (antipodal grips); an opening still
    changing after CLOSE_TIMEOUT is rejected without a release."""
    from baselines.grasp_planner.policy import CLOSE_TIMEOUT, GraspPlannerPolicy

    env = gym.make("kopt_gym/Handover-v0", object="can")
    policy = GraspPlannerPolicy(env)
    obs, info = env.reset(seed=0)
    _reset_following_first(policy, obs, info)
    assert not policy.antipodal_fallback
    expected = float(policy.hypotheses.openings[0, -1])
    action = _closed_at(policy, obs, info, expected + 0.004)
    assert policy.phase == "hold" and action[8] == 1.0  # released
    for off in (-0.02, 0.02):
        _reset_following_first(policy, obs, info)
        action = _closed_at(policy, obs, info, expected + off)
        assert policy.phase == "retreat" and action[7] == 1.0 and action[8] == -1.0
        assert policy.rejected[0] and policy.summary()["grip_rejections"] == 1
    # a grip whose far jaw face the scan never saw (a non-antipodal one): a wider object than
    # the visible slab is no reason to reject
    _reset_following_first(policy, obs, info)
    assert policy._antipodal[0]
    policy._antipodal[0] = False
    _closed_at(policy, obs, info, expected + 0.02)
    assert policy.phase == "hold"
    # an opening that never settles (one finger pushing the object around): no release
    _reset_following_first(policy, obs, info)
    policy._enter("close")
    observation = obs["observation"].copy()
    releases = []
    for k in range(int(CLOSE_TIMEOUT / policy.dt) + 2):
        observation[OBS_SLICES["gripper_opening"]] = expected + (0.002 if k % 2 else -0.002)
        releases.append(policy.act({**obs, "observation": observation}, info)[8])
    assert policy.phase == "retreat" and max(releases) == -1.0 and policy.rejected[0]
    env.close()


@pytest.mark.slow
def test_a_short_handover_of_a_slowly_moving_can_succeeds():
    from baselines.grasp_planner.policy import GraspPlannerPolicy

    env = gym.make("kopt_gym/Handover-v0", object="can", motion="random", speed=0.03)
    policy = GraspPlannerPolicy(env, n_hypotheses=20)
    obs, info = env.reset(seed=0)
    policy.reset(obs, info)
    arm_steps, tools = [], []  # after the person let go
    commands, lags = [policy.command.copy()], []
    joints = env.unwrapped.data.qpos[:7]
    while True:
        action = policy.act(obs, info)
        commands.append(policy.command.copy())
        obs, _, terminated, truncated, info = env.step(action)
        lags.append(np.abs(policy.command - joints).max())
        # the env's joint targets are the policy's commands (the action in the env's units)
        assert np.allclose(env.unwrapped._targets, policy.command, atol=1e-6)
        if info["released"]:
            arm_steps.append(action[:7])
            tools.append(obs["achieved_goal"][4:])
        if terminated or truncated:
            break
    assert info["outcome"] == "success"
    # the commands move no faster than the arm sustains, so the arm stays on them (with the
    # datasheet's speeds, speed_fraction=None, joint 4 fell 0.75 rad behind in this episode)
    steps = np.abs(np.diff(np.asarray(commands), axis=0))
    assert np.all(steps <= policy.max_step + 1e-12)
    assert max(lags) < 0.1
    # Once the jaws hold the can the arm stops following it (it would chase the object it
    # carries): no joint step after the release, the tool only settles onto its last target.
    assert len(arm_steps) > 0 and np.all(np.asarray(arm_steps) == 0.0)
    assert np.linalg.norm(np.asarray(tools) - tools[0], axis=1).max() < 0.012
    summary = policy.summary()
    # IK runs in every tracking cycle, not while the closed gripper holds the object.
    assert 0 < summary["ik_calls"] <= summary["cycles"]
    assert summary["task_error"] is not None and summary["task_error"] >= 0
    assert summary["final_phase"] == "hold"  # it ended holding the released can
    # the track cycles (Algorithm 1 proper) are a subset, and dearer than the hold cycles
    assert 0 < summary["track_cycles"] < summary["cycles"]
    assert summary["track_cycle_ms_median"] > summary["cycle_ms_median"]
    # the global planner's calls: at least the first switch; a roadmap only for blocked ones
    assert summary["global_queries"] >= 1
    assert 0 <= summary["global_roadmap_queries"] <= summary["global_queries"]
    assert (summary["global_plan_ms_max"] is None) == (summary["global_roadmap_queries"] == 0)


def test_bench_handover_cycle_rate_takes_each_experiments_median_track_cycle():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import bench_handover

    def ep(ms):
        return {"summary": {"track_cycle_ms_median": ms}}

    groups = {"Table 1": [ep(10.0), ep(12.0), ep(None), ep(30.0)],
              "Table 2, N = 20": [ep(25.0), ep(27.0)], "empty": [ep(None)]}  # fmt: skip
    rows = bench_handover._track_cycles(groups)
    assert rows == {"Table 1": (12.0, 10.0, 30.0, 3), "Table 2, N = 20": (26.0, 25.0, 27.0, 2)}


def test_baseline_costs_skip_episodes_that_do_not_record_them():
    """The baseline table's cost columns: the median over the episodes that record the value
    (the scripted reference has no ``track`` cycle: '-', never a zero that would look fast)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import bench_handover

    def track(e):
        return (e.get("summary") or {}).get("track_cycle_ms_median")

    planner = [{"policy_ms": 9.0, "summary": {"track_cycle_ms_median": v}} for v in (20, None, 30)]
    scripted = [{"policy_ms": 2.0, "summary": {}}, {"policy_ms": 4.0}]
    assert bench_handover._median_of(planner, track) == 25.0
    assert bench_handover._median_of(scripted, track) is None
    assert bench_handover._median_of(scripted, lambda e: e.get("policy_ms")) == 3.0
    assert bench_handover._ms(None) == "-" and bench_handover._ms(238.354) == "238.4"


def test_handover_jobs_resume_from_the_cache_but_not_across_a_results_version(
    tmp_path, monkeypatch
):
    from baselines import planner_benchmark as pb

    job = ("planner", "can", "track_rotate", {}, {"n_hypotheses": 2, "permit_grasp": False},
           [0], 1.0, "t")  # fmt: skip
    first = pb.run_jobs([job], tmp_path, workers=1)
    assert len(list(tmp_path.glob("*.json"))) == 1

    def must_not_run(job):
        raise AssertionError("a cached job was run again")

    monkeypatch.setattr(pb, "run_job", must_not_run)
    assert pb.run_jobs([job], tmp_path, workers=1) == first  # resumed
    monkeypatch.setattr(pb, "RESULTS_VERSION", pb.RESULTS_VERSION + 1)
    with pytest.raises(AssertionError, match="run again"):  # older results are not reused
        pb.run_jobs([job], tmp_path, workers=1)


def test_bench_handover_runs_tables_2_3_for_the_published_algorithm_only_when_asked():
    """``tables_paper`` adds the ``paper`` variant's Tables 2-3 under their own tags; each Table
    3 takes delta_c = 0.2 from its own Table 2's N = 20 cell."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import bench_handover as bh

    tracks = ("track_translate",)
    default = bh.table_jobs(set(bh.DEFAULT_SECTIONS), tracks, [0], 4.0)
    assert {job[0] for job in default} == {"planner"} and len(default) == 3 * 6
    both = bh.table_jobs(set(bh.SECTIONS), tracks, [0], 4.0)
    paper = [job for job in both if job[0] == "paper"]
    assert len(paper) == 3 * 6 and all(job[7].startswith(("table2_paper:", "table3_paper:"))
                                       for job in paper)  # fmt: skip
    assert all(job[4]["permit_grasp"] is False for job in both)

    def result(switches, error):
        return {"episodes": [{"summary": {"switches": switches, "task_error": error}}]}

    by_tag: dict = {}
    for i, job in enumerate(both):
        variant_offset = 100 if job[0] == "paper" else 0
        by_tag.setdefault(job[7], []).append((job, result(i + variant_offset, 0.1 * i)))
    tables = bh.track_tables(by_tag)
    for suffix in ("", "_paper"):
        for obj in bh.TRACK_OBJECTS:
            table2, table3 = tables[f"table2{suffix}"][obj], tables[f"table3{suffix}"][obj]
            assert list(table2) == ["10", "20", "30"]
            assert list(table3) == ["0.2", "0.4", "0.6", "0.8"]
            assert table3["0.2"] == table2["20"]
    assert tables["table2_paper"]["big_can"]["10"]["switches"] >= 100  # not the planner's
    assert tables["table2"]["big_can"]["10"]["switches"] < 100


def test_fig6_markers_are_drawn_in_the_frame():
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    from baselines.grasp_planner.policy import GraspPlannerPolicy
    from baselines.grasp_planner.rendering import GraspPlanRender

    # 320 x 240: the current grasp (on the can's top, away from the person's hand) covers a
    # handful of pixels of the scene camera at this size, none at 160 x 120
    env = gym.make("kopt_gym/Handover-v0", object="big_can", render_mode="rgb_array",
                   width=320, height=240)  # fmt: skip
    policy = GraspPlannerPolicy(env, n_hypotheses=5)
    wrapped = GraspPlanRender(env, policy)
    obs, info = wrapped.reset(seed=0)
    policy.reset(obs, info)
    plain = wrapped.render()  # no cycle yet: no markers
    obs, *_ = wrapped.step(policy.act(obs))
    roles = [role for _, role in policy.markers()]
    assert roles.count("current") == 1 and roles.count("next") == 1 and len(roles) == 5
    frame = wrapped.render()
    red = (frame[..., 0] > 180) & (frame[..., 1] < 80) & (frame[..., 2] < 80)
    red_plain = (plain[..., 0] > 180) & (plain[..., 1] < 80) & (plain[..., 2] < 80)
    assert red.sum() > red_plain.sum()
    wrapped.close()


def test_benchmark_pairs_trials_by_object_and_seed_for_mcnemar():
    """The baseline table's exact McNemar p: only discordant (object, seed) pairs count."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import bench_handover

    def trials(outcomes):
        return [{"object": "can", "seed": i, "outcome": o} for i, o in enumerate(outcomes)]

    ours = trials(["success"] * 8)
    theirs = trials(["dropped"] * 6 + ["success"] * 2)
    assert bench_handover._mcnemar(ours, theirs) == pytest.approx(2 * 0.5**6)
    assert bench_handover._mcnemar(ours, ours) == 1.0
    # a trial of another object never pairs with ours
    assert bench_handover._mcnemar(ours, [{**t, "object": "bar"} for t in theirs]) is None


def test_table1_failures_name_the_phase_they_happened_in():
    """Table 1's failure column counts each failure with the planner's phase at the end."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import bench_handover

    def episode(outcome, phase):
        return {"outcome": outcome, "summary": {"final_phase": phase}}

    episodes = [episode("success", "hold"), episode("collided_person", "approach"),
                episode("collided_person", "close"), episode("collided_person", "approach"),
                episode("dropped", "hold"), {"outcome": "timeout", "summary": {}}]  # fmt: skip
    phases = bench_handover._failure_phases(episodes)
    assert phases == {"collided_person": {"approach": 2, "close": 1}, "dropped": {"hold": 1},
                      "timeout": {"unknown": 1}}  # fmt: skip
    fails = {"collided_person": 3, "dropped": 1, "timeout": 1}
    assert bench_handover._format_failures(fails, phases) == (
        "collided_person 3 (approach 2, close 1); dropped 1 (hold 1); timeout 1 (unknown 1)"
    )
    assert bench_handover._format_failures({}, {}) == "-"


def test_goal_lines_judge_each_goal_on_the_numbers_the_tables_print():
    """bench_handover's goals: success against 95 %, the planner strictly ahead of every
    baseline, Tables 2-3 falling on every object (ties do not fall), the cycle against 30 Hz."""
    from baselines.planner_benchmark import falls, handover_goals

    assert falls([3, 2, 2, 1]) and falls([0.5, 0.4, 0.1])
    assert not falls([1, 1, 1, 1]) and not falls([3, 4, 1]) and not falls([0.2, None, 0.1])

    def cells(values, label):
        return {str(k): {label: v} for k, v in zip(values[0], values[1], strict=True)}

    results = {
        "table1_overall": {"success_rate": 0.932, "trials": 140, "success_ci95": [0.88, 0.97]},
        "baselines": {
            "planner (same trials)": {"success_rate": 0.9, "episodes": 21, "mcnemar_p": None},
            "paper": {"success_rate": 0.0, "episodes": 21, "mcnemar_p": 1e-6},
            "scripted": {"success_rate": 0.9, "episodes": 21, "mcnemar_p": 1.0},
        },
        "table2": {"big_can": cells(([10, 20, 30], [0.3, 0.2, 0.1]), "task_error"),
                   "dishwash": cells(([10, 20, 30], [0.3, 0.25, 0.2]), "task_error")},
        "table3": {"big_can": cells(([0.2, 0.4, 0.6, 0.8], [5, 4, 4, 2]), "switches"),
                   "lego_toy": cells(([0.2, 0.4, 0.6, 0.8], [1, 1, 1, 1]), "switches")},
        "cycle_hz": 120.0,
    }  # fmt: skip
    goals = {g["goal"].split(":")[0]: g for g in handover_goals(results)}
    assert len(goals) == 5
    # Algorithm 1 as published gets its own Tables 2-3 lines where they ran
    paper = {**results, "table2_paper": {"big_can": cells(([10, 20, 30], [0.6, 0.4, 0.2]),
                                                          "task_error")},
             "table3_paper": {"big_can": cells(([0.2, 0.4, 0.6, 0.8], [3, 3, 3, 3]),
                                               "switches")}}  # fmt: skip
    lines = {g["goal"].split(":")[0]: g for g in handover_goals(paper)}
    assert len(lines) == 7
    assert lines["Table 2, Algorithm 1 as published"]["met"]
    assert not lines["Table 3, Algorithm 1 as published"]["met"]
    table1 = goals["Table 1"]
    assert not table1["met"] and "93.2 % of 140 trials" in table1["detail"]
    versus = goals["the planner's success beats every baseline's on the same trials"]
    assert not versus["met"] and versus["detail"].endswith("not beaten: scripted")
    assert goals["Table 2"]["met"] and "big_can 0.3 / 0.2 / 0.1" in goals["Table 2"]["detail"]
    assert not goals["Table 3"]["met"]
    assert goals["Table 3"]["detail"].endswith("not falling: lego_toy")
    assert goals["the planning cycle >= 30 Hz with N = 20"]["met"]
    # an experiment that did not run gives no line
    assert handover_goals({"cycle_hz": 10.0})[0]["met"] is False
    assert len(handover_goals({"cycle_hz": 10.0})) == 1
