"""Lift data: K-link trajectories of the scripted policy, hidden physics, save / load."""

from __future__ import annotations

import numpy as np
import pytest

from kopt_gym.dataset import TrajectoryDataset
from kopt_gym.envs.lift.collect import collect_lifts, hidden_physics, load_lifts, save_lifts
from kopt_gym.errors import DatasetError, InvalidArgumentError


@pytest.fixture(scope="module")
def lifts():
    return collect_lifts("stapler", episodes=3, seed=5)


def test_lifts_are_k_link_trajectories_with_their_own_references(lifts):
    assert len(lifts) == 3
    physics = hidden_physics("stapler", 5)
    for lift in lifts:
        traj = lift.trajectory
        assert traj.finger_pose.shape == (451, 3, 7) and traj.n_links == 3
        assert traj.object_pose.shape == traj.tracked_object_pose.shape == (451, 7)
        assert traj.contact.shape == (451,) and traj.contact.any() and not traj.contact[0]
        np.testing.assert_array_equal(traj.contact, lift.link_contacts.any(axis=1))
        assert traj.physics == physics  # hidden, the same for every lift of the seed
        assert lift.reference.wrist_poses.shape == (451, 7) and len(lift.scan) > 300
        # the object was lifted and put back
        assert traj.object_pose[:, 6].max() > traj.object_pose[0, 6] + 0.04
    offsets = {lift.reference.grasp_offset for lift in lifts}
    assert len(offsets) == 3 and len({lift.trajectory.seed for lift in lifts}) == 3
    assert hidden_physics("stapler", 6) != physics
    assert collect_lifts("stapler", episodes=1, seed=5)[0].reference == lifts[0].reference


def test_save_and_load_round_trip(lifts, tmp_path):
    path = save_lifts(tmp_path / "stapler.h5", lifts)
    with TrajectoryDataset.open(path) as dataset:
        assert len(dataset) == 3
    back = load_lifts(path)
    for a, b in zip(lifts, back, strict=True):
        np.testing.assert_array_equal(a.trajectory.finger_pose, b.trajectory.finger_pose)
        np.testing.assert_array_equal(a.wrist_pose, b.wrist_pose)
        assert a.reference == b.reference and a.scan == b.scan
    (tmp_path / "stapler.lift.npz").unlink()
    with pytest.raises(DatasetError, match="lift.npz is missing"):
        load_lifts(path)


def test_bad_arguments():
    with pytest.raises(InvalidArgumentError, match="valid objects"):
        collect_lifts("teapot")
    with pytest.raises(InvalidArgumentError, match="episodes"):
        collect_lifts("box", episodes=0)
    with pytest.raises(InvalidArgumentError, match="physics"):
        collect_lifts("box", episodes=1, physics="secret")
