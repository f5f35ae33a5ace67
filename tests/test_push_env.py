"""Behaviour of the Push env that users of the paper's setting rely on."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import kopt_gym  # noqa: F401  (registers the envs)
from baselines import RandomPushPolicy
from kopt_gym.envs.push.collection import record_push
from kopt_gym.envs.push.env import PUSH_OBJECTS, TABLE_HEIGHT
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.geometry import position_error
from kopt_gym.metrics import penetration_per_frame


def make(**kwargs):
    return gym.make("kopt_gym/Push-v0", **kwargs)


def test_step_is_one_tracker_frame_and_episodes_last_eleven_seconds():
    env = make()
    assert env.unwrapped.dt == pytest.approx(1 / 30)
    assert env.spec.max_episode_steps == 330


@pytest.mark.parametrize("name", list(PUSH_OBJECTS))
def test_objects_rest_on_the_table(name):
    env = make(object=name, tracker_noise_scale=0.0)
    _, info = env.reset(seed=0)
    start = info["object_pose"]
    for _ in range(30):  # finger 10+ cm away: nothing should move
        _, _, terminated, _, info = env.step(np.zeros(3, np.float32))
    assert not terminated
    assert position_error(start, info["object_pose"]) < 1e-3
    assert info["table_penetration_depth"] < 1e-3


def test_unknown_object_lists_the_valid_ones():
    with pytest.raises(InvalidArgumentError, match="polyflap, cylinder, double_cylinder"):
        make(object="teapot")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"reward_type": "shaped"}, "reward_type"),
        ({"max_displacement": -0.01}, "max_displacement"),
        ({"mass_scale_range": (1.5, 0.5)}, "mass_scale_range"),
        ({"approach_distance": (0.01, 0.02)}, "approach_distance"),
        ({"tracker_noise": {"jitter": 1.0}}, "unknown tracker_noise keys"),
        ({"tracker_noise_scale": float("nan")}, "tracker_noise_scale"),
        ({"physics": {"mass": -1.0}}, "mass"),
        ({"physics": {"density": 1.0}}, "unknown physics keys"),
        ({"world": "real"}, "valid worlds: matched, gap"),
        ({"tracker_noise": "perfect"}, "valid presets: none, low, default, high, legacy"),
    ],
)
def test_bad_kwargs_raise_clear_errors(kwargs, match):
    with pytest.raises(InvalidArgumentError, match=match):
        make(**kwargs)


def test_bad_reset_options_raise_clear_errors():
    env = make()
    with pytest.raises(InvalidArgumentError, match="unknown reset options"):
        env.reset(seed=0, options={"finger": [0, 0, 0.45]})
    with pytest.raises(InvalidArgumentError, match="workspace"):
        env.reset(seed=0, options={"finger_position": [3.0, 0.0, 0.45]})
    with pytest.raises(InvalidArgumentError, match="object_pose"):
        env.reset(seed=0, options={"object_pose": [1, 0, 0, 0, 0, 0]})


def test_action_moves_the_finger_by_the_commanded_displacement():
    env = make()
    _, info = env.reset(seed=0, options={"finger_position": [0.3, 0.3, 0.45]})
    start = info["finger_pose"][4:].copy()
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([0.5, 0.0, 0.0], np.float32))
    moved = info["finger_pose"][4:] - start
    expected = 30 * 0.5 * env.unwrapped.max_displacement
    np.testing.assert_allclose(moved, [expected, 0, 0], atol=1e-3)


def test_randomized_physics_is_sampled_applied_and_reported():
    env = make(randomize_physics=True)
    base = env.unwrapped
    seen = []
    for seed in range(4):
        _, info = env.reset(seed=seed)
        physics = info["physics"]
        low, high = base.mass_scale_range
        assert low * base.default_physics["mass"] <= physics["mass"]
        assert physics["mass"] <= high * base.default_physics["mass"]
        assert base.friction_range[0] <= physics["friction"] <= base.friction_range[1]
        assert np.abs(physics["com"]).max() <= base.com_offset_range
        assert base.model.body_mass[base._object_body] == pytest.approx(physics["mass"])
        seen.append(physics["mass"])
    assert len(set(seen)) == 4
    _, info = make().reset(seed=0)
    assert info["physics"]["mass"] == pytest.approx(base.default_physics["mass"])


def test_physics_reset_option_replays_exact_parameters():
    env = make(randomize_physics=True)
    _, info = env.reset(seed=0, options={"physics": {"mass": 0.05, "friction": 0.7}})
    assert info["physics"]["mass"] == pytest.approx(0.05)
    assert info["physics"]["friction"] == pytest.approx(0.7)


def test_physics_parameters_reach_the_simulation():
    def final_pose(physics: dict) -> np.ndarray:
        env = make(object="polyflap", tracker_noise_scale=0.0, physics=physics)
        _, info = env.reset(seed=1, options={"object_pose": [1, 0, 0, 0, 0, 0, 0.45],
                                              "finger_position": [0.1, 0.02, 0.43]})  # fmt: skip
        for _ in range(150):
            _, _, _, _, info = env.step(np.array([-0.3, 0.0, 0.0], np.float32))
        return info["object_pose"]

    default = final_pose({})
    assert np.linalg.norm(default[4:6]) > 0.05  # the finger hit the flap and pushed it
    assert position_error(default, final_pose({"friction": 0.1})) > 1e-3
    assert position_error(default, final_pose({"com": [-0.02, 0.02, 0.0]})) > 1e-3


def test_object_pushed_off_the_table_terminates_the_episode():
    env = make(object="cylinder", tracker_noise_scale=0.0)
    env.reset(seed=0, options={"object_pose": [0.7071, 0, 0, 0.7071, 0.44, 0.0, 0.435],
                               "finger_position": [0.38, 0.0, 0.42]})  # fmt: skip
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and not truncated
    assert info["object_pose"][4] > 0.5 or info["object_pose"][6] < TABLE_HEIGHT - 0.05


def test_compute_reward_is_batch_safe_and_matches_step():
    env = make(reward_type="sparse", distance_threshold=0.03)
    obs, _ = env.reset(seed=0)
    goals = np.stack([obs["desired_goal"], obs["achieved_goal"]])
    achieved = np.stack([obs["achieved_goal"]] * 2)
    rewards = env.unwrapped.compute_reward(achieved, goals, [{}, {}])
    assert rewards.shape == (2,)
    assert rewards[1] == 0.0
    obs, reward, _, _, info = env.step(np.zeros(3, np.float32))
    assert reward == env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    dense = make(reward_type="dense")
    obs, _ = dense.reset(seed=0)
    assert dense.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], {}) < 0


def test_observation_holds_the_tracked_not_the_true_pose():
    env = make()
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs["observation"][7:14], info["tracked_object_pose"])
    assert not np.allclose(info["tracked_object_pose"], info["object_pose"])
    exact = make(tracker_noise_scale=0.0)
    obs, info = exact.reset(seed=0)
    np.testing.assert_allclose(obs["observation"][7:14], info["object_pose"], atol=1e-12)


def _contact_penetration_share(env, pushes: int, key: str) -> float:
    checker = env.unwrapped.collision_checker()
    depths = []
    for seed in range(pushes):
        policy = RandomPushPolicy.for_env(env, seed=seed)
        traj = record_push(env, policy, seed)
        poses = getattr(traj, key)
        stats = penetration_per_frame(checker, poses, traj.finger_pose[:, 4:])
        worst = np.maximum(stats.finger_object_mm, stats.object_table_mm)
        depths.append(worst[traj.contact])
    depths = np.concatenate(depths)
    assert depths.size > 100, "the pushes should touch the object"
    return float(np.mean(depths > 1.0))


def test_default_tracker_makes_contact_frames_interpenetrate():
    """The paper's Fig. 2 problem: tracked poses sink into the finger or the table."""
    env = make(object="polyflap")
    tracked = _contact_penetration_share(env, pushes=4, key="tracked_object_pose")
    true = _contact_penetration_share(env, pushes=4, key="object_pose")
    assert tracked > 0.3, f"only {tracked:.0%} of contact frames interpenetrate by > 1 mm"
    assert true < 0.02, f"the simulation itself interpenetrates in {true:.0%} of contact frames"


def test_her_replay_buffer_trains_on_the_env():
    from stable_baselines3 import SAC, HerReplayBuffer

    env = make(max_episode_steps=40)
    model = SAC(
        "MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=100, batch_size=32, buffer_size=2000, seed=0, device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    )  # fmt: skip
    model.learn(total_timesteps=400)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (3,) and np.isfinite(action).all()


@pytest.mark.parametrize("name", list(PUSH_OBJECTS))
def test_gap_world_objects_rest_on_the_table_and_differ_from_the_nominal_model(name):
    gap = make(object=name, world="gap", tracker_noise="none")
    nominal = make(object=name, tracker_noise="none")
    _, info = gap.reset(seed=0)
    start = info["object_pose"]
    for _ in range(30):
        _, _, terminated, _, info = gap.step(np.zeros(3, np.float32))
    assert not terminated
    assert position_error(start, info["object_pose"]) < 3e-3  # settles by at most mm
    assert info["table_penetration_depth"] < 2e-3  # softer contacts sink a little deeper
    model_gap, model_nominal = gap.unwrapped.model, nominal.unwrapped.model
    geoms = gap.unwrapped._object_geoms
    # the reality gap: other contact softness and torsional friction than the nominal model
    assert np.all(model_gap.geom_solref[geoms, 0] > model_nominal.geom_solref[
        nominal.unwrapped._object_geoms, 0].max())  # fmt: skip
    assert np.all(model_gap.geom_friction[geoms, 1] > 0.01)


def test_gap_world_patchy_friction_follows_the_episode_friction():
    env = make(object="cylinder", world="gap", tracker_noise="none", physics={"friction": 0.5})
    env.reset(seed=0)
    base = env.unwrapped
    friction = base.model.geom_friction[base._object_geoms, 0]
    np.testing.assert_allclose(friction, 0.5 * np.array([1.25, 1.0, 0.75]))
    assert base.default_physics["friction"] == pytest.approx(0.4)  # the nominal coefficient


def test_same_push_differs_between_worlds():
    """The gap changes the outcome of the same push (what the physics baseline cannot fit)."""
    ends = {}
    for world in ("matched", "gap"):
        env = make(object="cylinder", world=world, tracker_noise="none")
        policy = RandomPushPolicy.for_env(env, seed=1)
        ends[world] = record_push(env, policy, seed=1).object_pose[-1]
    assert position_error(ends["matched"], ends["gap"]) > 0.01


def test_tracker_preset_by_name_reaches_the_env():
    exact = make(tracker_noise="none")
    _, info = exact.reset(seed=0)
    np.testing.assert_array_equal(info["tracked_object_pose"], info["object_pose"])
    noisy = make(tracker_noise="high")
    _, info = noisy.reset(seed=0)
    assert position_error(info["tracked_object_pose"], info["object_pose"]) > 0.0
