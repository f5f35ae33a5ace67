"""The hand report's data-collection policy: "alter the joint angles randomly within a bound of
1 radian" around a posture that holds the object."""

from __future__ import annotations

import dataclasses

import numpy as np

from kopt_gym.errors import InvalidArgumentError

__all__ = ["RandomHandPolicy"]


@dataclasses.dataclass
class RandomHandPolicy:
    """Smooth random joint motion around the holding posture of ``kopt_gym/ShadowHandTrack-v0``.

    Every ``hold_steps`` steps the policy draws, per actuator, a target joint angle uniform in
    ``holding_posture +- bound * scale`` (rad, clipped to the actuator's range) and moves the
    actuator targets towards it by at most ``speed * max_target_change`` rad per step. The
    wrist's two joints tip the whole palm, so their share ``wrist_scale`` of the bound is
    smaller; the fingers and thumb use the full ``bound``. The policy integrates its own targets
    exactly as the env does (clipped sums of actions), starting from ``info["actuator_targets"]``
    at :meth:`reset`, so it needs no object pose.

    Args:
        holding_posture: (20,) actuator targets the motion is centred on (rad).
        ctrl_low, ctrl_high: (20,) actuator ranges (rad).
        max_target_change: the env's target change per step at action 1 (rad).
        bound: half-width of the random targets around the posture (rad).
        hold_steps: steps between new random targets.
        speed: fraction of the env's maximal target change used per step, in (0, 1].
        wrist_scale: the wrist joints' fraction of ``bound``.
    """

    holding_posture: np.ndarray
    ctrl_low: np.ndarray
    ctrl_high: np.ndarray
    max_target_change: float
    bound: float = 1.0
    hold_steps: int = 20
    speed: float = 0.5
    wrist_scale: float = 0.1
    rng: np.random.Generator = dataclasses.field(default_factory=np.random.default_rng)

    def __post_init__(self) -> None:
        self.holding_posture = np.asarray(self.holding_posture, dtype=float)
        self.ctrl_low = np.asarray(self.ctrl_low, dtype=float)
        self.ctrl_high = np.asarray(self.ctrl_high, dtype=float)
        if not self.holding_posture.shape == self.ctrl_low.shape == self.ctrl_high.shape:
            raise InvalidArgumentError("holding_posture, ctrl_low and ctrl_high must match")
        if not self.bound >= 0:
            raise InvalidArgumentError(f"bound must be >= 0 rad, got {self.bound}")
        if not (int(self.hold_steps) == self.hold_steps and self.hold_steps >= 1):
            raise InvalidArgumentError(f"hold_steps must be an int >= 1, got {self.hold_steps}")
        if not 0 < self.speed <= 1:
            raise InvalidArgumentError(f"speed must be in (0, 1], got {self.speed}")
        if not 0 <= self.wrist_scale <= 1:
            raise InvalidArgumentError(f"wrist_scale must be in [0, 1], got {self.wrist_scale}")
        self._scale = np.full(self.holding_posture.shape, self.bound)
        self._scale[:2] *= self.wrist_scale  # actuators 0, 1: WRJ1, WRJ0
        self._targets = self.holding_posture.copy()  # (20,) the env's actuator targets
        self._goal = self.holding_posture.copy()  # (20,) the current random target
        self._step = 0

    @classmethod
    def for_env(cls, env, seed: int | None = None, **kwargs) -> RandomHandPolicy:
        """A policy matched to a (possibly wrapped) ``ShadowHandTrackEnv``."""
        base = env.unwrapped
        return cls(
            base.holding_posture, base.ctrl_low, base.ctrl_high, base.max_target_change,
            rng=np.random.default_rng(seed), **kwargs,
        )  # fmt: skip

    def reset(self, observation: dict[str, np.ndarray], info: dict) -> None:
        """Start an episode from the env's reset ``info`` (its ``actuator_targets``)."""
        self._targets = np.array(info["actuator_targets"], dtype=float)
        self._step = 0

    def __call__(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The action (20,) for this step."""
        if self._step % self.hold_steps == 0:
            goal = self.holding_posture + self.rng.uniform(-1.0, 1.0, self._scale.shape) * (
                self._scale
            )
            self._goal = np.clip(goal, self.ctrl_low, self.ctrl_high)
        self._step += 1
        action = np.clip((self._goal - self._targets) / self.max_target_change, -1, 1)
        action = (action * self.speed).astype(np.float32)
        self._targets = np.clip(
            # float64 sums, as the env adds the float32 action to its float64 ctrl
            self._targets + action.astype(float) * self.max_target_change,
            self.ctrl_low,
            self.ctrl_high,
        )
        return action
