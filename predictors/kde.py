"""Conditional kernel density motion predictor (paper, sec. III-A, eqs. 1-8).

Two conditional densities over the object's next pose change ``T^{O_t,O_{t+1}}`` are estimated
from training pushes with Gaussian product kernels: a **free-motion** model (eq. 3: object
orientation, height above the table, previous pose change) and a **collision** model (eq. 4: the
same plus the finger's pose relative to the object and the finger's motion). At every step the
sphere-to-point collision checker decides which one applies, and the predicted motion is the
argmax of ``p(out | in)`` (eq. 8), found by particle swarm optimisation as in the paper.

Feature choices (all pose changes in the object's own frame, so nothing depends on x, y):

=====================  ======  =================================================================
block                  dims    meaning
=====================  ======  =================================================================
orientation            4 | 3   ``"quaternion"`` (paper: O_t^rot, canonical sign) or
                               ``"gravity"`` (yaw-invariant alternative: the world's down
                               direction in the object frame; yaw cannot matter on a flat table)
height                 1       O_t z above the table top, m (``T^{G_t,O_t}``'s translation)
finger in object       3       finger centre in the object frame, m (``T^{O_t,F_t}``: the same
                               transform as the paper's ``T^{F_t,O_t}``, inverted)
previous change        7       ``T^{O_{t-1},O_t}`` [q (canonical), t (m)]
finger motion          3       the finger's planned displacement ``F_t -> F_{t+1}`` in the object
                               frame, m (the text's "desired motion of the finger"; eq. 2 lists
                               the previous one, which for the straight pushes here is the same)
=====================  ======  =================================================================

Free model: orientation, height, previous change. Collision model: all blocks.

Bandwidths are per dimension, ``scale * std_d * n^(-1 / (d + 4))`` (Scott's rule on the joint
input-output space); unless given, ``scale`` is chosen from ``bandwidth_grid`` by the open-loop
rollout error on held-out training pushes (20 %, at most 8, first ``selection_horizon``
frames). Kernel sums are truncated to the ``neighbours`` nearest
training inputs (a KD-tree on bandwidth-scaled inputs); ``neighbours=None`` is the exact sum.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import logsumexp

from kopt_gym import geometry
from kopt_gym.collision import CollisionChecker
from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.envs.push import TABLE_HEIGHT, make_push_checker
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.io import to_jsonable
from predictors.base import MotionPredictor, as_trajectories
from predictors.checkpoint import load_checkpoint, save_checkpoint
from predictors.pso import PSOConfig, minimize

__all__ = ["KDEConfig", "ConditionalKDE", "KDEPredictor", "motion_features"]

_VERSION = 1


@dataclasses.dataclass(frozen=True)
class KDEConfig:
    """Settings of :class:`KDEPredictor` (lengths in m)."""

    orientation: str = "quaternion"  # "quaternion" (paper) or "gravity" (yaw-invariant)
    bandwidth_scale: float | None = None  # None: chosen on held-out training pushes
    bandwidth_grid: tuple[float, ...] = (0.35, 0.5, 0.7, 1.0, 1.4)
    neighbours: int | None = 64  # kernel sum truncated to the k nearest inputs; None: exact
    pose_source: str = "tracked"  # train on "tracked" (paper) or "true" poses (oracle)
    pso_particles: int = 24
    pso_iterations: int = 15
    contact_margin: float = 0.003  # finger within this of the surface: collision model
    surface_spacing: float = 0.005  # collision checker point spacing
    selection_horizon: int = 150  # frames of the held-out rollouts that choose the bandwidth
    seed: int = 0

    def __post_init__(self) -> None:
        if self.orientation not in ("quaternion", "gravity"):
            raise InvalidArgumentError(
                f"orientation must be 'quaternion' or 'gravity', got {self.orientation!r}"
            )
        if self.pose_source not in ("tracked", "true"):
            raise InvalidArgumentError("pose_source must be 'tracked' or 'true'")
        if self.bandwidth_scale is not None and not self.bandwidth_scale > 0:
            raise InvalidArgumentError("bandwidth_scale must be > 0 (or None to choose it)")
        if self.neighbours is not None and self.neighbours < 1:
            raise InvalidArgumentError("neighbours must be >= 1 (or None for the exact sum)")
        if not self.bandwidth_grid or min(self.bandwidth_grid) <= 0:
            raise InvalidArgumentError("bandwidth_grid must hold positive scales")


# ---------------------------------------------------------------------------- features


def _orientation_block(quat: np.ndarray, mode: str) -> np.ndarray:
    """(N, 4) canonical quaternions or (N, 3) gravity direction in the object frame."""
    if mode == "quaternion":
        return np.where(quat[:, :1] < 0.0, -quat, quat)
    return geometry.as_rotation(quat).inv().apply(np.array([0.0, 0.0, -1.0]))


def motion_features(
    prev: np.ndarray, cur: np.ndarray, finger: np.ndarray, finger_next: np.ndarray, mode: str
) -> tuple[np.ndarray, np.ndarray]:
    """Free and collision model inputs for N frames.

    Args:
        prev, cur: ``(N, 7)`` object poses at t-1 and t (world).
        finger, finger_next: ``(N, 3)`` finger centres at t and t+1 (world, m).
        mode: orientation block, ``"quaternion"`` or ``"gravity"``.

    Returns:
        ``(N, 12|11)`` free inputs and ``(N, 18|17)`` collision inputs.
    """
    change = geometry.canonical(geometry.pose_change(prev, cur))  # (N, 7)
    rot_inv = geometry.as_rotation(cur[:, :4]).inv()
    orientation = _orientation_block(cur[:, :4], mode)
    height = (cur[:, 6] - TABLE_HEIGHT)[:, None]
    finger_in_object = rot_inv.apply(finger - cur[:, 4:])
    finger_motion = rot_inv.apply(finger_next - finger)
    free = np.concatenate([orientation, height, change], axis=1)
    collision = np.concatenate([orientation, height, finger_in_object, change, finger_motion], 1)
    return free, collision


# ---------------------------------------------------------------------------- density


class ConditionalKDE:
    """``p(y | x)`` from pairs by Gaussian product kernels (eqs. 5-7), argmax by PSO (eq. 8).

    Args:
        inputs: ``(n, d_in)`` training inputs; outputs: ``(n, d_out)`` training outputs.
        scale: bandwidth multiplier of Scott's rule.
        neighbours: truncate kernel sums to the k nearest inputs (None: all n).
    """

    def __init__(self, inputs: np.ndarray, outputs: np.ndarray, scale: float = 1.0,
                 neighbours: int | None = 64) -> None:  # fmt: skip
        inputs, outputs = np.asarray(inputs, float), np.asarray(outputs, float)
        if len(inputs) == 0 or len(inputs) != len(outputs):
            raise InvalidArgumentError(
                f"need matching, non-empty inputs and outputs, got {len(inputs)} and "
                f"{len(outputs)} rows"
            )
        n, d = len(inputs), inputs.shape[1] + outputs.shape[1]
        factor = scale * n ** (-1.0 / (d + 4))
        spread = np.concatenate([inputs, outputs], axis=1).std(axis=0)
        spread = np.maximum(spread, 1e-4 * max(spread.max(), 1e-9))  # constant dims
        self.inputs, self.outputs = inputs, outputs
        self.scale = float(scale)
        self.h_in = factor * spread[: inputs.shape[1]]  # (d_in,)
        self.h_out = factor * spread[inputs.shape[1] :]  # (d_out,)
        self.neighbours = None if neighbours is None else min(int(neighbours), n)
        self._scaled_outputs = outputs / self.h_out
        self._tree = cKDTree(inputs / self.h_in) if self.neighbours is not None else None

    def __len__(self) -> int:
        return len(self.inputs)

    def log_weights(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the samples used and their log input-kernel weights (eq. 6 terms)."""
        z = np.asarray(x, float) / self.h_in
        if self._tree is None:
            index = np.arange(len(self.inputs))
            sq = np.sum((self.inputs[index] / self.h_in - z) ** 2, axis=1)
        else:
            dist, index = self._tree.query(z, k=self.neighbours)
            index, sq = np.atleast_1d(index), np.atleast_1d(dist) ** 2
        return index, -0.5 * sq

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


# ---------------------------------------------------------------------------- predictor


@dataclasses.dataclass
class _Pairs:
    free_in: list
    free_out: list
    coll_in: list
    coll_out: list


class KDEPredictor(MotionPredictor):
    """The paper's KDE motion predictor for one push object.

    Args:
        object_name: push object (for its collision checker): see ``kopt_gym.envs.PUSH_OBJECTS``.
        config: :class:`KDEConfig`.
        optimizer: a kinematic optimiser (``predictors.kinematic.KinematicOptimizer``) applied
            after every predicted step (the paper's "optimisation post prediction"), or None.
        checker: collision checker that switches the models (default: the push scene's).
    """

    name = "kde"

    def __init__(self, object_name: str, config: KDEConfig | None = None, optimizer=None,
                 checker: CollisionChecker | None = None) -> None:  # fmt: skip
        self.object_name = object_name
        self.config = config or KDEConfig()
        self.checker = checker or make_push_checker(
            object_name, spacing=self.config.surface_spacing, seed=self.config.seed,
            contact_margin=self.config.contact_margin,
        )  # fmt: skip
        self.optimizer = optimizer
        self.free: ConditionalKDE | None = None
        self.collision: ConditionalKDE | None = None
        self.selection: dict[str, Any] = {}
        self._pso = PSOConfig(
            n_particles=self.config.pso_particles,
            max_iter=self.config.pso_iterations,
            tol=1e-6,
            patience=3,
        )
        self._rng = np.random.default_rng(self.config.seed)
        self._state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.last_model: str = ""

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
        clone._state = None
        return clone

    def _pairs(self, trajectories: Sequence[Trajectory]) -> _Pairs:
        pairs = _Pairs([], [], [], [])
        mode = self.config.orientation
        for traj in trajectories:
            poses = traj.tracked_object_pose if self.config.pose_source == "tracked" else (
                traj.object_pose)  # fmt: skip
            finger = traj.finger_pose[:, 4:]
            prev, cur, nxt = poses[:-2], poses[1:-1], poses[2:]
            f_cur, f_next = finger[1:-1], finger[2:]
            free, coll = motion_features(prev, cur, f_cur, f_next, mode)
            out = geometry.canonical(geometry.pose_change(cur, nxt))
            touching = self._touching(cur, f_cur, f_next)
            pairs.free_in.append(free[~touching])
            pairs.free_out.append(out[~touching])
            pairs.coll_in.append(coll[touching])
            pairs.coll_out.append(out[touching])
        return pairs

    def _touching(self, poses: np.ndarray, finger: np.ndarray, finger_next: np.ndarray):
        """(N,) bool: the checker sees the finger (now or after its next move) touching."""
        fingers = np.stack([finger, finger_next], axis=1)  # (N, 2, 3)
        return self.checker.check(poses, fingers).finger_contact.any(axis=1)

    def fit(self, trajectories: TrajectoryDataset | Sequence[Trajectory]) -> KDEPredictor:
        """Build both densities from pushes of this object; choose bandwidths if not given."""
        trajectories = as_trajectories(trajectories)
        others = {t.object_name for t in trajectories} - {self.object_name}
        if others:
            raise InvalidArgumentError(
                f"KDEPredictor for {self.object_name!r} got pushes of {sorted(others)}; fit one "
                "predictor per object"
            )
        scale = self.config.bandwidth_scale
        if scale is None and len(trajectories) >= 5:
            scales = self._select_bandwidth(trajectories)
        else:
            scales = {"free": scale or 1.0, "collision": scale or 1.0}
        pairs = self._pairs(trajectories)
        self._build(pairs, scales)
        return self

    def _build(self, pairs: _Pairs, scales: dict[str, float]) -> None:
        free_in, free_out = np.concatenate(pairs.free_in), np.concatenate(pairs.free_out)
        coll_in, coll_out = np.concatenate(pairs.coll_in), np.concatenate(pairs.coll_out)
        if len(free_in) == 0 or len(coll_in) == 0:
            missing = "free motion" if len(free_in) == 0 else "finger contact"
            raise InvalidArgumentError(
                f"the training pushes have no {missing} frames; collect pushes that touch the "
                "object (scripts/collect.py re-draws pushes that miss it)"
            )
        k = self.config.neighbours
        self.free = ConditionalKDE(free_in, free_out, scales["free"], k)
        self.collision = ConditionalKDE(coll_in, coll_out, scales["collision"], k)

    def _select_bandwidth(self, trajectories: list[Trajectory]) -> dict[str, float]:
        """The grid scale whose open-loop rollouts of held-out training pushes have the lowest
        eq. (10) error against their (tracked) reference: the use the predictor is for.

        One scale serves both models. (A one-step criterion on noisy tracks prefers much wider
        kernels that roll out worse.)
        """
        from kopt_gym.metrics import pose_l1_error

        rng = np.random.default_rng(self.config.seed)
        order = rng.permutation(len(trajectories))
        n_val = min(8, max(1, len(trajectories) // 5))
        held_out = [trajectories[i] for i in order[:n_val]]
        fit = self._pairs([trajectories[i] for i in order[n_val:]])
        source = "tracked_object_pose" if self.config.pose_source == "tracked" else "object_pose"
        horizon = self.config.selection_horizon
        errors: dict[float, float] = {}
        for scale in self.config.bandwidth_grid:
            self._build(fit, {"free": scale, "collision": scale})
            per_push = []
            for traj in held_out:
                reference = getattr(traj, source)[:horizon]
                predicted = self.rollout(reference[:2], traj.finger_pose[:horizon])
                per_push.append(float(pose_l1_error(reference, predicted)))
            errors[scale] = float(np.mean(per_push))
        best = min(errors, key=errors.get)
        self.selection = {"scale": best, "rollout_l1": errors, "held_out_pushes": n_val,
                          "horizon": horizon}  # fmt: skip
        return {"free": best, "collision": best}

    # -------------------------------------------------------------- prediction
    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        self._require_fitted()
        start = np.asarray(object_start, float)
        finger = np.asarray(finger_start, float)
        self._state = (start[0].copy(), start[1].copy(), finger[1, 4:].copy())
        self._rng = np.random.default_rng(self.config.seed)

    def predict(self, finger_next: np.ndarray) -> np.ndarray:
        self._require_fitted()
        if self._state is None:
            raise InvalidArgumentError("call reset(object_start, finger_start) before predict")
        prev, cur, finger = self._state
        finger_next = np.asarray(finger_next, float)[4:]
        free, coll = motion_features(prev[None], cur[None], finger[None], finger_next[None],
                                     self.config.orientation)  # fmt: skip
        touching = bool(self._touching(cur[None], finger[None], finger_next[None])[0])
        model, x = (self.collision, coll[0]) if touching else (self.free, free[0])
        self.last_model = "collision" if touching else "free"
        change = model.argmax(x, self._pso, self._rng)
        change[:4] /= np.linalg.norm(change[:4])
        nxt = geometry.compose(cur, change)
        if self.optimizer is not None:
            nxt = self.optimizer.correct(nxt, finger_next[None], predicted_change=change).pose
        self._state = (cur, nxt, finger_next)
        return nxt

    # -------------------------------------------------------------- persistence
    def save(self, path: str | os.PathLike) -> Path:
        self._require_fitted()
        config = {
            "object_name": self.object_name,
            "kde": dataclasses.asdict(self.config),
            "selection": self.selection,
            "scales": {"free": self.free.scale, "collision": self.collision.scale},
        }
        config["kde"]["bandwidth_grid"] = list(self.config.bandwidth_grid)
        arrays = {"free_in": self.free.inputs, "free_out": self.free.outputs,
                  "coll_in": self.collision.inputs, "coll_out": self.collision.outputs}  # fmt: skip
        return save_checkpoint(path, "kde", _VERSION, to_jsonable(config), arrays)

    @classmethod
    def load(cls, path: str | os.PathLike, optimizer=None) -> KDEPredictor:
        config, arrays = load_checkpoint(path, "kde", _VERSION)
        kde_config = dict(config["kde"])
        kde_config["bandwidth_grid"] = tuple(kde_config["bandwidth_grid"])
        predictor = cls(config["object_name"], KDEConfig(**kde_config), optimizer=optimizer)
        pairs = _Pairs([arrays["free_in"]], [arrays["free_out"]], [arrays["coll_in"]],
                       [arrays["coll_out"]])  # fmt: skip
        predictor._build(pairs, config["scales"])
        predictor.selection = config.get("selection", {})
        return predictor
