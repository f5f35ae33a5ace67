"""Conditional kernel density motion predictor (paper, sec. III-A, eqs. 1-8).

Two conditional densities over the object's next pose change ``T^{O_t,O_{t+1}}`` are estimated
from training pushes with Gaussian product kernels: a **free-motion** model (eq. 3: object
orientation, height above the table, previous pose change) and a **collision** model (eq. 4: the
same plus the finger's pose relative to the object and the finger's motion). At every step the
sphere-to-point collision checker decides which one applies, and the predicted motion is the
argmax of ``p(out | in)`` (eq. 8), found by particle swarm optimisation (the paper's choice) or
by mean shift (the alternative the paper compared).

Feature blocks (all pose changes in the object's own frame, so nothing depends on x, y):

=================  =====  =====================================================================
block              dims   meaning
=================  =====  =====================================================================
``orientation``    4 | 3  ``"quaternion"`` (paper: O_t^rot with qw >= 0, which jumps where
                          the rotation passes 180 deg, e.g. at yaw +-180) or ``"gravity"``
                          (continuous and yaw-invariant: the world's down direction in the
                          object frame; the paper's O^{rot,z} idea, yaw cannot matter on a
                          flat table)
``height``         1      O_t z above the table top, m (``T^{G_t,O_t}``'s translation)
``finger``         3      finger centre in the object frame, m (``T^{O_t,F_t}``: the paper's
                          ``T^{F_t,O_t}``, inverted); K links: ``finger_0`` .. ``finger_{K-1}``,
                          each link's origin (eq. 4's N finger-object transforms)
``motion``         7 | 6  previous change, ``T^{O_{t-k},O_t}`` per frame (``k`` =
                          ``velocity_window``; the paper's ``k = 1``): ``"quaternion"`` (7-D,
                          qw >= 0) or ``"rotvec"`` (6-D rotation vector and translation)
``finger_motion``  3      the finger's planned displacement ``F_t -> F_{t+1}`` in the object
                          frame, m; K links: ``finger_motion_0`` .. (eq. 4's N finger motions)
``output``         7 | 6  the next change ``T^{O_t,O_{t+1}}``, in the ``motion`` parametrisation
=================  =====  =====================================================================

Free model: orientation, height, motion. Collision model: all blocks. With
``collision_output="carried"`` the collision model's output is the change from the object's pose
carried rigidly by the links (the best rigid motion of their sphere centres, Kabsch) to its next
pose, instead of ``T^{O_t,O_{t+1}}``, scaled by ``residual_scale`` (chosen from
``residual_scales`` by held-out rollouts, see :class:`KDEConfig`).

K contact links (eq. 4 with N = K fingers, e.g. the links of a hand holding an object): the
finger and finger-motion blocks repeat per link, each with its own bandwidth scale. A link enters
by its origin's position only, not its orientation: the model switch and the optimiser see a
link's spheres (:class:`kopt_gym.collision.LinkSpheres`), but 4 more dimensions per link would
leave a KDE on 11 trajectories (the paper's lift) with too few samples per kernel. For K = 1
every feature, block name and number is the push predictor's.

Why a window ``k > 1``: a tracked frame-to-frame change is mostly tracker jitter (about 1 mm
per frame at the default tracker, as large as the true motion of a pushed object), so with
``k = 1`` the model learns the jitter's mean reversion instead of the object's momentum.
Averaging the change over ``k`` frames divides the jitter's share by ``k``.

Bandwidths are per dimension, ``std_d * n^(-1 / (d + 4))`` (Scott's rule on the joint
input-output space) times a global scale and, with ``bandwidth="blocks"``, a scale per block.
Unless given, they are chosen on the training pushes only, by cross-validation over pushes:
in each of ``selection_folds`` folds, ``selection_pushes`` pushes are held out, the model is
fitted on the rest and the held-out pushes are rolled out open loop for ``selection_horizon``
frames from a few frames before their first finger contact (the approach before it is at rest).
The mean eq. (10) error against their (training-pose) reference over all folds picks the
velocity window from ``velocity_windows``, the global scale from ``bandwidth_grid``, then block
scales in one sweep (each block multiplied or divided by each factor of ``block_steps``, kept
only where the error falls by at least 2 %). Pushes are chaotic (a polyflap can turn either
way after a tiny change), so the held-out error is noisy: a single split of eight pushes chose
settings whose test errors differed threefold between splits, hence two folds, long rollouts,
few candidates and the 2 % rule.
Kernel sums are truncated to the ``neighbours`` nearest training inputs (a KD-tree on
bandwidth-scaled inputs); ``neighbours=None`` is the exact sum.

:meth:`KDEConfig.paper` is the paper-faithful configuration (quaternion features, ``k = 1``,
labels from the raw tracks, PSO, one global scale); :class:`KDEConfig` defaults are ours.
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import logsumexp

from kopt_gym import geometry, quaternion
from kopt_gym.collision import CollisionChecker, LinkSpheres
from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.envs.push.env import TABLE_HEIGHT, make_push_checker
from kopt_gym.errors import CheckpointError, InvalidArgumentError
from kopt_gym.io import to_jsonable
from predictors.base import MotionPredictor, as_link_poses, as_trajectories
from predictors.checkpoint import load_checkpoint, save_checkpoint
from predictors.pso import PSOConfig, minimize

__all__ = [
    "BLOCKS",
    "KDEConfig",
    "ConditionalKDE",
    "KDEPredictor",
    "MotionFeatures",
]

_VERSION = 3  # 3: K links (n_links, link_spheres); version 2 (push, K = 1) still loads
_READABLE_VERSIONS = (2, 3)
BLOCKS = ("orientation", "height", "finger", "motion", "finger_motion", "output")  # K = 1
_FREE_INPUT = ("orientation", "height", "motion")
_MAX_SELECTION_EVALS = 24  # rollout evaluations at most in one bandwidth selection
_SELECTION_LEAD = 5  # held-out rollouts start this many frames before the first contact
_MAX_WINDOW = 8  # frames of history a selection segment starts with (the longest window)
_MIN_GAIN = 0.02  # a block scale is changed only if the held-out error falls by 2 % or more
_LINK_BLOCK = re.compile(r"finger(_motion)?_\d+")  # per-link blocks of K > 1 links
_MAX_DIFF_ELEMENTS = 2**24  # floats of one batch's (b, n, d_in) differences without a tree


@dataclasses.dataclass(frozen=True)
class KDEConfig:
    """Settings of :class:`KDEPredictor` (lengths in m). See the module docstring.

    Attributes:
        orientation: ``"gravity"`` or ``"quaternion"`` (paper).
        frame: the frame of the finger, finger-motion, motion and output blocks: ``"object"``
            (paper: the object's body frame) or ``"heading"`` (the object's yaw frame: z up, x
            along the body x axis projected on the table; it does not turn as a cylinder rolls
            about its axis, so a rolling cylinder is one situation, not one per roll angle).
        change: parametrisation of the motion and output blocks, ``"rotvec"`` or
            ``"quaternion"`` (paper).
        collision_output: what the collision model predicts: ``"object"`` (paper: the object's
            own change ``T^{O_t,O_{t+1}}``) or ``"carried"`` (the object's change relative to
            being carried rigidly by the links: the residual after the best rigid motion of
            every link sphere centre from ``t`` to ``t+1``, :func:`kopt_gym.geometry.
            fit_rigid_motion`, is applied to ``O_t``; one finger: its translation). A held
            object's residual is about zero whatever the hand does, where the object's own
            change is a function of the links' motion that a local-constant kernel estimate
            only averages (it lags a lifting hand); a pushed object's residual is what slips.
        residual_scale: ``"carried"`` only: the fraction of the collision model's predicted
            residual that is applied (1: all of it; 0: a touched object moves rigidly with the
            links, the KDE still switching models and predicting free motion). A kernel
            estimate of a near-zero residual from jittering tracked labels has a small bias
            that integrates over an open-loop rollout; shrinking it trades that bias for the
            slips the residual does capture.
        residual_scales: candidate ``residual_scale`` chosen in :meth:`KDEPredictor.fit` by
            the same held-out rollouts as the bandwidths (after them, with the chosen
            bandwidths; also when ``bandwidth="fixed"``), or None to keep ``residual_scale``.
        velocity_window: ``k``, frames over which the previous change is averaged (paper: 1).
        velocity_windows: candidate ``k`` tried first by the bandwidth selection (with the
            global scale at 1), or None to keep ``velocity_window``. A long window averages
            the jitter away but lags behind a rolling object's changing speed; on the default
            tracker the RMS error of the k-frame estimate of the next true step was (k = 1, 2,
            4, 8) polyflap 1.74, 0.98, 0.61, 0.45 mm, double cylinder 1.72, 1.00, 0.75,
            0.91 mm, cylinder 2.28, 2.32, 3.27, 4.85 mm (it rolls at up to 14 cm/s), so the
            best window depends on the object.
        labels: which poses label training frames free or in contact: ``"cleaned"`` (the
            training poses cleaned by the kinematic optimiser, so tracker errors that sink the
            finger into the object or float it away count less) or ``"tracked"`` (paper; the
            training poses themselves).
        argmax: ``"mean_shift"`` or ``"pso"`` (paper) for eq. (8).
        bandwidth: ``"blocks"`` (global scale, then a scale per block), ``"global"`` (paper:
            one scale) or ``"fixed"`` (``bandwidth_scale`` and ``block_scales`` as given).
        bandwidth_scale: the global scale; None chooses it from ``bandwidth_grid``.
        block_scales: ``((block, scale), ...)`` fixed block scales (with ``"fixed"``).
        block_steps: factors tried per block in the coordinate-descent sweeps.
        neighbours: kernel sums over the k nearest inputs; None: exact.
        pose_source: train on ``"tracked"`` poses or on ``"true"`` ones (the oracle).
        pso_particles, pso_iterations: the PSO argmax's swarm.
        mean_shift_starts, mean_shift_iterations: mean shift from the outputs of the
            ``starts`` most heavily weighted neighbours, the best mode kept.
        contact_margin: finger within this of the surface: collision model, m.
        surface_spacing: collision checker point spacing, m.
        selection_horizon: frames of each held-out rollout segment that choose the bandwidths.
        selection_segments: consecutive segments per held-out push, from its first contact.
        selection_pushes: training pushes held out per fold.
        selection_folds: folds; each fold's pushes are held out in turn (at most half of all).
        seed: held-out split, PSO and optimiser seeds.
    """

    orientation: str = "gravity"
    frame: str = "heading"
    change: str = "rotvec"
    collision_output: str = "object"
    residual_scale: float = 1.0
    residual_scales: tuple[float, ...] | None = None
    velocity_window: int = 4
    velocity_windows: tuple[int, ...] | None = (1, 2, 4)
    labels: str = "cleaned"
    argmax: str = "mean_shift"
    bandwidth: str = "blocks"
    bandwidth_scale: float | None = None
    block_scales: tuple[tuple[str, float], ...] | None = None
    bandwidth_grid: tuple[float, ...] = (0.5, 0.7, 1.0, 1.4)
    block_steps: tuple[float, ...] = (2.0,)
    neighbours: int | None = 64
    pose_source: str = "tracked"
    pso_particles: int = 24
    pso_iterations: int = 15
    mean_shift_starts: int = 4
    mean_shift_iterations: int = 20
    contact_margin: float = 0.003
    surface_spacing: float = 0.005
    selection_horizon: int = 240
    selection_segments: int = 1
    selection_pushes: int = 8
    selection_folds: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        choices = {
            "orientation": ("gravity", "quaternion"),
            "frame": ("heading", "object"),
            "change": ("rotvec", "quaternion"),
            "collision_output": ("object", "carried"),
            "labels": ("cleaned", "tracked"),
            "argmax": ("mean_shift", "pso"),
            "bandwidth": ("blocks", "global", "fixed"),
            "pose_source": ("tracked", "true"),
        }
        for name, valid in choices.items():
            if getattr(self, name) not in valid:
                raise InvalidArgumentError(
                    f"KDEConfig.{name} must be one of {valid}, got {getattr(self, name)!r}"
                )
        if self.frame == "heading" and (self.change != "rotvec" or self.orientation != "gravity"):
            raise InvalidArgumentError(
                'KDEConfig.frame="heading" needs change="rotvec" and orientation="gravity" '
                "(a heading-frame rotation has no quaternion sign convention to follow)"
            )
        if not (isinstance(self.velocity_window, int) and self.velocity_window >= 1):
            raise InvalidArgumentError(
                f"KDEConfig.velocity_window must be an int >= 1, got {self.velocity_window!r}"
            )
        if self.velocity_windows is not None and (
            not self.velocity_windows or min(self.velocity_windows) < 1
        ):
            raise InvalidArgumentError("velocity_windows must hold ints >= 1 (or be None)")
        scales = (self.residual_scale, *(self.residual_scales or ()))
        if not all(np.isfinite(scales)) or min(scales) < 0 or self.residual_scales == ():
            raise InvalidArgumentError(
                "residual_scale and residual_scales must be finite and >= 0 (residual_scales "
                "non-empty, or None)"
            )
        if self.collision_output != "carried" and (
            self.residual_scale != 1.0 or self.residual_scales is not None
        ):
            raise InvalidArgumentError(
                'residual_scale(s) scale the carried residual: set collision_output="carried" '
                "or leave residual_scale=1.0, residual_scales=None"
            )
        quaternion_output = self.frame == "object" and self.change == "quaternion"
        if quaternion_output and (self.residual_scale != 1.0 or self.residual_scales is not None):
            raise InvalidArgumentError(
                "residual_scale(s) need a rotation-vector output: a quaternion does not scale "
                '(0 is no rotation at all); set change="rotvec" or frame="heading"'
            )
        if self.bandwidth_scale is not None and not self.bandwidth_scale > 0:
            raise InvalidArgumentError("bandwidth_scale must be > 0 (or None to choose it)")
        if self.neighbours is not None and self.neighbours < 1:
            raise InvalidArgumentError("neighbours must be >= 1 (or None for the exact sum)")
        if not self.bandwidth_grid or min(self.bandwidth_grid) <= 0:
            raise InvalidArgumentError("bandwidth_grid must hold positive scales")
        if any(s <= 1.0 for s in self.block_steps):
            raise InvalidArgumentError("block_steps must be factors > 1")
        for block, scale in self.block_scales or ():
            if not (block in BLOCKS or _LINK_BLOCK.fullmatch(str(block))) or not scale > 0:
                raise InvalidArgumentError(
                    f"block_scales entries must be (block, scale > 0) with block in {BLOCKS} "
                    f"(K = 1) or a per-link block finger_<i> / finger_motion_<i>, got "
                    f"{(block, scale)!r}"
                )
        if self.bandwidth == "fixed" and self.bandwidth_scale is None:
            raise InvalidArgumentError('bandwidth="fixed" needs bandwidth_scale')
        if (
            min(
                self.mean_shift_starts,
                self.mean_shift_iterations,
                self.selection_segments,
                self.selection_pushes,
                self.selection_folds,
            )
            < 1
            or self.selection_horizon < 3
        ):
            raise InvalidArgumentError(
                "mean_shift_starts, mean_shift_iterations, selection_segments, selection_pushes "
                "and selection_folds must be >= 1, selection_horizon >= 3"
            )

    @classmethod
    def paper(cls, **changes: Any) -> KDEConfig:
        """The paper-faithful settings (and kopt-gym 0.1's): quaternion orientation and
        changes, the previous frame's change, labels from the training tracks, PSO, one
        bandwidth scale chosen from the grid on 8 held-out pushes over 150 frames (from a few
        frames before their first contact)."""
        paper = cls(orientation="quaternion", frame="object", change="quaternion",
                    velocity_window=1, velocity_windows=None, labels="tracked", argmax="pso",
                    bandwidth="global", bandwidth_grid=(0.35, 0.5, 0.7, 1.0, 1.4),
                    selection_horizon=150, selection_segments=1, selection_pushes=8,
                    selection_folds=1)  # fmt: skip
        return dataclasses.replace(paper, **changes)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["bandwidth_grid"] = list(self.bandwidth_grid)
        out["block_steps"] = list(self.block_steps)
        out["velocity_windows"] = None if self.velocity_windows is None else list(
            self.velocity_windows)  # fmt: skip
        out["residual_scales"] = None if self.residual_scales is None else list(
            self.residual_scales)  # fmt: skip
        out["block_scales"] = (
            None if self.block_scales is None else [list(b) for b in self.block_scales]
        )
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> KDEConfig:
        data = dict(data)
        data["bandwidth_grid"] = tuple(data["bandwidth_grid"])
        data["block_steps"] = tuple(data["block_steps"])
        if data.get("velocity_windows") is not None:
            data["velocity_windows"] = tuple(int(k) for k in data["velocity_windows"])
        if data.get("block_scales") is not None:
            data["block_scales"] = tuple((str(b), float(s)) for b, s in data["block_scales"])
        if data.get("residual_scales") is not None:
            data["residual_scales"] = tuple(float(a) for a in data["residual_scales"])
        return cls(**data)


# ---------------------------------------------------------------------------- features


class MotionFeatures:
    """Builds the blocks of the module docstring, for a whole track or for one step.

    Args:
        config: the orientation, frame, change parametrisation and velocity window.
        window: the velocity window (default ``config.velocity_window``).
        n_links: K, the number of contact links (1: the push finger).
        table_height: z of the table top (world, m) for the height block.
    """

    def __init__(self, config: KDEConfig, window: int | None = None, n_links: int = 1,
                 table_height: float = TABLE_HEIGHT) -> None:  # fmt: skip
        self.orientation = config.orientation
        self.frame = config.frame
        self.change = config.change
        self.window = config.velocity_window if window is None else int(window)
        self.n_links = int(n_links)
        self.table_height = float(table_height)
        n_orient = 4 if self.orientation == "quaternion" else 3
        n_change = 7 if self.change == "quaternion" else 6
        if self.n_links == 1:
            fingers, motions = ("finger",), ("finger_motion",)
        else:
            fingers = tuple(f"finger_{i}" for i in range(self.n_links))
            motions = tuple(f"finger_motion_{i}" for i in range(self.n_links))
        self.free_input = ("orientation", "height", "motion")
        self.collision_input = ("orientation", "height", *fingers, "motion", *motions)
        self.blocks = ("orientation", "height", *fingers, "motion", *motions, "output")
        self.sizes = {"orientation": n_orient, "height": 1, "motion": n_change,
                      "output": n_change, **dict.fromkeys(fingers + motions, 3)}  # fmt: skip

    def block_of_dims(self, blocks: Sequence[str]) -> list[str]:
        """The block name of every dimension of a concatenation of ``blocks``."""
        return [b for b in blocks for _ in range(self.sizes[b])]

    # ---------------------------------------------------------------- frames
    @staticmethod
    def heading(rot: np.ndarray) -> np.ndarray:
        """``(N, 3, 3)`` yaw-only rotations of the heading frames of body rotations ``rot``.

        x is the body x axis projected on the table (the body y axis where x is within 25 deg
        of vertical), z is world up.
        """
        axis = rot[:, :, 0].copy()
        steep = np.abs(axis[:, 2]) > 0.9
        axis[steep] = rot[steep, :, 1]
        yaw = np.arctan2(axis[:, 1], axis[:, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        out = np.zeros((len(rot), 3, 3))
        out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
        out[:, 2, 2] = 1.0
        return out

    def _frame(self, cur: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body rotations ``(N, 3, 3)`` of ``cur`` and the feature frame's rotations."""
        rot = quaternion.to_matrix(cur[:, :4])
        return rot, (rot if self.frame == "object" else self.heading(rot))

    def _orientation(self, quat: np.ndarray, rot: np.ndarray) -> np.ndarray:
        if self.orientation == "quaternion":
            return np.where(quat[:, :1] < 0.0, -quat, quat)
        return -rot[:, 2, :]  # world down (0, 0, -1) in the body frame: R^T (0, 0, -1)

    # ---------------------------------------------------------------- changes
    def _heading_change(self, a: np.ndarray, b: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """``(N, 6)`` change from poses ``a`` to ``b``: the world rotation ``R_b R_a^T`` and the
        world displacement, both expressed in ``frame`` ``(N, 3, 3)``."""
        conj_a = a[:, :4] * np.array([1.0, -1.0, -1.0, -1.0])
        world = quaternion.to_rotvec(quaternion.multiply(b[:, :4], conj_a))  # (N, 3)
        rot = np.einsum("nji,nj->ni", frame, world)
        move = np.einsum("nji,nj->ni", frame, b[:, 4:] - a[:, 4:])
        return np.concatenate([rot, move], axis=1)

    def encode_change(self, a: np.ndarray, b: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """``(N, 7 | 6)`` feature of the change from poses ``a`` to ``b`` ``(N, 7)``."""
        if self.frame == "heading":
            return self._heading_change(a, b, frame)
        change = geometry.pose_change(a, b)
        if self.change == "quaternion":
            return geometry.canonical(change)
        return geometry.change_to_vector(change)

    def output(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``(N, 7 | 6)`` output feature of the change from poses ``a`` to ``b`` ``(N, 7)``, in
        ``a``'s feature frame (the inverse of :meth:`apply`)."""
        return self.encode_change(a, b, self._frame(a)[1])

    def apply(self, cur: np.ndarray, feature: np.ndarray) -> np.ndarray:
        """The next pose ``(7,)`` from the current one ``(7,)`` and an output feature."""
        return self.apply_many(cur[None], feature[None])[0]

    def apply_many(self, cur: np.ndarray, feature: np.ndarray) -> np.ndarray:
        """:meth:`apply` of ``(N, 7)`` poses and ``(N, 7 | 6)`` output features at once."""
        if self.frame == "heading":
            frame = self._frame(cur)[1]  # (N, 3, 3)
            turn = (frame @ feature[:, :3, None])[..., 0]  # stacked: as frame @ v per row
            quat = quaternion.multiply(quaternion.from_rotvec(turn), cur[:, :4])
            move = (frame @ feature[:, 3:, None])[..., 0]
            norm = np.linalg.norm(quat, axis=1, keepdims=True)
            return np.concatenate([quat / norm, cur[:, 4:] + move], axis=1)
        if self.change == "quaternion":
            change = np.array(feature, dtype=float)
            change[:, :4] /= np.linalg.norm(change[:, :4], axis=1, keepdims=True)
        else:
            change = geometry.vector_to_change(feature)
        return geometry.compose(cur, change)

    def motion(self, earlier: np.ndarray, cur: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """Per-frame change from ``earlier`` (k frames back) to ``cur``, ``(N, 7)`` each."""
        if self.frame == "heading":
            return self._heading_change(earlier, cur, frame) / self.window
        change = geometry.pose_change(earlier, cur)
        if self.window == 1:
            return self.encode_change(earlier, cur, frame)
        vector = geometry.change_to_vector(change) / self.window
        if self.change == "quaternion":
            return geometry.canonical(geometry.vector_to_change(vector))
        return vector

    def inputs(self, earlier, cur, finger, finger_next) -> tuple[np.ndarray, np.ndarray]:
        """Free ``(N, d_free)`` and collision ``(N, d_coll)`` inputs.

        Args:
            earlier, cur: ``(N, 7)`` object poses ``k`` frames back and now (world).
            finger, finger_next: ``(N, K, 3)`` link origins (or ``(N, 3)`` finger centres) now
                and at the next frame (world).
        """
        rot, frame = self._frame(cur)
        orientation = self._orientation(cur[:, :4], rot)
        height = (cur[:, 6] - self.table_height)[:, None]
        motion = self.motion(earlier, cur, frame)
        n, k = len(cur), self.n_links
        # all links at once as N K rows (for K = 1 exactly the one-finger computation)
        frames = np.repeat(frame, k, axis=0)  # (N K, 3, 3)
        finger = np.reshape(finger, (n * k, 3))
        finger_next = np.reshape(finger_next, (n * k, 3))
        origin = np.repeat(cur[:, 4:], k, axis=0)
        finger_in_object = np.einsum("nji,nj->ni", frames, finger - origin).reshape(n, 3 * k)
        finger_motion = np.einsum("nji,nj->ni", frames, finger_next - finger).reshape(n, 3 * k)
        free = np.concatenate([orientation, height, motion], axis=1)
        collision = np.concatenate([orientation, height, finger_in_object, motion,
                                    finger_motion], axis=1)  # fmt: skip
        return free, collision

    def track(self, poses: np.ndarray, finger: np.ndarray):
        """Inputs and outputs of every frame ``t = 1 .. T-2`` of a track; ``finger`` ``(T, K,
        3)`` link origins or ``(T, 3)`` finger centres (world).

        The change before frame 0 is taken as zero (a push starts with the object at rest), so
        frame ``t < k`` averages over ``[0, t]`` as if the object had rested before.

        Returns:
            ``(free (T-2, .), collision (T-2, .), output (T-2, .))``.
        """
        t = np.arange(1, len(poses) - 1)
        earlier = poses[np.maximum(t - self.window, 0)]
        free, coll = self.inputs(earlier, poses[t], finger[t], finger[t + 1])
        out = self.output(poses[t], poses[t + 1])
        return free, coll, out


# ---------------------------------------------------------------------------- density


class ConditionalKDE:
    """``p(y | x)`` from pairs by Gaussian product kernels (eqs. 5-7), argmax by PSO (eq. 8) or
    mean shift.

    Args:
        inputs: ``(n, d_in)`` training inputs; outputs: ``(n, d_out)`` training outputs.
        scale: bandwidth multiplier of Scott's rule.
        neighbours: truncate kernel sums to the k nearest inputs (None: all n).
        input_scales, output_scales: ``(d_in,)`` / ``(d_out,)`` extra per-dimension
            multipliers (block scales), default 1.
    """

    def __init__(self, inputs: np.ndarray, outputs: np.ndarray, scale: float = 1.0,
                 neighbours: int | None = 64, input_scales: np.ndarray | None = None,
                 output_scales: np.ndarray | None = None) -> None:  # fmt: skip
        inputs, outputs = np.asarray(inputs, float), np.asarray(outputs, float)
        if len(inputs) == 0 or len(inputs) != len(outputs):
            raise InvalidArgumentError(
                f"need matching, non-empty inputs and outputs, got {len(inputs)} and "
                f"{len(outputs)} rows"
            )
        n, d_in = len(inputs), inputs.shape[1]
        factor = scale * n ** (-1.0 / (d_in + outputs.shape[1] + 4))
        spread = np.concatenate([inputs, outputs], axis=1).std(axis=0)
        spread = np.maximum(spread, 1e-4 * max(spread.max(), 1e-9))  # constant dims
        self.inputs, self.outputs = inputs, outputs
        self.scale = float(scale)
        ones_in, ones_out = np.ones(d_in), np.ones(outputs.shape[1])
        self.h_in = factor * spread[:d_in] * (ones_in if input_scales is None else input_scales)
        self.h_out = factor * spread[d_in:] * (ones_out if output_scales is None else
                                               output_scales)  # fmt: skip
        self.neighbours = None if neighbours is None else min(int(neighbours), n)
        self._scaled_outputs = outputs / self.h_out
        self._scaled_inputs = inputs / self.h_in
        # In more than ~8 dimensions a KD-tree visits most leaves: one pass is faster there.
        brute = d_in > 8 and self.neighbours is not None and self.neighbours < n
        self._tree = None
        if self.neighbours is not None and not brute:
            self._tree = cKDTree(self._scaled_inputs)

    def __len__(self) -> int:
        return len(self.inputs)

    def log_weights(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the samples used and their log input-kernel weights (eq. 6 terms)."""
        index, log_w = self.log_weights_many(np.asarray(x, float)[None])
        return index[0], log_w[0]

    def log_weights_many(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`log_weights` of ``(B, d_in)`` inputs at once: ``(B, k)`` indices and log
        weights."""
        z = np.asarray(x, float) / self.h_in  # (B, d_in)
        if self._tree is not None:
            dist, index = self._tree.query(z, k=self.neighbours)
            return index.reshape(len(z), -1), -0.5 * dist.reshape(len(z), -1) ** 2
        # without a tree, (b, n, d_in) differences for b inputs at a time (~128 MB at most)
        step = max(1, _MAX_DIFF_ELEMENTS // self._scaled_inputs.size)
        parts = [self._brute_weights(z[i : i + step]) for i in range(0, len(z), step)]
        if len(parts) == 1:
            return parts[0]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def _brute_weights(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`log_weights_many` of bandwidth-scaled inputs ``z`` ``(b, d_in)`` by one pass
        over all samples (no tree)."""
        diff = self._scaled_inputs[None] - z[:, None]  # (b, n, d_in)
        if self.neighbours is None:
            index = np.broadcast_to(np.arange(len(self.inputs)), (len(z), len(self.inputs)))
            return index, -0.5 * np.sum(diff**2, axis=2)
        all_sq = np.einsum("bnd,bnd->bn", diff, diff)
        index = np.argpartition(all_sq, self.neighbours - 1, axis=1)[:, : self.neighbours]
        return index, -0.5 * np.take_along_axis(all_sq, index, axis=1)

    def log_density(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Unnormalised ``log p(y | x)`` for ``(P, d_out)`` candidates ``y`` (eq. 7)."""
        index, log_w = self.log_weights(x)
        return self._log_density(np.atleast_2d(y), index, log_w)

    def _log_density(self, y: np.ndarray, index: np.ndarray, log_w: np.ndarray) -> np.ndarray:
        diff = (y / self.h_out)[:, None, :] - self._scaled_outputs[index][None]  # (P, k, d)
        return logsumexp(log_w[None, :] - 0.5 * np.einsum("pkd,pkd->pk", diff, diff), axis=1)

    def argmax(self, x: np.ndarray, pso: PSOConfig, rng: np.random.Generator) -> np.ndarray:
        """The most probable output ``(d_out,)`` for input ``x`` (eq. 8), by PSO."""
        index, log_w = self.log_weights(x)
        order = np.argsort(log_w)[::-1]
        top = self.outputs[index[order[: max(2, pso.n_particles // 2)]]]
        lower = top.min(axis=0) - 2.0 * self.h_out
        upper = top.max(axis=0) + 2.0 * self.h_out
        result = minimize(
            lambda y: -self._log_density(y, index, log_w), lower, upper, config=pso, rng=rng,
            x0=top,
        )  # fmt: skip
        return result.x

    def mean_shift(self, x: np.ndarray, starts: int = 8, iterations: int = 20) -> np.ndarray:
        """The most probable output ``(d_out,)`` for input ``x`` by mean shift.

        ``p(y | x)`` is a Gaussian mixture over the neighbours' outputs with weights from the
        input kernel; mean shift climbs it from the ``starts`` most heavily weighted outputs at
        once (fixed-point iteration ``y <- sum_i w_i K_i(y) y_i / sum_i w_i K_i(y)``) and the
        end point of highest density wins.
        """
        return self.mean_shift_many(np.asarray(x, float)[None], starts, iterations)[0]

    def mean_shift_many(self, x: np.ndarray, starts: int = 8, iterations: int = 20) -> np.ndarray:
        """:meth:`mean_shift` of ``(B, d_in)`` inputs at once -> ``(B, d_out)``: one array pass
        per iteration for every input still moving, each stopping where :meth:`mean_shift`
        alone would (the stacked products equal the per-input ones bit for bit)."""
        index, log_w = self.log_weights_many(x)  # (B, k)
        points = self._scaled_outputs[index]  # (B, k, d) in bandwidth units
        points_t = points.transpose(0, 2, 1)  # (B, d, k)
        sq_points = np.einsum("bkd,bkd->bk", points, points)
        order = np.argsort(log_w, axis=1)[:, ::-1][:, : min(starts, index.shape[1])]
        y = np.take_along_axis(points, order[..., None], axis=1)  # (B, S, d)
        moving = np.arange(len(y))
        self.mean_shift_iterations = 0
        for _ in range(iterations):
            self.mean_shift_iterations += 1
            # log w_i - |y - y_i|^2 / 2, up to a per-row constant
            logit = (log_w[moving, None, :] + y[moving] @ points_t[moving]
                     - 0.5 * sq_points[moving, None, :])  # fmt: skip
            logit -= logit.max(axis=2, keepdims=True)
            weight = np.exp(logit)
            y_new = (weight @ points[moving]) / weight.sum(axis=2, keepdims=True)
            shift = np.abs(y_new - y[moving]).max(axis=(1, 2))
            y[moving] = y_new
            moving = moving[shift >= 1e-2]  # a hundredth of a bandwidth
            if not moving.size:
                break
        sq = (np.einsum("bsd,bsd->bs", y, y)[..., None] + sq_points[:, None, :]
              - 2.0 * y @ points_t)  # fmt: skip
        logit = log_w[:, None, :] - 0.5 * sq
        peak = logit.max(axis=2)
        density = peak + np.log(np.exp(logit - peak[..., None]).sum(axis=2))  # (B, S)
        return y[np.arange(len(y)), np.argmax(density, axis=1)] * self.h_out


# ---------------------------------------------------------------------------- predictor


@dataclasses.dataclass
class _Pairs:
    free_in: np.ndarray
    free_out: np.ndarray
    coll_in: np.ndarray
    coll_out: np.ndarray


class KDEPredictor(MotionPredictor):
    """The paper's KDE motion predictor for one push object.

    Args:
        object_name: push object (for its collision checker): see ``kopt_gym.envs.PUSH_OBJECTS``.
        config: :class:`KDEConfig` (``KDEConfig.paper()`` for the paper's settings).
        optimizer: a kinematic optimiser (``predictors.kinematic.KinematicOptimizer``) applied
            after every predicted step (the paper's "optimisation post prediction"), or None.
        checker: collision checker that switches the models (default: the push scene's); its
            table height is the height block's zero.
        links: the contact links' spheres ``(K, S, 4)`` for K links (a hand), or None: one
            sphere of the checker's finger radius at each link's origin (the push finger).
        clean_config: settings of the optimiser that cleans training tracks for
            ``labels="cleaned"`` (default: ``KinematicConfig()``, and for K > 1 links the same
            with ``height_term=False``, as the paper for multi-finger contact).

    K, the number of links, is fixed by :meth:`fit` (:attr:`n_links`); :meth:`reset`,
    :meth:`predict` and :meth:`rollout` then take ``(.., K, 7)`` link poses, or ``(.., 7)`` for
    K = 1.
    """

    name = "kde"

    def __init__(self, object_name: str, config: KDEConfig | None = None, optimizer=None,
                 checker: CollisionChecker | None = None, links: LinkSpheres | None = None,
                 clean_config=None) -> None:  # fmt: skip
        self.object_name = object_name
        self.config = config or KDEConfig()
        if not isinstance(self.config, KDEConfig):
            raise InvalidArgumentError(
                f"config must be a KDEConfig, got {type(self.config).__name__}"
            )
        self.checker = checker or make_push_checker(
            object_name, spacing=self.config.surface_spacing, seed=self.config.seed,
            contact_margin=self.config.contact_margin,
        )  # fmt: skip
        if links is not None and not isinstance(links, LinkSpheres):
            raise InvalidArgumentError(
                f"links must be a kopt_gym.collision.LinkSpheres or None, got "
                f"{type(links).__name__}"
            )
        self.links = links
        self.clean_config = clean_config
        self.optimizer = optimizer
        radius = np.asarray(self.checker.finger_radius)  # one radius, or one per finger
        self.n_links = links.n_links if links is not None else max(1, radius.size)
        self.features = self._new_features()
        self.free: ConditionalKDE | None = None
        self.collision: ConditionalKDE | None = None
        self.scales: dict[str, Any] = {}
        self.selection: dict[str, Any] = {}
        self.residual_scale = self.config.residual_scale  # chosen by fit from residual_scales
        self.label_agreement: float | None = None
        self._pso = PSOConfig(
            n_particles=self.config.pso_particles,
            max_iter=self.config.pso_iterations,
            tol=1e-6,
            patience=3,
        )
        self._rng = np.random.default_rng(self.config.seed)
        self._set_links(self.n_links)
        self._history: list[np.ndarray] = []
        self._links: np.ndarray | None = None  # (K, 7) current link poses
        self._frame_index = 0
        self.last_model: str = ""
        # (frame, pose before, pose after) of every step the optimiser changed since reset
        self.corrections: list[tuple[int, np.ndarray, np.ndarray]] = []

    # -------------------------------------------------------------- links
    def _new_features(self, window: int | None = None) -> MotionFeatures:
        return MotionFeatures(self.config, window, self.n_links, self.checker.table_height)

    def _set_links(self, n_links: int) -> None:
        """Fix K; the sphere radii and contact distances of the per-step switch."""
        if self.links is not None and self.links.n_links != n_links:
            raise InvalidArgumentError(
                f"the trajectories have K = {n_links} links but links (LinkSpheres) describes "
                f"{self.links.n_links}; pass spheres for every link"
            )
        radius = np.asarray(self.checker.finger_radius, float)
        if self.links is None and radius.ndim == 1 and len(radius) != n_links:
            raise InvalidArgumentError(
                f"the checker has {len(radius)} finger radii but the trajectories have K = "
                f"{n_links} links; pass links=LinkSpheres(...) or one radius per link"
            )
        self.n_links = int(n_links)
        radii = (np.broadcast_to(radius, (n_links,)) if self.links is None else
                 self.links.radii)  # fmt: skip
        # radii of the spheres now and after the next move (None: the checker's one radius)
        one_radius = self.links is None and radius.ndim == 0
        self._sphere_radii = None if one_radius else np.tile(radii, 2)
        self._contact_distance = np.tile(radii, 2) + float(self.checker.contact_margin)
        if self.optimizer is not None:
            links = getattr(self.optimizer, "links", None)
            if links is not None and links.n_links != n_links:
                raise InvalidArgumentError(
                    f"the optimizer's links have K = {links.n_links} but the predictor has "
                    f"K = {n_links}; build both with the same LinkSpheres"
                )

    def _centres(self, link_poses: np.ndarray) -> np.ndarray:
        """World sphere centres ``(..., M, 3)`` of link poses ``(..., K, 7)``."""
        return link_poses[..., 4:] if self.links is None else self.links.centres(link_poses)

    # -------------------------------------------------------------- fitting
    @property
    def is_fitted(self) -> bool:
        return self.free is not None and self.collision is not None

    def with_optimizer(self, optimizer) -> KDEPredictor:
        """A predictor sharing this one's fitted densities, with another post-optimiser."""
        clone = object.__new__(KDEPredictor)
        clone.__dict__.update(self.__dict__)
        clone.optimizer = optimizer
        clone._rng = np.random.default_rng(self.config.seed)
        clone._set_links(self.n_links)
        clone._history = []
        clone._links = None
        clone.corrections = []
        return clone

    def _poses(self, traj: Trajectory) -> np.ndarray:
        return traj.tracked_object_pose if self.config.pose_source == "tracked" else (
            traj.object_pose)  # fmt: skip

    def _label_poses(self, trajectories: Sequence[Trajectory], cleaned) -> list[np.ndarray]:
        """Per push, the poses that label frames free or in contact (see ``labels``)."""
        if self.config.labels == "tracked" or self.config.pose_source == "true":
            return [self._poses(t) for t in trajectories]
        if cleaned is not None:
            if len(cleaned) != len(trajectories):
                raise InvalidArgumentError(
                    f"cleaned has {len(cleaned)} tracks for {len(trajectories)} pushes"
                )
            return [np.asarray(c, float) for c in cleaned]
        from predictors.kinematic import KinematicConfig, KinematicOptimizer

        config = self.clean_config or KinematicConfig(height_term=self.n_links == 1)
        optimizer = KinematicOptimizer(self.checker, config, rng=self.config.seed,
                                       links=self.links)  # fmt: skip
        return [optimizer.clean_track_links(self._poses(t), t.link_poses) for t in trajectories]

    def _touching(self, poses: np.ndarray, links: np.ndarray, links_next: np.ndarray):
        """(N,) bool: the checker sees a link sphere (now or after the links' next move)
        touching; ``links``, ``links_next`` ``(N, K, 7)``."""
        centres = np.concatenate([self._centres(links), self._centres(links_next)], axis=1)
        return self.checker.touching(poses, centres, self._sphere_radii).any(axis=1)

    def _touching_step(self, cur: np.ndarray, links: np.ndarray, links_next: np.ndarray):
        """(B,) bool: a link sphere touches the object at pose ``cur`` ``(B, 7)``, now or after
        the links' move from ``links`` to ``links_next`` ``(B, K, 7)`` (the per-step switch: the
        checker's touching() without its per-call validation)."""
        rot = quaternion.to_matrix(cur[:, :4])  # (B, 3, 3)
        centres = np.concatenate([self._centres(links), self._centres(links_next)], axis=1)
        body = (centres - cur[:, None, 4:]) @ rot  # R^T (c - p), (B, 2 M, 3)
        nearest = self.checker.surface_tree.query(body.reshape(-1, 3))[0].reshape(len(cur), -1)
        return np.any(nearest < self._contact_distance, axis=1)

    def _carried(self, poses: np.ndarray, links: np.ndarray, links_next: np.ndarray):
        """``(N, 7)`` object poses ``poses`` moved by the best rigid motion of the link sphere
        centres from ``links`` to ``links_next`` ``(N, K, 7)`` (``collision_output="carried"``'s
        base pose)."""
        motion = geometry.fit_rigid_motion(self._centres(links), self._centres(links_next))
        return geometry.compose(motion, poses)

    def _pairs(self, trajectories: Sequence[Trajectory], labels: Sequence[np.ndarray]) -> _Pairs:
        parts: list[list[np.ndarray]] = [[], [], [], []]
        truth_agree = []
        for traj, label_poses in zip(trajectories, labels, strict=True):
            links = traj.link_poses  # (T, K, 7)
            poses = self._poses(traj)
            free, coll, out = self.features.track(poses, links[..., 4:])
            t = np.arange(1, len(traj) - 1)
            touching = self._touching(label_poses[t], links[t], links[t + 1])
            true_touch = self._touching(traj.object_pose[t], links[t], links[t + 1])
            truth_agree.append(touching == true_touch)
            out_coll = out
            if self.config.collision_output == "carried":
                base = self._carried(poses[t], links[t], links[t + 1])
                out_coll = self.features.output(base, poses[t + 1])
            for part, value in zip(
                parts,
                (free[~touching], out[~touching], coll[touching], out_coll[touching]),
                strict=True,
            ):
                part.append(value)
        self.label_agreement = float(np.mean(np.concatenate(truth_agree)))
        return _Pairs(*(np.concatenate(p) for p in parts))

    def fit(self, trajectories: TrajectoryDataset | Sequence[Trajectory],
            cleaned: Sequence[np.ndarray] | None = None) -> KDEPredictor:  # fmt: skip
        """Build both densities from pushes of this object; choose bandwidths if not given.

        Args:
            trajectories: training pushes.
            cleaned: optional ``(T, 7)`` kinematically cleaned training poses, one per push,
                for ``labels="cleaned"`` (computed here when not given).
        """
        trajectories = as_trajectories(trajectories)
        others = {t.object_name for t in trajectories} - {self.object_name}
        if others:
            raise InvalidArgumentError(
                f"KDEPredictor for {self.object_name!r} got pushes of {sorted(others)}; fit one "
                "predictor per object"
            )
        self._set_links(trajectories[0].n_links)
        labels = self._label_poses(trajectories, cleaned)
        cfg = self.config
        self.features = self._new_features()
        self.residual_scale = cfg.residual_scale
        self.selection = {}
        if cfg.bandwidth == "fixed" or len(trajectories) < 5:
            scales = {"global": cfg.bandwidth_scale or 1.0, **dict(cfg.block_scales or ())}
        else:
            scales = self._select_bandwidths(trajectories, labels)
        if cfg.residual_scales is not None and len(trajectories) >= 5:
            self._select_residual_scale(trajectories, labels, scales)
        self._build(self._pairs(trajectories, labels), scales)
        return self

    def _select_residual_scale(self, trajectories, labels, scales: dict[str, float]) -> None:
        """Sets :attr:`residual_scale` to the candidate of ``config.residual_scales`` with the
        lowest eq. (10) error of open-loop rollouts of held-out training lifts (the folds of
        :meth:`validation_folds`), the densities fitted with ``scales`` on the other lifts."""
        folds = self.validation_folds(trajectories, labels)
        errors = {a: [] for a in self.config.residual_scales}
        for fit, segments in folds:
            self._build(self._pairs([trajectories[i] for i in fit], [labels[i] for i in fit]),
                        scales)  # fmt: skip
            for a, fold_errors in self.segment_errors(segments, tuple(errors)).items():
                errors[a] += fold_errors
        mean = {a: float(np.mean(e)) for a, e in errors.items()}
        self.residual_scale = min(mean, key=mean.get)
        rollout = {f"{a:g}": e for a, e in mean.items()}
        self.selection = {**self.selection, "residual_scale": self.residual_scale,
                          "residual_rollout_l1": rollout}  # fmt: skip

    def _build(self, pairs: _Pairs, scales: dict[str, float]) -> None:
        if len(pairs.free_in) == 0 or len(pairs.coll_in) == 0:
            missing = "free motion" if len(pairs.free_in) == 0 else "finger contact"
            raise InvalidArgumentError(
                f"the training pushes have no {missing} frames; collect pushes that touch the "
                "object (scripts/collect.py re-draws pushes that miss it)"
            )
        k = self.config.neighbours
        feats = self.features
        out_scale = np.full(feats.sizes["output"], scales.get("output", 1.0))

        def block_scales(blocks):
            return np.array([scales.get(b, 1.0) for b in feats.block_of_dims(blocks)])

        self.free = ConditionalKDE(pairs.free_in, pairs.free_out, scales["global"], k,
                                   block_scales(feats.free_input), out_scale)  # fmt: skip
        self.collision = ConditionalKDE(pairs.coll_in, pairs.coll_out, scales["global"], k,
                                        block_scales(feats.collision_input),
                                        out_scale)  # fmt: skip
        self.scales = dict(scales)

    def validation_folds(self, trajectories: Sequence[Trajectory],
                         labels: Sequence[np.ndarray] | None = None):  # fmt: skip
        """The held-out folds of the bandwidth selection and their rollout segments.

        ``selection_folds`` disjoint sets of ``selection_pushes`` training pushes (together at
        most half of them) are held out in turn, drawn with ``seed``. From each held-out push
        ``selection_segments`` consecutive segments of ``selection_horizon`` frames are cut, the
        first starting a few frames before the first frame its ``labels`` poses (default: the
        training poses) touch the finger (the approach before it is at rest).

        Returns:
            ``[(fit indices, segments)]`` per fold; a segment is ``(history (H, 7) object poses
            up to its second frame, finger poses (L, 7), reference poses (L, 7))``.
        """
        cfg = self.config
        order = np.random.default_rng(cfg.seed).permutation(len(trajectories))
        per_fold = min(cfg.selection_pushes, max(1, len(trajectories) // (2 * cfg.selection_folds)))
        length = cfg.selection_horizon
        folds = []
        for fold in range(cfg.selection_folds):
            held = order[fold * per_fold : (fold + 1) * per_fold]
            fit = np.setdiff1d(order, held)
            segments = []
            for i in held:
                poses, finger = self._poses(trajectories[i]), trajectories[i].finger_pose
                links = trajectories[i].link_poses
                label = poses if labels is None else labels[i]
                touching = self._touching(label[:-1], links[:-1], links[1:])
                first = int(np.argmax(touching)) if touching.any() else 0
                for j in range(cfg.selection_segments):
                    begin = max(0, first - _SELECTION_LEAD) + j * length
                    end = min(begin + length, len(poses))
                    if end - begin < 3:
                        break
                    history = poses[max(0, begin - _MAX_WINDOW + 1) : begin + 2]
                    segments.append((history, finger[begin:end], poses[begin:end]))
            folds.append((fit, segments))
        return folds

    def segment_error(self, segments) -> list[float]:
        """Eq. (10) errors of open-loop predictions of segments of :meth:`validation_folds`."""
        return self.segment_errors(segments, (self.residual_scale,))[self.residual_scale]

    def segment_errors(self, segments, residual_scales) -> dict[float, list[float]]:
        """:meth:`segment_error` with each of ``residual_scales`` as :attr:`residual_scale`.

        Without an optimiser and with the mean-shift argmax every segment and scale is rolled
        out at once (:meth:`_open_loop_many`: the same predictions as :meth:`reset` and
        :meth:`predict` one by one, in one array pass per frame); otherwise one by one.
        """
        from kopt_gym.metrics import pose_l1_error

        scales = tuple(float(a) for a in residual_scales)
        errors: dict[float, list[float]] = {a: [] for a in scales}
        if self.optimizer is not None or self.config.argmax != "mean_shift":
            kept = self.residual_scale
            for a in scales:
                self.residual_scale = a
                for history, finger, reference in segments:
                    predicted = np.empty_like(reference)
                    predicted[:2] = reference[:2]
                    self.reset(history, finger[:2])
                    for t in range(2, len(reference)):
                        predicted[t] = self.predict(finger[t])
                    errors[a].append(float(pose_l1_error(reference, predicted)))
            self.residual_scale = kept
            return errors
        runs = [(a, seg) for a in scales for seg in segments]
        by_length: dict[int, list[int]] = {}
        for i, (_, (_, _, reference)) in enumerate(runs):
            by_length.setdefault(len(reference), []).append(i)
        per_run: list[float] = [0.0] * len(runs)
        for members in by_length.values():
            predicted = self._open_loop_many(
                [runs[i][1][0] for i in members],
                [runs[i][1][1] for i in members],
                np.array([runs[i][0] for i in members]),
            )
            for i, pred in zip(members, predicted, strict=True):
                reference = runs[i][1][2]
                pred[:2] = reference[:2]
                per_run[i] = float(pose_l1_error(reference, pred))
        for (a, _), error in zip(runs, per_run, strict=True):
            errors[a].append(error)
        return errors

    def _open_loop_many(self, histories, fingers, residual_scales: np.ndarray) -> np.ndarray:
        """B open-loop predictions at once, each as :meth:`reset` ``(histories[b],
        fingers[b][:2])`` then :meth:`predict` of every later frame, with ``residual_scales[b]``
        as :attr:`residual_scale` (no optimiser; mean-shift argmax).

        Args:
            histories: B ``(H_b, 7)`` object poses, the last the second frame of the rollout.
            fingers: B finger poses ``(L, 7)`` or link poses ``(L, K, 7)``, one length L.
            residual_scales: ``(B,)``.

        Returns:
            ``(B, L, 7)`` predicted poses; rows 0 and 1 of each are left unset.
        """
        self._require_fitted()
        k = self.features.window
        starts, links = [], []
        for history, finger in zip(histories, fingers, strict=True):
            start, _ = self._check_start(history, finger[:2])
            pad = max(0, k + 1 - len(start))  # as reset: the object rested before
            starts.append(np.concatenate([np.repeat(start[:1], pad, axis=0), start[-(k + 1) :]]))
            links.append(as_link_poses(finger, "finger", frames="T", n_links=self.n_links))
        history = np.stack(starts)  # (B, k + 1, 7): frames t-k-1 .. t-1
        links = np.stack(links)  # (B, L, K, 7)
        n, length = links.shape[:2]
        carried = self.config.collision_output == "carried"
        cfg = self.config
        out = np.empty((n, length, 7))
        for t in range(2, length):
            cur, earlier = history[:, -1], history[:, 0]
            now, nxt = links[:, t - 1], links[:, t]
            free, coll = self.features.inputs(earlier, cur, now[..., 4:], nxt[..., 4:])
            touching = self._touching_step(cur, now, nxt)
            feature = np.zeros((n, self.features.sizes["output"]))
            # a carried residual scaled by 0 needs no density maximum
            rest = touching & ~(carried & (residual_scales == 0.0))
            for model, x, rows in ((self.free, free, ~touching), (self.collision, coll, rest)):
                if rows.any():
                    feature[rows] = model.mean_shift_many(x[rows], cfg.mean_shift_starts,
                                                          cfg.mean_shift_iterations)  # fmt: skip
            base = cur
            if carried and touching.any():
                base = cur.copy()
                base[touching] = self._carried(cur[touching], now[touching], nxt[touching])
                feature[touching] *= residual_scales[touching, None]
            out[:, t] = self.features.apply_many(base, feature)
            history = np.concatenate([history[:, 1:], out[:, t, None]], axis=1)
        return out

    def _select_bandwidths(self, trajectories: list[Trajectory], labels) -> dict[str, float]:
        """Velocity window and bandwidth scales by open-loop rollouts of held-out training
        pushes (module docstring); sets ``self.features`` to the chosen window."""
        cfg = self.config
        folds = self.validation_folds(trajectories, labels)
        tried: dict[str, float] = {}
        pairs: dict[tuple[int, int], _Pairs] = {}  # (fold, window) -> training pairs
        blocks = self.features.blocks
        # two more evaluations per block beyond the push blocks (K > 1 links)
        max_evals = _MAX_SELECTION_EVALS + 2 * (len(blocks) - len(BLOCKS))

        def error(scales: dict[str, float], window: int) -> float:
            key = f"window={window}," + ",".join(
                f"{b}={scales.get(b, 1.0):.4g}" for b in ("global", *blocks)
            )
            if key not in tried:
                if len(tried) >= max_evals:
                    return np.inf
                self.features = self._new_features(window)
                errors = []
                for f, (fit, segments) in enumerate(folds):
                    if (f, window) not in pairs:
                        pairs[f, window] = self._pairs([trajectories[i] for i in fit],
                                                       [labels[i] for i in fit])  # fmt: skip
                    self._build(pairs[f, window], scales)
                    errors += self.segment_error(segments)
                tried[key] = float(np.mean(errors))
            return tried[key]

        start = {"global": cfg.bandwidth_scale or 1.0}
        window = cfg.velocity_window
        if cfg.velocity_windows is not None:
            window = min(cfg.velocity_windows, key=lambda k: error(start, k))
        if cfg.bandwidth_scale is not None:
            best = dict(start)
        else:
            best = {"global": min(cfg.bandwidth_grid, key=lambda s: error({"global": s}, window))}
        best_error = error(best, window)
        if cfg.bandwidth == "blocks":
            for step in cfg.block_steps:  # one sweep per step size
                for block in blocks:
                    for factor in (step, 1.0 / step):
                        trial = {**best, block: best.get(block, 1.0) * factor}
                        trial_error = error(trial, window)
                        if trial_error < best_error * (1.0 - _MIN_GAIN):
                            best, best_error = trial, trial_error
                            break
        self.features = self._new_features(window)
        self.selection = {"scales": best, "window": window, "rollout_l1": best_error,
                          "tried": tried, "folds": len(folds),
                          "held_out_pushes": int(sum(len(trajectories) - len(f) for f, _ in
                                                     folds)),
                          "horizon": cfg.selection_horizon}  # fmt: skip
        return best

    # -------------------------------------------------------------- prediction
    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        """Start from ``(H, 7)`` object poses (H >= 2; the last is the current frame) and the
        ``(2, 7)`` finger poses (``(2, K, 7)`` link poses) of the last two of those frames."""
        self._require_fitted()
        start, links = self._check_start(object_start, finger_start)
        k = self.features.window
        # The object rested before the first given frame (see MotionFeatures.track).
        pad = max(0, k + 1 - len(start))
        self._history = [start[0].copy()] * pad + [p.copy() for p in start[-(k + 1) :]]
        self._links = links[1].copy()
        self._rng = np.random.default_rng(self.config.seed)
        self._frame_index = len(start)
        self.corrections = []
        if self.optimizer is not None:
            # The start frames are tracker output: a tracked pose sunk into the table or the
            # finger would be lifted out at the first predicted step, and that jump would enter
            # the motion input as a fake velocity of several mm per frame. So the current start
            # frame is corrected here and the whole history moved with it (the world-frame
            # correction D = O' O^-1 applied to every frame leaves the start motion unchanged).
            result = self.optimizer.correct_links(self._history[-1], self._links)
            if result.optimized:
                shift = geometry.compose(result.pose, geometry.inverse(self._history[-1]))
                self.corrections.append((len(start) - 1, self._history[-1], result.pose))
                self._history = [geometry.compose(shift, h) for h in self._history]

    def predict(self, finger_next: np.ndarray) -> np.ndarray:
        self._require_fitted()
        if self._links is None:
            raise InvalidArgumentError("call reset(object_start, finger_start) before predict")
        links_next = self._check_next(finger_next)  # (K, 7)
        k = self.features.window
        cur, earlier = self._history[-1], self._history[-1 - k]
        free, coll = self.features.inputs(earlier[None], cur[None], self._links[None, :, 4:],
                                          links_next[None, :, 4:])  # fmt: skip
        touching = bool(self._touching_step(cur[None], self._links[None], links_next[None])[0])
        model, x = (self.collision, coll[0]) if touching else (self.free, free[0])
        self.last_model = "collision" if touching else "free"
        if self.config.argmax == "pso":
            feature = model.argmax(x, self._pso, self._rng)
        else:
            feature = model.mean_shift(x, self.config.mean_shift_starts,
                                       self.config.mean_shift_iterations)  # fmt: skip
        base = cur
        if touching and self.config.collision_output == "carried":
            base = self._carried(cur[None], self._links[None], links_next[None])[0]
            feature = feature * self.residual_scale
        nxt = self.features.apply(base, feature)
        if self.optimizer is not None:
            change = geometry.pose_change(cur, nxt)
            result = self.optimizer.correct_links(nxt, links_next, predicted_change=change)
            if result.optimized:
                self.corrections.append((self._frame_index, nxt, result.pose))
            nxt = result.pose
        self._frame_index += 1
        self._history = self._history[1:] + [nxt]
        self._links = links_next
        return nxt

    # -------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike) -> Path:
        self._require_fitted()
        config = {
            "object_name": self.object_name,
            "kde": self.config.to_dict(),
            "scales": self.scales,
            "residual_scale": self.residual_scale,
            "window": self.features.window,
            "n_links": self.n_links,
            "selection": {k: v for k, v in self.selection.items() if k != "tried"},
        }
        arrays = {"free_in": self.free.inputs, "free_out": self.free.outputs,
                  "coll_in": self.collision.inputs, "coll_out": self.collision.outputs}  # fmt: skip
        if self.links is not None:
            arrays["link_spheres"] = self.links.to_array()
        return save_checkpoint(path, "kde", _VERSION, to_jsonable(config), arrays)

    @classmethod
    def load(cls, path: str | os.PathLike, optimizer=None,
             checker: CollisionChecker | None = None) -> KDEPredictor:  # fmt: skip
        """Read a model written by :meth:`save` (checkpoint versions 2, push, and 3).

        Args:
            path: the checkpoint.
            optimizer: post-prediction optimiser, as in the constructor.
            checker: the collision checker (default: the push scene's for the object name;
                pass the one the model was fitted with for other scenes). The link spheres come
                from the checkpoint.
        """
        config, arrays = load_checkpoint(path, "kde", _READABLE_VERSIONS)
        links = None
        if "link_spheres" in arrays:
            links = LinkSpheres(arrays["link_spheres"])
        predictor = cls(config["object_name"], KDEConfig.from_dict(config["kde"]),
                        optimizer=optimizer, checker=checker, links=links)  # fmt: skip
        pairs = _Pairs(arrays["free_in"], arrays["free_out"], arrays["coll_in"],
                       arrays["coll_out"])  # fmt: skip
        predictor._set_links(int(config.get("n_links", 1)))  # version 2: one finger
        predictor.features = predictor._new_features(int(config["window"]))
        expected = sum(predictor.features.sizes[b] for b in predictor.features.collision_input)
        if pairs.coll_in.shape[1:] != (expected,):
            raise CheckpointError(
                f"checkpoint {path} has collision inputs of {pairs.coll_in.shape[1:]} dims but "
                f"K = {predictor.n_links} links need {expected}; re-create it by fitting the kde "
                "predictor and calling save()"
            )
        predictor._build(pairs, {k: float(v) for k, v in config["scales"].items()})
        predictor.residual_scale = float(config.get("residual_scale", 1.0))  # older: all of it
        predictor.selection = config.get("selection", {})
        return predictor
