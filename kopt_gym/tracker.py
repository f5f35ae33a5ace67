"""Simulated monocular model-based visual tracker (the paper's 30 Hz object tracker, sec. V).

A single-camera model-based tracker is least accurate along the camera's line of sight, drifts
slowly, and now and then jumps to a wrong local optimum before it recovers. The tracked pose is

    p_tracked = p_true + b_p(t) + e_p(t)             (world frame, m)
    q_tracked = q_true * exp((b_r(t) + e_r(t)) / 2)  (rotation error in the object frame, rad)

with white jitter ``e`` (position jitter larger along the camera's optical axis, from
``camera_position`` to ``camera_target``: depth is what a monocular tracker estimates worst),
a slowly varying bias ``b`` (Ornstein-Uhlenbeck process with time constant ``bias_time_constant``
and stationary standard deviation ``bias_*_std``) and jumps: at each frame with probability
``jump_rate * dt`` the bias receives an extra kick of the ``jump_*`` size, which then decays
with the bias time constant (the tracker re-converging).

The defaults give errors of a few millimetres and about a degree: with them, tracked poses of an
object resting on the table interpenetrate the table (or the finger) in a large share of frames,
which is the paper's Fig. 2 problem the kinematic optimiser fixes.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
from scipy.signal import lfilter

from kopt_gym.errors import InvalidArgumentError

__all__ = ["TrackerNoise", "SimulatedTracker"]


@dataclasses.dataclass(frozen=True)
class TrackerNoise:
    """Error levels of the simulated tracker. Lengths in m, angles in rad, times in s."""

    lateral_jitter_std: float = 0.0015  # white position noise across the optical axis
    depth_jitter_std: float = 0.004  # white position noise along the optical axis
    rotation_jitter_std: float = 0.015  # white rotation noise per axis (0.86 deg)
    bias_position_std: float = 0.003  # stationary std of the slowly varying position bias
    bias_rotation_std: float = 0.02  # stationary std of the rotation bias per axis (1.1 deg)
    bias_time_constant: float = 1.0  # correlation time of the bias
    jump_rate: float = 0.2  # expected jumps per second
    jump_position: float = 0.01  # std of a jump's position kick
    jump_rotation: float = 0.1  # std of a jump's rotation kick per axis (5.7 deg)
    camera_position: tuple[float, float, float] = (0.0, -0.9, 1.0)  # world frame
    camera_target: tuple[float, float, float] = (0.0, 0.0, 0.4)  # world frame, table centre

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            if field.name.startswith("camera_"):
                continue
            value = getattr(self, field.name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidArgumentError(
                    f"TrackerNoise.{field.name} must be a finite number >= 0, got {value!r}"
                )
        if self.bias_time_constant <= 0.0:
            raise InvalidArgumentError("TrackerNoise.bias_time_constant must be > 0 seconds")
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
        zero = {f.name: 0.0 for f in dataclasses.fields(cls) if not f.name.startswith("camera_")}
        zero["bias_time_constant"] = 1.0
        return cls(**zero)

    def scaled(self, factor: float) -> TrackerNoise:
        """All noise levels multiplied by ``factor`` (time constant and camera unchanged)."""
        keep = {"bias_time_constant", "camera_position", "camera_target", "jump_rate"}
        changes = {
            f.name: getattr(self, f.name) * factor
            for f in dataclasses.fields(self)
            if f.name not in keep
        }
        return dataclasses.replace(self, **changes)


class SimulatedTracker:
    """Turns true object poses into tracked poses, one frame at a time.

    Noise is drawn in blocks of ``block`` frames (the bias recursion runs as one linear filter
    over the block), so a frame costs a few array operations.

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
        self._decay = math.exp(-self.dt / noise.bias_time_constant)
        # OU innovation std so that the stationary std equals bias_*_std.
        innovation = math.sqrt(1.0 - self._decay**2)
        self._bias_scale = np.array([noise.bias_position_std] * 3 + [noise.bias_rotation_std] * 3)
        self._innovation_scale = innovation * self._bias_scale
        self._jump_scale = np.array([noise.jump_position] * 3 + [noise.jump_rotation] * 3)
        self._jump_prob = min(1.0, noise.jump_rate * self.dt)
        # White position jitter: std lateral across the optical axis, depth along it.
        axis = np.asarray(noise.camera_target, float) - np.asarray(noise.camera_position, float)
        axis /= np.linalg.norm(axis)
        across = np.eye(3) - np.outer(axis, axis)
        self._jitter_map = np.zeros((6, 6))  # row vector (6,) @ map -> (6,) error
        self._jitter_map[:3, :3] = (
            noise.lateral_jitter_std * across + noise.depth_jitter_std * np.outer(axis, axis)
        )
        self._jitter_map[3:, 3:] = noise.rotation_jitter_std * np.eye(3)
        self._rng = np.random.default_rng(0)
        self._bias_last = np.zeros(6)
        self._frame = self.block
        self._errors = np.zeros((self.block, 6))
        self._quat = np.zeros(4)

    def reset(self, rng: np.random.Generator) -> None:
        """Start a new track: draw the bias from its stationary distribution."""
        self._rng = rng
        self._bias_last = rng.standard_normal(6) * self._bias_scale
        self._frame = self.block  # draw a fresh block at the next frame

    def _draw_block(self) -> None:
        """Errors (block, 6) [position (3) world m, rotation vector (3) object frame rad]."""
        rng, n = self._rng, self.block
        kicks = rng.standard_normal((n, 6)) * self._innovation_scale
        jumps = rng.random(n) < self._jump_prob
        kicks += jumps[:, None] * rng.standard_normal((n, 6)) * self._jump_scale
        # bias_t = decay * bias_{t-1} + kick_t, for the whole block at once.
        bias = lfilter([1.0], [1.0, -self._decay], kicks, axis=0,
                       zi=self._decay * self._bias_last[None, :])[0]  # fmt: skip
        self._bias_last = bias[-1].copy()
        self._errors = bias + rng.standard_normal((n, 6)) @ self._jitter_map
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
