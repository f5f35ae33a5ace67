"""A recurrent in-hand estimate pulled towards a per-frame one each step (complementary filter).

A recurrent estimator (the MLP) is precise from step to step but drifts; the per-frame
:class:`predictors.frame_regressor.FrameRegressor` does not drift but is noisy. Each step
:class:`FusedEstimator` takes the recurrent estimate, expresses it in the palm frame, and moves
it a share ``position_gain`` of the way to the per-frame position and ``rotation_gain`` of the
geodesic way to the per-frame orientation (for a symmetric object: to its axis, keeping the
spin). The gains are chosen on episodes neither estimator trained on
(:meth:`FusedEstimator.fit`), each by its own metric's median open-loop error at ``horizon``
steps.

If the regressor predicts its precision per reading (``FrameRegressor(uncertainty=True)``) each
step's shares are the gains times that precision relative to its median (capped at 1): a
reading the regressor is four times as sure of moves the estimate four times as far, as a
Kalman gain ``P / (P + R) ~ P / R`` does when the measurement noise ``R`` dominates.

Tracking one hand (:meth:`FusedEstimator.predict` after a ``(7,)`` reset, a controller's loop)
runs the base's own batch-1 path, the regressor's float32 forward pass and the pull on MuJoCo's
pose functions, and hands the pulled pose back to the base (:meth:`InHandEstimator.correct`);
many hands at once run the same maths batched in numpy.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from kopt_gym import metrics
from kopt_gym import quaternion as Q
from kopt_gym.envs.shadow_hand.kinematics import PalmKinematics
from kopt_gym.envs.shadow_hand.pairs import PairDataset
from kopt_gym.errors import InvalidArgumentError, NotFittedError
from predictors.checkpoint import load_checkpoint, save_checkpoint
from predictors.frame_regressor import FrameRegressor, pull_towards
from predictors.pose_estimator import HandReading, InHandEstimator, load_estimator

__all__ = ["FusedEstimator", "GAINS", "SELECTION"]

GAINS = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)  # grid of each gain (1: the frame alone)
SELECTION = "per_metric"  # how choose_gains scores (files before Dec 21: "summed")
_VERSION = 1


def _check_gain(name: str, value: float | None) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise InvalidArgumentError(f"{name}={value!r}; pass a share in [0, 1] (or None: fit it)")
    return float(value)


class FusedEstimator(InHandEstimator):
    """A fitted recurrent estimator corrected towards a per-frame regressor (see the module).

    Args:
        base: the recurrent estimator (fitted: e.g. an ``MLPPredictor``).
        frame: the per-frame regressor (fitted or not: :meth:`fit` fits it).
        position_gain, rotation_gain: shares in [0, 1] per step, or None to choose them in
            :meth:`fit` from :data:`GAINS`.
        tune_fraction: share of the fit rows' episodes held out to choose the gains when
            :meth:`fit` is given no ``tune_rows``.
        horizon: the open-loop step whose median errors the gains minimise (the position
            gain the position error, the rotation gain the symmetry-aware rotation error).
        weighted: scale each step's shares by the regressor's predicted precision (see the
            module); None: whenever the regressor predicts one.
    """

    name = "fused"
    kind = "fused_estimator"

    def __init__(
        self,
        base: InHandEstimator,
        frame: FrameRegressor,
        position_gain: float | None = None,
        rotation_gain: float | None = None,
        tune_fraction: float = 0.1,
        horizon: int = 100,
        seed: int = 0,
        weighted: bool | None = None,
    ) -> None:
        if not isinstance(base, InHandEstimator) or isinstance(base, FusedEstimator):
            raise InvalidArgumentError(
                f"base is a {type(base).__name__}; pass a fitted recurrent InHandEstimator"
            )
        if not isinstance(frame, FrameRegressor):
            raise InvalidArgumentError(f"frame is a {type(frame).__name__}; pass a FrameRegressor")
        if not 0 < tune_fraction < 1:
            raise InvalidArgumentError(f"tune_fraction={tune_fraction}; pass a share in (0, 1)")
        if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
            raise InvalidArgumentError(f"horizon={horizon!r}; pass a positive step count")
        if weighted and not frame.uncertainty:
            raise InvalidArgumentError(
                "weighted=True needs a regressor that predicts its precision; pass "
                "FrameRegressor(..., uncertainty=True) or weighted=False"
            )
        self.weighted = frame.uncertainty if weighted is None else bool(weighted)
        self.base, self.frame = base, frame
        self.position_gain = _check_gain("position_gain", position_gain)
        self.rotation_gain = _check_gain("rotation_gain", rotation_gain)
        self.tune_fraction, self.horizon, self.seed = float(tune_fraction), int(horizon), seed
        self.requires = tuple(sorted(set(base.requires) | set(frame.requires)))
        axis = frame.symmetry_axis
        self._axis = None if axis is None else np.asarray(axis, dtype=np.float64)
        # the base's palm chain when it is the frame's: its cached pose of this step's joints
        # then serves both (the batch-1 path's palm pose is computed once per step)
        kin = getattr(base, "kinematics", None)
        same = isinstance(kin, PalmKinematics) and all(
            np.array_equal(a, b)
            for a, b in zip(kin.state().values(), frame.kinematics.state().values(), strict=True)
        )
        self._kinematics = kin if same else frame.kinematics
        self.tuning: list[dict[str, float]] = []
        self.tuned_on: str | None = None  # "tune_rows" or "carved" (see fit), once chosen
        self.selection: str | None = None  # SELECTION once chosen here

    @property
    def is_fitted(self) -> bool:
        return (
            self.base.is_fitted
            and self.frame.is_fitted
            and self.position_gain is not None
            and self.rotation_gain is not None
        )

    # -- fitting ------------------------------------------------------------------------------

    def fit(
        self, data: Any, rows: np.ndarray | None = None, tune_rows: np.ndarray | None = None
    ) -> FusedEstimator:
        """Fit the per-frame regressor on ``rows`` of ``data`` (a PairDataset or its path) and
        choose the unset gains on episodes neither estimator trained on.

        Args:
            rows: the training rows (all if None); the base must be fitted already, on these
                rows or fewer.
            tune_rows: rows of held-out episodes to choose the gains on (up to 500 of them;
                e.g. validation episodes kept out of the test set), which the base has not
                seen either; the regressor then fits on all ``rows``. None: ``tune_fraction``
                of the rows' episodes (drawn with ``seed``) are kept out of the regressor's fit
                instead, and if the base trained on them they flatter it during the choice,
                which then leans towards no correction.

        A regressor fitted already is kept; it should not have seen the tuning episodes."""
        from predictors.hand_evaluation import held_out_episodes

        if not self.base.is_fitted:
            raise NotFittedError(
                f"the base {type(self.base).__name__} is not fitted; fit or load it first"
            )
        if isinstance(data, (str, os.PathLike)):
            with PairDataset.open(data) as ds:
                return self.fit(ds, rows, tune_rows)
        if not isinstance(data, PairDataset):
            raise InvalidArgumentError(
                f"data is a {type(data).__name__}; pass a PairDataset (episodes are needed)"
            )
        rows = np.arange(len(data)) if rows is None else np.sort(np.asarray(rows, np.int64))
        ids = data.episode_ids[rows]
        carved = tune_rows is None
        if not carved:
            tune_rows = np.sort(np.asarray(tune_rows, np.int64))
            if len(tune_rows) == 0:
                raise InvalidArgumentError("tune_rows is empty; pass held-out rows or None")
            shared = np.intersect1d(np.unique(ids), data.episode_ids[tune_rows])
            if len(shared):
                raise InvalidArgumentError(
                    f"tune_rows share {len(shared)} episodes with rows (e.g. {shared[0]}); pass "
                    "rows of episodes kept out of training (or None to carve them out of rows)"
                )
            fit_rows = rows
        else:
            episodes = np.unique(ids)
            if len(episodes) < 2:
                raise InvalidArgumentError("fit rows hold fewer than 2 episodes; pass more rows")
            n_tune = max(1, int(round(self.tune_fraction * len(episodes))))
            tune_eps = np.random.default_rng(self.seed).choice(episodes, n_tune, replace=False)
            is_tune = np.isin(ids, tune_eps)
            fit_rows, tune_rows = rows[~is_tune], rows[is_tune]
        if not self.frame.is_fitted:
            self.frame.fit(data, fit_rows)
        if self.position_gain is None or self.rotation_gain is None:
            self.choose_gains(held_out_episodes(data, tune_rows, self.horizon, limit=500))
            self.tuned_on = "carved" if carved else "tune_rows"
        return self

    def choose_gains(self, episodes) -> tuple[float, float]:
        """Set the unset gains to the :data:`GAINS` points with the least median open-loop
        error at ``horizon`` on ``episodes`` (:class:`predictors.hand_evaluation.Episodes`, ones
        neither estimator trained on), each gain by its own metric: the rotation gain by the
        symmetry-aware rotation error with the position gain fixed, then the position gain by
        the position error, from no correction until neither changes (each pair's errors are
        in ``self.tuning``). Each metric alone: a score summing both lets the rotation's larger
        spread choose the position gain (a scratch A/B on a 400k-pair egg file, 221 tuning
        and 200 test episodes: the summed score chose 0 / 0.01, test 9.10 mm / 22.04 deg at
        t = 100; each by its own 0.1 / 0.02, 7.20 / 21.65; no correction 9.25 / 23.42)."""
        t = min(self.horizon, episodes.poses.shape[1] - 1)
        alive = episodes.lengths >= t
        if not alive.any():
            raise InvalidArgumentError(f"no tuning episode lasts {t} steps; pass more episodes")
        truth = episodes.poses[alive, t]
        frames = self._frame_estimates(episodes.hands, t)  # the same for every gain
        errors: dict[tuple[float, float], dict[str, float]] = {}

        def error(pg: float, rg: float, metric: str) -> float:
            if (pg, rg) not in errors:
                est = self._track_gains(episodes, pg, rg, t, frames)[alive]
                pos = metrics.position_error_mm(truth, est)
                rot = metrics.symmetric_rotation_error_deg(truth, est, self.frame.symmetry_axis)
                bad = ~np.isfinite(pos) | ~np.isfinite(rot)  # a diverged track: the worst
                errors[pg, rg] = {
                    "position_gain": pg, "rotation_gain": rg,
                    "pos_mm": float(np.median(np.where(bad, np.inf, pos))),
                    "rot_sym_deg": float(np.median(np.where(bad, np.inf, rot))),
                }  # fmt: skip
            return errors[pg, rg][metric]

        pg = 0.0 if self.position_gain is None else self.position_gain
        rg = 0.0 if self.rotation_gain is None else self.rotation_gain
        for _ in range(4):
            before = (pg, rg)
            if self.rotation_gain is None:
                rg = min(GAINS, key=lambda g: (error(pg, g, "rot_sym_deg"), g))
            if self.position_gain is None:
                pg = min(GAINS, key=lambda g: (error(g, rg, "pos_mm"), g))
            if (pg, rg) == before:
                break
        error(pg, rg, "pos_mm")
        self.tuning = list(errors.values())
        self.position_gain, self.rotation_gain, self.selection = pg, rg, SELECTION
        return pg, rg

    def _frame_estimates(self, hands: HandReading, steps: int):
        """Per-frame palm-frame estimates and palm poses for every episode and step."""
        e = hands.joints.shape[0]
        window = hands.take((slice(None), slice(0, steps + 1)))
        flat = window.map(lambda a: a.reshape(e * (steps + 1), -1))
        return tuple(a.reshape(e, steps + 1, *a.shape[1:]) for a in self._frame_at(flat))

    def _frame_at(self, reading: HandReading):
        """For readings ``(B, ...)``: the per-frame position ``(B, 3)`` and rotation, the palm
        poses ``(B, 7)``, which rows are finite (the others are estimated at zero joints) and
        the shares' weights ``(B, 2)`` (position, rotation; ones unless ``weighted``)."""
        finite = np.isfinite(reading.joints).all(-1)
        joints = np.where(finite[:, None], reading.joints, 0.0)
        clean = reading.map(np.nan_to_num)._replace(joints=joints)
        if self.weighted:
            position, rotation, weights = self.frame.palm_estimate(clean, precision=True)
        else:
            position, rotation = self.frame.palm_estimate(clean)
            weights = np.ones((len(joints), 2))
        return position, rotation, self.frame.kinematics.poses(joints), finite, weights

    def _track_gains(self, episodes, pg: float, rg: float, steps: int, frames) -> np.ndarray:
        """Open-loop estimates ``(E, 7)`` at ``steps`` with the given gains."""
        hands = episodes.hands
        pose = episodes.poses[:, 0].copy()
        with np.errstate(invalid="ignore", over="ignore"):
            for t in range(1, steps + 1):
                nxt = self.base.predict_batch(hands.take((slice(None), t - 1)),
                                              hands.take((slice(None), t)), pose)  # fmt: skip
                pose = self._pull(nxt, *(f[:, t] for f in frames), pg, rg)
        return pose

    # -- inference ----------------------------------------------------------------------------

    def _pull(self, nxt, position, rotation, palm, finite, weights, pg: float, rg: float):
        """World poses ``(B, 7)``: ``nxt`` pulled towards the per-frame palm-frame estimates
        (each row's shares: the gains times its weights, at most 1)."""
        if pg == 0 and rg == 0:
            return nxt
        shares = np.minimum(1.0, weights * np.array([pg, rg]))
        state = pull_towards(Q.relative(palm, nxt), position, rotation, shares[:, :1],
                             shares[:, 1:], self.frame.symmetry_axis,
                             self.frame.symmetries)  # fmt: skip
        out = Q.compose(palm, state)
        out[~finite] = np.nan
        return out

    def _step(self, previous, current, object_prev, pg: float, rg: float) -> np.ndarray:
        nxt = self.base.predict_batch(previous, current, object_prev)
        return self._step_pull(nxt, HandReading.coerce(current), pg, rg)

    def reset(self, object_pose: np.ndarray, hand: Any) -> None:
        """Start tracking (see :meth:`InHandEstimator.reset`); the base tracks along."""
        super().reset(object_pose, hand)
        self.base.reset(object_pose, hand)

    def predict(self, hand: Any) -> np.ndarray:
        """The next pose ``(7,)`` (or ``(B, 7)``): the base's open-loop step, pulled towards the
        per-frame estimate, and the pulled pose handed back to the base (:meth:`correct`). One
        hand (``(7,)`` at :meth:`reset`) runs on MuJoCo's pose functions, as a controller's
        batch-1 loop would; the same values as :meth:`predict_batch` up to rounding."""
        state = getattr(self, "_track_state", None)
        if state is None:
            raise InvalidArgumentError("call reset(object_pose, hand) before predict()")
        single = state[2]
        reading = HandReading.coerce(hand)
        reading.check(self.requires, () if single else (len(state[0]),))
        nxt = self.base.predict(reading)
        pg, rg = self.position_gain, self.rotation_gain
        if single:
            out = nxt if pg == 0 and rg == 0 else self._pull_one(nxt, reading, pg, rg)
        else:
            with np.errstate(invalid="ignore"):
                out = self._step_pull(nxt, reading, pg, rg)
        self.base.correct(out)
        self._track_state = (out[None] if single else out, state[1], single)
        return out

    def _step_pull(self, nxt, reading: HandReading, pg: float, rg: float) -> np.ndarray:
        if pg == 0 and rg == 0:
            return nxt
        return self._pull(nxt, *self._frame_at(reading), pg, rg)

    def _pull_one(self, nxt: np.ndarray, reading: HandReading, pg: float, rg: float):
        """:meth:`_pull` of one world pose ``(7,)`` at one unbatched reading."""
        frame = self.frame
        x = frame._inputs(reading)  # (68,) or (165,) with touch
        if not np.isfinite(x).all():
            if not np.isfinite(x[:24]).all():
                return np.full(7, np.nan)
            x = np.nan_to_num(x)  # as _frame_at: zeros for NaN velocities, targets, touch
        if not np.isfinite(nxt).all():
            return np.full(7, np.nan)
        position, rotation, weights = frame._estimate_one(x)
        if not self.weighted:
            weights = (1.0, 1.0)
        p_share, r_share = min(1.0, weights[0] * pg), min(1.0, weights[1] * rg)
        palm = self._kinematics.pose(x[:24])
        state = Q.relative_one(palm, nxt)
        q, turn, q_new = state[:4], np.array([1.0, 0.0, 0.0, 0.0]), np.empty(4)
        if frame.symmetry_axis is not None:  # turn the axis towards the estimate's, keep spin
            a = np.empty(3)
            mujoco.mju_rotVecQuat(a, self._axis, q)
            b = rotation if rotation @ a >= 0 else -rotation  # head or tail: the nearer
            c = np.empty(3)
            mujoco.mju_cross(c, a, b)
            sin = math.sqrt(c @ c)
            if sin > 1e-12:
                mujoco.mju_axisAngle2Quat(turn, c / sin, math.atan2(sin, a @ b) * r_share)
        else:
            if frame.symmetries is not None:
                rotation = self._nearest_equivalent_one(q, rotation)
            conj, d, vel = np.empty(4), np.empty(4), np.empty(3)
            mujoco.mju_negQuat(conj, q)
            mujoco.mju_mulQuat(d, rotation, conj)  # world-side turn q -> rotation
            if d[0] < 0:
                d *= -1
            mujoco.mju_quat2Vel(vel, d, 1.0)  # axis * angle
            angle = math.sqrt(vel @ vel)
            if angle > 1e-12:
                mujoco.mju_axisAngle2Quat(turn, vel / angle, angle * r_share)
        mujoco.mju_mulQuat(q_new, turn, q)
        mujoco.mju_normalize4(q_new)
        x_new = (1.0 - p_share) * state[4:] + p_share * position
        out = np.empty(7)
        mujoco.mju_mulPose(out[4:], out[:4], palm[4:], palm[:4], x_new, q_new)
        return out

    def _nearest_equivalent_one(self, reference: np.ndarray, rotation: np.ndarray):
        """:func:`nearest_equivalent` of one quaternion ``(4,)``: ``rotation g`` for the group's
        ``g`` as one product with ``rotation``'s left-multiplication matrix."""
        w, x, y, z = rotation
        left = np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])
        candidates = self.frame.symmetries @ left.T  # (G, 4)
        return candidates[np.argmax(np.abs(candidates @ reference))]

    def predict_batch(self, previous, current, object_prev: np.ndarray) -> np.ndarray:
        self._require_fitted()
        prev, cur = HandReading.coerce(previous), HandReading.coerce(current)
        op = np.asarray(object_prev, dtype=np.float64)
        if op.ndim != 2 or op.shape[1] != 7:
            raise InvalidArgumentError(f"object_prev must have shape (B, 7), got {op.shape}")
        cur.check(self.requires, (len(op),))
        with np.errstate(invalid="ignore"):
            return self._step(prev, cur, op, self.position_gain, self.rotation_gain)

    # -- files (the base is stored inside, as its own checkpoint's bytes) ------------------

    def save(self, path: str | os.PathLike) -> Path:
        self._require_fitted()
        path = Path(path)
        suffix = ".npz" if hasattr(self.base, "kind") else ".pt"  # the MLP writes torch files
        with tempfile.TemporaryDirectory() as tmp:
            base_file = self.base.save(Path(tmp) / f"base{suffix}")
            base_bytes = np.frombuffer(Path(base_file).read_bytes(), dtype=np.uint8)
        config = {
            "position_gain": self.position_gain, "rotation_gain": self.rotation_gain,
            "tune_fraction": self.tune_fraction, "horizon": self.horizon, "seed": self.seed,
            "frame": self.frame.config(), "base_suffix": suffix, "tuning": self.tuning,
            "weighted": self.weighted, "tuned_on": self.tuned_on, "selection": self.selection,
        }  # fmt: skip
        arrays = {f"frame_{k}": v for k, v in self.frame.arrays().items()}
        arrays["base_bytes"] = base_bytes
        return save_checkpoint(path, self.kind, _VERSION, json.loads(json.dumps(config)), arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> FusedEstimator:
        config, arrays = load_checkpoint(path, cls.kind, _VERSION)
        frame = FrameRegressor.from_arrays(
            config["frame"], {k[6:]: v for k, v in arrays.items() if k.startswith("frame_")}
        )
        with tempfile.TemporaryDirectory() as tmp:
            base_file = Path(tmp) / f"base{config['base_suffix']}"
            with open(base_file, "wb") as f:
                f.write(arrays["base_bytes"].tobytes())
            base = load_estimator(base_file)
        out = cls(base, frame, config["position_gain"], config["rotation_gain"],
                  config["tune_fraction"], config["horizon"], config["seed"],
                  config.get("weighted", False))  # fmt: skip
        out.tuning = list(config.get("tuning", []))
        out.tuned_on = config.get("tuned_on", "carved" if out.tuning else None)
        out.selection = config.get("selection", "summed" if out.tuning else None)
        return out
