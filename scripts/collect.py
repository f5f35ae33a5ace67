"""Collect random single-finger pushes into trajectory datasets (one HDF5 file per object).

Example:
    python scripts/collect.py --object polyflap --episodes 60 --seed 0 --out runs/push
writes runs/push/push_polyflap.h5 and a top-down plot runs/push/push_polyflap.png.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from kopt_gym.dataset import TrajectoryDataset
from kopt_gym.envs.push.collection import collect_pushes, push_dataset_path
from kopt_gym.envs.push.env import PUSH_OBJECTS
from kopt_gym.envs.push.worlds import WORLDS
from kopt_gym.plotting import plot_pushes
from kopt_gym.tracker import PRESETS


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--object", nargs="+", default=["polyflap"],
                        choices=[*PUSH_OBJECTS, "all"], help="object(s) to push")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=60, help="pushes per object")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/push", help="output folder")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="processes")
    parser.add_argument("--randomize-physics", action="store_true",
                        help="sample mass, friction and centre of mass per push")  # fmt: skip
    parser.add_argument("--tracker", default="default", choices=list(PRESETS),
                        help="tracker error preset (kopt_gym.tracker.PRESETS)")  # fmt: skip
    parser.add_argument("--tracker-noise-scale", type=float, default=1.0)
    parser.add_argument("--world", default="matched", choices=list(WORLDS),
                        help="the nominal object or one with a reality gap")  # fmt: skip
    parser.add_argument("--min-contact-frames", type=int, default=10,
                        help="re-draw pushes that touch the object for fewer frames")  # fmt: skip
    parser.add_argument("--no-plot", action="store_true")
    args = parser.parse_args(argv)
    objects = list(PUSH_OBJECTS) if "all" in args.object else args.object

    for name in objects:
        path = push_dataset_path(args.out, name)
        start = time.perf_counter()
        collect_pushes(
            path, object_name=name, episodes=args.episodes, seed=args.seed,
            env_kwargs={"randomize_physics": args.randomize_physics, "world": args.world,
                        "tracker_noise": args.tracker,
                        "tracker_noise_scale": args.tracker_noise_scale},
            workers=args.workers, min_contact_frames=args.min_contact_frames,
        )  # fmt: skip
        elapsed = time.perf_counter() - start
        with TrajectoryDataset.open(path) as dataset:
            frames = int(dataset.lengths.sum())
            summary = {"object": name, "path": str(path), "pushes": len(dataset),
                       "frames": frames, "seconds": round(elapsed, 1),
                       "frames_per_s": round(frames / elapsed, 1)}  # fmt: skip
            if not args.no_plot:
                summary["plot"] = str(
                    plot_pushes(
                        dataset.select(range(min(6, len(dataset)))), path.with_suffix(".png")
                    )
                )
        print(json.dumps(summary))


if __name__ == "__main__":
    main()
