"""Handover-v0 beyond the registry-wide checks: objects, person, tracker, scan, outcomes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial import cKDTree

import kopt_gym  # noqa: F401  (registers the envs)
from kopt_gym import geometry
from kopt_gym.envs.handover import HANDOVER_OBJECTS, TEST_OBJECTS, TRAIN_OBJECTS, HandoverEnv
from kopt_gym.envs.handover.objects import object_surface
from kopt_gym.envs.handover.scene import TABLE_HEIGHT, grip_offset
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.scanner import DepthNoise

HOLD = np.array([0, 0, 0, 0, 0, 0, 0, 1, -1], dtype=np.float32)  # keep still, open, no release


def _make(**kwargs) -> HandoverEnv:
    return gym.make("kopt_gym/Handover-v0", **kwargs).unwrapped


def test_catalogue_has_the_papers_objects_with_realistic_sizes_and_masses():
    assert set(TEST_OBJECTS) == {
        "dishwash", "can", "coffee_box", "blue_jug", "big_can", "lego_toy", "bar",
    }  # fmt: skip
    assert set(TRAIN_OBJECTS) == {"wooden_block", "train_can"}
    for name, obj in HANDOVER_OBJECTS.items():
        assert 0.05 <= obj.mass <= 1.0, name
        assert 0.09 <= obj.height <= 0.3, name
        # graspable across its y axis by the 68 mm gripper, with room to spare
        assert 2 * obj.half_extents[1] <= 0.062, name
        assert len(object_surface(name)) > 500


@pytest.mark.parametrize("name", list(HANDOVER_OBJECTS))
def test_every_object_scene_holds_the_object_at_its_bottom_without_warnings(name):
    env = _make(object=name, motion="random", speed=0.2)
    env.reset(seed=0)
    for _ in range(60):
        _, _, terminated, _, info = env.step(HOLD)
        assert not terminated
    assert env.data.warning.number.sum() == 0
    # the object sits on the person's hand: its bottom face on the hand frame's origin
    hand = geometry.compose(info["object_pose"], geometry.inverse(grip_offset(env.object_info)))
    assert geometry.position_error(hand, info["person_hand_pose"]) < 0.003
    assert geometry.rotation_error(hand, info["person_hand_pose"]) < 0.02


def test_bad_arguments_list_the_valid_values():
    with pytest.raises(InvalidArgumentError, match="valid objects: dishwash, can, coffee_box"):
        _make(object="teapot")
    with pytest.raises(InvalidArgumentError, match="valid motions: random, track_translate"):
        _make(motion="zigzag")
    with pytest.raises(InvalidArgumentError, match="speed must be a finite number > 0"):
        _make(speed=-0.1)
    for hz in (0.0, 31.0, float("nan")):
        with pytest.raises(InvalidArgumentError, match=r"tracker_hz must be in \(0, 30\]"):
            _make(tracker_hz=hz)
    with pytest.raises(InvalidArgumentError, match="valid modes: delta, absolute"):
        _make(control="torque")
    for force in (0.0, -5.0, float("nan")):
        with pytest.raises(InvalidArgumentError, match="grasp_force must be a finite number > 0"):
            _make(grasp_force=force)
    with pytest.raises(InvalidArgumentError, match="at most 140 N"):
        _make(grasp_force=200.0)
    with pytest.raises(InvalidArgumentError, match="valid keys"):
        _make(motion_params={"wobble": 1.0})
    env = _make()
    with pytest.raises(InvalidArgumentError, match="valid options"):
        env.reset(options={"object_pose": np.zeros(7)})


def test_tracker_updates_at_its_rate_and_reports_the_age_of_its_pose():
    env = _make(tracker_hz=7.6, tracker_noise_scale=0.0, motion="track_translate", speed=0.1)
    obs, info = env.reset(seed=1)
    poses, ages, truth = [], [], [info["object_pose"]]
    for _ in range(90):  # 3 s
        obs, _, _, _, info = env.step(HOLD)
        poses.append(info["tracked_object_pose"])
        ages.append(info["tracked_pose_age"])
        truth.append(info["object_pose"])
    changes = np.flatnonzero(np.any(np.diff(np.array(poses), axis=0) != 0, axis=1)) + 1
    assert 21 <= len(changes) <= 23  # 7.6 Hz x 3 s
    ages = np.array(ages)
    latency = env.tracker_latency
    assert latency == pytest.approx(1 / 7.6 + 1 / 30)
    # at each update the age drops to the latency (rounded to a step), then grows by dt
    np.testing.assert_allclose(ages[changes], latency, atol=env.dt / 2 + 1e-9)
    between = np.setdiff1d(np.arange(1, 90), changes)
    np.testing.assert_allclose(np.diff(ages)[between - 1], env.dt, atol=1e-9)
    # a perfect tracker reports the true pose of `age` seconds ago
    i = changes[-1]
    lag = int(round(ages[i] / env.dt))
    np.testing.assert_allclose(poses[i], truth[i + 1 - lag], atol=1e-12)
    np.testing.assert_array_equal(obs["desired_goal"], poses[-1])


def test_tracker_noise_is_on_by_default_and_only_the_pose_is_tracked():
    env = _make(tracker_hz=30.0)
    _, info = env.reset(seed=0)
    errors = []
    for _ in range(60):
        _, _, _, _, info = env.step(HOLD)
        errors.append(geometry.position_error(info["tracked_object_pose"], info["object_pose"]))
    assert 0.001 < np.median(errors) < 0.05


def test_tracker_presets_set_the_error_size_and_bad_ones_list_the_valid_names():
    def median_error(**kwargs):
        env = _make(tracker_hz=30.0, **kwargs)
        env.reset(seed=0)
        errors = []
        for _ in range(60):
            _, _, _, _, info = env.step(HOLD)
            errors.append(geometry.position_error(info["tracked_object_pose"], info["object_pose"]))
        return env, float(np.median(errors))

    low_env, low = median_error(tracker_noise="low")
    _, high = median_error(tracker_noise="high")
    assert low < high
    # the depth axis of the error model runs from the scene's track camera
    camera = low_env.model.cam_pos[low_env.model.camera("track_camera").id]
    np.testing.assert_allclose(low_env.tracker_noise.camera_position, camera)
    _, perfect = median_error(tracker_noise="none")
    assert perfect < 0.004  # latency only (1/30 s of a slow motion), no tracker error
    with pytest.raises(InvalidArgumentError, match="valid presets: none, low, default, high"):
        _make(tracker_noise="awful")
    with pytest.raises(InvalidArgumentError, match="valid keys"):
        _make(tracker_noise={"wobble": 1.0})


def test_scan_returns_object_points_within_the_depth_noise_none_on_hand_or_table():
    env = _make(object="dishwash")
    _, info = env.reset(seed=2)
    scan = info["object_scan"]
    cloud = scan.points
    assert cloud.shape[1] == 3 and len(cloud) > 300
    assert scan.camera_poses.shape == (4, 7)
    assert scan is env.object_scan
    assert set(scan.body_ids) == {env.model.body("object").id}
    # every point lies on the true surface (dense surface points, 1.5 mm apart) up to the noise
    surface = object_surface("dishwash", spacing=0.0015)
    distance, _ = cKDTree(surface.points).query(cloud)
    sigma = DepthNoise().std(0.6)
    assert np.percentile(distance, 99) < 4 * sigma + 0.0015
    # none on the table; none on the person's hand (whose palm is under the object's bottom)
    world = scan.world_points()
    assert world[:, 2].min() > TABLE_HEIGHT + 0.05
    assert cloud[:, 2].min() > -env.object_info.half_extents[2] - 4 * sigma
    # the four views see different sides: the cloud is partial but wraps the object
    assert np.ptp(cloud[:, 0]) > 0.05 and np.ptp(cloud[:, 1]) > 0.03
    # the same seed gives the same cloud
    _, again = env.reset(seed=2)
    np.testing.assert_array_equal(again["object_scan"].points, cloud)


def test_gripper_stroke_and_the_release_needs_a_closed_grasp():
    env = _make(motion="track_rotate", angular_speed=0.1)
    _, info = env.reset(seed=0)
    assert info["gripper_opening"] == pytest.approx(0.068, abs=1e-6)
    release_open = HOLD.copy()
    release_open[8] = 1.0  # asks the person to let go, but holds nothing
    for _ in range(30):
        _, _, terminated, _, info = env.step(release_open)
    assert not info["released"] and not terminated
    close = HOLD.copy()
    close[7] = -1.0
    openings = [info["gripper_opening"]]
    for _ in range(45):
        _, _, _, _, info = env.step(close)
        openings.append(info["gripper_opening"])
    assert info["gripper_opening"] < 0.003  # closed on nothing
    # the jaws close at the Franka Hand's 0.1 m/s: 68 mm in about 0.68 s, not in one step
    per_step = -np.diff(openings)
    assert per_step.max() < 0.1 * env.dt * 1.15
    closed = int(np.argmax(np.asarray(openings) < 0.003))
    assert 0.6 <= closed * env.dt <= 0.85
    assert env.data.eq_active[env.model.equality("person_grip").id] == 1


def test_arm_hitting_the_table_ends_the_episode():
    aside = {"workspace_low": (0.5, 0.35, 0.95), "workspace_high": (0.55, 0.4, 1.0)}
    env = _make(motion="track_rotate", motion_params=aside)  # the person stands to the side
    env.reset(seed=0)
    down = np.zeros(9, dtype=np.float32)
    down[1], down[3], down[7], down[8] = 1.0, 1.0, 1.0, -1.0  # shoulder and elbow forward
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(down)
        if terminated:
            break
    assert terminated and info["outcome"] == "collided_table" and info["contacts"]["robot_table"]
    assert not info["is_success"]


def test_touching_the_person_ends_the_episode():
    env = _make(object="can", motion="track_rotate", angular_speed=0.1)
    _, info = env.reset(seed=0)
    # move the person's hand path onto the gripper's fingers
    tool = info["tool_pose"][4:]
    env._hand_pos[:] = tool - [0.0, 0.0, 0.02]
    _, _, terminated, _, info = env.step(HOLD)
    assert terminated and info["outcome"] == "collided_person"


def test_episode_truncates_with_timeout_and_her_reward_is_batched():
    env = _make(episode_seconds=1.0)
    obs, _ = env.reset(seed=0)
    for _ in range(40):
        obs, reward, terminated, truncated, info = env.step(HOLD)
        if terminated or truncated:
            break
    assert truncated and env._step_count == 30 and info["outcome"] == "timeout"
    with pytest.raises(InvalidArgumentError, match="call reset"):
        env.step(HOLD)
    achieved = np.stack([obs["achieved_goal"]] * 4)
    desired = achieved.copy()
    desired[1:, 4] += [0.01, 0.1, 1.0]
    rewards = env.compute_reward(achieved, desired, {})
    np.testing.assert_array_equal(rewards, [0, 0, -1, -1])
    assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)


def test_vector_env_batches_the_infos():
    """Variable-size scans must not break Gymnasium's info batching."""
    envs = gym.make_vec("kopt_gym/Handover-v0", num_envs=2, vectorization_mode="sync")
    obs, info = envs.reset(seed=0)
    assert obs["observation"].shape == (2, 23)
    assert len(info["object_scan"][0]) != len(info["object_scan"][1])
    obs, *_, info = envs.step(np.zeros((2, 9), dtype=np.float32))
    assert info["object_pose"].shape == (2, 7)
    envs.close()
