"""Trajectory error and plausibility metrics.

Poses are ``[qw qx qy qz x y z]`` vectors (world frame, m) with trajectories on the second-last
axis: ``(..., T, 7)``. Errors are returned per step ``(..., T)`` or averaged over time ``(...)``.

* :func:`pose_l1_error` is the paper's error, eq. (10): the time mean of the L1 distance
  between 7-D pose vectors (it mixes metres and quaternion units, as in the paper).
* :func:`position_error_mm`, :func:`rotation_error_deg`: Euclidean (mm) and geodesic (deg).
* :func:`symmetric_rotation_error_deg`: the angle between a rotationally symmetric object's
  symmetry axes (deg), the rotation error that ignores spins the shape cannot show.
* :func:`adds_mm` / :func:`add_mm`: ADD-S and ADD over the object's surface points (mm).
* :func:`error_vs_horizon` and :func:`plot_error_vs_horizon`: error against prediction horizon.
* :func:`penetration_per_frame`: finger-object and object-table penetration depths (mm).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from kopt_gym import geometry
from kopt_gym.collision import CollisionChecker, SurfacePoints
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.io import atomic_path

__all__ = [
    "pose_l1_per_step",
    "pose_l1_error",
    "position_error_mm",
    "rotation_error_deg",
    "symmetric_rotation_error_deg",
    "adds_mm",
    "add_mm",
    "HorizonCurve",
    "error_vs_horizon",
    "plot_error_vs_horizon",
    "PenetrationStats",
    "penetration_per_frame",
]

_PENETRATION_CHUNK = 256  # frames per collision check, bounds the (chunk, K, N) temporaries


def _pose_pair(reference, predicted, need_time: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Validate and broadcast two ``(..., T, 7)`` pose arrays."""
    arrays = []
    for name, value in (("reference", reference), ("predicted", predicted)):
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidArgumentError(f"{name} must be a numeric pose array") from exc
        min_ndim = 2 if need_time else 1
        if arr.ndim < min_ndim or arr.shape[-1] != 7:
            want = "(..., T, 7)" if need_time else "(..., 7)"
            raise InvalidArgumentError(
                f"{name} must have shape {want} [qw qx qy qz x y z], got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise InvalidArgumentError(f"{name} contains NaN or infinite values")
        if np.any(np.linalg.norm(arr[..., :4], axis=-1) < 1e-12):
            raise InvalidArgumentError(f"{name} has a zero quaternion; pass unit quaternions")
        arrays.append(arr)
    ref, pred = arrays
    if need_time and ref.shape[-2] != pred.shape[-2]:
        raise InvalidArgumentError(
            f"reference has {ref.shape[-2]} steps but predicted has {pred.shape[-2]}; "
            "compare trajectories of the same length"
        )
    try:
        ref, pred = np.broadcast_arrays(ref, pred)
    except ValueError as exc:
        raise InvalidArgumentError(
            f"reference {ref.shape} and predicted {pred.shape} shapes do not broadcast"
        ) from exc
    return ref, pred


def pose_l1_per_step(reference: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """L1 distance of 7-D pose vectors at every step, ``(..., T, 7) -> (..., T)``.

    Predicted quaternions are first flipped to the reference's hemisphere (q and -q are the same
    rotation). Unitless mix of quaternion components and metres, as in eq. (10).
    """
    ref, pred = _pose_pair(reference, predicted, need_time=False)
    pred = geometry.align_quaternion_sign(pred, ref)
    return np.sum(np.abs(ref - pred), axis=-1)


def pose_l1_error(reference: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Eq. (10): mean over the ``T`` steps of the 7-D L1 pose distance, ``(..., T, 7) -> (...)``."""
    ref, pred = _pose_pair(reference, predicted)
    if ref.shape[-2] == 0:
        raise InvalidArgumentError("trajectories have no steps; eq. (10) needs T >= 1")
    return np.mean(pose_l1_per_step(ref, pred), axis=-1)


def position_error_mm(reference: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Euclidean position error in mm, ``(..., 7) -> (...)`` (e.g. ``(..., T)``)."""
    ref, pred = _pose_pair(reference, predicted, need_time=False)
    return 1000.0 * geometry.position_error(ref, pred)


def rotation_error_deg(reference: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Geodesic rotation error in degrees, in [0, 180], ``(..., 7) -> (...)``."""
    ref, pred = _pose_pair(reference, predicted, need_time=False)
    return np.degrees(geometry.rotation_error(ref, pred))


def symmetric_rotation_error_deg(
    reference: np.ndarray,
    predicted: np.ndarray,
    axis: Sequence[float] | None,
    head_tail: bool = True,
) -> np.ndarray:
    """Rotation error of an object symmetric about ``axis`` (its body frame), deg,
    ``(..., 7) -> (...)``: the angle between the axis under both poses, in [0, 90] when the
    shape is also symmetric end to end (``head_tail``, e.g. an ellipsoid or a capsule), else
    [0, 180]. A spin about the axis costs nothing, as in BOP's symmetry-aware pose errors
    (MSSD, ADD-S). ``axis=None`` (no symmetry) gives :func:`rotation_error_deg`.
    """
    if axis is None:
        return rotation_error_deg(reference, predicted)
    ref, pred = _pose_pair(reference, predicted, need_time=False)
    e = np.asarray(axis, dtype=float)
    if e.shape != (3,) or not np.linalg.norm(e) > 0:
        raise InvalidArgumentError(f"axis must be a non-zero 3-vector, got {axis!r}")
    e = e / np.linalg.norm(e)
    a = geometry.as_rotation(ref[..., :4]).apply(e)  # (F, 3) world axis under each pose
    b = geometry.as_rotation(pred[..., :4]).apply(e)
    cos = np.sum(a * b, axis=-1)
    sin = np.linalg.norm(np.cross(a, b), axis=-1)
    angle = np.degrees(np.arctan2(sin, np.abs(cos) if head_tail else cos))
    return angle.reshape(ref.shape[:-1])


def _surface(points) -> np.ndarray:
    if isinstance(points, SurfacePoints):
        return points.points
    return SurfacePoints.from_point_cloud(points).points


def adds_mm(
    reference: np.ndarray, predicted: np.ndarray, points: np.ndarray | SurfacePoints
) -> np.ndarray:
    """ADD-S (PoseCNN): mean distance from each predicted surface point to the closest reference
    surface point, mm, ``(..., 7) -> (...)``.

    Args:
        reference: ``(..., 7)`` reference world poses (e.g. ``(..., T, 7)``).
        predicted: ``(..., 7)`` predicted world poses.
        points: ``(K, 3)`` object surface points in its body frame, m.

    Both point sets are expressed in the reference body frame, where the reference points are
    ``points`` themselves, so one KD-tree serves every frame.
    """
    ref, pred = _pose_pair(reference, predicted, need_time=False)
    body = _surface(points)
    shape = ref.shape[:-1]
    rel = geometry.relative(ref.reshape(-1, 7), pred.reshape(-1, 7))  # (F, 7) pred in ref frame
    moved = geometry.transform_points(rel, body)  # (F, K, 3)
    dist, _ = cKDTree(body).query(moved.reshape(-1, 3), k=1, workers=-1)
    return 1000.0 * dist.reshape(len(rel), len(body)).mean(axis=1).reshape(shape)


def add_mm(
    reference: np.ndarray, predicted: np.ndarray, points: np.ndarray | SurfacePoints
) -> np.ndarray:
    """ADD: mean distance between corresponding surface points under both poses, mm,
    ``(..., 7) -> (...)``; ``points`` ``(K, 3)`` in the body frame, m."""
    ref, pred = _pose_pair(reference, predicted, need_time=False)
    body = _surface(points)
    shape = ref.shape[:-1]
    rel = geometry.relative(ref.reshape(-1, 7), pred.reshape(-1, 7))
    moved = geometry.transform_points(rel, body)  # (F, K, 3)
    return 1000.0 * np.linalg.norm(moved - body, axis=-1).mean(axis=1).reshape(shape)


class HorizonCurve(NamedTuple):
    """Error statistics per prediction step; arrays of length ``max T_i``.

    Index ``i`` holds the errors ``i + 1`` steps after the last observed pose (the first
    predicted step is index 0, as ``t = 1`` in eq. (10)). Trajectories shorter than ``i + 1``
    steps are excluded from index ``i``; ``count`` says how many remain.
    """

    mean: np.ndarray
    median: np.ndarray
    q25: np.ndarray
    q75: np.ndarray
    count: np.ndarray

    @property
    def steps(self) -> np.ndarray:
        """Horizon in steps, ``1 .. max T_i``."""
        return np.arange(1, len(self.mean) + 1)


def error_vs_horizon(errors: Sequence[np.ndarray]) -> HorizonCurve:
    """Statistics over trajectories of a per-step error, by step index.

    Args:
        errors: one ``(T_i,)`` error array per trajectory; lengths may differ.
    """
    if isinstance(errors, np.ndarray) and errors.ndim == 2:
        errors = list(errors)
    if len(errors) == 0:
        raise InvalidArgumentError("errors is empty; pass one (T_i,) array per trajectory")
    rows = []
    for i, e in enumerate(errors):
        e = np.asarray(e, dtype=float)
        if e.ndim != 1:
            raise InvalidArgumentError(f"errors[{i}] must have shape (T_i,), got {e.shape}")
        if not np.all(np.isfinite(e)):
            raise InvalidArgumentError(f"errors[{i}] contains NaN or infinite values")
        rows.append(e)
    horizon = max(len(e) for e in rows)
    table = np.full((len(rows), horizon), np.nan)  # NaN marks steps past a trajectory's end
    for i, e in enumerate(rows):
        table[i, : len(e)] = e
    valid = ~np.isnan(table)
    count = valid.sum(axis=0)
    if horizon == 0:
        empty = np.zeros(0)
        return HorizonCurve(empty, empty, empty, empty, count)
    # every column has at least one value (the longest trajectory), so no all-NaN warnings
    mean = np.where(valid, table, 0.0).sum(axis=0) / count
    q25, median, q75 = np.nanquantile(table, [0.25, 0.5, 0.75], axis=0)
    return HorizonCurve(mean=mean, median=median, q25=q25, q75=q75, count=count)


def plot_error_vs_horizon(
    curves: dict[str, HorizonCurve],
    path: str | os.PathLike,
    ylabel: str,
    dt: float | None = None,
    title: str | None = None,
) -> Path:
    """Plot mean error (line) and interquartile range (band) against horizon; write atomically.

    Args:
        curves: label -> curve.
        path: output image; the format follows the suffix (``.png`` if none).
        ylabel: y-axis label including units, e.g. ``"position error [mm]"``.
        dt: step duration, s; if given the x axis is time in s, else steps.
        title: optional figure title.

    Uses a bare :class:`matplotlib.figure.Figure` (Agg canvas), so no pyplot state or GUI
    backend is touched.
    """
    if not curves:
        raise InvalidArgumentError("curves is empty; pass {label: HorizonCurve}")
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise InvalidArgumentError(f"dt must be a positive step duration in s, got {dt!r}")
    from matplotlib.figure import Figure

    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    fig = Figure(figsize=(6.0, 4.0), layout="constrained")
    ax = fig.add_subplot()
    for label, curve in curves.items():
        x = curve.steps * (dt if dt is not None else 1.0)
        (line,) = ax.plot(x, curve.mean, label=label)
        ax.fill_between(x, curve.q25, curve.q75, color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("horizon [s]" if dt is not None else "horizon [steps]")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    with atomic_path(path, suffix=f".{fmt}") as tmp:
        fig.savefig(tmp, format=fmt, dpi=120)
    return path


_Source = Literal["finger_object", "object_table", "either"]


class PenetrationStats(NamedTuple):
    """Deepest penetration per frame, mm.

    Attributes:
        finger_object_mm: ``(T,)`` deepest surface point inside any finger.
        object_table_mm: ``(T,)`` deepest surface point below the table (ground sphere).
    """

    finger_object_mm: np.ndarray
    object_table_mm: np.ndarray

    def _series(self, source: _Source) -> np.ndarray:
        if source == "finger_object":
            return self.finger_object_mm
        if source == "object_table":
            return self.object_table_mm
        if source == "either":
            return np.maximum(self.finger_object_mm, self.object_table_mm)
        raise InvalidArgumentError(
            f"source must be 'finger_object', 'object_table' or 'either', got {source!r}"
        )

    def share_penetrating(self, threshold_mm: float = 0.0, source: _Source = "either") -> float:
        """Fraction of frames whose depth exceeds ``threshold_mm`` (NaN for no frames)."""
        series = self._series(source)
        return float(np.mean(series > threshold_mm)) if len(series) else float("nan")

    def median(self, source: _Source = "either") -> float:
        """Median depth over frames, mm (NaN for no frames)."""
        series = self._series(source)
        return float(np.median(series)) if len(series) else float("nan")


def penetration_per_frame(
    checker: CollisionChecker, object_poses: np.ndarray, finger_positions: np.ndarray
) -> PenetrationStats:
    """Finger-object and object-table penetration of a trajectory, frame by frame.

    Args:
        checker: collision checker of the object.
        object_poses: ``(T, 7)`` world poses of the object.
        finger_positions: ``(T, N, 3)`` finger sphere centres per frame, or ``(T, 3)`` for one
            finger, world, m.
    """
    poses = np.asarray(object_poses, dtype=float)
    fingers = np.asarray(finger_positions, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise InvalidArgumentError(f"object_poses must have shape (T, 7), got {poses.shape}")
    if fingers.ndim == 2:
        fingers = fingers[:, None, :]
    if fingers.ndim != 3 or fingers.shape[2] != 3 or len(fingers) != len(poses):
        raise InvalidArgumentError(
            f"finger_positions must have shape (T, N, 3) or (T, 3) with T = {len(poses)}, got "
            f"{np.shape(finger_positions)}"
        )
    finger = np.zeros(len(poses))
    table = np.zeros(len(poses))
    for start in range(0, len(poses), _PENETRATION_CHUNK):
        sl = slice(start, start + _PENETRATION_CHUNK)
        res = checker.check(poses[sl], fingers[sl])
        finger[sl], table[sl] = res.max_finger_depth, res.max_ground_depth
    return PenetrationStats(finger_object_mm=1000.0 * finger, object_table_mm=1000.0 * table)
