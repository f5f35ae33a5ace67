"""Single-finger pushing of a rigid object on a table, observed through a simulated tracker."""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco import MujocoEnv

from kopt_gym.collision import CollisionChecker, SurfacePoints
from kopt_gym.envs.push.worlds import build_push_model, check_world, gap_friction_factors
from kopt_gym.envs.push.worlds import rest_height as world_rest_height
from kopt_gym.envs.validation import check_range, reset_options, validated_action, validated_vector
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.paths import PUSH_ASSETS_DIR
from kopt_gym.tracker import SimulatedTracker, TrackerNoise, resolve_tracker_noise

__all__ = [
    "PushEnv",
    "PushObject",
    "PUSH_OBJECTS",
    "FINGER_RADIUS",
    "TABLE_HEIGHT",
    "make_push_checker",
]

FINGER_RADIUS = 0.01  # m, finger_collision in push_common.xml
TABLE_HEIGHT = 0.4  # m, z of the table top in the world frame
TABLE_HALF_SIZE = 0.5  # m, half the side of the square table
FRAME_SKIP = 20  # physics steps of 1/600 s per env step of 1/30 s
_FALLEN_Z = TABLE_HEIGHT - 0.05  # m, world z of the object's origin below which it has fallen
_UNIT_QUATERNION = np.array([1.0, 0.0, 0.0, 0.0])  # the finger's orientation (never turns)


@dataclasses.dataclass(frozen=True)
class PushObject:
    """A pushable object: its scene and the geometry the start-state sampler needs (m)."""

    scene: str  # file in assets/push
    rest_height: float  # height of the body origin above the table top at rest
    top_height: float  # height of the object's top above the table top at rest
    reach: float  # max distance of the object's surface from the body origin, horizontally


PUSH_OBJECTS: dict[str, PushObject] = {
    "polyflap": PushObject("scene_polyflap.xml", rest_height=0.05, top_height=0.1, reach=0.071),
    "cylinder": PushObject("scene_cylinder.xml", rest_height=0.035, top_height=0.07, reach=0.07),
    "double_cylinder": PushObject(
        "scene_double_cylinder.xml", rest_height=0.04, top_height=0.08, reach=0.072
    ),
}

_RESET_OPTIONS = ("finger_position", "object_pose", "goal", "physics")
_PHYSICS_KEYS = ("mass", "friction", "com")


class PushEnv(MujocoEnv, utils.EzPickle):
    """A spherical finger pushes a rigid object across a table; the object is seen by a tracker.

    ## Description
    The pushing scene of Kopicki, Belter, Wyatt et al., "Kinematically Optimised Predictions of
    Object Motion": a single rigid spherical finger (radius 1 cm), driven kinematically in 3-D,
    pushes one of three rigid objects on a 1 x 1 m table: ``polyflap`` (an L of two 10 cm plates),
    ``cylinder`` (on its side, so it rolls) or ``double_cylinder`` (two coaxial cylinders of
    different radii). The object's pose reaches the agent only through a simulated monocular
    tracker at 30 Hz (:mod:`kopt_gym.tracker`), with jitter, slowly varying bias and occasional
    jumps. The task is goal-conditioned: push the object to a target position on the table.

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: the finger's displacement during the step in the world frame,
    as a fraction of ``max_displacement`` (m per step). The finger moves in a straight line at
    constant speed within the step. Values outside [-1, 1] are clipped; NaN, infinite or
    wrongly shaped actions raise ``ValueError``.

    ## Observation Space
    ``Dict`` with
    - ``observation`` ``(20,)`` float64: finger pose (7, ``[qw qx qy qz x y z]``, world frame, m),
      **tracked** object pose (7), finger velocity (3, m/s), tracked object velocity (3, m/s,
      finite difference of tracked positions);
    - ``achieved_goal`` ``(2,)``: tracked object position x, y (m);
    - ``desired_goal`` ``(2,)``: target position x, y (m).

    ## Rewards
    ``reward_type="sparse"``: ``-1`` while the achieved goal is farther than
    ``distance_threshold`` from the desired goal, else ``0``. ``"dense"``: minus the distance (m).
    :meth:`compute_reward` works on batches, so SB3's HER can relabel goals.

    ## Starting State
    The object rests at the table centre (x, y uniform in +-``object_xy_noise``), yaw uniform.
    The finger starts ``approach_distance`` from the object's centre (uniform in the range) in a
    uniform random direction, at a height between just above the table and just below the object's
    top. The target is 5-20 cm from the object. ``reset(options=...)`` accepts
    ``finger_position`` (3,), ``object_pose`` (7,), ``goal`` (2,) and ``physics`` (dict with any
    of ``mass`` kg, ``friction``, ``com`` (3,) m offset of the centre of mass in the body frame)
    to replay a recorded push exactly.

    ## Episode End
    Terminates when the object leaves the table (its origin beyond the table's edge or 5 cm below
    its top). Truncates after 330 steps (11 s, the paper's push length) when made through
    ``gymnasium.make``.

    ## Arguments
    - ``object`` (str, ``"polyflap"``): ``"polyflap"``, ``"cylinder"`` or ``"double_cylinder"``.
    - ``world`` (str, ``"matched"``): ``"matched"``, the object is the nominal model of
      ``assets/push/objects``; ``"gap"``, a "real" object that differs from it in shape,
      patchy friction, torsional and rolling friction and contact softness
      (:mod:`kopt_gym.envs.push.worlds` lists every difference). Predictors and the physics
      baselines only know the nominal model.
    - ``randomize_physics`` (bool, False): sample mass, friction and centre of mass per episode:
      mass x U(``mass_scale_range``), friction U(``friction_range``), each centre-of-mass
      coordinate U(+-``com_offset_range``) m. Defaults are in ``assets/push/objects/*.xml``.
    - ``physics`` (dict or None): fixed physical parameters instead of the defaults.
    - ``tracker_noise`` (str, TrackerNoise, dict or None): tracker error levels, a preset name
      (``"none"``, ``"low"``, ``"default"``, ``"high"``, ``"legacy"``; see
      :mod:`kopt_gym.tracker`) or explicit levels; None is ``"default"``.
      ``tracker_noise_scale`` (float, 1.0) multiplies them (0: perfect).
    - ``max_displacement`` (float, 0.01 m): finger displacement per step at action 1 (0.3 m/s).
    - ``reward_type`` (``"sparse"`` | ``"dense"``), ``distance_threshold`` (0.03 m).
    - ``object_xy_noise`` (0.02 m), ``approach_distance`` ((0.10, 0.13) m),
      ``goal_distance`` ((0.05, 0.2) m).
    - ``render_mode``, ``width``, ``height``, ``camera_name``, ``default_camera_config``: as in
      Gymnasium's MuJoCo envs.

    ``info`` holds ``object_pose`` (true), ``tracked_object_pose``, ``finger_pose`` (each (7,)),
    ``contact`` (finger touches object in the simulation), ``penetration_depth`` (m, deepest
    finger-object contact), ``table_penetration_depth`` (m) and ``is_success``; the info of
    ``reset`` also holds ``physics``, the episode's mass (kg), friction and ``com`` offset (m).

    ## Version History
    - v0: initial version. Later in v0: ``world`` and named tracker presets; the default
      tracker error is now mostly a smooth slow bias with small jitter (``"legacy"`` is the
      first version's).
    """

    metadata = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
        "render_fps": 30,
    }

    def __init__(
        self,
        object: str = "polyflap",
        world: str = "matched",
        randomize_physics: bool = False,
        physics: dict[str, Any] | None = None,
        mass_scale_range: tuple[float, float] = (0.6, 1.4),
        friction_range: tuple[float, float] = (0.25, 0.8),
        com_offset_range: float = 0.01,
        tracker_noise: TrackerNoise | str | dict[str, Any] | None = None,
        tracker_noise_scale: float = 1.0,
        max_displacement: float = 0.01,
        reward_type: str = "sparse",
        distance_threshold: float = 0.03,
        object_xy_noise: float = 0.02,
        approach_distance: tuple[float, float] = (0.10, 0.13),
        goal_distance: tuple[float, float] = (0.05, 0.2),
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = None,
        default_camera_config: dict[str, Any] | None = None,
    ) -> None:
        if object not in PUSH_OBJECTS:
            raise InvalidArgumentError(
                f"unknown push object {object!r}; valid objects: {', '.join(PUSH_OBJECTS)}"
            )
        if reward_type not in ("sparse", "dense"):
            raise InvalidArgumentError(
                f"reward_type must be 'sparse' or 'dense', got {reward_type!r}"
            )
        _check_positive("max_displacement", max_displacement)
        _check_positive("distance_threshold", distance_threshold)
        check_range("mass_scale_range", mass_scale_range, low=1e-3)
        check_range("friction_range", friction_range, low=0.0)
        check_range("approach_distance", approach_distance, low=PUSH_OBJECTS[object].reach)
        check_range("goal_distance", goal_distance, low=0.0)
        if not (math.isfinite(com_offset_range) and com_offset_range >= 0):
            raise InvalidArgumentError("com_offset_range must be a finite distance >= 0 m")
        if not (math.isfinite(object_xy_noise) and 0 <= object_xy_noise < 0.2):
            raise InvalidArgumentError("object_xy_noise must be in [0, 0.2) m")
        if not (math.isfinite(tracker_noise_scale) and tracker_noise_scale >= 0):
            raise InvalidArgumentError("tracker_noise_scale must be a finite number >= 0")
        check_world(world)
        noise = resolve_tracker_noise(tracker_noise)

        utils.EzPickle.__init__(
            self, object, world, randomize_physics, physics, mass_scale_range, friction_range,
            com_offset_range, tracker_noise, tracker_noise_scale, max_displacement, reward_type,
            distance_threshold, object_xy_noise, approach_distance, goal_distance, render_mode,
            width, height, camera_name, default_camera_config,
        )  # fmt: skip
        self.object_name = object
        self.world = world
        spec = PUSH_OBJECTS[object]
        self.object_spec = dataclasses.replace(
            spec, rest_height=world_rest_height(object, world, spec.rest_height)
        )
        self.randomize_physics = bool(randomize_physics)
        self.mass_scale_range = tuple(mass_scale_range)
        self.friction_range = tuple(friction_range)
        self.com_offset_range = float(com_offset_range)
        self.max_displacement = float(max_displacement)
        self.reward_type = reward_type
        self.distance_threshold = float(distance_threshold)
        self.object_xy_noise = float(object_xy_noise)
        self.approach_distance = tuple(approach_distance)
        self.goal_distance = tuple(goal_distance)

        # Finite bounds: positions within the room (m), unit quaternions, velocities (m/s).
        pose_low = np.array([-1.0] * 4 + [-5.0, -5.0, -1.0])
        low = np.concatenate([pose_low, pose_low, [-5.0] * 3, [-100.0] * 3])
        observation_space = spaces.Dict(
            {
                "observation": spaces.Box(low, -low, (20,), np.float64),
                "achieved_goal": spaces.Box(-5.0, 5.0, (2,), np.float64),
                "desired_goal": spaces.Box(-5.0, 5.0, (2,), np.float64),
            }
        )
        if default_camera_config is None:
            default_camera_config = {
                "distance": 0.9, "elevation": -40.0, "azimuth": 90.0,
                "lookat": np.array([0.0, 0.0, TABLE_HEIGHT]),
            }  # fmt: skip
        MujocoEnv.__init__(
            self,
            str(PUSH_ASSETS_DIR / self.object_spec.scene),
            FRAME_SKIP,
            observation_space=observation_space,
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name=camera_name,
            default_camera_config=default_camera_config,
        )
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

        model = self.model
        self._object_body = model.body("object").id
        self._object_qpos = model.jnt_qposadr[model.joint("object_free").id]
        self._object_qvel = model.jnt_dofadr[model.joint("object_free").id]
        self._finger_qpos = model.jnt_qposadr[model.joint("finger_x").id]
        self._finger_qvel = model.jnt_dofadr[model.joint("finger_x").id]
        self._finger_geom = model.geom("finger_collision").id
        # (2, 3) [low, high] finger workspace (m, world), from the servos' actrange.
        self.finger_workspace = model.actuator_actrange[:3].T.copy()
        self._object_geoms = np.flatnonzero(
            (model.geom_bodyid == self._object_body) & (model.geom_contype != 0)
        )
        # (ngeom, ngeom) contact pair kind: 1 finger-object, 2 object-table (or floor), else 0.
        table = [model.geom("table_collision").id, model.geom("floor").id]
        self._pair_kind = np.zeros((model.ngeom, model.ngeom), dtype=np.int8)
        for g in self._object_geoms:
            self._pair_kind[g, self._finger_geom] = self._pair_kind[self._finger_geom, g] = 1
            self._pair_kind[g, table] = self._pair_kind[table, g] = 2
        self._default_mass = float(model.body_mass[self._object_body])
        self._default_inertia = model.body_inertia[self._object_body].copy()
        self._default_ipos = model.body_ipos[self._object_body].copy()
        # Patchy friction (gap world): each geom's coefficient is its factor x the episode's.
        factors = gap_friction_factors(object, world)
        self._friction_factors = np.array(
            [factors.get(model.geom(g).name, 1.0) for g in self._object_geoms]
        )
        self._default_friction = float(
            model.geom_friction[self._object_geoms[0], 0] / self._friction_factors[0]
        )
        self.default_physics = {
            "mass": self._default_mass, "friction": self._default_friction,
            "com": np.zeros(3),
        }  # fmt: skip
        self._fixed_physics = self._validated_physics(physics) if physics else {}
        self.tracker_noise = noise.scaled(tracker_noise_scale)
        self.tracker = SimulatedTracker(self.tracker_noise, self.dt)
        self._dt = self.dt
        self._ctrl_scale = self.max_displacement / self._dt  # action 1 -> m/s
        self._sparse = reward_type == "sparse"
        self._physics: dict[str, Any] = dict(self.default_physics)
        self._reset_options: dict[str, Any] = {}
        self._goal = np.zeros(2)
        self._tracked = np.zeros(7)
        self._tracked_prev = np.zeros(7)

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        # MujocoEnv loads self.fullpath; the gap world edits that scene first (:mod:`.worlds`).
        model = build_push_model(self.object_spec.scene, self.object_name, self.world)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options, _RESET_OPTIONS)
        self._reset_options = options
        return super().reset(seed=seed, options=options)

    def step(self, action: np.ndarray):
        # Profiled (scripts/bench_env.py): every microsecond here is ~0.5 % of an env step, so
        # the Python around mj_step is kept to a few numpy calls on small arrays.
        action = validated_action(
            action, 3, "finger displacement x, y, z as a fraction of max_displacement"
        )
        ctrl = self.data.ctrl  # clipped to [-1, 1], then m/s, with ufuncs writing in place
        np.minimum(np.maximum(action, -1.0, out=ctrl), 1.0, out=ctrl)
        ctrl *= self._ctrl_scale
        # No mj_rnePostConstraint (MujocoEnv's default): nothing here reads cacc or cfrc.
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        object_pose = self._object_pose()
        self._tracked_prev = self._tracked
        self._tracked = self.tracker.observe(object_pose)
        obs, info = self._observe(object_pose)
        distance = self._goal_distance
        reward = -float(distance > self.distance_threshold) if self._sparse else -distance
        x, y, z = object_pose[4:].tolist()
        terminated = abs(x) > TABLE_HALF_SIZE or abs(y) > TABLE_HALF_SIZE or z < _FALLEN_Z
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, False, info

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray:
        """Reward for ``(..., 2)`` achieved and desired goals (batch-safe, for HER)."""
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        if self.reward_type == "sparse":
            return -(distance > self.distance_threshold).astype(np.float64)
        return -distance

    def reset_model(self):
        rng = self.np_random
        options = self._reset_options
        self._apply_physics(self._episode_physics(rng, options.get("physics")))

        spec = self.object_spec
        if "object_pose" in options:
            object_pose = validated_vector("object_pose", options["object_pose"], 7)
            object_pose[:4] /= np.linalg.norm(object_pose[:4])
        else:
            yaw = rng.uniform(-np.pi, np.pi)
            xy = rng.uniform(-self.object_xy_noise, self.object_xy_noise, 2)
            object_pose = np.array(
                [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2), *xy, TABLE_HEIGHT + spec.rest_height]
            )
        if "finger_position" in options:
            finger = validated_vector("finger_position", options["finger_position"], 3)
            low, high = self.finger_workspace
            if np.any(finger < low) or np.any(finger > high):
                raise InvalidArgumentError(
                    f"finger_position {finger} is outside the finger workspace "
                    f"[{low}, {high}] (m, world frame)"
                )
        else:
            angle = rng.uniform(-np.pi, np.pi)
            distance = rng.uniform(*self.approach_distance)
            low = FINGER_RADIUS + 0.001  # the finger never collides with the table
            high = max(low, min(spec.top_height - 0.015, 0.06))
            finger = np.array(
                [
                    object_pose[4] + distance * np.cos(angle),
                    object_pose[5] + distance * np.sin(angle),
                    TABLE_HEIGHT + rng.uniform(low, high),
                ]
            )
        if "goal" in options:
            self._goal = validated_vector("goal", options["goal"], 2)
        else:
            angle = rng.uniform(-np.pi, np.pi)
            distance = rng.uniform(*self.goal_distance)
            goal = object_pose[4:6] + distance * np.array([np.cos(angle), np.sin(angle)])
            self._goal = np.clip(goal, -TABLE_HALF_SIZE + 0.05, TABLE_HALF_SIZE - 0.05)

        qpos = self.init_qpos.copy()
        qpos[self._finger_qpos : self._finger_qpos + 3] = finger
        qpos[self._object_qpos : self._object_qpos + 3] = object_pose[4:]
        qpos[self._object_qpos + 3 : self._object_qpos + 7] = object_pose[:4]
        self.set_state(qpos, np.zeros(self.model.nv))
        self.data.act[:] = finger  # the servo's integrated target starts at the finger
        mujoco.mj_forward(self.model, self.data)

        self.tracker.reset(rng)
        self._tracked = self.tracker.observe(self._object_pose())
        self._tracked_prev = self._tracked
        return self._get_obs()

    def _get_reset_info(self) -> dict[str, Any]:
        info = self._observe(self._object_pose())[1]
        info["physics"] = {**self._physics, "com": self._physics["com"].copy()}
        return info

    def collision_checker(
        self, spacing: float = 0.005, seed: int = 0, contact_margin: float = 0.002
    ) -> CollisionChecker:
        """The paper's sphere-to-point checker for this scene: the object's surface points
        (a jittered ``spacing`` grid, m), the finger sphere and the table as a large sphere."""
        return make_push_checker(self.object_name, spacing, seed, contact_margin, self.model)

    # ------------------------------------------------------------------ internals
    def _object_pose(self) -> np.ndarray:
        """True object pose (7,) [qw qx qy qz x y z], world frame."""
        return self.data.qpos.take(self._object_pose_index)

    def _get_obs(self) -> dict[str, np.ndarray]:
        return self._observe(self._object_pose())[0]

    def _observe(self, object_pose: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Observation and info of the current frame.

        Every array handed out is a view of one fresh (38,) buffer, filled by one concatenate
        (disjoint views: changing one leaves the others and later frames alone). Sets
        ``_goal_distance`` (m, tracked object to goal) for the reward.
        """
        data, tracked = self.data, self._tracked
        finger = data.qpos[self._finger_qpos : self._finger_qpos + 3]
        velocity = (tracked[4:] - self._tracked_prev[4:]) / self._dt
        buffer = np.concatenate(
            (
                _UNIT_QUATERNION, finger,  # finger pose (7)
                tracked,  # tracked object pose (7)
                data.qvel[self._finger_qvel : self._finger_qvel + 3], velocity,
                tracked[4:6], self._goal,  # achieved (2), desired (2) goal
                tracked,  # info: tracked object pose (7)
                _UNIT_QUATERNION, finger,  # info: finger pose (7)
            )
        )  # fmt: skip
        obs = {
            "observation": buffer[:20],
            "achieved_goal": buffer[20:22],
            "desired_goal": buffer[22:24],
        }
        ax, ay, gx, gy = buffer[20:24].tolist()
        self._goal_distance = distance = math.hypot(ax - gx, ay - gy)
        finger_depth, table_depth = self._contact_depths()
        info = {
            "object_pose": object_pose,
            "tracked_object_pose": buffer[24:31],
            "finger_pose": buffer[31:38],
            "contact": finger_depth > -1e-4,
            "penetration_depth": max(finger_depth, 0.0),
            "table_penetration_depth": table_depth,
            "is_success": distance <= self.distance_threshold,
        }
        return obs, info

    def _contact_depths(self) -> tuple[float, float]:
        """Deepest finger-object contact (m, -inf if none) and object-table penetration (m)."""
        if self.data.ncon == 0:
            return -np.inf, 0.0
        contact = self.data.contact
        # A plain loop: with the handful of contacts of this scene (< 20), numpy's per-call cost
        # (fancy indexing, masks) is 4x the loop's.
        kinds = self._pair_kind_rows
        finger = table = np.inf  # smallest signed distance (m) per pair kind
        for (g0, g1), dist in zip(contact.geom.tolist(), contact.dist.tolist(), strict=True):
            kind = kinds[g0][g1]
            if kind == 1:
                finger = min(finger, dist)
            elif kind == 2:
                table = min(table, dist)
        return -finger, max(-table, 0.0)

    @functools.cached_property
    def _pair_kind_rows(self) -> list[list[int]]:
        """``_pair_kind`` as nested lists (cheapest to index from Python)."""
        return self._pair_kind.tolist()

    @functools.cached_property
    def _object_pose_index(self) -> np.ndarray:
        """(7,) qpos indices of the object's pose in [qw qx qy qz x y z] order."""
        adr = self._object_qpos
        return np.array([3, 4, 5, 6, 0, 1, 2]) + adr

    def _validated_physics(self, physics: dict[str, Any]) -> dict[str, Any]:
        if not isinstance(physics, dict):
            raise InvalidArgumentError(f"physics must be a dict with keys {_PHYSICS_KEYS}")
        unknown = set(physics) - set(_PHYSICS_KEYS)
        if unknown:
            raise InvalidArgumentError(
                f"unknown physics keys {sorted(unknown)}; valid keys: {list(_PHYSICS_KEYS)}"
            )
        out: dict[str, Any] = {}
        if "mass" in physics:
            out["mass"] = _validated_scalar("physics['mass']", physics["mass"], low=1e-4)
        if "friction" in physics:
            out["friction"] = _validated_scalar("physics['friction']", physics["friction"], low=0)
        if "com" in physics:
            out["com"] = validated_vector("physics['com']", physics["com"], 3)
            if np.abs(out["com"]).max() > 0.05:
                raise InvalidArgumentError("physics['com'] offsets must be within +-0.05 m")
        return out

    def _episode_physics(self, rng: np.random.Generator, override) -> dict[str, Any]:
        physics = dict(self.default_physics)
        if self.randomize_physics:
            physics["mass"] = self._default_mass * rng.uniform(*self.mass_scale_range)
            physics["friction"] = rng.uniform(*self.friction_range)
            physics["com"] = rng.uniform(-self.com_offset_range, self.com_offset_range, 3)
        physics.update(self._fixed_physics)
        if override is not None:
            physics.update(self._validated_physics(override))
        physics["com"] = np.array(physics["com"], dtype=float)
        return physics

    def _apply_physics(self, physics: dict[str, Any]) -> None:
        model, body = self.model, self._object_body
        scale = physics["mass"] / self._default_mass
        model.body_mass[body] = physics["mass"]
        model.body_inertia[body] = self._default_inertia * scale
        model.body_ipos[body] = self._default_ipos + physics["com"]
        model.geom_friction[self._object_geoms, 0] = physics["friction"] * self._friction_factors
        mujoco.mj_setConst(model, self.data)  # recompute mass-dependent constants
        self._physics = {
            "mass": float(physics["mass"]),
            "friction": float(physics["friction"]),
            "com": physics["com"].copy(),
        }


def make_push_checker(
    object_name: str,
    spacing: float = 0.005,
    seed: int = 0,
    contact_margin: float = 0.002,
    model: mujoco.MjModel | None = None,
) -> CollisionChecker:
    """Collision checker of a push object (see :meth:`PushEnv.collision_checker`)."""
    if object_name not in PUSH_OBJECTS:
        raise InvalidArgumentError(
            f"unknown push object {object_name!r}; valid objects: {', '.join(PUSH_OBJECTS)}"
        )
    if model is None:
        model = mujoco.MjModel.from_xml_path(str(PUSH_ASSETS_DIR / PUSH_OBJECTS[object_name].scene))
    surface = SurfacePoints.from_body(model, "object", spacing=spacing, rng=seed)
    return CollisionChecker(surface, FINGER_RADIUS, TABLE_HEIGHT, contact_margin=contact_margin)


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise InvalidArgumentError(f"{name} must be a finite number > 0, got {value!r}")


def _validated_scalar(name: str, value, low: float) -> float:
    if not (isinstance(value, int | float | np.floating) and math.isfinite(value) and value >= low):
        raise InvalidArgumentError(f"{name} must be a finite number >= {low:g}, got {value!r}")
    return float(value)
