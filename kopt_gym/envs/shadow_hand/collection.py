"""Collect (joints, object pose) pairs of the Shadow hand under random motions, on all cores
(a local process pool) or on Ray (a local Ray instance or a cluster).

Episode ``i`` runs :class:`baselines.RandomHandPolicy` in ``kopt_gym/ShadowHandTrack-v0`` from a
reset seed derived from ``(seed, i)`` alone, so a run is the same whatever the backend and the
number of workers, an interrupted run resumes after its last complete episode with the same
result, and an episode lost with a killed Ray worker is collected again identically. Rows
stream to disk through :class:`kopt_gym.envs.shadow_hand.pairs.PairWriter` (memory stays O(chunk)).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from kopt_gym.envs.push.collection import episode_seed
from kopt_gym.envs.shadow_hand.pairs import EXTRA_FIELDS, TOUCH_FIELD, PairMetadata, PairWriter
from kopt_gym.errors import InvalidArgumentError

__all__ = [
    "HAND_ENV_ID",
    "record_hand_episode",
    "collect_hand_pairs",
    "CollectionProgress",
    "HandEpisodeWorker",
    "collection_scaling",
]

HAND_ENV_ID = "kopt_gym/ShadowHandTrack-v0"


def record_hand_episode(env: gym.Env, policy, seed: int, steps: int) -> dict[str, np.ndarray]:
    """One episode of T+1 frames: ``joints`` ``(T+1, 24)`` rad, ``velocities`` ``(T+1, 24)``
    rad/s, ``targets`` ``(T+1, 20)`` rad (row t: the actuator targets in force during the step
    into frame t; row 0: those of the reset), ``poses`` ``(T+1, 7)`` (object, world) and, from
    an env with ``touch_sensors=True``, ``touch`` ``(T+1, 97)`` N.

    Stops after ``steps`` steps or when the object falls (then T < steps).
    """
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    frames = [info]
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if terminated:  # the object left the palm: this step's pair is no longer "in hand"
            break
        frames.append(info)
        if truncated:
            break
    keys = [("joints", "joint_angles"), ("velocities", "joint_velocities"),
            ("targets", "actuator_targets"), ("poses", "object_pose")]  # fmt: skip
    if "touch" in info:
        keys.append(("touch", "touch"))
    return {name: np.asarray([f[key] for f in frames]) for name, key in keys}


def _episode_pairs(episode: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The T consecutive-step pairs of an episode, as :meth:`PairWriter.append` arguments."""
    j, v, p = episode["joints"], episode["velocities"], episode["poses"]
    pairs = dict(joints_prev=j[:-1], joints=j[1:], object_prev=p[:-1], object=p[1:],
                 velocities_prev=v[:-1], velocities=v[1:], targets=episode["targets"][1:],
                 step=np.arange(1, len(j), dtype=np.int32))  # fmt: skip
    if "touch" in episode:
        pairs["touch"] = episode["touch"][1:]
    return pairs


class HandEpisodeWorker:
    """Runs hand episodes in one process: episode ``i`` of run ``seed`` starts from the reset
    seed ``episode_seed(seed, i)`` with a :class:`RandomHandPolicy` seeded alike, so its rows
    depend on ``(seed, i)`` only (not on the worker, the backend or a restart)."""

    def __init__(self, env_kwargs: dict[str, Any], steps: int) -> None:
        import kopt_gym  # noqa: F401  (registers the env in a fresh Ray worker process)

        # No TimeLimit: episode length is the collector's `steps`.
        self.env = gym.make(HAND_ENV_ID, max_episode_steps=None, **env_kwargs)
        self.steps = int(steps)

    def episode(self, job: tuple[int, int]) -> tuple[int, dict[str, np.ndarray]]:
        from baselines.random_hand import RandomHandPolicy

        seed, index = job
        reset_seed = episode_seed(seed, index)
        policy = RandomHandPolicy.for_env(self.env, seed=reset_seed)
        return index, record_hand_episode(self.env, policy, reset_seed, self.steps)

    def episodes(self, job: tuple[int, int, int]) -> list[tuple[int, dict[str, np.ndarray]]]:
        """``count`` consecutive episodes from ``first`` (one Ray task: fewer round trips)."""
        seed, first, count = job
        return [self.episode((seed, i)) for i in range(first, first + count)]


_WORKER: dict[str, HandEpisodeWorker] = {}


def _init_worker(env_kwargs: dict[str, Any], steps: int) -> None:
    _WORKER["worker"] = HandEpisodeWorker(env_kwargs, steps)


def _episode(job: tuple[int, int]) -> tuple[int, dict[str, np.ndarray]]:
    return _WORKER["worker"].episode(job)


@dataclasses.dataclass
class CollectionProgress:
    """What a collector has written so far; given to ``collect_hand_pairs(callback=...)``."""

    pairs: int
    episodes: int
    restarts: int
    worker_pids: Callable[[], list[int]]  # process ids of the live workers (Ray only)


def _local_episodes(first: int, seed: int, env_kwargs, steps: int, workers: int) -> Iterator:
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


def _ray_episodes(pool, first: int, seed: int, per_task: int) -> Iterator:
    jobs = ((seed, i, per_task) for i in range(first, 2**62, per_task))
    for chunk in pool.imap("episodes", jobs):
        yield from chunk


def collect_hand_pairs(
    out_path: str | os.PathLike,
    pairs: int = 1_000_000,
    object_name: str = "egg",
    episode_steps: int = 100,
    seed: int = 0,
    workers: int | None = None,
    resume: bool = True,
    progress: bool = True,
    backend: str = "local",
    ray_address: str | None = None,
    episodes_per_task: int = 10,
    callback: Callable[[CollectionProgress], None] | None = None,
    touch_sensors: bool = False,
) -> dict[str, Any]:
    """Collect at least ``pairs`` consecutive-step pairs into ``out_path`` (atomic on finish).

    Episodes are written whole, in index order, with joint velocities and actuator targets
    (:data:`kopt_gym.envs.shadow_hand.pairs.EXTRA_FIELDS`); the file is the same for every
    backend and number of workers.

    Args:
        touch_sensors: run the env with Gym's touch sensors and store them (``touch``, N); the
            episodes are the same as without (the sensors do not change the dynamics).
        backend: ``"local"`` (a process pool on this machine, the default) or ``"ray"``
            (:class:`kopt_gym.distributed.RayPool` actors; a killed worker's episodes are
            collected again by a fresh one, and written once).
        ray_address: None starts a local Ray instance; else the cluster to join.
        episodes_per_task: episodes per Ray task.
        callback: called with a :class:`CollectionProgress` after every written episode.

    Returns counts, the measured pairs per second of this call (``pairs_per_s``; and
    ``steady_pairs_per_s``, timed from when every worker is ready) and Ray's ``restarts``.
    """
    if pairs < 1 or episode_steps < 1 or episodes_per_task < 1:
        raise InvalidArgumentError("pairs, episode_steps and episodes_per_task must be >= 1")
    if backend not in ("local", "ray"):
        raise InvalidArgumentError(f"backend={backend!r}; use 'local' or 'ray'")
    env_kwargs: dict[str, Any] = {"object": object_name}
    if touch_sensors:
        env_kwargs["touch_sensors"] = True
    probe = gym.make(HAND_ENV_ID, **env_kwargs)  # fail fast on bad kwargs
    dt = float(probe.unwrapped.dt)
    probe.close()
    metadata = PairMetadata(env_id=HAND_ENV_ID, env_kwargs={**env_kwargs,
                            "episode_steps": episode_steps, "policy": "RandomHandPolicy"},
                            dt=dt, seed=seed)  # fmt: skip
    workers = max(1, workers or os.cpu_count() or 1)
    start = time.perf_counter()
    pool = None
    if backend == "ray":
        from kopt_gym.distributed import RayPool

        pool = RayPool(HandEpisodeWorker, (env_kwargs, episode_steps), workers, ray_address)
    try:
        extras = (*EXTRA_FIELDS, TOUCH_FIELD) if touch_sensors else EXTRA_FIELDS
        with PairWriter(out_path, metadata, resume=resume, extras=extras) as writer:
            done_rows, first = writer.completed_rows, writer.completed_episodes
            bar = tqdm(total=pairs, initial=min(done_rows, pairs), unit="pair", unit_scale=True,
                       desc=f"collect {object_name} pairs ({backend}, {workers} workers)",
                       disable=not progress)  # fmt: skip
            new_rows = 0
            if pool is not None:
                pool.wait_ready()
            ready = time.perf_counter()
            if writer.rows < pairs:
                if pool is None:
                    source = _local_episodes(first, seed, env_kwargs, episode_steps, workers)
                else:
                    source = _ray_episodes(pool, first, seed, episodes_per_task)
                for index, episode in source:
                    n = len(episode["joints"]) - 1
                    if n > 0:
                        writer.append(episode=index, **_episode_pairs(episode))
                    writer.end_episode()
                    new_rows += n
                    bar.update(n)
                    if callback is not None:
                        callback(CollectionProgress(
                            writer.rows, writer.completed_episodes,
                            pool.restarts if pool else 0,
                            pool.worker_pids if pool else list,
                        ))  # fmt: skip
                    if writer.rows >= pairs:
                        break
            bar.close()
            total_rows, episodes = writer.rows, writer.completed_episodes
            end = time.perf_counter()
    finally:
        restarts = pool.restarts if pool is not None else 0
        if pool is not None:
            pool.close()
    elapsed = end - start
    return {
        "pairs": total_rows,
        "episodes": episodes,
        "new_pairs": new_rows,
        "seconds": elapsed,
        "pairs_per_s": new_rows / elapsed if elapsed > 0 else float("nan"),
        "steady_pairs_per_s": new_rows / (end - ready) if end > ready else float("nan"),
        "backend": backend,
        "workers": workers,
        "restarts": restarts,
        "path": str(Path(out_path)),
    }


def collection_scaling(
    pairs: int,
    worker_counts: tuple[int, ...] = (1, 2),
    backend: str = "ray",
    object_name: str = "egg",
    seed: int = 0,
    ray_address: str | None = None,
    episodes_per_task: int = 10,
    episode_steps: int = 100,
    progress: bool = False,
) -> dict[str, Any]:
    """pairs/s of the same collection of ``pairs`` pairs with each number of workers, one after
    the other in this call (temporary files); ``speedup`` is the last count's steady pairs/s
    over the first's (linear scaling: the ratio of the worker counts)."""
    import tempfile

    runs = {}
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for workers in worker_counts:
            runs[str(workers)] = collect_hand_pairs(
                Path(tmp) / f"scaling_{workers}.h5", pairs=pairs, object_name=object_name,
                episode_steps=episode_steps, seed=seed, workers=workers, resume=False,
                progress=progress, backend=backend, ray_address=ray_address,
                episodes_per_task=episodes_per_task,
            )  # fmt: skip
    first, last = runs[str(worker_counts[0])], runs[str(worker_counts[-1])]
    return {
        "backend": backend,
        "pairs": pairs,
        "runs": runs,
        "speedup": last["steady_pairs_per_s"] / first["steady_pairs_per_s"],
        "ideal_speedup": worker_counts[-1] / worker_counts[0],
        "load_average_before": list(load),
        "cpu_count": os.cpu_count(),
    }
