"""The scripted reference policy solves a slow handover (needs mink: the [baselines] extra)."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import kopt_gym  # noqa: F401  (registers the envs)
from kopt_gym import geometry
from kopt_gym.envs.handover import robot
from kopt_gym.errors import InvalidArgumentError

pytest.importorskip("mink")

from baselines.handover_benchmark import (  # noqa: E402
    MOTION_SETTINGS,
    run_cell,
    summarize_cell,
)
from baselines.scripted_handover import ScriptedHandoverPolicy, top_grasp_poses  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("control", ["delta", "absolute"])
def test_scripted_policy_takes_a_slowly_moving_can(control):
    env = gym.make("kopt_gym/Handover-v0", object="can", motion="random", speed=0.03,
                   control=control)  # fmt: skip
    policy = ScriptedHandoverPolicy(env)
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        policy.reset(obs, info)
        released_at = None
        while True:
            obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
            if info["released"] and released_at is None:
                released_at = info["time"]
                # the person let go only once both fingers held the object
                assert info["contacts"]["left_finger_object"]
                assert info["contacts"]["right_finger_object"]
            if terminated or truncated:
                break
        assert info["outcome"] == "success" and info["is_success"], (control, seed)
        # held for the 2 s after the release, and the object is still between the fingers
        assert info["time"] - released_at == pytest.approx(2.0, abs=env.unwrapped.dt)
        assert geometry.position_error(info["tool_pose"], info["object_pose"]) < 0.08
        assert policy.history[-3:] == ["approach", "close", "hold"]


def _jaw_forces(env) -> np.ndarray:
    """(2,) N: the normal force each finger presses the object with."""
    model, data = env.model, env.data
    fingers = [model.body(f"robot/{name}").id for name in robot.FINGER_BODIES]
    obj = model.body("object").id
    forces, wrench = np.zeros(2), np.zeros(6)
    for i in range(data.ncon):
        bodies = model.geom_bodyid[[data.contact[i].geom1, data.contact[i].geom2]]
        for k, finger in enumerate(fingers):
            if finger in bodies and obj in bodies:
                mujoco.mj_contactForce(model, data, i, wrench)
                forces[k] += wrench[0]
    return forces


@pytest.mark.slow
@pytest.mark.parametrize("grasp_force", [30.0, 70.0])
def test_the_closed_jaws_squeeze_with_the_grasp_force(grasp_force):
    env = gym.make("kopt_gym/Handover-v0", object="can", motion="random", speed=0.03,
                   grasp_force=grasp_force)  # fmt: skip
    policy = ScriptedHandoverPolicy(env)
    obs, info = env.reset(seed=0)
    policy.reset(obs, info)
    forces = []
    while True:
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        if info["released"]:
            forces.append(_jaw_forces(env.unwrapped))
        if terminated or truncated:
            break
    assert info["outcome"] == "success"
    # each jaw presses with the grasp force while the arm holds the object (the last second)
    held = np.array(forces[-30:])
    np.testing.assert_allclose(np.median(held, axis=0), grasp_force, rtol=0.15)


@pytest.mark.slow
def test_staging_the_swing_to_the_pregrasp_saves_a_handover_a_finger_would_spoil():
    # episode 9 of the blue jug: the straight swing to the pre-grasp sweeps a finger into the
    # jug at 0.9 s, the stiff finger drags it, and the arm ends up touching the person's hand
    env = gym.make("kopt_gym/Handover-v0", object="blue_jug", motion="random",
                   **MOTION_SETTINGS["random"])  # fmt: skip
    outcomes, touching = {}, {}
    for staging in (0.0, 0.1):
        policy = ScriptedHandoverPolicy(env, staging_distance=staging)
        obs, info = env.reset(seed=9)
        policy.reset(obs, info)
        touching[staging] = 0  # steps of the first 3 s with a finger on the object
        while True:
            obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
            contacts = info["contacts"]
            touched = contacts["left_finger_object"] or contacts["right_finger_object"]
            touching[staging] += int(touched and info["time"] <= 3.0)
            if terminated or truncated:
                break
        outcomes[staging] = info["outcome"]
    assert outcomes[0.0] != "success" and outcomes[0.1] == "success", outcomes
    assert touching[0.1] < touching[0.0]
    with pytest.raises(InvalidArgumentError, match="staging_distance"):
        ScriptedHandoverPolicy(env, staging_distance=-0.1)


@pytest.mark.slow
def test_opening_the_gripper_after_the_release_drops_the_object():
    env = gym.make("kopt_gym/Handover-v0", object="can", motion="random", speed=0.03)
    policy = ScriptedHandoverPolicy(env)
    obs, info = env.reset(seed=0)
    policy.reset(obs, info)
    released_at = None
    while True:
        action = policy.act(obs, info)
        if info["released"]:
            released_at = info["time"] if released_at is None else released_at
            action[7] = 1.0  # open the gripper: the person has already let go
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert released_at is not None
    assert info["outcome"] == "dropped" and not info["is_success"]
    assert info["time"] - released_at < 1.0  # long before the 2 s hold would have passed


@pytest.mark.slow
def test_benchmark_cell_counts_outcomes():
    episodes = run_cell("big_can", "track_translate", seeds=[0, 1], env_kwargs={"speed": 0.05})
    summary = summarize_cell(episodes)
    assert summary["episodes"] == 2
    assert sum(summary["outcomes"].values()) == 2
    assert summary["success_rate"] == summary["outcomes"]["success"] / 2
    low, high = summary["success_ci95"]
    assert 0 <= low <= summary["success_rate"] <= high <= 1


def test_top_grasps_straddle_the_object_and_point_down_its_axis():
    for name in ("can", "lego_toy", "blue_jug"):
        grasps = top_grasp_poses(name)
        assert grasps.shape == (2, 7)
        axes = geometry.as_rotation(grasps[:, :4]).as_matrix()
        np.testing.assert_allclose(axes[:, :, 2], [[0, 0, -1], [0, 0, -1]], atol=1e-12)
        np.testing.assert_allclose(np.abs(axes[:, 1, 1]), 1.0)  # jaws along the object's y
    with pytest.raises(InvalidArgumentError, match="no scripted grasp"):
        top_grasp_poses("teapot")
    with pytest.raises(InvalidArgumentError, match="Handover-v0"):
        ScriptedHandoverPolicy(gym.make("kopt_gym/Push-v0"))
