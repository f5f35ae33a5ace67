"""Collect Shadow-hand (joints, object pose) pairs under random joint motions (HDF5, streamed).

Examples:
    python scripts/collect_hand.py --object egg --pairs 1000000 --out runs/hand
        writes runs/hand/pairs_egg.h5 on a local process pool (all cores).
    python scripts/collect_hand.py --pairs 10000000 --ray
        the same on Ray: actors on a local Ray instance (--ray ADDRESS joins a cluster, e.g.
        --ray auto or --ray ray://head:10001). A killed worker's episodes are collected again
        by a fresh actor and written once.
    python scripts/collect_hand.py --ray --scaling 40000 --json runs/hand/scaling.json
        pairs/s with 1 and then 2 workers in the same run (temporary files, nothing kept).

An interrupted run resumes from runs/hand/pairs_egg.partial.h5 (add --fresh to start over).
Every file holds joint velocities and actuator targets besides joint angles and object poses;
--touch adds Gym's 97 touch sensors (runs/hand/pairs_egg_touch.h5; the same episodes).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from kopt_gym.envs.shadow_hand.collection import collect_hand_pairs, collection_scaling
from kopt_gym.envs.shadow_hand.env import HAND_OBJECTS
from kopt_gym.envs.shadow_hand.pairs import partial_path
from kopt_gym.io import atomic_path

LOCAL = "local"  # --ray without an address: start a local Ray instance


def scaling(args: argparse.Namespace) -> dict:
    """pairs/s of the same collection with 1 and with 2 workers, one after the other."""
    summary = collection_scaling(
        args.scaling, (1, 2), backend="ray" if args.ray else "local", object_name=args.object,
        seed=args.seed, ray_address=None if args.ray in (None, LOCAL) else args.ray,
        episodes_per_task=args.episodes_per_task, episode_steps=args.episode_steps,
    )  # fmt: skip
    print("| workers | pairs/s (steady) | pairs/s (with start-up) |\n|---|---|---|")
    for k, r in summary["runs"].items():
        print(f"| {k} | {r['steady_pairs_per_s']:.0f} | {r['pairs_per_s']:.0f} |")
    load = summary["load_average_before"][0]
    print(f"2 workers / 1 worker: {summary['speedup']:.2f}x (ideal 2.00x; load average "
          f"before: {load:.2f} on {os.cpu_count()} cores)")  # fmt: skip
    return summary


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--object", default="egg", choices=list(HAND_OBJECTS))
    parser.add_argument("--pairs", type=int, default=1_000_000)
    parser.add_argument("--episode-steps", type=int, default=100,
                        help="steps per episode (the report's 100-step sequences)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/hand"))
    parser.add_argument("--name", default=None,
                        help="file name (default pairs_OBJECT.h5)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--ray", nargs="?", const=LOCAL, default=None, metavar="ADDRESS",
                        help="collect on Ray: a local instance, or join the cluster at "
                        "ADDRESS")  # fmt: skip
    parser.add_argument("--episodes-per-task", type=int, default=10,
                        help="episodes per Ray task")  # fmt: skip
    parser.add_argument("--scaling", type=int, default=None, metavar="PAIRS",
                        help="pairs/s with 1 and 2 workers, PAIRS pairs each")  # fmt: skip
    parser.add_argument("--touch", action="store_true",
                        help="also store Gym's 97 touch sensors (the env's touch_sensors=True; "
                        "default name pairs_OBJECT_touch.h5)")  # fmt: skip
    parser.add_argument("--fresh", action="store_true", help="discard a partial earlier run")
    parser.add_argument("--json", type=Path, default=None, help="write the summary here")
    args = parser.parse_args(argv)
    for name in ("pairs", "episode_steps", "workers", "episodes_per_task"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")

    if args.scaling is not None:
        summary = scaling(args)
    else:
        default_name = f"pairs_{args.object}{'_touch' if args.touch else ''}.h5"
        path = args.out / (args.name or default_name)
        if args.fresh:
            partial_path(path).unlink(missing_ok=True)
        summary = collect_hand_pairs(
            path, pairs=args.pairs, object_name=args.object, episode_steps=args.episode_steps,
            seed=args.seed, workers=args.workers, resume=True,
            backend="ray" if args.ray else "local", episodes_per_task=args.episodes_per_task,
            ray_address=None if args.ray in (None, LOCAL) else args.ray, touch_sensors=args.touch,
        )  # fmt: skip
        summary["load_average_after"] = os.getloadavg()
    print(json.dumps(summary))
    if args.json is not None:
        with atomic_path(args.json, suffix=".json") as tmp:
            tmp.write_text(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main()
