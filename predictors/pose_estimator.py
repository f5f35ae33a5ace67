"""The interface of in-hand pose estimators: the object's pose from the hand's proprioception.

An in-hand estimator never sees the object after the start: it tracks the object's world pose
``(7,) [qw qx qy qz x y z]`` (m) from what the hand senses about itself, a :class:`HandReading`
per step (joint angles, optionally joint velocities and actuator targets). Every estimator, the
MLP of :mod:`predictors.mlp` and the baselines of :mod:`baselines.hand_regressors`, implements
:class:`InHandEstimator`, so one can be swapped for another without reading its code:

* ``fit(data, rows=None)`` learns from hand pairs
  (:class:`kopt_gym.envs.shadow_hand.pairs.PairDataset` or a dict of its arrays);
* ``predict_batch(previous, current, object_prev)`` is one step for ``B`` hands, from the
  previous pose (the true one: teacher forcing);
* ``reset(object_pose, hand)`` / ``predict(hand)`` track open loop, each estimate feeding the
  next step (``(7,)`` and one reading, or ``(B, 7)`` and readings of ``B`` hands at once);
* ``track(object_start, hands)`` runs a whole sequence; ``save(path)`` / ``load(path)``, and
  :func:`load_estimator` opens any estimator's file.

This is a different interface from :class:`predictors.base.MotionPredictor` (a finger pose
drives a pushed object); the two do not mix.
"""

from __future__ import annotations

import abc
import importlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import numpy as np

from kopt_gym.envs.shadow_hand.pairs import N_ACTUATORS, N_JOINTS, N_TOUCH
from kopt_gym.errors import CheckpointError, InvalidArgumentError, NotFittedError

__all__ = ["HandReading", "InHandEstimator", "load_estimator", "ESTIMATOR_KINDS"]

E = TypeVar("E", bound="InHandEstimator")

# checkpoint kind -> "module:Class" (for load_estimator)
ESTIMATOR_KINDS = {
    "mlp": "predictors.mlp:MLPPredictor",
    "constant_pose": "baselines.hand_regressors:ConstantPose",
    "rigid_grasp": "baselines.hand_regressors:RigidGrasp",
    "hand_regression": "baselines.hand_regressors:RegressionEstimator",
    "frame_regressor": "predictors.frame_regressor:FrameRegressor",
    "fused_estimator": "predictors.fused_estimator:FusedEstimator",
}
_WIDTHS = {"joints": N_JOINTS, "velocities": N_JOINTS, "targets": N_ACTUATORS, "touch": N_TOUCH}


class HandReading(NamedTuple):
    """What the hand senses at one step, for one hand ``(24,)`` or many ``(..., 24)``.

    Attributes:
        joints: joint angles, rad, in :data:`kopt_gym.envs.shadow_hand.env.HAND_JOINTS` order.
        velocities: joint velocities, rad/s (same order), or None.
        targets: the 20 actuator position targets in force during the step into this reading,
            rad, or None.
        touch: the 97 touch sensors of an env made with ``touch_sensors=True``, N, or None.
    """

    joints: np.ndarray
    velocities: np.ndarray | None = None
    targets: np.ndarray | None = None
    touch: np.ndarray | None = None

    @classmethod
    def from_info(cls, info: Mapping[str, Any]) -> HandReading:
        """The reading in a ``kopt_gym/ShadowHandTrack-v0`` step or reset ``info``."""
        return cls(
            np.asarray(info["joint_angles"], dtype=float),
            _optional(info.get("joint_velocities")),
            _optional(info.get("actuator_targets")),
            _optional(info.get("touch")),
        )

    @classmethod
    def from_pairs(cls, pairs: Mapping[str, np.ndarray], side: str = "next") -> HandReading:
        """The previous (``side="prev"``) or next readings of pair arrays; a pair's target is
        that of its step, and its touch reading that of step t, so only the next side has them."""
        if side not in ("prev", "next"):
            raise InvalidArgumentError(f"side={side!r}; use 'prev' or 'next'")
        sfx = "_prev" if side == "prev" else ""
        return cls(
            np.asarray(pairs[f"joints{sfx}"], dtype=float),
            _optional(pairs.get(f"velocities{sfx}")),
            _optional(pairs.get("targets")) if side == "next" else None,
            _optional(pairs.get("touch")) if side == "next" else None,
        )

    @classmethod
    def coerce(cls, value: Any) -> HandReading:
        """A reading from a HandReading, an env ``info`` mapping or a joint-angle array."""
        if isinstance(value, HandReading):
            return value
        if isinstance(value, Mapping):
            return cls.from_info(value)
        return cls(np.asarray(value, dtype=float))

    def take(self, index) -> HandReading:
        """The readings at ``index`` of the leading axes (e.g. one time step of a sequence)."""
        return self.map(lambda a: a[index])

    def map(self, fn) -> HandReading:
        """``fn`` applied to every field present (absent ones stay None), e.g.
        ``reading.map(lambda a: np.stack([a] * 3))`` for three hands reading alike."""
        return HandReading(*(None if a is None else fn(a) for a in self))

    def check(self, requires: tuple[str, ...], lead: tuple[int, ...] | None = None) -> None:
        """Raise InvalidArgumentError unless the fields in ``requires`` are present, every field
        has its width and all share the leading shape (``lead`` if given)."""
        lead = self.joints.shape[:-1] if lead is None else lead
        for name in ("joints", *requires):
            value = getattr(self, name)
            if value is None and name == "touch":
                raise InvalidArgumentError(
                    "this estimator reads touch but the HandReading has none; make the env with "
                    "touch_sensors=True and pass HandReading.from_info(info), or pair data "
                    "collected with scripts/collect_hand.py --touch"
                )
            if value is None:
                raise InvalidArgumentError(
                    f"this estimator reads {name} but the HandReading has none; pass "
                    f"HandReading.from_info(info) (the env's info has joint_velocities and "
                    "actuator_targets) or pair data with velocities and targets"
                )
            if value.shape != (*lead, _WIDTHS[name]):
                raise InvalidArgumentError(
                    f"HandReading.{name} has shape {value.shape}; expected {(*lead, _WIDTHS[name])}"
                )

    def pairs(self, previous: HandReading) -> dict[str, np.ndarray]:
        """Pair-style arrays (``joints_prev``, ``joints``, ...) from ``previous`` to this one."""
        out = {"joints_prev": previous.joints, "joints": self.joints}
        if previous.velocities is not None and self.velocities is not None:
            out["velocities_prev"], out["velocities"] = previous.velocities, self.velocities
        if self.targets is not None:
            out["targets"] = self.targets
        if self.touch is not None:
            out["touch"] = self.touch
        return out


def _optional(value: Any) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=float)


class InHandEstimator(abc.ABC):
    """Estimates an object's world pose in the hand from hand readings (see the module)."""

    name: str = "estimator"
    #: HandReading fields beyond ``joints`` this estimator reads.
    requires: tuple[str, ...] = ()

    @abc.abstractmethod
    def fit(self: E, data: Any, rows: np.ndarray | None = None) -> E:
        """Learn from hand pairs (a PairDataset or a dict of its arrays), ``rows`` of it (all
        if None); returns ``self``. Estimators that learn nothing return ``self`` at once."""

    @abc.abstractmethod
    def predict_batch(
        self, previous: HandReading, current: HandReading, object_prev: np.ndarray
    ) -> np.ndarray:
        """Next object poses ``(B, 7)`` of ``B`` hands from readings at t-1 and t and the object
        poses ``(B, 7)`` at t-1. A row whose estimate diverged (non-finite) comes back NaN, and
        NaN previous poses give NaN."""

    @property
    @abc.abstractmethod
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` (or :meth:`load`) has run."""

    @abc.abstractmethod
    def save(self, path: str | os.PathLike) -> Path:
        """Write the fitted estimator atomically; :func:`load_estimator` reads it back."""

    @classmethod
    @abc.abstractmethod
    def load(cls: type[E], path: str | os.PathLike) -> E:
        """Read an estimator written by :meth:`save` (raises CheckpointError if not one)."""

    # -- open-loop tracking ------------------------------------------------------------------

    def reset(self, object_pose: np.ndarray, hand: Any) -> None:
        """Start tracking from the known pose ``(7,)`` (or ``(B, 7)``) and the reading then."""
        self._require_fitted()
        pose = np.array(object_pose, dtype=float)
        reading = _reading(hand)
        single = pose.ndim == 1
        pose = pose.reshape(-1, 7) if pose.shape[-1:] == (7,) and pose.ndim <= 2 else None
        if pose is None:
            raise InvalidArgumentError(
                f"object_pose must be (7,) or (B, 7) [qw qx qy qz x y z], got "
                f"{np.shape(object_pose)}"
            )
        reading = _batched(reading, single)
        reading.check(self.requires, (len(pose),))
        if not np.isfinite(pose).all():
            raise InvalidArgumentError("object_pose must be finite")
        self._track_state = (pose, reading, single)

    def predict(self, hand: Any) -> np.ndarray:
        """The next pose ``(7,)`` (or ``(B, 7)``) from the reading at the next step; open loop:
        the estimate becomes the previous pose of the next call."""
        state = getattr(self, "_track_state", None)
        if state is None:
            raise InvalidArgumentError("call reset(object_pose, hand) before predict()")
        pose, previous, single = state
        reading = _batched(_reading(hand), single)
        reading.check(self.requires, (len(pose),))
        nxt = self.predict_batch(previous, reading, pose)
        self._track_state = (nxt, reading, single)
        return nxt[0] if single else nxt

    def correct(self, object_pose: np.ndarray) -> None:
        """Replace the current open-loop estimate (the previous pose of the next
        :meth:`predict`) by ``object_pose``, ``(7,)`` or ``(B, 7)`` as at :meth:`reset`: an
        observer's correction (:class:`predictors.fused_estimator.FusedEstimator` pulls it
        towards a per-frame estimate each step). NaN rows are kept (a diverged estimate)."""
        state = getattr(self, "_track_state", None)
        if state is None:
            raise InvalidArgumentError("call reset(object_pose, hand) before correct()")
        pose, reading, single = state
        new = np.array(object_pose, dtype=float)
        if new.shape != ((7,) if single else pose.shape):
            raise InvalidArgumentError(
                f"object_pose has shape {new.shape}; pass {(7,) if single else pose.shape} "
                "[qw qx qy qz x y z], the shape the estimate was reset with"
            )
        self._track_state = (new.reshape(pose.shape), reading, single)

    def track(self, object_start: np.ndarray, hands: HandReading) -> np.ndarray:
        """Open-loop poses ``(T+1, 7)`` (or ``(B, T+1, 7)``) from the start pose ``(7,)`` (or
        ``(B, 7)``) and readings with a time axis, ``(T+1, 24)`` (or ``(B, T+1, 24)``).

        Row 0 is ``object_start``; a diverged estimate stays NaN.
        """
        hands = _reading(hands)
        start = np.asarray(object_start, dtype=float)
        time_axis = start.ndim  # 1 for one hand, 2 for (B, ...)
        if hands.joints.ndim != start.ndim + 1:
            raise InvalidArgumentError(
                f"hands.joints has shape {hands.joints.shape}; for object_start of shape "
                f"{start.shape} pass readings with a time axis: (T+1, 24) or (B, T+1, 24)"
            )
        steps = hands.joints.shape[time_axis - 1]
        index = (lambda t: t) if time_axis == 1 else (lambda t: (slice(None), t))
        out = np.full((*start.shape[:-1], steps, 7), np.nan)
        out[..., 0, :] = start
        self.reset(start, hands.take(index(0)))
        for t in range(1, steps):
            out[..., t, :] = self.predict(hands.take(index(t)))
        return out

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError(
                f"{type(self).__name__} is not fitted; call fit(pairs) or "
                f"{type(self).__name__}.load(path) first"
            )


def _reading(hand: Any) -> HandReading:
    return HandReading.coerce(hand)


def _batched(reading: HandReading, single: bool) -> HandReading:
    return reading.map(lambda a: a[None]) if single else reading


def load_estimator(path: str | os.PathLike) -> InHandEstimator:
    """Open any in-hand estimator's file (the class is read from the file's header)."""
    path = Path(path)
    kind = _checkpoint_kind(path)
    if kind not in ESTIMATOR_KINDS:
        raise CheckpointError(
            f"{path} holds a {kind!r} model, not an in-hand estimator ({list(ESTIMATOR_KINDS)})"
        )
    module, name = ESTIMATOR_KINDS[kind].split(":")
    return getattr(importlib.import_module(module), name).load(path)


def _checkpoint_kind(path: Path) -> str:
    if not path.is_file():
        raise CheckpointError(f"estimator file {path} not found; save() an estimator there")
    if path.suffix == ".pt":
        import torch

        try:
            header = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
            raise CheckpointError(f"{path} is corrupt or not a torch checkpoint ({e})") from e
        return str(header.get("kind")) if isinstance(header, dict) else "?"
    import json
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as archive:
            return str(json.loads(bytes(archive["header"]).decode()).get("kind"))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise CheckpointError(f"{path} is corrupt or not a kopt-gym checkpoint ({e})") from e
