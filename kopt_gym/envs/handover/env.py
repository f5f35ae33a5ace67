"""Handover-v0: a Franka Panda takes a moving object from a simulated person's hand."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco import MujocoEnv

from kopt_gym import geometry
from kopt_gym.envs.handover import robot
from kopt_gym.envs.handover.arm import ArmCollisionChecker, ArmKinematics, make_arm_checker
from kopt_gym.envs.handover.motions import MOTIONS, MotionParams, min_jerk, object_path
from kopt_gym.envs.handover.objects import check_object
from kopt_gym.envs.handover.scene import (
    ROBOT_PREFIX,
    SCANNER_GEOMGROUP,
    WORLD_FILE,
    build_scene,
    grip_offset,
)
from kopt_gym.envs.validation import reset_options, validated_action
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.scanner import DepthCamera, DepthScan, DepthScanner, orbit_viewpoints
from kopt_gym.tracker import SimulatedTracker, TrackerNoise, resolve_tracker_noise

__all__ = ["HandoverEnv", "OUTCOMES", "OBS_SLICES", "MAX_TRACKER_HZ", "CONTROL_MODES"]

FRAME_SKIP = 16  # physics steps of 1/480 s per control step of 1/30 s
PERSON_SUBSTEPS = 4  # the person's hand (mocap) moves every 4 physics steps (120 Hz)
_CHUNKS = FRAME_SKIP // PERSON_SUBSTEPS
MAX_TRACKER_HZ = 30.0  # one tracked pose per control step at most
CONTROL_MODES = ("delta", "absolute")
OUTCOMES = ("success", "dropped", "collided_person", "collided_table", "timeout")
# Layout of obs["observation"] (23,).
OBS_SLICES = {
    "joint_angles": slice(0, 7),  # rad
    "joint_velocities": slice(7, 14),  # rad/s
    "gripper_opening": slice(14, 15),  # m, distance between the finger pads
    "tracked_object_pose": slice(15, 22),  # [qw qx qy qz x y z], world frame
    "tracked_pose_age": slice(22, 23),  # s since the tracked pose's camera frame
}
DROP_TIME = 0.2  # s without both fingers on the object after the release counts as dropped
DROP_HEIGHT = 0.05  # m the object may sink below its release height before it counts as dropped
RETRACT_DISTANCE = 0.12  # m the person's hand withdraws (along its own -z) after letting go
RETRACT_TIME = 0.8  # s
# Contact kinds of geom pairs.
_ROBOT_TABLE, _ROBOT_PERSON, _LEFT_OBJECT, _RIGHT_OBJECT, _OBJECT_TABLE, _ARM_OBJECT = range(1, 7)
_CONTACT_NAMES = {
    "robot_table": _ROBOT_TABLE,
    "robot_person": _ROBOT_PERSON,
    "left_finger_object": _LEFT_OBJECT,
    "right_finger_object": _RIGHT_OBJECT,
    "object_table": _OBJECT_TABLE,
    "arm_object": _ARM_OBJECT,
}
_RESET_OPTIONS = ("joint_angles",)
DEFAULT_CAMERA_CONFIG = {
    "distance": 1.7,
    "azimuth": -130.0,
    "elevation": -25.0,
    "lookat": np.array([0.35, 0.0, 0.95]),
}


class HandoverEnv(MujocoEnv, utils.EzPickle):
    """A 7-DoF arm with a parallel gripper takes an object that a person moves in front of it.

    ## Description
    The handover set-up of Marturi, Kopicki et al., "Dynamic grasp and trajectory planning for
    moving objects" (sec. 2, 4): a Franka Panda (gymnasium-robotics' assets, gripper stroke cut to
    the paper's 68 mm, see :mod:`kopt_gym.envs.handover.robot`) on a table faces a person who
    holds an object at its bottom (a mocap hand welded to the object) and moves it along a 6-DoF
    path (:mod:`kopt_gym.envs.handover.motions`). The robot sees the object only through a
    simulated tracker at ``tracker_hz`` (the paper measured 7.6 clouds/s) with latency and
    noise (:mod:`kopt_gym.tracker`), and, once per episode, through a partial point cloud that a
    simulated depth camera scans from four viewpoints at reset (sec. 2.2,
    :mod:`kopt_gym.scanner`). To take the object the agent closes the gripper on it and sets the
    release flag (the person's permission to hand over): the person then lets go and withdraws
    the hand, and the robot must keep the object in the gripper for ``hold_seconds``.

    World frame: z up, x from the robot's base towards the person; the base stands on the table
    top (z = 0.75 m) at x = y = 0. Poses are ``[qw qx qy qz x y z]`` (m).

    ## Action Space
    ``Box(-1, 1, (9,), float32)``:
    - ``[0:7]`` arm joint position targets. ``control="delta"``: change of the targets, as a
      fraction of Franka's joint speed limits times the step (2.175 / 2.61 rad/s x 1/30 s).
      ``control="absolute"``: the targets themselves, -1..1 mapped onto each joint's range; the
      targets then move towards them at most at the joint speed limits.
    - ``[7]`` gripper: -1 closed .. 1 fully open (68 mm between the pads).
    - ``[8]`` release flag: > 0 asks the person to let go (obeyed once both fingers touch the
      object).
    Targets are clipped to the joint ranges; values outside [-1, 1] are clipped; NaN, infinite
    or wrongly shaped actions raise :class:`~kopt_gym.errors.InvalidArgumentError`.

    ## Observation Space
    ``Dict`` (a goal env, for HER):
    - ``observation`` ``(23,)``: arm joint angles (7, rad), joint velocities (7, rad/s), gripper
      opening (1, m), **tracked** object pose (7), age of the tracked pose (1, s since the camera
      frame it came from: latency plus the time since the last tracker update). Slices in
      :data:`OBS_SLICES`.
    - ``achieved_goal`` ``(7,)``: the gripper's tool-frame pose (between the finger pads; z along
      the fingers, y along the jaw axis).
    - ``desired_goal`` ``(7,)``: the tracked object pose.
    Values are clipped to finite bounds.

    ## Rewards
    A reaching signal on the goals, batch-safe for HER (:meth:`compute_reward`):
    ``reward_type="sparse"``: -1 while the tool is farther than ``distance_threshold`` (m) from
    the tracked object's centre, else 0; ``"dense"``: minus that distance. The task's outcome is
    ``info["outcome"]`` / ``info["is_success"]``.

    ## Starting State
    The arm at a ready posture (hand above the table, pointing down) plus uniform noise of
    +-``joint_noise`` rad per joint, gripper open; the object at the start of the person's path.
    ``reset(options={"joint_angles": q})`` sets the 7 arm joints instead.

    ## Episode End
    Terminates with ``info["outcome"]``: ``"success"`` when the object has stayed between both
    fingers for ``hold_seconds`` after the person let go; ``"dropped"`` when after the release it
    is out of the gripper for 0.2 s, sinks 5 cm or touches the table; ``"collided_person"`` /
    ``"collided_table"`` at the first contact of any moving robot part with the person's hand or
    forearm / with the table or floor. Truncates with ``"timeout"`` after ``episode_seconds``
    (default 30 s = 900 steps, the length of the paper's trials; the registered
    ``max_episode_steps`` is the same).

    ## Arguments
    - ``object`` (str, ``"can"``): one of :data:`~kopt_gym.envs.handover.objects.HANDOVER_OBJECTS`
      (the paper's ``dishwash``, ``can``, ``coffee_box``, ``blue_jug``, ``big_can``,
      ``lego_toy``, ``bar``; training objects ``wooden_block``, ``train_can``).
    - ``motion`` (str, ``"random"``): one of :data:`~kopt_gym.envs.handover.motions.MOTIONS`.
    - ``speed`` (float, 0.05 m/s) and ``angular_speed`` (float, 0.5 rad/s): the motion's speeds;
      ``motion_params`` (MotionParams or dict): every other setting of the motions.
    - ``tracker_hz`` (float, 7.6): tracker rate, in (0, 30]. ``tracker_latency`` (float or None:
      one tracker period plus one camera frame, 1/hz + 1/30 s). ``tracker_noise``: a preset
      name of :data:`kopt_gym.tracker.PRESETS` (``"none"``, ``"low"``, ``"default"``,
      ``"high"``, ``"legacy"``), a TrackerNoise, a dict of its fields or None (``"default"``:
      a few mm of slowly varying bias, larger along the line of sight, about a degree, rare
      jumps; the paper's tracker is a particle filter on depth clouds about 1 m away). Its
      depth axis runs from the scene's ``track_camera`` to the workspace centre unless the
      caller set ``camera_position`` / ``camera_target``. ``tracker_noise_scale`` (1.0)
      multiplies the error sizes (0 is a perfect tracker).
    - ``control`` (``"delta"`` | ``"absolute"``).
    - ``grasp_force`` (float, 70 N): the force each jaw presses the object with once the gripper
      closes on it, in (0, 140] (the Franka Hand's continuous and maximum force); the jaws move
      at the Hand's 0.05 m/s per finger (see :mod:`~kopt_gym.envs.handover.robot`).
    - ``episode_seconds`` (30.0), ``hold_seconds`` (2.0).
    - ``scan_on_reset`` (True): scan the object at reset (``depth_camera``: a DepthCamera).
    - ``reward_type`` (``"sparse"``), ``distance_threshold`` (0.05 m), ``joint_noise`` (0.05).
    - ``render_mode``, ``width``, ``height``, ``camera_name``, ``default_camera_config``: as in
      Gymnasium's MuJoCo envs (cameras ``overview`` and ``track_camera``).

    ``info``: ``object_pose`` (true), ``tracked_object_pose``, ``tracked_pose_age`` (s),
    ``person_hand_pose``, ``tool_pose``, ``gripper_opening`` (m), ``contacts`` (dict of bools:
    ``robot_table``, ``robot_person``, ``left_finger_object``, ``right_finger_object``,
    ``object_table``, ``arm_object``), ``released`` (the person has let go), ``time`` (s),
    ``is_success``; at the episode's end ``outcome``. ``reset``'s info also holds
    ``object_scan``, the :class:`~kopt_gym.scanner.DepthScan` of the reset: ``points`` (K, 3),
    the partial cloud in the object's body frame (m, the frame the tracker reports), and the
    four ``camera_poses`` (one object, not arrays, so that vector envs can batch the info; also
    :attr:`object_scan` of the env).

    For planners: :meth:`arm_kinematics` (batched forward kinematics, tool frame, joint limits)
    and :meth:`collision_checker` (batched collision query) work without stepping the env.

    ## Version History
    - v0: initial version.
    """

    metadata = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
        "render_fps": 30,
    }

    def __init__(
        self,
        object: str = "can",
        motion: str = "random",
        speed: float = 0.05,
        angular_speed: float = 0.5,
        motion_params: MotionParams | dict[str, Any] | None = None,
        tracker_hz: float = 7.6,
        tracker_latency: float | None = None,
        tracker_noise: TrackerNoise | str | dict[str, Any] | None = None,
        tracker_noise_scale: float = 1.0,
        control: str = "delta",
        grasp_force: float = robot.GRASP_FORCE,
        episode_seconds: float = 30.0,
        hold_seconds: float = 2.0,
        scan_on_reset: bool = True,
        depth_camera: DepthCamera | None = None,
        reward_type: str = "sparse",
        distance_threshold: float = 0.05,
        joint_noise: float = 0.05,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = None,
        default_camera_config: dict[str, Any] | None = None,
    ) -> None:
        self.object_info = check_object(object)
        if motion not in MOTIONS:
            raise InvalidArgumentError(
                f"unknown motion {motion!r}; valid motions: {', '.join(MOTIONS)}"
            )
        _check_number("speed", speed, low=0.0, strict=True, unit="m/s")
        _check_number("angular_speed", angular_speed, low=0.0, strict=True, unit="rad/s")
        if not (_is_number(tracker_hz) and 0 < tracker_hz <= MAX_TRACKER_HZ):
            raise InvalidArgumentError(
                f"tracker_hz must be in (0, {MAX_TRACKER_HZ:g}] Hz (the paper's tracker ran at "
                f"7.6 Hz; at most one update per 1/30 s control step), got {tracker_hz!r}"
            )
        if tracker_latency is not None:
            _check_number("tracker_latency", tracker_latency, low=0.0, unit="s")
            if tracker_latency > 2.0:
                raise InvalidArgumentError("tracker_latency must be at most 2 s")
        _check_number("tracker_noise_scale", tracker_noise_scale, low=0.0)
        if control not in CONTROL_MODES:
            raise InvalidArgumentError(
                f"unknown control {control!r}; valid modes: {', '.join(CONTROL_MODES)}"
            )
        _check_number("grasp_force", grasp_force, low=0.0, strict=True, unit="N")
        if grasp_force > robot.MAX_GRASP_FORCE:
            raise InvalidArgumentError(
                f"grasp_force must be at most {robot.MAX_GRASP_FORCE:g} N (the Franka Hand's "
                f"maximum), got {grasp_force!r}"
            )
        _check_number("episode_seconds", episode_seconds, low=1.0, unit="s")
        _check_number("hold_seconds", hold_seconds, low=0.0, unit="s")
        if reward_type not in ("sparse", "dense"):
            raise InvalidArgumentError(
                f"reward_type must be 'sparse' or 'dense', got {reward_type!r}"
            )
        _check_number("distance_threshold", distance_threshold, low=0.0, strict=True, unit="m")
        _check_number("joint_noise", joint_noise, low=0.0, unit="rad")
        if joint_noise > 0.5:
            raise InvalidArgumentError("joint_noise must be at most 0.5 rad")
        params = _motion_params(motion_params, speed, angular_speed)
        noise = resolve_tracker_noise(tracker_noise)
        if depth_camera is not None and not isinstance(depth_camera, DepthCamera):
            raise InvalidArgumentError("depth_camera must be a kopt_gym.scanner.DepthCamera")

        utils.EzPickle.__init__(
            self, object, motion, speed, angular_speed, motion_params, tracker_hz,
            tracker_latency, tracker_noise, tracker_noise_scale, control, grasp_force,
            episode_seconds, hold_seconds, scan_on_reset, depth_camera, reward_type,
            distance_threshold, joint_noise, render_mode, width, height, camera_name,
            default_camera_config,
        )  # fmt: skip
        self.object_name = object
        self.motion = motion
        self.motion_params = params
        self.tracker_hz = float(tracker_hz)
        self.control = control
        self.grasp_force = float(grasp_force)
        self.episode_seconds = float(episode_seconds)
        self.hold_seconds = float(hold_seconds)
        self.scan_on_reset = bool(scan_on_reset)
        self.reward_type = reward_type
        self.distance_threshold = float(distance_threshold)
        self.joint_noise = float(joint_noise)

        if default_camera_config is None:
            default_camera_config = {
                **DEFAULT_CAMERA_CONFIG,
                "lookat": DEFAULT_CAMERA_CONFIG["lookat"].copy(),
            }
        MujocoEnv.__init__(
            self,
            str(WORLD_FILE),  # the scene is composed in _initialize_simulation
            FRAME_SKIP,
            observation_space=None,
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name=camera_name,
            default_camera_config=default_camera_config,
        )
        self.action_space = spaces.Box(-1.0, 1.0, (9,), np.float32)
        self._dt = self.dt  # s per control step (MujocoEnv recomputes the property per call)
        self._setup_indices()
        self.observation_space = self._make_observation_space()

        self.tracker_latency = (
            1.0 / self.tracker_hz + self.dt if tracker_latency is None else float(tracker_latency)
        )
        self.tracker_noise = _at_track_camera(noise, self.model, params).scaled(tracker_noise_scale)
        self.tracker = SimulatedTracker(self.tracker_noise, 1.0 / self.tracker_hz)
        self.depth_camera = depth_camera if depth_camera is not None else DepthCamera()
        self.scanner = DepthScanner(self.model, self.depth_camera, geomgroup=SCANNER_GEOMGROUP)
        self.max_steps = int(round(self.episode_seconds / self.dt))
        self._grip_offset = grip_offset(self.object_info)
        self._hand_in_object = geometry.inverse(self._grip_offset)
        self._path_dt = self.model.opt.timestep * PERSON_SUBSTEPS
        # each jaw presses with half the one actuator's force (finger 2 follows by the coupling)
        self.model.actuator_forcerange[self._gripper] = (-2.0 * grasp_force, 2.0 * grasp_force)
        self._finger_step = robot.FINGER_SPEED * self._path_dt  # m per finger per chunk
        self._gripper_target = robot.MAX_OPENING / 2  # m, one finger's servo target
        self._sparse = reward_type == "sparse"
        self._reset_options: dict[str, Any] = {}
        self._kinematics: ArmKinematics | None = None
        self.object_scan: DepthScan | None = None
        self._init_episode_state()

    # ------------------------------------------------------------------ set-up
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = build_scene(self.object_info.name)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def _setup_indices(self) -> None:
        model = self.model
        p = ROBOT_PREFIX
        joints = [model.joint(p + j) for j in robot.ARM_JOINTS]
        self._arm_qpos = np.array([j.qposadr[0] for j in joints])
        self._arm_qvel = np.array([j.dofadr[0] for j in joints])
        if not np.array_equal(self._arm_qpos, np.arange(7)):
            raise RuntimeError("unexpected Panda model layout: arm joints must come first")
        self._finger_qpos = np.array([model.joint(p + j).qposadr[0] for j in robot.FINGER_JOINTS])
        self.joint_limits = model.jnt_range[[j.id for j in joints]].copy()  # (7, 2) rad
        self._gripper = model.actuator(p + robot.GRIPPER_ACTUATOR).id
        self._arm_actuators = np.array(
            [model.actuator(p + f"panda0_joint{i}").id for i in range(1, 8)]
        )
        if not np.array_equal(self._arm_actuators, np.arange(7)) or self._gripper != 7:
            raise RuntimeError("unexpected Panda actuator layout")
        free = model.joint("object_free")
        self._object_qpos = free.qposadr[0]
        self._object_qvel = free.dofadr[0]
        self._object_body = model.body("object").id
        self._tool_site = model.site(p + robot.TOOL_SITE).id
        self._weld = model.equality("person_grip").id
        self._max_step = robot.MAX_JOINT_SPEED * self.dt  # (7,) rad per control step
        self._joint_low = self.joint_limits[:, 0].copy()
        self._joint_high = self.joint_limits[:, 1].copy()
        # views into MjData (valid for the env's lifetime: MujocoEnv never reallocates data)
        data = self.data
        self._qpos, self._qvel, self._ctrl = data.qpos, data.qvel, data.ctrl
        self._mocap_pos, self._mocap_quat = data.mocap_pos, data.mocap_quat
        self._site_xpos, self._site_xmat = data.site_xpos, data.site_xmat
        # contact kind of every geom pair
        body = model.geom_bodyid
        moving = [model.body(p + b).id for b in (*robot.ARM_BODIES, *robot.FINGER_BODIES)]
        robot_geoms = np.flatnonzero(np.isin(body, moving))
        left = np.flatnonzero(body == model.body(p + robot.FINGER_BODIES[0]).id)
        right = np.flatnonzero(body == model.body(p + robot.FINGER_BODIES[1]).id)
        table = np.array([model.geom("table").id, model.geom("floor").id])
        person = np.flatnonzero(body == model.body("person_hand").id)
        obj = np.flatnonzero(body == self._object_body)
        kind = np.zeros((model.ngeom, model.ngeom), dtype=np.int8)

        def mark(a, b, value):
            kind[np.ix_(a, b)] = value
            kind[np.ix_(b, a)] = value

        mark(robot_geoms, table, _ROBOT_TABLE)
        mark(robot_geoms, person, _ROBOT_PERSON)
        mark(robot_geoms, obj, _ARM_OBJECT)
        mark(left, obj, _LEFT_OBJECT)
        mark(right, obj, _RIGHT_OBJECT)
        mark(obj, table, _OBJECT_TABLE)
        self._pair_kind = kind

    def _make_observation_space(self) -> spaces.Dict:
        low = np.concatenate(
            [
                self.joint_limits[:, 0] - 0.1,
                [-10.0] * 7,
                [0.0],
                [-1.0] * 4,
                [-3.0, -3.0, -1.0],
                [0.0],
            ]  # fmt: skip
        )
        high = np.concatenate(
            [
                self.joint_limits[:, 1] + 0.1,
                [10.0] * 7,
                [0.08],
                [1.0] * 4,
                [3.0, 3.0, 3.0],
                [60.0],
            ]  # fmt: skip
        )
        self._obs_low, self._obs_high = low, high
        pose_low, pose_high = low[15:22], high[15:22]  # unit quaternion, positions in the room
        return spaces.Dict(
            {
                "observation": spaces.Box(low, high, (23,), np.float64),
                "achieved_goal": spaces.Box(pose_low, pose_high, (7,), np.float64),
                "desired_goal": spaces.Box(pose_low, pose_high, (7,), np.float64),
            }
        )

    def _init_episode_state(self) -> None:
        self._step_count = 0
        self._released = False
        self._release_step = -1
        self._release_height = 0.0
        self._unheld_steps = 0
        self._outcome: str | None = None
        self._targets = robot.HOME_QPOS.copy()
        self._hand_pos = np.zeros((1, 3))  # (T, 3) the person's hand path at 120 Hz, world
        self._hand_quat = np.zeros((1, 4))  # (T, 4)
        self._hand_quat[:, 0] = 1.0
        self._true_history = np.zeros((self.max_steps + 2, 7))
        self._tracked = np.zeros(7)
        self._tracked[0] = 1.0
        self._capture_time = 0.0
        self._next_update = 0.0
        self._contacts = np.zeros(7, dtype=bool)

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options, _RESET_OPTIONS)
        self._reset_options = options
        return super().reset(seed=seed, options=options)

    def reset_model(self) -> dict[str, np.ndarray]:
        rng = self.np_random
        self._init_episode_state()
        # the person's path, 1 s longer than the episode (the hand moves on while the robot
        # holds the object), object poses -> hand poses
        path = object_path(
            self.motion, self.motion_params, self.episode_seconds + 1.0, self._path_dt, rng
        )
        hand = geometry.compose(path, self._hand_in_object)
        self._hand_pos = np.ascontiguousarray(hand[:, 4:])
        self._hand_quat = np.ascontiguousarray(hand[:, :4])
        if "joint_angles" in self._reset_options:
            arm = np.array(self._reset_options["joint_angles"], dtype=float).reshape(-1)
            if arm.shape != (7,) or not np.isfinite(arm).all():
                raise InvalidArgumentError("joint_angles must be 7 finite numbers (rad)")
            arm = np.clip(arm, *self.joint_limits.T)
        else:
            noise = rng.uniform(-self.joint_noise, self.joint_noise, 7)
            arm = np.clip(robot.HOME_QPOS + noise, *self.joint_limits.T)
        qpos = self.init_qpos.copy()
        qpos[:7] = arm
        qpos[self._finger_qpos] = robot.MAX_OPENING / 2
        qpos[self._object_qpos : self._object_qpos + 3] = path[0, 4:]
        qpos[self._object_qpos + 3 : self._object_qpos + 7] = path[0, :4]
        self.set_state(qpos, np.zeros(self.model.nv))
        self._set_hand(0)
        self.data.eq_active[self._weld] = 1
        self._targets = arm.copy()
        self.data.ctrl[:7] = arm
        self.data.ctrl[self._gripper] = robot.MAX_OPENING / 2
        self._gripper_target = robot.MAX_OPENING / 2  # m, one finger's servo target
        mujoco.mj_forward(self.model, self.data)

        object_pose = self._object_pose()
        self._true_history[0] = object_pose
        self.tracker.reset(rng)
        self._tracked = self.tracker.observe(object_pose)
        self._capture_time = 0.0
        self._next_update = 1.0 / self.tracker_hz
        self.object_scan = self.scan(rng) if self.scan_on_reset else None
        self._contacts = self._contact_flags()
        return self._get_obs()

    def step(self, action: np.ndarray):
        action = validated_action(action, 9, "7 arm joint targets, gripper, release flag")
        if self._step_count >= self.max_steps:
            raise InvalidArgumentError(
                f"the episode was truncated after episode_seconds = {self.episode_seconds:g} s; "
                "call reset() before stepping again"
            )
        action = np.minimum(np.maximum(action, -1.0), 1.0)
        low, high = self._joint_low, self._joint_high
        if self.control == "delta":  # a step within the speed limits by construction
            targets = self._targets + action[:7] * self._max_step
        else:
            goal = low + (action[:7] + 1.0) * 0.5 * (high - low)
            step = np.minimum(np.maximum(goal - self._targets, -self._max_step), self._max_step)
            targets = self._targets + step
        self._targets = targets = np.minimum(np.maximum(targets, low), high)
        ctrl = self._ctrl
        ctrl[:7] = targets
        commanded = float(action[7] + 1.0) * 0.25 * robot.MAX_OPENING  # m, one finger

        model, data = self.model, self.data
        mocap_pos, mocap_quat = self._mocap_pos, self._mocap_quat
        hand_pos, hand_quat = self._hand_pos, self._hand_quat
        index = self._step_count * _CHUNKS
        target, finger_step = self._gripper_target, self._finger_step
        for _ in range(_CHUNKS):
            index += 1
            mocap_pos[:] = hand_pos[index]
            mocap_quat[:] = hand_quat[index]
            # the jaws move toward the commanded opening at the Hand's finger speed
            target += min(max(commanded - target, -finger_step), finger_step)
            ctrl[self._gripper] = target
            # No mj_rnePostConstraint (MujocoEnv's default): nothing here reads cacc or cfrc.
            mujoco.mj_step(model, data, nstep=PERSON_SUBSTEPS)
        self._gripper_target = target
        self._step_count += 1
        self._contacts = contacts = self._contact_flags()

        held = contacts[_LEFT_OBJECT] and contacts[_RIGHT_OBJECT]
        if not self._released and action[8] > 0.0 and held:
            self._let_go()
        object_pose = self._object_pose()
        self._update_tracker(object_pose)

        terminated = False
        if contacts[_ROBOT_PERSON]:
            self._outcome, terminated = "collided_person", True
        elif contacts[_ROBOT_TABLE]:
            self._outcome, terminated = "collided_table", True
        elif self._released:
            self._unheld_steps = 0 if held else self._unheld_steps + 1
            sunk = object_pose[6] < self._release_height - DROP_HEIGHT
            if contacts[_OBJECT_TABLE] or sunk or self._unheld_steps * self._dt >= DROP_TIME:
                self._outcome, terminated = "dropped", True
            elif (self._step_count - self._release_step) * self._dt >= self.hold_seconds - 1e-9:
                self._outcome, terminated = "success", True
        truncated = not terminated and self._step_count >= self.max_steps
        if truncated:
            self._outcome = "timeout"
        obs, info = self._observe(object_pose)
        if terminated or truncated:
            info["outcome"] = self._outcome
        gap = obs["achieved_goal"][4:] - obs["desired_goal"][4:]
        distance = math.sqrt(gap @ gap)
        reward = -float(distance > self.distance_threshold) if self._sparse else -distance
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """Reward of ``(..., 7)`` tool poses and tracked object poses (batch-safe, for HER)."""
        a, d = np.asarray(achieved_goal), np.asarray(desired_goal)
        distance = np.linalg.norm(a[..., 4:] - d[..., 4:], axis=-1)
        if self.reward_type == "sparse":
            return -(distance > self.distance_threshold).astype(np.float64)
        return -distance

    def _get_reset_info(self) -> dict[str, Any]:
        info = self._observe(self._object_pose())[1]
        if self.object_scan is not None:
            info["object_scan"] = self.object_scan
        return info

    # ------------------------------------------------------------------ for planners
    def arm_kinematics(self) -> ArmKinematics:
        """Batched forward kinematics of this env's arm (shared; no env stepping)."""
        if self._kinematics is None:
            self._kinematics = ArmKinematics(self.model, ROBOT_PREFIX)
        return self._kinematics

    def collision_checker(self, object_points: np.ndarray | None = None) -> ArmCollisionChecker:
        """A batched collision query of arm configurations against this scene's table, the
        person's hand and the object. ``object_points`` ``(K, 3)`` (object frame, m) default to
        the cloud scanned at the last reset, as a planner would see the object."""
        if object_points is None:
            if self.object_scan is None or len(self.object_scan) == 0:
                raise InvalidArgumentError(
                    "no scanned object cloud: reset the env with scan_on_reset=True or pass "
                    "object_points"
                )
            object_points = self.object_scan.points
        return make_arm_checker(self.object_name, object_points, self.model, self.arm_kinematics())

    def scan(self, rng: np.random.Generator | int | None = None) -> DepthScan:
        """Scan the object now from four viewpoints on the robot's side (sec. 2.2): 0.5 m from
        its centre, 30 deg up, at azimuths 180 +-15 and +-45 deg from the world +x axis
        (towards the robot). Points on the object only, in its body frame, 5 mm voxels."""
        pose = self._object_pose()
        azimuths = np.radians([135.0, 165.0, 195.0, 225.0])
        views = orbit_viewpoints(pose[4:], 0.5, azimuths, math.radians(30.0))
        mujoco.mj_kinematics(self.model, self.data)
        return self.scanner.scan(
            self.data, views, bodies=[self._object_body], frame_pose=pose, voxel=0.005, rng=rng
        )

    # ------------------------------------------------------------------ internals
    def _set_hand(self, index: int) -> None:
        self._mocap_pos[:] = self._hand_pos[index]
        self._mocap_quat[:] = self._hand_quat[index]

    def _let_go(self) -> None:
        """The person opens the hand: weld off, hand withdraws along its own -z."""
        self._released = True
        self._release_step = self._step_count
        self._release_height = float(self.data.qpos[self._object_qpos + 2])
        self.data.eq_active[self._weld] = 0
        start = self._step_count * _CHUNKS
        position, quat = self._mocap_pos[0].copy(), self._mocap_quat[0].copy()
        down = geometry.rotation_matrices(quat)[0][:, 2] * -RETRACT_DISTANCE
        n = len(self._hand_pos) - start
        tau = np.arange(1, n + 1) * self._path_dt / RETRACT_TIME
        self._hand_pos[start:] = position + min_jerk(tau)[:, None] * down
        self._hand_quat[start:] = quat

    def _update_tracker(self, object_pose: np.ndarray) -> None:
        now = self._step_count * self._dt
        self._true_history[self._step_count] = object_pose
        if now + 1e-9 >= self._next_update:
            self._next_update += 1.0 / self.tracker_hz
            capture = max(now - self.tracker_latency, 0.0)
            index = int(round(capture / self._dt))
            self._tracked = self.tracker.observe(self._true_history[index])
            self._capture_time = index * self._dt

    def _contact_flags(self) -> np.ndarray:
        flags = np.zeros(7, dtype=bool)
        if self.data.ncon:
            geom = self.data.contact.geom
            flags[self._pair_kind[geom[:, 0], geom[:, 1]]] = True
        return flags

    def _object_pose(self) -> np.ndarray:
        """True object pose (7,) [qw qx qy qz x y z], world frame."""
        q = self._qpos[self._object_qpos : self._object_qpos + 7]
        return np.concatenate([q[3:], q[:3]])

    def _tool_pose(self) -> np.ndarray:
        pose = np.empty(7)
        mujoco.mju_mat2Quat(pose[:4], self._site_xmat[self._tool_site])
        pose[4:] = self._site_xpos[self._tool_site]
        return pose

    def _get_obs(self) -> dict[str, np.ndarray]:
        return self._observe(self._object_pose())[0]

    def _observe(self, object_pose: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        qpos = self._qpos
        now = self._step_count * self._dt
        age = now - self._capture_time
        opening = float(qpos[self._finger_qpos[0]] + qpos[self._finger_qpos[1]])
        tracked = self._tracked
        observation = np.empty(23)
        observation[:7] = qpos[:7]
        observation[7:14] = self._qvel[:7]
        observation[14] = opening
        observation[15:22] = tracked
        observation[22] = age
        np.minimum(np.maximum(observation, self._obs_low, out=observation), self._obs_high,
                   out=observation)  # fmt: skip
        tool = self._tool_pose()
        obs = {"observation": observation, "achieved_goal": tool, "desired_goal": tracked.copy()}
        flags = self._contacts.tolist()
        info = {
            "object_pose": object_pose,
            "tracked_object_pose": tracked.copy(),
            "tracked_pose_age": age,
            "person_hand_pose": np.concatenate([self._mocap_quat[0], self._mocap_pos[0]]),
            "tool_pose": tool.copy(),
            "gripper_opening": opening,
            "contacts": {name: flags[k] for name, k in _CONTACT_NAMES.items()},
            "released": self._released,
            "time": now,
            "is_success": self._outcome == "success",
        }
        return obs, info


def _is_number(value) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and math.isfinite(value)


def _check_number(name: str, value, low: float, strict: bool = False, unit: str = "") -> None:
    ok = _is_number(value) and (value > low if strict else value >= low)
    if not ok:
        relation = ">" if strict else ">="
        raise InvalidArgumentError(
            f"{name} must be a finite number {relation} {low:g}{' ' + unit if unit else ''}, "
            f"got {value!r}"
        )


def _motion_params(value, speed: float, angular_speed: float) -> MotionParams:
    if value is None:
        return MotionParams(speed=float(speed), angular_speed=float(angular_speed))
    if isinstance(value, MotionParams):
        return dataclasses.replace(value, speed=float(speed), angular_speed=float(angular_speed))
    if isinstance(value, dict):
        names = {f.name for f in dataclasses.fields(MotionParams)} - {"speed", "angular_speed"}
        unknown = set(value) - names
        if unknown:
            raise InvalidArgumentError(
                f"unknown motion_params keys {sorted(unknown)}; valid keys: {sorted(names)} "
                "(speed and angular_speed are arguments of the env)"
            )
        return MotionParams(speed=float(speed), angular_speed=float(angular_speed), **value)
    raise InvalidArgumentError("motion_params must be a MotionParams, a dict or None")


def _at_track_camera(noise: TrackerNoise, model: mujoco.MjModel, params: MotionParams):
    """``noise`` with its camera (which sets the depth axis of the error model) moved to the
    scene's ``track_camera``, looking at the workspace centre, unless the caller placed it."""
    default = TrackerNoise()
    if (noise.camera_position, noise.camera_target) != (
        default.camera_position,
        default.camera_target,
    ):
        return noise
    camera = model.camera("track_camera").id
    return dataclasses.replace(
        noise,
        camera_position=tuple(float(x) for x in model.cam_pos[camera]),
        camera_target=tuple(
            float(x) for x in (np.add(params.workspace_low, params.workspace_high) / 2)
        ),
    )
