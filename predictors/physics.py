"""Physics-engine baseline: replay the finger in MuJoCo and read off the simulated object.

The paper's claim is that a learned predictor beats a rigid-body simulator on objects whose
physical parameters (mass, friction, centre of mass) are unknown. This predictor is that
simulator: the push scene of :class:`kopt_gym.envs.PushEnv` run with *its own* guess of the
parameters, never the data's (those live in ``Trajectory.physics`` and are not read).

- ``tune=False`` (``name = "physics_default"``): the parameters of the scene's XML (or the
  ``physics`` given), as an engineer would take them from a CAD model.
- ``tune=True`` (``name = "physics_tuned"``): mass, friction and the centre-of-mass offset are
  fitted so that rollouts match the *tracked* training pushes (a real robot has nothing else),
  by minimising the mean eq. (10) error with bounded Nelder-Mead (see :meth:`fit`).

A rollout starts the simulated object at frame 1 with the velocity of the change from frame 0
(or at rest, ``start_velocity="zero"``) and drives the finger's servo along the given finger
poses, one 1/30 s env step per frame.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import mujoco
import numpy as np
import scipy.optimize
from tqdm.auto import tqdm

import kopt_gym  # noqa: F401  (registers the envs)
from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.envs.push.collection import PUSH_ENV_ID
from kopt_gym.envs.push.env import PUSH_OBJECTS
from kopt_gym.errors import CheckpointError, InvalidArgumentError
from kopt_gym.paths import PUSH_ASSETS_DIR
from predictors.base import MotionPredictor, as_trajectories
from predictors.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["PARAM_NAMES", "PhysicsPredictor", "TuningResult", "default_bounds"]

PARAM_NAMES = ("mass", "friction", "com_x", "com_y", "com_z")
"""Order of the parameter vector: mass (kg), friction coefficient, centre-of-mass offset (m,
object body frame)."""

START_VELOCITIES = ("finite_difference", "zero")
FINGER_TOLERANCE = 1e-3  # m; a replayed finger farther than this from the recorded one is warned
CHECKPOINT_KIND = "physics"
CHECKPOINT_VERSION = 1


class TuningResult(NamedTuple):
    """Every parameter vector the tuner scored, in order; row 0 is the starting guess.

    Attributes:
        params: ``(E, 5)`` parameter vectors, columns :data:`PARAM_NAMES` (kg, -, m, m, m).
        error: ``(E,)`` mean eq. (10) error of rollouts against the tracked training pushes.
        seconds: wall-clock time of the tuning run, s.
    """

    params: np.ndarray
    error: np.ndarray
    seconds: float

    @property
    def best(self) -> int:
        """Index of the lowest error."""
        return int(np.argmin(self.error))

    @property
    def initial_error(self) -> float:
        """Error of the starting guess (the untuned parameters)."""
        return float(self.error[0])

    @property
    def best_error(self) -> float:
        return float(self.error[self.best])


def default_bounds(object_name: str) -> dict[str, tuple[float, float]]:
    """Search box of the tuner: mass 0.5-2x the XML mass (kg), friction 0.25-1.0, each
    centre-of-mass coordinate +-2 cm (twice the env's ``com_offset_range``).

    Friction below the finger's and table's 0.3 is indistinguishable from 0.3 (MuJoCo uses the
    larger coefficient of the two geoms in contact), so the low end is flat.
    """
    if object_name not in PUSH_OBJECTS:
        raise InvalidArgumentError(
            f"unknown push object {object_name!r}; valid objects: {', '.join(PUSH_OBJECTS)}"
        )
    model = mujoco.MjModel.from_xml_path(str(PUSH_ASSETS_DIR / PUSH_OBJECTS[object_name].scene))
    return _bounds_for_mass(float(model.body_mass[model.body("object").id]))


def _bounds_for_mass(mass: float) -> dict[str, tuple[float, float]]:
    return {
        "mass": (0.5 * mass, 2.0 * mass),
        "friction": (0.25, 1.0),
        "com_x": (-0.02, 0.02),
        "com_y": (-0.02, 0.02),
        "com_z": (-0.02, 0.02),
    }


class _BudgetSpent(Exception):
    """Raised inside the objective to stop the optimiser at exactly ``tune_max_evals``."""


class PhysicsPredictor(MotionPredictor):
    """MuJoCo push scene with guessed (or tuned) object parameters as a motion predictor.

    Args:
        object_name: ``"polyflap"``, ``"cylinder"`` or ``"double_cylinder"``.
        tune: fit the parameters to the training pushes in :meth:`fit` (else only check them).
        tune_pushes: training pushes used by the tuner (drawn with ``seed`` if there are more).
        tune_max_evals: most objective evaluations; one evaluation rolls out all
            ``tune_pushes`` pushes.
        bounds: ``{name: (low, high)}`` search box per :data:`PARAM_NAMES` entry (missing names
            take :func:`default_bounds`); ``low == high`` fixes a parameter.
        seed: picks the tuning pushes.
        physics: starting parameters ``{"mass": kg, "friction": mu, "com": (3,) m}`` (missing
            keys: the scene's XML values). Used as is with ``tune=False``, as the tuner's start
            with ``tune=True``.
        start_velocity: ``"finite_difference"`` (the object's change from frame 0 to 1 over
            1/30 s) or ``"zero"`` (the object starts at rest). From *tracked* frames a finite
            difference turns a few mm of tracker jitter into a spurious start speed of
            0.07-0.3 m/s: with the true parameters on 10 pushes per object it raised the
            eq. (10) error against the true poses from 0.028 to 0.062 (polyflap), 0.089 to
            0.29 (cylinder) and 0.088 to 0.38 (double cylinder; these roll away). The finger
            always starts with its finite-difference velocity (its poses are exact).
        lag_compensation: lead the servo target by the servo's steady-state lag
            (``v kv / kp``, 0.2 mm at 4 cm/s) so the simulated finger, not its target, follows
            the given finger poses.
        progress: show a tqdm bar while tuning.
    """

    def __init__(
        self,
        object_name: str,
        tune: bool = False,
        tune_pushes: int = 6,
        tune_max_evals: int = 60,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        seed: int = 0,
        physics: Mapping[str, Any] | None = None,
        start_velocity: str = "finite_difference",
        lag_compensation: bool = True,
        progress: bool = False,
    ) -> None:
        if object_name not in PUSH_OBJECTS:
            raise InvalidArgumentError(
                f"unknown push object {object_name!r}; valid objects: {', '.join(PUSH_OBJECTS)}"
            )
        if not (isinstance(tune_pushes, int | np.integer) and tune_pushes >= 1):
            raise InvalidArgumentError(f"tune_pushes must be an int >= 1, got {tune_pushes!r}")
        if not (isinstance(tune_max_evals, int | np.integer) and tune_max_evals >= 2):
            raise InvalidArgumentError(
                f"tune_max_evals must be an int >= 2, got {tune_max_evals!r}"
            )
        if start_velocity not in START_VELOCITIES:
            raise InvalidArgumentError(
                f"start_velocity must be one of {START_VELOCITIES}, got {start_velocity!r}"
            )
        self.object_name = object_name
        self.tune = bool(tune)
        self.tune_pushes = int(tune_pushes)
        self.tune_max_evals = int(tune_max_evals)
        self.seed = int(seed)
        self.start_velocity = start_velocity
        self.lag_compensation = bool(lag_compensation)
        self.progress = bool(progress)
        self.name = "physics_tuned" if self.tune else "physics_default"

        # Noiseless tracker: info["object_pose"] is the simulated pose, and no noise is drawn.
        self._env = gym.make(PUSH_ENV_ID, object=object_name, tracker_noise_scale=0.0).unwrapped
        env = self._env
        model = env.model
        self.dt = float(env.dt)  # s per frame
        self.max_displacement = float(env.max_displacement)  # m per step at action 1
        # intvelocity servo: force = kp (act - q) - kv qdot, so at constant speed v the finger
        # trails its target by v kv / kp.
        self._lag_time = float(-model.actuator_biasprm[0, 2] / model.actuator_gainprm[0, 0])
        d = env.default_physics
        self.default_params = np.array([d["mass"], d["friction"], *np.asarray(d["com"], float)])
        self.bounds = self._validated_bounds(bounds)
        self.initial_params = self._params_from_physics(physics)
        self.params = self.initial_params.copy()  # (5,) used by rollouts
        self.tuning: TuningResult | None = None
        self.finger_error = 0.0  # m, largest replayed-vs-given finger distance since reset
        self._fitted = False
        self._started = False
        self._warned = False
        self._finger_prev = np.zeros(3)
        self._qpos0 = np.zeros(model.nq)
        self._qvel = np.zeros(model.nv)
        oq, fq = env._object_qpos, env._finger_qpos
        self._obj_qpos = slice(oq, oq + 7)
        self._finger_qpos = slice(fq, fq + 3)
        self._finger_qvel = slice(env._finger_qvel, env._finger_qvel + 3)

    # ------------------------------------------------------------------ parameters
    @property
    def physics(self) -> dict[str, Any]:
        """The parameters rollouts use: ``mass`` kg, ``friction``, ``com`` (3,) m offset."""
        return {
            "mass": float(self.params[0]),
            "friction": float(self.params[1]),
            "com": self.params[2:].copy(),
        }

    def _params_from_physics(self, physics: Mapping[str, Any] | None) -> np.ndarray:
        params = self.default_params.copy()
        if physics is None:
            return params
        if not isinstance(physics, Mapping):
            raise InvalidArgumentError("physics must be a dict with keys mass, friction, com")
        # The env validates keys and values (and raises InvalidArgumentError naming them).
        checked = self._env._validated_physics(dict(physics))
        if "mass" in checked:
            params[0] = checked["mass"]
        if "friction" in checked:
            params[1] = checked["friction"]
        if "com" in checked:
            params[2:] = checked["com"]
        return params

    def _validated_bounds(self, bounds: Mapping[str, tuple[float, float]] | None) -> np.ndarray:
        """``(5, 2)`` [low, high] per :data:`PARAM_NAMES`."""
        table = _bounds_for_mass(float(self.default_params[0]))
        if bounds is not None:
            unknown = set(bounds) - set(PARAM_NAMES)
            if unknown:
                raise InvalidArgumentError(
                    f"unknown bounds keys {sorted(unknown)}; valid keys: {list(PARAM_NAMES)}"
                )
            table.update(bounds)
        out = np.empty((len(PARAM_NAMES), 2))
        for i, name in enumerate(PARAM_NAMES):
            try:
                low, high = (float(v) for v in table[name])
            except (TypeError, ValueError) as exc:
                raise InvalidArgumentError(
                    f"bounds[{name!r}] must be a (low, high) pair, got {table[name]!r}"
                ) from exc
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise InvalidArgumentError(
                    f"bounds[{name!r}] = {table[name]!r} must be finite with low <= high"
                )
            out[i] = low, high
        if out[0, 0] <= 0 or out[1, 0] < 0:
            raise InvalidArgumentError("bounds on mass must be > 0 kg and on friction >= 0")
        if np.abs(out[2:]).max() > 0.05:
            raise InvalidArgumentError("bounds on com_x, com_y, com_z must be within +-0.05 m")
        return out

    # ------------------------------------------------------------------ MotionPredictor
    @property
    def is_fitted(self) -> bool:
        return self._fitted

    def fit(self, trajectories: TrajectoryDataset | Sequence[Trajectory]) -> PhysicsPredictor:
        """Check the pushes are of this object; with ``tune=True`` also fit the parameters.

        Tuning minimises the mean eq. (10) error between rollouts (started from the tracked
        frames 0-1, finger replayed) and the tracked poses of ``tune_pushes`` pushes, over the
        box ``bounds``, with scipy's bounded Nelder-Mead in coordinates scaled to [0, 1] (mass
        on a log scale). It starts from ``physics`` (clipped into the box) with a simplex
        spanning a quarter of the box per parameter, and stops after exactly
        ``tune_max_evals`` evaluations or when the simplex has shrunk; the best parameters are
        kept and every evaluation is in :attr:`tuning`.

        Why Nelder-Mead: contact makes the error rugged at small scales (a 0.1% friction change
        can flip a polyflap push), so no gradients, and an evaluation costs a few seconds, so
        the budget is tens of evaluations. Nelder-Mead moves after ``k + 1`` evaluations;
        Powell's Brent line searches take ~10 per direction and differential evolution
        ~10 k per generation. Measured on 6 polyflap pushes with hidden physics, 50
        evaluations, 2 data seeds: training error Nelder-Mead 0.080 / 0.076, COBYQA
        0.079 / 0.078, Powell 0.081 / 0.077, differential evolution 0.091 / 0.080, and no
        consistent winner on held-out pushes; Nelder-Mead is the simplest of the equals.

        Cost: one 331-frame rollout takes ~0.14 s for the polyflap (eight box contacts) and
        ~0.075 s for the cylinders on one core, so the defaults (6 pushes x 60 evaluations)
        take ~50-60 s and ~30 s per object. :attr:`tuning` records the time of each run.
        """
        trajs = as_trajectories(trajectories)
        others = sorted({t.object_name for t in trajs} - {self.object_name})
        if others:
            raise InvalidArgumentError(
                f"{type(self).__name__} is for {self.object_name!r} but the dataset holds "
                f"pushes of {others}; fit one predictor per object"
            )
        self.params = self.initial_params.copy()
        self.tuning = None
        if self.tune:
            self._tune(trajs)
        self._fitted = True
        return self

    def reset(self, object_start: np.ndarray, finger_start: np.ndarray) -> None:
        """Place the simulated object at ``object_start[1]`` moving as from ``object_start[0]``
        (linear velocity in the world frame, angular in the body frame, over 1/30 s) and the
        finger, with its servo target, at ``finger_start[1]``."""
        self._require_fitted()
        obj, fin = self._check_start(object_start, finger_start, history=False)
        fin = fin[:, 0]  # (2, 7): the push scene has one finger (n_links = 1)
        for quat in obj[:, :4]:
            _norm(quat)
        env = self._env
        env.reset(
            options={
                "object_pose": obj[1],
                "finger_position": fin[1, 4:],
                "goal": obj[1, 4:6],
                "physics": self.physics,
            }
        )
        model, data = env.model, env.data
        # The velocity MuJoCo's integrator would need to move qpos0 to qpos1 in dt: for the free
        # joint, world-frame linear and body-frame angular velocity.
        qpos0 = self._qpos0
        qpos0[:] = data.qpos
        qpos0[self._finger_qpos] = fin[0, 4:]
        if self.start_velocity == "finite_difference":
            qpos0[self._obj_qpos] = np.concatenate([obj[0, 4:], obj[0, :4] / _norm(obj[0, :4])])
        mujoco.mj_differentiatePos(model, self._qvel, self.dt, qpos0, data.qpos)
        data.qvel[:] = self._qvel
        if self.lag_compensation:
            data.act[:3] = fin[1, 4:] + self._lag_time * self._qvel[self._finger_qvel]
        mujoco.mj_forward(model, data)
        self._finger_prev = fin[1, 4:].copy()
        self.finger_error = 0.0
        self._warned = False
        self._started = True

    def predict(self, finger_next: np.ndarray) -> np.ndarray:
        """Step the simulation one frame with the servo target moved to ``finger_next``."""
        self._require_fitted()
        if not self._started:
            raise InvalidArgumentError("call reset(object_start, finger_start) before predict")
        finger = self._check_next(finger_next)[0]  # (7,): one finger
        env = self._env
        target = finger[4:]
        if self.lag_compensation:
            target = target + self._lag_time * (finger[4:] - self._finger_prev) / self.dt
        action = (target - env.data.act[:3]) / self.max_displacement
        _, _, _, _, info = env.step(np.clip(action, -1.0, 1.0))
        self._finger_prev = finger[4:].copy()
        error = float(np.linalg.norm(info["finger_pose"][4:] - finger[4:]))
        self.finger_error = max(self.finger_error, error)
        if error > FINGER_TOLERANCE and not self._warned:
            self._warned = True
            warnings.warn(
                f"simulated finger is {1000 * error:.1f} mm from the given finger pose (more "
                f"than {1000 * FINGER_TOLERANCE:.0f} mm): the finger motion exceeds "
                f"{self.max_displacement * 1000:.0f} mm per frame or the finger is blocked",
                RuntimeWarning,
                stacklevel=2,
            )
        return info["object_pose"]

    # ------------------------------------------------------------------ tuning
    def push_errors(
        self, trajectories: Sequence[Trajectory], reference: str = "tracked"
    ) -> np.ndarray:
        """Eq. (10) error ``(N,)`` of one rollout per push with the current parameters, each
        started from the tracked frames 0-1, against ``"tracked"`` or ``"true"`` object poses."""
        fitted, self._fitted = self._fitted, True  # also used while tuning, before fit ends
        try:
            return self.rollout_errors(trajectories, reference)
        finally:
            self._fitted = fitted

    def evaluate(self, trajectories: Sequence[Trajectory], reference: str = "tracked") -> float:
        """Mean of :meth:`push_errors`."""
        return float(np.mean(self.push_errors(trajectories, reference)))

    def _tune(self, trajs: list[Trajectory]) -> None:
        if len(trajs) > self.tune_pushes:
            pick = np.random.default_rng(self.seed).choice(len(trajs), self.tune_pushes, False)
            trajs = [trajs[i] for i in np.sort(pick)]
        # Search in u in [0, 1]^k over the free parameters; mass on a log scale (it acts as a
        # factor), the rest linearly.
        low, high = self.bounds.T
        free = np.flatnonzero(high > low)
        start = np.clip(self.initial_params, low, high)  # (5,)
        lo, hi, z0 = low.copy(), high.copy(), start.copy()
        lo[0], hi[0], z0[0] = np.log(low[0]), np.log(high[0]), np.log(start[0])
        span = hi - lo

        def to_params(u: np.ndarray) -> np.ndarray:
            z = z0.copy()
            z[free] = lo[free] + np.clip(u, 0.0, 1.0) * span[free]
            x = start.copy()  # fixed parameters exactly as given
            x[free] = z[free]
            x[0] = np.exp(z[0]) if 0 in free else start[0]
            return x

        u0 = (z0[free] - lo[free]) / span[free]
        params, errors = [], []
        bar = tqdm(total=self.tune_max_evals, desc=f"tune {self.name}", disable=not self.progress)

        def objective(u: np.ndarray) -> float:
            if len(errors) >= self.tune_max_evals:
                raise _BudgetSpent
            self.params = to_params(u)
            error = self.evaluate(trajs)
            params.append(self.params.copy())
            errors.append(error)
            bar.update()
            bar.set_postfix(best=f"{min(errors):.4f}")
            return error

        t0 = time.perf_counter()
        try:
            if len(free) == 0:
                objective(u0)
            else:
                k = len(free)
                step = np.where(u0 + 0.25 <= 1.0, 0.25, -0.25)  # a quarter of the box, inwards
                scipy.optimize.minimize(
                    objective,
                    u0,
                    method="Nelder-Mead",
                    bounds=[(0.0, 1.0)] * k,
                    options={
                        "initial_simplex": np.vstack([u0, u0 + np.diag(step)]),  # (k + 1, k)
                        "maxfev": self.tune_max_evals,
                        "xatol": 1e-3,
                        "fatol": 1e-5,
                    },
                )
        except _BudgetSpent:
            pass
        finally:
            bar.close()
        self.tuning = TuningResult(np.array(params), np.array(errors), time.perf_counter() - t0)
        self.params = self.tuning.params[self.tuning.best].copy()

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write object, settings, fitted parameters and tuning history (kind "physics", v1)."""
        self._require_fitted()
        config = {
            "object_name": self.object_name,
            "tune": self.tune,
            "tune_pushes": self.tune_pushes,
            "tune_max_evals": self.tune_max_evals,
            "bounds": dict(zip(PARAM_NAMES, self.bounds.tolist(), strict=True)),
            "seed": self.seed,
            "physics": {
                "mass": float(self.initial_params[0]),
                "friction": float(self.initial_params[1]),
                "com": self.initial_params[2:].tolist(),
            },
            "start_velocity": self.start_velocity,
            "lag_compensation": self.lag_compensation,
            "tune_seconds": None if self.tuning is None else self.tuning.seconds,
        }
        arrays = {"params": self.params}
        if self.tuning is not None:
            arrays["history_params"] = self.tuning.params
            arrays["history_error"] = self.tuning.error
        return save_checkpoint(path, CHECKPOINT_KIND, CHECKPOINT_VERSION, config, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> PhysicsPredictor:
        """Read a predictor written by :meth:`save`; raises CheckpointError if it is unusable."""
        config, arrays = load_checkpoint(path, CHECKPOINT_KIND, CHECKPOINT_VERSION)
        try:
            predictor = cls(
                config["object_name"],
                tune=config["tune"],
                tune_pushes=config["tune_pushes"],
                tune_max_evals=config["tune_max_evals"],
                bounds={k: tuple(v) for k, v in config["bounds"].items()},
                seed=config["seed"],
                physics=config["physics"],
                start_velocity=config["start_velocity"],
                lag_compensation=config["lag_compensation"],
            )
            params = np.asarray(arrays["params"], dtype=float)
            if params.shape != (len(PARAM_NAMES),) or not np.isfinite(params).all():
                raise ValueError(f"params has shape {params.shape} or is not finite")
            predictor._params_from_physics(
                {"mass": params[0], "friction": params[1], "com": params[2:]}
            )
            if "history_params" in arrays:
                history = np.asarray(arrays["history_params"], dtype=float)
                error = np.asarray(arrays["history_error"], dtype=float)
                if history.ndim != 2 or history.shape[1:] != params.shape:
                    raise ValueError(f"history_params has shape {history.shape}")
                if error.shape != history.shape[:1]:
                    raise ValueError(f"history_error has shape {error.shape}")
                predictor.tuning = TuningResult(history, error, float(config["tune_seconds"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f"checkpoint {path} has an invalid physics predictor config ({exc!r}); re-create "
                "it by fitting the physics predictor and calling save()"
            ) from exc
        predictor.params = params
        predictor._fitted = True
        return predictor

    def close(self) -> None:
        """Free the simulation."""
        self._env.close()


def _norm(q: np.ndarray) -> float:
    n = float(np.linalg.norm(q))
    if n < 1e-12:
        raise InvalidArgumentError("object_start has a zero quaternion; pass unit quaternions")
    return n
