"""A scripted push to a goal: the paper's straight push, aimed so that it carries the object to
the goal (the scripted reference for the RL goal tasks, ``scripts/bench_rl.py``)."""

from __future__ import annotations

import dataclasses

import numpy as np

from kopt_gym.errors import InvalidArgumentError

__all__ = ["GoalPushPolicy"]


@dataclasses.dataclass
class GoalPushPolicy:
    """Go behind the object as seen from the goal, then push straight through it to the goal.

    At :meth:`reset` the policy plans from the first observation (tracked object position,
    finger position, goal; the object is not watched afterwards, as in
    :class:`baselines.RandomPushPolicy`): a pre-push point ``standoff`` m behind the object's
    centre on the line goal -> object, shifted sideways by a random contact offset, reached
    around the object along a circle of radius ``standoff`` (so the finger does not knock it on
    the way) at full speed; then a straight push at a random speed until the finger is
    ``contact_distance`` short of the goal (where it would be if the object's centre sat on the
    goal with the finger touching it). The finger keeps its start height. It
    does not react to the object turning or sliding off the finger: a scripted open-loop push,
    the reference a learned closed-loop policy should beat.

    Args:
        max_displacement: the env's finger displacement per step at action 1 (m).
        dt: the env's step (s).
        standoff: distance of the pre-push point from the object's centre (m); more than the
            object's reach plus the finger's radius.
        speed_range: pushing speed (m/s), uniform; at most ``max_displacement / dt``.
        offset_range: lateral contact offset from the push line through the centre (m),
            uniform in +-.
        contact_distance: distance of the finger's centre from the object's centre when they
            touch (m); the polyflap's half-width plus the finger radius by default.
        waypoint_tolerance: distance (m) at which a waypoint counts as reached.
    """

    max_displacement: float
    dt: float
    standoff: float = 0.095
    speed_range: tuple[float, float] = (0.1, 0.2)
    offset_range: float = 0.01
    contact_distance: float = 0.06
    waypoint_tolerance: float = 0.004
    rng: np.random.Generator = dataclasses.field(default_factory=np.random.default_rng)

    def __post_init__(self) -> None:
        top = self.max_displacement / self.dt
        low, high = self.speed_range
        if not 0 < low <= high <= top:
            raise InvalidArgumentError(
                f"speed_range must satisfy 0 < low <= high <= max_displacement / dt = "
                f"{top:.3f} m/s, got {self.speed_range}"
            )
        if not self.standoff > 0:
            raise InvalidArgumentError(f"standoff must be > 0 m, got {self.standoff!r}")
        if self.offset_range < 0 or self.waypoint_tolerance <= 0:
            raise InvalidArgumentError("offset_range must be >= 0 m, waypoint_tolerance > 0 m")
        self._waypoints: list[tuple[np.ndarray, float]] = []

    @classmethod
    def for_env(cls, env, seed: int | None = None, **kwargs) -> GoalPushPolicy:
        """A policy matched to a (possibly wrapped) push env."""
        base = env.unwrapped
        return cls(base.max_displacement, base.dt, rng=np.random.default_rng(seed), **kwargs)

    def reset(self, observation: dict[str, np.ndarray]) -> None:
        """Plan the waypoints (x-y, m, world frame) and their speeds (m/s) for this episode."""
        obs = observation["observation"]
        finger, target = obs[4:6], obs[11:13]  # finger and tracked object x-y
        goal = np.asarray(observation["desired_goal"], dtype=float)
        push = goal - target
        length = float(np.linalg.norm(push))
        direction = push / max(length, 1e-9)
        lateral = np.array([-direction[1], direction[0]])
        offset = self.rng.uniform(-self.offset_range, self.offset_range) * lateral
        start = target - self.standoff * direction + offset
        top = self.max_displacement / self.dt
        # Around the object on the standoff circle, the shorter way, in steps of <= 30 degrees.
        a0 = np.arctan2(*(finger - target)[::-1])
        a1 = np.arctan2(*(start - offset - target)[::-1])
        turn = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
        n = int(np.ceil(abs(turn) / (np.pi / 6)))
        radius = max(self.standoff, float(np.linalg.norm(finger - target)))
        arc = [target + radius * np.array([np.cos(a), np.sin(a)])
               for a in a0 + turn * np.arange(1, n + 1) / max(n, 1)]  # fmt: skip
        speed = float(self.rng.uniform(*self.speed_range))
        end = goal - self.contact_distance * direction + offset
        self._waypoints = [(p, top) for p in arc] + [(start, top), (end, speed)]
        self._z = float(obs[6])

    def __call__(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The action (3,): towards the current waypoint at its speed; zero when done."""
        finger = observation["observation"][4:6]
        while self._waypoints:
            point, speed = self._waypoints[0]
            delta = point - finger
            distance = float(np.linalg.norm(delta))
            if distance > self.waypoint_tolerance:
                step = min(speed * self.dt, distance) / self.max_displacement
                action = np.zeros(3, dtype=np.float32)
                action[:2] = delta / distance * step
                return action
            self._waypoints.pop(0)
        return np.zeros(3, dtype=np.float32)
