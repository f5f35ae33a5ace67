"""Figures people would rather see than read: top-down views of pushes (matplotlib, Agg)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from kopt_gym.io import atomic_path  # noqa: E402

__all__ = ["plot_pushes", "save_figure"]


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Save a figure atomically (temp file, then rename) and close it."""
    path = Path(path)
    with atomic_path(path, suffix=path.suffix) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_pushes(trajectories: Sequence, path: str | os.PathLike, max_pushes: int = 6) -> Path:
    """Top-down x-y paths (m) of finger, true and tracked object centre for a few pushes."""
    shown = list(trajectories)[:max_pushes]
    cols = min(3, len(shown))
    rows = math.ceil(len(shown) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    for ax, traj in zip(axes.flat, shown, strict=False):
        finger, true, tracked = traj.finger_pose, traj.object_pose, traj.tracked_object_pose
        ax.plot(finger[:, 4], finger[:, 5], color="tab:red", lw=1.5, label="finger")
        ax.plot(tracked[:, 4], tracked[:, 5], color="tab:orange", lw=0.8, alpha=0.8,
                label="tracked object")  # fmt: skip
        ax.plot(true[:, 4], true[:, 5], color="tab:blue", lw=1.5, label="true object")
        contact = np.asarray(traj.contact, bool)
        ax.scatter(finger[contact, 4], finger[contact, 5], s=3, color="k", label="contact")
        ax.plot(*true[0, 4:6], "o", color="tab:blue")
        ax.set_title(f"{traj.object_name} seed {traj.seed} ({len(traj)} frames)", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(shown) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="best")
    fig.suptitle("Pushes, top-down (world frame)")
    return save_figure(fig, path)
