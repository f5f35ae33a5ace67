"""Checks every registered kopt-gym env passes; new envs are covered by being registered."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import kopt_gym
from kopt_gym.paths import ASSETS_DIR

ENV_IDS = sorted(i for i in gym.registry if i.startswith("kopt_gym/"))
SCENES = sorted(ASSETS_DIR.rglob("scene*.xml"))


def test_registry_lists_kopt_gym_envs():
    assert set(kopt_gym.ENV_IDS) == set(ENV_IDS)
    assert "kopt_gym/Push-v0" in ENV_IDS


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_env_checker(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped, skip_render_check=True)
    assert [str(w.message) for w in caught] == []
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_env_checker(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env.unwrapped, warn=True)
    assert [str(w.message) for w in caught] == []
    env.close()


def _rollout(env, seed: int, steps: int) -> list:
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    frames = [(obs, info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        frames.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return frames


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_rollout(env_id):
    first = _rollout(gym.make(env_id), seed=7, steps=60)
    second = _rollout(gym.make(env_id), seed=7, steps=60)
    _assert_same(first, second)
    other = _rollout(gym.make(env_id), seed=8, steps=60)
    assert not np.array_equal(first[-1][0]["observation"], other[-1][0]["observation"])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_pickled_env_reproduces_rollout(env_id):
    env = gym.make(env_id)
    clone = pickle.loads(pickle.dumps(env))
    _assert_same(_rollout(env, seed=3, steps=20), _rollout(clone, seed=3, steps=20))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_one_second_of_random_actions_leaves_no_mujoco_warning(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    steps = int(round(1.0 / env.unwrapped.dt))
    for _ in range(steps):
        env.step(env.action_space.sample())
    assert env.unwrapped.data.warning.number.sum() == 0


@pytest.mark.parametrize("scene", SCENES, ids=lambda p: str(p.relative_to(ASSETS_DIR)))
def test_every_scene_loads_and_steps_without_warnings(scene):
    model = mujoco.MjModel.from_xml_path(str(scene))
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    rng = np.random.default_rng(0)
    steps = int(round(1.0 / model.opt.timestep))
    for _ in range(10):
        data.ctrl[:] = rng.uniform(-0.2, 0.2, model.nu)
        mujoco.mj_step(model, data, nstep=steps // 10)
    assert data.warning.number.sum() == 0
    assert np.isfinite(data.qpos).all()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_rgb_array_rendering_headless(env_id):
    env = gym.make(env_id, render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (120, 160, 3)
    assert frame.dtype == np.uint8
    assert frame.std() > 5  # an image, not a blank buffer


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_step_rejects_nan_and_wrong_shape_actions(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    shape = env.action_space.shape
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(shape, np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((shape[0] + 1,), dtype=np.float32))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_rgbd_tuple_rendering_headless(env_id):
    """Gymnasium's MuJoCo v5 render modes, all declared: ``rgbd_tuple`` is (rgb, depth)."""
    env = gym.make(env_id)
    assert {"rgb_array", "depth_array", "rgbd_tuple", "human"} <= set(
        env.unwrapped.metadata["render_modes"]
    )
    env.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an undeclared render mode warns in gymnasium.make
        env = gym.make(env_id, render_mode="rgbd_tuple", width=160, height=120)
    env.reset(seed=0)
    rgb, depth = env.render()
    env.close()
    assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8
    assert depth.shape == (120, 160) and np.issubdtype(depth.dtype, np.floating)
    assert rgb.std() > 5 and depth.std() > 0  # an image with depth, not blank buffers
