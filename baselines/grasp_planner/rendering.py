"""Pictures of the grasp hypotheses, as the paper's Fig. 6: the current grasp red, the next best
blue, the others grey.

- :func:`gripper_outline`: line segments of a parallel-gripper outline (two finger pads and the
  bar between them) at tool poses, for matplotlib;
- :func:`plot_hypotheses`: the top hypotheses on a partial cloud (3-D scatter, object frame);
- :class:`GraspPlanRender`: a wrapper whose ``render()`` draws the policy's hypotheses into the
  MuJoCo frame as renderer markers (thin boxes; the model is not modified), the technique of
  :class:`kopt_gym.wrappers.PredictionObserver`.
"""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

from baselines.grasp_planner.contact_model import PADS
from baselines.grasp_planner.hypotheses import GraspHypotheses
from kopt_gym import geometry

__all__ = ["ROLE_COLOURS", "gripper_outline", "plot_hypotheses", "GraspPlanRender"]

ROLE_COLOURS = {
    "current": (0.9, 0.1, 0.1, 0.9),
    "next": (0.1, 0.3, 0.95, 0.9),
    "other": (0.55, 0.55, 0.55, 0.45),
}


def gripper_outline(poses: np.ndarray, openings: np.ndarray) -> np.ndarray:
    """``(C, 5, 2, 3)`` segments (world or whatever frame the poses are in) of a gripper at tool
    poses ``(C, 7)`` with openings ``(C,)`` (m): each pad as a line along its length, the bar
    joining the pads' bases, and the wrist stem behind it."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 7)
    half = np.asarray(openings, dtype=float).reshape(-1) / 2
    z0, z1 = PADS.z_range
    segments = []
    for h in half:
        segments.append(
            [
                [[0, h, z0], [0, h, z1]],
                [[0, -h, z0], [0, -h, z1]],
                [[0, -h, z0], [0, h, z0]],
                [[0, 0, z0], [0, 0, z0 - 0.04]],
                [[0, 0, z1], [0, 0, z1]],  # a point at the tool's tip, keeps the shape (5, 2, 3)
            ]
        )
    local = np.asarray(segments)  # (C, 5, 2, 3)
    rot = geometry.rotation_matrices(poses[:, :4])  # (C, 3, 3)
    return np.einsum("cij,cspj->cspi", rot, local) + poses[:, None, None, 4:]


def plot_hypotheses(
    points: np.ndarray, hypotheses: GraspHypotheses, path: str | os.PathLike, top: int = 10,
    title: str = "",
) -> Path:  # fmt: skip
    """The first ``top`` grip waypoints of ``hypotheses`` on the cloud ``points`` ``(K, 3)``
    (object frame): the best red, the second blue, the rest grey (Fig. 6's colours)."""
    from kopt_gym.plotting import plt, save_figure

    shown = hypotheses.first(min(top, len(hypotheses)))
    segments = gripper_outline(shown.local[:, -1], shown.openings[:, -1])
    fig = plt.figure(figsize=(5.5, 5))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(*points.T, s=1, color="tab:orange", alpha=0.5)
    for j in range(len(shown) - 1, -1, -1):
        role = "current" if j == 0 else "next" if j == 1 else "other"
        for seg in segments[j]:
            ax.plot(*seg.T, color=ROLE_COLOURS[role][:3], lw=2 if j < 2 else 1)
    span = np.ptp(points, axis=0).max() / 2 + 0.03
    centre = points.mean(axis=0)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
        setter(c - span, c + span)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title or f"top {len(shown)} grasp hypotheses (red best, blue second)", fontsize=9)
    return save_figure(fig, path)


class GraspPlanRender(gym.Wrapper):
    """Draws ``policy.markers()`` (:meth:`GraspPlannerPolicy.markers`) into ``render()`` frames:
    one gripper outline (three thin boxes) per hypothesis' grip waypoint, coloured by role."""

    def __init__(self, env: gym.Env, policy) -> None:
        super().__init__(env)
        self.policy = policy
        self._renderer = env.unwrapped.mujoco_renderer

    def render(self):
        mode = self.env.render_mode
        markers = self.policy.markers()
        if mode not in ("rgb_array", "human") or not markers:
            return self.env.render()
        viewer = self._renderer._get_viewer(mode)
        ours = []
        for pose, role in markers:
            for marker in _gripper_boxes(pose, ROLE_COLOURS[role]):
                viewer.add_marker(**marker)
                ours.append(viewer._markers[-1])
        try:
            return self.env.render()
        finally:
            viewer._markers[:] = [m for m in viewer._markers if all(m is not o for o in ours)]


def _gripper_boxes(pose: np.ndarray, rgba) -> list[dict]:
    half = 0.034
    z0, z1 = PADS.z_range
    parts = [  # (centre in the tool frame, half sizes)
        ((0.0, half, (z0 + z1) / 2), (0.004, 0.002, (z1 - z0) / 2)),
        ((0.0, -half, (z0 + z1) / 2), (0.004, 0.002, (z1 - z0) / 2)),
        ((0.0, 0.0, z0), (0.004, half, 0.002)),
    ]
    rot = geometry.rotation_matrices(pose[:4])[0]
    return [
        {
            "type": mujoco.mjtGeom.mjGEOM_BOX,
            "size": np.asarray(size),
            "pos": pose[4:] + rot @ np.asarray(centre),
            "mat": rot.reshape(-1),
            "rgba": np.asarray(rgba),
        }
        for centre, size in parts
    ]
