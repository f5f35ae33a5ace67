"""Gymnasium wrappers: run a motion predictor open loop beside an env and draw its prediction."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.error import ResetNeeded

from kopt_gym.errors import InvalidArgumentError, NotFittedError
from kopt_gym.geometry import compose, make_pose, rotation_matrices

if TYPE_CHECKING:  # at run time predictors would be a cyclic import (predictors -> kopt_gym)
    from predictors.base import MotionPredictor

__all__ = ["PredictionObserver"]

_SOURCE_KEYS = {"tracked": "tracked_object_pose", "true": "object_pose"}
# Modes whose frame is a colour image; a translucent ghost would corrupt a depth image.
_GHOST_MODES = ("rgb_array", "rgbd_tuple", "human")
# Geoms the scene can draw from type and size alone; others are drawn as their bounding box.
_PRIMITIVES = np.array(
    [
        mujoco.mjtGeom.mjGEOM_PLANE,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_BOX,
    ],
    dtype=int,
)


class PredictionObserver(gym.Wrapper):
    """Runs a fitted motion predictor open loop alongside an env and shows its prediction.

    At ``reset`` the predictor starts from the reset info with the object at rest: the object
    pose of frame 0 (``info["tracked_object_pose"]`` for ``source="tracked"``, the true
    ``info["object_pose"]`` for ``source="true"``) is used as both frames 0 and 1, and so is the
    manipulator's state ``info[manipulator_key]`` (the finger pose ``info["finger_pose"]`` by
    default; the hand's ``info["joint_angles"]`` for ``kopt_gym/ShadowHandTrack-v0``). After
    every ``step`` the wrapper calls ``predictor.predict(info[manipulator_key])``, feeding
    nothing back from the env (the papers' open-loop prediction), and stores the predicted
    object pose in ``info[info_key]``; the reset info holds the start pose there. The env's
    observations, rewards and physics are unchanged.

    Poses are ``(7,) [qw qx qy qz x y z]`` in the world frame, positions in m; an object pose is
    the pose of the frame of the MuJoCo body ``"object"`` (the frame its geoms'
    ``model.geom_pos`` / ``geom_quat`` are given in). One step is one predictor frame.

    With ``ghost=True``, ``render()`` draws the latest prediction as a translucent copy of the
    object in colour ``ghost_rgba`` (RGBA in [0, 1]): for each collision geom ``g`` of the object
    (``env.unwrapped._object_geoms``, else the geoms of body ``"object"`` with ``contype != 0``)
    a geom of the same type and size at the world pose ``T^{W,O_pred} T^{O,g}``. Mesh, height
    field and SDF geoms are drawn as their bounding box (``model.geom_aabb``) with a warning.
    The ghost is a renderer marker (``BaseRender.add_marker``), added to the scene after
    ``mjv_updateScene`` and cleared by the viewer after the frame: the MuJoCo model is not
    modified, the ghost never collides, and markers do not accumulate over frames. It is drawn
    in ``rgb_array``, ``rgbd_tuple`` (whose depth then holds it too) and ``human`` modes, not in
    ``depth_array``. In ``human`` mode the frame the env renders inside ``step`` has no ghost
    (the prediction for that frame is made after ``step`` returns); call ``render()`` on this
    wrapper for a frame with it.

    Args:
        env: an env whose ``reset`` and ``step`` info hold ``manipulator_key`` and the
            ``source`` pose (e.g. ``kopt_gym/Push-v0``, or ``kopt_gym/ShadowHandTrack-v0`` with
            ``source="true"``); for ``ghost=True`` a Gymnasium ``MujocoEnv``.
        predictor: a fitted :class:`predictors.base.MotionPredictor`.
        source: ``"tracked"`` (start from the tracker's pose, as a robot would) or ``"true"``.
        ghost: draw the prediction in ``render()``.
        ghost_rgba: colour and opacity of the ghost.
        info_key: the info key the prediction is stored under.
        manipulator_key: the info key of the manipulator's state given to the predictor: a
            ``(7,)`` pose for ``"finger_pose"``, else any finite 1-D vector of a fixed size
            (e.g. ``"joint_angles"``, the hand's ``(24,)`` joint angles in rad).

    Raises:
        NotFittedError: the predictor is not fitted.
        InvalidArgumentError: a bad argument, an env without an object body for the ghost, or
            (at ``reset`` / ``step``) an env whose info lacks the needed keys.
    """

    def __init__(
        self,
        env: gym.Env,
        predictor: MotionPredictor,
        source: str = "tracked",
        ghost: bool = True,
        ghost_rgba: Sequence[float] = (0.1, 0.8, 0.2, 0.35),
        info_key: str = "predicted_object_pose",
        manipulator_key: str = "finger_pose",
    ) -> None:
        super().__init__(env)
        for method in ("reset", "predict"):
            if not callable(getattr(predictor, method, None)):
                raise InvalidArgumentError(
                    f"predictor must be a MotionPredictor with reset() and predict(), got "
                    f"{type(predictor).__name__}"
                )
        if not predictor.is_fitted:
            name = type(predictor).__name__
            raise NotFittedError(
                f"PredictionObserver needs a fitted predictor, but this {name} is not fitted; "
                f"call fit(dataset) or {name}.load(path) first"
            )
        if source not in _SOURCE_KEYS:
            raise InvalidArgumentError(
                f"source must be one of {list(_SOURCE_KEYS)} (start from the tracked or the "
                f"true object pose), got {source!r}"
            )
        if not (isinstance(info_key, str) and info_key):
            raise InvalidArgumentError(f"info_key must be a non-empty string, got {info_key!r}")
        if not (isinstance(manipulator_key, str) and manipulator_key):
            raise InvalidArgumentError(
                f"manipulator_key must be a non-empty string, got {manipulator_key!r}"
            )
        rgba = np.asarray(ghost_rgba, dtype=np.float32)
        if rgba.shape != (4,) or not ((rgba >= 0) & (rgba <= 1)).all():  # NaN fails too
            raise InvalidArgumentError(
                f"ghost_rgba must be 4 numbers (red, green, blue, opacity) in [0, 1], "
                f"got {ghost_rgba!r}"
            )
        self.predictor = predictor
        self.source = source
        self.ghost = bool(ghost)
        self.ghost_rgba = rgba
        self.info_key = info_key
        self.manipulator_key = manipulator_key
        self._manipulator_size: int | None = None  # fixed at reset unless a (7,) pose
        self._object_key = _SOURCE_KEYS[source]
        self._prediction: np.ndarray | None = None  # (7,) latest predicted object pose
        if self.ghost:
            self._renderer, self._ghost_geoms = _ghost_target(env)

    @property
    def predicted_object_pose(self) -> np.ndarray | None:
        """Latest predicted object pose ``(7,)`` (world frame, m); None before ``reset``."""
        return None if self._prediction is None else self._prediction.copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        info = dict(info)  # add our key without touching a dict the env may keep
        object_pose, manipulator = self._poses(info, "reset")
        self._start(object_pose, manipulator, info)
        self._prediction = object_pose
        info[self.info_key] = object_pose.copy()
        return obs, info

    def step(self, action):
        if self._prediction is None:
            raise ResetNeeded("call reset() before step(): the predictor starts at reset")
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        manipulator = self._manipulator(info, "step")
        prediction = np.array(self._estimate(manipulator, info), dtype=float)
        if prediction.shape != (7,):
            raise InvalidArgumentError(
                f"{type(self.predictor).__name__}.predict returned shape {prediction.shape}; "
                "a predictor must return one (7,) [qw qx qy qz x y z] pose"
            )
        self._prediction = prediction
        info[self.info_key] = prediction.copy()
        return obs, reward, terminated, truncated, info

    def render(self):
        mode = self.env.render_mode
        if not (self.ghost and self._prediction is not None and mode in _GHOST_MODES):
            return self.env.render()
        markers = self._ghost_markers(self._prediction)
        if not markers:
            return self.env.render()
        # The viewer is made lazily by the renderer; get it (as env.render() would) so the
        # markers can be queued before the frame. The viewer clears its markers after drawing.
        viewer = self._renderer._get_viewer(mode)
        ours = []
        for marker in markers:
            viewer.add_marker(**marker)
            ours.append(viewer._markers[-1])
        try:
            return self.env.render()
        finally:
            # Normally already cleared by the viewer; this covers a render that raised.
            viewer._markers[:] = [m for m in viewer._markers if all(m is not o for o in ours)]

    # ------------------------------------------------------------------ internals
    def _start(self, object_pose: np.ndarray, manipulator: np.ndarray, info: dict) -> None:
        """Start the predictor at reset (subclasses with another interface override this)."""
        # Frame 0 twice: the object is at rest when the episode starts.
        self.predictor.reset(np.stack([object_pose] * 2), np.stack([manipulator] * 2))

    def _estimate(self, manipulator: np.ndarray, info: dict) -> np.ndarray:
        """The predictor's next object pose ``(7,)`` after a step."""
        return self.predictor.predict(manipulator)

    def _poses(self, info: dict[str, Any], where: str) -> tuple[np.ndarray, np.ndarray]:
        missing = [k for k in (self._object_key, self.manipulator_key) if k not in info]
        if missing:
            raise InvalidArgumentError(self._missing_message(missing, info, where))
        self._manipulator_size = None
        object_pose = self._pose(info, self._object_key, where)
        manipulator = self._manipulator(info, where)
        self._manipulator_size = manipulator.size
        return object_pose, manipulator

    def _manipulator(self, info: dict[str, Any], where: str) -> np.ndarray:
        """``info[manipulator_key]``: a (7,) pose for ``finger_pose``, else a finite vector of
        the size it had at reset."""
        key = self.manipulator_key
        if key == "finger_pose":
            return self._pose(info, key, where)
        if key not in info:
            raise InvalidArgumentError(self._missing_message([key], info, where))
        value = np.array(info[key], dtype=float).reshape(-1)
        size = self._manipulator_size
        if not (value.size and np.isfinite(value).all()) or size not in (None, value.size):
            expected = "a non-empty" if size is None else f"a ({size},)"
            raise InvalidArgumentError(
                f"info[{key!r}] from {where} must be {expected} finite vector, got {info[key]!r}"
            )
        return value

    def _pose(self, info: dict[str, Any], key: str, where: str) -> np.ndarray:
        if key not in info:
            raise InvalidArgumentError(self._missing_message([key], info, where))
        pose = np.array(info[key], dtype=float).reshape(-1)
        if pose.shape != (7,) or not np.isfinite(pose).all():
            raise InvalidArgumentError(
                f"info[{key!r}] from {where} must be a finite (7,) [qw qx qy qz x y z] pose, "
                f"got {info[key]!r}"
            )
        return pose

    def _missing_message(self, missing: list[str], info: dict[str, Any], where: str) -> str:
        env_name = self.env.spec.id if self.env.spec is not None else type(self.env).__name__
        return (
            f"PredictionObserver(source={self.source!r}) needs info keys "
            f"{[self._object_key, self.manipulator_key]} from {where}, but the info of "
            f"{env_name} lacks {missing} (it has {sorted(map(str, info))}); wrap an env that "
            "reports object and manipulator poses, such as kopt_gym/Push-v0, or choose "
            "source and manipulator_key to match the env's info"
        )

    def _ghost_markers(self, object_pose: np.ndarray) -> list[dict[str, Any]]:
        """Renderer markers of the object's geoms at ``object_pose`` (world frame, m)."""
        if np.linalg.norm(object_pose[:4]) < 1e-9:
            return []  # no rotation to draw with (a predictor fault); skip the ghost
        model = self.env.unwrapped.model
        geoms = self._ghost_geoms
        types = model.geom_type[geoms]
        sizes = model.geom_size[geoms].copy()  # (G, 3)
        local = make_pose(model.geom_quat[geoms], model.geom_pos[geoms])  # (G, 7), body frame
        boxed = ~np.isin(types, _PRIMITIVES)
        if boxed.any():  # bounding box centre (geom frame) and half sizes
            aabb = model.geom_aabb[geoms[boxed]]  # (B, 6)
            local[boxed] = compose(local[boxed], make_pose([1.0, 0.0, 0.0, 0.0], aabb[:, :3]))
            sizes[boxed] = aabb[:, 3:]
            types = np.where(boxed, int(mujoco.mjtGeom.mjGEOM_BOX), types)
        world = compose(object_pose, local)  # (G, 7): T^{W,O} T^{O,g}
        mats = rotation_matrices(world[:, :4]).reshape(-1, 9)  # (G, 9)
        return [
            {
                "type": mujoco.mjtGeom(int(t)),
                "size": size,
                "pos": pose[4:],
                "mat": mat,
                "rgba": self.ghost_rgba,
            }
            for t, size, pose, mat in zip(types, sizes, world, mats, strict=True)
        ]


def _ghost_target(env: gym.Env) -> tuple[Any, np.ndarray]:
    """The env's MuJoCo renderer and the ids of the object's collision geoms."""
    unwrapped = env.unwrapped
    renderer = getattr(unwrapped, "mujoco_renderer", None)
    model = getattr(unwrapped, "model", None)
    if renderer is None or not hasattr(renderer, "_get_viewer") or model is None:
        raise InvalidArgumentError(
            f"ghost=True draws the prediction with a Gymnasium MujocoEnv's renderer, but "
            f"{type(unwrapped).__name__} has no mujoco_renderer or model; pass ghost=False"
        )
    geoms = getattr(unwrapped, "_object_geoms", None)
    if geoms is None:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
        if body < 0:
            raise InvalidArgumentError(
                f"ghost=True draws the MuJoCo body 'object', but {type(unwrapped).__name__}'s "
                "model has no body of that name; pass ghost=False"
            )
        geoms = np.flatnonzero((model.geom_bodyid == body) & (model.geom_contype != 0))
    geoms = np.asarray(geoms, dtype=int).reshape(-1)
    if len(geoms) == 0:
        raise InvalidArgumentError(
            "the body 'object' has no collision geoms (contype != 0) to draw; pass ghost=False"
        )
    others = geoms[~np.isin(model.geom_type[geoms], _PRIMITIVES)]
    if others.size:
        names = [model.geom(g).name or str(g) for g in others]
        warnings.warn(
            f"object geoms {names} are meshes, height fields or SDFs; the ghost draws them as "
            "their bounding boxes",
            stacklevel=3,
        )
    return renderer, geoms
