"""The scripted handover policy's success rate per object and motion, and Handover-v0's speed.

For every object (the paper's seven test objects and the two training objects) and every motion
of the simulated person, ten seeded episodes of ``kopt_gym/Handover-v0`` with
:class:`baselines.scripted_handover.ScriptedHandoverPolicy` (true object pose, top grasp, mink
IK) at the motion's nominal speed (``baselines.handover_benchmark.MOTION_SETTINGS``): success
rates with 95 % Wilson intervals, failure categories (dropped, collided with the person,
collided with the table, timeout), median time to the release, the policy's and the env's time
per step; then the env's steps/s against raw ``mj_step`` replaying the same controls
(``scripts/bench_env.py``'s measurement). A speed sweep (Akinola et al.'s "success vs object
speed") runs the paper's Table 2 objects (big can, dishwash, lego toy) on the random and
constant-speed motions at faster speeds. Prints markdown, writes JSON and a heat map. Cells run
in parallel and are cached under ``--out``, so an interrupted run resumes (``--fresh`` after a
code change: the cache is keyed by the settings, not the code).

Examples:
    python scripts/bench_scripted_handover.py --seed 0 --json runs/scripted_handover.json
    python scripts/bench_scripted_handover.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
from tqdm.auto import tqdm

import kopt_gym
from baselines.handover_benchmark import (
    MOTION_SETTINGS,
    evaluate,
    failure_table,
    speed_table,
    success_table,
)
from kopt_gym.envs.handover import HANDOVER_OBJECTS, MOTIONS
from kopt_gym.io import atomic_path, to_jsonable

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_env  # noqa: E402  (the env-speed measurement of scripts/bench_env.py)


def _plot(results: dict, path: Path) -> None:
    from kopt_gym.plotting import plt, save_figure

    objects = list(results)
    motions = list(results[objects[0]])
    rate = np.array([[results[o][m]["success_rate"] for m in motions] for o in objects])
    fig, ax = plt.subplots(figsize=(1.3 * len(motions) + 2, 0.5 * len(objects) + 1.5))
    image = ax.imshow(100 * rate, vmin=0, vmax=100, cmap="RdYlGn")
    for i in range(len(objects)):
        for j in range(len(motions)):
            ax.text(j, i, f"{100 * rate[i, j]:.0f}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(motions)), motions, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(objects)), objects, fontsize=8)
    ax.set_title("scripted handover policy: success %")
    fig.colorbar(image, ax=ax, label="success %")
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--seed", type=int, default=0, help="episode seeds are 1000 * seed + i")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per object and motion")
    parser.add_argument("--objects", nargs="+", default=list(HANDOVER_OBJECTS))
    parser.add_argument("--motions", nargs="+", default=list(MOTIONS))
    parser.add_argument("--quick", action="store_true", help="2 episodes per cell, short timing")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--out", type=Path, default=Path("runs/scripted_handover"),
                        help="cache of finished cells (resume)")  # fmt: skip
    parser.add_argument("--fresh", action="store_true", help="ignore cached cells")
    parser.add_argument("--json", type=Path, default=None, help="write results here")
    parser.add_argument("--no-speed", action="store_true", help="skip the env-speed measurement")
    parser.add_argument("--sweep-speeds", nargs="*", type=float, default=[0.1, 0.2, 0.3],
                        help="object speeds (m/s) of the sweep; none to skip it")  # fmt: skip
    parser.add_argument("--sweep-objects", nargs="+", default=["big_can", "dishwash", "lego_toy"])
    parser.add_argument("--sweep-motions", nargs="+",
                        default=["random", "linear", "sinusoid", "circular"])  # fmt: skip
    args = parser.parse_args(argv)
    episodes = 2 if args.quick else args.episodes

    start = time.perf_counter()
    cache = args.out / "cells"
    if args.fresh and cache.is_dir():
        for path in cache.glob("*.json"):
            path.unlink()
    n_cells = len(args.objects) * len(args.motions)
    n_cells += len(args.sweep_speeds) * len(args.sweep_objects) * len(args.sweep_motions)
    bar = tqdm(total=n_cells, desc="cells", unit="cell")

    def progress(name, motion, summary):
        bar.update()
        bar.set_postfix_str(f"{name}/{motion}: {100 * summary['success_rate']:.0f} %")

    results = evaluate(
        args.objects, args.motions, episodes, args.seed, cache_dir=cache,
        workers=args.workers, progress=progress,
    )  # fmt: skip
    sweep = {
        speed: evaluate(
            args.sweep_objects,
            args.sweep_motions,
            episodes,
            args.seed,
            env_kwargs={"speed": speed},
            cache_dir=cache,
            workers=args.workers,
            progress=progress,
        )  # fmt: skip
        for speed in args.sweep_speeds
    }
    bar.close()
    policy_wall = time.perf_counter() - start

    print(f"\n## Scripted policy: success % ({episodes} episodes per cell, seed {args.seed})\n")
    print(success_table(results))
    print("\nNominal motion settings (m/s, rad/s): " + ", ".join(
        f"{m} {MOTION_SETTINGS[m]}" for m in args.motions))  # fmt: skip
    print("\n## Failures\n")
    print(failure_table(results))
    cells = [c for r in results.values() for c in r.values()]
    release = [c["release_time_s"] for c in cells if c["release_time_s"] is not None]
    policy_ms = np.mean([c["policy_ms_per_step"] for c in cells])
    env_ms = np.mean([c["env_ms_per_step"] for c in cells])
    print(f"\nmedian time to release over cells: {np.median(release):.2f} s; policy "
          f"{policy_ms:.2f} ms per step (mink IK), env {env_ms:.2f} ms per step")  # fmt: skip

    if sweep:
        print(f"\n## Success and time to release vs object speed ({episodes} episodes per cell)\n")
        print(speed_table(sweep))
        merged = {
            f"{name} @ {speed:g} m/s": cells
            for speed, results_at in sweep.items()
            for name, cells in results_at.items()
        }
        print("\nFailures in the sweep:\n")
        print(failure_table(merged))

    speed = None
    if not args.no_speed:
        steps, repeats = (500, 2) if args.quick else (2000, 3)
        speed = bench_env.bench_single("kopt_gym/Handover-v0", {}, steps, repeats, args.seed)
        print("\n## Env speed (random actions, same run)\n")
        print("| env | steps/s | raw mj_step steps/s | ratio (goal >= 0.8) |\n|---|---|---|---|")
        print(f"| kopt_gym/Handover-v0 | {speed['steps_per_s']:.0f} | "
              f"{speed['raw_steps_per_s']:.0f} | {speed['ratio']:.3f} |")  # fmt: skip

    total = sum(c["outcomes"]["success"] for c in cells) / sum(c["episodes"] for c in cells)
    report = {
        "cells": results,
        "overall_success_rate": total,
        "speed_sweep": {str(v): r for v, r in sweep.items()},
        "settings": {
            "seed": args.seed, "episodes": episodes, "motion_settings": MOTION_SETTINGS,
            "policy": "ScriptedHandoverPolicy (defaults)",
        },
        "env_speed": speed,
        "wall_seconds": policy_wall,
        "machine": {
            "cpus": os.cpu_count(), "load_average": os.getloadavg(),
            "python": platform.python_version(), "mujoco": mujoco.__version__,
            "kopt_gym": kopt_gym.__version__,
        },
    }  # fmt: skip
    print(f"\noverall success {100 * total:.1f} %; wall time {policy_wall:.0f} s")
    json_path = args.json or args.out / f"scripted_handover_seed{args.seed}.json"
    with atomic_path(json_path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(report), indent=1))
    plot_path = json_path.with_suffix(".png")
    _plot(results, plot_path)
    print(f"wrote {json_path} and {plot_path}")
    return report


if __name__ == "__main__":
    main()
