"""A seeded lazy probabilistic roadmap in the arm's 7-D joint box (Bohlin and Kavraki 2000), the
default global planner of sec. 3.4.2.

Why not only OMPL's ``PRM`` (:class:`~baselines.grasp_planner.planners.PRMPlanner`, kept as
``global_planner="ompl"``): it plans for a time budget while a second thread grows the roadmap,
so the path it returns, and the episode after it, depend on the machine's speed and load (the
same benchmark job gave other outcomes in another process); its bindings call the collision
query once per state or edge from C++ (131-147 Python calls, 0.28-0.32 s per blocked query on
Table 2's tracks); and a termination condition written in Python (to stop by a count instead of
a clock) deadlocks its solve thread. Here every random number comes from a generator seeded by
``(seed, query index)``, the roadmap grows by a fixed number of samples per round, and every
collision check is one batched query: the same inputs give the same path on any machine.

The roadmap is lazy: samples are checked as states (one batched query per round), edges only
when they lie on the current shortest path (all of that path's unchecked edges in one batched
query, densified at ``resolution`` exactly as :func:`segment_free` does); an edge found blocked
is removed and the search repeated. Nodes are joined to their ``k = ceil(e (1 + 1/7) ln M)``
nearest neighbours (PRM*'s rule, the one OMPL's ``PRMstar`` uses; ``M`` nodes). The path is then
shortened greedily (from each kept state, the farthest later state it sees in a straight free
segment, all candidates in one query), first through the route's nodes and then through states
0.25 rad apart along what is left (corners cut between nodes: on 30 blocked big-can queries the
median path went from 17.6 to 14.4 rad of summed absolute joint changes, against 15.7 for OMPL's
simplified PRM paths, for about twice the time), and re-checked as a whole.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from baselines.grasp_planner.planners import (
    PlanResult,
    densify,
    least_clearance,
    segment_free,
    straight_query,
)
from kopt_gym.envs.handover.arm import ArmCollisionChecker
from kopt_gym.errors import InvalidArgumentError

__all__ = ["RoadmapPlanner", "edge_states"]


def edge_states(a: np.ndarray, b: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """The interior states of the straight joint segments ``a[e] -> b[e]`` (``(E, 7)`` each) at
    most ``resolution`` rad apart in any joint, as :func:`~baselines.grasp_planner.planners
    .densify` places them (its segment ends excluded): ``(states (S, 7), edge index (S,))``."""
    delta = b - a
    steps = np.maximum(1, np.ceil(np.abs(delta).max(axis=1) / resolution).astype(int))  # (E,)
    inner = steps - 1
    edge = np.repeat(np.arange(len(a)), inner)
    start = np.cumsum(inner) - inner  # first state of each edge
    k = np.arange(len(edge)) - np.repeat(start, inner) + 1  # 1 .. steps - 1
    t = (k / steps[edge])[:, None]
    return a[edge] + t * delta[edge], edge


class RoadmapPlanner:
    """The global planner: a seeded lazy PRM in the 7-D joint box (see the module docstring).

    Args:
        checker: the batched collision query.
        joint_limits: ``(7, 2)`` rad.
        margin: clearance (m) a state needs to be valid.
        resolution: rad between the checked states of an edge.
        samples_per_round: uniform samples drawn (and checked) per round of growth.
        max_rounds: rounds before the query is given up (``"failed"``).
        seed: seeds the samples; query ``i`` of this planner draws from ``(seed, i)``.
    """

    def __init__(
        self,
        checker: ArmCollisionChecker,
        joint_limits: np.ndarray,
        margin: float = 0.0,
        resolution: float = 0.02,
        samples_per_round: int = 100,
        max_rounds: int = 8,
        seed: int = 0,
    ) -> None:
        limits = np.asarray(joint_limits, dtype=float)
        if limits.shape != (7, 2) or not (limits[:, 1] > limits[:, 0]).all():
            raise InvalidArgumentError(
                f"joint_limits must be (7, 2) rad with low < high per joint, got {limits.shape}"
            )
        if not (resolution > 0) or not (margin >= 0):
            raise InvalidArgumentError(
                f"resolution must be > 0 rad and margin >= 0 m, got {resolution!r}, {margin!r}"
            )
        for name, value in (("samples_per_round", samples_per_round), ("max_rounds", max_rounds)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise InvalidArgumentError(f"{name} must be an integer >= 1, got {value!r}")
        self.checker = checker
        self.limits = limits
        self.margin, self.resolution = float(margin), float(resolution)
        self.samples_per_round, self.max_rounds = int(samples_per_round), int(max_rounds)
        self.seed = int(seed)
        self.shortcut_spacing = 0.25  # rad between the states of the second shortcut pass
        self.queries = 0  # plan() calls that needed a roadmap
        self.states_checked = 0  # configurations passed to the collision query

    # ------------------------------------------------------------------ batched checks
    def _free_states(self, q: np.ndarray, object_pose, opening, person) -> np.ndarray:
        """``(B,)`` bool: the configurations ``q`` ``(B, 7)`` keep ``margin`` from everything."""
        if not len(q):
            return np.zeros(0, dtype=bool)
        self.states_checked += len(q)
        clearance = self.checker.check(q, object_pose, opening, person=person)
        return least_clearance(clearance) >= self.margin

    def _free_edges(self, a, b, object_pose, opening, person) -> np.ndarray:
        """``(E,)`` bool: the straight segments ``a -> b`` (ends assumed free) are free at
        ``resolution``."""
        states, edge = edge_states(a, b, self.resolution)
        blocked = ~self._free_states(states, object_pose, opening, person)
        return np.bincount(edge[blocked], minlength=len(a)) == 0

    # ------------------------------------------------------------------ the query
    def plan(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        object_pose: np.ndarray,
        opening: float,
        person: bool = True,
    ) -> PlanResult:
        """A collision-free joint path ``(W, 7)`` from ``start`` to ``goal`` (7,) rad with the
        object at ``object_pose`` (7,) world, or ``PlanResult(None, "failed", ...)``."""
        t0 = time.perf_counter()
        direct, free, ends_free = straight_query(
            self.checker, start, goal, self.limits, object_pose, opening, self.margin,
            self.resolution, person,
        )  # fmt: skip
        if free:
            return PlanResult(direct, "direct", time.perf_counter() - t0)
        if not ends_free:  # a colliding start is left to the local planner's escape
            return PlanResult(None, "failed", time.perf_counter() - t0)
        rng = np.random.default_rng([self.seed, self.queries])
        self.queries += 1
        args = (object_pose, opening, person)
        nodes = direct  # node 0: start, node 1: goal
        status = {(0, 1): False}  # checked edges (i < j): free or not
        for _ in range(self.max_rounds):
            drawn = rng.uniform(self.limits[:, 0], self.limits[:, 1],
                                (self.samples_per_round, 7))  # fmt: skip
            nodes = np.concatenate([nodes, drawn[self._free_states(drawn, *args)]])
            route = self._lazy_search(nodes, status, args)
            if route is not None:
                path = self._shortcut(nodes[route], args)
                # again through states along the kept segments: corners cut between vertices
                path = self._shortcut(densify(path, self.shortcut_spacing), args)
                if segment_free(self.checker, path, object_pose, opening, self.margin,
                                self.resolution, person):  # fmt: skip
                    return PlanResult(path, "prm", time.perf_counter() - t0)
        return PlanResult(None, "failed", time.perf_counter() - t0)

    def _edges(self, nodes: np.ndarray) -> np.ndarray:
        """``(E, 2)`` node pairs ``i < j``: every node joined to its PRM* number of nearest
        neighbours."""
        m = len(nodes)
        k = min(m - 1, math.ceil(math.e * (1 + 1 / 7) * math.log(m)))
        _, near = cKDTree(nodes).query(nodes, k + 1)  # (M, k + 1), itself first
        pairs = np.stack([np.repeat(np.arange(m), k), near[:, 1:].ravel()], axis=1)
        pairs = np.sort(pairs, axis=1)
        return np.unique(pairs[pairs[:, 0] != pairs[:, 1]], axis=0)

    def _lazy_search(self, nodes, status, args) -> list[int] | None:
        """The shortest start-goal route (node indices) over edges not known to be blocked,
        its unchecked edges checked (one query per candidate route) until one is free."""
        pairs = self._edges(nodes)
        length = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1)
        keys = [tuple(p) for p in pairs.tolist()]
        index = {key: i for i, key in enumerate(keys)}
        usable = np.array([status.get(key, True) for key in keys], dtype=bool)
        while True:
            live = usable & (length > 0)
            graph = csr_matrix((length[live], (pairs[live, 0], pairs[live, 1])),
                               shape=(len(nodes),) * 2)  # fmt: skip
            dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
            if not np.isfinite(dist[1]):
                return None
            route = [1]
            while route[-1] != 0:
                route.append(int(pred[route[-1]]))
            route.reverse()
            hops = [tuple(sorted(h)) for h in zip(route[:-1], route[1:], strict=True)]
            unchecked = [h for h in hops if h not in status]
            if unchecked:
                ends = np.array(unchecked)
                free = self._free_edges(nodes[ends[:, 0]], nodes[ends[:, 1]], *args)
                status.update(zip(unchecked, free.tolist(), strict=True))
            if all(status[h] for h in hops):
                return route
            for h in hops:
                if not status[h]:
                    usable[index[h]] = False

    def _shortcut(self, path: np.ndarray, args) -> np.ndarray:
        """The route's states kept greedily: from each kept state the farthest later one joined
        by a free straight segment (all candidates of a state in one query)."""
        kept, i = [0], 0
        while i < len(path) - 1:
            later = np.arange(len(path) - 1, i + 1, -1)  # farthest first; i + 1 is known free
            reach = i + 1
            if len(later):
                free = self._free_edges(np.repeat(path[i : i + 1], len(later), 0), path[later],
                                        *args)  # fmt: skip
                if free.any():
                    reach = int(later[np.argmax(free)])
            kept.append(reach)
            i = reach
        return path[kept]
