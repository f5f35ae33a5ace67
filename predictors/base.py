"""The interface every object-motion predictor implements (KDE, physics, references).

The manipulator is one finger (push: poses ``(.., 7)``) or K contact links (lift: ``(.., K, 7)``,
e.g. a hand's finger links). :func:`as_link_poses` validates either layout and normalises it to
``(.., K, 7)`` once, so predictors need not each handle both.
"""

from __future__ import annotations

import abc
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np

from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.errors import InvalidArgumentError, NotFittedError

__all__ = ["MotionPredictor", "as_link_poses", "as_trajectories", "check_rollout_inputs"]

P = TypeVar("P", bound="MotionPredictor")


class MotionPredictor(abc.ABC):
    """Predicts an object's trajectory from its start and the manipulator's trajectory.

    Poses are ``(7,) [qw qx qy qz x y z]`` in the world frame (m). Frames are 1/30 s apart. The
    manipulator is one finger (``(7,)`` per frame) or K contact links (``(K, 7)`` per frame);
    :attr:`n_links` is the K a fitted model expects (set by :meth:`fit`, 1 for push).
    """

    name: str = "predictor"
    n_links: int = 1

    @abc.abstractmethod
    def fit(self: P, trajectories: TrajectoryDataset | Sequence[Trajectory]) -> P:
        """Learn from recorded pushes; returns ``self``."""

    @abc.abstractmethod
    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        """Start predicting from frames 0 and 1.

        Args:
            object_start: ``(2, 7)`` object poses at frames 0 and 1 (previous and current).
            finger_start: ``(2, 7)`` finger poses (or ``(2, K, 7)`` link poses) at frames 0, 1.

        Implementations validate both with :meth:`_check_start`.
        """

    @abc.abstractmethod
    def predict(self, finger_next: np.ndarray) -> np.ndarray:
        """Object pose ``(7,)`` at the next frame, given the finger pose ``(7,)`` (or the
        ``(K, 7)`` link poses) there; implementations validate it with :meth:`_check_next`.

        The prediction becomes the current pose for the following call (no feedback from a
        tracker: the paper's open-loop prediction).
        """

    def rollout(self, object_start: np.ndarray, finger_poses: np.ndarray) -> np.ndarray:
        """Predict the whole object trajectory, feeding each prediction back (no filtering).

        Args:
            object_start: ``(2, 7)`` object poses at frames 0 and 1 (previous and current).
            finger_poses: ``(T, 7)`` finger poses (or ``(T, K, 7)`` link poses) at frames
                0..T-1 (the planned manipulator motion), K = :attr:`n_links`.

        Returns:
            ``(T, 7)`` predicted object poses; rows 0 and 1 are ``object_start``.
        """
        self._require_fitted()
        start, finger = check_rollout_inputs(object_start, finger_poses, self.n_links)
        # reset/predict get the layout the caller used: (7,) rows for (T, 7), (K, 7) otherwise
        self.reset(start, finger[:2])
        out = np.empty((len(finger), 7))
        out[:2] = start
        for t in range(2, len(finger)):
            out[t] = self.predict(finger[t])
        return out

    def rollout_errors(
        self, trajectories: Sequence[Trajectory], reference: str = "tracked"
    ) -> np.ndarray:
        """Eq. (10) error ``(N,)`` of one open-loop :meth:`rollout` per trajectory, each started
        from its tracked frames 0-1, against its ``"tracked"`` or ``"true"`` object poses."""
        from kopt_gym.metrics import pose_l1_error

        if reference not in ("tracked", "true"):
            raise InvalidArgumentError(f"reference must be 'tracked' or 'true', got {reference!r}")
        errors = np.empty(len(trajectories))
        for i, traj in enumerate(trajectories):
            ref = traj.tracked_object_pose if reference == "tracked" else traj.object_pose
            errors[i] = pose_l1_error(ref, self.rollout(traj.tracked_object_pose[:2],
                                                        traj.finger_pose))  # fmt: skip
        return errors

    def _check_start(self, object_start, finger_start, history: bool = True):
        """Validated :meth:`reset` arguments: object poses ``(H, 7)`` with ``H >= 2`` (the last
        the current frame; exactly ``(2, 7)`` if not ``history``) and ``(2, K, 7)`` link poses,
        K = :attr:`n_links`."""
        start = np.asarray(object_start, dtype=float)
        ok = start.ndim == 2 and start.shape[1] == 7 and len(start) >= 2
        if not ok or (not history and len(start) != 2):
            want = "(H, 7) with H >= 2" if history else "(2, 7)"
            raise InvalidArgumentError(
                f"object_start must be {want} object poses [qw qx qy qz x y z] (previous and "
                f"current frame last), got shape {start.shape}"
            )
        if not np.isfinite(start).all():
            raise InvalidArgumentError("object_start must be finite")
        links = as_link_poses(finger_start, "finger_start", frames=2, n_links=self.n_links)
        return start, links

    def _check_next(self, finger_next) -> np.ndarray:
        """Validated :meth:`predict` argument as ``(K, 7)`` link poses, K = :attr:`n_links`."""
        return as_link_poses(finger_next, "finger_next", frames=None, n_links=self.n_links)

    @property
    @abc.abstractmethod
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` (or :meth:`load`) has run."""

    @abc.abstractmethod
    def save(self, path: str | os.PathLike) -> Path:
        """Write the fitted model atomically (versioned, validated by :meth:`load`)."""

    @classmethod
    @abc.abstractmethod
    def load(cls: type[P], path: str | os.PathLike) -> P:
        """Read a model written by :meth:`save`."""

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(
                f"{type(self).__name__} is not fitted; call fit(dataset) or "
                f"{type(self).__name__}.load(path) first"
            )


def as_trajectories(data: TrajectoryDataset | Sequence[Trajectory]) -> list[Trajectory]:
    """A list of trajectories from a dataset or a sequence; empty input is an error, and so
    are trajectories with different numbers of links (K)."""
    trajectories = list(data)
    if not trajectories:
        raise InvalidArgumentError("cannot fit on an empty dataset: collect pushes first")
    for traj in trajectories:
        if not isinstance(traj, Trajectory):
            raise InvalidArgumentError(f"expected Trajectory items, got {type(traj).__name__}")
        if len(traj) < 3:
            raise InvalidArgumentError(
                f"trajectory (seed {traj.seed}) has {len(traj)} frames; at least 3 are needed"
            )
    links = sorted({traj.n_links for traj in trajectories})
    if len(links) > 1:
        raise InvalidArgumentError(
            f"the trajectories have different numbers of contact links {links}; fit a "
            "predictor on trajectories of one manipulator (one K)"
        )
    return trajectories


def _expected_shape(frames: int | str | None, n_links: int | None) -> str:
    lead = "" if frames is None else f"{frames}, "
    one = "(7,)" if frames is None else f"({frames}, 7)"
    if n_links is None:
        return f"{one} (one finger) or ({lead}K, 7) (K contact links)"
    if n_links == 1:
        return f"{one} or ({lead}1, 7) (the model was fitted with one finger)"
    return f"({lead}{n_links}, 7) (the model was fitted with K = {n_links} contact links)"


def as_link_poses(
    poses, name: str, frames: int | str | None = None, n_links: int | None = None
) -> np.ndarray:
    """Finger or link poses as a ``(.., K, 7)`` float array, validated.

    Args:
        poses: ``(7,)`` / ``(K, 7)`` for one frame (``frames=None``), ``(F, 7)`` / ``(F, K, 7)``
            for ``frames`` frames (an int F; ``"T"``: any number >= 2); ``[qw qx qy qz x y z]``,
            world frame, m.
        name: the argument's name, for the error message.
        frames: see ``poses``.
        n_links: the K required (e.g. the K a model was fitted with), or None for any K >= 1.

    Returns:
        ``(K, 7)`` or ``(F, K, 7)``: a view with a length-1 link axis for one-finger input.

    Raises:
        InvalidArgumentError: naming the expected shape, if the shape, K or values are wrong.
    """
    arr = np.asarray(poses, dtype=float)
    lead = 0 if frames is None else 1
    n_frames_ok = (
        frames is None
        or (frames == "T" and arr.ndim > 0 and len(arr) >= 2)
        or (isinstance(frames, int) and arr.ndim > 0 and len(arr) == frames)
    )
    if arr.ndim == 1 + lead:
        arr = arr[..., None, :]
    k = arr.shape[-2] if arr.ndim == 2 + lead else None
    if (
        arr.ndim != 2 + lead
        or arr.shape[-1] != 7
        or not n_frames_ok
        or k == 0
        or (n_links is not None and k != n_links)
    ):
        frames_text = "T" if frames == "T" else frames
        want = _expected_shape(frames_text, n_links)
        more = " with T >= 2" if frames == "T" else ""
        raise InvalidArgumentError(
            f"{name} must be {want}{more} [qw qx qy qz x y z] poses, got shape {np.shape(poses)}"
        )
    if not np.isfinite(arr).all():
        raise InvalidArgumentError(f"{name} must be finite (it contains NaN or inf)")
    return arr


def check_rollout_inputs(
    object_start, finger_poses, n_links: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert :meth:`MotionPredictor.rollout` arguments: ``(2, 7)`` object poses
    and ``(T, 7)`` or ``(T, K, 7)`` finger/link poses (returned in the layout given), K =
    ``n_links`` if given."""
    start = np.asarray(object_start, dtype=float)
    finger = np.asarray(finger_poses, dtype=float)
    if start.shape != (2, 7):
        raise InvalidArgumentError(
            f"object_start must be (2, 7) poses at frames 0 and 1, got shape {start.shape}"
        )
    if not np.isfinite(start).all():
        raise InvalidArgumentError("object_start and finger_poses must be finite")
    as_link_poses(finger, "finger_poses", frames="T", n_links=n_links)
    return start, finger
