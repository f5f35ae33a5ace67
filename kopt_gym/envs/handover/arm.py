"""What a grasp planner needs of the arm, without stepping the env: batched forward kinematics,
the tool frame, joint limits and a batched collision query.

:class:`ArmKinematics` reads the kinematic tree from an ``MjModel`` (body offsets, joint axes and
anchors, ``qpos0``) and evaluates it for a batch of joint vectors: one pass down the chain per
configuration, each step a constant 3x3 product plus a rotation about the joint axis, so
thousands of configurations cost about a millisecond (``mj_kinematics`` works on one
``MjData`` at a time; a Python loop over it is the reference ``scripts/bench_handover_arm.py``
compares against). It reproduces ``mj_kinematics`` to float precision (tested).

:class:`ArmCollisionChecker` approximates every moving link of the arm and gripper by spheres
that cover its collision geometry (fitted once from the model: slabs along each geom's principal
axis, each sphere enclosing the convex hull's surface in its slab), and checks a batch of
configurations against

- the table (the scene's ``table`` box geom; the floor plane),
- the person's hand and forearm (capsules and a box, rigidly attached to the object's bottom, so
  placed by the object pose),
- the object, given as a point cloud in its body frame (the scanned partial cloud the planner
  sees, or true surface points) at a given object pose: distance from each sphere to the nearest
  point (exact: a kd-tree), after a bounding-sphere broad phase,
- the arm itself (link pairs at least two joints apart, minus sphere pairs that always or never
  overlap).

Clearances are signed distances in m (negative: penetration). Frames: world. The recursion and
the query's inner loop are compiled (:mod:`kopt_gym.envs.handover.kernels`, numba).
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from kopt_gym import geometry, quaternion
from kopt_gym.collision import SurfacePoints
from kopt_gym.envs.handover import kernels, robot
from kopt_gym.envs.handover.kernels import (
    nearest_distances,
    person_sdf,
    point_tree,
    sphere_clearances,
)
from kopt_gym.envs.handover.objects import check_object, object_surface
from kopt_gym.envs.handover.scene import (
    ROBOT_PREFIX,
    PersonGeom,
    build_scene,
    grip_offset,
    person_hand_geoms,
)
from kopt_gym.errors import InvalidArgumentError

__all__ = [
    "ArmKinematics",
    "FKResult",
    "LinkSpheres",
    "fit_link_spheres",
    "ArmCollisionChecker",
    "ArmClearance",
    "SELF_PAIR_CANDIDATES",
    "make_arm_checker",
]


class FKResult(NamedTuple):
    """Forward kinematics of a batch of ``B`` configurations (world frame, m).

    Attributes:
        positions: ``(B, L, 3)`` origins of the chain's bodies (:attr:`ArmKinematics.bodies`).
        rotations: ``(B, L, 3, 3)`` their orientations (columns: body axes in the world).
        tool: ``(B, 7)`` tool-frame poses ``[qw qx qy qz x y z]``.
    """

    positions: np.ndarray
    rotations: np.ndarray
    tool: np.ndarray


class ArmKinematics:
    """Batched forward kinematics of the Panda as it sits in a model.

    Args:
        model: a model holding the Panda (the handover scene, or :func:`robot.panda_model`).
        prefix: the name prefix the Panda was attached with (``"robot/"`` in the scene).

    Attributes:
        bodies: names of the chain's moving bodies, in kinematic order (link1..link7, fingers).
        joint_limits: ``(7, 2)`` arm joint ranges (rad).
        max_opening: the gripper's full stroke (m).
        base_pose: ``(7,)`` world pose of the arm's base (link0).
        tool_offset: ``(7,)`` pose of the tool frame in link7's frame.
    """

    def __init__(self, model: mujoco.MjModel, prefix: str = "") -> None:
        self.prefix = prefix
        names = [*robot.ARM_BODIES, *robot.FINGER_BODIES]
        ids = []
        for name in (robot.BASE_BODY, *names):
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + name)
            if bid < 0:
                raise InvalidArgumentError(
                    f"the model has no body {prefix + name!r}: is the Panda attached with "
                    f"prefix {prefix!r}?"
                )
            ids.append(bid)
        self.body_ids = np.asarray(ids[1:])
        self.bodies = tuple(prefix + n for n in names)
        # Static world pose of the base (a chain of fixed bodies from the world).
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        base = ids[0]
        if model.body_dofnum[base] != 0 or model.body_mocapid[base] >= 0:
            raise InvalidArgumentError("the arm's base body must be fixed to the world")
        self._base_rot = data.xmat[base].reshape(3, 3).copy()
        self._base_pos = data.xpos[base].copy()
        self.base_pose = np.concatenate([data.xquat[base], data.xpos[base]])
        # Per chain body: parent index in the chain (-1: the base), static offset, joint.
        self._parent = []
        self._offset_rot, self._offset_pos = [], []
        self._joint_kind, self._joint_axis, self._joint_anchor, self._qpos0 = [], [], [], []
        self._qpos_index = []
        index = {bid: i for i, bid in enumerate(self.body_ids)}
        for bid in self.body_ids:
            parent = model.body_parentid[bid]
            self._parent.append(-1 if parent == base else index[parent])
            if self._parent[-1] == -1 and parent != base:
                raise InvalidArgumentError("the arm's chain must hang from its base body")
            self._offset_rot.append(quaternion.to_matrix(model.body_quat[bid]))
            self._offset_pos.append(model.body_pos[bid].copy())
            if model.body_jntnum[bid] != 1:
                raise InvalidArgumentError("every arm body must have exactly one joint")
            joint = model.body_jntadr[bid]
            kind = mujoco.mjtJoint(model.jnt_type[joint])
            if kind not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                raise InvalidArgumentError("arm joints must be hinges or slides")
            self._joint_kind.append(int(kind))
            self._joint_axis.append(model.jnt_axis[joint].copy())
            self._joint_anchor.append(model.jnt_pos[joint].copy())
            self._qpos0.append(float(model.qpos0[model.jnt_qposadr[joint]]))
            self._qpos_index.append(int(model.jnt_qposadr[joint]))
        self.qpos_index = np.asarray(self._qpos_index)  # (9,) where the chain's joints sit in qpos
        arm_joints = [model.joint(prefix + j).id for j in robot.ARM_JOINTS]
        self.joint_limits = model.jnt_range[arm_joints].copy()  # (7, 2)
        finger = model.joint(prefix + robot.FINGER_JOINTS[0]).id
        self.max_opening = 2.0 * float(model.jnt_range[finger, 1])
        site = model.site(prefix + robot.TOOL_SITE)
        if model.site_bodyid[site.id] != self.body_ids[6]:
            raise InvalidArgumentError("the tool site must be on link7")
        self.tool_offset = np.concatenate([model.site_quat[site.id], model.site_pos[site.id]])
        self._tool_rot = quaternion.to_matrix(model.site_quat[site.id])
        self._tool_pos = model.site_pos[site.id].copy()
        self._precompute_joint_frames()

    def _precompute_joint_frames(self) -> None:
        """Constants of the joint-frame recursion used by :meth:`forward`.

        Each body's "joint frame" is its frame turned by a fixed ``A_i`` that maps z onto the
        joint axis, so the joint itself is a rotation about z (or a shift along z): two
        multiply-adds per column instead of a general 3x3 product. With ``J_i = R_i A_i``:
        ``J_i = J_parent C_i Rz(q_i)``, ``C_i = A_parent^T R0_i A_i``, and positions
        ``p_i = p_parent + J_parent (A_parent^T p0_i)``.
        """
        align = []
        for axis in self._joint_axis:
            rotation, _ = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])
            align.append(rotation.as_matrix())
        self._align = align
        self._c, self._p = [], []
        for i, parent in enumerate(self._parent):
            parent_align = self._base_rot if parent < 0 else align[parent]
            parent_pos = self._base_pos if parent < 0 else 0.0
            if parent < 0:  # J_parent = identity, the base rotation folded into C
                self._c.append(self._base_rot @ self._offset_rot[i] @ align[i])
                self._p.append(self._base_pos + self._base_rot @ self._offset_pos[i])
            else:
                self._c.append(parent_align.T @ self._offset_rot[i] @ align[i])
                self._p.append(parent_align.T @ self._offset_pos[i] + parent_pos)
        self._anchor = [a.T @ p for a, p in zip(align, self._joint_anchor, strict=True)]
        self._tool_rot_j = align[6].T @ self._tool_rot
        self._tool_pos_j = align[6].T @ self._tool_pos
        # the same constants as arrays, for kernels.joint_frames
        self._recursion = (
            np.asarray(self._qpos0, dtype=float),
            np.asarray(self._parent, dtype=np.int64),
            np.asarray([k == mujoco.mjtJoint.mjJNT_HINGE for k in self._joint_kind]),
            np.ascontiguousarray(self._c, dtype=float),
            np.ascontiguousarray(self._p, dtype=float),
            np.ascontiguousarray(self._anchor, dtype=float),
        )

    @property
    def n_joints(self) -> int:
        return 7

    def _joints(self, q: np.ndarray, opening) -> tuple[np.ndarray, bool]:
        q = np.asarray(q, dtype=float)
        single = q.ndim == 1
        q = q[None] if single else q
        if q.ndim != 2 or q.shape[1] != 7:
            raise InvalidArgumentError(
                f"joint vectors must have shape (B, 7) or (7,) (rad), got {np.shape(q)}"
            )
        if not np.isfinite(q).all():
            raise InvalidArgumentError("joint vectors must be finite")
        finger = np.broadcast_to(np.asarray(opening, dtype=float) / 2.0, (len(q),))
        return np.column_stack([q, finger, finger]), single

    def joint_frames(
        self, q: np.ndarray, opening: float | np.ndarray = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """The recursion's raw output: per chain body its joint frame ``J_i = R_i A_i``
        ``(L, B, 3, 3)`` and origin ``(L, B, 3)`` (world, m). :meth:`forward` turns them into
        body frames; the collision checker uses them directly (its sphere centres are stored in
        the joint frames)."""
        joints, _ = self._joints(q, opening)
        return kernels.joint_frames(joints, *self._recursion)

    def tool_from_frames(self, frames: np.ndarray, origins: np.ndarray) -> np.ndarray:
        """Tool-frame poses ``(B, 7)`` (world) from :meth:`joint_frames`' output, so a caller
        that also needs the collision spheres runs the recursion once."""
        return kernels.tool_poses(frames[6], origins[6], self._tool_rot_j, self._tool_pos_j)

    def forward(self, q: np.ndarray, opening: float | np.ndarray = 0.0) -> FKResult:
        """Forward kinematics of ``q`` ``(B, 7)`` (rad) with gripper opening ``opening`` (m,
        scalar or ``(B,)``); a single ``(7,)`` vector gives B = 1."""
        frames, origins = self.joint_frames(q, opening)
        batch, n = len(origins[0]), len(frames)
        rotations = np.empty((batch, n, 3, 3))
        for i in range(n):  # body frames R_i = J_i A_i^T
            rotations[:, i] = (frames[i].reshape(-1, 3) @ self._align[i].T).reshape(batch, 3, 3)
        return FKResult(
            np.stack(origins, axis=1), rotations, self.tool_from_frames(frames, origins)
        )

    def tool_pose(self, q: np.ndarray, opening: float | np.ndarray = 0.0) -> np.ndarray:
        """Tool-frame poses ``(B, 7)`` (or ``(7,)`` for one ``(7,)`` vector), world frame."""
        _, single = self._joints(q, opening)
        tool = self.tool_from_frames(*self.joint_frames(q, opening))
        return tool[0] if single else tool

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """``(B,)`` every joint inside its range."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        low, high = self.joint_limits.T
        return np.all((q >= low) & (q <= high), axis=1)


# ------------------------------------------------------------------------------- spheres


class LinkSpheres(NamedTuple):
    """Spheres covering the arm's links: ``body`` ``(S,)`` index into
    :attr:`ArmKinematics.bodies`, ``centre`` ``(S, 3)`` in that body's frame (m), ``radius``
    ``(S,)`` (m)."""

    body: np.ndarray
    centre: np.ndarray
    radius: np.ndarray


def _hull_surface_points(vertices: np.ndarray, spacing: float, rng) -> np.ndarray:
    """Vertices plus area-weighted random points on the convex hull's facets."""
    hull = ConvexHull(vertices)
    tri = vertices[hull.simplices]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n = max(1, int(math.ceil(area.sum() / spacing**2)))
    face = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.uniform(size=n)), rng.uniform(size=n)
    w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    samples = np.einsum("nk,nkj->nj", w, tri[face])
    return np.concatenate([vertices[hull.vertices], samples])


def _slab_spheres(points: np.ndarray, max_spheres: int) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering ``points`` ``(K, 3)``: the points are cut into slabs along their
    principal axis, about half as thick as the cloud is wide (so a sphere is ~1.1x the
    cross-section's radius), and each slab gets the sphere about its bounding box's centre that
    encloses all its points."""
    mean = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    axis = vt[0]
    t = (points - mean) @ axis
    perp = (points - mean) - np.outer(t, axis)
    width = 2.0 * np.max(np.linalg.norm(perp, axis=1))
    length = t.max() - t.min()
    n = int(np.clip(math.ceil(2.0 * length / max(width, 1e-6)), 1, max_spheres))
    edges = np.linspace(t.min(), t.max(), n + 1)
    slab = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n - 1)
    centres, radii = [], []
    for i in range(n):
        inside = points[slab == i]
        if len(inside) == 0:
            continue
        centre = (inside.min(axis=0) + inside.max(axis=0)) / 2
        centres.append(centre)
        radii.append(np.max(np.linalg.norm(inside - centre, axis=1)))
    return np.asarray(centres), np.asarray(radii)


def fit_link_spheres(
    model: mujoco.MjModel,
    kinematics: ArmKinematics,
    spacing: float = 0.004,
    max_spheres_per_geom: int = 8,
    seed: int = 0,
) -> LinkSpheres:
    """Spheres covering the collision geoms of the arm's moving bodies (link1..7, fingers).

    Mesh geoms (MuJoCo collides them as their convex hull) get slab spheres each; a body made of
    primitives (the fingers' capsules and box) gets slab spheres over the dense surface points
    of all its primitives. ``spacing`` (m) is the density of the fitted points.
    """
    rng = np.random.default_rng(seed)
    bodies, centres, radii = [], [], []
    for index, bid in enumerate(kinematics.body_ids):
        geoms = np.flatnonzero(
            (model.geom_bodyid == bid) & ((model.geom_contype != 0) | (model.geom_conaffinity != 0))
        )
        meshes = [g for g in geoms if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
        for g in meshes:
            mesh = model.geom_dataid[g]
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            vertices = np.asarray(model.mesh_vert[start : start + count], dtype=float)
            points = _hull_surface_points(vertices, spacing, rng)
            points = points @ quaternion.to_matrix(model.geom_quat[g]).T + model.geom_pos[g]
            c, r = _slab_spheres(points, max_spheres_per_geom)
            bodies.append(np.full(len(r), index))
            centres.append(c)
            radii.append(r)
        if len(meshes) < len(geoms):
            if meshes:
                raise InvalidArgumentError(
                    f"body {model.body(bid).name!r} mixes mesh and primitive collision geoms"
                )
            points = SurfacePoints.from_body(model, int(bid), spacing=spacing, rng=rng).points
            c, r = _slab_spheres(points, max_spheres_per_geom)
            bodies.append(np.full(len(r), index))
            centres.append(c)
            radii.append(r)
    return LinkSpheres(np.concatenate(bodies), np.concatenate(centres), np.concatenate(radii))


# ---------------------------------------------------------------------- collision query


class ArmClearance(NamedTuple):
    """Signed clearances (m; < 0 is penetration) of ``B`` configurations, per chain body
    (``L`` = :attr:`ArmKinematics.bodies`); ``inf`` where nothing is near.

    Attributes:
        table: ``(B, L)`` to the table box and the floor.
        person: ``(B, L)`` to the person's hand and forearm.
        object: ``(B, L)`` to the object's points.
        self_collision: ``(B,)`` smallest clearance between link pairs >= 3 joints apart.
    """

    table: np.ndarray
    person: np.ndarray
    object: np.ndarray
    self_collision: np.ndarray

    def min_table(self) -> np.ndarray:
        return self.table.min(axis=1)

    def min_person(self) -> np.ndarray:
        return self.person.min(axis=1)

    def min_object(self, bodies: Sequence[int] | None = None) -> np.ndarray:
        """Smallest object clearance over the chain bodies ``bodies`` (indices; None: all). A
        planner checking a grip leaves the fingers (indices 7, 8) out."""
        cols = self.object if bodies is None else self.object[:, list(bodies)]
        return cols.min(axis=1)

    def collides(
        self, margin: float = 0.0, object_bodies: Sequence[int] | None = None
    ) -> np.ndarray:
        """``(B,)`` any clearance below ``margin`` (m)."""
        return (
            (self.min_table() < margin)
            | (self.min_person() < margin)
            | (self.min_object(object_bodies) < margin)
            | (self.self_collision < margin)
        )


# Self-collision candidates: chain bodies link1..7 = 0..6 and the fingers 7, 8 (both one joint
# below link7), at least two joints apart. Sphere pairs that overlap in more than a fifth of
# random configurations (near a joint, the conservative spheres nearly always touch) or in none
# are then disabled, as MoveIt's setup assistant builds its allowed-collision matrix.
_DEPTH = (0, 1, 2, 3, 4, 5, 6, 7, 7)
SELF_PAIR_CANDIDATES = tuple(
    (a, b) for a in range(9) for b in range(a + 1, 9) if _DEPTH[b] - _DEPTH[a] >= 2
)


class ArmCollisionChecker:
    """Batched collision query of arm configurations against the handover scene.

    Args:
        kinematics: the arm's kinematics in the scene.
        spheres: link spheres (:func:`fit_link_spheres`), grouped by body in chain order.
        table: ``(centre (3,), half sizes (3,))`` of the axis-aligned table box (world, m).
        person: the person's hand primitives in the grip frame (:func:`scene.person_hand_geoms`).
        grip_offset: ``(7,)`` object pose in the grip frame (:func:`scene.grip_offset`).
        object_points: ``(K, 3)`` object points in its body frame (m), e.g. the scanned cloud.
        floor_height: z of the floor plane (m).
        padding: added to every sphere radius (m), on top of the fit's own cover.
        self_collision_samples: random configurations used to disable sphere pairs that always
            or never overlap (seeded, deterministic).
    """

    def __init__(
        self,
        kinematics: ArmKinematics,
        spheres: LinkSpheres,
        table: tuple[np.ndarray, np.ndarray],
        person: Sequence[PersonGeom],
        grip_offset: np.ndarray,
        object_points: np.ndarray,
        floor_height: float = 0.0,
        padding: float = 0.001,
        self_collision_samples: int = 4000,
    ) -> None:
        if np.any(np.diff(spheres.body) < 0):
            raise InvalidArgumentError("spheres must be grouped by body in chain order")
        self.kinematics = kinematics
        self.spheres = LinkSpheres(spheres.body, spheres.centre, spheres.radius + padding)
        self.table_centre = np.asarray(table[0], dtype=float)
        self.table_half = np.asarray(table[1], dtype=float)
        self.floor_height = float(floor_height)
        self.person = tuple(person)
        self.hand_in_object = geometry.inverse(np.asarray(grip_offset, dtype=float))
        self._capsules = [g for g in self.person if g.kind == "capsule"]
        self._boxes = [g for g in self.person if g.kind == "box"]
        if len(self._capsules) + len(self._boxes) != len(self.person):
            raise InvalidArgumentError("person geoms must be boxes or capsules")
        # (start, segment, radius) per capsule and (centre, half sizes) per box, grip frame
        caps, boxes = self._capsules, self._boxes
        self._person_arrays = (
            np.array([g.a for g in caps], dtype=float).reshape(-1, 3),
            np.array([np.subtract(g.b, g.a) for g in caps], dtype=float).reshape(-1, 3),
            np.array([g.size[0] for g in caps], dtype=float),
            np.array([g.a for g in boxes], dtype=float).reshape(-1, 3),
            np.array([g.size for g in boxes], dtype=float).reshape(-1, 3),
        )
        # bounding sphere of the person's hand (grip frame), for the broad phase
        corners = [np.asarray(g.a) + np.asarray(g.size) * sign for g in self._boxes
                   for sign in ((1, 1, 1), (-1, -1, -1))]  # fmt: skip
        ends = [np.asarray(e) for g in self._capsules for e in (g.a, g.b)]
        self._person_centre = np.mean(corners + ends, axis=0)
        self._person_radius = max(
            [np.linalg.norm(c - self._person_centre) for c in corners]
            + [np.linalg.norm(np.asarray(e) - self._person_centre) + g.size[0]
               for g in self._capsules for e in (g.a, g.b)]
        )  # fmt: skip
        self.set_object_points(object_points)
        self._placed = None  # (object pose bytes, _placement's arrays) of the last shared pose
        body = self.spheres.body
        # sphere centres in their body's joint frame (A_i^T c): (3, n_i) per body for
        # sphere_centres, (S, 3) in sphere order for the compiled query
        self._centres_by_link = [
            kinematics._align[i].T @ self.spheres.centre[body == i].T
            for i in range(len(kinematics.bodies))
        ]
        self._local_centres = np.concatenate([c.T for c in self._centres_by_link])
        self._pair_a, self._pair_b = self._self_pairs(self_collision_samples)
        self._pair_r = self.spheres.radius[self._pair_a] + self.spheres.radius[self._pair_b]

    def _self_pairs(self, samples: int) -> tuple[np.ndarray, np.ndarray]:
        body = self.spheres.body
        pair_a, pair_b = [], []
        for a, b in SELF_PAIR_CANDIDATES:
            ia, ib = np.flatnonzero(body == a), np.flatnonzero(body == b)
            pair_a.append(np.repeat(ia, len(ib)))
            pair_b.append(np.tile(ib, len(ia)))
        pair_a, pair_b = np.concatenate(pair_a), np.concatenate(pair_b)
        if samples <= 0:
            return pair_a, pair_b
        low, high = self.kinematics.joint_limits.T
        rng = np.random.default_rng(0)
        q = rng.uniform(low, high, (samples, 7))
        opening = rng.uniform(0.0, self.kinematics.max_opening, samples)
        centres = self.sphere_centres(q, opening)  # (3, S, B)
        gap = np.linalg.norm(centres[:, pair_a] - centres[:, pair_b], axis=0)  # (P, B)
        reach = self.spheres.radius[pair_a] + self.spheres.radius[pair_b]
        overlap = (gap < reach[:, None]).mean(axis=1)
        keep = (overlap > 0) & (overlap < 0.2)
        return pair_a[keep], pair_b[keep]

    def set_object_points(self, points: np.ndarray) -> None:
        """Replace the object's point set ``(K, 3)`` (body frame, m)."""
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise InvalidArgumentError(
                f"object points must have shape (K, 3), K >= 1, got {points.shape}"
            )
        self.object_points = points
        self._tree = point_tree(points)
        self._object_centre = points.mean(axis=0)
        self._object_radius = float(np.max(np.linalg.norm(points - self._object_centre, axis=1)))

    def sphere_centres(
        self, q: np.ndarray, opening: float | np.ndarray = 0.0, frames: tuple | None = None
    ) -> np.ndarray:
        """World centres of the link spheres, laid out ``(3, S, B)`` (coordinate, sphere,
        configuration: every later step works on contiguous ``(S, B)`` rows). ``frames``:
        ``kinematics.joint_frames(q, opening)`` if the caller has it already."""
        frames, origins = self.kinematics.joint_frames(q, opening) if frames is None else frames
        batch = len(origins[0])
        # float32 from here on: 0.1 um resolution at 1 m, half the memory traffic of float64
        out = np.empty((3, len(self.spheres.radius), batch), dtype=np.float32)
        start = 0
        for i, local in enumerate(self._centres_by_link):
            n = local.shape[1]
            if n == 0:
                continue
            # (B, 3, 3) @ (3, n) as one GEMM, then to (3, n, B)
            rotated = (frames[i].reshape(-1, 3) @ local).reshape(batch, 3, n)
            out[:, start : start + n] = rotated.transpose(1, 2, 0) + origins[i].T[:, None, :]
            start += n
        return out

    def check(
        self,
        q: np.ndarray,
        object_pose: np.ndarray,
        opening: float | np.ndarray = 0.0,
        person: bool = True,
        self_collision: bool = True,
        frames: tuple | None = None,
    ) -> ArmClearance:
        """Clearances of configurations ``q`` ``(B, 7)`` with the object at ``object_pose``
        (``(7,)`` shared or ``(B, 7)``, world) and the person's hand holding it (``person=False``
        after the person has let go). ``self_collision=False`` skips the arm-arm pairs (about a
        third of the cost; ``self_collision`` is then inf). ``frames``: the output of
        ``kinematics.joint_frames(q, opening)``, to reuse a forward pass already made."""
        if frames is None:
            frames = self.kinematics.joint_frames(q, opening)
        rotations, origins = frames
        batch = len(origins[0])
        poses = np.asarray(object_pose, dtype=float)
        if poses.shape not in ((7,), (batch, 7)) or not np.isfinite(poses).all():
            raise InvalidArgumentError(
                f"object_pose must be finite with shape (7,) or ({batch}, 7), got {poses.shape}"
            )
        hand_rot, hand_pos, object_rot, object_pos = self._placement(poses)
        table, person_d, object_d, self_d = sphere_clearances(
            rotations, origins, self._local_centres, self.spheres.body,
            self.spheres.radius, self.table_centre, self.table_half, self.floor_height,
            hand_rot, hand_pos, bool(person), self._person_centre, self._person_radius,
            *self._person_arrays, object_rot, object_pos, self._object_centre,
            self._object_radius, *self._tree, self._pair_a, self._pair_b, self._pair_r,
            bool(self_collision),
        )  # fmt: skip
        return ArmClearance(table=table, person=person_d, object=object_d, self_collision=self_d)

    def _placement(self, poses: np.ndarray) -> tuple[np.ndarray, ...]:
        """Rotation matrices ``(H, 3, 3)`` and positions ``(H, 3)`` of the person's grip frame
        and of the object for object poses ``(7,)`` (H = 1) or ``(B, 7)``; the last shared pose's
        are kept (an IK calls :meth:`check` several times per cycle at one object pose)."""
        key = poses.tobytes() if poses.ndim == 1 else None
        if key is not None and self._placed is not None and self._placed[0] == key:
            return self._placed[1]
        poses = poses.reshape(-1, 7)
        hand = geometry.compose(poses, self.hand_in_object)  # grip frame in the world
        placed = (
            np.ascontiguousarray(geometry.rotation_matrices(hand[:, :4])), hand[:, 4:].copy(),
            np.ascontiguousarray(geometry.rotation_matrices(poses[:, :4])), poses[:, 4:].copy(),
        )  # fmt: skip
        if key is not None:
            self._placed = (key, placed)
        return placed

    def person_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance ``(N,)`` (m) of points ``(N, 3)`` given in the *object* frame to the
        person's hand and forearm (rigidly attached to the object)."""
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3:
            raise InvalidArgumentError(f"points must be (N, 3), got {points.shape}")
        grip = geometry.inverse(self.hand_in_object)  # object frame -> person's grip frame
        rot = geometry.rotation_matrices(grip[:4])[0]
        return person_sdf(np.ascontiguousarray(points @ rot.T + grip[4:]), *self._person_arrays)

    def object_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance ``(N,)`` (m) of points ``(N, 3)`` (object frame) to the nearest object point."""
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3:
            raise InvalidArgumentError(f"points must be (N, 3), got {points.shape}")
        return nearest_distances(np.ascontiguousarray(points), *self._tree)


@functools.cache
def _template_checker(object_name: str) -> ArmCollisionChecker:
    obj = check_object(object_name)
    model = build_scene(object_name)
    kinematics = ArmKinematics(model, ROBOT_PREFIX)
    spheres = fit_link_spheres(model, kinematics)
    table = model.geom("table").id
    return ArmCollisionChecker(
        kinematics,
        spheres,
        (model.geom_pos[table].copy(), model.geom_size[table].copy()),
        person_hand_geoms(obj),
        grip_offset(obj),
        object_surface(object_name).points,
    )


def make_arm_checker(
    object_name: str,
    object_points: np.ndarray | None = None,
    model: mujoco.MjModel | None = None,
    kinematics: ArmKinematics | None = None,
) -> ArmCollisionChecker:
    """The collision query for the handover scene of ``object_name``.

    Args:
        object_name: a handover object (it fixes the person's hand geometry).
        object_points: ``(K, 3)`` object points in its body frame (m); default its true surface
            points (:func:`objects.object_surface`). A planner passes the scanned cloud.
        model: unused unless given: then its table geom must match the scene's (a check that
            the checker describes the same world as the env that asks for it).
        kinematics: the caller's kinematics of the same arm (e.g. the env's): the checker then
            shares it, so an IK can pass one forward pass to both the tool poses and the
            spheres (``check(..., frames=...)``).
    """
    template = _template_checker(object_name)
    if model is not None:
        table = model.geom("table").id
        if not np.allclose(model.geom_pos[table], template.table_centre):
            raise InvalidArgumentError("the model's table differs from the handover scene's")
    checker = copy.copy(template)
    if kinematics is not None:
        # the same chain and the same joint frames at a few configurations
        probe = np.random.default_rng(0).uniform(*template.kinematics.joint_limits.T, (3, 7))
        ours, theirs = kinematics.joint_frames(probe), template.kinematics.joint_frames(probe)
        same = kinematics.bodies == template.kinematics.bodies and all(
            np.allclose(a, b, atol=1e-9) for a, b in zip(ours, theirs, strict=True)
        )
        if not same:
            raise InvalidArgumentError("kinematics must describe the handover scene's arm")
        checker.kinematics = kinematics
    if object_points is not None:
        checker.set_object_points(object_points)
    return checker
