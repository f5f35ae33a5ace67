"""A Shadow hand loosely holds an object on its palm; the object pose is hidden from the agent."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco import MujocoEnv

from kopt_gym import quaternion
from kopt_gym.envs.validation import reset_options, validated_action, validated_vector
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.paths import gymnasium_robotics_assets

__all__ = [
    "ShadowHandTrackEnv",
    "HandObject",
    "HAND_OBJECTS",
    "HAND_JOINTS",
    "DROP_HEIGHT",
    "touch_sensor_ids",
]

FRAME_SKIP = 20  # physics steps of 0.002 s per env step of 0.04 s, as Gym's hand envs
# Object centre this far below the palm body's origin (m, world z) counts as dropped. On the
# palm the egg's centre sits 1-3 cm above that origin; off the palm it falls to the floor,
# 10+ cm below (Gym's own "is on palm" test is z > 0.04 m in the world, 10 cm below the palm).
DROP_HEIGHT = 0.04
# The 24 hand joints in qpos order (Gym's robot.xml names without the "robot0:" prefix).
HAND_JOINTS = (
    "WRJ1", "WRJ0",
    "FFJ3", "FFJ2", "FFJ1", "FFJ0",
    "MFJ3", "MFJ2", "MFJ1", "MFJ0",
    "RFJ3", "RFJ2", "RFJ1", "RFJ0",
    "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
    "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
)  # fmt: skip
# The distal joint J0 of each finger follows J1 through a tendon (T_*J1c in Gym's shared.xml):
# 0.00705 J0 = 0.00805 J1 (+-0.001 m slack).
_COUPLED = {"FFJ0": "FFJ1", "MFJ0": "MFJ1", "RFJ0": "RFJ1", "LFJ0": "LFJ1"}
_COUPLING_RATIO = 0.00805 / 0.00705
_RESET_OPTIONS = ("object_pose", "joint_angles")
CCD_ITERATIONS = 50  # convex-collision (GJK / EPA) iteration cap, MuJoCo's default is 35
DEFAULT_CAMERA_CONFIG = {
    "distance": 0.5,
    "azimuth": 55.0,
    "elevation": -25.0,
    "lookat": np.array([1.0, 0.96, 0.14]),
}  # Gym's hand camera


@dataclasses.dataclass(frozen=True)
class HandObject:
    """An object of Gym's hand-manipulation scenes: its MJCF file in gymnasium-robotics.

    ``symmetry_axis`` is the object's axis of rotational symmetry in its body frame (unit, the
    shape is also symmetric under flipping it end to end), or None for an object whose full
    orientation is meaningful. The egg is an ellipsoid (0.03, 0.03, 0.04) m and the pen a
    capsule along z: a spin about z cannot be told from their shape.

    ``symmetry_group`` names the shape's finite group of self-rotations in scipy's naming
    (``Rotation.create_group``), or None: the block is a 5 cm cube of uniform density, so its 24
    rotations of the octahedral group ``"O"`` press the fingers alike (its letter texture
    aside). The benchmark still scores the block's full rotation; the group tells the per-frame
    regressor (:class:`predictors.frame_regressor.FrameRegressor`) what a reading cannot see.
    """

    scene: str  # file in gymnasium_robotics/envs/assets/hand
    touch_scene: str  # the same scene with Gym's touch sensors (``*_touch_sensors.xml``)
    symmetry_axis: tuple[float, float, float] | None = None
    symmetry_group: str | None = None


HAND_OBJECTS: dict[str, HandObject] = {
    "egg": HandObject(
        "manipulate_egg.xml", "manipulate_egg_touch_sensors.xml", symmetry_axis=(0.0, 0.0, 1.0)
    ),
    "block": HandObject(
        "manipulate_block.xml", "manipulate_block_touch_sensors.xml", symmetry_group="O"
    ),
    "pen": HandObject(
        "manipulate_pen.xml", "manipulate_pen_touch_sensors.xml", symmetry_axis=(0.0, 0.0, 1.0)
    ),
}


def _scene_path(object: str, touch_sensors: bool = False) -> str:
    root = gymnasium_robotics_assets("hand", used_by="ShadowHandTrack-v0 (the Shadow hand)")
    hand_object = HAND_OBJECTS[object]
    return str(root / (hand_object.touch_scene if touch_sensors else hand_object.scene))


def touch_sensor_ids(model: mujoco.MjModel) -> np.ndarray:
    """``(K,)`` ids of the model's touch sensors, in the model's order (Gym's touch-sensor hand:
    K = 97 zones on the palm and the finger segments; each reads one value, the normal contact
    force summed over its zone, N)."""
    return np.flatnonzero(model.sensor_type == mujoco.mjtSensor.mjSENS_TOUCH)


def _hand_model(path: str) -> mujoco.MjModel:
    """Gym's hand scene without its goal: the ``target`` body (a second free body drawn as a
    translucent copy of the object) is deleted, so qpos holds only the hand and the object.

    The convex-collision iterations are raised from MuJoCo's 35 to :data:`CCD_ITERATIONS`: a
    2 M-pair egg collection logged "EPA: out of memory for horizon edges on expanding polytope,
    set ccd_iterations to at least 39" (a contact computed from an unfinished polytope)."""
    spec = mujoco.MjSpec.from_file(path)
    spec.delete(spec.body("target"))
    spec.option.ccd_iterations = max(spec.option.ccd_iterations, CCD_ITERATIONS)
    return spec.compile()


class ShadowHandTrackEnv(MujocoEnv, utils.EzPickle):
    """The Shadow hand moves its joints at random while an object rests loosely on its palm.

    ## Description
    The tracking testbed of "Object pose estimation from manipulator pose" (sections 4-5): the
    24-joint Shadow Dexterous Hand of Gymnasium-Robotics' ``HandManipulateEgg`` scene, palm up,
    with an object lying loosely on the palm and fingers (never in force closure). The agent sees
    only the hand's proprioception; the object pose is given in ``info`` as ground truth for a
    tracker that estimates it from the manipulator's motion (eq. (1)). The hand and object MJCF
    are read from the installed ``gymnasium_robotics`` package; the goal body is removed.

    ## Action Space
    ``Box(-1, 1, (20,), float32)``: the change of the 20 position actuators' joint-angle targets
    during the step, as a fraction of ``max_target_change`` (rad per step). Targets are clipped to
    the actuators' ``ctrlrange``. Actuator order: ``WRJ1 WRJ0 FFJ3 FFJ2 FFJ1 MFJ3 MFJ2 MFJ1 RFJ3
    RFJ2 RFJ1 LFJ4 LFJ3 LFJ2 LFJ1 THJ4 THJ3 THJ2 THJ1 THJ0`` (each finger's J1 actuator drives
    J1 and, through a tendon, the coupled J0). Values outside [-1, 1] are clipped; NaN, infinite
    or wrongly shaped actions raise :class:`~kopt_gym.errors.InvalidArgumentError`.

    ## Observation Space
    ``Dict`` with one key, ``observation`` ``Box((48,), float64)`` (a Dict like every kopt-gym
    env's, whose observation vector is always ``obs["observation"]``): the 24 hand joint angles
    (rad, order :data:`HAND_JOINTS`: ``WRJ1 WRJ0 FFJ3 FFJ2 FFJ1 FFJ0 MFJ3 .. MFJ0 RFJ3 .. RFJ0
    LFJ4 .. LFJ0 THJ4 .. THJ0``) then their velocities (rad/s). Bounds: the joint ranges +-0.1
    rad and +-``MAX_JOINT_SPEED`` rad/s; values are clipped to them. No object pose.

    ## Rewards
    Always 0: a tracking testbed, not a control task.

    ## Starting State
    The actuator targets are the holding posture (Gym's hand at action 0, the middle of every
    ``ctrlrange``: fingers half bent into a cup) plus uniform noise in +-``joint_noise`` rad,
    clipped to ``ctrlrange``; the joints start at their targets. The object starts at Gym's
    initial pose above the palm, shifted by N(0, ``object_position_noise``) m per axis and
    rotated by a uniform random yaw, and the scene settles for ``settle_steps`` env steps with
    the targets fixed. ``reset(options=...)`` accepts ``joint_angles`` (24,) rad (targets from
    them) and ``object_pose`` (7,) ``[qw qx qy qz x y z]`` (world frame, m) instead.

    ## Episode End
    Terminates when the object falls off the palm: its centre more than :data:`DROP_HEIGHT`
    (0.04 m) below the origin of the palm body (world z). Truncates after 200 steps (8 s) when
    made through ``gymnasium.make``.

    ## Arguments
    - ``object`` (str, ``"egg"``): ``"egg"`` (ellipsoid), ``"block"`` (cube) or ``"pen"``.
    - ``max_target_change`` (float, 0.05 rad): target change per step at action 1.
    - ``joint_noise`` (float, 0.05 rad): half-width of the start targets' uniform noise.
    - ``object_position_noise`` (float, 0.005 m): std of the object's start position noise.
    - ``settle_steps`` (int, 10): env steps run at reset before the episode starts (0.4 s).
    - ``touch_sensors`` (bool, False): load Gym's touch-sensor version of the scene
      (``manipulate_*_touch_sensors.xml``: the same bodies, geoms and dynamics, plus 97 touch
      zones on the palm and finger segments, :attr:`touch_sensor_names`); the observation then
      adds ``touch`` ``Box(0, MAX_TOUCH_FORCE = 100, (97,))`` (N, clipped) and ``info``
      holds ``touch`` (97,) unclipped.
    - ``render_mode``, ``width``, ``height``, ``camera_name``, ``default_camera_config``: as in
      Gymnasium's MuJoCo envs.

    ``info`` holds ``object_pose`` (7,) ``[qw qx qy qz x y z]`` (world frame, m; the frame of
    the MuJoCo body ``"object"``), ``joint_angles`` (24,) rad in :data:`HAND_JOINTS` order,
    ``joint_velocities`` (24,) rad/s in the same order (unclipped) and ``actuator_targets``
    (20,) rad, the position targets in force during the step that just ended.

    ## Version History
    - v0: initial version; ``info["joint_velocities"]`` added later (same dynamics), then the
      optional ``touch_sensors`` (off by default; the same dynamics either way).
    """

    metadata = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
        "render_fps": 25,
    }
    MAX_JOINT_SPEED = 100.0  # rad/s, observation bound
    MAX_TOUCH_FORCE = 100.0  # N, observation bound of a touch zone (the egg's reach ~7 N)

    def __init__(
        self,
        object: str = "egg",
        max_target_change: float = 0.05,
        joint_noise: float = 0.05,
        object_position_noise: float = 0.005,
        settle_steps: int = 10,
        touch_sensors: bool = False,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = None,
        default_camera_config: dict[str, Any] | None = None,
    ) -> None:
        if object not in HAND_OBJECTS:
            raise InvalidArgumentError(
                f"unknown hand object {object!r}; valid objects: {', '.join(HAND_OBJECTS)}"
            )
        if not (math.isfinite(max_target_change) and 0 < max_target_change <= 0.5):
            raise InvalidArgumentError("max_target_change must be in (0, 0.5] rad per step")
        if not (math.isfinite(joint_noise) and 0 <= joint_noise <= 1):
            raise InvalidArgumentError("joint_noise must be in [0, 1] rad")
        if not (math.isfinite(object_position_noise) and 0 <= object_position_noise <= 0.02):
            raise InvalidArgumentError("object_position_noise must be in [0, 0.02] m")
        if int(settle_steps) != settle_steps or settle_steps < 0:
            raise InvalidArgumentError(f"settle_steps must be an int >= 0, got {settle_steps!r}")
        if not isinstance(touch_sensors, (bool, np.bool_)):
            raise InvalidArgumentError(
                f"touch_sensors must be True or False, got {touch_sensors!r}"
            )

        utils.EzPickle.__init__(
            self, object, max_target_change, joint_noise, object_position_noise, settle_steps,
            touch_sensors, render_mode, width, height, camera_name, default_camera_config,
        )  # fmt: skip
        self.object_name = object
        self.max_target_change = float(max_target_change)
        self.joint_noise = float(joint_noise)
        self.object_position_noise = float(object_position_noise)
        self.settle_steps = int(settle_steps)
        self.touch_sensors = bool(touch_sensors)
        if default_camera_config is None:
            default_camera_config = {
                **DEFAULT_CAMERA_CONFIG,
                "lookat": DEFAULT_CAMERA_CONFIG["lookat"].copy(),
            }
        # The observation space needs the joint ranges, known once the model is loaded below.
        MujocoEnv.__init__(
            self,
            _scene_path(object, self.touch_sensors),
            FRAME_SKIP,
            observation_space=None,
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name=camera_name,
            default_camera_config=default_camera_config,
        )
        self.action_space = spaces.Box(-1.0, 1.0, (20,), np.float32)

        model = self.model
        self._hand_qpos = np.array([model.joint(f"robot0:{j}").qposadr[0] for j in HAND_JOINTS])
        self._hand_qvel = np.array([model.joint(f"robot0:{j}").dofadr[0] for j in HAND_JOINTS])
        if not (np.array_equal(self._hand_qpos, np.arange(24))) or model.nu != 20:
            raise RuntimeError("unexpected Shadow hand model layout in gymnasium_robotics")
        self._object_qpos = model.joint("object:joint").qposadr[0]
        self._object_qvel = model.joint("object:joint").dofadr[0]
        self._object_body = model.body("object").id
        self._palm_body = model.body("robot0:palm").id
        self._object_geoms = np.flatnonzero(
            (model.geom_bodyid == self._object_body) & (model.geom_contype != 0)
        )
        self.ctrl_low, self.ctrl_high = model.actuator_ctrlrange.T.copy()  # (20,) each, rad
        # Gym's hand at action 0: every target in the middle of its range.
        self.holding_posture = (self.ctrl_low + self.ctrl_high) / 2.0  # (20,) rad
        # (20,) qpos index of each actuator's joint; (4, 2) [J0, J1] qpos indices.
        self._actuated = model.jnt_qposadr[model.actuator_trnid[:, 0]]
        self._coupled = np.array(
            [[HAND_JOINTS.index(j0), HAND_JOINTS.index(j1)] for j0, j1 in _COUPLED.items()]
        )
        joint_range = model.jnt_range[[model.joint(f"robot0:{j}").id for j in HAND_JOINTS]]
        self._obs_low = np.concatenate([joint_range[:, 0] - 0.1, [-self.MAX_JOINT_SPEED] * 24])
        self._obs_high = np.concatenate([joint_range[:, 1] + 0.1, [self.MAX_JOINT_SPEED] * 24])
        # (K,) sensordata addresses of the touch sensors (K = 0 without them)
        touch = touch_sensor_ids(model) if self.touch_sensors else np.zeros(0, int)
        self._touch_adr = model.sensor_adr[touch]
        self.touch_sensor_names = tuple(model.sensor(int(i)).name for i in touch)
        observation = {"observation": spaces.Box(self._obs_low, self._obs_high, (48,), np.float64)}
        if self.touch_sensors:
            observation["touch"] = spaces.Box(0.0, self.MAX_TOUCH_FORCE, (len(touch),), np.float64)
        self.observation_space = spaces.Dict(observation)
        self._init_object = self.init_qpos[self._object_qpos : self._object_qpos + 7].copy()
        self._scale = self.max_target_change
        self._reset_options: dict[str, Any] = {}

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options, _RESET_OPTIONS)
        self._reset_options = options
        return super().reset(seed=seed, options=options)

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        # MujocoEnv loads self.fullpath (Gym's scene); we load it through MjSpec to edit it.
        model = _hand_model(self.fullpath)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def step(self, action: np.ndarray):
        action = validated_action(
            action, 20, "change of the actuator targets as a fraction of max_target_change"
        )
        ctrl = self.data.ctrl
        ctrl += np.minimum(np.maximum(action, -1.0), 1.0) * self._scale
        np.clip(ctrl, self.ctrl_low, self.ctrl_high, out=ctrl)
        # No mj_rnePostConstraint (MujocoEnv's default): nothing here reads cacc or cfrc.
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        obs = self._get_obs()
        info = self._get_info()
        if self.render_mode == "human":
            self.render()
        return obs, 0.0, self._dropped(), False, info

    def reset_model(self) -> dict[str, np.ndarray]:
        rng = self.np_random
        options = self._reset_options
        qpos = self.init_qpos.copy()
        if "joint_angles" in options:
            joints = validated_vector("joint_angles", options["joint_angles"], 24)
            targets = np.clip(joints[self._actuated], self.ctrl_low, self.ctrl_high)
        else:
            noise = rng.uniform(-self.joint_noise, self.joint_noise, 20)
            targets = np.clip(self.holding_posture + noise, self.ctrl_low, self.ctrl_high)
            joints = np.zeros(24)
            joints[self._actuated] = targets
            j0, j1 = self._coupled.T
            joints[j0] = np.minimum(joints[j1] * _COUPLING_RATIO, 1.571)
        qpos[:24] = joints
        if "object_pose" in options:
            pose = validated_vector("object_pose", options["object_pose"], 7)
            norm = np.linalg.norm(pose[:4])
            if norm < 1e-9:
                raise InvalidArgumentError("object_pose must hold a non-zero quaternion")
            quat, position = pose[:4] / norm, pose[4:]
        else:
            yaw = rng.uniform(-np.pi, np.pi)
            quat = quaternion.multiply(
                np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]), self._init_object[3:]
            )
            position = self._init_object[:3] + rng.normal(0.0, self.object_position_noise, 3)
        qpos[self._object_qpos : self._object_qpos + 3] = position
        qpos[self._object_qpos + 3 : self._object_qpos + 7] = quat
        self.set_state(qpos, np.zeros(self.model.nv))
        self.data.ctrl[:] = targets
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip * self.settle_steps)
        mujoco.mj_forward(self.model, self.data)
        return self._get_obs()

    def _get_reset_info(self) -> dict[str, Any]:
        return self._get_info()

    # ------------------------------------------------------------------ internals
    def _get_obs(self) -> dict[str, np.ndarray]:
        obs = np.concatenate([self.data.qpos[:24], self.data.qvel[:24]])
        out = {"observation": np.clip(obs, self._obs_low, self._obs_high, out=obs)}
        if self.touch_sensors:
            out["touch"] = np.minimum(self._touch_reading(), self.MAX_TOUCH_FORCE)
        return out

    def _touch_reading(self) -> np.ndarray:
        """``(K,)`` touch sensor values, N (>= 0; MuJoCo computes them in mj_step's last
        substep, and in mj_forward at reset)."""
        return np.maximum(self.data.sensordata[self._touch_adr], 0.0)

    def _object_pose(self) -> np.ndarray:
        """True object pose (7,) [qw qx qy qz x y z], world frame."""
        q = self.data.qpos[self._object_qpos : self._object_qpos + 7]
        return np.concatenate([q[3:], q[:3]])

    def _get_info(self) -> dict[str, Any]:
        info = {
            "object_pose": self._object_pose(),
            "joint_angles": self.data.qpos[:24].copy(),
            "joint_velocities": self.data.qvel[:24].copy(),
            "actuator_targets": self.data.ctrl.copy(),
        }
        if self.touch_sensors:
            info["touch"] = self._touch_reading()
        return info

    def _dropped(self) -> bool:
        """The object's centre is more than DROP_HEIGHT below the palm's origin (world z).
        Read from qpos and xpos: after mj_step xpos is that of the step's last mj_forward."""
        object_z = self.data.qpos[self._object_qpos + 2]
        return bool(object_z < self.data.xpos[self._palm_body, 2] - DROP_HEIGHT)
