"""Baselines for in-hand object tracking from proprioception (the report's weaker models + FAQ).

Every baseline is a :class:`predictors.pose_estimator.InHandEstimator`, like the MLP: the same
``fit`` / ``predict_batch`` / ``track`` / ``save`` / ``load``.

- :class:`ConstantPose`: the object does not move.
- :class:`RigidGrasp`: the object moves rigidly with the palm (forward kinematics of the hand):
  the report's FAQ answer to "why not just use the hand's kinematics".
- :class:`RegressionEstimator` (and its names :class:`LinearRegression`,
  :class:`PolynomialRegression`): the report's first models (both underfit there). Ridge least
  squares of the same targets from the same features as an MLP with the same
  :class:`predictors.hand_encoding.Encoding`, fitted on all the rows the MLP trains on (the
  normal equations are accumulated chunk by chunk, so 10 million rows fit in memory).

Polynomial terms, the same structure at every degree ``d``: the features standardised (``u``),
every power ``u_i^p`` for ``p = 2 .. d``, and every pairwise product ``u_i u_k`` (i < k), plus a
bias; degree 1 is linear. (A full degree-5 expansion of 57 features would have 5.4 million
terms.) The terms of degree ``d`` are a prefix of those of ``d + 1``, so :func:`fit_regressions`
fits every degree from one pass over the data.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from kopt_gym import quaternion as Q
from kopt_gym.envs.shadow_hand.kinematics import PalmKinematics, shadow_palm
from kopt_gym.envs.shadow_hand.pairs import BASE_FIELDS, PairDataset
from kopt_gym.errors import InvalidArgumentError
from predictors.checkpoint import load_checkpoint, save_checkpoint
from predictors.hand_encoding import Encoding
from predictors.pose_estimator import HandReading, InHandEstimator

__all__ = [
    "ConstantPose",
    "RigidGrasp",
    "RegressionEstimator",
    "LinearRegression",
    "PolynomialRegression",
    "fit_regressions",
    "DEGREES",
]

DEGREES = (1, 2, 3, 4, 5)
_CHUNK = 8192  # rows per normal-equation update
_STATS_ROWS = 1_000_000
_VERSION = 1


def _check(previous, current, object_prev) -> tuple[HandReading, HandReading, np.ndarray]:
    prev, cur = HandReading.coerce(previous), HandReading.coerce(current)
    op = np.asarray(object_prev, dtype=np.float64)
    if op.ndim != 2 or op.shape[1] != 7:
        raise InvalidArgumentError(f"object_prev must have shape (B, 7), got {op.shape}")
    prev.check((), (len(op),))
    cur.check((), (len(op),))
    return prev, cur, op


def _kinematics_state(kin: PalmKinematics) -> dict[str, np.ndarray]:
    return {f"kin_{k}": v for k, v in kin.state().items()}


def _kinematics_from(arrays: Mapping[str, np.ndarray]) -> PalmKinematics:
    return PalmKinematics.from_state({k[4:]: v for k, v in arrays.items() if k[:4] == "kin_"})


class ConstantPose(InHandEstimator):
    """The object stays where it was."""

    name = "constant"
    kind = "constant_pose"

    def fit(self, data: Any = None, rows: np.ndarray | None = None) -> ConstantPose:
        return self

    @property
    def is_fitted(self) -> bool:
        return True

    def predict_batch(self, previous, current, object_prev) -> np.ndarray:
        return _check(previous, current, object_prev)[2].copy()

    def save(self, path: str | os.PathLike) -> Path:
        return save_checkpoint(path, self.kind, _VERSION, {}, {})

    @classmethod
    def load(cls, path: str | os.PathLike) -> ConstantPose:
        load_checkpoint(path, cls.kind, _VERSION)
        return cls()


class RigidGrasp(InHandEstimator):
    """The object keeps its pose relative to the palm (forward kinematics of the hand).

    Args:
        model: a hand MuJoCo model (e.g. ``env.unwrapped.model``) to take the palm's kinematic
            chain from; default the Shadow hand of ``kopt_gym/ShadowHandTrack-v0``.
        palm_body: name of the palm body in ``model``.
        kinematics: the palm kinematics directly (instead of ``model``).
    """

    name = "rigid_grasp"
    kind = "rigid_grasp"

    def __init__(self, model=None, palm_body: str = "robot0:palm",
                 kinematics: PalmKinematics | None = None) -> None:  # fmt: skip
        if kinematics is None:
            kinematics = shadow_palm() if model is None else PalmKinematics.from_model(
                model, palm_body)  # fmt: skip
        self.kinematics = kinematics

    def fit(self, data: Any = None, rows: np.ndarray | None = None) -> RigidGrasp:
        return self

    @property
    def is_fitted(self) -> bool:
        return True

    def palm_poses(self, joints: np.ndarray) -> np.ndarray:
        """Palm world poses ``(B, 7)`` for joint angles ``(B, 24)`` (rad)."""
        return self.kinematics.poses(np.asarray(joints, dtype=np.float64))

    def predict_batch(self, previous, current, object_prev) -> np.ndarray:
        prev, cur, op = _check(previous, current, object_prev)
        in_palm = Q.relative(self.palm_poses(prev.joints), op)  # T^{palm, object}, held fixed
        return Q.compose(self.palm_poses(cur.joints), in_palm)

    def save(self, path: str | os.PathLike) -> Path:
        return save_checkpoint(path, self.kind, _VERSION, {}, _kinematics_state(self.kinematics))

    @classmethod
    def load(cls, path: str | os.PathLike) -> RigidGrasp:
        _, arrays = load_checkpoint(path, cls.kind, _VERSION)
        return cls(kinematics=_kinematics_from(arrays))


def _terms(u: np.ndarray, degree: int, pairs: np.ndarray) -> np.ndarray:
    """Polynomial terms ``(N, T)`` of standardised features ``u`` ``(N, D)`` (see the module)."""
    blocks = [u]
    if degree >= 2:
        blocks += [u * u, u[:, pairs[0]] * u[:, pairs[1]]]
    blocks += [u**p for p in range(3, degree + 1)]
    return np.concatenate(blocks, axis=1)


def n_terms(dim: int, degree: int) -> int:
    """Number of non-bias terms of a degree-``degree`` polynomial of ``dim`` features."""
    return dim * degree + (dim * (dim - 1) // 2 if degree >= 2 else 0)


class RegressionEstimator(InHandEstimator):
    """Ridge regression of the pose change on polynomial terms of an :class:`Encoding`'s
    features (degree 1: linear).

    Args:
        degree: 1 (linear) to 5.
        inputs, update, extras: the :class:`Encoding` (default: palm frame, 6-D rotation,
            rotation-vector update).
        ridge: L2 penalty per row on the standardised terms (the bias is not penalised).
        kinematics: the palm kinematics (default: the Shadow hand).
    """

    kind = "hand_regression"

    def __init__(
        self,
        degree: int = 1,
        inputs: str = "palm",
        update: str = "rotvec",
        extras: tuple[str, ...] = (),
        ridge: float = 1e-3,
        kinematics: PalmKinematics | None = None,
    ) -> None:
        if degree not in DEGREES:
            raise InvalidArgumentError(f"degree must be one of {DEGREES}, got {degree}")
        if not ridge >= 0:
            raise InvalidArgumentError(f"ridge={ridge}; pass a number >= 0")
        self.degree, self.ridge = int(degree), float(ridge)
        self.encoding = Encoding(inputs, update, tuple(extras))
        self.requires = self.encoding.extras
        self.kinematics = kinematics or shadow_palm()
        self.name = "linear" if degree == 1 else f"poly{degree}"
        self.weights: np.ndarray | None = None  # (1 + T, K)
        dim = self.encoding.feature_dim
        self._pairs = np.array(np.triu_indices(dim, k=1))

    @property
    def is_fitted(self) -> bool:
        return self.weights is not None

    def fit(self, data: Any, rows: np.ndarray | None = None) -> RegressionEstimator:
        """Least squares on ``rows`` of pairs (a PairDataset or a dict of its arrays)."""
        fitted = fit_regressions(data, rows, (self.degree,), self.encoding, self.ridge,
                                 self.kinematics)[self.degree]  # fmt: skip
        for k in ("weights", "x_mean", "x_std", "t_mean", "t_std"):
            setattr(self, k, getattr(fitted, k))
        return self

    def _states(self, pairs: Mapping[str, np.ndarray], object_prev: np.ndarray):
        enc = self.encoding
        palm_prev = palm = None
        if enc.inputs == "palm":
            palm_prev = self.kinematics.poses(np.asarray(pairs["joints_prev"], np.float64))
            palm = self.kinematics.poses(np.asarray(pairs["joints"], np.float64))
        return enc.state(object_prev, palm_prev), palm_prev, palm

    def _design(self, pairs: Mapping[str, np.ndarray], state: np.ndarray) -> np.ndarray:
        pairs = {k: np.asarray(v, dtype=np.float64) for k, v in pairs.items()}
        u = (self.encoding.features(pairs, state) - self.x_mean) / self.x_std
        z = (_terms(u, self.degree, self._pairs) - self.t_mean) / self.t_std
        return np.concatenate([np.ones((len(z), 1)), z], axis=1)

    def predict_batch(self, previous, current, object_prev) -> np.ndarray:
        self._require_fitted()
        prev, cur, op = _check(previous, current, object_prev)
        for reading, req in ((prev, self._prev_requires), (cur, self.requires)):
            reading.check(req, (len(op),))
        pairs = cur.pairs(prev)
        out = np.full((len(op), 7), np.nan)
        ok = np.isfinite(op).all(axis=1)
        if not ok.any():
            return out
        pairs = {k: v[ok] for k, v in pairs.items()}
        state, _, palm = self._states(pairs, op[ok])
        with np.errstate(over="ignore", invalid="ignore"):
            delta = self._design(pairs, state) @ self.weights
            nxt = self.encoding.apply(state, np.where(np.isfinite(delta), delta, 0.0))
            world = self.encoding.world(nxt, palm)
        # Fed its own estimates, a polynomial can leave its training range and blow up: such
        # rows come back NaN (diverged) instead of raising.
        bad = ~np.isfinite(delta).all(axis=1) | (np.abs(world[:, 4:]) > 1e3).any(axis=1)
        world[bad] = np.nan
        out[ok] = world
        return out

    @property
    def _prev_requires(self) -> tuple[str, ...]:
        return ("velocities",) if "velocities" in self.encoding.extras else ()

    def save(self, path: str | os.PathLike) -> Path:
        self._require_fitted()
        config = {"degree": self.degree, "ridge": self.ridge, **self.encoding.as_dict()}
        arrays = dict(weights=self.weights, x_mean=self.x_mean, x_std=self.x_std,
                      t_mean=self.t_mean, t_std=self.t_std,
                      **_kinematics_state(self.kinematics))  # fmt: skip
        return save_checkpoint(path, self.kind, _VERSION, config, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> RegressionEstimator:
        config, arrays = load_checkpoint(path, cls.kind, _VERSION)
        model = _regression(
            config["degree"], Encoding(config["inputs"], config["update"],
                                       tuple(config["extras"])),
            config["ridge"], _kinematics_from(arrays),
        )  # fmt: skip
        for k in ("weights", "x_mean", "x_std", "t_mean", "t_std"):
            setattr(model, k, arrays[k])
        return model


class LinearRegression(RegressionEstimator):
    """Ridge regression of the pose change on the features (degree 1)."""

    def __init__(self, inputs: str = "palm", update: str = "rotvec", ridge: float = 1e-3,
                 **kwargs) -> None:  # fmt: skip
        super().__init__(1, inputs, update, ridge=ridge, **kwargs)


class PolynomialRegression(RegressionEstimator):
    """Ridge regression on polynomial terms of degree 2-5 (see the module docstring)."""

    def __init__(self, degree: int = 2, inputs: str = "palm", update: str = "rotvec",
                 ridge: float = 1e-3, **kwargs) -> None:  # fmt: skip
        if degree not in DEGREES[1:]:
            raise InvalidArgumentError(f"degree must be 2, 3, 4 or 5, got {degree}")
        super().__init__(degree, inputs, update, ridge=ridge, **kwargs)


def _regression(
    degree: int, encoding: Encoding, ridge: float, kinematics: PalmKinematics | None
) -> RegressionEstimator:
    """A :class:`LinearRegression` (degree 1) or :class:`PolynomialRegression`."""
    kwargs = dict(inputs=encoding.inputs, update=encoding.update, ridge=ridge,
                  extras=encoding.extras, kinematics=kinematics)  # fmt: skip
    if degree == 1:
        return LinearRegression(**kwargs)
    return PolynomialRegression(degree, **kwargs)


def _chunks(data: Any, rows: np.ndarray, fields: tuple[str, ...]):
    for a in range(0, len(rows), 65536):
        r = rows[a : a + 65536]
        if isinstance(data, PairDataset):
            yield data.read(r, fields=fields)
        else:
            yield {k: np.asarray(data[k])[r] for k in fields}


def fit_regressions(
    data: Any,
    rows: np.ndarray | None = None,
    degrees: Sequence[int] = DEGREES,
    encoding: Encoding | None = None,
    ridge: float = 1e-3,
    kinematics: PalmKinematics | None = None,
    progress: bool = False,
) -> dict[int, RegressionEstimator]:
    """Fit ridge regressions of every degree in ``degrees`` on ``rows`` of ``data`` in one pass.

    The normal equations of the highest degree are accumulated over all rows in float32 chunks
    (centred and scaled terms, summed in float64); each degree solves its leading block.
    """
    encoding = encoding or Encoding()
    degrees = sorted({int(d) for d in degrees})
    if not degrees or any(d not in DEGREES for d in degrees):
        raise InvalidArgumentError(f"degrees={degrees}; pass some of {DEGREES}")
    top = RegressionEstimator(degrees[-1], encoding.inputs, encoding.update, encoding.extras,
                              ridge, kinematics)  # fmt: skip
    n_all = len(data) if isinstance(data, PairDataset) else len(data["joints"])
    rows = np.arange(n_all) if rows is None else np.unique(np.asarray(rows, dtype=np.int64))
    if len(rows) == 0:
        raise InvalidArgumentError("no rows to fit on")
    fields = (*[k for k in BASE_FIELDS if k not in ("episode", "step")], *encoding.needs)
    if isinstance(data, PairDataset):
        missing = [k for k in fields if k not in data.fields]
    else:
        missing = [k for k in fields if k not in data]
    if missing:
        raise InvalidArgumentError(f"data lacks {missing} (needed by {encoding})")

    # pass 1, on the first rows (independent episodes): feature and term standardisation
    sample_rows = rows[:_STATS_ROWS]
    xs = []
    for chunk in _chunks(data, sample_rows, fields):
        state, _, _ = top._states(chunk, chunk["object_prev"].astype(np.float64))
        xs.append(encoding.features({k: v.astype(np.float64) for k, v in chunk.items()}, state))
    x = np.concatenate(xs)
    top.x_mean, std = x.mean(axis=0), x.std(axis=0)
    top.x_std = np.where(std > 1e-8, std, 1.0)
    t_sum = t_sq = 0.0
    for a in range(0, len(x), _CHUNK):
        t = _terms((x[a : a + _CHUNK] - top.x_mean) / top.x_std, top.degree, top._pairs)
        t_sum, t_sq = t_sum + t.sum(axis=0), t_sq + (t * t).sum(axis=0)
    top.t_mean = t_sum / len(x)
    top.t_std = np.sqrt(np.maximum(t_sq / len(x) - top.t_mean**2, 0.0))
    top.t_std = np.where(top.t_std > 1e-8, top.t_std, 1.0)
    del x, xs

    # pass 2, on every row: Z^T Z and Z^T y
    width = 1 + n_terms(encoding.feature_dim, top.degree)
    gram = np.zeros((width, width))
    moment = np.zeros((width, encoding.target_dim))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(rows), unit="row", unit_scale=True, desc="normal equations")
    for chunk in _chunks(data, rows, fields):
        chunk = {k: v.astype(np.float64) for k, v in chunk.items()}
        state, palm_prev, palm = top._states(chunk, chunk["object_prev"])
        target = encoding.targets(state, encoding.state(chunk["object"], palm))
        for a in range(0, len(target), _CHUNK):
            sub = {k: v[a : a + _CHUNK] for k, v in chunk.items()}
            z = top._design(sub, state[a : a + _CHUNK]).astype(np.float32)
            gram += scipy.linalg.blas.ssyrk(1.0, z, trans=1, lower=0)  # upper triangle
            moment += z.T.astype(np.float64) @ target[a : a + _CHUNK]
        if bar is not None:
            bar.update(len(target))
    if bar is not None:
        bar.close()
    gram = np.triu(gram) + np.triu(gram, 1).T
    n = len(rows)
    out = {}
    for d in degrees:
        w = 1 + n_terms(encoding.feature_dim, d)
        est = _regression(d, encoding, ridge, top.kinematics)
        est.x_mean, est.x_std = top.x_mean, top.x_std
        est.t_mean, est.t_std = top.t_mean[: w - 1], top.t_std[: w - 1]
        penalty = ridge * n * np.eye(w)
        penalty[0, 0] = 0.0  # no penalty on the bias
        est.weights = scipy.linalg.solve(gram[:w, :w] + penalty, moment[:w], assume_a="pos")
        out[d] = est
    return out
