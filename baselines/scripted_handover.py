"""The scripted reference policy of Handover-v0: a fixed top grasp, tracked with Jacobian IK.

It cheats on perception on purpose (it reads the **true** object pose from ``info``), so it shows
that the env can be solved and gives the grasp planner of the next issue a baseline that
isolates planning from tracking. Per object it knows one top grasp (:data:`TOP_GRASPS`): the tool
points down the object's axis, the jaws close across the object's y axis (its narrow side; the
person's fingers are on its x sides), the tool centre 35 mm below the object's top. Either of the
two jaw directions (turned by pi about the object's axis) is used, whichever the wrist is nearer.

Phases, every control step:

1. ``track``: follow the pre-grasp, ``pregrasp_distance`` back along the approach axis (above the
   object), with differential IK (mink: a frame task on the tool site, a posture task towards the
   ready posture, joint-position and Franka's joint-velocity limits, solved as a QP by daqp).
2. ``approach``: once the tool has stayed within ``tolerance`` of the pre-grasp for
   ``settle_time``, move down to the grasp over ``approach_time`` (minimum-jerk), still relative to
   the moving object.
3. ``close``: close the gripper while following the grasp; as soon as both fingers touch the
   object, set the release flag.
4. ``hold``: after the person lets go, keep the object and lift it 5 cm.

If the tool loses the pre-grasp or grasp by more than ``abort_distance`` before the fingers close,
the policy falls back to ``track``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from kopt_gym import geometry
from kopt_gym.envs.handover import robot
from kopt_gym.envs.handover.env import CONTROL_MODES, OBS_SLICES, HandoverEnv
from kopt_gym.envs.handover.motions import min_jerk
from kopt_gym.envs.handover.objects import HANDOVER_OBJECTS, HandoverObject
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.optional import require

__all__ = ["TopGrasp", "TOP_GRASPS", "top_grasp_poses", "ScriptedHandoverPolicy"]

GRASP_DEPTH = 0.035  # m, tool centre below the object's top (pads reach 35 mm further down)
LIFT = 0.05  # m, lift after the release
# m from the pre-grasp within which the tracked target is the pre-grasp itself (staging off)
STAGING_START = 0.05


@dataclasses.dataclass(frozen=True)
class TopGrasp:
    """A top grasp in the object's body frame: tool centre at ``(x, 0, top - GRASP_DEPTH)``."""

    x: float = 0.0  # m, along the object's x axis (the jug's body and the toy's upper brick)

    def tool_poses(self, obj: HandoverObject) -> np.ndarray:
        """The two tool poses ``(2, 7)`` in the object frame (jaw axis +y and -y)."""
        centre = [self.x, 0.0, obj.half_extents[2] - GRASP_DEPTH]
        # tool z = -object z; tool y = +-object y: rotations by pi about y and about x
        return np.array([[0.0, 0.0, 1.0, 0.0, *centre], [0.0, 1.0, 0.0, 0.0, *centre]])


TOP_GRASPS: dict[str, TopGrasp] = {name: TopGrasp() for name in HANDOVER_OBJECTS}
TOP_GRASPS["blue_jug"] = TopGrasp(x=-0.007)  # the body's axis, away from the handle
TOP_GRASPS["lego_toy"] = TopGrasp(x=-0.024)  # the upper brick


def top_grasp_poses(object_name: str) -> np.ndarray:
    """The object's two top-grasp tool poses ``(2, 7)`` in its body frame."""
    if object_name not in TOP_GRASPS:
        raise InvalidArgumentError(
            f"no scripted grasp for {object_name!r}; objects: {', '.join(TOP_GRASPS)}"
        )
    return TOP_GRASPS[object_name].tool_poses(HANDOVER_OBJECTS[object_name])


class ScriptedHandoverPolicy:
    """Scripted handover with the true object pose and differential IK (see the module doc).

    Args:
        env: a Handover-v0 env (wrapped or not); its object, control mode and step are read.
        pregrasp_distance: m back from the grasp along the approach axis.
        tolerance: ``(m, rad)`` the tool must stay within of the pre-grasp to start approaching.
        settle_time: s within tolerance before approaching.
        approach_time: s from pre-grasp to grasp.
        abort_distance: m from the target that sends the policy back to tracking.
        ik_iterations: differential-IK iterations per control step.
        lead: s the targets are extrapolated ahead along the object's velocity (finite
            differences of the true pose), to make up for the position servos' lag.
        staging_distance: m further back along the approach axis the tracked target sits
            while the tool is far from the pre-grasp (the excess of that distance over 5 cm,
            capped here), so the arm comes in from behind the pre-grasp instead of sweeping a
            finger through the object on its way there; 0: straight to the pre-grasp.
    """

    def __init__(
        self,
        env,
        pregrasp_distance: float = 0.10,
        tolerance: tuple[float, float] = (0.015, math.radians(10.0)),
        settle_time: float = 0.5,
        approach_time: float = 1.0,
        abort_distance: float = 0.05,
        ik_iterations: int = 2,
        lead: float = 0.1,
        staging_distance: float = 0.1,
    ) -> None:
        mink = require("mink", needed_by="ScriptedHandoverPolicy", extra="baselines")
        base = env.unwrapped
        if not isinstance(base, HandoverEnv):
            raise InvalidArgumentError("ScriptedHandoverPolicy needs a kopt_gym/Handover-v0 env")
        if base.control not in CONTROL_MODES:  # pragma: no cover - the env validates it
            raise InvalidArgumentError(f"unknown control mode {base.control!r}")
        for name, value in (
            ("pregrasp_distance", pregrasp_distance),
            ("settle_time", settle_time),
            ("approach_time", approach_time),
            ("abort_distance", abort_distance),
        ):
            if not (math.isfinite(value) and value > 0):
                raise InvalidArgumentError(f"{name} must be a finite number > 0")
        if int(ik_iterations) != ik_iterations or ik_iterations < 1:
            raise InvalidArgumentError("ik_iterations must be an int >= 1")
        self._mink = mink
        self.env = base
        self.grasps = top_grasp_poses(base.object_name)  # (2, 7) object frame
        self.pregrasp_distance = float(pregrasp_distance)
        self.tolerance = tuple(float(t) for t in tolerance)
        self.settle_time = float(settle_time)
        self.approach_time = float(approach_time)
        self.abort_distance = float(abort_distance)
        self.ik_iterations = int(ik_iterations)
        if not (math.isfinite(lead) and 0 <= lead <= 1):
            raise InvalidArgumentError("lead must be in [0, 1] s")
        self.lead = float(lead)
        if not (math.isfinite(staging_distance) and staging_distance >= 0):
            raise InvalidArgumentError("staging_distance must be a finite number >= 0 m")
        self.staging_distance = float(staging_distance)
        self.dt = base.dt
        self.max_step = robot.MAX_JOINT_SPEED * base.dt
        self.joint_low, self.joint_high = base.joint_limits.T
        self.base_inverse = geometry.inverse(base.arm_kinematics().base_pose)

        self.model = robot.panda_model()  # the arm alone, base at its origin
        self.configuration = mink.Configuration(self.model)
        self.tool_task = mink.FrameTask(
            robot.TOOL_SITE, "site", position_cost=1.0, orientation_cost=0.5, lm_damping=1e-3
        )
        self.posture_task = mink.PostureTask(self.model, cost=1e-3)
        velocities = {
            name: float(speed)
            for name, speed in zip(robot.ARM_JOINTS, robot.MAX_JOINT_SPEED, strict=True)
        }
        self.limits = [
            mink.ConfigurationLimit(self.model),
            mink.VelocityLimit(self.model, velocities),
        ]
        self.reset()

    def reset(self, obs: dict | None = None, info: dict | None = None) -> None:
        """Start an episode (call after ``env.reset``; with no arguments, before the first)."""
        self.phase = "track"
        self.phase_time = 0.0
        self.settled = 0.0
        self.grasp_index: int | None = None
        self.command: np.ndarray | None = None
        self.hold_pose: np.ndarray | None = None
        self.history: list[str] = []
        self.previous_pose: np.ndarray | None = None
        if obs is not None:
            self._start(obs)

    def _start(self, obs: dict) -> None:
        joints = obs["observation"][OBS_SLICES["joint_angles"]].copy()
        self.command = np.clip(joints, self.joint_low, self.joint_high)
        q = np.zeros(self.model.nq)
        q[:7] = self.command
        q[7:9] = robot.MAX_OPENING / 2
        self.configuration.update(q)
        posture = q.copy()
        posture[:7] = robot.HOME_QPOS
        self.posture_task.set_target(posture)

    # ------------------------------------------------------------------ policy
    def act(self, obs: dict, info: dict) -> np.ndarray:
        """The action (9,) for this step, from the observation and the env's info."""
        if self.command is None:
            self._start(obs)
        object_pose = self._extrapolated(np.asarray(info["object_pose"]))
        tool = np.asarray(info["tool_pose"])
        if self.grasp_index is None or self.phase == "track":
            self.grasp_index = self._nearest_grasp(object_pose, tool)
        grasp = geometry.compose(object_pose, self.grasps[self.grasp_index])
        contacts = info["contacts"]
        both = contacts["left_finger_object"] and contacts["right_finger_object"]
        gripper, release = 1.0, -1.0
        self.phase_time += self.dt

        if info["released"] or self.phase == "hold":
            if self.phase != "hold":
                self._enter("hold")
                self.hold_pose = tool.copy()
                self.hold_pose[6] += LIFT
            target = self.hold_pose
            gripper, release = -1.0, 1.0
        elif self.phase == "close":
            target = grasp
            gripper = -1.0
            if both:
                release = 1.0
            elif self.phase_time > 1.5:  # closed on nothing
                self._enter("track")
        else:
            offset = self.pregrasp_distance
            if self.phase == "approach":
                offset *= 1.0 - float(min_jerk(np.array(self.phase_time / self.approach_time)))
            target = self._backed_off(grasp, offset)
            error = geometry.position_error(tool, target)
            angle = geometry.rotation_error(tool, target)
            if self.phase == "track":
                within = error < self.tolerance[0] and angle < self.tolerance[1]
                self.settled = self.settled + self.dt if within else 0.0
                if self.settled >= self.settle_time:
                    self._enter("approach")
                far = min(self.staging_distance, max(0.0, error - STAGING_START))
                if far > 0:  # staged: further back along the approach axis while far away
                    target = self._backed_off(grasp, offset + far)
            elif error > self.abort_distance:
                self._enter("track")
            elif self.phase_time >= self.approach_time and (
                error < 0.01 or (error < 0.02 and self.phase_time >= self.approach_time + 1.0)
            ):
                self._enter("close")
        q = self._ik(target)
        return self._action(q, gripper, release)

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self.phase_time = 0.0
        self.settled = 0.0
        self.history.append(phase)

    def _extrapolated(self, pose: np.ndarray) -> np.ndarray:
        """The object pose ``lead`` s ahead at its current (finite-difference) velocity."""
        previous, self.previous_pose = self.previous_pose, pose.copy()
        if previous is None or self.lead == 0:
            return pose
        change = geometry.pose_change(previous, pose)  # over one step, object frame
        scale = self.lead / self.dt
        return geometry.compose(pose, geometry.scale_change(change, scale))

    def _nearest_grasp(self, object_pose: np.ndarray, tool: np.ndarray) -> int:
        candidates = geometry.compose(object_pose[None], self.grasps)
        return int(np.argmin(geometry.rotation_error(candidates, tool[None])))

    @staticmethod
    def _backed_off(grasp: np.ndarray, distance: float) -> np.ndarray:
        """The grasp pose moved ``distance`` back along its approach (tool z) axis."""
        return geometry.compose(grasp, np.array([1.0, 0, 0, 0, 0, 0, -distance]))

    def _ik(self, target_world: np.ndarray) -> np.ndarray:
        mink = self._mink
        target = geometry.compose(self.base_inverse, target_world)  # in the arm's base frame
        self.tool_task.set_target(
            mink.SE3.from_rotation_and_translation(mink.SO3(target[:4]), target[4:])
        )
        tasks = [self.tool_task, self.posture_task]
        for _ in range(self.ik_iterations):
            velocity = mink.solve_ik(
                self.configuration, tasks, self.dt, "daqp", damping=1e-3, limits=self.limits
            )
            self.configuration.integrate_inplace(velocity, self.dt / self.ik_iterations)
        return self.configuration.q[:7].copy()

    def _action(self, q: np.ndarray, gripper: float, release: float) -> np.ndarray:
        """Action that moves the env's joint targets towards ``q`` (replicating the env's rate
        limit, so the policy always knows the env's targets)."""
        if self.env.control == "delta":
            delta = np.clip((q - self.command) / self.max_step, -1.0, 1.0)
            self.command = np.clip(self.command + delta * self.max_step, self.joint_low,
                                   self.joint_high)  # fmt: skip
            arm = delta
        else:
            arm = np.clip(
                2.0 * (q - self.joint_low) / (self.joint_high - self.joint_low) - 1, -1, 1
            )
            step = np.clip(q - self.command, -self.max_step, self.max_step)
            self.command = np.clip(self.command + step, self.joint_low, self.joint_high)
        # the IK carries on from what the env will actually command
        qc = self.configuration.q.copy()
        qc[:7] = self.command
        self.configuration.update(qc)
        return np.concatenate([arm, [gripper, release]]).astype(np.float32)
