"""Record pushes with the data-collection policy into trajectory datasets, on several cores."""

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

from kopt_gym.dataset import DatasetMetadata, Trajectory, TrajectoryWriter
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.io import to_jsonable

__all__ = ["PUSH_ENV_ID", "episode_seed", "record_push", "collect_pushes", "push_dataset_path"]

PUSH_ENV_ID = "kopt_gym/Push-v0"


def episode_seed(seed: int, episode: int, attempt: int = 0) -> int:
    """Reset seed of one episode attempt, independent across (seed, episode, attempt)."""
    return int(np.random.SeedSequence([seed, episode, attempt]).generate_state(1)[0])


def push_dataset_path(out_dir: str | os.PathLike, object_name: str) -> Path:
    """Where :func:`collect_pushes` writes the pushes of one object."""
    return Path(out_dir) / f"push_{object_name}.h5"


def record_push(env: gym.Env, policy, seed: int, options: dict[str, Any] | None = None):
    """Run one push to its end and return it as a :class:`Trajectory` (T = steps + 1 frames).

    ``policy`` has ``reset(obs)`` and ``__call__(obs) -> action`` (e.g.
    :class:`baselines.RandomPushPolicy`); ``None`` with ``options["actions"]`` replays actions.
    """
    options = dict(options or {})
    actions = options.pop("actions", None)
    obs, info = env.reset(seed=seed, options=options)
    frames = [info]
    if policy is not None:
        policy.reset(obs)
    terminated = truncated = False
    step = 0
    while not (terminated or truncated):
        if actions is not None:
            if step >= len(actions):
                break
            action = actions[step]
        else:
            action = policy(obs)
        obs, _, terminated, truncated, info = env.step(action)
        frames.append(info)
        step += 1
    return Trajectory(
        finger_pose=np.stack([f["finger_pose"] for f in frames]),
        object_pose=np.stack([f["object_pose"] for f in frames]),
        tracked_object_pose=np.stack([f["tracked_object_pose"] for f in frames]),
        contact=np.array([f["contact"] for f in frames], dtype=bool),
        object_name=env.unwrapped.object_name,
        physics=frames[0]["physics"],
        seed=seed,
        terminated=bool(terminated),
    )


# Worker state: one env per process, made once.
_WORKER: dict[str, Any] = {}


def _init_worker(env_kwargs: dict[str, Any], policy_kwargs: dict[str, Any]) -> None:
    _WORKER["env"] = gym.make(PUSH_ENV_ID, **env_kwargs)
    _WORKER["policy_kwargs"] = policy_kwargs


def _collect_one(job: tuple[int, int, int, int]) -> tuple[Trajectory, int]:
    """Record episode ``episode``; re-draw (next attempt) pushes that barely touch the object."""
    from baselines.random_push import RandomPushPolicy

    seed, episode, min_contact_frames, max_attempts = job
    env = _WORKER["env"]
    for attempt in range(max_attempts):
        reset_seed = episode_seed(seed, episode, attempt)
        policy = RandomPushPolicy.for_env(env, seed=reset_seed, **_WORKER["policy_kwargs"])
        trajectory = record_push(env, policy, reset_seed)
        if trajectory.contact.sum() >= min_contact_frames:
            return trajectory, attempt
    raise RuntimeError(
        f"episode {episode}: no push in {max_attempts} attempts touched the object for "
        f"{min_contact_frames} frames; lower --min-contact-frames or check the env settings"
    )


def _iter_pushes(
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any],
    policy_kwargs: dict[str, Any],
    workers: int,
    min_contact_frames: int,
    max_attempts: int,
) -> Iterator[tuple[Trajectory, int]]:
    jobs = [(seed, i, min_contact_frames, max_attempts) for i in range(episodes)]
    if workers <= 1:
        _init_worker(env_kwargs, policy_kwargs)
        yield from map(_collect_one, jobs)
        return
    # spawn, not fork: MuJoCo and torch state in the parent must not leak into workers.
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker,
        initargs=(env_kwargs, policy_kwargs),
    ) as pool:  # fmt: skip
        yield from pool.map(_collect_one, jobs, chunksize=max(1, episodes // (4 * workers)))


def collect_pushes(
    out_path: str | os.PathLike,
    object_name: str = "polyflap",
    episodes: int = 60,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    policy_kwargs: dict[str, Any] | None = None,
    workers: int | None = None,
    min_contact_frames: int = 10,
    max_attempts: int = 20,
    progress: bool = True,
) -> Path:
    """Record ``episodes`` random pushes of one object into a dataset file (atomically).

    Episode ``i`` is reproducible from ``(seed, i)`` alone, whatever the number of workers.
    Pushes with fewer than ``min_contact_frames`` frames of finger-object contact are re-drawn
    (the paper's pushes all move the object); the seed actually used is stored per trajectory.
    """
    if episodes < 1:
        raise InvalidArgumentError(f"episodes must be >= 1, got {episodes}")
    env_kwargs = {"object": object_name, **(env_kwargs or {})}
    policy_kwargs = dict(policy_kwargs or {})
    workers = min(workers or os.cpu_count() or 1, episodes)
    # Fail fast in this process on bad kwargs, before starting workers.
    probe = gym.make(PUSH_ENV_ID, **env_kwargs)
    metadata = DatasetMetadata(
        env_id=PUSH_ENV_ID,
        env_kwargs=to_jsonable(env_kwargs),
        dt=float(probe.unwrapped.dt),
        extra={
            "policy": "baselines.RandomPushPolicy",
            "policy_kwargs": to_jsonable(policy_kwargs),
            "seed": seed,
            "min_contact_frames": min_contact_frames,
        },
    )
    probe.close()
    redraws = 0
    with TrajectoryWriter(out_path, metadata) as writer:
        pushes = _iter_pushes(
            episodes, seed, env_kwargs, policy_kwargs, workers, min_contact_frames, max_attempts
        )
        for trajectory, attempt in tqdm(
            pushes, total=episodes, desc=f"collect {object_name}", disable=not progress
        ):
            writer.append(trajectory)
            redraws += attempt
    if progress and redraws:
        tqdm.write(f"{object_name}: re-drew {redraws} pushes that did not touch the object")
    return Path(out_path)
