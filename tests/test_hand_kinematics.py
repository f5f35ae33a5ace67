"""PalmKinematics against MuJoCo's mj_kinematics on the Shadow hand."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from kopt_gym import quaternion as Q
from kopt_gym.envs.shadow_hand.env import _hand_model, _scene_path
from kopt_gym.envs.shadow_hand.kinematics import PalmKinematics, shadow_palm
from kopt_gym.errors import InvalidArgumentError


@pytest.fixture(scope="module")
def model():
    return _hand_model(_scene_path("egg"))


def reference(model, joints: np.ndarray, body: str) -> np.ndarray:
    data = mujoco.MjData(model)
    b = model.body(body).id
    out = []
    for q in joints:
        data.qpos[:24] = q
        mujoco.mj_kinematics(model, data)
        out.append(np.r_[data.xquat[b], data.xpos[b]])
    return np.array(out)


@pytest.mark.parametrize("body", ["robot0:palm", "robot0:wrist", "robot0:forearm"])
def test_poses_match_mj_kinematics(model, body):
    rng = np.random.default_rng(0)
    low, high = model.jnt_range[:24].T
    joints = rng.uniform(low, high, (40, 24))
    want = reference(model, joints, body)
    kin = PalmKinematics.from_model(model, body)
    for got in (kin.poses(joints), np.array([kin.pose(q) for q in joints]),
                kin.poses(torch.as_tensor(joints)).numpy()):  # fmt: skip
        np.testing.assert_allclose(got[:, 4:], want[:, 4:], atol=1e-12)
        np.testing.assert_allclose(Q.canonical(got[:, :4]), Q.canonical(want[:, :4]),
                                   atol=1e-12)  # fmt: skip
    # any leading shape, and a copy rebuilt from its saved state
    again = PalmKinematics.from_state(kin.state()).poses(joints.reshape(4, 10, 24))
    np.testing.assert_allclose(again.reshape(40, 7)[:, 4:], want[:, 4:], atol=1e-12)


def test_only_the_wrist_moves_the_palm(model):
    kin = shadow_palm()
    np.testing.assert_array_equal(kin.qpos, [0, 1])  # WRJ1, WRJ0
    joints = np.zeros((2, 24))
    joints[1, 2:] = 0.7  # every finger joint, not the wrist
    np.testing.assert_allclose(kin.poses(joints)[0], kin.poses(joints)[1], atol=1e-15)


def test_the_cached_pose_is_the_pose_of_the_joints_asked_for():
    kin = shadow_palm()
    joints = np.full(24, 0.3)
    first = kin.pose(joints)
    first[:] = 0.0  # a caller writing into its result does not write into the cache
    np.testing.assert_allclose(kin.pose(joints), kin.poses(joints), atol=1e-12)
    joints[0] = -0.4  # the same array changed in place: a new pose
    np.testing.assert_allclose(kin.pose(joints), kin.poses(joints), atol=1e-12)
    assert not np.allclose(kin.pose(joints), kin.pose(np.full(24, 0.3)))


def test_unknown_body_is_an_error(model):
    with pytest.raises(InvalidArgumentError, match="no body"):
        PalmKinematics.from_model(model, "robot0:elbow")
