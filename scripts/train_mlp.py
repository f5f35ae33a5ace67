"""Train the in-hand MLP object tracker (predictors/mlp.py) on a hand-pair dataset.

Usage:
    python scripts/train_mlp.py --data PAIRS.h5 --out runs/mlp --iterations 100000 \\
        --checkpoint-every 5000 --seed 0 [--resume]
    the report's model (world pose input, additive update, smooth L1 with sigma 0.3, one step);
    python scripts/train_mlp.py --data PAIRS.h5 --out runs/mlp_palm --inputs palm \\
        --update rotvec --loss geodesic --sigma auto --noise 0.007 0.08 --unroll 8 \\
        --batch-size 16 --extras velocities targets
    palm-frame 6-D input, rotation-vector update with a geodesic loss, noise injection and
    8-step unrolled training, with joint velocities and actuator targets as extra inputs
    (``--symmetry-axis 0 0 1`` scores the egg's or the pen's rotation by their axis instead: an
    ablation, measured worse on the egg; see predictors/mlp.py).

Whole episodes are held out for validation (``PairDataset.split_by_episode`` with ``--seed``).
Every ``--eval-every`` iterations the mean training loss and the held-out one-step validation
loss and errors are logged; every ``--checkpoint-every`` iterations ``ckpt_iter{N}.pt`` and
``last.pt`` are written atomically, together with ``log.csv``, ``log.json`` and ``loss.png``
(:mod:`predictors.mlp_run`). ``--resume`` continues from ``last.pt``; the result equals that of
an uninterrupted run on CPU. ``--threads`` sets torch's CPU threads (default 1).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from kopt_gym.errors import KoptGymError
from predictors.hand_encoding import EXTRAS, INPUTS, UPDATES
from predictors.mlp import LOSSES, MLPPredictor
from predictors.mlp_run import train_run


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="pair dataset (.h5)")
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument("--iterations", type=int, default=100_000)
    p.add_argument("--checkpoint-every", type=int, default=5000)
    p.add_argument(
        "--eval-every",
        type=int,
        default=1000,
        help="validation interval; reduced to gcd(eval-every, checkpoint-every)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--inputs", choices=INPUTS, default="world")
    p.add_argument("--update", choices=UPDATES, default="add")
    p.add_argument("--extras", nargs="*", choices=EXTRAS, default=[])
    p.add_argument("--loss", choices=LOSSES, default="smooth_l1")
    p.add_argument("--sigma", default="0.3", help="smooth-L1 sigma, or 'auto' (Huber scale)")
    p.add_argument(
        "--noise",
        type=float,
        nargs=2,
        default=(0.0, 0.0),
        metavar=("M", "RAD"),
        help="noise injected into the previous pose (max position m, rotation rad)",
    )
    p.add_argument(
        "--symmetry-axis",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="with --loss geodesic: score the rotation by the angle of this body axis (the "
        "egg's and the pen's: 0 0 1), plus --spin-weight times the full angle",
    )
    p.add_argument("--spin-weight", type=float, default=0.1,
                   help="weight of the full angle beside --symmetry-axis's")  # fmt: skip
    p.add_argument("--unroll", type=int, default=1, help="steps per training sequence")
    p.add_argument(
        "--unroll-from",
        type=int,
        default=0,
        help="one-step training until this iteration, unrolled afterwards",
    )
    p.add_argument(
        "--train-pairs",
        type=int,
        default=None,
        help="train on the first whole episodes holding this many pairs",
    )
    p.add_argument("--val-fraction", type=float, default=0.1)
    p.add_argument("--batch-size", type=int, default=128, help="sequences per iteration")
    p.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=[500, 500],
        help="hidden layer widths (the report's: 500 500)",
    )
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--device", default="auto", help="auto, cpu or cuda")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--no-progress", action="store_true", help="hide the tqdm bar")
    args = p.parse_args(argv)
    for name in ("iterations", "checkpoint_every", "eval_every", "batch_size", "unroll",
                 "threads"):  # fmt: skip
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.sigma != "auto":
        try:
            args.sigma = float(args.sigma)
        except ValueError:
            p.error(f"--sigma {args.sigma!r}: pass a positive number or 'auto'")
    return args


def model_options(args: argparse.Namespace) -> dict:
    """MLPPredictor keyword arguments from the command line."""
    return dict(inputs=args.inputs, update=args.update, extras=tuple(args.extras),
                loss=args.loss, sigma=args.sigma, noise=tuple(args.noise), unroll=args.unroll,
                unroll_from=args.unroll_from, spin_weight=args.spin_weight,
                symmetry_axis=None if args.symmetry_axis is None else tuple(args.symmetry_axis),
                lr=args.lr, batch_size=args.batch_size, hidden=tuple(args.hidden))  # fmt: skip


def main(argv: list[str] | None = None) -> MLPPredictor:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    return train_run(
        args.data, args.out, model_options(args), args.iterations,
        checkpoint_every=args.checkpoint_every, eval_every=args.eval_every, seed=args.seed,
        val_fraction=args.val_fraction, resume=args.resume, train_pairs=args.train_pairs,
        progress=not args.no_progress, device=args.device,
    )  # fmt: skip


if __name__ == "__main__":
    try:
        main()
    except KoptGymError as e:  # bad data, options or checkpoint: the message says what to do
        sys.exit(f"train_mlp.py: error: {e}")
