"""Success rates of a handover policy per object and motion, with failure categories.

A policy is anything with ``reset(obs, info)`` and ``act(obs, info) -> action``, made per env by a
factory ``policy_factory(env)``; :class:`baselines.scripted_handover.ScriptedHandoverPolicy` is
the default. Each (object, motion) cell runs ``episodes`` seeded episodes of Handover-v0 at the
motion's nominal settings (:data:`MOTION_SETTINGS`) and counts the env's outcomes. Cells run in
parallel processes and are saved one file each, so an interrupted run resumes.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import multiprocessing
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from scipy import stats

from kopt_gym.envs.handover.env import OUTCOMES
from kopt_gym.envs.handover.motions import MOTIONS
from kopt_gym.envs.handover.objects import TEST_OBJECTS, check_object
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.io import atomic_path, to_jsonable

__all__ = [
    "MOTION_SETTINGS",
    "EpisodeResult",
    "run_episode",
    "run_cell",
    "evaluate",
    "summarize_cell",
    "success_table",
    "failure_table",
    "speed_table",
]

# Nominal speeds per motion: a brisk handover for random and the paper's tracks, the middle of
# Akinola et al.'s conveyor speeds for the constant-speed motions.
MOTION_SETTINGS: dict[str, dict[str, float]] = {
    "random": {"speed": 0.1, "angular_speed": 0.5},
    "track_translate": {"speed": 0.1},
    "track_rotate": {"angular_speed": 0.5},
    "linear": {"speed": 0.05},
    "sinusoid": {"speed": 0.05},
    "circular": {"speed": 0.05},
}


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    """One episode: ``outcome`` (one of :data:`OUTCOMES`), ``steps``, ``release_time`` (s from
    the start until the person let go, or None), policy and env wall time (s)."""

    seed: int
    outcome: str
    steps: int
    release_time: float | None
    policy_seconds: float
    env_seconds: float


def _default_policy(env):
    from baselines.scripted_handover import ScriptedHandoverPolicy

    return ScriptedHandoverPolicy(env)


def run_episode(env, policy, seed: int) -> EpisodeResult:
    """Run one episode to its end; the env must be a (wrapped) Handover-v0."""
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    policy_time = env_time = 0.0
    release_time = None
    steps = 0
    while True:
        start = time.perf_counter()
        action = policy.act(obs, info)
        middle = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        env_time += time.perf_counter() - middle
        policy_time += middle - start
        steps += 1
        if release_time is None and info["released"]:
            release_time = info["time"]
        if terminated or truncated:
            break
    return EpisodeResult(seed, info["outcome"], steps, release_time, policy_time, env_time)


def run_cell(
    object_name: str,
    motion: str,
    seeds: Sequence[int],
    env_kwargs: dict[str, Any] | None = None,
    policy_factory: Callable | None = None,
) -> list[EpisodeResult]:
    """Episodes of one (object, motion) cell at the motion's nominal settings (overridden by
    ``env_kwargs``)."""
    kwargs = {**MOTION_SETTINGS[motion], **(env_kwargs or {})}
    env = gym.make("kopt_gym/Handover-v0", object=object_name, motion=motion, **kwargs)
    policy = (policy_factory or _default_policy)(env)
    try:
        return [run_episode(env, policy, seed) for seed in seeds]
    finally:
        env.close()


def summarize_cell(episodes: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Success rate with its 95 % Wilson interval, outcome counts, median release time (s) of
    the successes, policy and env milliseconds per step."""
    n = len(episodes)
    outcomes = {o: sum(e.outcome == o for e in episodes) for o in OUTCOMES}
    ci = stats.binomtest(outcomes["success"], n).proportion_ci(method="wilson")
    steps = sum(e.steps for e in episodes)
    release = [e.release_time for e in episodes if e.outcome == "success"]
    return {
        "episodes": n,
        "success_rate": outcomes["success"] / n,
        "success_ci95": [float(ci.low), float(ci.high)],
        "outcomes": outcomes,
        "failures": {o: c for o, c in outcomes.items() if o != "success" and c},
        "release_time_s": float(np.median(release)) if release else None,
        "policy_ms_per_step": 1000 * sum(e.policy_seconds for e in episodes) / steps,
        "env_ms_per_step": 1000 * sum(e.env_seconds for e in episodes) / steps,
        "seeds": [e.seed for e in episodes],
        "per_episode": [e.outcome for e in episodes],
    }


def _cell_job(job: tuple) -> tuple[str, str, dict]:
    object_name, motion, seeds, env_kwargs, path = job
    episodes = run_cell(object_name, motion, seeds, env_kwargs)
    summary = summarize_cell(episodes)
    if path is not None:
        with atomic_path(path, suffix=".json") as tmp:
            tmp.write_text(json.dumps(to_jsonable(summary)))
    return object_name, motion, summary


def evaluate(
    objects: Sequence[str] = TEST_OBJECTS,
    motions: Sequence[str] = MOTIONS,
    episodes: int = 10,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    cache_dir: str | Path | None = None,
    workers: int = 2,
    progress: Callable[[str, str, dict], None] | None = None,
) -> dict[str, dict[str, dict]]:
    """Success statistics ``{object: {motion: summary}}`` of the scripted policy.

    Episode seeds are ``1000 * seed + i``. Finished cells are stored in ``cache_dir`` (one JSON
    file per cell, keyed by all settings) and reused. ``progress(object, motion, summary)`` is
    called as cells finish.
    """
    for name in objects:
        check_object(name)
    for motion in motions:
        if motion not in MOTIONS:
            raise InvalidArgumentError(
                f"unknown motion {motion!r}; valid motions: {', '.join(MOTIONS)}"
            )
    if episodes < 1:
        raise InvalidArgumentError("episodes must be >= 1")
    seeds = [1000 * seed + i for i in range(episodes)]
    cache = Path(cache_dir) if cache_dir is not None else None
    results: dict[str, dict[str, dict]] = {name: {} for name in objects}
    jobs = []
    for name in objects:
        for motion in motions:
            key = json.dumps([name, motion, seeds, env_kwargs or {}], sort_keys=True)
            digest = hashlib.sha1(key.encode()).hexdigest()[:12]
            path = None if cache is None else cache / f"{name}_{motion}_{digest}.json"
            if path is not None and path.is_file():
                results[name][motion] = json.loads(path.read_text())
                if progress:
                    progress(name, motion, results[name][motion])
                continue
            jobs.append((name, motion, seeds, env_kwargs, path))
    if workers <= 1 or len(jobs) <= 1:
        for name, motion, summary in map(_cell_job, jobs):
            results[name][motion] = summary
            if progress:
                progress(name, motion, summary)
    else:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = [pool.submit(_cell_job, job) for job in jobs]
            for future in concurrent.futures.as_completed(futures):
                name, motion, summary = future.result()
                results[name][motion] = summary
                if progress:
                    progress(name, motion, summary)
    return {name: {m: results[name][m] for m in motions} for name in objects}


def success_table(results: dict[str, dict[str, dict]]) -> str:
    """Markdown: success % per object (rows) and motion (columns), with a total row/column."""
    motions = list(next(iter(results.values())))
    rows = ["| object | " + " | ".join(motions) + " | all |", "|---" * (len(motions) + 2) + "|"]
    for name, cells in results.items():
        total = sum(c["outcomes"]["success"] for c in cells.values())
        n = sum(c["episodes"] for c in cells.values())
        values = [f"{100 * c['success_rate']:.0f}" for c in cells.values()]
        rows.append(f"| {name} | " + " | ".join(values) + f" | {100 * total / n:.1f} |")
    column = []
    for motion in motions:
        success = sum(r[motion]["outcomes"]["success"] for r in results.values())
        n = sum(r[motion]["episodes"] for r in results.values())
        column.append(f"{100 * success / n:.1f}")
    success = sum(c["outcomes"]["success"] for r in results.values() for c in r.values())
    n = sum(c["episodes"] for r in results.values() for c in r.values())
    rows.append("| **all** | " + " | ".join(column) + f" | **{100 * success / n:.1f}** |")
    return "\n".join(rows)


def failure_table(results: dict[str, dict[str, dict]]) -> str:
    """Markdown: every cell with failures, counted per category."""
    failures = [o for o in OUTCOMES if o != "success"]
    rows = [
        "| object | motion | " + " | ".join(failures) + " |",
        "|---" * (len(failures) + 2) + "|",
    ]
    for name, cells in results.items():
        for motion, c in cells.items():
            if c["outcomes"]["success"] < c["episodes"]:
                rows.append(
                    f"| {name} | {motion} | "
                    + " | ".join(str(c["outcomes"][o]) for o in failures)
                    + " |"
                )
    totals = [sum(c["outcomes"][o] for r in results.values() for c in r.values()) for o in failures]
    rows.append("| **all** | | " + " | ".join(str(t) for t in totals) + " |")
    return "\n".join(rows)


def speed_table(sweep: dict[float, dict[str, dict[str, dict]]]) -> str:
    """Markdown of a speed sweep ``{speed: {object: {motion: summary}}}``: success % and the
    median time to the release (s) per motion and speed (rows) and object (columns)."""
    speeds = sorted(sweep)
    objects = list(sweep[speeds[0]])
    motions = list(sweep[speeds[0]][objects[0]])
    rows = [
        "| motion | speed m/s | "
        + " | ".join(f"{o} success % / release s" for o in objects)
        + " | all success % |",
        "|---" * (len(objects) + 3) + "|",
    ]
    for motion in motions:
        for speed in speeds:
            cells = [sweep[speed][o][motion] for o in objects]
            values = []
            for c in cells:
                release = "-" if c["release_time_s"] is None else f"{c['release_time_s']:.1f}"
                values.append(f"{100 * c['success_rate']:.0f} / {release}")
            success = sum(c["outcomes"]["success"] for c in cells)
            n = sum(c["episodes"] for c in cells)
            rows.append(
                f"| {motion} | {speed:g} | " + " | ".join(values) + f" | {100 * success / n:.0f} |"
            )
    return "\n".join(rows)
