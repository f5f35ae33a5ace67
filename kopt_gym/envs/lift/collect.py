"""Lift data: the scripted reference-following policy's episodes as trajectories with K links.

Each episode becomes a :class:`LiftEpisode`: a :class:`kopt_gym.dataset.Trajectory` with
``finger_pose`` ``(T, K, 7)`` (the K = 3 finger links), the true and tracked object poses,
``contact`` (any link on the object) and the object's ``physics`` (mass kg, friction), plus what
the lift adds: the reference the wrist followed, the pre-grasp scan, the wrist poses and the
per-link contacts. T = 451 frames (15 s at 30 Hz, frame 0 the reset).

Like the push benchmark's, the object's physics is hidden from predictors and the same for all
episodes of one (seed, object): :func:`hidden_physics` draws it (mass x U(0.7, 1.3) of the
nominal, friction U(0.5, 1.0)); ``Trajectory.physics`` records it for analysis only.

:func:`save_lifts` writes the trajectories as a ``kopt_gym.trajectories`` HDF5 file (K-link
layout) and the rest beside it as ``<stem>.lift.npz``; :func:`load_lifts` reads both back.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from kopt_gym.dataset import DatasetMetadata, Trajectory, TrajectoryDataset, TrajectoryWriter
from kopt_gym.envs.lift.objects import LIFT_OBJECTS, check_object
from kopt_gym.envs.lift.reference import LiftReference
from kopt_gym.errors import DatasetError, InvalidArgumentError
from kopt_gym.io import atomic_path
from kopt_gym.scanner import DepthScan

__all__ = [
    "LIFT_ENV_ID",
    "LiftEpisode",
    "hidden_physics",
    "record_lift",
    "collect_lifts",
    "save_lifts",
    "load_lifts",
]

LIFT_ENV_ID = "kopt_gym/MultiContactLift-v0"
_REFERENCE_ARRAYS = ("wrist_poses", "finger_targets", "closing", "phase_ends", "carry")
_REFERENCE_SCALARS = ("dt", "grasp_offset", "grasp_height", "lift_height", "squeeze")
_SCAN_ARRAYS = ("points", "geom_ids", "body_ids", "view", "camera_poses", "frame_pose")


@dataclasses.dataclass(frozen=True, eq=False)
class LiftEpisode:
    """One recorded lift.

    Attributes:
        trajectory: ``finger_pose`` ``(T, K, 7)``, object poses ``(T, 7)``, contact, physics.
        reference: the reference the wrist followed.
        scan: the pre-grasp scan (``points`` ``(N, 3)``, object frame).
        wrist_pose: ``(T, 7)`` palm poses, world frame.
        link_contacts: ``(T, K)`` bool, each link on the object.
        link_spheres: ``(K, S, 4)`` ``[x y z r]`` link spheres, link frames.
    """

    trajectory: Trajectory
    reference: LiftReference
    scan: DepthScan
    wrist_pose: np.ndarray
    link_contacts: np.ndarray
    link_spheres: np.ndarray


def hidden_physics(object_name: str, seed: int) -> dict[str, float]:
    """The hidden mass (kg) and friction of ``object_name`` for data seed ``seed``."""
    obj = check_object(object_name)
    rng = np.random.default_rng([seed, list(LIFT_OBJECTS).index(obj.name), 12])
    env = gym.make(LIFT_ENV_ID, object=object_name, scan_on_reset=False).unwrapped
    mass = env.default_physics["mass"] * rng.uniform(0.7, 1.3)
    env.close()
    return {"mass": float(mass), "friction": float(rng.uniform(0.5, 1.0))}


def record_lift(env: gym.Env, seed: int, options: dict[str, Any] | None = None) -> LiftEpisode:
    """Run one episode of the scripted policy (the zero residual: follow the reference) to its
    end (450 steps, or until the object leaves the table) and return it."""
    base = env.unwrapped
    obs, info = env.reset(seed=seed, options=options)
    if "object_scan" not in info:
        raise InvalidArgumentError("record_lift needs an env made with scan_on_reset=True")
    frames = [info]
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    terminated = False
    for _ in range(len(base.reference) - 1):
        obs, _, terminated, _, info = env.step(action)
        frames.append(info)
        if terminated:
            break
    trajectory = Trajectory(
        finger_pose=np.stack([f["finger_pose"] for f in frames]),
        object_pose=np.stack([f["object_pose"] for f in frames]),
        tracked_object_pose=np.stack([f["tracked_object_pose"] for f in frames]),
        contact=np.array([f["contact"] for f in frames], dtype=bool),
        object_name=base.object_name,
        physics=frames[0]["physics"],
        seed=int(seed),
        terminated=bool(terminated),
    )
    return LiftEpisode(
        trajectory=trajectory,
        reference=frames[0]["reference"],
        scan=frames[0]["object_scan"],
        wrist_pose=np.stack([f["wrist_pose"] for f in frames]),
        link_contacts=np.stack([f["link_contacts"] for f in frames]),
        link_spheres=frames[0]["link_spheres"],
    )


def collect_lifts(
    object_name: str,
    episodes: int = 12,
    seed: int = 0,
    physics: dict[str, float] | str | None = "hidden",
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
) -> list[LiftEpisode]:
    """``episodes`` lifts of one object, each with its own randomised reference (reset seeds
    drawn from ``seed``). ``physics``: ``"hidden"`` (:func:`hidden_physics` of ``seed``), a dict
    (mass, friction) or None (the nominal model)."""
    check_object(object_name)
    if not (isinstance(episodes, int) and episodes >= 1):
        raise InvalidArgumentError(f"episodes must be an int >= 1, got {episodes!r}")
    if physics == "hidden":
        physics = hidden_physics(object_name, seed)
    elif physics is not None and not isinstance(physics, dict):
        raise InvalidArgumentError("physics must be 'hidden', a dict (mass, friction) or None")
    kwargs = {**(env_kwargs or {}), "object": object_name}
    if physics is not None:
        kwargs["physics"] = physics
    env = gym.make(LIFT_ENV_ID, **kwargs)
    seeds = np.random.SeedSequence([seed, 12]).generate_state(episodes)
    out = [
        record_lift(env, int(s))
        for s in tqdm(seeds, desc=f"lift {object_name}", disable=not progress)
    ]
    env.close()
    return out


def _extras_path(path: Path) -> Path:
    return path.with_suffix(".lift.npz")


def save_lifts(path: str | os.PathLike, episodes: Sequence[LiftEpisode]) -> Path:
    """Write ``episodes`` to ``path`` (HDF5 trajectories) and ``<stem>.lift.npz`` (references,
    scans, wrist poses, link contacts, link spheres), each atomically. Returns ``path``."""
    path = Path(path)
    if not episodes:
        raise InvalidArgumentError("save_lifts needs at least one episode")
    metadata = DatasetMetadata(
        env_id=LIFT_ENV_ID, extra={"kind": "lift", "object": episodes[0].trajectory.object_name}
    )
    with TrajectoryWriter(path, metadata) as writer:
        for episode in episodes:
            writer.append(episode.trajectory)
    arrays: dict[str, np.ndarray] = {"link_spheres": episodes[0].link_spheres}
    for i, ep in enumerate(episodes):
        arrays[f"{i}/wrist_pose"] = ep.wrist_pose
        arrays[f"{i}/link_contacts"] = ep.link_contacts
        for name in _REFERENCE_ARRAYS:
            arrays[f"{i}/reference/{name}"] = getattr(ep.reference, name)
        for name in _SCAN_ARRAYS:
            arrays[f"{i}/scan/{name}"] = getattr(ep.scan, name)
    scalars = [{n: getattr(ep.reference, n) for n in _REFERENCE_SCALARS} for ep in episodes]
    arrays["reference_scalars"] = np.array(json.dumps(scalars))
    with atomic_path(_extras_path(path), ".npz") as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    return path


def load_lifts(path: str | os.PathLike) -> list[LiftEpisode]:
    """Read what :func:`save_lifts` wrote."""
    path = Path(path)
    extras = _extras_path(path)
    if not extras.is_file():
        raise DatasetError(f"{extras} is missing; write lifts with kopt_gym.envs.lift.collect")
    with TrajectoryDataset.open(path) as dataset:
        trajectories = list(dataset)
    with np.load(extras) as z:
        scalars = json.loads(str(z["reference_scalars"]))
        if len(scalars) != len(trajectories):
            raise DatasetError(
                f"{extras} holds {len(scalars)} episodes, {path} {len(trajectories)}"
            )
        out = []
        for i, traj in enumerate(trajectories):
            reference = LiftReference(
                **{n: z[f"{i}/reference/{n}"] for n in _REFERENCE_ARRAYS}, **scalars[i]
            )
            scan = DepthScan(**{n: z[f"{i}/scan/{n}"] for n in _SCAN_ARRAYS})
            out.append(
                LiftEpisode(
                    trajectory=traj,
                    reference=reference,
                    scan=scan,
                    wrist_pose=z[f"{i}/wrist_pose"],
                    link_contacts=z[f"{i}/link_contacts"],
                    link_spheres=z["link_spheres"],
                )
            )
    return out
