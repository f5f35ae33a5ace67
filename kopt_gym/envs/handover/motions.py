"""How the simulated person moves the object: 6-DoF paths sampled on a time grid.

Every motion returns the object's world pose ``(T, 7) [qw qx qy qz x y z]`` at times
``t_k = k dt``; the person's hand (which holds the object at its bottom) follows at a fixed
offset. Paths are smooth: positions and orientations are C2 in time (minimum-jerk segments, or
constant speed along a curve with raised-cosine speed ramps), so speed and acceleration are
bounded. All randomness comes from the generator passed in (same seed, same path).

Motions (the names the env accepts):

- ``random``: minimum-jerk segments (Flash and Hogan's model of human reaching) between random
  poses in the workspace box, with random pauses; peak speed <= ``speed`` and peak angular speed
  <= ``angular_speed``.
- ``track_translate``: the paper's semi-controlled translation track (Fig. 9): 30 cm along a
  straight line across the robot's front (world y), forward and back, minimum-jerk legs with
  peak speed ``speed`` and a pause at each end.
- ``track_rotate``: the paper's rotation track: the object turns about the vertical line through
  its centre, +-``rotate_amplitude`` rad, peak angular speed ``angular_speed``.
- ``linear``, ``sinusoid``, ``circular``: the object motions of Akinola et al.'s dynamic
  grasping benchmark, at constant path speed ``speed`` in a horizontal plane: back and forth on
  a 40 cm line; back and forth along a sine (amplitude 5 cm, wavelength 20 cm) over 40 cm; a
  circle of radius 12 cm about the start point. Speed ramps (raised cosine, ``ramp_time``) at
  the start and at every reversal keep the acceleration bounded.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from kopt_gym.errors import InvalidArgumentError

__all__ = ["MOTIONS", "MotionParams", "object_path", "min_jerk"]

MOTIONS = ("random", "track_translate", "track_rotate", "linear", "sinusoid", "circular")


@dataclasses.dataclass(frozen=True)
class MotionParams:
    """Settings of the person's motions. Lengths in m (world frame), angles in rad, times in s.

    The workspace box bounds the object's centre; the default is in front of the robot base
    (the base is at the world origin on a table whose top is at z = 0.75 m).
    """

    speed: float = 0.05  # m/s: peak (random, tracks) or constant path speed (linear, ...)
    angular_speed: float = 0.5  # rad/s: peak angular speed (random, track_rotate)
    workspace_low: tuple[float, float, float] = (0.45, -0.2, 0.95)
    workspace_high: tuple[float, float, float] = (0.62, 0.2, 1.10)
    max_tilt: float = math.radians(20.0)  # random: tilt of the object's axis from vertical
    max_yaw: float = math.radians(45.0)  # random: yaw about the vertical
    max_pause: float = 1.0  # random: longest pause between segments
    min_segment_time: float = 1.0  # random: shortest segment
    track_length: float = 0.30  # track_translate (the paper's 30 cm)
    track_pause: float = 1.0  # pause at the ends of a track leg
    rotate_amplitude: float = math.radians(90.0)  # track_rotate
    start_jitter: float = 0.02  # tracks and Akinola motions: start position noise (uniform, m)
    yaw_jitter: float = math.radians(20.0)  # tracks and Akinola motions: start yaw noise
    line_length: float = 0.40  # linear, sinusoid
    sine_amplitude: float = 0.05
    sine_wavelength: float = 0.20
    circle_radius: float = 0.12
    ramp_time: float = 1.0  # linear, sinusoid, circular: speed ramp duration

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name.startswith("workspace_"):
                array = np.asarray(value, dtype=float)
                if array.shape != (3,) or not np.isfinite(array).all():
                    raise InvalidArgumentError(f"MotionParams.{field.name} must be 3 numbers (m)")
                continue
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise InvalidArgumentError(
                    f"MotionParams.{field.name} must be a finite number >= 0, got {value!r}"
                )
        if not np.all(np.asarray(self.workspace_low) < np.asarray(self.workspace_high)):
            raise InvalidArgumentError("MotionParams.workspace_low must be below workspace_high")
        for name in ("speed", "angular_speed", "min_segment_time", "ramp_time", "track_length"):
            if getattr(self, name) <= 0:
                raise InvalidArgumentError(f"MotionParams.{name} must be > 0")


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling ``10 tau^3 - 15 tau^4 + 6 tau^5`` on ``tau`` clipped to [0, 1].
    Peak rate 1.875 at tau = 0.5; peak second derivative 5.774."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def object_path(
    motion: str, params: MotionParams, duration: float, dt: float, rng: np.random.Generator
) -> np.ndarray:
    """The object's world poses ``(T, 7)`` at ``t_k = k dt``, ``T = floor(duration / dt) + 1``."""
    if motion not in MOTIONS:
        raise InvalidArgumentError(
            f"unknown motion {motion!r}; valid motions: {', '.join(MOTIONS)}"
        )
    if not (duration > 0 and dt > 0):
        raise InvalidArgumentError("duration and dt must be > 0 s")
    t = np.arange(int(math.floor(duration / dt + 1e-9)) + 1) * dt
    centre = (np.asarray(params.workspace_low) + np.asarray(params.workspace_high)) / 2
    if motion == "random":
        return _random(params, t, rng)
    start = centre + rng.uniform(-params.start_jitter, params.start_jitter, 3)
    yaw = rng.uniform(-params.yaw_jitter, params.yaw_jitter)
    if motion == "track_translate":
        start[1] = centre[1] - params.track_length / 2  # the line spans the workspace centre
        offset = _track_offsets(t, params.track_length, params.speed, params.track_pause)
        positions = start + offset[:, None] * np.array([0.0, 1.0, 0.0])
        return _poses(np.full(len(t), yaw), positions)
    if motion == "track_rotate":
        amplitude = params.rotate_amplitude
        # legs 0 -> +A -> -A -> +A ...: the first leg is half as long as the others.
        angle = _rotation_track(t, amplitude, params.angular_speed, params.track_pause)
        return _poses(yaw + angle, np.broadcast_to(start, (len(t), 3)))
    curve, closed = _akinola_curve(motion, params)
    s = _arc_length_schedule(t, _length(curve), params.speed, params.ramp_time, closed)
    positions = start + _point_at(curve, s)
    return _poses(np.full(len(t), yaw), positions)


# ---------------------------------------------------------------------------------- random


def _random_pose(params: MotionParams, rng) -> tuple[np.ndarray, Rotation]:
    position = rng.uniform(params.workspace_low, params.workspace_high)
    tilt_axis = rng.uniform(-np.pi, np.pi)
    tilt = params.max_tilt * math.sqrt(rng.uniform())  # uniform over the tilt disc
    yaw = rng.uniform(-params.max_yaw, params.max_yaw)
    tilt_vec = tilt * np.array([math.cos(tilt_axis), math.sin(tilt_axis), 0.0])
    rotation = Rotation.from_rotvec(tilt_vec) * Rotation.from_rotvec([0.0, 0.0, yaw])
    return position, rotation


def _random(params: MotionParams, t: np.ndarray, rng) -> np.ndarray:
    """Minimum-jerk segments between random poses, with random pauses (rest at every waypoint)."""
    positions, rotations, times = [], [], [0.0]
    p, r = _random_pose(params, rng)
    positions.append(p)
    rotations.append(r)
    while times[-1] < t[-1]:
        if rng.uniform() < 0.5:  # pause: a segment that stays put
            positions.append(p)
            rotations.append(r)
            times.append(times[-1] + rng.uniform(0.0, params.max_pause))
            continue
        q, s = _random_pose(params, rng)
        distance = float(np.linalg.norm(q - p))
        angle = float((r.inv() * s).magnitude())
        # min-jerk peak rate is 1.875 x the mean rate: these durations bound the peak speeds.
        shortest = max(
            1.875 * distance / params.speed,
            1.875 * angle / params.angular_speed,
            params.min_segment_time,
        )
        times.append(times[-1] + shortest * rng.uniform(1.0, 1.5))
        positions.append(q)
        rotations.append(s)
        p, r = q, s
    times = np.asarray(times)
    positions = np.asarray(positions)
    quats = np.stack([rot.as_quat(scalar_first=True) for rot in rotations])
    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)  # (T,)
    span = times[seg + 1] - times[seg]
    tau = np.where(span > 0, (t - times[seg]) / np.where(span > 0, span, 1.0), 1.0)
    s = min_jerk(tau)[:, None]
    pos = positions[seg] + s * (positions[seg + 1] - positions[seg])
    # slerp with min-jerk timing: R_a exp(s log(R_a^-1 R_b))
    r_a = Rotation.from_quat(quats[seg], scalar_first=True)
    r_b = Rotation.from_quat(quats[seg + 1], scalar_first=True)
    rot = r_a * Rotation.from_rotvec(s * (r_a.inv() * r_b).as_rotvec())
    return np.concatenate([rot.as_quat(scalar_first=True), pos], axis=1)


# ----------------------------------------------------------------------------------- tracks


def _legs(t: np.ndarray, targets: np.ndarray, leg_times: np.ndarray, pause: float) -> np.ndarray:
    """A scalar moved through ``targets`` (starting at 0) by minimum-jerk legs of the given
    durations, resting ``pause`` s after each leg; evaluated at ``t``."""
    starts = np.concatenate([[0.0], targets[:-1]])
    begin = np.concatenate([[0.0], np.cumsum(leg_times + pause)[:-1]])
    leg = np.clip(np.searchsorted(begin, t, side="right") - 1, 0, len(targets) - 1)
    tau = (t - begin[leg]) / leg_times[leg]
    return starts[leg] + min_jerk(tau) * (targets[leg] - starts[leg])


def _track_offsets(t: np.ndarray, length: float, speed: float, pause: float) -> np.ndarray:
    leg_time = 1.875 * length / speed  # min-jerk peak speed = speed
    n = int(t[-1] / (leg_time + pause)) + 2
    targets = np.where(np.arange(n) % 2 == 0, length, 0.0)
    return _legs(t, targets, np.full(n, leg_time), pause)


def _rotation_track(t: np.ndarray, amplitude: float, rate: float, pause: float) -> np.ndarray:
    full = 1.875 * 2 * amplitude / rate
    n = int(t[-1] / (full / 2 + pause)) + 2
    targets = np.where(np.arange(n) % 2 == 0, amplitude, -amplitude)
    leg_times = np.full(n, full)
    leg_times[0] = full / 2
    return _legs(t, targets, leg_times, pause)


# -------------------------------------------------------------------------- Akinola et al.


def _akinola_curve(motion: str, params: MotionParams) -> tuple[np.ndarray, bool]:
    """Dense polyline ``(M, 3)`` of the curve relative to the start point; closed or not."""
    if motion == "circular":
        phi = np.linspace(0.0, 2 * np.pi, 2001)
        r = params.circle_radius  # a circle about the start point, entered at its -y end
        return np.stack([r * np.sin(phi), -r * np.cos(phi), 0 * phi], axis=1), True
    y = np.linspace(-params.line_length / 2, params.line_length / 2, 2001)
    x = np.zeros_like(y)
    if motion == "sinusoid":
        x = params.sine_amplitude * np.sin(2 * np.pi * (y - y[0]) / params.sine_wavelength)
    return np.stack([x, y, np.zeros_like(y)], axis=1), False


def _length(curve: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])


def _point_at(curve: np.ndarray, s: np.ndarray) -> np.ndarray:
    arc = _length(curve)
    return np.stack([np.interp(s, arc, curve[:, i]) for i in range(3)], axis=1)


def _ramped_distance(t: np.ndarray, speed: float, ramp: float) -> np.ndarray:
    """Distance covered from rest when the speed rises as a raised cosine over ``ramp`` s to
    ``speed`` and then stays: ``v(t) = speed (1 - cos(pi t / ramp)) / 2`` for ``t < ramp``."""
    t = np.maximum(t, 0.0)
    in_ramp = speed / 2 * (t - ramp / np.pi * np.sin(np.pi * np.minimum(t, ramp) / ramp))
    return np.where(t < ramp, in_ramp, speed * ramp / 2 + speed * (t - ramp))


def _arc_length_schedule(t, arc: np.ndarray, speed: float, ramp: float, closed: bool):
    """Arc length along the curve at times ``t``: constant speed after a start ramp; an open
    curve is run back and forth, slowing to rest and ramping up again at each end."""
    length = arc[-1]
    if closed:
        return np.mod(_ramped_distance(t, speed, ramp), length)
    ramp = min(ramp, length / speed)  # a leg must fit its two ramps
    leg_time = length / speed + ramp  # ramp up + cruise + ramp down covers the length
    leg = np.floor(t / leg_time)
    local = t - leg * leg_time
    up = _ramped_distance(local, speed, ramp)
    down = length - _ramped_distance(leg_time - local, speed, ramp)
    s = np.where(local <= leg_time / 2, up, down)
    return np.where(leg % 2 == 0, s, length - s)


def _poses(yaw: np.ndarray, positions: np.ndarray) -> np.ndarray:
    half = np.asarray(yaw) / 2
    quat = np.stack([np.cos(half), 0 * half, 0 * half, np.sin(half)], axis=1)
    return np.concatenate([quat, positions], axis=1)
