"""Collecting pushes: the policy touches the object, datasets are reproducible and complete."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import kopt_gym  # noqa: F401
from baselines import RandomPushPolicy
from kopt_gym.dataset import TrajectoryDataset
from kopt_gym.envs.push.collection import collect_pushes, record_push
from kopt_gym.errors import DatasetError, InvalidArgumentError

REPO = Path(__file__).resolve().parents[1]


def test_random_push_is_a_straight_constant_speed_line_towards_the_object():
    env = gym.make("kopt_gym/Push-v0", object="double_cylinder")
    policy = RandomPushPolicy.for_env(env, seed=0, offset_range=0.0)
    traj = record_push(env, policy, seed=0)
    assert len(traj) == 331  # initial frame + 330 steps of 1/30 s
    finger = traj.finger_pose[:, 4:]
    steps = np.linalg.norm(np.diff(finger, axis=0), axis=1)
    assert np.std(steps[30:]) < 0.05 * np.mean(steps[30:])
    assert policy.speed_range[0] * env.unwrapped.dt * 0.95 < np.median(steps)
    heading = finger[-1, :2] - finger[0, :2]
    to_object = traj.object_pose[0, 4:6] - finger[0, :2]
    cos = heading @ to_object / np.linalg.norm(heading) / np.linalg.norm(to_object)
    assert cos > 0.99
    assert traj.contact.sum() > 10


def test_policy_rejects_a_speed_the_env_cannot_reach():
    env = gym.make("kopt_gym/Push-v0")
    with pytest.raises(InvalidArgumentError, match="speed_range"):
        RandomPushPolicy.for_env(env, speed_range=(0.1, 1.0))


def test_collected_dataset_is_the_same_with_one_or_two_workers(tmp_path):
    one = collect_pushes(tmp_path / "one.h5", "cylinder", episodes=3, seed=5, workers=1,
                         progress=False)  # fmt: skip
    two = collect_pushes(tmp_path / "two.h5", "cylinder", episodes=3, seed=5, workers=2,
                         progress=False)  # fmt: skip
    with TrajectoryDataset.open(one) as a, TrajectoryDataset.open(two) as b:
        assert len(a) == len(b) == 3
        assert a.metadata.env_id == "kopt_gym/Push-v0"
        assert a.metadata.env_kwargs["object"] == "cylinder"
        for ta, tb in zip(a, b, strict=True):
            np.testing.assert_array_equal(ta.object_pose, tb.object_pose)
            np.testing.assert_array_equal(ta.tracked_object_pose, tb.tracked_object_pose)
            assert ta.seed == tb.seed
            assert ta.contact.sum() >= 10
            assert set(ta.physics) == {"mass", "friction", "com"}


def test_recorded_push_replays_exactly_from_its_seed(tmp_path):
    path = collect_pushes(tmp_path / "p.h5", "polyflap", episodes=1, seed=2, workers=1,
                          progress=False)  # fmt: skip
    with TrajectoryDataset.open(path) as dataset:
        stored = dataset[0]
    env = gym.make("kopt_gym/Push-v0", object="polyflap")
    replay = record_push(env, RandomPushPolicy.for_env(env, seed=stored.seed), stored.seed)
    np.testing.assert_array_equal(replay.object_pose, stored.object_pose)


def test_collect_script_writes_dataset_and_plot(tmp_path):
    out = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "collect.py"), "--object", "polyflap",
         "--episodes", "2", "--workers", "1", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    assert '"pushes": 2' in out.stdout
    assert (tmp_path / "push_polyflap.h5").stat().st_size > 1000
    assert (tmp_path / "push_polyflap.png").stat().st_size > 1000
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary files left behind


def test_missing_dataset_names_the_file_and_the_fix(tmp_path):
    with pytest.raises(DatasetError, match="collect.py"):
        TrajectoryDataset.open(tmp_path / "nope.h5")
