"""The moving-object grasp planner (Algorithm 1) as a policy on ``kopt_gym/Handover-v0``.

Every control cycle (one env step, 1/30 s):

- steps 6-8: the tracked object pose from the observation (optionally extrapolated to the
  present from the last two tracker updates: the "beat it" option ``extrapolate``), and the
  pose update ``s`` (eq. 5);
- steps 9-13: all N trajectories carried into the current object frame (eqs. 4, 6) and solved by
  the anytime IK in one batch (eq. 7), errors eqs. (8)-(9), a collision counted as
  ``collision_penalty`` extra error;
- step 14: hysteresis selection, eq. (10);
- steps 15-17: the local planner (one collision-checked joint step towards the approach waypoint
  ``c_1r``) or, when ``||c^c - c_1r||^2 > delta_c`` (eq. 11), the global planner (PRM), whose
  path is then followed at the joint speed limits (its goal re-targeted while the object moves);
  every joint command moves at most ``speed_fraction`` of the speed the simulated arm sustains
  (our addition: the env lets the targets move at the datasheet's speeds, which the damped,
  torque-limited joints cannot follow, so the arm would leave the path the planners checked);
- steps 18-21: once permitted to grasp (the tool has stayed within ``grasp_tolerance`` of the
  approach waypoint for ``settle_time``, the simulated person's permission), the grasp
  trajectory is executed relative to the moving object: approach to the grip waypoint over
  ``approach_time`` and close; once the gripper opening has stopped changing for
  ``grip_settle_time`` (the jaws hold something) and matches the width the trajectory
  expects (the cloud's extent between the jaws, ``grip_width_tolerance``), set the release
  flag (the env lets the person let go once both fingers touch) and hold the arm still. A grip
  that closed much wider or narrower (the object caught askew or by a corner) or did not settle
  within ``CLOSE_TIMEOUT`` (one finger pushing the object around: traced on a bar, seed 3005,
  whose release after such a close dropped it) is rejected before the release: open, mark the
  trajectory as failed, back out along it (``retreat``) and plan again. While it holds, if the
  tracked object moves more than ``regrasp_distance`` (the person has not let go: a finger
  missed the object), open, back out and plan again (our additions, as the two below). Every
  step of the approach, the close and the retreat towards that cycle's IK solution is checked
  as the local planner's, against the person's hand and the table, the object not an obstacle
  (``GUARDED_PHASES``): the IK penalises a collision only at its goal, and a traced lego toy
  close (seed 28009) commanded a configuration 17 mm inside the person's palm.

Why the arm stops following the object once the jaws hold it: after the person lets go, the
tracker sees the carried object move with the arm, and the grip goal computed from that pose
(extrapolated, and offset by however far the object sits from the planned grip) moves the arm
further: the arm chases its own object. Traced on the big can (seed 2003, speed 0.1 m/s): the
arm kept following for the 0.6 s the close phase then lasted and carried the object down 5 cm,
counted "dropped". On 70 trials (7 test objects x seeds 2000-2009, the benchmark's random motion,
a scratch run before the regrasp was added) this alone moved success from 49 to 64.

The planner sees only the observation (joint angles, gripper opening, tracked pose and its age)
and the partial cloud scanned at reset (``info["object_scan"]``), never the true pose or mesh.
"""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import numpy as np

from baselines.grasp_planner.contact_model import GraspGenerator, default_generator, scan_features
from baselines.grasp_planner.feasibility import executable_hypotheses
from baselines.grasp_planner.hypotheses import GraspHypotheses, backed_off
from baselines.grasp_planner.ik import DifferentialEvolutionIK, IKSettings, JacobianIK
from baselines.grasp_planner.planners import LocalPlanner, PRMPlanner, densify
from baselines.grasp_planner.roadmap import RoadmapPlanner
from baselines.grasp_planner.selection import (
    HysteresisSelector,
    check_threshold,
    use_global_planner,
)
from baselines.grasp_planner.task_space import DEFAULT_A
from kopt_gym import geometry
from kopt_gym.envs.handover import robot
from kopt_gym.envs.handover.env import OBS_SLICES, HandoverEnv
from kopt_gym.envs.handover.motions import min_jerk
from kopt_gym.errors import InvalidArgumentError

__all__ = ["GraspPlannerPolicy", "IK_METHODS", "GLOBAL_PLANNERS", "CycleRecord"]

IK_METHODS = ("de", "jacobian")
# "roadmap": the seeded lazy PRM (baselines.grasp_planner.roadmap; the same path on any machine);
# "ompl": OMPL's PRM for global_planning_time s (the path depends on the machine's speed)
GLOBAL_PLANNERS = ("roadmap", "ompl")
CLOSED_ON_NOTHING = 0.004  # m: a gripper opening below this holds nothing
GRIP_STILL = 0.0005  # m per cycle: an opening changing less than this has stopped closing
CLOSE_TIMEOUT = 1.5  # s: a close whose opening has not settled by then is abandoned
# phases whose joint goal is the grip trajectory's IK solution; their steps are checked against
# the person's hand and the table (see act)
GUARDED_PHASES = ("approach", "close", "retreat")
_JAW_FLIP = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # 180 deg about the tool z axis


class CycleRecord(dict):
    """One control cycle's record: ``time`` (s), ``phase``, ``current`` (r), ``next_best``,
    ``error`` (eps_r, eq. 9), ``best_error``, ``selection_error`` (eq. 9 plus the
    unreachable-grip penalty, what eq. 10 compares), ``executable``, ``planner``
    (``local``/``global``/``path``/``grasp``/``hold``/``retreat``), ``switch`` (a global plan
    started), ``changed`` (r changed), ``ik_seconds``, ``cycle_seconds``, ``ik_calls``."""


class GraspPlannerPolicy:
    """Algorithm 1 on Handover-v0 (see the module docstring).

    Args:
        env_or_spec: a (wrapped) Handover-v0 env, its ``EnvSpec``, or the env's keyword
            arguments as a dict; the policy reads the arm's kinematics, the scene's collision
            geometry and the control step from it (never stepping it).
        n_hypotheses: N, the first N generated trajectories followed (the paper's 20).
        delta_w: eq. (10)'s hysteresis offset (paper 2.0; 0 switches to any better one,
            ``inf`` never switches: a fixed grasp).
        delta_c: eq. (11)'s planner switching threshold (rad^2, paper 0.2), in (0, 10].
        a: eq. (8)'s weight (paper 0.4).
        ik: ``"de"`` (the paper's differential-evolution IK) or ``"jacobian"`` (mink).
        ik_settings: :class:`IKSettings` of the DE IK (default: 8 individuals, 2 generations
            per cycle plus one Gauss-Newton polish step (``polish``), see :class:`IKSettings`;
            the population carries over between cycles).
        extrapolate: predict the object pose to the present (constant velocity from the last
            two tracker updates, plus ``lead`` s for the servos' lag).
        lead: s the extrapolation looks ahead of the present.
        generator: the grasp generator (default: trained on the two training objects).
        settle_time: s the tool must stay within ``grasp_tolerance`` ``(m, rad)`` of the
            approach waypoint before the grasp is permitted.
        approach_time: s from the approach to the grip waypoint.
        grip_tolerance: ``(m, rad)`` the tool must be this close to the grip waypoint before
            the gripper closes.
        unreachable_penalty: eq. (9) units added to a trajectory whose grip waypoint the IK
            does not reach within ``grip_tolerance`` without collision (0: the paper's
            selection, which lets an approach pose win whose grasp cannot be executed; above
            ``delta_w`` so that hysteresis does not keep such a grasp).
        collision_margin: m of clearance the IK keeps (the person's hand: ``IKSettings``).
        collision_penalty: eq. (8) units added to a colliding waypoint's error.
        global_planner: ``"roadmap"`` (the default: a seeded lazy PRM with batched collision
            queries, :class:`.roadmap.RoadmapPlanner`; reproducible) or ``"ompl"`` (OMPL's
            ``PRM`` for ``global_planning_time``, :class:`.planners.PRMPlanner`; needs the
            ``[planner]`` extra).
        global_planning_time: OMPL's PRM time budget (s; ``global_planner="ompl"`` only).
        replan_interval: s of local steps after a failed PRM query before the next one (each
            query may take ``global_planning_time``; retrying every cycle stalls the control
            loop).
        planner_margin: m of clearance the local and global planners keep from the table, the
            person's hand and the object while tracking (the person moves between checks: at
            0.1 m/s about 3 mm per cycle).
        permit_grasp: False tracks the object without ever grasping (the paper's
            semi-controlled experiments, Tables 2-3).
        grip_settle_time: s the gripper opening must stay within ``GRIP_STILL`` per cycle
            (closing has stopped: the jaws squeeze something) before the release flag is set
            and the arm stops following the object (see the module docstring).
        grip_width_tolerance: m the settled gripper opening may differ from the trajectory's
            expected width (``GraspHypotheses.openings[:, -1]``; wider only counts where the
            scan saw both jaw faces) before the grasp is rejected (before the release: the
            person still holds the object), the trajectory penalised by
            ``unreachable_penalty`` for the rest of the episode, the arm backed out along it
            and the object tracked again; ``inf`` never (an unsettled close is rejected all the
            same). Set from 140 trials on seeds 3000-3019 (not the benchmark's): successful
            grips closed within -2.4 ... +12.3 mm of the expected width (one at +20.1), while
            half of the 8 drops closed 13.6-31.0 mm off.
        regrasp_distance: m the tracked object may move while the arm holds it still before
            the planner decides the person still holds it (not both fingers touched, so the
            env did not let go), opens and plans again; ``inf`` never. Kept above the
            tracker's error (a jump of the default tracker moves the reported pose 1-2.5 cm):
            at 0.02 m a traced coffee box trial (seed 1007) opened on a released, held object
            after a jump and dropped it. Over the benchmark's 140 Table 1 trials (seeds 1, 2)
            0.02 and 0.04 m gave 126 and 127 successes.
        jaw_symmetry: the two coupled fingers make a grasp and its copy turned 180 deg about
            the tool z axis the same grasp: follow, per trajectory, whichever of the two is
            nearer in rotation to its last IK solution (the paper's eq. 8 would otherwise count
            up to 180 deg of error for a grasp the gripper can take as it is). False: the
            generated orientation only, as the paper.
        feasibility: follow the first N *executable* trajectories (:mod:`.feasibility`: grips
            backed off where the hand would enter the cloud, none at the person's hand);
            False: the generator's first N, as the paper.
        person_margin: m of clearance the open gripper must keep from the person's hand at a
            trajectory's approach and grip waypoints for it to count as executable.
        antipodal: rank antipodal grips first (:func:`.contact_model._fit_jaws`) and select a
            non-antipodal one only where no antipodal one is usable (half of
            ``unreachable_penalty`` on the others' eq. (9) error, so a usable non-antipodal
            grasp still beats an unusable antipodal one); False: the learned ranking alone, as
            the paper.
        polish: one batched Gauss-Newton step after the DE generations of each cycle (the
            default settings; False: pure DE, the paper's solver). Ignored with
            ``ik_settings``.
        speed_fraction: the joint commands move at most this fraction (in (0, 1]) of the
            speed the simulated arm sustains (:func:`robot.sustained_joint_speed`: its
            servos' torque limit over the joints' damping, 0.87 / 1.2 rad/s), so that the
            commanded path, which the planners and the guard check, is the path the arm
            takes; None: the datasheet limits the env's targets may move at (2.175 / 2.61
            rad/s; the runs before Dec 24's sixth session), which the arm cannot follow: on
            an approach traced then joint 4 ran 0.2-0.3 rad behind its command, the jaws
            left the checked path and struck the object and the person's hand.
        seed: seeds the IK's evolution.
    """

    def __init__(
        self,
        env_or_spec,
        n_hypotheses: int = 20,
        delta_w: float = 2.0,
        delta_c: float = 0.2,
        a: float = DEFAULT_A,
        ik: str = "de",
        ik_settings: IKSettings | None = None,
        extrapolate: bool = True,
        lead: float = 0.1,
        generator: GraspGenerator | None = None,
        settle_time: float = 0.3,
        approach_time: float = 1.0,
        grasp_tolerance: tuple[float, float] = (0.025, math.radians(20.0)),
        grip_tolerance: tuple[float, float] = (0.012, math.radians(15.0)),
        unreachable_penalty: float = 5.0,
        collision_margin: float = 0.005,
        collision_penalty: float = 10.0,
        global_planner: str = "roadmap",
        global_planning_time: float = 0.5,
        planner_margin: float = 0.0,
        replan_interval: float = 0.5,
        permit_grasp: bool = True,
        grip_settle_time: float = 0.1,
        regrasp_distance: float = 0.04,
        grip_width_tolerance: float = 0.012,
        jaw_symmetry: bool = True,
        feasibility: bool = True,
        person_margin: float = 0.02,
        antipodal: bool = True,
        polish: bool = True,
        speed_fraction: float | None = 0.9,
        seed: int = 0,
    ) -> None:
        if not (isinstance(n_hypotheses, int | np.integer) and n_hypotheses >= 1):
            raise InvalidArgumentError(f"n_hypotheses must be an int >= 1, got {n_hypotheses!r}")
        if not (isinstance(delta_w, int | float) and (delta_w >= 0)):
            raise InvalidArgumentError(f"delta_w must be a number >= 0 (or inf), got {delta_w!r}")
        self.delta_c = check_threshold("delta_c", delta_c, 0.0, 10.0)
        if self.delta_c == 0:
            raise InvalidArgumentError("delta_c must be > 0 rad^2 (paper: 0.2)")
        if ik not in IK_METHODS:
            raise InvalidArgumentError(f"unknown ik {ik!r}; valid: {', '.join(IK_METHODS)}")
        if global_planner not in GLOBAL_PLANNERS:
            raise InvalidArgumentError(
                f"unknown global_planner {global_planner!r}; valid: {', '.join(GLOBAL_PLANNERS)}"
            )
        self.env = _base_env(env_or_spec)
        if self.env.control != "delta":
            raise InvalidArgumentError(
                "GraspPlannerPolicy drives the env's joint targets by deltas: make the env with "
                "control='delta' (the default)"
            )
        self.n_hypotheses = int(n_hypotheses)
        self.delta_w = float(delta_w)
        self.a = check_threshold("a", a, 0.0, 1.0)
        self.ik_method = ik
        self.extrapolate = bool(extrapolate)
        self.lead = check_threshold("lead", lead, 0.0, 1.0)
        self.settle_time = check_threshold("settle_time", settle_time)
        self.approach_time = check_threshold("approach_time", approach_time, 0.05)
        self.grasp_tolerance = tuple(float(t) for t in grasp_tolerance)
        self.grip_tolerance = tuple(float(t) for t in grip_tolerance)
        self.unreachable_penalty = check_threshold("unreachable_penalty", unreachable_penalty)
        self.collision_penalty = float(collision_penalty)
        self.dt = self.env.dt
        self._action_step = robot.MAX_JOINT_SPEED * self.dt  # (7,) rad: the env's action unit
        if speed_fraction is None:
            self.speed_fraction = None
            self.max_step = self._action_step
        else:
            if not (isinstance(speed_fraction, int | float) and 0.0 < speed_fraction <= 1.0):
                raise InvalidArgumentError(
                    f"speed_fraction must be a number in (0, 1] or None, got {speed_fraction!r}"
                )
            self.speed_fraction = float(speed_fraction)
            sustained = robot.sustained_joint_speed(self.env.model)
            speed = np.minimum(robot.MAX_JOINT_SPEED, self.speed_fraction * sustained)
            self.max_step = speed * self.dt  # (7,) rad per control cycle
        self.kinematics = self.env.arm_kinematics()
        self.low, self.high = self.kinematics.joint_limits.T
        self.generator = generator if generator is not None else default_generator()
        settings = ik_settings or IKSettings(
            a=self.a, collision_margin=collision_margin, collision_penalty=collision_penalty,
            population=8, max_generations=2, polish_steps=1 if polish else 0,
        )  # fmt: skip
        self.ik_settings = settings
        self.seed = seed
        self.global_planner = global_planner
        self.global_planning_time = float(global_planning_time)
        self.planner_margin = check_threshold("planner_margin", planner_margin, 0.0, 0.1)
        self.replan_interval = check_threshold("replan_interval", replan_interval, 0.0, 10.0)
        self.collision_margin = float(collision_margin)
        self.permit_grasp = bool(permit_grasp)
        self.grip_settle_time = check_threshold(
            "grip_settle_time", grip_settle_time, 0.0, CLOSE_TIMEOUT
        )  # must fit in the close
        if not (isinstance(regrasp_distance, int | float) and regrasp_distance > 0):
            raise InvalidArgumentError(
                f"regrasp_distance must be a number > 0 m (or inf), got {regrasp_distance!r}"
            )
        self.regrasp_distance = float(regrasp_distance)
        if not (isinstance(grip_width_tolerance, int | float) and grip_width_tolerance > 0):
            raise InvalidArgumentError(
                f"grip_width_tolerance must be a number > 0 m (or inf), got "
                f"{grip_width_tolerance!r}"
            )
        self.grip_width_tolerance = float(grip_width_tolerance)
        # the tracker reports a pose captured after the hold began this long after it began
        self._anchor_delay = self.env.tracker_latency + 2.0 / self.env.tracker_hz
        self.jaw_symmetry = bool(jaw_symmetry)
        self.feasibility = bool(feasibility)
        self.person_margin = check_threshold("person_margin", person_margin, 0.0, 0.5)
        self.antipodal = bool(antipodal)
        self.feasibility_report = None
        self.checker = None
        self.hypotheses: GraspHypotheses | None = None
        self.reset()

    # ------------------------------------------------------------------ episode set-up
    def reset(self, obs: dict | None = None, info: dict | None = None) -> None:
        """Start an episode: after ``env.reset``, with its observation and info (the info's
        ``object_scan`` gives the cloud the grasps are generated on, Algorithm 1 steps 1-4)."""
        self.records: list[CycleRecord] = []
        self._enter("track")
        self.switches = 0
        self.aborts = 0
        self.guard_stops = 0  # cycles whose step towards the grip goal was refused
        self.regrasps = 0
        self.grip_rejections = 0
        self.ik_calls = 0
        self.path: np.ndarray | None = None
        self.path_index = 0
        self.command: np.ndarray | None = None
        self.ik_state = None
        self.grip_state = None
        self._grip_q: np.ndarray | None = None  # (m, 7) the grasp's joint solutions
        self.last_solution: np.ndarray | None = None
        self.last_errors: np.ndarray | None = None
        self.last_tool: np.ndarray | None = None  # (N, 7) FK of each approach solution
        self.flipped: np.ndarray | None = None  # (N,) bool: follow the jaw-symmetric copy
        self.rejected: np.ndarray | None = None  # (N,) bool: its grip was rejected
        self.selector = HysteresisSelector(self.delta_w if math.isfinite(self.delta_w) else 0.0)
        self._track_history: list[tuple[float, np.ndarray]] = []
        self._time = 0.0
        self._replan_after = 0.0  # s: no PRM query before this time (after a failed one)
        self._replanning = False  # the last PRM query failed and its switch is not over
        if obs is None:
            return
        if info is None or "object_scan" not in info or info["object_scan"] is None:
            raise InvalidArgumentError(
                "reset needs the env's reset info with 'object_scan' (make the env with "
                "scan_on_reset=True)"
            )
        scan = info["object_scan"]
        features = scan_features(scan)
        tracked = np.asarray(obs["desired_goal"], dtype=float)
        self.checker = self.env.collision_checker(scan.points)
        if self.feasibility:
            ranked = self.generator.generate(features, None, antipodal=self.antipodal)
            hypotheses, self.feasibility_report = executable_hypotheses(
                ranked,
                self.n_hypotheses,
                self.kinematics,
                self.checker,
                person_margin=self.person_margin,
            )
            self.antipodal_fallback = self.generator.antipodal_fallback
        else:
            hypotheses = self.generator.generate(features, self.n_hypotheses,
                                                 antipodal=self.antipodal)  # fmt: skip
            self.feasibility_report = None
            self.antipodal_fallback = self.generator.antipodal_fallback
        self.hypotheses = hypotheses.with_reference(tracked)
        self._antipodal = self.hypotheses.antipodal_mask()  # (N,)
        self.de = DifferentialEvolutionIK(self.kinematics, self.checker, self.ik_settings,
                                          seed=self.seed)  # fmt: skip
        self.jacobian = (
            JacobianIK(self.kinematics, self.checker, a=self.a) if self.ik_method == "jacobian"
            else None
        )  # fmt: skip
        self.local = LocalPlanner(self.checker, self.max_step, margin=self.planner_margin)
        if self.global_planner == "ompl":
            self.prm = PRMPlanner(
                self.checker, self.kinematics.joint_limits, self.global_planning_time,
                margin=self.planner_margin,
            )  # fmt: skip
        else:
            self.prm = RoadmapPlanner(
                self.checker, self.kinematics.joint_limits, margin=self.planner_margin,
                seed=self.seed,
            )  # fmt: skip
        self.command = np.clip(obs["observation"][OBS_SLICES["joint_angles"]], self.low, self.high)
        self.flipped = np.zeros(len(self.hypotheses), dtype=bool)
        self.rejected = np.zeros(len(self.hypotheses), dtype=bool)

    # ------------------------------------------------------------------ Algorithm 1
    def act(self, obs: dict, info: dict | None = None) -> np.ndarray:
        """The action ``(9,)`` for this cycle (the observation is all it uses; ``info`` is
        accepted for the benchmark runner's interface and ignored)."""
        if self.hypotheses is None or self.command is None:
            raise InvalidArgumentError("call reset(obs, info) with the env's reset output first")
        start = time.perf_counter()
        observation = obs["observation"]
        age = float(observation[OBS_SLICES["tracked_pose_age"]][0])
        tracked = np.asarray(obs["desired_goal"], dtype=float)
        object_pose = self._object_estimate(tracked, age)
        tool = np.asarray(obs["achieved_goal"], dtype=float)
        opening = float(observation[OBS_SLICES["gripper_opening"]][0])
        self._time += self.dt
        self.phase_time += self.dt
        record = CycleRecord(time=self._time, phase=self.phase, switch=False, changed=False,
                             ik_seconds=0.0)  # fmt: skip
        gripper, release = 1.0, -1.0
        if self.phase == "track":
            goal = self._track_cycle(object_pose, tool, record)
        elif self.phase == "approach":
            goal = self._approach_cycle(object_pose, tool, record)
        elif self.phase == "close":
            goal = self._grip_goal(object_pose, 1.0, record)
            gripper = -1.0
            still = abs(opening - self._last_opening) <= GRIP_STILL
            self._grip_still = self._grip_still + self.dt if still else 0.0
            self._last_opening = opening
            holds = opening > CLOSED_ON_NOTHING
            settled = self._grip_still >= self.grip_settle_time
            if holds and settled and self._expected_width(opening):
                # the jaws squeeze the object: ask the person to let go, stop following it
                self._enter("hold")
                goal, release = self.command.copy(), 1.0
            elif (holds and settled) or self.phase_time > CLOSE_TIMEOUT:
                # closed off the expected width (caught askew or by a corner), never settled
                # (one finger pushing the object around) or on nothing: the person still
                # holds it; open, back out and track again, this trajectory marked as failed
                if holds:
                    self.grip_rejections += 1
                    self.rejected[self.selector.current] = True
                self._enter("retreat")
                gripper = 1.0
        elif self.phase == "retreat":
            goal = self._retreat_cycle(object_pose, record)
        else:  # hold: keep the arm still with the object in the closed gripper
            goal = self.command.copy()
            gripper, release = -1.0, 1.0
            record.update(planner="hold")
            if self._person_still_holds(tracked):
                self.regrasps += 1
                self._enter("retreat")
        if record["phase"] in GUARDED_PHASES:
            # the grip goal is an IK solution per cycle: a step towards it (another branch, a
            # jump of the tracked pose) may cut through the person's hand, which the IK's
            # penalty sees only at the goal; so the step is checked as the local planner's,
            # the object not an obstacle
            goal, blocked = self.local.step(self.command, goal, object_pose, opening,
                                            touch_object=True)  # fmt: skip
            record["blocked"] = blocked
            self.guard_stops += int(blocked)
        step = np.clip(goal - self.command, -self.max_step, self.max_step)
        command = np.clip(self.command + step, self.low, self.high)
        action = (command - self.command) / self._action_step  # in the env's units
        self.command = command
        record["cycle_seconds"] = time.perf_counter() - start
        record["ik_calls"] = self.ik_calls
        self.records.append(record)
        return np.concatenate([action, [gripper, release]]).astype(np.float32)

    def _object_estimate(self, tracked: np.ndarray, age: float) -> np.ndarray:
        """The tracked pose, or (``extrapolate``) its constant-velocity prediction for now +
        ``lead`` from the last two tracker updates (capture times ``now - age``)."""
        capture = self._time - age
        history = self._track_history
        if not history or not np.array_equal(history[-1][1], tracked):
            history.append((capture, tracked.copy()))
            del history[:-2]
        if not self.extrapolate or len(history) < 2:
            return tracked
        (t0, p0), (t1, p1) = history
        if t1 - t0 < 1e-6:
            return tracked
        change = geometry.pose_change(p0, p1)
        scale = (self._time + self.lead - t1) / (t1 - t0)
        scale = min(scale, 3.0)  # never extrapolate further than three tracker periods
        return geometry.compose(p1, geometry.scale_change(change, scale))

    def _solve(self, targets, openings, arm_only, object_pose, warm, seeds=None):
        self.ik_calls += 1
        if self.jacobian is not None:
            result = self.jacobian.solve(targets, self.command, object_pose, openings)
            penalty = np.where(result.collides, self.collision_penalty, 0.0)
            return result, result.error + penalty
        result = self.de.solve(targets, self.command, object_pose, openings, arm_only,
                               warm=warm, seeds=seeds)  # fmt: skip
        return result, result.error + np.where(result.collides, self.collision_penalty, 0.0)

    def _track_cycle(self, object_pose: np.ndarray, tool: np.ndarray, record: dict) -> np.ndarray:
        hyp = self.hypotheses
        n, m = hyp.local.shape[:2]
        world = self._world(object_pose, tool)  # eqs. (4)-(6): (N, m, 7)
        arm_only = np.zeros((n, m), dtype=bool)
        arm_only[:, -1] = True
        t0 = time.perf_counter()
        seeds = None
        if self.last_solution is not None:  # each waypoint also tries its previous solution
            seeds = self.last_solution.reshape(n * m, 1, 7)
        result, eps = self._solve(
            world.reshape(-1, 7), hyp.openings.reshape(-1), arm_only.reshape(-1), object_pose,
            self.ik_state, seeds,
        )  # fmt: skip
        record["ik_seconds"] = time.perf_counter() - t0
        self.ik_state = result.state
        solutions = result.q.reshape(n, m, 7)
        self.last_solution = solutions
        self.last_tool = result.tool.reshape(n, m, 7)[:, 0]
        paper_errors = eps.reshape(n, m).mean(axis=1)  # eq. (9)
        grip_tool = result.tool.reshape(n, m, 7)[:, -1]
        executable = (
            (geometry.position_error(grip_tool, world[:, -1]) < self.grip_tolerance[0])
            & (geometry.rotation_error(grip_tool, world[:, -1]) < self.grip_tolerance[1])
            & ~result.collides.reshape(n, m)[:, -1]
        )
        usable = executable & ~self.rejected
        errors = paper_errors + np.where(usable, 0.0, self.unreachable_penalty)
        if self.antipodal:  # the jaws' far face unseen: only where no antipodal one is usable
            errors += np.where(self._antipodal, 0.0, 0.5 * self.unreachable_penalty)
        self.last_errors = errors
        if math.isfinite(self.delta_w) or self.selector.current is None:
            r, changed = self.selector.select(errors)  # eq. (10)
        else:
            r, changed = self.selector.current, False
        goal = solutions[r, 0]  # c_1r
        record.update(current=r, next_best=self.selector.next_best(errors),
                      error=float(paper_errors[r]), best_error=float(paper_errors.min()),
                      selection_error=float(errors[r]), executable=bool(executable[r]),
                      changed=changed,
                      task_error=float(result.error.reshape(n, m)[r, 0]))  # fmt: skip
        opening = float(hyp.openings[r, 0])
        person = True
        if self.path is not None and not changed:
            planner = "path"
            self.path[-1] = goal  # the object moved: re-target the path's end
            nxt = self._follow_path()
        elif (use_global_planner(self.command, goal, self.delta_c)  # eq. (11)
              and self._time >= self._replan_after):  # fmt: skip
            planner = "global"
            plan = self.prm.plan(self.command, goal, object_pose, opening, person)
            if not self._replanning:  # a retry after a failed plan is the same switch
                record["switch"] = True
                self.switches += 1
            self._replanning = plan.path is None
            if plan.path is None:  # the PRM is not real-time: local steps for a while
                self._replan_after = self._time + self.replan_interval
            if plan.path is not None:
                self.path = densify(plan.path, 0.05)
                self.path_index = 0
                nxt = self._follow_path()
            else:  # no collision-free path yet: a local step, replan next cycle
                self.path = None
                nxt, _ = self.local.step(self.command, goal, object_pose, opening, person)
            record["plan_method"] = plan.method
            record["plan_seconds"] = plan.seconds
        else:
            planner = "local"
            self.path = None
            if not use_global_planner(self.command, goal, self.delta_c):
                self._replanning = False
            nxt, _ = self.local.step(self.command, goal, object_pose, opening, person)
        record["planner"] = planner
        # permission to grasp: the tool has stayed at the approach waypoint
        approach = world[r, 0]
        within = (
            geometry.position_error(tool, approach) < self.grasp_tolerance[0]
            and geometry.rotation_error(tool, approach) < self.grasp_tolerance[1]
            and not result.collides.reshape(n, m)[r].any()
            and executable[r]
        )
        self.settled = self.settled + self.dt if within else 0.0
        if self.permit_grasp and self.settled >= self.settle_time and self.path is None:
            self._enter("approach")
            self.grip_state = None
            self._grip_q = solutions[r]
        return nxt

    def _local(self) -> np.ndarray:
        """``(N, m, 7)`` the trajectories in the object frame, each in its followed jaw
        orientation (:attr:`flipped`)."""
        local = self.hypotheses.local
        if self.flipped is None or not self.flipped.any():
            return local
        return np.where(self.flipped[:, None, None], geometry.compose(local, _JAW_FLIP), local)

    def _world(self, object_pose: np.ndarray, tool: np.ndarray) -> np.ndarray:
        """Eqs. (4)-(6) for the object at ``object_pose``, after choosing per trajectory the
        jaw orientation nearer to its last IK solution (the current tool at the start)."""
        world = self.hypotheses.world(object_pose)  # (N, m, 7) as generated
        if not self.jaw_symmetry:
            return world
        reference = self.last_tool if self.last_tool is not None else tool[None]
        turned = geometry.compose(world[:, 0], _JAW_FLIP)
        self.flipped = geometry.rotation_error(turned, reference) < geometry.rotation_error(
            world[:, 0], reference
        )
        return np.where(self.flipped[:, None, None], geometry.compose(world, _JAW_FLIP), world)

    def _follow_path(self) -> np.ndarray:
        """Advance along the global path by at most ``max_step`` per joint this cycle."""
        path = self.path
        q = self.command.copy()
        budget = 1.0  # fraction of this cycle's joint-speed budget still unused
        while self.path_index < len(path) and budget > 1e-6:
            target = path[self.path_index]
            need = np.max(np.abs(target - q) / self.max_step)
            if need <= budget:
                q = target.copy()
                budget -= need
                self.path_index += 1
            else:
                q = q + (target - q) * (budget / need)
                budget = 0.0
        if self.path_index >= len(path):
            self.path = None
        return q

    def _grip_goal(self, object_pose: np.ndarray, fraction: float, record: dict) -> np.ndarray:
        """Joint goal for the current trajectory at ``fraction`` of the way from the approach
        (0) to the grip waypoint (1), relative to the moving object."""
        hyp = self.hypotheses
        r = self.selector.current
        local = self._local()
        grip_local = local[r, -1]
        distance = geometry.position_error(local[r, 0], grip_local)
        target_local = backed_off(grip_local, distance * (1.0 - fraction))
        target = geometry.compose(object_pose, target_local)
        t0 = time.perf_counter()
        seeds = self._grip_q[None, :, :] if self._grip_q is not None else None
        result, eps = self._solve(
            target[None], np.array([hyp.openings[r, 0]]), np.array([True]), object_pose,
            self.grip_state, seeds,
        )  # fmt: skip
        record["ik_seconds"] = time.perf_counter() - t0
        self.grip_state = result.state
        record.update(current=r, planner="grasp", error=float(eps[0]),
                      task_error=float(result.error[0]))  # fmt: skip
        return result.q[0]

    def _approach_cycle(self, object_pose, tool, record) -> np.ndarray:
        """Approach along the min-jerk profile; close once the tool is at the grip waypoint
        (``grip_tolerance``), or give up after ``approach_time + 1.5`` s and back out (closing
        where the arm could not follow would pinch the object's edge or nothing)."""
        fraction = float(min_jerk(np.array(min(self.phase_time / self.approach_time, 1.0))))
        goal = self._grip_goal(object_pose, fraction, record)
        if self.phase_time >= self.approach_time:
            grip = geometry.compose(object_pose, self._local()[self.selector.current, -1])
            at_grip = (
                geometry.position_error(tool, grip) < self.grip_tolerance[0]
                and geometry.rotation_error(tool, grip) < self.grip_tolerance[1]
            )
            if at_grip:
                self._enter("close")
            elif self.phase_time >= self.approach_time + 1.5:
                self.aborts += 1
                self._enter("retreat")
        return goal

    def _retreat_cycle(self, object_pose, record) -> np.ndarray:
        """Back out along the grasp trajectory (grip to approach waypoint, relative to the
        moving object, gripper open) over ``approach_time``, then track again: the way in was
        free of the person's hand, a direct return to tracking from between the jaws need not
        be (development runs, seeds 3 and 4, before this was added: 2 of the 9 trials with a
        rejected grip ended touching the person's hand; after it: 0 of 6)."""
        if self.selector.current is None:  # nothing was followed: nothing to back out of
            self._enter("track")
            return self.command.copy()
        done = min(self.phase_time / self.approach_time, 1.0)
        goal = self._grip_goal(object_pose, 1.0 - float(min_jerk(np.array(done))), record)
        record["planner"] = "retreat"
        if done >= 1.0:
            self._enter("track")
            self.selector.reset()
        return goal

    def _expected_width(self, opening: float) -> bool:
        """Did the gripper close (``opening``, m) to within ``grip_width_tolerance`` of the
        current trajectory's expected width? Wider than expected counts only for an antipodal
        grip (both jaw faces seen in the scan); otherwise the far side was never seen and
        the object may be wider than the visible slab (traced: on a bar whose scan showed no
        antipodal grip, fallback grips expected 1.4-4 mm and closed at 24-46 mm)."""
        expected = float(self.hypotheses.openings[self.selector.current, -1])
        if opening < expected - self.grip_width_tolerance:
            return False
        both_faces_seen = self.antipodal and bool(self._antipodal[self.selector.current])
        return not both_faces_seen or opening <= expected + self.grip_width_tolerance

    def _person_still_holds(self, tracked: np.ndarray) -> bool:
        """While the arm holds still: has the tracked object (``(7,)``, as the tracker reports
        it, not extrapolated) moved more than ``regrasp_distance`` from the first pose the
        tracker captured after the hold began? Then the person still moves it."""
        if self.phase_time < self._anchor_delay:
            return False
        if self._hold_anchor is None:
            self._hold_anchor = tracked[4:].copy()
            return False
        return float(np.linalg.norm(tracked[4:] - self._hold_anchor)) > self.regrasp_distance

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self.phase_time = 0.0
        self.settled = 0.0
        self._grip_still = 0.0
        self._last_opening = math.inf
        self._hold_anchor = None
        if phase == "track":
            self.ik_state = None

    # ------------------------------------------------------------------ reporting
    def summary(self) -> dict[str, Any]:
        """Switches (global plans, eq. 11), trajectory changes (eq. 10), mean task-space error
        of the followed trajectory while tracking, IK calls, cycle time statistics (s), and
        ``final_phase``: where Algorithm 1 was at the last cycle (``track``, ``approach``,
        ``close``, ``hold``, ``retreat``; for a failed episode, where it failed).
        ``cycle_ms_*`` cover every cycle (a closed gripper's ``hold`` cycles cost almost
        nothing); ``track_cycle_ms_median`` only the ``track`` cycles, Algorithm 1 proper
        (hypothesis update, IK for all N, selection and planning). ``global_queries``: global
        planner calls; ``global_roadmap_queries`` those whose straight segment was blocked (a
        roadmap was built), ``global_plan_ms_max`` the longest of them (None: none).
        ``guard_stops``: cycles of the approach, close or retreat whose step towards the IK goal
        was refused at the person's hand or the table."""
        track = [r for r in self.records if r["phase"] == "track" and "error" in r]
        cycle = np.array([r["cycle_seconds"] for r in self.records]) if self.records else None
        tracking = [r["cycle_seconds"] for r in self.records if r["phase"] == "track"]
        plans = [r for r in self.records if "plan_method" in r]
        roadmap = [r["plan_seconds"] for r in plans if r["plan_method"] != "direct"]
        return {
            "switches": self.switches,
            "changes": self.selector.changes,
            "task_error": float(np.mean([r["error"] for r in track])) if track else None,
            "ik_calls": self.ik_calls,
            "aborted_approaches": self.aborts,
            "guard_stops": self.guard_stops,
            "regrasps": self.regrasps,
            "grip_rejections": self.grip_rejections,
            "antipodal_fallback": bool(getattr(self, "antipodal_fallback", False)),
            "feasible_hypotheses": None
            if self.feasibility_report is None
            else self.feasibility_report.feasible,
            "cycles": len(self.records),
            "final_phase": self.records[-1]["phase"] if self.records else None,
            "cycle_ms_median": None if cycle is None else 1e3 * float(np.median(cycle)),
            "cycle_ms_mean": None if cycle is None else 1e3 * float(np.mean(cycle)),
            "track_cycles": len(tracking),
            "track_cycle_ms_median": 1e3 * float(np.median(tracking)) if tracking else None,
            "global_queries": len(plans),
            "global_roadmap_queries": len(roadmap),
            "global_plan_ms_max": 1e3 * max(roadmap) if roadmap else None,
        }

    def markers(self) -> list[tuple[np.ndarray, str]]:
        """Fig. 6's frames: ``(grip pose (7,) world, role)`` per trajectory, role ``current``
        (drawn red), ``next`` (blue) or ``other`` (grey), at the last object estimate."""
        if self.hypotheses is None or not self._track_history:
            return []
        pose = self._track_history[-1][1]
        world = geometry.compose(pose, self._local()[:, -1])  # = hypotheses.world(pose)
        r = self.selector.current
        nxt = self.selector.next_best(self.last_errors) if self.last_errors is not None else None
        roles = [
            "current" if j == r else "next" if j == nxt else "other" for j in range(len(world))
        ]
        return list(zip(world, roles, strict=True))


def _base_env(env_or_spec) -> HandoverEnv:
    if isinstance(env_or_spec, gym.Env):
        base = env_or_spec.unwrapped
    elif isinstance(env_or_spec, gym.envs.registration.EnvSpec):
        base = gym.make(env_or_spec).unwrapped
    elif isinstance(env_or_spec, dict):
        base = gym.make("kopt_gym/Handover-v0", **env_or_spec).unwrapped
    else:
        raise InvalidArgumentError(
            "env_or_spec must be a Handover-v0 env, its EnvSpec or its keyword arguments (dict)"
        )
    if not isinstance(base, HandoverEnv):
        raise InvalidArgumentError("GraspPlannerPolicy needs a kopt_gym/Handover-v0 env")
    return base
