"""Collect (joints, object pose) pairs of the Shadow hand under random motions, on all cores.

Episode ``i`` runs :class:`baselines.RandomHandPolicy` in ``kopt_gym/ShadowHandTrack-v0`` from a
reset seed derived from ``(seed, i)`` alone, so a run is the same whatever the number of
workers, and an interrupted run resumes after its last complete episode with the same result.
Rows stream to disk through :class:`kopt_gym.hand_pairs.PairWriter` (memory stays O(chunk)).
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from kopt_gym.collection import episode_seed
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.hand_pairs import PairMetadata, PairWriter

__all__ = ["HAND_ENV_ID", "record_hand_episode", "collect_hand_pairs"]

HAND_ENV_ID = "kopt_gym/ShadowHandTrack-v0"


def record_hand_episode(env: gym.Env, policy, seed: int, steps: int):
    """One episode: joint angles ``(T+1, 24)`` (rad) and object poses ``(T+1, 7)`` (world).

    Stops after ``steps`` steps or when the object falls (then T < steps).
    """
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    joints, poses = [info["joint_angles"]], [info["object_pose"]]
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if terminated:  # the object left the palm: this step's pair is no longer "in hand"
            break
        joints.append(info["joint_angles"])
        poses.append(info["object_pose"])
        if truncated:
            break
    return np.asarray(joints), np.asarray(poses)


_WORKER: dict[str, Any] = {}


def _init_worker(env_kwargs: dict[str, Any], steps: int) -> None:
    # No TimeLimit: episode length is the collector's `steps`.
    _WORKER["env"] = gym.make(HAND_ENV_ID, max_episode_steps=None, **env_kwargs)
    _WORKER["steps"] = steps


def _episode(job: tuple[int, int]) -> tuple[int, np.ndarray, np.ndarray]:
    from baselines.random_hand import RandomHandPolicy

    seed, index = job
    env = _WORKER["env"]
    reset_seed = episode_seed(seed, index)
    policy = RandomHandPolicy.for_env(env, seed=reset_seed)
    joints, poses = record_hand_episode(env, policy, reset_seed, _WORKER["steps"])
    return index, joints, poses


def _episodes(first: int, seed: int, env_kwargs, steps: int, workers: int) -> Iterator:
    jobs = ((seed, i) for i in range(first, 2**62))
    if workers <= 1:
        _init_worker(env_kwargs, steps)
        yield from map(_episode, jobs)
        return
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker, initargs=(env_kwargs, steps)
    ) as pool:
        # Bounded look-ahead keeps the order (for reproducibility) without an unbounded queue.
        pending = [pool.submit(_episode, next(jobs)) for _ in range(4 * workers)]
        while True:
            future = pending.pop(0)
            pending.append(pool.submit(_episode, next(jobs)))
            yield future.result()


def collect_hand_pairs(
    out_path: str | os.PathLike,
    pairs: int = 1_000_000,
    object_name: str = "egg",
    episode_steps: int = 100,
    seed: int = 0,
    workers: int | None = None,
    resume: bool = True,
    progress: bool = True,
) -> dict[str, float]:
    """Collect at least ``pairs`` consecutive-step pairs into ``out_path`` (atomic on finish).

    Returns counts and the measured pairs per second of this call.
    """
    import time

    if pairs < 1 or episode_steps < 1:
        raise InvalidArgumentError("pairs and episode_steps must be >= 1")
    env_kwargs = {"object": object_name}
    probe = gym.make(HAND_ENV_ID, **env_kwargs)  # fail fast on bad kwargs
    dt = float(probe.unwrapped.dt)
    probe.close()
    metadata = PairMetadata(env_id=HAND_ENV_ID, env_kwargs={**env_kwargs,
                            "episode_steps": episode_steps, "policy": "RandomHandPolicy"},
                            dt=dt, seed=seed)  # fmt: skip
    workers = max(1, workers or os.cpu_count() or 1)
    start = time.perf_counter()
    with PairWriter(out_path, metadata, resume=resume) as writer:
        done_rows, first = writer.completed_rows, writer.completed_episodes
        bar = tqdm(total=pairs, initial=min(done_rows, pairs), unit="pair", unit_scale=True,
                   desc=f"collect {object_name} pairs", disable=not progress)  # fmt: skip
        new_rows = 0
        if writer.rows < pairs:
            for index, joints, poses in _episodes(first, seed, env_kwargs, episode_steps,
                                                  workers):  # fmt: skip
                n = len(joints) - 1
                if n > 0:
                    writer.append(joints[:-1], joints[1:], poses[:-1], poses[1:], index,
                                  np.arange(1, n + 1, dtype=np.int32))  # fmt: skip
                writer.end_episode()
                new_rows += n
                bar.update(n)
                if writer.rows >= pairs:
                    break
        bar.close()
        total_rows, episodes = writer.rows, writer.completed_episodes
    elapsed = time.perf_counter() - start
    return {
        "pairs": total_rows,
        "episodes": episodes,
        "new_pairs": new_rows,
        "seconds": elapsed,
        "pairs_per_s": new_rows / elapsed if elapsed > 0 else float("nan"),
        "path": str(Path(out_path)),
    }
