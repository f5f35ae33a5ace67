"""Tracking-trajectory planners (sec. 3.4): a local planner of small collision-free joint steps and
a global probabilistic-roadmap planner (OMPL's PRM), both checked against the table, the person's
hand and the object through the batched collision query.

Both work in joint space with the object at one (tracked) pose per call; collisions are checked
on segments densified to ``resolution`` rad (largest joint change between checked states).
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from kopt_gym.envs.handover.arm import ArmCollisionChecker
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.optional import require

__all__ = [
    "densify",
    "least_clearance",
    "segment_free",
    "straight_query",
    "LocalPlanner",
    "PlanResult",
    "PRMPlanner",
    "ompl_available",
]


def densify(path: np.ndarray, resolution: float) -> np.ndarray:
    """States ``(K, 7)`` along a piecewise-linear joint path ``(W, 7)``, no two consecutive ones
    more than ``resolution`` rad apart in any joint (the ends of every segment included)."""
    path = np.asarray(path, dtype=float)
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(math.ceil(np.max(np.abs(b - a)) / resolution)))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out)


def least_clearance(clearance, touch_object: bool = False) -> np.ndarray:
    """``(B,)`` m: each configuration's smallest clearance to the table, the person's hand, the
    object (unless ``touch_object``: the jaws are meant to reach it) and the arm itself."""
    parts = [clearance.min_table(), clearance.min_person(), clearance.self_collision]
    if not touch_object:
        parts.append(clearance.min_object())
    return np.minimum.reduce(parts)


def segment_free(
    checker: ArmCollisionChecker,
    path: np.ndarray,
    object_pose: np.ndarray,
    opening: float,
    margin: float = 0.0,
    resolution: float = 0.02,
    person: bool = True,
    escape: bool = False,
    touch_object: bool = False,
) -> bool:
    """Whether the densified path ``(W, 7)`` keeps at least ``margin`` (m) from everything
    (but the object with ``touch_object``).

    ``escape=True`` accepts a path from a start that is already closer than ``margin`` (the
    person moved the object into the arm) as long as no later state is closer than the start:
    the arm may back out, never push further in."""
    states = densify(path, resolution)
    least = least_clearance(checker.check(states, object_pose, opening, person=person),
                            touch_object)  # fmt: skip
    required = min(margin, float(least[0])) if escape else margin
    return bool(np.all(least[1:] >= required)) and (escape or bool(least[0] >= margin))


def straight_query(
    checker: ArmCollisionChecker,
    start: np.ndarray,
    goal: np.ndarray,
    joint_limits: np.ndarray,
    object_pose: np.ndarray,
    opening: float,
    margin: float,
    resolution: float,
    person: bool,
) -> tuple[np.ndarray, bool, bool]:
    """A global query's ends, shape-checked and clipped to ``joint_limits`` ``(7, 2)``, as the
    straight path ``(2, 7)``; whether that segment is free at ``resolution`` (then no roadmap
    is needed, as :func:`segment_free`); whether both ends keep ``margin`` (from the same
    collision query)."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    if start.shape != (7,) or goal.shape != (7,):
        raise InvalidArgumentError(
            f"start and goal must be (7,) joint angles, got {start.shape} and {goal.shape}"
        )
    low, high = np.asarray(joint_limits, dtype=float).T
    direct = np.clip(np.stack([start, goal]), low, high)
    states = densify(direct, resolution)  # start first, goal last
    kept = least_clearance(checker.check(states, object_pose, opening, person=person)) >= margin
    return direct, bool(kept.all()), bool(kept[0] and kept[-1])


class LocalPlanner:
    """The local planner: one step per control cycle from the current configuration towards the
    goal ``c_1r``, at most ``max_step`` per joint (the joint speed limits times the cycle), kept
    only if the segment is collision-free (else halved, up to ``retries`` times, else stay).

    Waypoints therefore stay in the neighbourhood of ``c^c`` and ``c_1r`` (sec. 3.4.1).
    """

    def __init__(
        self,
        checker: ArmCollisionChecker,
        max_step: np.ndarray,
        margin: float = 0.0,
        resolution: float = 0.02,
        retries: int = 3,
    ) -> None:
        self.checker = checker
        self.max_step = np.asarray(max_step, dtype=float)
        if self.max_step.shape != (7,) or not (self.max_step > 0).all():
            raise InvalidArgumentError("max_step must be 7 positive numbers (rad)")
        self.margin, self.resolution, self.retries = float(margin), float(resolution), int(retries)

    def step(
        self,
        current: np.ndarray,
        goal: np.ndarray,
        object_pose: np.ndarray,
        opening: float,
        person: bool = True,
        check: bool = True,
        touch_object: bool = False,
    ) -> tuple[np.ndarray, bool]:
        """``(next configuration (7,), blocked)``; ``touch_object``: the object is not an
        obstacle (the approach and the grip, where the jaws reach it)."""
        current = np.asarray(current, dtype=float)
        step = np.clip(np.asarray(goal, dtype=float) - current, -self.max_step, self.max_step)
        if not check:
            return current + step, False
        for _ in range(self.retries + 1):
            target = current + step
            path = np.stack([current, target])
            if segment_free(self.checker, path, object_pose, opening, self.margin,
                            self.resolution, person, escape=True,
                            touch_object=touch_object):  # fmt: skip
                return target, False
            step = step / 2
        return current.copy(), True


class PlanResult(NamedTuple):
    """A global plan: ``path`` ``(W, 7)`` (start first, goal last) or None; ``method``
    (``"direct"``: the straight segment was free; ``"prm"``; ``"failed"``); ``seconds``."""

    path: np.ndarray | None
    method: str
    seconds: float


def ompl_available() -> bool:
    try:
        import ompl  # noqa: F401
    except ImportError:
        return False
    return True


class PRMPlanner:
    """The global planner: a probabilistic roadmap (OMPL's ``PRM``) in the 7-D joint box.

    A free straight segment is returned without building a roadmap (what a PRM query would find
    first anyway). Otherwise OMPL's PRM plans for ``planning_time`` s with a state validity
    checker that calls the collision query for one state and a motion validator that checks each
    roadmap edge (and each shortcut of OMPL's simplifier) with :func:`segment_free`, densified at
    ``resolution``, in one batched query. OMPL's own motion check samples an edge at a fraction of
    the space's extent, which is coarser than ``resolution``: a path it accepted failed the fine
    re-check in about one query in 20-40, so the edges are checked with the same function as the
    result. The result is still re-checked as a whole.

    Args:
        checker: the batched collision query.
        joint_limits: ``(7, 2)`` rad.
        planning_time: OMPL's time budget per query (s).
        margin: clearance (m) a state needs to be valid.
        resolution: rad between the states of the fine re-check.
    """

    def __init__(
        self,
        checker: ArmCollisionChecker,
        joint_limits: np.ndarray,
        planning_time: float = 0.2,
        margin: float = 0.0,
        resolution: float = 0.02,
    ) -> None:
        ob = require("ompl.base", needed_by="PRMPlanner", extra="planner")
        og = require("ompl.geometric", needed_by="PRMPlanner", extra="planner")
        try:
            from ompl import util as ou

            ou.setLogLevel(ou.LOG_ERROR)
        except (ImportError, AttributeError):  # pragma: no cover - older bindings
            pass
        if not (planning_time > 0):
            raise InvalidArgumentError("planning_time must be > 0 s")
        self._ob, self._og = ob, og
        self.checker = checker
        self.limits = np.asarray(joint_limits, dtype=float)
        self.planning_time = float(planning_time)
        self.margin, self.resolution = float(margin), float(resolution)
        self.space = ob.RealVectorStateSpace(7)
        bounds = ob.RealVectorBounds(7)
        for i, (low, high) in enumerate(self.limits):
            bounds.setLow(i, float(low))
            bounds.setHigh(i, float(high))
        self.space.setBounds(bounds)
        self.checks = 0

    def _valid(self, q: np.ndarray, object_pose, opening, person) -> bool:
        self.checks += 1
        clearance = self.checker.check(q[None], object_pose, opening, person=person)
        return not bool(clearance.collides(self.margin)[0])

    def plan(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        object_pose: np.ndarray,
        opening: float,
        person: bool = True,
    ) -> PlanResult:
        """A collision-free joint path from ``start`` to ``goal`` (7,) with the object at
        ``object_pose``, or ``PlanResult(None, "failed", ...)``."""
        t0 = time.perf_counter()
        direct, free, ends_free = straight_query(
            self.checker, start, goal, self.limits, object_pose, opening, self.margin,
            self.resolution, person,
        )  # fmt: skip
        if free:
            return PlanResult(direct, "direct", time.perf_counter() - t0)
        if not ends_free:  # a colliding start is left to the local planner's escape
            return PlanResult(None, "failed", time.perf_counter() - t0)
        start, goal = direct
        ob, og = self._ob, self._og
        setup = og.SimpleSetup(self.space)

        def valid(state) -> bool:
            q = np.fromiter((state[i] for i in range(7)), float, 7)
            return self._valid(q, object_pose, opening, person)

        setup.setStateValidityChecker(valid)
        info = setup.getSpaceInformation()
        planner = self

        class EdgeValidator(ob.MotionValidator):
            """An edge is valid when :func:`segment_free` passes it at ``resolution``. The
            overload with a last-valid state is not filled in (PRM and the simplifier's
            shortcuts call the two-state form)."""

            def checkMotion(self, s1, s2, *last_valid) -> bool:  # noqa: N802 - OMPL's name
                edge = np.array([[s1[i] for i in range(7)], [s2[i] for i in range(7)]])
                planner.checks += 1
                return segment_free(planner.checker, edge, object_pose, opening, planner.margin,
                                    planner.resolution, person)  # fmt: skip

        edge_validator = EdgeValidator(info)  # kept alive for the whole solve
        info.setMotionValidator(edge_validator)
        s, g = self.space.allocState(), self.space.allocState()
        for i in range(7):
            s[i], g[i] = float(start[i]), float(goal[i])
        setup.setStartAndGoalStates(s, g)
        setup.setPlanner(og.PRM(info))
        solved = setup.solve(self.planning_time)
        if not solved or not setup.haveExactSolutionPath():
            return PlanResult(None, "failed", time.perf_counter() - t0)
        setup.simplifySolution(min(0.05, self.planning_time / 4))
        ompl_path = setup.getSolutionPath()
        path = np.array(
            [[ompl_path.getState(k)[i] for i in range(7)] for k in range(ompl_path.getStateCount())]
        )
        if not segment_free(self.checker, path, object_pose, opening, self.margin,
                            self.resolution, person):  # fmt: skip
            return PlanResult(None, "failed", time.perf_counter() - t0)
        return PlanResult(path, "prm", time.perf_counter() - t0)
