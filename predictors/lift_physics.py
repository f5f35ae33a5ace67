"""Physics-engine baseline of the lift: replay the finger links in MuJoCo, read off the object.

The paper's claim (sec. V): "most rigid body simulators modeling multi-contact force closure
grasps ... are unable to produce stable trajectories for more than a few seconds unless carefully
tuned". This predictor is that simulator: the nominal lift scene (:mod:`kopt_gym.envs.lift`,
the object's XML mass and friction, or tuned ones) in which the hand is driven **kinematically**
along the given link poses ``(T, K, 7)``: palm pose and joint angles are recovered from the links
(:func:`~kopt_gym.envs.lift.hand.hand_state_from_links`) and imposed every 5 physics steps, with
the velocities that carry the hand to the next imposed state (so friction, a velocity-level
constraint, sees the fingers move), the hand 100x heavier than nominal so contacts barely deflect
it in between; the weld and the servos of the real hand are off. The object starts at rest at the
given frame-1 pose (a finite difference of tracked frames is mostly tracker noise, see
``predictors.physics``). Squeeze forces then come from the links' penetration alone, as in any
simulator driven by recorded poses.

- ``tune=False`` (``name = "physics_default"``): the scene's XML mass and friction.
- ``tune=True`` (``name = "physics_tuned"``): mass and friction fitted to the tracked training
  lifts (bounded Nelder-Mead on the mean eq. (10) error, as ``predictors.physics`` does for
  pushes), on the first ``tune_trajectories`` of the training set (deterministic, so splits
  sharing them share the fit).

After each rollout :attr:`held_seconds` is the longest stretch (s) during which every link touched
the simulated object: compare it with the recorded grasp's (:func:`held_seconds`).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import numpy as np
import scipy.optimize
from tqdm.auto import tqdm

from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.envs.lift import hand
from kopt_gym.envs.lift.objects import check_object
from kopt_gym.envs.lift.scene import SceneIndex, link_contacts, load_model
from kopt_gym.errors import InvalidArgumentError
from predictors.base import MotionPredictor, as_trajectories
from predictors.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["LiftPhysicsPredictor", "LiftTuning", "held_seconds", "PARAM_NAMES"]

PARAM_NAMES = ("mass", "friction")  # kg, coefficient
SUBSTEPS = 5  # physics steps between imposed hand states (as the env's wrist updates)
HAND_MASS_SCALE = 100.0
CHECKPOINT_KIND = "lift_physics"
CHECKPOINT_VERSION = 1


class LiftTuning(NamedTuple):
    """Every evaluated parameter vector ``(E, 2)`` (mass kg, friction), its mean eq. (10) error
    ``(E,)`` against the tracked training lifts, and the wall time (s)."""

    params: np.ndarray
    error: np.ndarray
    seconds: float


def held_seconds(link_contacts: np.ndarray, dt: float) -> float:
    """Longest run (s) of frames in which every link touches the object; ``link_contacts`` is
    ``(T, K)`` bool."""
    all_on = np.asarray(link_contacts, dtype=bool).all(axis=-1).astype(np.int8)
    if not all_on.any():
        return 0.0
    edges = np.diff(np.concatenate([[0], all_on, [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return float((ends - starts).max() * dt)


class LiftPhysicsPredictor(MotionPredictor):
    """The nominal lift scene with kinematically driven finger links as a motion predictor.

    Args:
        object_name: ``"stapler"``, ``"box"`` or ``"bottle"``.
        tune: fit mass and friction in :meth:`fit`.
        tune_trajectories: training lifts the tuner uses (the first ones given).
        tune_max_evals: most objective evaluations (each rolls out every tuning lift).
        bounds: ``{"mass": (kg, kg), "friction": (lo, hi)}`` search box (defaults: mass 0.5-2x
            the nominal, friction 0.3-1.2).
        physics: starting (or, untuned, fixed) ``{"mass": kg, "friction": mu}``.
        progress: tqdm bar while tuning.
    """

    n_links = hand.N_LINKS

    def __init__(
        self,
        object_name: str,
        tune: bool = False,
        tune_trajectories: int = 3,
        tune_max_evals: int = 16,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        physics: Mapping[str, float] | None = None,
        progress: bool = False,
    ) -> None:
        self.object_info = check_object(object_name)
        if not (isinstance(tune_trajectories, int) and tune_trajectories >= 1):
            raise InvalidArgumentError(
                f"tune_trajectories must be an int >= 1, got {tune_trajectories!r}"
            )
        if not (isinstance(tune_max_evals, int) and tune_max_evals >= 2):
            raise InvalidArgumentError(
                f"tune_max_evals must be an int >= 2, got {tune_max_evals!r}"
            )
        self.object_name = object_name
        self.tune = bool(tune)
        self.tune_trajectories = tune_trajectories
        self.tune_max_evals = tune_max_evals
        self.progress = bool(progress)
        self.name = "physics_tuned" if self.tune else "physics_default"

        self.model = model = load_model(object_name)
        self.data = mujoco.MjData(model)
        self.index = idx = SceneIndex(model)
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION
        model.eq_active0[:] = 0
        hand_bodies = [idx.palm_body, *idx.link_bodies.tolist()]
        model.body_mass[hand_bodies] *= HAND_MASS_SCALE
        model.body_inertia[hand_bodies] *= HAND_MASS_SCALE
        self.dt = model.opt.timestep * 20  # s per frame (the env's FRAME_SKIP)
        body = idx.object_body
        self._nominal_mass = float(model.body_mass[body])
        self._nominal_inertia = model.body_inertia[body].copy()
        self.default_params = np.array(
            [self._nominal_mass, float(model.geom_friction[idx.object_geoms[0], 0])]
        )
        table = {"mass": (0.5 * self._nominal_mass, 2.0 * self._nominal_mass),
                 "friction": (0.3, 1.2)}  # fmt: skip
        if bounds is not None:
            unknown = set(bounds) - set(PARAM_NAMES)
            if unknown:
                raise InvalidArgumentError(
                    f"unknown bounds keys {sorted(unknown)}; valid keys: {list(PARAM_NAMES)}"
                )
            table.update(bounds)
        self.bounds = np.array([table[n] for n in PARAM_NAMES], dtype=float)  # (2, 2)
        if not (np.isfinite(self.bounds).all() and (self.bounds[:, 0] <= self.bounds[:, 1]).all()
                and self.bounds[0, 0] > 0 and self.bounds[1, 0] >= 0):  # fmt: skip
            raise InvalidArgumentError(
                f"bounds must be finite (low, high) pairs, mass > 0, friction >= 0: {table}"
            )
        self.initial_params = self.default_params.copy()
        if physics is not None:
            for i, key in enumerate(PARAM_NAMES):
                if key in physics:
                    value = physics[key]
                    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                        raise InvalidArgumentError(f"physics[{key!r}] must be > 0, got {value!r}")
                    self.initial_params[i] = float(value)
            if set(physics) - set(PARAM_NAMES):
                raise InvalidArgumentError(f"physics keys must be among {list(PARAM_NAMES)}")
        self.params = self.initial_params.copy()
        self.tuning: LiftTuning | None = None
        self.held_seconds = 0.0
        self._fitted = False
        self._started = False
        self._frame = np.zeros(model.nq)  # hand + object qpos at the current frame
        self._link_contacts: list[np.ndarray] = []
        self._qvel = np.zeros(model.nv)
        self._hand_qpos = np.concatenate(
            [np.arange(idx.palm_qpos, idx.palm_qpos + 7), idx.finger_qpos]
        )
        self._hand_qvel = np.concatenate(
            [np.arange(idx.palm_qvel, idx.palm_qvel + 6), idx.finger_qvel]
        )

    # ------------------------------------------------------------------ parameters
    @property
    def physics(self) -> dict[str, float]:
        """The mass (kg) and friction rollouts use."""
        return {"mass": float(self.params[0]), "friction": float(self.params[1])}

    def _apply(self) -> None:
        model, idx = self.model, self.index
        mass, friction = self.params
        model.body_mass[idx.object_body] = mass
        model.body_inertia[idx.object_body] = self._nominal_inertia * mass / self._nominal_mass
        model.geom_friction[idx.object_geoms, 0] = friction
        mujoco.mj_setConst(model, self.data)

    # ------------------------------------------------------------------ MotionPredictor
    @property
    def is_fitted(self) -> bool:
        return self._fitted

    def fit(self, trajectories: TrajectoryDataset | Sequence[Trajectory]):
        """Check the lifts are of this object; with ``tune=True`` fit mass and friction."""
        trajs = as_trajectories(trajectories)
        others = sorted({t.object_name for t in trajs} - {self.object_name})
        if others:
            raise InvalidArgumentError(
                f"{type(self).__name__} is for {self.object_name!r} but got lifts of {others}"
            )
        self.params = self.initial_params.copy()
        self.tuning = None
        if self.tune:
            self._tune(trajs[: self.tune_trajectories])
        self._fitted = True
        return self

    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        """Object at rest at ``object_start[1]`` (2, 7); hand at the links ``finger_start[1]``
        ``(2, K, 7)``, moving as from frame 0."""
        self._require_fitted()
        start, links = self._check_start(object_start, finger_start, history=False)
        self._apply()
        model, data, idx = self.model, self.data, self.index
        mujoco.mj_resetData(model, data)
        pose = start[1].copy()
        pose[:4] /= np.linalg.norm(pose[:4])
        data.qpos[idx.object_qpos : idx.object_qpos + 3] = pose[4:]
        data.qpos[idx.object_qpos + 3 : idx.object_qpos + 7] = pose[:4]
        previous = self._hand_frame(data.qpos.copy(), links[0])
        self._frame = self._hand_frame(data.qpos.copy(), links[1])
        data.qpos[:] = self._frame
        mujoco.mj_differentiatePos(model, self._qvel, self.dt, previous, self._frame)
        data.qvel[:] = 0.0
        data.qvel[self._hand_qvel] = self._qvel[self._hand_qvel]
        mujoco.mj_forward(model, data)
        self._link_contacts = [link_contacts(data, idx)[0]]
        self._started = True

    def predict(self, finger_next: np.ndarray) -> np.ndarray:
        """Step one frame with the hand carried to the links ``finger_next`` ``(K, 7)``."""
        self._require_fitted()
        if not self._started:
            raise InvalidArgumentError("call reset(object_start, finger_start) before predict")
        links = self._check_next(finger_next)
        model, data, idx = self.model, self.data, self.index
        target = self._hand_frame(self._frame.copy(), links)
        start = self._frame
        qpos, qvel = self._hand_qpos, self._hand_qvel
        substep_dt = model.opt.timestep * SUBSTEPS
        chunks = 20 // SUBSTEPS
        for chunk in range(chunks):
            a = _interpolate(model, start, target, chunk / chunks)
            b = _interpolate(model, start, target, (chunk + 1) / chunks)
            data.qpos[qpos] = a[qpos]
            mujoco.mj_differentiatePos(model, self._qvel, substep_dt, a, b)
            data.qvel[qvel] = self._qvel[qvel]
            mujoco.mj_step(model, data, nstep=SUBSTEPS)
        mujoco.mj_kinematics(model, data)
        self._frame = target
        self._link_contacts.append(link_contacts(data, idx)[0])
        q = data.qpos[idx.object_qpos : idx.object_qpos + 7]
        return np.concatenate([q[3:], q[:3]])

    def rollout(self, object_start: np.ndarray, finger_poses: np.ndarray) -> np.ndarray:
        """``(T, 7)`` object poses for links ``(T, K, 7)``; sets :attr:`held_seconds`."""
        out = super().rollout(object_start, finger_poses)
        self.held_seconds = held_seconds(np.array(self._link_contacts), self.dt)
        return out

    @property
    def link_contacts(self) -> np.ndarray:
        """``(T - 1, K)`` per-link contacts of the simulated object since the last reset."""
        return np.array(self._link_contacts)

    # ------------------------------------------------------------------ tuning
    def errors(self, trajectories: Sequence[Trajectory], reference: str = "tracked") -> np.ndarray:
        """Eq. (10) error ``(N,)`` of one rollout per lift (from its tracked frames 0-1)."""
        fitted, self._fitted = self._fitted, True  # also used while tuning, before fit ends
        try:
            return self.rollout_errors(trajectories, reference)
        finally:
            self._fitted = fitted

    def _tune(self, trajs: list[Trajectory]) -> None:
        # u in [0, 1]^2: mass on a log scale, friction linear (as predictors.physics).
        lo = np.array([math.log(self.bounds[0, 0]), self.bounds[1, 0]])
        hi = np.array([math.log(self.bounds[0, 1]), self.bounds[1, 1]])
        span = np.where(hi > lo, hi - lo, 1.0)
        start = np.clip(self.initial_params, self.bounds[:, 0], self.bounds[:, 1])
        u0 = (np.array([math.log(start[0]), start[1]]) - lo) / span

        def to_params(u: np.ndarray) -> np.ndarray:
            z = lo + np.clip(u, 0.0, 1.0) * span
            return np.array([math.exp(z[0]), z[1]])

        history, errors = [], []
        bar = tqdm(total=self.tune_max_evals, desc=f"tune {self.name}", disable=not self.progress)

        def objective(u: np.ndarray) -> float:
            self.params = to_params(u)
            error = float(np.mean(self.errors(trajs)))
            history.append(self.params.copy())
            errors.append(error)
            bar.update()
            return error

        t0 = time.perf_counter()
        step = np.where(u0 + 0.25 <= 1.0, 0.25, -0.25)
        scipy.optimize.minimize(
            objective,
            u0,
            method="Nelder-Mead",
            bounds=[(0.0, 1.0)] * 2,
            options={
                "initial_simplex": np.vstack([u0, u0 + np.diag(step)]),
                "maxfev": self.tune_max_evals,
                "xatol": 1e-3,
                "fatol": 1e-6,
            },
        )
        bar.close()
        self.tuning = LiftTuning(np.array(history), np.array(errors), time.perf_counter() - t0)
        self.params = self.tuning.params[int(np.argmin(self.tuning.error))].copy()

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        self._require_fitted()
        config: dict[str, Any] = {
            "object_name": self.object_name,
            "tune": self.tune,
            "tune_trajectories": self.tune_trajectories,
            "tune_max_evals": self.tune_max_evals,
            "bounds": dict(zip(PARAM_NAMES, self.bounds.tolist(), strict=True)),
            "physics": dict(zip(PARAM_NAMES, self.initial_params.tolist(), strict=True)),
        }
        return save_checkpoint(
            path, CHECKPOINT_KIND, CHECKPOINT_VERSION, config, {"params": self.params}
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> LiftPhysicsPredictor:
        config, arrays = load_checkpoint(path, CHECKPOINT_KIND, CHECKPOINT_VERSION)
        predictor = cls(
            config["object_name"],
            tune=config["tune"],
            tune_trajectories=config["tune_trajectories"],
            tune_max_evals=config["tune_max_evals"],
            bounds={k: tuple(v) for k, v in config["bounds"].items()},
            physics=config["physics"],
        )
        predictor.params = np.asarray(arrays["params"], dtype=float)
        predictor._fitted = True
        return predictor

    # ------------------------------------------------------------------ internals
    def _hand_frame(self, qpos: np.ndarray, links: np.ndarray) -> np.ndarray:
        """``qpos`` with the hand's joints set to the state of ``links`` ``(K, 7)``."""
        palm, angles = hand.hand_state_from_links(links)
        idx = self.index
        qpos[idx.palm_qpos : idx.palm_qpos + 3] = palm[4:]
        qpos[idx.palm_qpos + 3 : idx.palm_qpos + 7] = palm[:4]
        qpos[idx.finger_qpos] = angles
        return qpos


def _interpolate(model: mujoco.MjModel, a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """qpos a fraction ``s`` of the way from ``a`` to ``b`` (free-joint quaternions by MuJoCo's
    own integration of the difference: exact for constant velocity)."""
    if s == 0.0:
        return a.copy()
    if s == 1.0:
        return b.copy()
    v = np.zeros(model.nv)
    mujoco.mj_differentiatePos(model, v, 1.0, a, b)
    out = a.copy()
    mujoco.mj_integratePos(model, out, v, s)
    return out
