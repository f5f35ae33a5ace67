"""Train the joint-angle MLP object tracker (predictors/mlp.py) on a hand-pair dataset.

Usage:
    python scripts/train_mlp.py --data PAIRS.h5 --out runs/mlp --iterations 100000 \\
        --checkpoint-every 5000 --seed 0 [--resume] [--update add|se3] [--val-fraction 0.1]

Whole episodes are held out for validation (``PairDataset.split_by_episode`` with ``--seed``).
Every ``--eval-every`` iterations the mean training loss and the held-out validation loss are
logged; every ``--checkpoint-every`` iterations ``ckpt_iter{N}.pt`` and ``last.pt`` are written
atomically, together with ``log.csv``, ``log.json`` and ``loss.png``. ``--resume`` continues
from ``last.pt``; since the batch of each iteration depends only on the seed and the iteration,
the result equals that of an uninterrupted run on CPU.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from pathlib import Path

from kopt_gym.errors import KoptGymError
from kopt_gym.hand_pairs import PairDataset
from kopt_gym.io import atomic_path, to_jsonable
from kopt_gym.plotting import plt, save_figure
from predictors.mlp import MLPPredictor

LOG_FIELDS = ("iteration", "train_loss", "val_loss", "seconds")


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
    p.add_argument("--update", choices=("add", "se3"), default="add")
    p.add_argument("--val-fraction", type=float, default=0.1)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--device", default="auto", help="auto, cpu or cuda")
    p.add_argument("--no-progress", action="store_true", help="hide the tqdm bar")
    args = p.parse_args(argv)
    for name in ("iterations", "checkpoint_every", "eval_every", "batch_size"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    return args


def write_logs(out: Path, history: list[dict]) -> None:
    """Rewrite log.csv, log.json and loss.png from the full history (atomic each)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=LOG_FIELDS)
    writer.writeheader()
    writer.writerows({k: h[k] for k in LOG_FIELDS} for h in history)
    with atomic_path(out / "log.csv", ".csv") as tmp:
        tmp.write_text(buf.getvalue())
    with atomic_path(out / "log.json", ".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(history), indent=1))
    fig, ax = plt.subplots(figsize=(6, 4))
    its = [h["iteration"] for h in history]
    ax.plot(its, [h["train_loss"] for h in history], label="train")
    val = [h["val_loss"] for h in history]
    if not all(math.isnan(v) for v in val):
        ax.plot(its, val, label="validation (held-out episodes)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("smooth L1 loss (standardised)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, out / "loss.png")


def main(argv: list[str] | None = None) -> MLPPredictor:
    args = parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    with PairDataset.open(args.data) as ds:
        train_rows, val_rows = ds.split_by_episode(args.val_fraction, args.seed)
        last = out / "last.pt"
        if args.resume and last.is_file():
            model = MLPPredictor.load(last, device=args.device)
            cfg = model.config
            if (cfg["update"], cfg["seed"]) != (args.update, args.seed):
                raise SystemExit(
                    f"{last} was trained with --update {cfg['update']} --seed {cfg['seed']}; "
                    "pass the same options to resume, or a new --out"
                )
            print(f"resuming from {last} at iteration {model.iteration}", file=sys.stderr)
        else:
            if args.resume:
                print(f"no {last}; starting a new run", file=sys.stderr)
            model = MLPPredictor(
                update=args.update,
                lr=args.lr,
                batch_size=args.batch_size,
                iterations=args.iterations,
                seed=args.seed,
                device=args.device,
            )
        with atomic_path(out / "config.json", ".json") as tmp:
            config = {"args": vars(args), "model": model.config, "n_train_rows": len(train_rows)}
            config["n_val_rows"] = len(val_rows)
            tmp.write_text(json.dumps(to_jsonable(config), indent=1, default=str))

        def on_eval(m: MLPPredictor) -> None:
            if m.iteration % args.checkpoint_every == 0 or m.iteration == args.iterations:
                m.save(out / f"ckpt_iter{m.iteration}.pt")
                m.save(last)
                write_logs(out, m.history)

        model.fit(
            ds,
            train_rows,
            val_rows=val_rows if len(val_rows) else None,
            iterations=args.iterations,
            eval_every=math.gcd(args.eval_every, args.checkpoint_every),
            resume=args.resume,
            callback=on_eval,
            progress=not args.no_progress,
        )
    if model.history:
        h = model.history[-1]
        print(
            f"iteration {h['iteration']}: train {h['train_loss']:.4g}, val {h['val_loss']:.4g}",
            file=sys.stderr,
        )
    return model


if __name__ == "__main__":
    try:
        main()
    except KoptGymError as e:  # bad data or checkpoint: the message says what to do
        sys.exit(f"train_mlp.py: error: {e}")
