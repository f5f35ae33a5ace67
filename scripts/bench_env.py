"""Speed of every registered kopt-gym env against raw ``mj_step`` of the same model, same run.

For each env the script steps a rollout of random actions (with resets) and, interleaved with it
every ``--chunk`` steps, replays exactly the same controls from the same states with bare
``mujoco.mj_step(model, data, nstep=frame_skip)`` on a second ``MjData``: the same physics work
without the env's Python, measured under the same machine load. ``ratio = env steps/s / raw
steps/s`` (1.0 means no overhead); the table gives the median over ``--repeats`` runs (fresh env
and actions each) and their range. The vector-env row runs
``gym.make_vec(..., vectorization_mode="async")`` with two worker processes against two processes
replaying raw ``mj_step`` side by side.

Example:
    python scripts/bench_env.py --json runs/bench_env.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

import kopt_gym
from kopt_gym.io import atomic_path

GOAL_RATIO = 0.8


def _variants() -> list[tuple[str, str, dict]]:
    """(row name, env id, kwargs) for every registered env; push once per object."""
    from kopt_gym.envs.push.env import PUSH_OBJECTS

    rows = []
    for env_id in kopt_gym.ENV_IDS:
        if env_id == "kopt_gym/Push-v0":
            for i, name in enumerate(PUSH_OBJECTS):
                row = env_id if i == 0 else f"{env_id} (object={name})"
                rows.append((row, env_id, {"object": name}))
        else:
            rows.append((env_id, env_id, {}))
    # Reference: a Gymnasium MuJoCo env measured the same way.
    rows.append(("Pusher-v5 (gymnasium, reference)", "Pusher-v5", {}))
    return rows


def _record(env_id: str, kwargs: dict, steps: int, seed: int):
    """Time ``steps`` env steps; return (seconds, replay script for the raw reference)."""
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    base = env.unwrapped
    model, data = base.model, base.data
    state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(model, state_spec))

    env.reset(seed=seed)
    for action in actions[:50]:  # warm up caches and the passive env checker
        env.step(action)
    env.reset(seed=seed)
    mujoco.mj_getState(model, data, state, state_spec)
    resets = {0: state.copy()}
    ctrls = np.empty((steps, model.nu))
    elapsed = 0.0
    for i, action in enumerate(actions):
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - start
        ctrls[i] = data.ctrl
        if terminated or truncated:
            env.reset()
            mujoco.mj_getState(model, data, state, state_spec)
            resets[i + 1] = state.copy()
    frame_skip = base.frame_skip
    env.close()
    return elapsed, (model, frame_skip, ctrls, resets)


def _replay_raw(model, frame_skip: int, ctrls: np.ndarray, resets: dict) -> float:
    """Seconds of bare mj_step for the recorded controls (resets restored, not timed)."""
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    elapsed = 0.0
    for i, ctrl in enumerate(ctrls):
        if i in resets:
            mujoco.mj_setState(model, data, resets[i], spec)
            mujoco.mj_forward(model, data)
        start = time.perf_counter()
        data.ctrl[:] = ctrl
        mujoco.mj_step(model, data, nstep=frame_skip)
        elapsed += time.perf_counter() - start
    return elapsed


def _interleaved(env_id: str, kwargs: dict, steps: int, seed: int, chunk: int) -> tuple:
    """Seconds of ``steps`` env steps and of raw mj_step doing the same physics, interleaved.

    Every ``chunk`` env steps are followed at once by a bare replay of the same controls from
    the same start state on a second ``MjData``, so a change of machine load between the two
    measurements (other users of a shared machine) hits both alike.
    """
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    base = env.unwrapped
    model, data, frame_skip = base.model, base.data, base.frame_skip
    raw = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(model, spec))
    ctrls = np.empty((chunk, model.nu))

    env.reset(seed=seed)
    for action in actions[:50]:  # warm up caches and the passive env checker
        env.step(action)
    env.reset(seed=seed)
    env_time = raw_time = 0.0
    i = 0
    while i < steps:
        mujoco.mj_getState(model, data, state, spec)
        n, done = 0, False
        start = time.perf_counter()
        while n < chunk and i < steps and not done:
            _, _, terminated, truncated, _ = env.step(actions[i])
            ctrls[n] = data.ctrl  # (a copy: the env writes its next control in place)
            n, i, done = n + 1, i + 1, terminated or truncated
        env_time += time.perf_counter() - start
        if done:  # the env's own loop would reset here: not part of a step's cost
            env.reset()
        mujoco.mj_setState(model, raw, state, spec)
        start = time.perf_counter()
        for ctrl in ctrls[:n]:
            raw.ctrl[:] = ctrl
            mujoco.mj_step(model, raw, nstep=frame_skip)
        raw_time += time.perf_counter() - start
    env.close()
    return env_time, raw_time


def _raw_worker(args) -> float:
    env_id, kwargs, steps, seed = args
    _, replay = _record(env_id, kwargs, steps, seed)
    return steps / _replay_raw(*replay)


def bench_single(
    env_id: str, kwargs: dict, steps: int, repeats: int, seed: int, chunk: int = 50
) -> dict:
    """Median over ``repeats`` interleaved runs (new env, new actions each), with the spread."""
    env_rates, raw_rates, ratios = [], [], []
    for r in range(repeats):
        env_time, raw_time = _interleaved(env_id, kwargs, steps, seed + r, chunk)
        env_rates.append(steps / env_time)
        raw_rates.append(steps / raw_time)
        ratios.append(raw_time / env_time)
    return {
        "steps_per_s": float(np.median(env_rates)),
        "raw_steps_per_s": float(np.median(raw_rates)),
        "ratio": float(np.median(ratios)),
        "ratio_min": float(np.min(ratios)),
        "ratio_max": float(np.max(ratios)),
        "ratios": ratios,
    }


def bench_vector(env_id: str, kwargs: dict, steps: int, seed: int, num_envs: int = 2) -> dict:
    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="async", **kwargs)
    envs.action_space.seed(seed)
    envs.reset(seed=seed)
    for _ in range(20):
        envs.step(envs.action_space.sample())
    actions = [envs.action_space.sample() for _ in range(steps)]
    start = time.perf_counter()
    for action in actions:
        envs.step(action)
    env_rate = num_envs * steps / (time.perf_counter() - start)
    envs.close()
    context = multiprocessing.get_context("spawn")
    with context.Pool(num_envs) as pool:
        raw = pool.map(_raw_worker, [(env_id, kwargs, steps, seed + i) for i in range(num_envs)])
    raw_rate = float(sum(raw))
    return {
        "num_envs": num_envs,
        "steps_per_s": env_rate,
        "raw_steps_per_s": raw_rate,
        "ratio": env_rate / raw_rate,
    }


def _plot(results: dict, path: Path) -> None:
    from kopt_gym.plotting import plt, save_figure

    names = list(results)
    single = np.array([results[n]["ratio"] for n in names])
    spread = np.array([[results[n]["ratio_min"], results[n]["ratio_max"]] for n in names]).T
    vector = [results[n]["vector"]["ratio"] for n in names]
    fig, ax = plt.subplots(figsize=(8, 0.6 * len(names) + 1.5))
    y = np.arange(len(names))
    ax.barh(y - 0.2, single, 0.4, xerr=np.abs(spread - single), label="single env (median, range)")
    ax.barh(y + 0.2, vector, 0.4, label="2-worker async vector env")
    ax.axvline(GOAL_RATIO, color="k", ls="--", lw=1, label=f"goal {GOAL_RATIO}")
    ax.set_yticks(y, names, fontsize=8)
    ax.set_xlabel("env steps/s  /  raw mj_step steps/s (same model, same substeps)")
    ax.legend(fontsize=8)
    ax.set_xlim(0, 1.1)
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=2000, help="timed env steps per repeat")
    parser.add_argument("--repeats", type=int, default=5, help="runs per env (median, range)")
    parser.add_argument("--chunk", type=int, default=50, help="env steps between raw replays")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="write results here")
    parser.add_argument(
        "--plot", type=Path, default=None, help="bar chart (default: beside --json)"
    )
    parser.add_argument("--no-vector", action="store_true", help="skip the vector-env rows")
    args = parser.parse_args(argv)

    results = {}
    for row, env_id, kwargs in _variants():
        entry = bench_single(env_id, kwargs, args.steps, args.repeats, args.seed, args.chunk)
        if not args.no_vector:
            entry["vector"] = bench_vector(env_id, kwargs, args.steps, args.seed)
        results[row] = entry

    print(
        f"single env: median of {args.repeats} runs of {args.steps} steps (ratio range in "
        f"brackets); load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs\n"
    )
    header = (
        "| env | steps/s | raw mj_step steps/s | ratio [min, max] | vec x2 steps/s | vec raw "
        "| vec ratio |"
    )
    print(header)
    print("|---|---|---|---|---|---|---|")
    nan = float("nan")
    for row, e in results.items():
        v = e.get("vector", {})
        print(
            f"| {row} | {e['steps_per_s']:.0f} | {e['raw_steps_per_s']:.0f} | {e['ratio']:.3f} "
            f"[{e['ratio_min']:.3f}, {e['ratio_max']:.3f}] | "
            f"{v.get('steps_per_s', nan):.0f} | {v.get('raw_steps_per_s', nan):.0f} | "
            f"{v.get('ratio', nan):.3f} |"
        )
    worst = min(e["ratio"] for row, e in results.items() if row.startswith("kopt_gym/"))
    verdict = "met" if worst >= GOAL_RATIO else "NOT met"
    print(f"\nGoal: ratio >= {GOAL_RATIO} for a single env: {verdict} (worst {worst:.3f}).")

    report = {
        "envs": results,
        "goal_ratio": GOAL_RATIO,
        "steps": args.steps,
        "repeats": args.repeats,
        "chunk": args.chunk,
        "load_average": os.getloadavg(),
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "gymnasium": gym.__version__,
            "kopt_gym": kopt_gym.__version__,
        },
    }
    if args.json is not None:
        with atomic_path(args.json, suffix=".json") as tmp:
            tmp.write_text(json.dumps(report, indent=2))
        print(f"wrote {args.json}")
    plot_path = args.plot or (args.json.with_suffix(".png") if args.json else None)
    if plot_path is not None and not args.no_vector:
        _plot(results, plot_path)
        print(f"wrote {plot_path}")
    return report


if __name__ == "__main__":
    main()
