"""Baselines for in-hand object tracking from joint angles (the report's weaker models + FAQ).

Every model maps ``(joints_prev (B, 24), joints (B, 24), object_prev (B, 7))`` to the next
object pose ``(B, 7)`` ``[qw qx qy qz x y z]`` (world frame, m) with ``predict_batch``, the same
call as :class:`predictors.mlp.MLPPredictor`, so open-loop tracking runs them all alike.

- :class:`ConstantPose`: the object does not move.
- :class:`RigidGrasp`: the object moves rigidly with the palm (forward kinematics of the hand
  model): the report's FAQ answer to "why not just use the hand's kinematics".
- :class:`LinearRegression` and :class:`PolynomialRegression` (degree 2-5): the report's first
  models (both underfit there). They regress the same targets from the same 55-D input as the
  MLP, by ridge least squares on standardised features. The polynomial has the powers of each
  input up to ``degree`` and, for degree 2, all pairwise products: a full degree-5 expansion of
  55 inputs would have 5.4 million terms.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping

import mujoco
import numpy as np

from kopt_gym import geometry
from kopt_gym.errors import InvalidArgumentError, NotFittedError
from predictors.mlp import apply_update, features, targets

__all__ = ["ConstantPose", "RigidGrasp", "LinearRegression", "PolynomialRegression"]


def _check(joints_prev, joints, object_prev) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float arrays (NaN object poses are allowed: diverged tracks stay NaN)."""
    jp, j, op = (np.asarray(a, dtype=np.float64) for a in (joints_prev, joints, object_prev))
    if jp.ndim != 2 or jp.shape[1] != 24 or j.shape != jp.shape or op.shape != (len(jp), 7):
        raise InvalidArgumentError(
            f"expected joints_prev (B, 24), joints (B, 24), object_prev (B, 7); got "
            f"{jp.shape}, {j.shape}, {op.shape}"
        )
    return jp, j, op


class ConstantPose:
    """The object stays where it was."""

    name = "constant"

    def fit(self, pairs: Mapping[str, np.ndarray]) -> ConstantPose:
        return self

    def predict_batch(self, joints_prev, joints, object_prev) -> np.ndarray:
        return _check(joints_prev, joints, object_prev)[2].copy()


class RigidGrasp:
    """The object keeps its pose relative to the palm (forward kinematics of the hand model).

    Args:
        model: the hand's MuJoCo model (``env.unwrapped.model``); its first 24 qpos are the hand
            joints in :data:`kopt_gym.envs.shadow_hand.HAND_JOINTS` order.
        palm_body: name of the palm body.
    """

    name = "rigid_grasp"

    def __init__(self, model: mujoco.MjModel, palm_body: str = "robot0:palm") -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.palm = model.body(palm_body).id

    def fit(self, pairs: Mapping[str, np.ndarray]) -> RigidGrasp:
        return self

    def palm_poses(self, joints: np.ndarray) -> np.ndarray:
        """Palm world poses ``(B, 7)`` for joint angles ``(B, 24)`` (rad)."""
        out = np.empty((len(joints), 7))
        for i, q in enumerate(joints):  # mj_kinematics is per configuration
            self.data.qpos[:24] = q
            mujoco.mj_kinematics(self.model, self.data)
            out[i, :4] = self.data.xquat[self.palm]
            out[i, 4:] = self.data.xpos[self.palm]
        return out

    def predict_batch(self, joints_prev, joints, object_prev) -> np.ndarray:
        jp, j, op = _check(joints_prev, joints, object_prev)
        palm_prev, palm = self.palm_poses(jp), self.palm_poses(j)
        in_palm = geometry.relative(palm_prev, op)  # T^{palm, object}, held fixed
        return geometry.compose(palm, in_palm)


class LinearRegression:
    """Ridge regression of the pose change on the MLP's 55-D input.

    Args:
        update: ``"add"`` or ``"se3"`` (as :class:`predictors.mlp.MLPPredictor`).
        ridge: L2 penalty on standardised features.
    """

    name = "linear"

    def __init__(self, update: str = "se3", ridge: float = 1e-3) -> None:
        if update not in ("add", "se3"):
            raise InvalidArgumentError("update must be 'add' or 'se3'")
        self.update, self.ridge = update, float(ridge)
        self.weights: np.ndarray | None = None

    def _expand(self, x: np.ndarray) -> np.ndarray:
        return x

    def fit(self, pairs: Mapping[str, np.ndarray]) -> LinearRegression:
        """Least squares on ``pairs`` (keys joints_prev, joints, object_prev, object)."""
        x = self._expand(features(pairs["joints_prev"], pairs["joints"], pairs["object_prev"]))
        y = targets(pairs["object_prev"], pairs["object"], self.update)
        self.mean, self.std = x.mean(0), x.std(0) + 1e-8
        z = np.concatenate([(x - self.mean) / self.std, np.ones((len(x), 1))], axis=1)
        gram = z.T @ z + self.ridge * len(z) * np.eye(z.shape[1])
        self.weights = np.linalg.solve(gram, z.T @ y)
        return self

    def predict_batch(self, joints_prev, joints, object_prev) -> np.ndarray:
        if self.weights is None:
            raise NotFittedError(f"{type(self).__name__} is not fitted; call fit(pairs) first")
        jp, j, op = _check(joints_prev, joints, object_prev)
        with np.errstate(over="ignore", invalid="ignore"):
            x = (self._expand(features(jp, j, op)) - self.mean) / self.std
            delta = np.concatenate([x, np.ones((len(x), 1))], axis=1) @ self.weights
        # Fed its own predictions, a polynomial can leave its training range and blow up:
        # such rows come back as NaN (diverged) instead of raising.
        quat_norm = np.linalg.norm(
            (op[:, :4] if self.update == "add" else 0) + delta[:, :4], axis=1
        )
        bad = ~np.isfinite(delta).all(axis=1) | ~(quat_norm > 1e-9) | (quat_norm > 1e6)
        delta[bad] = 0.0
        if self.update == "se3":
            delta[bad, 0] = 1.0
        out = apply_update(op, delta, self.update)
        out[bad] = np.nan
        return out


class PolynomialRegression(LinearRegression):
    """Ridge regression on polynomial features of the 55-D input (see the module docstring)."""

    def __init__(self, degree: int = 2, update: str = "se3", ridge: float = 1e-3) -> None:
        if degree not in (2, 3, 4, 5):
            raise InvalidArgumentError(f"degree must be 2, 3, 4 or 5, got {degree}")
        super().__init__(update, ridge)
        self.degree = degree
        self.name = f"poly{degree}"
        self._pairs = list(itertools.combinations(range(55), 2)) if degree == 2 else []

    def _expand(self, x: np.ndarray) -> np.ndarray:
        # scale each input to about unit range first so high powers stay well conditioned
        if not hasattr(self, "_scale"):
            self._centre, self._scale = x.mean(0), x.std(0) + 1e-8
        u = (x - self._centre) / self._scale
        blocks = [u**p for p in range(1, self.degree + 1)]
        if self._pairs:
            i, k = np.array(self._pairs).T
            blocks.append(u[:, i] * u[:, k])
        return np.concatenate(blocks, axis=1)
