"""The grasp planner's experiments on Handover-v0 (the paper's Tables 1-3, Akinola et al.'s
success vs speed, baselines, IK comparison, cycle rate). ``scripts/bench_handover.py`` is the CLI.

Every experiment is a list of *jobs* (one policy variant on one object and motion, a few seeded
episodes) run in worker processes; each finished job is cached as one JSON file (atomic), so an
interrupted run resumes.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import math
import multiprocessing
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.handover_benchmark import run_episode
from kopt_gym.envs.handover.env import OUTCOMES
from kopt_gym.io import atomic_path, to_jsonable

__all__ = [
    "VARIANTS",
    "Job",
    "run_job",
    "run_jobs",
    "ik_comparison",
    "blocked_queries",
    "global_planner_comparison",
    "falls",
    "handover_goals",
]

# Policy variants: keyword arguments of GraspPlannerPolicy ("scripted": the reference policy).
VARIANTS: dict[str, dict[str, Any]] = {
    "planner": {},
    # Algorithm 1 as published: pure DE IK on the raw tracked pose, the generator's first N
    # (no antipodal or executability test), the generated jaw orientation only, eq. (9)
    # without the unreachable-grip penalty, and no check of the closed gripper's width
    "paper": {
        "extrapolate": False,
        "polish": False,
        "antipodal": False,
        "feasibility": False,
        "jaw_symmetry": False,
        "unreachable_penalty": 0.0,
        "grip_width_tolerance": math.inf,
    },  # fmt: skip
    "fixed_grasp": {"delta_w": math.inf},
    "always_switch": {"delta_w": 0.0},
    "jacobian_ik": {"ik": "jacobian"},
    "scripted": {},
}

Job = tuple  # (variant, object, motion, env_kwargs, policy_kwargs, seeds, seconds, tag)

SUCCESS_GOAL = 0.95  # issue 10: Table 1 success over all test objects on random motion
CYCLE_GOAL_HZ = 30.0  # issue 10: the planning cycle with N = 20
SAME_TRIALS = "planner (same trials)"  # the planner's row of the baseline table
PAPER_TABLES = "Algorithm 1 as published"  # the `paper` variant's Tables 2-3 (their goal lines)


def _policy(variant: str, env, policy_kwargs: dict):
    if variant == "scripted":
        from baselines.scripted_handover import ScriptedHandoverPolicy

        return ScriptedHandoverPolicy(env)
    from baselines.grasp_planner.policy import GraspPlannerPolicy

    return GraspPlannerPolicy(env, **{**VARIANTS[variant], **policy_kwargs})


def run_job(job: Job) -> dict[str, Any]:
    """Run one job's episodes; per episode the outcome, time to the release (s), and for the
    planner its summary and a trace (time, error, switch) of the followed trajectory."""
    variant, obj, motion, env_kwargs, policy_kwargs, seeds, seconds, _ = job
    env = gym.make("kopt_gym/Handover-v0", object=obj, motion=motion,
                   episode_seconds=seconds, **env_kwargs)  # fmt: skip
    policy = _policy(variant, env, policy_kwargs)
    episodes = []
    for seed in seeds:
        result = run_episode(env, policy, seed)
        steps = result.steps
        episode = {"seed": seed, "outcome": result.outcome, "release_time": result.release_time,
                   "steps": steps, "env_ms": 1e3 * result.env_seconds / steps,
                   "policy_ms": 1e3 * result.policy_seconds / steps}  # fmt: skip
        if hasattr(policy, "summary"):
            episode["summary"] = policy.summary()
            episode["trace"] = [
                [round(r["time"], 3), round(r.get("error", float("nan")), 4), int(r["switch"])]
                for r in policy.records
            ]
        episodes.append(episode)
    env.close()
    return {"job": list(job), "episodes": episodes}


# Part of every cached job's key: raised when the policy's defaults change what a job computes
# (2: the seeded roadmap replaced OMPL's PRM as the default global planner, Dec 24; 3: the
# gripper squeezes with the Franka Hand's 70 N per jaw at its finger speed, Dec 24; 4: the
# scripted reference stages its swing to the pre-grasp, Dec 24; 5: the generator ranks the
# non-antipodal grips after the antipodal ones instead of dropping them, Dec 24; 6: the
# approach, close and retreat steps are checked against the person's hand and the table, Dec
# 24; 7: the joint commands move at 0.9 of the speed the simulated arm sustains instead of the
# datasheet's, Dec 24), so a rerun under --out never resumes from results of the code before
RESULTS_VERSION = 7


def _key(job: Job) -> str:
    keyed = [RESULTS_VERSION, to_jsonable(job)]
    return hashlib.sha1(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:16]


def run_jobs(
    jobs: Sequence[Job],
    cache_dir: Path | None,
    workers: int = 2,
    progress: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Results in the order of ``jobs``, from the cache where present.

    Jobs run longest first by their simulated-time bound (episodes x seconds), so the short
    ones fill the end and no worker idles behind one long job (the longest-processing-time
    rule)."""
    results: dict[int, dict] = {}
    todo = []
    for i, job in enumerate(jobs):
        path = (
            None if cache_dir is None else Path(cache_dir) / f"{job[0]}_{job[1]}_{_key(job)}.json"
        )
        if path is not None and path.is_file():
            results[i] = json.loads(path.read_text())
            if progress:
                progress(results[i])
        else:
            todo.append((i, job, path))

    def done(i, path, result):
        results[i] = result
        if path is not None:
            with atomic_path(path, suffix=".json") as tmp:
                tmp.write_text(json.dumps(to_jsonable(result)))
        if progress:
            progress(result)

    todo.sort(key=lambda item: -len(item[1][5]) * float(item[1][6]))  # stable among equals
    if workers <= 1 or len(todo) <= 1:
        for i, job, path in todo:
            done(i, path, run_job(job))
    else:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = {pool.submit(run_job, job): (i, path) for i, job, path in todo}
            for future in concurrent.futures.as_completed(futures):
                i, path = futures[future]
                try:
                    result = future.result()
                except Exception as exc:
                    # stop now (finished jobs are cached: a rerun resumes) instead of letting
                    # the pool finish every queued job only to discard it
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise RuntimeError(f"handover job {jobs[i][:3]} failed: {exc}") from exc
                done(i, path, result)
    return [results[i] for i in range(len(jobs))]


def outcome_counts(episodes: Sequence[dict]) -> dict[str, int]:
    return {o: sum(e["outcome"] == o for e in episodes) for o in OUTCOMES}


def ik_comparison(object_name: str = "big_can", n_hypotheses: int = 20, cycles: int = 10,
                  seed: int = 0) -> dict[str, Any]:  # fmt: skip
    """DE IK (anytime, ``cycles`` warm-started calls) against mink's Jacobian IK on the
    approach and grip waypoints of the first ``n_hypotheses`` grasps of an object at its reset
    pose: milliseconds per cycle (both), median position / rotation error, colliding fraction,
    and the env's step time in the same process (the reference)."""
    from baselines.grasp_planner.contact_model import default_generator, scan_features
    from baselines.grasp_planner.ik import DifferentialEvolutionIK, IKSettings, JacobianIK
    from kopt_gym import geometry

    env = gym.make("kopt_gym/Handover-v0", object=object_name, motion="track_rotate")
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    kin, checker = base.arm_kinematics(), base.collision_checker()
    hyp = default_generator().generate(scan_features(info["object_scan"]), n_hypotheses)
    targets = hyp.with_reference(obs["desired_goal"]).world(info["object_pose"]).reshape(-1, 7)
    openings = hyp.openings.reshape(-1)
    arm_only = np.zeros(hyp.local.shape[:2], bool)
    arm_only[:, -1] = True
    current = obs["observation"][:7].astype(float)
    out: dict[str, Any] = {}
    for name, settings in (("de_paper", IKSettings(population=8, max_generations=2)),
                           ("de_polish", IKSettings(population=8, max_generations=2,
                                                    polish_steps=1))):  # fmt: skip
        ik = DifferentialEvolutionIK(kin, checker, settings, seed=seed)
        result, times = None, []
        for _ in range(cycles):
            result = ik.solve(targets, current, info["object_pose"], openings, arm_only.ravel(),
                              warm=None if result is None else result.state)  # fmt: skip
            times.append(result.seconds)
        out[name] = _ik_stats(result, targets, times, geometry)
    jac = JacobianIK(kin, checker)
    result = jac.solve(targets, current, info["object_pose"], openings)
    out["jacobian_mink"] = _ik_stats(result, targets, [result.seconds], geometry)
    t0 = time.perf_counter()
    for _ in range(60):
        env.step(np.zeros(9, np.float32))
    out["env_step_ms"] = 1e3 * (time.perf_counter() - t0) / 60
    out["targets"] = len(targets)
    env.close()
    return out


def _ik_stats(result, targets, times, geometry) -> dict[str, float]:
    pos = geometry.position_error(result.tool, targets)
    rot = np.degrees(geometry.rotation_error(result.tool, targets))
    return {
        "ms_per_cycle": 1e3 * float(np.median(times)),
        "position_cm_median": 100 * float(np.median(pos)),
        "rotation_deg_median": float(np.median(rot)),
        "task_error_median": float(np.median(result.error)),
        "colliding": float(np.mean(result.collides)),
    }


def blocked_queries(checker, joint_limits: np.ndarray, object_pose: np.ndarray, n: int,
                    rng: np.random.Generator, clearance: float = 0.01,
                    resolution: float = 0.02) -> list[tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """``n`` (start, goal) joint configurations ``(7,)`` rad, each at least ``clearance`` m from
    everything, whose straight segment collides (checked at ``resolution``): uniform samples in
    the joint box, each paired with the first of its next 40 free samples it cannot reach
    straight."""
    from baselines.grasp_planner.planners import segment_free

    low, high = np.asarray(joint_limits, dtype=float).T
    queries: list[tuple[np.ndarray, np.ndarray]] = []
    while len(queries) < n:
        samples = rng.uniform(low, high, (1000, 7))
        free = samples[~checker.check(samples, object_pose).collides(clearance)]
        for i in range(len(free)):
            for j in range(i + 1, min(i + 40, len(free))):
                if not segment_free(checker, free[[i, j]], object_pose, 0.0, 0.0, resolution):
                    queries.append((free[i], free[j]))
                    break
            if len(queries) == n:
                break
    return queries


def global_planner_comparison(objects: Sequence[str] = ("big_can", "dishwash", "lego_toy"),
                              queries_per_object: int = 5, seed: int = 0,
                              margin: float = 0.005) -> dict[str, Any]:  # fmt: skip
    """The seeded lazy roadmap (the policy's default global planner) against OMPL's PRM (its
    time budget, 0.5 s, as the policy's) on the same blocked queries (:func:`blocked_queries`)
    in each object's reset scene, the person's hand included: per planner the share solved,
    median and largest seconds per query, the median path length (rad, summed joint-space
    steps), the share of paths free at a 4x finer check (0.005 rad), and the share that came out
    identical when the query was planned again by a new planner of the same settings; the env
    step in the same process (the reference). OMPL's rows are left out without ``ompl``."""
    from baselines.grasp_planner.planners import PRMPlanner, densify, ompl_available
    from baselines.grasp_planner.roadmap import RoadmapPlanner

    rng = np.random.default_rng(seed)
    scenes = []
    env_ms = []
    for obj in objects:
        env = gym.make("kopt_gym/Handover-v0", object=obj, motion="random")
        _, info = env.reset(seed=seed)
        base = env.unwrapped
        checker, limits = base.collision_checker(), base.arm_kinematics().joint_limits
        pose = info["object_pose"]
        queries = blocked_queries(checker, limits, pose, queries_per_object, rng)
        scenes += [(checker, limits, pose, q) for q in queries]
        t0 = time.perf_counter()
        for _ in range(30):
            env.step(np.zeros(9, np.float32))
        env_ms.append(1e3 * (time.perf_counter() - t0) / 30)
        env.close()
    makers: dict[str, Callable] = {
        "roadmap": lambda checker, limits: RoadmapPlanner(
            checker, limits, margin=margin, seed=seed
        ),  # fmt: skip
    }
    if ompl_available():
        makers["ompl"] = lambda checker, limits: PRMPlanner(checker, limits, 0.5, margin=margin)
    out: dict[str, Any] = {"queries": len(scenes), "env_step_ms": float(np.median(env_ms))}
    for name, make in makers.items():
        seconds, lengths, fine, same, solved = [], [], [], [], []
        for checker, limits, pose, (start, goal) in scenes:
            first, again = (make(checker, limits).plan(start, goal, pose, 0.0) for _ in range(2))
            seconds += [first.seconds, again.seconds]
            solved.append(first.path is not None)
            same.append(
                (first.path is None and again.path is None)
                or (first.path is not None and again.path is not None
                    and np.array_equal(first.path, again.path))
            )  # fmt: skip
            if first.path is not None:
                lengths.append(float(np.linalg.norm(np.diff(first.path, axis=0), axis=1).sum()))
                states = densify(first.path, 0.005)
                fine.append(not checker.check(states, pose).collides(0.0).any())
        out[name] = {
            "solved": float(np.mean(solved)),
            "seconds_median": float(np.median(seconds)),
            "seconds_max": float(np.max(seconds)),
            "path_rad_median": float(np.median(lengths)) if lengths else None,
            "fine_free": float(np.mean(fine)) if fine else None,
            "repeatable": float(np.mean(same)),
        }
    return out


def falls(values: Sequence[float | None]) -> bool:
    """Does the sequence fall: never rising from one value to the next, and lower at its end
    than at its start (ties such as 1 / 1 / 1 / 1 do not fall)? False with a missing value."""
    if len(values) < 2 or any(v is None for v in values):
        return False
    v = [float(x) for x in values]
    return all(b <= a for a, b in zip(v, v[1:], strict=False)) and v[-1] < v[0]


def handover_goals(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Issue 10's goals judged on the benchmark's JSON-ready ``results`` (the layout
    ``scripts/bench_handover.py`` writes), one ``{"goal", "met", "detail"}`` per goal whose
    experiment ran: Table 1 success >= 95 %, the planner beating every baseline on the same
    trials, Table 2's task-space error and Table 3's switches falling (:func:`falls`) on every
    object (for the planner, and where they ran, for Algorithm 1 as published: ``table2_paper``,
    ``table3_paper``), and a cycle of at least 30 Hz."""
    rows = []
    overall = results.get("table1_overall")
    if overall:
        rate, (low, high) = overall["success_rate"], overall["success_ci95"]
        rows.append({"goal": f"Table 1: success >= {100 * SUCCESS_GOAL:.0f} % over all test "
                             "objects on random motion", "met": rate >= SUCCESS_GOAL,
                     "detail": f"{100 * rate:.1f} % of {overall['trials']} trials (Wilson 95 % "
                               f"{100 * low:.1f}-{100 * high:.1f} %)"})  # fmt: skip
    baselines = results.get("baselines") or {}
    ours = baselines.get(SAME_TRIALS)
    others = {name: row for name, row in baselines.items() if name != SAME_TRIALS}
    if ours and others:
        behind = [name for name, row in others.items()
                  if not ours["success_rate"] > row["success_rate"]]  # fmt: skip
        parts = [f"{name} {100 * row['success_rate']:.0f} % (McNemar p "
                 f"{'-' if row['mcnemar_p'] is None else format(row['mcnemar_p'], '.3g')})"
                 for name, row in others.items()]  # fmt: skip
        detail = f"planner {100 * ours['success_rate']:.0f} % on {ours['episodes']} trials; "
        detail += ", ".join(parts) + (f"; not beaten: {', '.join(behind)}" if behind else "")
        rows.append({"goal": "the planner's success beats every baseline's on the same trials",
                     "met": not behind, "detail": detail})  # fmt: skip
    for table, key, goal in (
        ("table2", "task_error", "Table 2: the average task-space error falls as N grows "
                                 "(N = 10 / 20 / 30), on every object"),
        ("table3", "switches", "Table 3: switches fall as delta_c grows (0.2 / 0.4 / 0.6 / "
                               "0.8), on every object"),
        ("table2_paper", "task_error", f"Table 2, {PAPER_TABLES}: the average task-space error "
                                       "falls as N grows (N = 10 / 20 / 30), on every object"),
        ("table3_paper", "switches", f"Table 3, {PAPER_TABLES}: switches fall as delta_c grows "
                                     "(0.2 / 0.4 / 0.6 / 0.8), on every object"),
    ):  # fmt: skip
        cells = {obj: row for obj, row in (results.get(table) or {}).items() if row}
        if not cells:
            continue
        series = {obj: [row[k][key] for k in sorted(row, key=float)] for obj, row in cells.items()}
        flat = [obj for obj, values in series.items() if not falls(values)]
        detail = "; ".join(
            f"{obj} " + " / ".join("-" if v is None else f"{v:.4g}" for v in values)
            for obj, values in series.items()
        ) + (f"; not falling: {', '.join(flat)}" if flat else "")  # fmt: skip
        rows.append({"goal": goal, "met": not flat, "detail": detail})
    if results.get("cycle_hz") is not None:
        hz = float(results["cycle_hz"])
        rows.append({"goal": f"the planning cycle >= {CYCLE_GOAL_HZ:.0f} Hz with N = 20",
                     "met": hz >= CYCLE_GOAL_HZ,
                     "detail": f"{hz:.1f} Hz (the slower median `track` cycle)"})  # fmt: skip
    return rows
