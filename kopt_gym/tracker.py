"""Simulated monocular model-based visual tracker (the paper's 30 Hz object tracker, sec. V).

Error model
-----------
The tracked pose is the true pose plus three error processes::

    p_tracked = p_true + b_p(t) + j_p(t) + e_p(t)                      (world frame, m)
    q_tracked = q_true * exp((b_r(t) + j_r(t) + e_r(t)) / 2)           (object frame, rad)

- ``e``: white **jitter**, small. Its position part is anisotropic: ``depth_jitter_std`` along
  the camera's optical axis (``camera_position`` -> ``camera_target``), ``lateral_jitter_std``
  across it.
- ``b``: a slowly varying **bias**, most of the error. Gaussian, stationary, with standard
  deviations ``bias_depth_std`` along the optical axis, ``bias_position_std`` across it and
  ``bias_rotation_std`` per rotation axis, and correlation time ``bias_time_constant``. With
  ``bias_smoothness=2`` (default) it is a second-order low-pass of white noise (two cascaded
  first-order filters, double pole ``exp(-dt / tau)``), whose path is smooth: frame-to-frame it
  changes by ~``std dt / tau`` (0.1 mm at the defaults), as the error of a tracker whose fit
  drifts with appearance and pose. ``bias_smoothness=1`` is an Ornstein-Uhlenbeck process
  (rough: per-frame changes of ``std sqrt(2 dt / tau)``), the model of kopt-gym 0.1.
- ``j``: occasional **jumps** to a wrong local optimum, at ``jump_rate`` per second, each a kick
  of ``jump_position`` (m, per axis) and ``jump_rotation`` (rad, per axis) that then decays with
  ``jump_time_constant`` (the tracker re-converging).

Basis. This structure follows what evaluations of model-based monocular trackers report: the
error of a tracked rigid object is dominated by a slowly varying offset, not by frame-to-frame
noise (the "stability" scenario of Garon, Laurendeau and Lalonde, "A Framework for Evaluating
6-DOF Object Trackers", ECCV 2018, measures it on static objects); the translation error along
the line of sight is several times the lateral one (depth is recovered from the object's image
size; e.g. Choi and Christensen, "Robust 3D visual tracking using particle filtering on the
special Euclidean group", IJRR 2012, where z errors are the largest of the six components on real
sequences); and edge- and region-based trackers occasionally lock onto a wrong optimum and
recover (Tjaden et al., "A region-based Gauss-Newton approach to real-time monocular multiple
object tracking", TPAMI 2019, count such losses on the RBOT dataset). The paper's own tracker
(its ref. [17], an edge-based particle-filter tracker on one camera) is of this kind. We found no
published per-component numbers for that tracker, so the magnitudes of the presets are our
choice, in the range these works report for objects about a metre from the camera (a few mm of
bias, larger in depth, about a degree; sub-mm jitter); they are documented in :data:`PRESETS`.

With ``"default"``, tracked poses of an object on the table interpenetrate the table or the
finger in a large share of contact frames (measured in ``tests/test_push_env.py``): the paper's
Fig. 2 problem, which the kinematic optimiser fixes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import mujoco
import numpy as np
from scipy.signal import lfilter

from kopt_gym.errors import InvalidArgumentError

__all__ = ["TrackerNoise", "SimulatedTracker", "PRESETS", "resolve_tracker_noise"]


@dataclasses.dataclass(frozen=True)
class TrackerNoise:
    """Error levels of the simulated tracker (see the module docstring). Lengths in m, angles in
    rad, times in s. The defaults are the ``"default"`` preset."""

    lateral_jitter_std: float = 0.0003  # white position noise across the optical axis
    depth_jitter_std: float = 0.001  # white position noise along the optical axis
    rotation_jitter_std: float = 0.0026  # white rotation noise per axis (0.15 deg)
    bias_position_std: float = 0.0015  # slowly varying bias, across the optical axis
    bias_depth_std: float = 0.005  # slowly varying bias, along the optical axis
    bias_rotation_std: float = 0.026  # slowly varying rotation bias per axis (1.5 deg)
    bias_time_constant: float = 1.5  # correlation time of the bias
    bias_smoothness: int = 2  # 2: smooth second-order bias; 1: Ornstein-Uhlenbeck (rough)
    jump_rate: float = 0.1  # expected jumps per second
    jump_position: float = 0.008  # std of a jump's position kick per axis
    jump_rotation: float = 0.08  # std of a jump's rotation kick per axis (4.6 deg)
    jump_time_constant: float = 0.5  # decay time of a jump (re-convergence)
    camera_position: tuple[float, float, float] = (0.0, -0.9, 1.0)  # world frame
    camera_target: tuple[float, float, float] = (0.0, 0.0, 0.4)  # world frame, table centre

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            if field.name.startswith("camera_") or field.name == "bias_smoothness":
                continue
            value = getattr(self, field.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise InvalidArgumentError(
                    f"TrackerNoise.{field.name} must be a finite number >= 0, got {value!r}"
                )
        for name in ("bias_time_constant", "jump_time_constant"):
            if getattr(self, name) <= 0.0:
                raise InvalidArgumentError(f"TrackerNoise.{name} must be > 0 seconds")
        if self.bias_smoothness not in (1, 2):
            raise InvalidArgumentError(
                f"TrackerNoise.bias_smoothness must be 1 (Ornstein-Uhlenbeck) or 2 (smooth), got "
                f"{self.bias_smoothness!r}"
            )
        for name in ("camera_position", "camera_target"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.isfinite(value).all():
                raise InvalidArgumentError(f"TrackerNoise.{name} must be 3 finite numbers (m)")
        if np.allclose(self.camera_position, self.camera_target):
            raise InvalidArgumentError(
                "TrackerNoise.camera_position must differ from camera_target"
            )

    @classmethod
    def noiseless(cls) -> TrackerNoise:
        """A tracker that reports the true pose."""
        return PRESETS["none"]

    @classmethod
    def preset(cls, name: str) -> TrackerNoise:
        """One of :data:`PRESETS` by name: ``"none"``, ``"low"``, ``"default"``, ``"high"``,
        ``"legacy"``."""
        if name not in PRESETS:
            raise InvalidArgumentError(
                f"unknown tracker preset {name!r}; valid presets: {', '.join(PRESETS)}"
            )
        return PRESETS[name]

    def scaled(self, factor: float) -> TrackerNoise:
        """All error sizes multiplied by ``factor`` (times, jump rate and camera unchanged)."""
        keep = {
            "bias_time_constant",
            "jump_time_constant",
            "bias_smoothness",
            "camera_position",
            "camera_target",
            "jump_rate",
        }
        changes = {
            f.name: getattr(self, f.name) * factor
            for f in dataclasses.fields(self)
            if f.name not in keep
        }
        return dataclasses.replace(self, **changes)


def _preset(factor: float, **overrides: Any) -> TrackerNoise:
    return dataclasses.replace(TrackerNoise().scaled(factor), **overrides)


PRESETS: dict[str, TrackerNoise] = {
    # A perfect tracker.
    "none": _preset(0.0, jump_rate=0.0),
    # Half the default's error sizes, half as many jumps (a well-textured object, good light).
    "low": _preset(0.5, jump_rate=0.05),
    # Bias 1.5 mm lateral / 5 mm depth / 1.5 deg, tau 1.5 s (smooth); jitter 0.3 / 1 mm,
    # 0.15 deg; one jump per 10 s of 8 mm / 4.6 deg, recovering in 0.5 s.
    "default": TrackerNoise(),
    # Twice the default's sizes, twice as many jumps (clutter, occlusion by the finger).
    "high": _preset(2.0, jump_rate=0.2),
    # kopt-gym 0.1's tracker: large white jitter (1.5 mm lateral, 4 mm depth, 0.86 deg), rough
    # isotropic Ornstein-Uhlenbeck bias (3 mm, 1.1 deg, tau 1 s) and jumps decaying with it.
    "legacy": TrackerNoise(
        lateral_jitter_std=0.0015,
        depth_jitter_std=0.004,
        rotation_jitter_std=0.015,
        bias_position_std=0.003,
        bias_depth_std=0.003,
        bias_rotation_std=0.02,
        bias_time_constant=1.0,
        bias_smoothness=1,
        jump_rate=0.2,
        jump_position=0.01,
        jump_rotation=0.1,
        jump_time_constant=1.0,
    ),
}
"""Named tracker error levels; ``gymnasium.make("kopt_gym/Push-v0", tracker_noise="low")``."""


def resolve_tracker_noise(value: TrackerNoise | str | dict[str, Any] | None) -> TrackerNoise:
    """A :class:`TrackerNoise` from a preset name, a dict of fields, an instance or ``None``
    (the ``"default"`` preset)."""
    if value is None:
        return PRESETS["default"]
    if isinstance(value, TrackerNoise):
        return value
    if isinstance(value, str):
        return TrackerNoise.preset(value)
    if isinstance(value, dict):
        names = [f.name for f in dataclasses.fields(TrackerNoise)]
        unknown = set(value) - set(names)
        if unknown:
            raise InvalidArgumentError(
                f"unknown tracker_noise keys {sorted(unknown)}; valid keys: {names}"
            )
        return TrackerNoise(**value)
    raise InvalidArgumentError(
        f"tracker_noise must be a preset name ({', '.join(PRESETS)}), a TrackerNoise, a dict or "
        f"None, got {type(value).__name__}"
    )


class SimulatedTracker:
    """Turns true object poses into tracked poses, one frame at a time.

    Noise is drawn in blocks of ``block`` frames (each error process runs as one linear filter
    over the block, its state carried between blocks), so a frame costs a few array operations.

    Args:
        noise: error levels.
        dt: frame period in s (1/30 in the push env).
        block: frames of noise drawn at once.
    """

    def __init__(self, noise: TrackerNoise, dt: float, block: int = 512) -> None:
        if not dt > 0.0:
            raise InvalidArgumentError(f"tracker frame period dt must be > 0 s, got {dt!r}")
        self.noise = noise
        self.dt = float(dt)
        self.block = int(block)
        # Camera axes: errors (6,) [position (3) world, rotation vector (3) object frame] are
        # white unit normals mapped by a (6, 6) matrix (row vector @ map).
        axis = np.asarray(noise.camera_target, float) - np.asarray(noise.camera_position, float)
        axis /= np.linalg.norm(axis)
        along, across = np.outer(axis, axis), np.eye(3) - np.outer(axis, axis)

        def camera_map(lateral: float, depth: float, rotation: float) -> np.ndarray:
            out = np.zeros((6, 6))
            out[:3, :3] = lateral * across + depth * along
            out[3:, 3:] = rotation * np.eye(3)
            return out

        self._jitter_map = camera_map(
            noise.lateral_jitter_std, noise.depth_jitter_std, noise.rotation_jitter_std
        )
        self._bias_map = camera_map(
            noise.bias_position_std, noise.bias_depth_std, noise.bias_rotation_std
        )
        self._jump_scale = np.array([noise.jump_position] * 3 + [noise.jump_rotation] * 3)
        self._jump_prob = min(1.0, noise.jump_rate * self.dt)
        # Bias: unit-variance low-pass of white noise, (1 - a z^-1)^-order with gain g.
        a = math.exp(-self.dt / noise.bias_time_constant)
        if noise.bias_smoothness == 1:
            self._bias_den = np.array([1.0, -a])
            gain = math.sqrt(1.0 - a * a)
        else:  # impulse response g (k + 1) a^k, variance g^2 (1 + a^2) / (1 - a^2)^3
            self._bias_den = np.array([1.0, -2.0 * a, a * a])
            gain = math.sqrt((1.0 - a * a) ** 3 / (1.0 + a * a))
        self._bias_num = np.array([gain])
        self._jump_decay = math.exp(-self.dt / noise.jump_time_constant)
        # Burn-in frames that bring the bias filter from rest to its stationary distribution.
        self._burn_in = int(math.ceil(8.0 * noise.bias_time_constant / self.dt))
        self._rng = np.random.default_rng(0)
        self._bias_state = np.zeros((len(self._bias_den) - 1, 6))
        self._jump_last = np.zeros(6)
        self._frame = self.block
        self._errors = np.zeros((self.block, 6))
        self._quat = np.zeros(4)

    def reset(self, rng: np.random.Generator) -> None:
        """Start a new track: the bias starts in its stationary distribution, no jump active."""
        self._rng = rng
        self._bias_state = np.zeros((len(self._bias_den) - 1, 6))
        self._jump_last = np.zeros(6)
        self._filter_bias(rng.standard_normal((self._burn_in, 6)))
        self._frame = self.block  # draw a fresh block at the next frame

    def _filter_bias(self, white: np.ndarray) -> np.ndarray:
        """Unit-variance bias ``(n, 6)`` from white noise, filter state carried over."""
        out, self._bias_state = lfilter(
            self._bias_num, self._bias_den, white, axis=0, zi=self._bias_state
        )
        return out

    def _draw_block(self) -> None:
        """Errors ``(block, 6)`` [position (3) world m, rotation vector (3) object frame rad]."""
        rng, n = self._rng, self.block
        bias = self._filter_bias(rng.standard_normal((n, 6))) @ self._bias_map
        jumps = rng.random(n) < self._jump_prob
        kicks = jumps[:, None] * rng.standard_normal((n, 6)) * self._jump_scale
        # jump_t = decay * jump_{t-1} + kick_t: a step that then decays.
        jump = lfilter([1.0], [1.0, -self._jump_decay], kicks, axis=0,
                       zi=self._jump_decay * self._jump_last[None, :])[0]  # fmt: skip
        self._jump_last = jump[-1].copy()
        self._errors = bias + jump + rng.standard_normal((n, 6)) @ self._jitter_map
        self._frame = 0

    def observe(self, true_pose: np.ndarray) -> np.ndarray:
        """Tracked pose ``(7,) [qw qx qy qz x y z]`` for the true pose of this frame."""
        if self._frame >= self.block:
            self._draw_block()
        error = self._errors[self._frame]
        self._frame += 1
        tracked = np.empty(7)
        tracked[4:] = true_pose[4:] + error[:3]
        self._quat[:] = true_pose[:4]
        # q <- q * exp(rotvec / 2): a rotation error expressed in the object frame.
        mujoco.mju_quatIntegrate(self._quat, error[3:], 1.0)
        tracked[:4] = self._quat
        return tracked
