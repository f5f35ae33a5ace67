"""MultiContactLift-v0: three fingers on a wrist that follows a reference lift of an object."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco import MujocoEnv

from kopt_gym import geometry, quaternion
from kopt_gym.envs.lift import hand
from kopt_gym.envs.lift.objects import check_object
from kopt_gym.envs.lift.reference import LiftReference, sample_reference, yaw_of
from kopt_gym.envs.lift.scene import (
    SCANNER_GEOMGROUP,
    TABLE_HEIGHT,
    SceneIndex,
    link_contacts,
    load_model,
    scan_viewpoints,
    scene_path,
)
from kopt_gym.envs.validation import (
    check_number,
    check_range,
    is_number,
    reset_options,
    validated_action,
    validated_vector,
)
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.scanner import DepthCamera, DepthScan, DepthScanner
from kopt_gym.tracker import SimulatedTracker, TrackerNoise, resolve_tracker_noise

__all__ = ["LiftEnv", "OBS_SLICES", "FRAME_SKIP", "EPISODE_STEPS"]

FRAME_SKIP = 20  # physics steps of 1/600 s per 1/30 s frame
WRIST_SUBSTEPS = 5  # the mocap wrist moves every 5 physics steps (120 Hz), linearly in between
_CHUNKS = FRAME_SKIP // WRIST_SUBSTEPS
EPISODE_STEPS = 450  # 15 s at 30 Hz, the paper's lift
TABLE_HALF_SIZE = 0.5  # m
_FALLEN_Z = TABLE_HEIGHT - 0.05  # m, object origin below this: fell off the table
_RESET_OPTIONS = ("object_pose", "physics")
_PHYSICS_KEYS = ("mass", "friction")
SUCCESS_DISTANCE = 0.02  # m from the rigid-grasp reference position
# Layout of obs["observation"] (21,).
OBS_SLICES = {
    "wrist_pose": slice(0, 7),  # [qw qx qy qz x y z], world
    "finger_angles": slice(7, 10),  # rad, thumb, first, middle
    "finger_velocities": slice(10, 13),  # rad/s
    "tracked_object_pose": slice(13, 20),  # world
    "time": slice(20, 21),  # s since the reset
}
DEFAULT_CAMERA_CONFIG = {
    "distance": 0.75,
    "azimuth": 135.0,
    "elevation": -25.0,
    "lookat": np.array([0.0, 0.0, TABLE_HEIGHT + 0.08]),
}


class LiftEnv(MujocoEnv, utils.EzPickle):
    """Three fingers on a wrist lift an object along a reference trajectory; the object is tracked.

    ## Description
    The multi-contact experiment of Kopicki, Belter, Wyatt et al., "Kinematically Optimised
    Predictions of Object Motion" (sec. V, Fig. 9): a hand closes three fingers on an object on a
    table, lifts it, carries it, holds it and puts it down, in 15 s. The hand is our own
    three-finger hand (:mod:`kopt_gym.envs.lift.hand` says why): a wrist (mocap palm) with a
    thumb opposing two fingers, each finger one link on a hinge with a torque-limited servo. The
    wrist follows a reference trajectory drawn per episode from the seed
    (:mod:`kopt_gym.envs.lift.reference`: grasp location, approach, squeeze, lift height, carry,
    timing), exposed as :attr:`reference` and in ``reset``'s info, since predictors are given it.
    Objects: ``stapler`` (15 x 4 x 6 cm, 0.25 kg, base and top one body), ``box`` (juice carton,
    0.2 kg), ``bottle`` (0.3 kg). The object's pose reaches the agent only through a simulated
    30 Hz tracker (:mod:`kopt_gym.tracker`); before the reach a depth camera scans it from four
    viewpoints (:meth:`scan_object`), giving the partial, noisy object-frame cloud a predictor
    uses instead of the true shape.

    ## Action Space
    ``Box(-1, 1, (7,), float32)``, a residual on the reference (zeros follow it exactly):
    - ``[0:3]`` wrist position offset (world frame) x ``max_wrist_offset`` (m);
    - ``[3:6]`` wrist rotation offset, a rotation vector in the reference wrist frame,
      x ``max_wrist_rotation`` (rad);
    - ``[6]`` finger closing offset added to all three joint targets x ``max_closing_offset``
      (rad; > 0 closes further).
    The wrist moves from its pose to the new target linearly over the frame. Values outside
    [-1, 1] are clipped; NaN, infinite or wrongly shaped actions raise ``ValueError``
    (:class:`~kopt_gym.errors.InvalidArgumentError`).

    ## Observation Space
    ``Dict`` with
    - ``observation`` ``(21,)``: wrist pose (7), finger joint angles (3, rad), finger joint
      velocities (3, rad/s), **tracked** object pose (7), time (1, s); slices in
      :data:`OBS_SLICES`;
    - ``reference`` ``(10,)``: the reference wrist pose (7) and finger targets (3, rad) of the
      next frame (what the zero action goes to).

    ## Rewards
    Minus the distance (m) of the true object position from where the rigid-grasp reference
    puts it (:meth:`LiftReference.rigid_object_poses`: still until the grasp closes, then moving
    with the wrist until the fingers open). ``info["is_success"]`` is that distance <= 2 cm.

    ## Starting State
    The object rests at the table centre (x, y uniform in +-``object_xy_noise``), yaw uniform;
    the hand open, 8-12 cm above the grasp. ``reset(options=...)`` accepts ``object_pose`` (7,)
    and ``physics`` (dict with ``mass`` kg and/or ``friction``) to replay an episode.

    ## Episode End
    Terminates when the object leaves the table (origin beyond its edge or 5 cm below its top).
    Truncates after 450 steps (15 s) when made through ``gymnasium.make``; stepping on holds the
    reference's last frame.

    ## Arguments
    - ``object`` (str, ``"stapler"``): ``"stapler"``, ``"box"`` or ``"bottle"``.
    - ``randomize_physics`` (bool, False): mass x U(``mass_scale_range``), friction
      U(``friction_range``) per episode; ``physics`` (dict or None): fixed values instead.
    - ``tracker_noise`` (preset name, TrackerNoise, dict or None = ``"default"``) and
      ``tracker_noise_scale`` (1.0): the tracker's error, as for ``Push-v0``.
    - ``max_wrist_offset`` (0.02 m), ``max_wrist_rotation`` (0.15 rad),
      ``max_closing_offset`` (0.3 rad): the action's scales.
    - ``object_xy_noise`` (0.02 m).
    - ``scan_on_reset`` (True), ``depth_camera`` (DepthCamera or None), ``scan_voxel``
      (0.005 m, 0 keeps every point): the pre-grasp scan.
    - ``spheres_per_link`` (20): spheres per finger link in :attr:`link_spheres` (their union
      is dented at most ``hand.sphere_dent(20)`` = 0.25 mm inside the capsule).
    - ``render_mode``, ``width``, ``height``, ``camera_name`` (``"side"``, ``"tracker"``),
      ``default_camera_config``: as in Gymnasium's MuJoCo envs.

    ``info``: ``object_pose`` (true, (7,)), ``tracked_object_pose`` (7,), ``finger_pose``
    ``(K, 7)`` (every contact link's pose, K = 3: thumb, first, middle; link frames of
    :mod:`~kopt_gym.envs.lift.hand`), ``wrist_pose`` (7,), ``link_spheres`` ``(K, S, 4)``
    ``[x y z r]`` in each link's frame, ``contact`` (any link touches the object),
    ``link_contacts`` (K,) bool, ``penetration_depth`` (m, deepest link-object overlap),
    ``phase`` (name of the reference phase), ``time`` (s), ``is_success``. ``reset``'s info also
    holds ``reference`` (the :class:`LiftReference`), ``physics`` (mass kg, friction) and
    ``object_scan`` (the :class:`~kopt_gym.scanner.DepthScan`, ``points`` (N, 3) in the object
    frame).

    ## Version History
    - v0: initial version.
    """

    metadata = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
        "render_fps": 30,
    }

    def __init__(
        self,
        object: str = "stapler",
        randomize_physics: bool = False,
        physics: dict[str, Any] | None = None,
        mass_scale_range: tuple[float, float] = (0.7, 1.3),
        friction_range: tuple[float, float] = (0.5, 1.0),
        tracker_noise: TrackerNoise | str | dict[str, Any] | None = None,
        tracker_noise_scale: float = 1.0,
        max_wrist_offset: float = 0.02,
        max_wrist_rotation: float = 0.15,
        max_closing_offset: float = 0.3,
        object_xy_noise: float = 0.02,
        scan_on_reset: bool = True,
        depth_camera: DepthCamera | None = None,
        scan_voxel: float = 0.005,
        spheres_per_link: int = hand.SPHERES_PER_LINK,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = None,
        default_camera_config: dict[str, Any] | None = None,
    ) -> None:
        self.object_info = check_object(object)
        for name, value in (
            ("max_wrist_offset", max_wrist_offset),
            ("max_wrist_rotation", max_wrist_rotation),
            ("max_closing_offset", max_closing_offset),
        ):
            check_number(name, value, low=0.0)
        check_number("tracker_noise_scale", tracker_noise_scale, low=0.0)
        check_number("object_xy_noise", object_xy_noise, low=0.0)
        if object_xy_noise > 0.2:
            raise InvalidArgumentError("object_xy_noise must be in [0, 0.2] m")
        check_range("mass_scale_range", mass_scale_range, low=1e-3)
        check_range("friction_range", friction_range, low=0.0)
        if depth_camera is not None and not isinstance(depth_camera, DepthCamera):
            raise InvalidArgumentError("depth_camera must be a kopt_gym.scanner.DepthCamera")
        check_number("scan_voxel", scan_voxel, low=0.0)
        noise = resolve_tracker_noise(tracker_noise)
        spheres = hand.link_spheres(spheres_per_link)

        utils.EzPickle.__init__(
            self, object, randomize_physics, physics, mass_scale_range, friction_range,
            tracker_noise, tracker_noise_scale, max_wrist_offset, max_wrist_rotation,
            max_closing_offset, object_xy_noise, scan_on_reset, depth_camera, scan_voxel,
            spheres_per_link, render_mode, width, height, camera_name, default_camera_config,
        )  # fmt: skip
        self.object_name = object
        self.randomize_physics = bool(randomize_physics)
        self.mass_scale_range = tuple(mass_scale_range)
        self.friction_range = tuple(friction_range)
        self.max_wrist_offset = float(max_wrist_offset)
        self.max_wrist_rotation = float(max_wrist_rotation)
        self.max_closing_offset = float(max_closing_offset)
        self.object_xy_noise = float(object_xy_noise)
        self.scan_on_reset = bool(scan_on_reset)
        self.link_spheres = spheres  # (K, S, 4) [x y z r], link frames
        self.link_spheres.flags.writeable = False

        if default_camera_config is None:
            default_camera_config = {
                **DEFAULT_CAMERA_CONFIG,
                "lookat": DEFAULT_CAMERA_CONFIG["lookat"].copy(),
            }
        pose_low = np.array([-1.0] * 4 + [-3.0, -3.0, -1.0])
        low = np.concatenate([pose_low, [-1.0] * 3, [-50.0] * 3, pose_low, [0.0]])
        high = -low
        high[-1] = 60.0
        self._obs_low, self._obs_high = low, high
        ref_low = np.concatenate([pose_low, [-1.0] * 3])
        observation_space = spaces.Dict(
            {
                "observation": spaces.Box(low, high, (21,), np.float64),
                "reference": spaces.Box(ref_low, -ref_low, (10,), np.float64),
            }
        )
        MujocoEnv.__init__(
            self,
            str(scene_path(object)),
            FRAME_SKIP,
            observation_space=observation_space,
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name=camera_name,
            default_camera_config=default_camera_config,
        )
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)
        self._dt = self.dt
        self.index = SceneIndex(self.model)
        idx = self.index
        model = self.model
        self._default_mass = float(model.body_mass[idx.object_body])
        self._default_inertia = model.body_inertia[idx.object_body].copy()
        self._default_friction = float(model.geom_friction[idx.object_geoms[0], 0])
        self.default_physics = {"mass": self._default_mass, "friction": self._default_friction}
        self._fixed_physics = self._validated_physics(physics) if physics else {}
        self._physics = dict(self.default_physics)
        self.tracker_noise = noise.scaled(tracker_noise_scale)
        self.tracker = SimulatedTracker(self.tracker_noise, self._dt)
        self.depth_camera = depth_camera if depth_camera is not None else DepthCamera()
        self.scan_voxel = float(scan_voxel)
        self.scanner = DepthScanner(model, self.depth_camera, geomgroup=SCANNER_GEOMGROUP)
        self.object_scan: DepthScan | None = None
        self.reference: LiftReference | None = None
        self._rigid: np.ndarray | None = None
        self._reset_options: dict[str, Any] = {}
        self._step_count = 0
        self._tracked = geometry.IDENTITY_POSE.copy()
        self._link_contacts = np.zeros(hand.N_LINKS, dtype=bool)
        self._depth = 0.0

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = load_model(self.object_name, self.width, self.height)
        return model, mujoco.MjData(model)

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options, _RESET_OPTIONS)
        self._reset_options = options
        return super().reset(seed=seed, options=options)

    def reset_model(self) -> dict[str, np.ndarray]:
        rng = self.np_random
        options = self._reset_options
        self._apply_physics(self._episode_physics(rng, options.get("physics")))
        spec = self.object_info
        if "object_pose" in options:
            object_pose = validated_vector("object_pose", options["object_pose"], 7)
            object_pose[:4] /= np.linalg.norm(object_pose[:4])
        else:
            yaw = rng.uniform(-np.pi, np.pi)
            xy = rng.uniform(-self.object_xy_noise, self.object_xy_noise, 2)
            object_pose = np.array(
                [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2), *xy, TABLE_HEIGHT + spec.rest_height]
            )
        self.reference = sample_reference(
            spec, object_pose, TABLE_HEIGHT, self._dt, EPISODE_STEPS, rng
        )
        self._rigid = self.reference.rigid_object_poses(object_pose)
        idx = self.index
        qpos = self.init_qpos.copy()
        qpos[idx.object_qpos : idx.object_qpos + 3] = object_pose[4:]
        qpos[idx.object_qpos + 3 : idx.object_qpos + 7] = object_pose[:4]
        qpos[idx.finger_qpos] = self.reference.finger_targets[0]
        self.set_state(qpos, np.zeros(self.model.nv))
        self.data.ctrl[idx.finger_actuators] = self.reference.finger_targets[0]
        self._step_count = 0
        # The scan happens before the reach, with the hand out of the camera's way.
        self._set_wrist(self.reference.wrist_poses[0] + [0, 0, 0, 0, 0, 0, 1.0])
        mujoco.mj_forward(self.model, self.data)
        # the scan's noise has its own stream, so the camera and voxel settings leave the
        # tracker's draws (and every later one) of a seed unchanged
        scan_rng = np.random.default_rng(rng.integers(2**63))
        self.object_scan = self.scan_object(scan_rng) if self.scan_on_reset else None
        self._set_wrist(self.reference.wrist_poses[0])
        mujoco.mj_forward(self.model, self.data)
        self.tracker.reset(rng)
        self._tracked = self.tracker.observe(self._object_pose())
        self._update_contacts()
        return self._get_obs()

    def step(self, action: np.ndarray):
        action = validated_action(
            action, 7, "wrist position offset 3, wrist rotation offset 3, finger closing offset 1"
        )
        if self.reference is None:
            raise InvalidArgumentError("call reset() before step()")
        action = np.minimum(np.maximum(action, -1.0), 1.0)
        ref = self.reference
        k = min(self._step_count + 1, len(ref) - 1)
        target = self._wrist_target(ref.wrist_poses[k], action)
        idx = self.index
        ctrl = ref.finger_targets[k] + action[6] * self.max_closing_offset
        low, high = idx.ctrl_range.T
        self.data.ctrl[idx.finger_actuators] = np.minimum(np.maximum(ctrl, low), high)

        model, data = self.model, self.data
        m = idx.wrist_mocap
        start_pos = data.mocap_pos[m].copy()
        start_quat = data.mocap_quat[m].copy()
        if start_quat @ target[:4] < 0:
            target[:4] = -target[:4]
        for chunk in range(1, _CHUNKS + 1):
            s = chunk / _CHUNKS
            data.mocap_pos[m] = start_pos + s * (target[4:] - start_pos)
            quat = start_quat + s * (target[:4] - start_quat)  # nlerp: small steps
            data.mocap_quat[m] = quat / math.sqrt(quat @ quat)
            # No mj_rnePostConstraint (MujocoEnv's default): nothing here reads cacc or cfrc.
            mujoco.mj_step(model, data, nstep=WRIST_SUBSTEPS)
        # mj_step leaves xpos/xquat one substep behind qpos; the link poses must match the
        # object's qpos pose of the same instant.
        mujoco.mj_kinematics(model, data)
        self._step_count += 1
        object_pose = self._object_pose()
        self._tracked = self.tracker.observe(object_pose)
        self._update_contacts()
        obs, info = self._observe(object_pose)
        reward = -info["_distance"]
        del info["_distance"]
        x, y, z = object_pose[4:].tolist()
        terminated = abs(x) > TABLE_HALF_SIZE or abs(y) > TABLE_HALF_SIZE or z < _FALLEN_Z
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, False, info

    def _get_reset_info(self) -> dict[str, Any]:
        info = self._observe(self._object_pose())[1]
        del info["_distance"]
        info["reference"] = self.reference
        info["physics"] = dict(self._physics)
        if self.object_scan is not None:
            info["object_scan"] = self.object_scan
        return info

    # ------------------------------------------------------------------ for predictors
    def scan_object(self, rng: np.random.Generator | int | None = None) -> DepthScan:
        """Scan the object now from the four pre-grasp viewpoints
        (:func:`~kopt_gym.envs.lift.scene.scan_viewpoints`); points with depth noise on the
        object only (segmented by body), in its body frame (m), downsampled to ``scan_voxel``
        voxels (5 mm by default, as the handover scan)."""
        pose = self._object_pose()
        views = scan_viewpoints(pose, yaw_of(pose[:4]))
        mujoco.mj_kinematics(self.model, self.data)
        return self.scanner.scan(
            self.data,
            views,
            bodies=[self.index.object_body],
            frame_pose=pose,
            voxel=self.scan_voxel or None,
            rng=rng,
        )

    def link_poses(self) -> np.ndarray:
        """``(K, 7)`` world poses of the contact links (thumb, first, middle), now."""
        data, bodies = self.data, self.index.link_bodies
        return np.concatenate([data.xquat[bodies], data.xpos[bodies]], axis=1)

    # ------------------------------------------------------------------ internals
    def _wrist_target(self, reference: np.ndarray, action: np.ndarray) -> np.ndarray:
        target = reference.copy()
        target[4:] += action[:3] * self.max_wrist_offset
        if self.max_wrist_rotation > 0 and np.any(action[3:6]):
            turn = quaternion.from_rotvec(action[3:6] * self.max_wrist_rotation)
            target[:4] = quaternion.multiply(reference[:4], turn)
        return target

    def _set_wrist(self, pose: np.ndarray) -> None:
        """Put the wrist target and the palm at ``pose`` (7,), at rest."""
        idx, data = self.index, self.data
        data.mocap_quat[idx.wrist_mocap] = pose[:4]
        data.mocap_pos[idx.wrist_mocap] = pose[4:]
        data.qpos[idx.palm_qpos : idx.palm_qpos + 3] = pose[4:]
        data.qpos[idx.palm_qpos + 3 : idx.palm_qpos + 7] = pose[:4]
        data.qvel[idx.palm_qvel : idx.palm_qvel + 6] = 0.0

    def _object_pose(self) -> np.ndarray:
        """True object pose (7,) [qw qx qy qz x y z], world frame."""
        q = self.data.qpos[self.index.object_qpos : self.index.object_qpos + 7]
        return np.concatenate([q[3:], q[:3]])

    def _update_contacts(self) -> None:
        self._link_contacts, self._depth = link_contacts(self.data, self.index)

    def _get_obs(self) -> dict[str, np.ndarray]:
        return self._observe(self._object_pose())[0]

    def _observe(self, object_pose: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        idx, data = self.index, self.data
        palm = idx.palm_body
        wrist = np.concatenate([data.xquat[palm], data.xpos[palm]])
        observation = np.concatenate(
            [
                wrist,
                data.qpos[idx.finger_qpos],
                data.qvel[idx.finger_qvel],
                self._tracked,
                [self._step_count * self._dt],
            ]
        )
        np.minimum(np.maximum(observation, self._obs_low, out=observation), self._obs_high,
                   out=observation)  # fmt: skip
        ref = self.reference
        k = min(self._step_count + 1, len(ref) - 1)
        reference = np.concatenate([ref.wrist_poses[k], ref.finger_targets[k]])
        rigid = self._rigid[min(self._step_count, len(self._rigid) - 1)]
        distance = float(np.linalg.norm(object_pose[4:] - rigid[4:]))
        time = self._step_count * self._dt
        info = {
            "object_pose": object_pose,
            "tracked_object_pose": self._tracked.copy(),
            "finger_pose": self.link_poses(),
            "wrist_pose": wrist.copy(),
            "link_spheres": self.link_spheres.copy(),
            "contact": bool(self._link_contacts.any()),
            "link_contacts": self._link_contacts.copy(),
            "penetration_depth": self._depth,
            "phase": ref.phase(time),
            "time": time,
            "is_success": distance <= SUCCESS_DISTANCE,
            "_distance": distance,
        }
        return {"observation": observation, "reference": reference}, info

    def _validated_physics(self, physics: dict[str, Any]) -> dict[str, float]:
        if not isinstance(physics, dict):
            raise InvalidArgumentError(f"physics must be a dict with keys {_PHYSICS_KEYS}")
        unknown = set(physics) - set(_PHYSICS_KEYS)
        if unknown:
            raise InvalidArgumentError(
                f"unknown physics keys {sorted(unknown)}; valid keys: {list(_PHYSICS_KEYS)}"
            )
        out = {}
        for key, low in (("mass", 1e-4), ("friction", 0.0)):
            if key in physics:
                value = physics[key]
                if not (is_number(value) and value >= low):
                    raise InvalidArgumentError(
                        f"physics[{key!r}] must be a finite number >= {low:g}, got {value!r}"
                    )
                out[key] = float(value)
        return out

    def _episode_physics(self, rng: np.random.Generator, override) -> dict[str, float]:
        physics = dict(self.default_physics)
        if self.randomize_physics:
            physics["mass"] = self._default_mass * rng.uniform(*self.mass_scale_range)
            physics["friction"] = rng.uniform(*self.friction_range)
        physics.update(self._fixed_physics)
        if override is not None:
            physics.update(self._validated_physics(override))
        return physics

    def _apply_physics(self, physics: dict[str, float]) -> None:
        model, idx = self.model, self.index
        body = idx.object_body
        model.body_mass[body] = physics["mass"]
        model.body_inertia[body] = self._default_inertia * physics["mass"] / self._default_mass
        model.geom_friction[idx.object_geoms, 0] = physics["friction"]
        mujoco.mj_setConst(model, self.data)
        self._physics = {"mass": float(physics["mass"]), "friction": float(physics["friction"])}
