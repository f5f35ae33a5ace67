"""RL baselines: configs, a smoke training that checkpoints and resumes, the trained policy
loads, runs and records video, the benchmark's policies and statistics, and RL Zoo's own CLI
on our hyperparameter file. (Learning itself is measured by scripts/bench_rl.py.)"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("sb3_contrib")
pytest.importorskip("yaml")

from baselines.goal_push import GoalPushPolicy  # noqa: E402
from baselines.rl import benchmark  # noqa: E402
from baselines.rl.config import (  # noqa: E402
    CONFIG_DIR,
    RLExperiment,
    _zoo_value,
    experiment_ids,
    load_experiment,
)
from baselines.rl.training import (  # noqa: E402
    load_policy,
    read_eval_log,
    record_video,
    train,
)
from kopt_gym.errors import CheckpointError, InvalidArgumentError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _tiny(exp: RLExperiment, **hyperparams) -> RLExperiment:
    """The experiment shrunk to a smoke run: updates from step 100, evaluations of 2 episodes."""
    params = {**exp.hyperparams, "learning_starts": 100, "buffer_size": 5000, **hyperparams}
    return dataclasses.replace(
        exp, hyperparams=params, eval_freq=200, eval_episodes=2, checkpoint_freq=200
    )


def test_every_configured_env_is_registered_and_its_config_resolves():
    ids = experiment_ids()
    assert "kopt_gym/PushGoal-v0" in ids
    for env_id in ids:
        exp = load_experiment(env_id)
        assert env_id in gym.registry
        kwargs = exp.algo_kwargs()
        assert "n_timesteps" not in kwargs and "normalize" not in kwargs
        if exp.off_policy and "replay_buffer_class" in kwargs:
            assert kwargs["replay_buffer_class"].__name__ == "HerReplayBuffer"
            assert isinstance(kwargs["replay_buffer_kwargs"], dict)


def test_push_goal_task_is_short_with_goals_near_the_object():
    env = gym.make("kopt_gym/PushGoal-v0")
    assert env.spec.max_episode_steps == 50
    assert gym.make("kopt_gym/Push-v0").spec.max_episode_steps == 330  # the paper's push stays
    cone = env.unwrapped.goal_cone
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        ahead = obs["desired_goal"] - info["object_pose"][4:6]
        assert 0.06 - 1e-9 <= np.linalg.norm(ahead) <= 0.12 + 1e-9
        push = info["object_pose"][4:6] - info["finger_pose"][4:6]  # finger -> object
        cos = ahead @ push / np.linalg.norm(ahead) / np.linalg.norm(push)
        assert cos >= np.cos(cone) - 1e-9  # the goal lies ahead of the object
        assert not info["is_success"]
    obs, _ = env.reset(seed=0, options={"goal": [0.2, -0.1]})
    np.testing.assert_array_equal(obs["desired_goal"], [0.2, -0.1])
    with pytest.raises(InvalidArgumentError, match="goal_cone"):
        gym.make("kopt_gym/PushGoal-v0", goal_cone=4.0)


def test_zoo_strings_are_parsed_as_literals_only():
    value = "dict(goal_selection_strategy='future', n_sampled_goal=4, net_arch=[64, 64])"
    assert _zoo_value("k", value) == {
        "goal_selection_strategy": "future", "n_sampled_goal": 4, "net_arch": [64, 64]
    }  # fmt: skip
    assert _zoo_value("k", {"a": 1}) == {"a": 1}
    with pytest.raises(InvalidArgumentError, match="literal"):
        _zoo_value("policy_kwargs", "dict(activation_fn=__import__('os').system('true'))")


def test_unknown_env_and_bad_keys_are_clear_errors(tmp_path):
    with pytest.raises(InvalidArgumentError, match="configured"):
        load_experiment("kopt_gym/Nope-v0")
    (tmp_path / "experiments.yml").write_text("kopt_gym/PushGoal-v0:\n  algo: sac\n  evalfreq: 1\n")
    with pytest.raises(InvalidArgumentError, match="valid keys"):
        load_experiment("kopt_gym/PushGoal-v0", tmp_path / "experiments.yml")


@pytest.mark.slow
def test_smoke_training_checkpoints_resumes_and_the_policy_runs(tmp_path):
    exp = _tiny(load_experiment("kopt_gym/PushGoal-v0"))
    run = tmp_path / "run"
    first = train(exp, run, seed=0, total_timesteps=300, progress=False)
    assert first.timesteps == 300
    state = json.loads((run / "checkpoint.json").read_text())
    assert state["timesteps"] == 300 and (run / state["files"]["replay_buffer"]).is_file()
    with pytest.raises(CheckpointError, match="--resume"):
        train(exp, run, seed=0, total_timesteps=500, progress=False)
    second = train(exp, run, seed=0, total_timesteps=500, resume=True, progress=False)
    assert second.timesteps == 500 and second.wall_s > first.wall_s
    rows = read_eval_log(run / "eval.csv")
    assert [r["timesteps"] for r in rows] == [200, 400]  # one log across both sessions
    assert all(0.0 <= r["success_rate"] <= 1.0 for r in rows)
    assert (run / "learning_curve.png").stat().st_size > 0
    # SB3's CSV log; its column order is whichever keys were logged first (eval or training)
    header = (run / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"time/total_timesteps", "train/critic_loss"} <= set(header)

    policy = load_policy(run, exp)
    env = gym.make(exp.env_id)
    obs, _ = env.reset(seed=1)
    action = policy(obs)
    assert env.action_space.contains(action)
    env.close()
    videos = record_video(run, exp, tmp_path / "videos", episodes=1, width=96, height=72)
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["tqc", "ppo"])
def test_other_algorithms_train_in_process(tmp_path, algo):
    base = load_experiment("kopt_gym/PushGoal-v0")
    if algo == "tqc":
        exp = _tiny(load_experiment_with_algo(base, "tqc"))
    else:  # PPO: on-policy, no replay buffer; the same config machinery
        exp = dataclasses.replace(
            base, algo="ppo", eval_freq=200, eval_episodes=1, checkpoint_freq=200,
            hyperparams={"n_timesteps": 256, "policy": "MultiInputPolicy", "n_envs": 1,
                         "n_steps": 128, "batch_size": 64, "n_epochs": 1},
        )  # fmt: skip
    result = train(exp, tmp_path, seed=0, total_timesteps=256, progress=False, subprocess=False)
    assert result.timesteps >= 256
    assert load_policy(tmp_path, exp)(gym.make(exp.env_id).reset(seed=0)[0]).shape == (3,)


def load_experiment_with_algo(exp: RLExperiment, algo: str) -> RLExperiment:
    import yaml

    zoo = yaml.safe_load((CONFIG_DIR / "hyperparams" / f"{algo}.yml").read_text())
    return dataclasses.replace(exp, algo=algo, hyperparams=zoo[exp.env_id])


def test_scripted_push_beats_random_actions_on_held_out_episodes():
    exp = load_experiment("kopt_gym/PushGoal-v0")
    seeds = [benchmark.HELD_OUT_SEED + i for i in range(30)]
    factories = benchmark.policy_factories(exp, learned=None)
    assert set(factories) == {"random", "scripted"}
    scripted = benchmark.episode_successes(exp, factories["scripted"], seeds)
    random = benchmark.episode_successes(exp, factories["random"], seeds)
    assert scripted.mean() > random.mean() + 0.1
    again = benchmark.episode_successes(exp, factories["scripted"], seeds)
    np.testing.assert_array_equal(scripted, again)  # seeded: the same episodes, same outcome


def test_compare_pairs_episodes():
    learned = np.array([1] * 40 + [0] * 60, bool)
    other = np.array([0] * 100, bool)
    out = benchmark.compare({"learned": learned, "random": other}, rng=0)
    assert out["rate"] == {"learned": 0.4, "random": 0.0}
    lo, hi = out["ci95"]["learned"]
    assert lo < 0.4 < hi
    assert out["paired"]["random"]["learned_only"] == 40 and out["paired"]["random"]["p"] < 1e-9


def test_goal_push_policy_rejects_bad_speeds():
    with pytest.raises(InvalidArgumentError, match="speed_range"):
        GoalPushPolicy(max_displacement=0.01, dt=1 / 30, speed_range=(0.1, 0.5))


@pytest.mark.slow
def test_rl_zoo_trains_from_our_hyperparameter_file(tmp_path):
    """`python -m rl_zoo3.train --gym-packages kopt_gym ... -conf baselines/rl/hyperparams/...`"""
    pytest.importorskip("rl_zoo3")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.train", "--algo", "sac", "--gym-packages", "kopt_gym",
         "--env", "kopt_gym/PushGoal-v0", "-conf", str(CONFIG_DIR / "hyperparams" / "sac.yml"),
         "-n", "200", "--eval-freq", "-1", "--log-folder", str(tmp_path), "-params",
         "learning_starts:100", "n_envs:1"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert list(tmp_path.glob("sac/kopt_gym-PushGoal-v0_1/kopt_gym-PushGoal-v0.zip"))
