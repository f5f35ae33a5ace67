"""Exact penetration depths from MuJoCo geom distances."""

from __future__ import annotations

import numpy as np
import pytest

from kopt_gym.envs.push.contact import PenetrationProbe
from kopt_gym.envs.push.env import TABLE_HEIGHT
from kopt_gym.errors import InvalidArgumentError

FAR_FINGER = np.array([[0.3, 0.3, 0.45]])


@pytest.mark.parametrize("world", ["matched", "gap"])
def test_a_pose_sunk_into_the_table_measures_its_depth(world):
    probe = PenetrationProbe("cylinder", world)
    radius = 0.035 if world == "matched" else 0.0355  # the gap's larger end
    poses = np.array([[1.0, 0, 0, 0, 0, 0, TABLE_HEIGHT + radius - sink]
                      for sink in (-0.002, 0.0, 0.003, 0.006)])  # fmt: skip
    depth = probe.measure(poses, np.repeat(FAR_FINGER, 4, 0))
    np.testing.assert_allclose(depth.object_table_mm, [0.0, 0.0, 3.0, 6.0], atol=0.05)
    np.testing.assert_allclose(depth.finger_object_mm, 0.0)


def test_a_finger_inside_the_object_measures_its_overlap():
    probe = PenetrationProbe("cylinder")
    pose = np.array([[1.0, 0, 0, 0, 0, 0, TABLE_HEIGHT + 0.035]])
    finger = np.array([[0.0, -0.035 - 0.01 + 0.004, TABLE_HEIGHT + 0.035]])  # 4 mm inside
    assert probe.measure(pose, finger).finger_object_mm[0] == pytest.approx(4.0, abs=0.05)


def test_bad_input_raises():
    with pytest.raises(InvalidArgumentError, match="valid objects"):
        PenetrationProbe("teapot")
    with pytest.raises(InvalidArgumentError, match="valid worlds"):
        PenetrationProbe("cylinder", "real")
    with pytest.raises(InvalidArgumentError, match=r"\(T, 7\)"):
        PenetrationProbe("cylinder").measure(np.zeros((3, 6)), np.zeros((3, 3)))
