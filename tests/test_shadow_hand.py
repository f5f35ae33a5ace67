"""ShadowHandTrack: proprioceptive observations, drop termination, the random holding policy,
and the PredictionObserver's ghost over the hand."""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import kopt_gym  # noqa: F401  (registers the envs)
from baselines import RandomHandPolicy
from kopt_gym.envs.shadow_hand.env import DROP_HEIGHT, HAND_JOINTS, HAND_OBJECTS, ShadowHandTrackEnv
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.wrappers import PredictionObserver
from predictors.base import MotionPredictor

ENV_ID = "kopt_gym/ShadowHandTrack-v0"
WIDTH, HEIGHT = 160, 120


@pytest.fixture
def make_hand():
    envs = []

    def make(**kwargs):
        envs.append(gym.make(ENV_ID, **kwargs))
        return envs[-1]

    yield make
    for env in envs:
        env.close()


def _green(image: np.ndarray) -> np.ndarray:
    rgb = image.astype(int)
    return (rgb[..., 1] > rgb[..., 0] + 40) & (rgb[..., 1] > rgb[..., 2] + 40)


def test_spaces_and_info(make_hand):
    env = make_hand()
    obs, info = env.reset(seed=0)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (20,), np.float32)
    assert obs["observation"].shape == (48,)
    assert env.unwrapped.dt == pytest.approx(0.04)
    assert info["object_pose"].shape == (7,)
    assert info["actuator_targets"].shape == (20,)
    names = [env.unwrapped.model.joint(i).name for i in range(24)]
    assert names == [f"robot0:{j}" for j in HAND_JOINTS]
    np.testing.assert_array_equal(info["joint_angles"], obs["observation"][:24])
    # The goal body of Gym's scene is gone: qpos is the hand's 24 joints and the object.
    assert env.unwrapped.model.nq == 24 + 7


def test_observation_holds_no_object_pose(make_hand):
    base = make_hand().unwrapped
    base.reset(seed=1)
    before = base._get_obs()["observation"].copy()
    pose = base._object_pose()
    qpos = base.data.qpos.copy()
    adr = base._object_qpos
    qpos[adr : adr + 3] += [0.01, -0.02, 0.005]
    qpos[adr + 3 : adr + 7] = [0.0, 1.0, 0.0, 0.0]
    base.set_state(qpos, base.data.qvel.copy())
    mujoco.mj_forward(base.model, base.data)
    assert not np.allclose(base._object_pose(), pose)
    np.testing.assert_array_equal(base._get_obs()["observation"], before)


def test_the_egg_stays_on_the_palm_when_the_hand_holds_still(make_hand):
    env = make_hand()
    env.reset(seed=2)
    for _ in range(50):
        _, reward, terminated, _, info = env.step(np.zeros(20, np.float32))
        assert not terminated and reward == 0.0
    palm_z = env.unwrapped.data.body("robot0:palm").xpos[2]
    assert info["object_pose"][6] > palm_z  # resting on the palm, above its origin


def test_dropping_the_object_terminates(make_hand):
    env = make_hand()
    # Beside the hand, 10 cm below the palm: it falls to the floor while the reset settles.
    _, info = env.reset(seed=0, options={"object_pose": [1, 0, 0, 0, 1.15, 0.87, 0.06]})
    palm_z = env.unwrapped.data.body("robot0:palm").xpos[2]
    assert info["object_pose"][6] < palm_z - DROP_HEIGHT
    _, _, terminated, _, _ = env.step(np.zeros(20, np.float32))
    assert terminated


def test_reset_options_are_used_and_checked(make_hand):
    env = make_hand()
    joints = np.zeros(24)
    joints[3] = 1.0  # FFJ2
    _, info = env.reset(seed=0, options={"joint_angles": joints})
    assert info["actuator_targets"][3] == pytest.approx(1.0)
    with pytest.raises(InvalidArgumentError, match="valid options"):
        env.reset(seed=0, options={"goal": [0, 0]})
    with pytest.raises(InvalidArgumentError, match="joint_angles must be 24"):
        env.reset(seed=0, options={"joint_angles": np.zeros(20)})


def test_unknown_object_names_the_valid_ones():
    with pytest.raises(InvalidArgumentError, match="valid objects: egg, block, pen"):
        ShadowHandTrackEnv(object="ball")


@pytest.mark.parametrize("name", list(HAND_OBJECTS))
def test_every_object_loads_and_rests_on_the_palm(make_hand, name):
    env = make_hand(object=name)
    env.reset(seed=0)
    for _ in range(10):
        _, _, terminated, _, _ = env.step(np.zeros(20, np.float32))
        assert not terminated
    assert env.unwrapped.data.warning.number.sum() == 0


@pytest.mark.parametrize("name", list(HAND_OBJECTS))
def test_touch_sensors_add_readings_and_change_nothing_else(make_hand, name):
    from gymnasium.utils.env_checker import check_env

    plain, touch = make_hand(object=name), make_hand(object=name, touch_sensors=True)
    obs_p, info_p = plain.reset(seed=5)
    obs_t, info_t = touch.reset(seed=5)
    assert touch.observation_space["touch"].shape == (97,) and "touch" not in obs_p
    assert len(touch.unwrapped.touch_sensor_names) == 97
    rng, felt = np.random.default_rng(0), []
    for _ in range(30):
        action = rng.uniform(-1, 1, 20).astype(np.float32)
        obs_p, _, term_p, _, info_p = plain.step(action)
        obs_t, _, term_t, _, info_t = touch.step(action)
        # the same episode, bit for bit: the sensors only read the contacts
        np.testing.assert_array_equal(obs_t["observation"], obs_p["observation"])
        np.testing.assert_array_equal(info_t["object_pose"], info_p["object_pose"])
        assert term_t == term_p
        np.testing.assert_array_equal(obs_t["touch"], info_t["touch"])
        assert (info_t["touch"] >= 0).all()
        felt.append(int((info_t["touch"] > 0).sum()))
        if term_p:
            break
    # the object rests on the palm and fingers: some zones feel it, most do not
    assert 1 <= np.median(felt) <= 40
    check_env(touch.unwrapped, skip_render_check=True)
    with pytest.raises(InvalidArgumentError, match="touch_sensors must be True or False"):
        ShadowHandTrackEnv(object=name, touch_sensors="yes")


def test_the_random_policy_keeps_the_egg_for_100_steps_in_most_episodes(make_hand):
    env = make_hand()
    policy = RandomHandPolicy.for_env(env, seed=0)
    kept, moved = 0, []
    for episode in range(5):
        obs, info = env.reset(seed=episode)
        policy.reset(obs, info)
        start = info["joint_angles"]
        for _ in range(100):
            obs, _, terminated, _, info = env.step(policy(obs))
            # The policy integrates the targets exactly as the env does.
            np.testing.assert_allclose(policy._targets, info["actuator_targets"], atol=1e-12)
            if terminated:
                break
        kept += not terminated
        moved.append(np.abs(info["joint_angles"] - start).max())
    assert kept >= 4
    assert min(moved) > 0.2  # rad: the hand really moves


class JointOffset(MotionPredictor):
    """Predicts the start object pose shifted by a fixed world ``offset`` (m) plus ``gain``
    times the mean joint-angle change (rad -> m, along x); records what it is given."""

    name = "joint_offset"

    def __init__(self, offset=(0.0, -0.06, 0.0), gain: float | None = None) -> None:
        self.offset = np.asarray(offset, dtype=float)
        self.gain = gain
        self.calls: list[np.ndarray] = []

    def fit(self, trajectories):
        self.gain = 0.001
        return self

    def reset(self, object_start, finger_start) -> None:
        self._require_fitted()
        self._pose = np.array(object_start[1], dtype=float)
        self._pose[4:] += self.offset
        self._start = np.array(finger_start[1], dtype=float)
        self.calls = [self._start]

    def predict(self, finger_next) -> np.ndarray:
        joints = np.asarray(finger_next, dtype=float)
        self.calls.append(joints)
        pose = self._pose.copy()
        pose[4] += self.gain * (joints - self._start).mean()
        return pose

    @property
    def is_fitted(self) -> bool:
        return self.gain is not None

    def save(self, path: str | os.PathLike) -> Path:
        np.savez(path, gain=self.gain, offset=self.offset)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> JointOffset:
        with np.load(path) as data:
            predictor = cls()
            predictor.gain, predictor.offset = float(data["gain"]), data["offset"]
        return predictor


def test_prediction_observer_feeds_joint_angles_and_draws_a_green_ghost(make_hand):
    predictor = JointOffset().fit([])
    env = PredictionObserver(
        make_hand(render_mode="rgb_array", width=WIDTH, height=HEIGHT),
        predictor,
        source="true",
        manipulator_key="joint_angles",
    )
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["predicted_object_pose"], info["object_pose"])
    joints = [info["joint_angles"]]
    for _ in range(3):
        _, _, _, _, info = env.step(np.full(20, 0.5, np.float32))
        joints.append(info["joint_angles"])
    np.testing.assert_array_equal(predictor.calls, joints)
    # 6 cm from the real egg in -y, over the fingers
    assert info["predicted_object_pose"][5] == pytest.approx(
        info["object_pose"][5] - 0.06, abs=0.02
    )

    frame = env.render()
    plain = env.env.render()  # the same frame without the ghost
    assert frame.shape == (HEIGHT, WIDTH, 3)
    # Gym's background is light green too: count the pixels the ghost turned green.
    ghost = _green(frame) & ~_green(plain)
    assert ghost.sum() > 50
    assert (np.abs(frame.astype(int) - plain).sum(-1) > 30).sum() < 0.2 * WIDTH * HEIGHT


def test_prediction_observer_names_the_hands_missing_tracker_key(make_hand):
    env = PredictionObserver(make_hand(), JointOffset().fit([]), manipulator_key="joint_angles")
    with pytest.raises(InvalidArgumentError, match=r"lacks \['tracked_object_pose'\]"):
        env.reset(seed=0)
