"""Kinematic optimiser, eq. (9): cost terms on tiny point sets, corrections on the push objects."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import kopt_gym  # noqa: F401  (registers the envs)
from baselines import RandomPushPolicy
from kopt_gym import geometry
from kopt_gym.collision import CollisionChecker
from kopt_gym.envs.push.collection import record_push
from kopt_gym.envs.push.env import PUSH_OBJECTS, TABLE_HEIGHT, make_push_checker
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.metrics import penetration_per_frame
from predictors import kinematic
from predictors.kinematic import (
    PENETRATION_TERMS,
    KinematicConfig,
    KinematicOptimizer,
)

FAR = np.array([[0.5, 0.5, 0.9]])  # a finger far from everything, world m


@pytest.fixture(scope="module")
def checkers() -> dict[str, CollisionChecker]:
    return {name: make_push_checker(name) for name in PUSH_OBJECTS}


def _resting(name: str, yaw: float = 0.0, xy=(0.0, 0.0)) -> np.ndarray:
    """Pose of a push object resting on the table (its rest height), yawed by ``yaw`` rad."""
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    pos = np.array([xy[0], xy[1], TABLE_HEIGHT + PUSH_OBJECTS[name].rest_height])
    return geometry.make_pose(quat, pos)


def _depths(checker, pose, fingers) -> tuple[float, float]:
    res = checker.check(pose, fingers)
    return float(res.max_finger_depth), float(res.max_ground_depth)


# ------------------------------------------------------------------ cost terms, no simulator


def _one_point_checker() -> CollisionChecker:
    return CollisionChecker(np.zeros((1, 3)), finger_radius=0.01, table_height=TABLE_HEIGHT)


@pytest.mark.parametrize("penetration", PENETRATION_TERMS)
def test_penetration_term_of_one_point_matches_its_formula(penetration):
    cfg = KinematicConfig(penetration=penetration, use_height=False)
    opt = KinematicOptimizer(_one_point_checker(), cfg)
    c1, r, scale = cfg.c_penetration, 0.01, cfg.depth_scale
    # Point 4 mm from the finger centre (6 mm deep), object well above the table.
    pose = np.array([1.0, 0, 0, 0, 0.0, 0.0, TABLE_HEIGHT + 0.2])
    finger = pose[4:] + [0.004, 0.0, 0.0]
    value = opt.cost(pose, finger[None], geometry.IDENTITY_POSE)
    expected = {
        "paper": c1 * math.exp(-0.004 / (2 * r)),
        "depth": c1 * 0.006 / scale,
        "depth_squared": c1 * (0.006 / scale) ** 2,
    }[penetration]
    assert value == pytest.approx(expected, rel=1e-9)
    # Point 2 mm below the table, finger far: the ground sphere of radius R = 1000 m.
    sunk = np.array([1.0, 0, 0, 0, 0.0, 0.0, TABLE_HEIGHT - 0.002])
    value = opt.cost(sunk, FAR, geometry.IDENTITY_POSE)
    radius = 1000.0
    expected = {
        "paper": c1 * math.exp(-(radius - 0.002) / (2 * radius)),  # ~ c1 e^-1/2, a count
        "depth": c1 * 0.002 / scale,
        "depth_squared": c1 * (0.002 / scale) ** 2,
    }[penetration]
    assert value == pytest.approx(expected, rel=1e-9)


def test_stay_close_height_and_direction_terms():
    cfg = KinematicConfig()
    opt = KinematicOptimizer(_one_point_checker(), cfg)
    pose = np.array([1.0, 0, 0, 0, 0.0, 0.0, TABLE_HEIGHT + 0.2])
    move = np.array([1.0, 0, 0, 0, 0.003, 0.0, -0.002])  # no penetration anywhere
    pred = np.array([1.0, 0, 0, 0, 0.001, 0.0, 0.0])
    stay = cfg.c_position * (math.log1p(0.003) + math.log1p(0.002))
    height = cfg.c_height * (0.2 - 0.002)
    direction = cfg.c_direction_position * (0.002 + 0.002)
    assert opt.cost(pose, FAR, move) == pytest.approx(stay + height)
    assert opt.cost(pose, FAR, move, pred) == pytest.approx(stay + height + direction)
    no_height = KinematicOptimizer(_one_point_checker(), KinematicConfig(use_height=False))
    assert no_height.cost(pose, FAR, move) == pytest.approx(stay)


def _flap_scene(checker, n_fingers: int = 1):
    """A yawed polyflap sunk 4 mm, one finger 5 mm into the outside of its flap (and a second
    one 3 mm into the far edge of its base)."""
    pose = _resting("polyflap", yaw=0.4)
    pose[6] -= 0.004
    rot = geometry.as_rotation(pose[:4]).as_matrix()[0]
    body = np.array([[-0.055, 0.0, 0.0], [0.057, 0.0, -0.048]])[:n_fingers]
    return pose, body @ rot.T + pose[4:]


@pytest.mark.parametrize("penetration", PENETRATION_TERMS)
@pytest.mark.parametrize("n_fingers", [1, 2])
def test_preselected_points_give_the_same_cost_in_the_whole_box(checkers, penetration, n_fingers):
    surface = checkers["polyflap"].surface
    radii = [0.01, 0.012][:n_fingers]
    checker = CollisionChecker(surface, finger_radius=radii, table_height=TABLE_HEIGHT)
    opt = KinematicOptimizer(checker, KinematicConfig(penetration=penetration))
    pose, fingers = _flap_scene(checker, n_fingers)
    res = checker.check(pose, fingers)
    assert res.max_finger_depth > 0.002 and res.max_ground_depth > 0.003
    rng = np.random.default_rng(1)
    x = rng.uniform(opt.lower, opt.upper, size=(200, 7))
    x[:4] = opt.lower  # box corners: the largest rotation and translation
    x[4:8] = opt.upper
    fast = opt.cost(pose, fingers, x)
    full = opt.cost(pose, fingers, x, preselect=False)
    np.testing.assert_allclose(fast, full, rtol=1e-12, atol=1e-9)
    assert opt.correct(pose, fingers).cost_before == pytest.approx(
        opt.cost(pose, fingers, geometry.IDENTITY_POSE, preselect=False)
    )


def test_cost_matches_the_collision_checker(checkers):
    # The depth form with unit weights and no other terms is the summed penetration depth.
    checker = checkers["polyflap"]
    cfg = KinematicConfig(
        c_penetration=1.0,
        depth_scale=1.0,
        c_position=0.0,
        c_quaternion=0.0,
        use_height=False,
    )
    opt = KinematicOptimizer(checker, cfg)
    pose, fingers = _flap_scene(checker)
    rng = np.random.default_rng(2)
    x = geometry.normalize(rng.uniform(opt.lower, opt.upper, size=(50, 7)))
    res = checker.check(geometry.compose(pose, x), fingers)
    expected = res.finger_depth.sum(axis=(1, 2)) + res.ground_depth.sum(axis=1)
    # The ground sphere to second order is off the checker's exact one by rho^2 h / 2R^2 per
    # point (h the depth): a relative error of the summed depth below 1e-8.
    np.testing.assert_allclose(opt.cost(pose, fingers, x), expected, rtol=1e-8, atol=1e-12)


def test_shrunk_box_keeps_every_correction_that_beats_the_seed(checkers):
    # _trust_box bounds |t|_1 of any correction cheaper than the best seed; check the bound with
    # the exact cost on random corrections around the optimum, with and without T^pred.
    checker = checkers["polyflap"]
    opt = KinematicOptimizer(checker, rng=0)
    pose, fingers = _flap_scene(checker)
    unit = opt._pose(pose)
    scene = opt._scene(unit, fingers)
    rng = np.random.default_rng(3)
    for pred in (None, np.array([1.0, 0.01, 0, 0, 0.003, -0.002, 0.001])):
        pred_unit = None if pred is None else opt._predicted(pred)
        seeds = kinematic._normalise_quaternions(opt._candidates(unit, fingers, scene))
        threshold = float(opt.cost(pose, fingers, seeds, pred, preselect=False).min()) + 2.0
        optimum = opt.correct(pose, fingers, pred).correction
        scale = rng.uniform(0, 1, (4000, 1)) * [0, 0.003, 0.003, 0.003, 0.004, 0.004, 0.004]
        x = geometry.normalize(np.clip(optimum + rng.normal(size=(4000, 7)) * scale, -1, 1))
        cheaper = opt.cost(pose, fingers, x, pred, preselect=False) <= threshold
        lower, upper, bound = opt._trust_box(unit, scene, pred_unit, threshold)
        assert cheaper.sum() > 50
        assert np.all(np.abs(x[cheaper, 4:]).sum(axis=1) <= bound)
        assert np.all((x[cheaper, 4:] >= lower[4:]) & (x[cheaper, 4:] <= upper[4:]))
        assert np.abs(x[cheaper, 4:]).sum(axis=1).max() > 0.2 * bound  # not a vacuous bound


# ------------------------------------------------------------------ corrections


@pytest.mark.parametrize("penetration", PENETRATION_TERMS)
def test_sunk_pose_is_lifted_out_of_the_table(checkers, penetration):
    checker = checkers["polyflap"]
    opt = KinematicOptimizer(checker, KinematicConfig(penetration=penetration), rng=0)
    pose = _resting("polyflap", yaw=0.6, xy=(0.02, -0.01))
    pose[6] -= 0.005
    res = opt.correct(pose, FAR)
    assert res.optimized
    assert res.depth_before == pytest.approx(0.005, abs=1e-4)
    assert res.depth_after < 1e-3
    assert _depths(checker, res.pose, FAR)[1] < 1e-3
    assert res.pose[6] > pose[6] + 0.004  # lifted
    assert geometry.position_error(res.pose, pose) < 0.01  # not much more than needed
    assert geometry.rotation_error(res.pose, pose) < math.radians(3)
    assert res.cost_after < res.cost_before


@pytest.mark.parametrize("penetration", PENETRATION_TERMS)
def test_finger_inside_the_side_pushes_the_object_away(checkers, penetration):
    checker = checkers["cylinder"]
    opt = KinematicOptimizer(checker, KinematicConfig(penetration=penetration), rng=0)
    pose = _resting("cylinder", yaw=0.3)
    side = geometry.as_rotation(pose[:4]).apply([0.0, -1.0, 0.0])[0]  # the -y side, world
    finger = pose[4:] + side * (0.035 + 0.01 - 0.004)  # centre at height of the axis, 4 mm in
    finger = finger[None]
    assert _depths(checker, pose, finger)[0] > 0.003
    res = opt.correct(pose, finger)
    finger_depth, ground_depth = _depths(checker, res.pose, finger)
    assert finger_depth < 1e-3 and ground_depth < 1e-3
    moved = res.pose[4:] - pose[4:]
    assert moved @ -side > 0.002  # away from the finger, not through it
    assert np.linalg.norm(moved) < 0.01


def test_feasible_pose_is_returned_unchanged_and_a_touching_one_barely_moves(checkers):
    checker = checkers["double_cylinder"]
    opt = KinematicOptimizer(checker, rng=0)
    free = _resting("double_cylinder", yaw=1.0)
    free[6] += 1e-4
    res = opt.correct(free, FAR)
    assert not res.optimized and res.n_evals == 0
    np.testing.assert_array_equal(res.pose, free)
    np.testing.assert_array_equal(res.correction, geometry.IDENTITY_POSE)
    assert res.depth_before == res.depth_after == 0.0
    touching = _resting("double_cylinder", yaw=1.0)
    touching[6] -= 1e-4
    res = opt.correct(touching, FAR)
    assert res.optimized and res.depth_after < 1e-4
    assert geometry.position_error(res.pose, touching) < 1e-3
    assert geometry.rotation_error(res.pose, touching) < math.radians(0.5)


def test_predicted_change_steers_the_correction(checkers):
    # The finger presses into the flap's outer vertical edge along the diagonal (-1, -1): the
    # object can get free by moving along +x or +y about equally cheaply; T^pred along +x
    # makes +x the cheaper one.
    checker = checkers["polyflap"]
    pose = _resting("polyflap")
    diagonal = np.array([-1.0, -1.0, 0.0]) / math.sqrt(2)
    finger = (pose[4:] + [-0.05, -0.05, 0.0] + 0.004 * diagonal)[None]  # 6 mm into the edge
    assert _depths(checker, pose, finger)[0] > 0.002
    pred = np.array([1.0, 0, 0, 0, 0.004, 0.0, 0.0])
    without = KinematicOptimizer(checker, rng=3).correct(pose, finger)
    with_pred = KinematicOptimizer(checker, rng=3).correct(pose, finger, pred)
    assert with_pred.depth_after < 1e-3
    assert with_pred.correction[4] >= without.correction[4] - 1e-4
    assert with_pred.correction[4] > 0.002


def test_height_term_keeps_corrections_low(checkers):
    # A floating cylinder (axis along x) with the finger pressing into its lower side, 50 deg
    # below the horizontal: lifting it frees it with a 5 mm move, sliding it sideways with 6
    # mm. Without the height term lifting is cheaper; with it (lifting costs 1.3x) sliding is.
    checker = checkers["cylinder"]
    pose = _resting("cylinder")
    pose[6] += 0.03
    below = math.radians(50)
    towards_finger = np.array([0.0, -math.cos(below), -math.sin(below)])
    finger = (pose[4:] + towards_finger * (0.035 + 0.01 - 0.004))[None]  # 4 mm in
    lifted = {}
    for use_height in (False, True):
        opt = KinematicOptimizer(checker, KinematicConfig(use_height=use_height), rng=0)
        res = opt.correct(pose, finger)
        assert res.depth_after < 1e-3
        lifted[use_height] = res.pose[6] - pose[6]
    assert lifted[True] <= lifted[False] + 1e-4
    assert lifted[False] > 0.003 and lifted[True] < 0.001


def test_same_seed_gives_identical_corrections(checkers):
    checker = checkers["polyflap"]
    pose = _resting("polyflap", yaw=0.2)
    pose[6] -= 0.003
    finger = (pose[4:] + [-0.056, 0.01, 0.0])[None]
    a = KinematicOptimizer(checker, rng=7).correct(pose, finger)
    b = KinematicOptimizer(checker, rng=7).correct(pose, finger)
    np.testing.assert_array_equal(a.pose, b.pose)
    assert a.cost_after == b.cost_after and a.n_evals == b.n_evals


def test_polish_only_shrinks_the_swarm_correction_and_never_raises_its_cost(checkers):
    # A finger 4 mm into the cylinder's side: a slide along the side or a spin about the
    # cylinder's own axis hardly changes the penetration, so the swarm's best keeps components
    # the shrink search removes (here a 0.4 mm slide). Same swarm seed, so the polished run
    # starts from the unpolished run's result.
    checker = checkers["cylinder"]
    gained = []
    for seed in range(4):
        pose = _resting("cylinder", yaw=0.3 + seed)
        side = geometry.as_rotation(pose[:4]).apply([0.0, -1.0, 0.0])[0]
        finger = (pose[4:] + side * (0.035 + 0.01 - 0.004))[None]
        plain = KinematicOptimizer(checker, KinematicConfig(), rng=seed).correct(pose, finger)
        polished = KinematicOptimizer(checker, KinematicConfig(polish=5), rng=seed).correct(
            pose, finger
        )
        assert polished.cost_after <= plain.cost_after
        assert polished.n_evals > plain.n_evals
        assert _depths(checker, polished.pose, finger)[0] < 1e-3
        # every component (qx qy qz x y z) as close to the identity or closer
        assert np.all(np.abs(polished.correction[1:]) <= np.abs(plain.correction[1:]) + 1e-12)
        gained.append(plain.cost_after - polished.cost_after)
    assert max(gained) > 0.0  # the swarm's best is not already a shrink optimum


# ------------------------------------------------------------------ cleaning a tracked push


@pytest.fixture(scope="module")
def noisy_push():
    env = gym.make("kopt_gym/Push-v0", object="polyflap")
    traj = record_push(env, RandomPushPolicy.for_env(env, seed=0), seed=0)
    env.close()
    return traj


def test_clean_track_removes_most_penetrations_and_stays_close(checkers, noisy_push):
    checker = checkers["polyflap"]
    fingers = noisy_push.finger_pose[:, 4:]  # (T, 3): one finger
    tracked = noisy_push.tracked_object_pose

    def share_penetrating(poses):
        stats = penetration_per_frame(checker, poses, fingers)
        return np.mean(np.maximum(stats.finger_object_mm, stats.object_table_mm) > 1.0)

    cleaned = KinematicOptimizer(checker, rng=0).clean_track(tracked, fingers)
    assert cleaned.shape == tracked.shape
    before, after = share_penetrating(tracked), share_penetrating(cleaned)
    assert before > 0.5
    assert after < 0.1
    assert np.mean(geometry.position_error(cleaned, tracked)) < 0.005
    assert np.mean(geometry.position_error(cleaned, noisy_push.object_pose)) < np.mean(
        geometry.position_error(tracked, noisy_push.object_pose)
    )  # closer to the truth on this push (not guaranteed in general)
    # frames the tracker got right stay as they are
    free = ~(checker.check(tracked, fingers[:, None]).penetrating.any(axis=1))
    np.testing.assert_array_equal(cleaned[free], tracked[free])


def test_clean_track_with_progress_bar_and_several_fingers(checkers):
    checker = CollisionChecker(checkers["cylinder"].surface, [0.01, 0.01], TABLE_HEIGHT)
    pose = _resting("cylinder")
    sunk = pose.copy()
    sunk[6] -= 0.003
    track = np.stack([pose, sunk, pose])
    fingers = np.tile([[0.5, 0.5, 0.9], [-0.5, 0.5, 0.9]], (3, 1, 1))  # (T, N, 3)
    cleaned = KinematicOptimizer(checker, rng=0).clean_track(track, fingers, progress=True)
    np.testing.assert_array_equal(cleaned[[0, 2]], track[[0, 2]])
    assert checker.check(cleaned[1], fingers[1]).max_ground_depth < 1e-4


# ------------------------------------------------------------------ validation


def test_bad_inputs_raise_clear_errors(checkers):
    opt = KinematicOptimizer(checkers["cylinder"])
    pose = _resting("cylinder")
    with pytest.raises(InvalidArgumentError, match="NaN"):
        opt.correct(np.full(7, np.nan), FAR)
    with pytest.raises(InvalidArgumentError, match=r"pose must have shape \(7,\)"):
        opt.correct(pose[:6], FAR)
    with pytest.raises(InvalidArgumentError, match="zero quaternion"):
        opt.correct(np.array([0.0, 0, 0, 0, 0, 0, 0.4]), FAR)
    with pytest.raises(InvalidArgumentError, match="finger_positions"):
        opt.correct(pose, np.zeros((2, 2)))
    with pytest.raises(InvalidArgumentError, match="NaN"):
        opt.correct(pose, [[np.nan, 0.0, 0.0]])
    with pytest.raises(InvalidArgumentError, match="predicted_change"):
        opt.correct(pose, FAR, predicted_change=np.zeros(3))
    with pytest.raises(InvalidArgumentError, match="warm_start"):
        opt.correct(pose, FAR, warm_start=np.full(7, np.inf))
    two_fingers = KinematicOptimizer(CollisionChecker(np.zeros((1, 3)), [0.01, 0.01], TABLE_HEIGHT))
    with pytest.raises(InvalidArgumentError, match="2 finger radii"):
        two_fingers.correct(pose, FAR)
    with pytest.raises(InvalidArgumentError, match="poses"):
        opt.clean_track(np.zeros((5, 6)), np.zeros((5, 3)))
    with pytest.raises(InvalidArgumentError, match="T = 2"):
        opt.clean_track(np.tile(pose, (2, 1)), np.zeros((3, 3)))
    with pytest.raises(InvalidArgumentError, match="CollisionChecker"):
        KinematicOptimizer("cylinder")
    with pytest.raises(InvalidArgumentError, match="rng"):
        KinematicOptimizer(checkers["cylinder"], rng="seed")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"penetration": "gauss"}, "penetration"),
        ({"c_position": -1.0}, "c_position"),
        ({"depth_scale": 0.0}, "depth_scale"),
        ({"max_translation": float("nan")}, "max_translation"),
        ({"max_rotation": 0.7}, "max_rotation"),
        ({"use_height": 1}, "use_height"),
        ({"height_term": "no"}, "height_term"),
        ({"pso": {"n_particles": 8}}, "PSOConfig"),
        ({"polish": -1}, "polish"),
        ({"polish": 1.5}, "polish"),
    ],
)
def test_bad_config_raises(kwargs, match):
    with pytest.raises(InvalidArgumentError, match=match):
        KinematicConfig(**kwargs)


def test_use_height_is_the_old_name_of_height_term():
    assert KinematicConfig(use_height=False) == KinematicConfig(height_term=False)
    assert KinematicConfig(use_height=False).height_term is False
    assert KinematicConfig().height_term is True  # push keeps the height term
