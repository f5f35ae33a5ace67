"""The paper's data-collection policy: "random pushing movements towards the object"."""

from __future__ import annotations

import dataclasses

import numpy as np

from kopt_gym.errors import InvalidArgumentError

__all__ = ["RandomPushPolicy"]


@dataclasses.dataclass
class RandomPushPolicy:
    """Straight, constant-speed finger push towards the object with a random contact offset.

    The approach direction comes from where the env starts the finger (uniform around the
    object); at :meth:`reset` the policy draws a lateral contact offset (perpendicular to the
    push, in the horizontal plane) and a speed, then aims the finger at the object's initial
    tracked centre plus that offset and keeps going for the whole episode (11 s).

    Args:
        max_displacement: the env's finger displacement per step at action 1 (m).
        dt: the env's step (s).
        speed_range: finger speed (m/s), uniform.
        offset_range: lateral contact offset from the object's centre (m), uniform in +-.
    """

    max_displacement: float
    dt: float
    speed_range: tuple[float, float] = (0.02, 0.04)
    offset_range: float = 0.03
    rng: np.random.Generator = dataclasses.field(default_factory=np.random.default_rng)

    def __post_init__(self) -> None:
        low, high = self.speed_range
        if not 0 < low <= high <= self.max_displacement / self.dt:
            raise InvalidArgumentError(
                f"speed_range must satisfy 0 < low <= high <= max_displacement / dt = "
                f"{self.max_displacement / self.dt:.3f} m/s, got {self.speed_range}"
            )
        if self.offset_range < 0:
            raise InvalidArgumentError("offset_range must be >= 0 m")
        self._action = np.zeros(3, dtype=np.float32)

    @classmethod
    def for_env(cls, env, seed: int | None = None, **kwargs) -> RandomPushPolicy:
        """A policy matched to a (possibly wrapped) push env."""
        base = env.unwrapped
        return cls(base.max_displacement, base.dt, rng=np.random.default_rng(seed), **kwargs)

    def reset(self, observation: dict[str, np.ndarray]) -> None:
        """Plan the push from the first observation of an episode."""
        obs = observation["observation"]
        finger = obs[4:7]
        target = obs[11:14].copy()  # tracked object position
        direction = target[:2] - finger[:2]
        direction /= max(np.linalg.norm(direction), 1e-9)
        lateral = np.array([-direction[1], direction[0]])
        target[:2] += self.rng.uniform(-self.offset_range, self.offset_range) * lateral
        heading = target[:2] - finger[:2]
        heading /= max(np.linalg.norm(heading), 1e-9)
        self.speed = float(self.rng.uniform(*self.speed_range))
        self._action[:2] = heading * self.speed * self.dt / self.max_displacement
        self._action[2] = 0.0

    def __call__(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The action (3,) for this step: the same straight-line displacement every step."""
        return self._action.copy()
