"""A training run of the in-hand MLP on disk: config, checkpoints, logs, resume.

``train_run`` trains :class:`predictors.mlp.MLPPredictor` on a pair file with whole episodes
held out (``PairDataset.split_by_episode``). Every ``checkpoint_every`` iterations it writes
``ckpt_iter{N}.pt`` and ``last.pt`` atomically, with ``log.csv``, ``log.json`` and ``loss.png``;
``config.json`` records the options. ``resume=True`` continues from ``last.pt``; since the batch
of each iteration depends only on the seed and the iteration, the result equals that of an
uninterrupted run on CPU. ``scripts/train_mlp.py`` is its command line; the benchmark calls it.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from kopt_gym.envs.shadow_hand.pairs import PairDataset
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.io import atomic_path, to_jsonable
from kopt_gym.plotting import plt, save_figure
from predictors.mlp import MLPPredictor

__all__ = ["LOG_FIELDS", "train_run", "write_logs", "prefix_rows"]

LOG_FIELDS = ("iteration", "train_loss", "val_loss", "val_pos_mm", "val_rot_deg", "seconds",
              "sigma")  # fmt: skip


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
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    its = [h["iteration"] for h in history]
    ax.plot(its, [h["train_loss"] for h in history], label="train")
    val = [h["val_loss"] for h in history]
    if not all(math.isnan(v) for v in val):
        ax.plot(its, val, label="validation (held-out episodes, one step)")
        ax2.plot(its, [h["val_pos_mm"] for h in history], label="position (mm)")
        ax2.plot(its, [h["val_rot_deg"] for h in history], label="rotation (deg)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("smooth L1 loss (standardised)")
    ax.set_yscale("log")
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("one-step validation error")
    ax2.set_yscale("log")
    for a in (ax, ax2):
        a.grid(alpha=0.3)
        a.legend()
    save_figure(fig, out / "loss.png")


def prefix_rows(dataset: PairDataset, rows: np.ndarray, pairs: int | None) -> np.ndarray:
    """The first whole episodes of sorted ``rows`` holding at most ``pairs`` rows (all if None
    or more than there are): the data-size curve's nested training sets."""
    rows = np.sort(np.asarray(rows, dtype=np.int64))
    if pairs is None or pairs >= len(rows):
        return rows
    if pairs < 1:
        raise InvalidArgumentError(f"train pairs={pairs}; pass an int >= 1")
    episode = dataset.episode_ids[rows]
    ends = np.r_[np.flatnonzero(episode[1:] != episode[:-1]) + 1, len(rows)]  # episode ends
    whole = ends[ends <= pairs]
    return rows[: whole[-1] if len(whole) else ends[0]]


def train_run(
    data: str | Path,
    out: str | Path,
    model: dict[str, Any],
    iterations: int,
    checkpoint_every: int = 5000,
    eval_every: int = 1000,
    seed: int = 0,
    val_fraction: float = 0.1,
    resume: bool = False,
    train_pairs: int | None = None,
    progress: bool = True,
    device: str = "auto",
) -> MLPPredictor:
    """Train (or resume) an MLP run in ``out``; returns the trained model.

    Args:
        data: pair dataset file.
        out: run folder.
        model: :class:`MLPPredictor` keyword arguments (encoding, loss, sigma, noise, unroll,
            lr, batch_size, ...); ``seed`` and ``iterations`` come from here.
        train_pairs: train on the first whole training episodes holding at most this many
            pairs (the validation episodes are the same for every size).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with PairDataset.open(data) as ds:
        train_rows, val_rows = ds.split_by_episode(val_fraction, seed)
        train_rows = prefix_rows(ds, train_rows, train_pairs)
        last = out / "last.pt"
        options = {**model, "seed": seed, "iterations": iterations}
        if resume and last.is_file():
            mlp = MLPPredictor.load(last).to(device)
            fixed = {k: v for k, v in MLPPredictor(**options, device="cpu").config.items()
                     if k != "iterations"}  # fmt: skip
            differ = {k: (mlp.config[k], v) for k, v in fixed.items() if mlp.config[k] != v}
            if differ:
                raise InvalidArgumentError(
                    f"{last} was trained with other options {differ} (saved, asked); pass the "
                    "same options to resume, or a new run folder"
                )
            print(f"resuming from {last} at iteration {mlp.iteration}", file=sys.stderr)
            mlp.config["iterations"] = iterations
        else:
            if resume:
                print(f"no {last}; starting a new run", file=sys.stderr)
            mlp = MLPPredictor(**options, device=device)
        with atomic_path(out / "config.json", ".json") as tmp:
            config = {"data": str(data), "model": mlp.config, "n_train_rows": len(train_rows),
                      "n_val_rows": len(val_rows), "train_pairs": train_pairs,
                      "val_fraction": val_fraction}  # fmt: skip
            tmp.write_text(json.dumps(to_jsonable(config), indent=1, default=str))

        def on_eval(m: MLPPredictor) -> None:
            if m.iteration % checkpoint_every == 0 or m.iteration == iterations:
                m.save(out / f"ckpt_iter{m.iteration}.pt")
                m.save(last)
                write_logs(out, m.history)

        mlp.fit(
            ds,
            train_rows,
            val_rows=val_rows if len(val_rows) else None,
            iterations=iterations,
            eval_every=math.gcd(eval_every, checkpoint_every),
            resume=resume and mlp.is_fitted,
            callback=on_eval,
            progress=progress,
        )
    if mlp.history:
        h = mlp.history[-1]
        print(f"iteration {h['iteration']}: train {h['train_loss']:.4g}, val "
              f"{h['val_loss']:.4g} ({h['val_pos_mm']:.3g} mm, {h['val_rot_deg']:.3g} deg one "
              "step)", file=sys.stderr)  # fmt: skip
    return mlp
