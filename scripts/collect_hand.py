"""Collect Shadow-hand (joints, object pose) pairs under random joint motions (HDF5, streamed).

Example:
    python scripts/collect_hand.py --object egg --pairs 1000000 --out runs/hand
writes runs/hand/pairs_egg.h5. An interrupted run resumes from runs/hand/pairs_egg.partial.h5
(add --fresh to start over). 10 million pairs stream to disk in chunks.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from kopt_gym.envs.shadow_hand import HAND_OBJECTS
from kopt_gym.hand_collection import collect_hand_pairs
from kopt_gym.hand_pairs import partial_path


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
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--fresh", action="store_true", help="discard a partial earlier run")
    args = parser.parse_args(argv)

    path = args.out / f"pairs_{args.object}.h5"
    if args.fresh:
        partial_path(path).unlink(missing_ok=True)
    summary = collect_hand_pairs(path, pairs=args.pairs, object_name=args.object,
                                 episode_steps=args.episode_steps, seed=args.seed,
                                 workers=args.workers, resume=True)  # fmt: skip
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
