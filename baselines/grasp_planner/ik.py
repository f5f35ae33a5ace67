"""Anytime inverse kinematics for many grasp waypoints at once (eq. 7), and a Jacobian IK beside it.

:class:`DifferentialEvolutionIK` is the paper's solver (sec. 3.3.1, Kopicki 2010 sec. 4.2.3.4):
differential evolution over the 7 arm joints, warm-started at the current configuration,
minimising the task-space error of eq. (8) plus penalties for collisions (table, the person's
hand, the object, the arm itself), for nearing the joint limits and for distance from the
current configuration; interrupted after a time budget or a number of generations, and
resumable: the population of one control cycle seeds the next one (anytime).

``scipy.optimize.differential_evolution`` solves one problem per call; the planner has one
problem per hypothesis and waypoint (N x m of them, 40 for the paper's N = 20) and must score all
their populations with one batched forward-kinematics and collision call per generation to reach
its cycle rate, so the generation loop (DE/current-to-best/1/bin, dithered F) is written here over
a leading problem axis.

:class:`JacobianIK` is the classical alternative: damped least-squares differential IK from the
current configuration by ``mink`` (one target after the other; no collision avoidance), used by
the benchmark to compare speed and accuracy.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import numpy as np

from baselines.grasp_planner.task_space import DEFAULT_A, DEFAULT_LENGTH_UNIT, task_space_error
from kopt_gym import geometry, quaternion
from kopt_gym.envs.handover.arm import ArmCollisionChecker, ArmKinematics
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.optional import require

__all__ = ["IKSettings", "IKState", "IKResult", "DifferentialEvolutionIK", "JacobianIK"]

ARM_LINKS = tuple(range(7))  # chain bodies link1..link7 (the hand); 7, 8 are the fingers


@dataclasses.dataclass(frozen=True)
class IKSettings:
    """Settings of the differential-evolution IK. Angles in rad, lengths in m.

    Attributes:
        population: individuals per problem (hypothesis waypoint).
        mutation: ``(low, high)`` range of the dithered differential weight F.
        crossover: binomial crossover probability CR.
        init_sigma: std of the random individuals around the current configuration (rad).
        a, length_unit: eq. (8)'s weight and length unit (:mod:`.task_space`).
        proximity_weight: cost per rad^2 of distance from the current configuration ("favours
            solutions close to the current robot configuration").
        limit_margin: joints closer than this to a limit are penalised ...
        limit_weight: ... by ``limit_weight * (1 - d / limit_margin)^2`` per joint.
        collision_margin: clearance below which a configuration counts as colliding.
        person_margin: the same for the person's hand and forearm (larger: the tracked pose
            lags the person by a centimetre or two, and safety comes first).
        collision_penalty: cost of a colliding configuration ...
        penetration_weight: ... plus this per m below the margin (so DE climbs out).
        max_generations: default generation cap of one :meth:`solve` call.
        time_budget: default time cap (s) of one call (None: generations only).
        polish_steps: damped Gauss-Newton steps on each problem's best individual after the
            generations (0: pure DE, the paper's solver). A step needs one batched FK call of
            ``8 G`` configurations (finite-difference Jacobian of eq. (8)'s residual) and is
            accepted only if the full objective (with collisions) improves.
        polish_damping: damping of those steps (in the residual's units).
        polish_max_step: a polish step is tried at full, half and quarter length and clamped
            to this largest joint change (rad), all four in one batched evaluation, and the best
            is kept if it improves the objective: a full Gauss-Newton step on eq. (8)'s strongly
            nonlinear rotation term can overshoot by tens of centimetres from a pose 60-170 deg
            off, where the objective (with its collision terms) then rejects it.
    """

    population: int = 12
    mutation: tuple[float, float] = (0.5, 1.0)
    crossover: float = 0.9
    init_sigma: float = 0.3
    a: float = DEFAULT_A
    length_unit: float = DEFAULT_LENGTH_UNIT
    proximity_weight: float = 1e-3
    limit_margin: float = 0.05
    limit_weight: float = 1.0
    collision_margin: float = 0.005
    person_margin: float = 0.02
    collision_penalty: float = 10.0
    penetration_weight: float = 100.0
    max_generations: int = 4
    time_budget: float | None = None
    polish_steps: int = 0
    polish_damping: float = 0.05
    polish_max_step: float = 0.15

    def __post_init__(self) -> None:
        if not (isinstance(self.population, int) and self.population >= 4):
            raise InvalidArgumentError("IKSettings.population must be an int >= 4")
        low, high = self.mutation
        if not (0 < low <= high <= 2):
            raise InvalidArgumentError(
                "IKSettings.mutation must be (low, high), 0 < low <= high <= 2"
            )
        if not (0 <= self.crossover <= 1):
            raise InvalidArgumentError("IKSettings.crossover must be in [0, 1]")
        if not (isinstance(self.max_generations, int) and self.max_generations >= 1):
            raise InvalidArgumentError("IKSettings.max_generations must be an int >= 1")
        if not (isinstance(self.polish_steps, int) and self.polish_steps >= 0):
            raise InvalidArgumentError("IKSettings.polish_steps must be an int >= 0")
        if self.time_budget is not None and not (self.time_budget > 0):
            raise InvalidArgumentError("IKSettings.time_budget must be > 0 s or None")
        for name in ("init_sigma", "proximity_weight", "limit_margin", "limit_weight",
                     "collision_margin", "person_margin", "collision_penalty",
                "penetration_weight", "polish_max_step"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidArgumentError(f"IKSettings.{name} must be a finite number >= 0")
        task_space_error(np.eye(1, 7), np.eye(1, 7), self.a, self.length_unit)  # validates


@dataclasses.dataclass
class IKState:
    """A population and its scores, carried from one :meth:`DifferentialEvolutionIK.solve` call
    to the next (anytime). Scores without the proximity term are reused while the targets and
    the object pose stay the same (the tracker updates at 7.6 Hz, the planner runs at 30 Hz)."""

    population: np.ndarray  # (G, P, 7)
    base_cost: np.ndarray  # (G, P) error + limit + collision terms
    error: np.ndarray  # (G, P)
    collides: np.ndarray  # (G, P)
    tool: np.ndarray  # (G, P, 7)
    key: bytes


class IKResult(NamedTuple):
    """Solutions of ``G`` IK problems.

    Attributes:
        q: ``(G, 7)`` best joint vector per problem (rad).
        error: ``(G,)`` its task-space error, eq. (8) (no penalties).
        cost: ``(G,)`` its full objective (error plus penalties).
        collides: ``(G,)`` whether it is closer than the collision margin to anything.
        tool: ``(G, 7)`` its tool pose (world).
        state: the final population and scores (pass as ``warm`` to resume), or None.
        generations: generations run.
        evaluations: configurations scored.
        seconds: wall time.
    """

    q: np.ndarray
    error: np.ndarray
    cost: np.ndarray
    collides: np.ndarray
    tool: np.ndarray
    state: IKState | None
    generations: int
    evaluations: int
    seconds: float


class DifferentialEvolutionIK:
    """Batched anytime IK by differential evolution (see the module docstring).

    Args:
        kinematics: the arm's batched forward kinematics.
        checker: the scene's batched collision query (None: no collision terms).
        settings: :class:`IKSettings`.
        seed: seed of the evolution's random numbers.
    """

    def __init__(
        self,
        kinematics: ArmKinematics,
        checker: ArmCollisionChecker | None = None,
        settings: IKSettings | None = None,
        seed: int | None = 0,
    ) -> None:
        self.kinematics = kinematics
        self.checker = checker
        self.settings = settings if settings is not None else IKSettings()
        self.low, self.high = (np.asarray(v, dtype=float) for v in kinematics.joint_limits.T)
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ objective
    def evaluate(
        self,
        q: np.ndarray,
        targets: np.ndarray,
        object_pose: np.ndarray | None,
        openings: np.ndarray,
        arm_only: np.ndarray,
        person: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Score configurations ``q`` ``(G, P, 7)`` for targets ``(G, 7)``, without the
        proximity term (:meth:`proximity`).

        Returns ``(base_cost, error, collides, tool)`` of shapes ``(G, P)``, ``(G, P)``,
        ``(G, P)`` and ``(G, P, 7)``. ``arm_only`` ``(G,)`` leaves the fingers out of the object
        check (grip waypoints, where the fingers are meant to touch it)."""
        s = self.settings
        n_problems, n_pop = q.shape[:2]
        flat = q.reshape(-1, 7)
        open_flat = np.repeat(openings, n_pop)
        frames = self.kinematics.joint_frames(flat, open_flat)  # one pass for tool and spheres
        tool = self.kinematics.tool_from_frames(*frames).reshape(n_problems, n_pop, 7)
        error = task_space_error(targets[:, None], tool, s.a, s.length_unit)
        cost = error.copy()
        if s.limit_weight > 0 and s.limit_margin > 0:
            room = np.minimum(q - self.low, self.high - q)
            near = np.clip(1.0 - room / s.limit_margin, 0.0, None)
            cost += s.limit_weight * np.sum(near**2, axis=-1)
        collides = np.zeros((n_problems, n_pop), dtype=bool)
        if self.checker is not None and object_pose is not None:
            shared = frames if self.checker.kinematics is self.kinematics else None
            clearance = self.checker.check(flat, object_pose, open_flat, person=person,
                                           frames=shared)  # fmt: skip
            obj = clearance.object
            fingers_out = np.repeat(arm_only, n_pop)
            obj_min = np.where(fingers_out, obj[:, list(ARM_LINKS)].min(axis=1), obj.min(axis=1))
            # the person's margin folded into the common one
            person_d = clearance.min_person() - (s.person_margin - s.collision_margin)
            least = np.minimum.reduce(
                [clearance.min_table(), person_d, obj_min, clearance.self_collision]
            ).reshape(n_problems, n_pop)
            depth = s.collision_margin - least
            collides = depth > 0
            cost += np.where(collides, s.collision_penalty + s.penetration_weight * depth, 0.0)
        return cost, error, collides, tool

    def proximity(self, q: np.ndarray, current: np.ndarray) -> np.ndarray:
        """``(G, P)`` cost of distance from the current configuration (rad^2 x weight)."""
        return self.settings.proximity_weight * np.sum((q - current) ** 2, axis=-1)

    # ------------------------------------------------------------------ solver
    def initial_population(self, n_problems: int, current: np.ndarray) -> np.ndarray:
        """``(G, P, 7)``: the current configuration first, the rest scattered around it."""
        s = self.settings
        noise = self.rng.normal(0.0, s.init_sigma, (n_problems, s.population, 7))
        noise[:, 0] = 0.0
        return np.clip(current[None, None] + noise, self.low, self.high)

    def solve(
        self,
        targets: np.ndarray,
        current: np.ndarray,
        object_pose: np.ndarray | None = None,
        openings: np.ndarray | float = 0.0,
        arm_only: np.ndarray | bool = False,
        warm: IKState | None = None,
        seeds: np.ndarray | None = None,
        max_generations: int | None = None,
        time_budget: float | None = None,
        person: bool = True,
    ) -> IKResult:
        """Solve ``G`` problems: tool poses ``targets`` ``(G, 7)`` (world) from the current
        configuration ``current`` ``(7,)`` with the object at ``object_pose`` ``(7,)``.

        Args:
            openings: gripper opening per problem (m), for the finger collision spheres.
            arm_only: per problem, leave the fingers out of the object collision check.
            warm: the state of a previous result to resume from (re-scored if the targets or
                the object moved); the current configuration replaces its worst individual.
            seeds: ``(G, K, 7)`` extra configurations (e.g. other problems' solutions) that
                replace the next-worst individuals.
            max_generations, time_budget: stop after this many generations or seconds
                (defaults: the settings'); at least one generation runs.
            person: the person still holds the object (check their hand).
        """
        start = time.perf_counter()
        s = self.settings
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 2 or targets.shape[1] != 7 or not np.isfinite(targets).all():
            raise InvalidArgumentError(
                f"targets must be finite (G, 7) poses [qw qx qy qz x y z], got {targets.shape}"
            )
        current = np.clip(np.asarray(current, dtype=float).reshape(7), self.low, self.high)
        n_problems, n_pop = len(targets), s.population
        openings = np.broadcast_to(np.asarray(openings, dtype=float), (n_problems,))
        arm_only = np.broadcast_to(np.asarray(arm_only, dtype=bool), (n_problems,))
        generations_cap = s.max_generations if max_generations is None else int(max_generations)
        budget = s.time_budget if time_budget is None else time_budget
        pose_key = b"" if object_pose is None else np.asarray(object_pose, float).tobytes()
        key = targets.tobytes() + pose_key + openings.tobytes() + arm_only.tobytes()
        key += bytes([person])
        args = (targets, object_pose, openings, arm_only, person)
        evaluations = 0
        if warm is not None and warm.population.shape == (n_problems, n_pop, 7):
            pop = warm.population.copy()
            if warm.key == key:
                base, error = warm.base_cost.copy(), warm.error.copy()
                collides, tool = warm.collides.copy(), warm.tool.copy()
            else:
                base, error, collides, tool = self.evaluate(pop, *args)
                evaluations += pop.shape[0] * n_pop
        else:
            pop = self.initial_population(n_problems, current)
            base, error, collides, tool = self.evaluate(pop, *args)
            evaluations += pop.shape[0] * n_pop
        # warm start: the current configuration (and any seeds) replace the worst individuals
        extra = current[None, None].repeat(n_problems, 0)
        if seeds is not None:
            seeds = np.clip(np.asarray(seeds, dtype=float), self.low, self.high)
            extra = np.concatenate([extra, seeds], axis=1)
        extra = extra[:, : n_pop - 1]
        rows = np.arange(n_problems)[:, None]
        worst = np.argsort(base + self.proximity(pop, current), axis=1)[:, ::-1]
        worst = worst[:, : extra.shape[1]]
        pop[rows, worst] = extra
        e_base, e_error, e_coll, e_tool = self.evaluate(extra, *args)
        base[rows, worst], error[rows, worst] = e_base, e_error
        collides[rows, worst], tool[rows, worst] = e_coll, e_tool
        evaluations += extra.shape[0] * extra.shape[1]
        cost = base + self.proximity(pop, current)

        generations = 0
        while generations < generations_cap:
            if budget is not None and generations > 0 and time.perf_counter() - start > budget:
                break
            best = pop[np.arange(n_problems), np.argmin(cost, axis=1)]  # (G, 7)
            r1 = (np.arange(n_pop) + self.rng.integers(1, n_pop, (n_problems, n_pop))) % n_pop
            r2 = (np.arange(n_pop) + self.rng.integers(1, n_pop, (n_problems, n_pop))) % n_pop
            f = self.rng.uniform(*s.mutation, (n_problems, 1, 1))  # dither per problem
            mutant = pop + f * (best[:, None] - pop) + f * (pop[rows, r1] - pop[rows, r2])
            cross = self.rng.random((n_problems, n_pop, 7)) < s.crossover
            forced = self.rng.integers(0, 7, (n_problems, n_pop))
            cross[rows, np.arange(n_pop)[None], forced] = True
            trial = np.clip(np.where(cross, mutant, pop), self.low, self.high)
            t_base, t_error, t_coll, t_tool = self.evaluate(trial, *args)
            t_cost = t_base + self.proximity(trial, current)
            better = t_cost < cost
            pop = np.where(better[..., None], trial, pop)
            cost = np.where(better, t_cost, cost)
            base = np.where(better, t_base, base)
            error = np.where(better, t_error, error)
            collides = np.where(better, t_coll, collides)
            tool = np.where(better[..., None], t_tool, tool)
            evaluations += n_problems * n_pop
            generations += 1
        pick = np.argmin(cost, axis=1)
        index = np.arange(n_problems)
        scales = np.array([1.0, 0.5, 0.25])
        for _ in range(s.polish_steps):
            q_best = pop[index, pick]
            step = self._gauss_newton(q_best, tool[index, pick], targets, openings) - q_best
            largest = np.max(np.abs(step), axis=1, keepdims=True)  # (G, 1)
            clamp = np.minimum(1.0, s.polish_max_step / np.maximum(largest, 1e-12))  # (G, 1)
            factors = np.concatenate([scales[None].repeat(n_problems, 0), clamp], axis=1)
            candidates = np.clip(q_best[:, None] + factors[..., None] * step[:, None],
                                 self.low, self.high)  # (G, 4, 7)  # fmt: skip
            c_base, c_error, c_coll, c_tool = self.evaluate(candidates, *args)
            c_cost = c_base + self.proximity(candidates, current)  # (G, 3)
            evaluations += n_problems * (7 + factors.shape[1])
            k = np.argmin(c_cost, axis=1)
            c_best = c_cost[index, k]
            better = c_best < cost[index, pick]
            ok, slot, kb = index[better], pick[better], k[better]
            pop[ok, slot] = candidates[ok, kb]
            cost[ok, slot], base[ok, slot] = c_best[better], c_base[ok, kb]
            error[ok, slot], collides[ok, slot] = c_error[ok, kb], c_coll[ok, kb]
            tool[ok, slot] = c_tool[ok, kb]
        state = IKState(pop, base, error, collides, tool, key)
        return IKResult(
            q=pop[index, pick].copy(),
            error=error[index, pick],
            cost=cost[index, pick],
            collides=collides[index, pick],
            tool=tool[index, pick],
            state=state,
            generations=generations,
            evaluations=evaluations,
            seconds=time.perf_counter() - start,
        )

    def _gauss_newton(
        self, q: np.ndarray, tool: np.ndarray, targets: np.ndarray, openings: np.ndarray
    ) -> np.ndarray:
        """One damped Gauss-Newton step ``(G, 7)`` on eq. (8)'s residual: position error scaled
        by ``sqrt(1 - a) / length_unit``, rotation vector by ``sqrt(a / 8)`` (``1 - cos(t/2)``
        is ``t^2 / 8`` near 0); Jacobian by forward differences in one batched FK call."""
        s = self.settings
        h = 1e-4
        n = len(q)
        probes = q[:, None] + h * np.eye(7)[None]  # (G, 7, 7)
        moved = self.kinematics.tool_pose(probes.reshape(-1, 7), np.repeat(openings, 7))
        moved = moved.reshape(n, 7, 7)
        w_pos = math.sqrt(1.0 - s.a) / s.length_unit
        w_rot = math.sqrt(s.a / 8.0)
        conj = tool[:, :4] * np.array([1.0, -1.0, -1.0, -1.0])  # R^T as a quaternion (G, 4)
        # residual r = [w_pos (p_d - p), w_rot rotvec(R_d R^T)]  (G, 6)
        r_rot = quaternion.to_rotvec(quaternion.multiply(targets[:, :4], conj))
        residual = np.concatenate([w_pos * (targets[:, 4:] - tool[:, 4:]), w_rot * r_rot], 1)
        d_pos = (moved[..., 4:] - tool[:, None, 4:]) / h  # (G, 7, 3)
        d_rot = quaternion.to_rotvec(quaternion.multiply(moved[..., :4], conj[:, None])) / h
        jac = np.concatenate([w_pos * d_pos, w_rot * d_rot], axis=2).transpose(0, 2, 1)  # (G,6,7)
        jjt = jac @ jac.transpose(0, 2, 1) + s.polish_damping**2 * np.eye(6)
        step = jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, residual[..., None])
        return np.clip(q + step[..., 0], self.low, self.high)


class JacobianIK:
    """Differential IK by ``mink`` (damped least squares as a QP with joint limits), one target
    after the other from the current configuration; no collision avoidance (collisions are only
    reported, with ``checker``).

    Args:
        kinematics: the arm in the scene (its base pose maps world targets to mink's model).
        checker: optional collision query used to report ``collides``.
        iterations: differential-IK steps per target.
        step: integration time per step (s); with mink's velocity QP, 1 s steps make each
            iteration a damped Gauss-Newton step.
        a, length_unit: eq. (8) settings for the reported error.
    """

    def __init__(
        self,
        kinematics: ArmKinematics,
        checker: ArmCollisionChecker | None = None,
        iterations: int = 20,
        step: float = 1.0,
        a: float = DEFAULT_A,
        length_unit: float = DEFAULT_LENGTH_UNIT,
        collision_margin: float = 0.005,
    ) -> None:
        mink = require("mink", needed_by="JacobianIK", extra="planner")
        from kopt_gym.envs.handover import robot

        if int(iterations) != iterations or iterations < 1:
            raise InvalidArgumentError("iterations must be an int >= 1")
        self._mink = mink
        self.kinematics = kinematics
        self.checker = checker
        self.iterations = int(iterations)
        self.step = float(step)
        self.a, self.length_unit = a, length_unit
        self.collision_margin = collision_margin
        self.base_inverse = geometry.inverse(kinematics.base_pose)
        self.model = robot.panda_model()
        self.configuration = mink.Configuration(self.model)
        self.task = mink.FrameTask(
            robot.TOOL_SITE, "site", position_cost=1.0, orientation_cost=0.3, lm_damping=1e-2
        )
        self.limits = [mink.ConfigurationLimit(self.model)]

    def solve(
        self,
        targets: np.ndarray,
        current: np.ndarray,
        object_pose: np.ndarray | None = None,
        openings: np.ndarray | float = 0.0,
        **_: object,
    ) -> IKResult:
        """Solve every target ``(G, 7)`` (world) from ``current`` ``(7,)``."""
        start = time.perf_counter()
        mink = self._mink
        targets = np.asarray(targets, dtype=float)
        if targets.ndim != 2 or targets.shape[1] != 7 or not np.isfinite(targets).all():
            raise InvalidArgumentError("targets must be finite (G, 7) poses")
        local = geometry.compose(self.base_inverse, targets)
        q0 = np.zeros(self.model.nq)
        q0[:7] = current
        solutions = np.empty((len(targets), 7))
        for g, target in enumerate(local):
            self.configuration.update(q0)
            self.task.set_target(
                mink.SE3.from_rotation_and_translation(mink.SO3(target[:4]), target[4:])
            )
            for _ in range(self.iterations):
                velocity = mink.solve_ik(
                    self.configuration, [self.task], self.step, "daqp", damping=1e-3,
                    limits=self.limits,
                )  # fmt: skip
                self.configuration.integrate_inplace(velocity, self.step)
            solutions[g] = self.configuration.q[:7]
        openings = np.broadcast_to(np.asarray(openings, dtype=float), (len(targets),))
        tool = self.kinematics.tool_pose(solutions, openings)
        error = task_space_error(targets, tool, self.a, self.length_unit)
        collides = np.zeros(len(targets), dtype=bool)
        if self.checker is not None and object_pose is not None:
            clearance = self.checker.check(solutions, object_pose, openings)
            collides = clearance.collides(self.collision_margin, ARM_LINKS)
        return IKResult(
            q=solutions, error=error, cost=error.copy(), collides=collides, tool=tool,
            state=None, generations=self.iterations,
            evaluations=len(targets) * self.iterations, seconds=time.perf_counter() - start,
        )  # fmt: skip
