"""Sphere-to-point collision checking (paper, sec. III).

The object is a set of points on its surface, stored once in the object's **body frame** (m).
Fingers are spheres (centre in the **world** frame, radius in m) and the ground is one more
sphere of large radius whose centre lies directly below the object, so that finger-object and
object-table contacts are checked the same way (paper, sec. IV, eq. (9)). The penetration depth of
a point ``p`` into a sphere ``(c, r)`` is ``max(0, r - ||p - c||)`` in metres.

Instead of moving the ``K`` points into the world for every candidate pose, the ``S`` sphere
centres are moved into the object's body frame (``S`` is small), and squared distances are
``|p|^2 + |c|^2 - 2 p.c`` from one batched matrix product: cost ``O(P K S)`` with no
``(P, K, S, 3)`` temporary. In float64 this loses nothing that matters: for a 1 km ground sphere
the distance error is about 1e-13 m.

A manipulator of K contact links (e.g. a hand's finger links) is described by
:class:`LinkSpheres`: S spheres fixed in each link's frame, ``(K, S, 4)`` ``[x y z r]``, padded
with ``r = 0`` spheres that never collide; :meth:`CollisionChecker.check_links` moves them to
the world with the links' poses and checks them like fingers.

Surface points come from :meth:`SurfacePoints.from_body` (a randomly perturbed regular grid on
the collision geoms of a MuJoCo body, the paper's choice) or from a point cloud
(:meth:`SurfacePoints.from_point_cloud`). Distances are measured to the points, not to the true
surface, so penetrations are resolved up to about half the point spacing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from kopt_gym import geometry, quaternion
from kopt_gym.errors import InvalidArgumentError

__all__ = [
    "SurfacePoints",
    "LinkSpheres",
    "CollisionChecker",
    "CollisionResult",
    "sphere_point_distances",
    "sphere_point_depths",
    "ground_sphere_centres",
    "DEFAULT_GROUND_RADIUS",
]

DEFAULT_GROUND_RADIUS = 1000.0  # m; the ground sphere's radius (paper, sec. IV)

# A point of one geom is dropped when a point this far outside it (along its outward normal) is
# inside or on another geom of the body: this removes points strictly inside another geom and
# points on faces glued to another geom (e.g. stacked boxes), but keeps coplanar exposed faces.
_EXPOSURE_EPS = 1e-6  # m


# --------------------------------------------------------------------------------------------
# validation helpers


def _float_array(value, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"{name} must be a numeric array, got {type(value)!r}") from exc
    return arr


def _check_finite(arr: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        raise InvalidArgumentError(
            f"{name} contains NaN or infinite values; pass finite numbers (m for positions)"
        )


def _points3(value, name: str) -> np.ndarray:
    arr = _float_array(value, name)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidArgumentError(f"{name} must have shape (K, 3), got {arr.shape}")
    _check_finite(arr, name)
    return arr


def _poses(value, name: str = "object_poses") -> tuple[np.ndarray, bool]:
    """``(P, 7)`` float poses and whether a single ``(7,)`` pose was given."""
    arr = _float_array(value, name)
    single = arr.ndim == 1
    if single:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise InvalidArgumentError(
            f"{name} must have shape (P, 7) or (7,) [qw qx qy qz x y z], got {np.shape(value)}"
        )
    _check_finite(arr, name)
    if np.any(np.linalg.norm(arr[:, :4], axis=1) < 1e-12):
        raise InvalidArgumentError(f"{name} has a zero quaternion; pass unit quaternions")
    return arr, single


def _non_negative(value, name: str) -> float:
    try:
        val = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(val) or val < 0.0:
        raise InvalidArgumentError(f"{name} must be finite and >= 0, got {value!r}")
    return val


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise InvalidArgumentError(
        f"rng must be None, an int seed or a np.random.Generator, got {rng!r}"
    )


# --------------------------------------------------------------------------------------------
# surface sampling in a geom's own frame; every sampler returns (points (n, 3), normals (n, 3))


def _cells(length: float, spacing: float) -> tuple[int, float]:
    """Number of grid cells along a parameter range and the cell size."""
    n = max(1, round(length / spacing))
    return n, length / n


def _jittered(centres: np.ndarray, step, jitter: float, rng, lo=None, hi=None) -> np.ndarray:
    """Cell centres plus uniform noise of up to ``jitter * step``, clipped to ``[lo, hi]``."""
    out = centres + rng.uniform(-1.0, 1.0, centres.shape) * jitter * step
    return out if lo is None else np.clip(out, lo, hi)


def _rect(half_u: float, half_v: float, spacing: float, jitter: float, rng) -> np.ndarray:
    """Jittered grid on the rectangle ``[-hu, hu] x [-hv, hv]``: ``(n, 2)``."""
    nu, du = _cells(2 * half_u, spacing)
    nv, dv = _cells(2 * half_v, spacing)
    u, v = np.meshgrid(-half_u + (np.arange(nu) + 0.5) * du, -half_v + (np.arange(nv) + 0.5) * dv)
    u = _jittered(u.ravel(), du, jitter, rng, -half_u, half_u)
    v = _jittered(v.ravel(), dv, jitter, rng, -half_v, half_v)
    return np.stack([u, v], axis=1)


def _box(size: np.ndarray, spacing: float, jitter: float, rng) -> tuple[np.ndarray, np.ndarray]:
    pts, nrm = [], []
    for axis in range(3):
        u_ax, v_ax = [a for a in range(3) if a != axis]
        for sign in (-1.0, 1.0):
            uv = _rect(size[u_ax], size[v_ax], spacing, jitter, rng)
            p = np.zeros((len(uv), 3))
            p[:, axis] = sign * size[axis]
            p[:, u_ax], p[:, v_ax] = uv[:, 0], uv[:, 1]
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p)
            nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)


def _sphere_patch(
    radius: float, theta0: float, theta1: float, spacing: float, jitter: float, rng
) -> tuple[np.ndarray, np.ndarray]:
    """Sphere zone between polar angles ``theta0..theta1``: latitude bands with a number of cells
    proportional to their circumference, so the cells are about ``spacing`` square."""
    nt, dt = _cells(radius * (theta1 - theta0), spacing)
    dt /= radius  # rad
    theta_c = theta0 + (np.arange(nt) + 0.5) * dt
    n_phi = np.maximum(1, np.round(2 * np.pi * radius * np.sin(theta_c) / spacing)).astype(int)
    band = np.repeat(np.arange(nt), n_phi)
    idx = np.arange(band.size) - np.repeat(np.cumsum(n_phi) - n_phi, n_phi)  # index in band
    dphi = 2 * np.pi / n_phi[band]
    theta = _jittered(theta_c[band], dt, jitter, rng, theta0, theta1)
    phi = _jittered((idx + 0.5) * dphi, dphi, jitter, rng)
    normals = np.stack(
        [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1
    )
    return radius * normals, normals


def _tube(radius: float, half: float, spacing: float, jitter: float, rng):
    """Side of a z-aligned cylinder, ``|z| <= half``."""
    nphi, dphi = _cells(2 * np.pi, spacing / radius)
    nphi = max(nphi, 3)
    dphi = 2 * np.pi / nphi
    nz, dz = _cells(2 * half, spacing)
    phi, z = np.meshgrid((np.arange(nphi) + 0.5) * dphi, -half + (np.arange(nz) + 0.5) * dz)
    phi = _jittered(phi.ravel(), dphi, jitter, rng)
    z = _jittered(z.ravel(), dz, jitter, rng, -half, half)
    normals = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=1)
    return np.column_stack([radius * normals[:, :2], z]), normals


def _disc(radius: float, z: float, sign: float, spacing: float, jitter: float, rng):
    """Disc of ``radius`` at height ``z`` with normal ``sign * e_z``: rings of cells."""
    nr, dr = _cells(radius, spacing)
    rho_c = (np.arange(nr) + 0.5) * dr
    n_phi = np.maximum(1, np.round(2 * np.pi * rho_c / spacing)).astype(int)
    ring = np.repeat(np.arange(nr), n_phi)
    idx = np.arange(ring.size) - np.repeat(np.cumsum(n_phi) - n_phi, n_phi)
    dphi = 2 * np.pi / n_phi[ring]
    rho = _jittered(rho_c[ring], dr, jitter, rng, 0.0, radius)
    phi = _jittered((idx + 0.5) * dphi, dphi, jitter, rng)
    pts = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), np.full_like(rho, z)])
    normals = np.zeros_like(pts)
    normals[:, 2] = sign
    return pts, normals


def _cylinder(size, spacing, jitter, rng):
    radius, half = size[0], size[1]
    parts = [
        _tube(radius, half, spacing, jitter, rng),
        _disc(radius, half, 1.0, spacing, jitter, rng),
        _disc(radius, -half, -1.0, spacing, jitter, rng),
    ]
    return np.concatenate([p for p, _ in parts]), np.concatenate([n for _, n in parts])


def _capsule(size, spacing, jitter, rng):
    radius, half = size[0], size[1]
    top = _sphere_patch(radius, 0.0, np.pi / 2, spacing, jitter, rng)
    bottom = _sphere_patch(radius, np.pi / 2, np.pi, spacing, jitter, rng)
    parts = [
        _tube(radius, half, spacing, jitter, rng),
        (top[0] + [0.0, 0.0, half], top[1]),
        (bottom[0] - [0.0, 0.0, half], bottom[1]),
    ]
    return np.concatenate([p for p, _ in parts]), np.concatenate([n for _, n in parts])


def _ellipsoid(size, spacing, jitter, rng):
    # Sample the sphere of the largest semi-axis, then scale: spacing is at most ``spacing``.
    scale = np.max(size)
    unit, _ = _sphere_patch(1.0, 0.0, np.pi, spacing / scale, jitter, rng)
    normals = unit / size
    return unit * size, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _mesh_arrays(model: mujoco.MjModel, geom: int) -> tuple[np.ndarray, np.ndarray]:
    mesh = model.geom_dataid[geom]
    va, vn = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    fa, fn = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    verts = np.asarray(model.mesh_vert[va : va + vn], dtype=float)
    faces = np.asarray(model.mesh_face[fa : fa + fn], dtype=int)
    return verts, faces


def _mesh(verts: np.ndarray, faces: np.ndarray, spacing: float, rng):
    """Area-weighted random points on the faces (no grid; ``jitter`` does not apply).

    One point per ``spacing**2`` of area; faces are picked by systematic sampling along the
    cumulative area, so every face gets its share of points up to one.
    """
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    cross = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cross, axis=1)  # twice the face areas
    if np.sum(np.einsum("ij,ij->i", a, cross)) < 0.0:  # faces wound inwards: flip normals
        cross = -cross
    keep = area2 > 0.0
    a, b, c, cross, area2 = a[keep], b[keep], c[keep], cross[keep], area2[keep]
    n = max(1, round(0.5 * area2.sum() / spacing**2))
    cum = np.cumsum(area2)
    u = (np.arange(n) + rng.uniform()) / n * cum[-1]
    face = np.minimum(np.searchsorted(cum, u, side="right"), len(cum) - 1)
    r1, r2 = np.sqrt(rng.uniform(size=n)), rng.uniform(size=n)
    w = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)  # uniform barycentric weights
    pts = w[:, :1] * a[face] + w[:, 1:2] * b[face] + w[:, 2:] * c[face]
    return pts, cross[face] / area2[face, None]


# --------------------------------------------------------------------------------------------
# closed inside tests in a geom's own frame, ``(n, 3) -> (n,)`` bool


def _inside_fn(model: mujoco.MjModel, geom: int):
    gtype, size = model.geom_type[geom], np.asarray(model.geom_size[geom], dtype=float)
    g = mujoco.mjtGeom
    if gtype == g.mjGEOM_BOX:
        return lambda p: np.all(np.abs(p) <= size, axis=1)
    if gtype == g.mjGEOM_SPHERE:
        return lambda p: np.einsum("ij,ij->i", p, p) <= size[0] ** 2
    if gtype == g.mjGEOM_ELLIPSOID:
        return lambda p: np.sum((p / size) ** 2, axis=1) <= 1.0
    if gtype == g.mjGEOM_CYLINDER:
        return lambda p: (
            (p[:, 0] ** 2 + p[:, 1] ** 2 <= size[0] ** 2) & (np.abs(p[:, 2]) <= size[1])
        )
    if gtype == g.mjGEOM_CAPSULE:

        def capsule(p):
            axial = np.clip(p[:, 2], -size[1], size[1])
            return p[:, 0] ** 2 + p[:, 1] ** 2 + (p[:, 2] - axial) ** 2 <= size[0] ** 2

        return capsule
    if gtype == g.mjGEOM_MESH:
        # MuJoCo collides meshes as their convex hull, so "inside" means inside the hull.
        verts, _ = _mesh_arrays(model, geom)
        try:
            eq = ConvexHull(verts).equations  # (F, 4), outward normals
        except QhullError:  # flat mesh: no interior
            return lambda p: np.zeros(len(p), dtype=bool)
        return lambda p: np.all(p @ eq[:, :3].T + eq[:, 3] <= 1e-12, axis=1)
    raise AssertionError("unreachable: geom type checked before")  # pragma: no cover


_SUPPORTED = {"box", "sphere", "capsule", "ellipsoid", "cylinder", "mesh"}


def _geom_type_name(gtype: int) -> str:
    return mujoco.mjtGeom(gtype).name.removeprefix("mjGEOM_").lower()


def _sample_geom(model, geom, spacing, jitter, rng) -> tuple[np.ndarray, np.ndarray]:
    gtype, size = model.geom_type[geom], np.asarray(model.geom_size[geom], dtype=float)
    g = mujoco.mjtGeom
    if gtype == g.mjGEOM_BOX:
        return _box(size, spacing, jitter, rng)
    if gtype == g.mjGEOM_SPHERE:
        return _sphere_patch(size[0], 0.0, np.pi, spacing, jitter, rng)
    if gtype == g.mjGEOM_ELLIPSOID:
        return _ellipsoid(size, spacing, jitter, rng)
    if gtype == g.mjGEOM_CYLINDER:
        return _cylinder(size, spacing, jitter, rng)
    if gtype == g.mjGEOM_CAPSULE:
        return _capsule(size, spacing, jitter, rng)
    return _mesh(*_mesh_arrays(model, geom), spacing, rng)


def _body_id(model: mujoco.MjModel, body: int | str) -> int:
    if isinstance(body, str):
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if bid < 0:
            names = [model.body(i).name for i in range(model.nbody)]
            raise InvalidArgumentError(f"no body named {body!r} in the model; bodies: {names}")
        return bid
    if isinstance(body, (int, np.integer)) and 0 <= body < model.nbody:
        return int(body)
    raise InvalidArgumentError(
        f"body must be a body name or an index in [0, {model.nbody}), got {body!r}"
    )


# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SurfacePoints:
    """Points on an object's surface in its body frame.

    Attributes:
        points: ``(K, 3)`` positions in the object's body frame, m (read-only).
        normals: ``(K, 3)`` unit outward normals in the body frame, or ``None``.
    """

    points: np.ndarray
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        points = _points3(self.points, "points").copy()
        if len(points) == 0:
            raise InvalidArgumentError("points is empty; an object needs at least one point")
        points.flags.writeable = False
        object.__setattr__(self, "points", points)
        if self.normals is not None:
            normals = _points3(self.normals, "normals")
            if normals.shape != points.shape:
                raise InvalidArgumentError(
                    f"normals must have the same shape as points {points.shape}, got "
                    f"{normals.shape}"
                )
            norm = np.linalg.norm(normals, axis=1, keepdims=True)
            if np.any(norm < 1e-12):
                raise InvalidArgumentError("normals contain zero vectors; pass outward normals")
            normals = normals / norm
            normals.flags.writeable = False
            object.__setattr__(self, "normals", normals)

    def __len__(self) -> int:
        return len(self.points)

    def world(self, poses: np.ndarray) -> np.ndarray:
        """World points, m: poses ``(P, 7)`` -> ``(P, K, 3)``; one pose ``(7,)`` -> ``(K, 3)``."""
        poses, single = _poses(poses, "poses")
        world = geometry.transform_points(poses, self.points)
        return world[0] if single else world

    @classmethod
    def from_point_cloud(
        cls, points: np.ndarray, normals: np.ndarray | None = None
    ) -> SurfacePoints:
        """Wrap a ``(K, 3)`` point cloud already in the object's body frame (m)."""
        return cls(points, normals)

    @classmethod
    def from_body(
        cls,
        model: mujoco.MjModel,
        body: int | str,
        spacing: float = 0.005,
        jitter: float = 0.5,
        rng: np.random.Generator | int | None = None,
        geom_group: int | None = None,
    ) -> SurfacePoints:
        """Randomly perturbed regular grid on the exposed surface of a body's collision geoms.

        Each primitive surface is parameterised (box faces by two coordinates, cylinder sides by
        angle and height, discs by rings, spheres and capsule caps by latitude bands) and cut
        into cells of about ``spacing`` x ``spacing``; one point per cell, at its centre plus
        uniform noise of up to ``jitter`` cells in each surface coordinate (clipped to the
        surface, so points stay on it). Ellipsoids are sampled on the sphere of their largest
        semi-axis and scaled. Meshes get area-weighted random points on their faces, one per
        ``spacing**2`` (``jitter`` does not apply). Points inside (or on a face glued to) another
        geom of the same body are dropped; mesh geoms count as their convex hull there, as in
        MuJoCo's collision.

        Args:
            model: compiled model.
            body: body name or index; only geoms attached to it directly (not to children).
            spacing: grid spacing on the surface, m.
            jitter: noise amplitude as a fraction of a cell (0 = regular grid).
            rng: seed or generator; the same seed gives the same points.
            geom_group: use the geoms of this group instead of those with nonzero
                ``contype``/``conaffinity``.

        Returns:
            Points and outward normals in the body frame (m).
        """
        spacing = _non_negative(spacing, "spacing")
        if spacing == 0.0:
            raise InvalidArgumentError("spacing must be > 0 (m), e.g. 0.005")
        jitter = _non_negative(jitter, "jitter")
        gen = _rng(rng)
        bid = _body_id(model, body)
        geoms = np.flatnonzero(model.geom_bodyid == bid)
        if geom_group is None:
            geoms = geoms[(model.geom_contype[geoms] != 0) | (model.geom_conaffinity[geoms] != 0)]
            selection = "with nonzero contype/conaffinity"
        else:
            geoms = geoms[model.geom_group[geoms] == geom_group]
            selection = f"in geom_group {geom_group}"
        name = model.body(bid).name or str(bid)
        if len(geoms) == 0:
            raise InvalidArgumentError(
                f"body {name!r} has no geoms {selection}; pick another body or geom_group"
            )
        for g in geoms:
            tname = _geom_type_name(model.geom_type[g])
            if tname not in _SUPPORTED:
                raise InvalidArgumentError(
                    f"geom {model.geom(g).name or g!r} of body {name!r} has type {tname!r}; "
                    f"supported: {sorted(_SUPPORTED)}. Exclude it with contype=conaffinity=0 or "
                    "select geoms with geom_group"
                )

        rot = geometry.rotation_matrices(model.geom_quat[geoms])  # (G, 3, 3) geom->body
        pos = np.asarray(model.geom_pos[geoms], dtype=float)  # (G, 3) in the body frame
        inside = [_inside_fn(model, g) for g in geoms]
        pts_all, nrm_all = [], []
        for i, g in enumerate(geoms):
            local, local_n = _sample_geom(model, g, spacing, jitter, gen)
            pts = local @ rot[i].T + pos[i]  # (n, 3) body frame
            nrm = local_n @ rot[i].T
            probe = pts + _EXPOSURE_EPS * nrm
            covered = np.zeros(len(pts), dtype=bool)
            for j in range(len(geoms)):
                if j != i:
                    covered |= inside[j]((probe - pos[j]) @ rot[j])
            pts_all.append(pts[~covered])
            nrm_all.append(nrm[~covered])
        points = np.concatenate(pts_all)
        if len(points) == 0:
            raise InvalidArgumentError(
                f"body {name!r} has no exposed surface left after removing covered points"
            )
        return cls(points, np.concatenate(nrm_all))


# --------------------------------------------------------------------------------------------
# batched sphere-point geometry


def _to_body(rot: np.ndarray, trans: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """World points ``(P, S, 3)`` in the frames of ``(P, 3, 3)`` body->world rotations and
    ``(P, 3)`` translations: ``R^T (c - t)``."""
    return np.einsum("pji,psj->psi", rot, centres - trans[:, None, :])


def _broadcast(poses: np.ndarray, fingers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(P, 7)`` poses and ``(P, N, 3)`` centres, either batch axis of 1 broadcast."""
    n_poses = max(len(poses), len(fingers))
    return (np.broadcast_to(poses, (n_poses, 7)),
            np.broadcast_to(fingers, (n_poses, *fingers.shape[1:])))  # fmt: skip


def _sq_distances_body(
    rot: np.ndarray, trans: np.ndarray, points: np.ndarray, sq_points: np.ndarray, centres
) -> np.ndarray:
    """Squared distances laid out ``(P, S, K)`` (K last: one GEMM, fast reductions over K).

    ``rot`` ``(P, 3, 3)`` body->world, ``trans`` ``(P, 3)``, ``centres`` ``(P, S, 3)`` world;
    the centres are moved into the body frame, the points stay put.
    """
    n_poses, n_spheres = centres.shape[:2]
    c_body = _to_body(rot, trans, centres)
    # |p|^2 + |c|^2 - 2 p.c, accumulated in place in the GEMM's output
    sq = ((-2.0 * c_body).reshape(-1, 3) @ points.T).reshape(n_poses, n_spheres, len(points))
    sq += np.einsum("psi,psi->ps", c_body, c_body)[:, :, None]
    sq += sq_points
    return np.maximum(sq, 0.0, out=sq)


def _centres(centres, n_poses: int, name: str = "centres") -> np.ndarray:
    arr = _float_array(centres, name)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] not in (1, n_poses):
        raise InvalidArgumentError(
            f"{name} must have shape (S, 3) or (P, S, 3) with P = {n_poses}, got {arr.shape}"
        )
    _check_finite(arr, name)
    return np.broadcast_to(arr, (n_poses, *arr.shape[1:]))


def _radii(radii, n: int, name: str = "radii") -> np.ndarray:
    arr = _float_array(radii, name)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InvalidArgumentError(f"{name} must be a number or have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise InvalidArgumentError(f"{name} must be finite and >= 0 (m), got {arr}")
    return arr


def sphere_point_distances(
    object_poses: np.ndarray, points: np.ndarray, centres: np.ndarray
) -> np.ndarray:
    """Distances from surface points to sphere centres, m.

    Args:
        object_poses: ``(P, 7)`` world poses of the object.
        points: ``(K, 3)`` surface points in the object's body frame, m.
        centres: ``(S, 3)`` (shared) or ``(P, S, 3)`` sphere centres in the world, m.

    Returns:
        ``(P, K, S)`` distances ``||T p_k - c_s||`` (the paper's ``d_i`` in eq. (9)).
    """
    poses, _ = _poses(object_poses)
    points = _points3(points, "points")
    centres = _centres(centres, len(poses))
    rot = geometry.rotation_matrices(poses[:, :4])
    sq_points = np.einsum("ki,ki->k", points, points)
    sq = _sq_distances_body(rot, poses[:, 4:], points, sq_points, centres)
    return np.sqrt(sq, out=sq).transpose(0, 2, 1)


def sphere_point_depths(
    object_poses: np.ndarray, points: np.ndarray, centres: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """Penetration depths ``max(0, r_s - ||T p_k - c_s||)`` of surface points into spheres, m.

    Args:
        object_poses: ``(P, 7)`` world poses of the object.
        points: ``(K, 3)`` surface points in the object's body frame, m.
        centres: ``(S, 3)`` (shared) or ``(P, S, 3)`` sphere centres in the world, m.
        radii: ``(S,)`` sphere radii (or one number), m.

    Returns:
        ``(P, K, S)`` depths, zero for points outside a sphere.
    """
    dist = sphere_point_distances(object_poses, points, centres)
    radii = _radii(radii, dist.shape[2])
    return np.maximum(radii - dist, 0.0, out=dist)


def ground_sphere_centres(
    object_positions: np.ndarray, table_height: float, radius: float = DEFAULT_GROUND_RADIUS
) -> np.ndarray:
    """Centres of the ground spheres, one directly below each object, ``(P, 3) -> (P, 1, 3)``.

    The sphere's top touches the table plane ``z = table_height`` (world, m) under the object, so
    a point at horizontal distance ``rho`` from the object's origin is checked against a surface
    ``rho**2 / (2 radius)`` lower than the plane (5e-6 m at 0.1 m for ``radius = 1000``).
    """
    pos = _float_array(object_positions, "object_positions")
    if pos.ndim == 1:
        pos = pos[None]
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise InvalidArgumentError(f"object_positions must have shape (P, 3), got {pos.shape}")
    _check_finite(pos, "object_positions")
    table_height = float(table_height)
    if not np.isfinite(table_height):
        raise InvalidArgumentError(f"table_height must be finite (m), got {table_height}")
    radius = _non_negative(radius, "radius")
    if radius == 0.0:
        raise InvalidArgumentError("radius must be > 0 (m), e.g. 1000.0")
    centres = pos.copy()
    centres[:, 2] = table_height - radius
    return centres[:, None, :]


@dataclass(frozen=True, eq=False)
class LinkSpheres:
    """Collision spheres of K contact links, fixed in each link's frame.

    Attributes:
        spheres: ``(K, S, 4)`` ``[x y z r]``: centre in the link's frame and radius, m. Links with
            fewer spheres are padded with ``r = 0`` rows, which are dropped (never collide, never
            count as contact). Every link needs at least one sphere with ``r > 0``.

    The ``M`` real spheres are kept link-major: :attr:`radii` ``(M,)``, :attr:`link_of_sphere`
    ``(M,)``, :attr:`offsets` ``(M, 3)``.
    """

    spheres: np.ndarray

    def __post_init__(self) -> None:
        arr = _float_array(self.spheres, "spheres").copy()
        if arr.ndim != 3 or arr.shape[2] != 4 or 0 in arr.shape[:2]:
            raise InvalidArgumentError(
                f"spheres must have shape (K, S, 4) [x y z r] (S spheres in each of K link "
                f"frames, m; pad with r = 0), got {arr.shape}"
            )
        _check_finite(arr, "spheres")
        if np.any(arr[..., 3] < 0.0):
            raise InvalidArgumentError("sphere radii (spheres[..., 3]) must be >= 0 (m)")
        empty = np.flatnonzero(~np.any(arr[..., 3] > 0.0, axis=1))
        if empty.size:
            raise InvalidArgumentError(
                f"links {empty.tolist()} have no sphere with r > 0; give every link at least "
                "one collision sphere (r = 0 rows are padding)"
            )
        arr.flags.writeable = False
        object.__setattr__(self, "spheres", arr)
        real = arr[..., 3] > 0.0  # (K, S)
        link, _ = np.nonzero(real)  # link-major order
        for name, value in (
            ("link_of_sphere", link),
            ("offsets", arr[real][:, :3].copy()),
            ("radii", arr[real][:, 3].copy()),
        ):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_at_origin", not np.any(self.offsets))
        object.__setattr__(self, "_starts", np.flatnonzero(np.diff(link, prepend=-1)))

    @classmethod
    def single(cls, radius: float, n_links: int = 1) -> LinkSpheres:
        """One sphere of ``radius`` (m) at the origin of each of ``n_links`` links (the push
        finger is ``LinkSpheres.single(FINGER_RADIUS)``)."""
        return cls(np.tile([0.0, 0.0, 0.0, _non_negative(radius, "radius")], (n_links, 1, 1)))

    @property
    def n_links(self) -> int:
        """K."""
        return self.spheres.shape[0]

    @property
    def n_spheres(self) -> int:
        """M, the number of real (``r > 0``) spheres over all links."""
        return len(self.radii)

    def centres(self, link_poses: np.ndarray) -> np.ndarray:
        """World sphere centres ``(..., M, 3)`` of link poses ``(..., K, 7)`` (world, m)."""
        poses = _float_array(link_poses, "link_poses")
        if poses.ndim < 2 or poses.shape[-2:] != (self.n_links, 7):
            raise InvalidArgumentError(
                f"link_poses must have shape (..., {self.n_links}, 7) (one [qw qx qy qz x y z] "
                f"pose per link), got {poses.shape}"
            )
        pos = poses[..., self.link_of_sphere, 4:]  # (..., M, 3)
        if self._at_origin:  # spheres at the link origins: no rotation needed (and exact)
            return pos
        # (..., M, 3, 3): one matrix per link (K of them), gathered per sphere
        rot = quaternion.to_matrix(poses[..., :4])[..., self.link_of_sphere, :, :]
        return pos + np.einsum("...ij,...j->...i", rot, self.offsets)

    def per_link(self, values: np.ndarray) -> np.ndarray:
        """Any over each link's spheres: bool ``(..., M)`` -> ``(..., K)``."""
        return np.logical_or.reduceat(np.asarray(values, dtype=bool), self._starts, axis=-1)

    def to_array(self) -> np.ndarray:
        """The ``(K, S, 4)`` array (for checkpoints)."""
        return np.array(self.spheres)


class CollisionResult(NamedTuple):
    """Output of :meth:`CollisionChecker.check` (depths in m; leading ``P`` dropped for one pose).

    Attributes:
        finger_depth: ``(P, K, N)`` depth of each surface point in each finger sphere.
        ground_depth: ``(P, K)`` depth of each surface point in the ground sphere.
        max_finger_depth: ``(P,)`` deepest finger penetration.
        max_ground_depth: ``(P,)`` deepest ground penetration.
        penetrating: ``(P, K)`` points inside a finger or the ground.
        finger_contact: ``(P, N)`` a point is closer than ``radius + contact_margin`` to the
            finger centre (selects the collision model over the free model, sec. III).
        finger_clearance: ``(P, N)`` smallest point distance minus finger radius (< 0 means
            penetration).
    """

    finger_depth: np.ndarray
    ground_depth: np.ndarray
    max_finger_depth: np.ndarray
    max_ground_depth: np.ndarray
    penetrating: np.ndarray
    finger_contact: np.ndarray
    finger_clearance: np.ndarray


class CollisionChecker:
    """Sphere-to-point collision checker of one object against finger spheres and the ground.

    Args:
        surface: object surface points (body frame, m), or a ``(K, 3)`` array of them.
        finger_radius: radius of every finger sphere, or ``(N,)`` radii, m.
        table_height: z of the table plane in the world, m.
        ground_radius: radius of the sphere standing in for the ground, m.
        contact_margin: a finger closer than this to the surface counts as in contact, m.
    """

    def __init__(
        self,
        surface: SurfacePoints | np.ndarray,
        finger_radius: float | np.ndarray,
        table_height: float,
        ground_radius: float = DEFAULT_GROUND_RADIUS,
        contact_margin: float = 0.002,
    ) -> None:
        if not isinstance(surface, SurfacePoints):
            surface = SurfacePoints.from_point_cloud(surface)
        self.surface = surface
        radius = _float_array(finger_radius, "finger_radius")
        if radius.ndim > 1 or not np.all(np.isfinite(radius)) or np.any(radius < 0.0):
            raise InvalidArgumentError(
                f"finger_radius must be a number or an (N,) array, finite and >= 0 (m), got "
                f"{finger_radius!r}"
            )
        self.finger_radius = radius
        self.table_height = float(table_height)
        if not np.isfinite(self.table_height):
            raise InvalidArgumentError(f"table_height must be finite (m), got {table_height!r}")
        self.ground_radius = _non_negative(ground_radius, "ground_radius")
        if self.ground_radius == 0.0:
            raise InvalidArgumentError("ground_radius must be > 0 (m), e.g. 1000.0")
        self.contact_margin = _non_negative(contact_margin, "contact_margin")
        self._points = surface.points
        self._sq_points = np.einsum("ki,ki->k", surface.points, surface.points)  # (K,)
        self._tree: cKDTree | None = None  # see surface_tree

    @property
    def surface_tree(self) -> cKDTree:
        """A k-d tree of the surface points (body frame), built on first use."""
        if self._tree is None:
            self._tree = cKDTree(self._points)
        return self._tree

    def _radius(self, finger_radius) -> np.ndarray:
        """The checker's radius (None) or validated ``(N,)`` radii, m."""
        if finger_radius is None:
            return self.finger_radius
        radius = _float_array(finger_radius, "finger_radius")
        if radius.ndim != 1 or not np.all(np.isfinite(radius)) or np.any(radius < 0.0):
            raise InvalidArgumentError(
                f"finger_radius must be an (N,) array of finite radii >= 0 (m), got "
                f"{finger_radius!r}"
            )
        return radius

    def _fingers(self, finger_positions, n_poses: int, radius=None) -> tuple[np.ndarray, bool]:
        arr = _float_array(finger_positions, "finger_positions")
        batched = arr.ndim == 3
        if arr.ndim == 1:
            arr = arr[None]
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[2] != 3:
            raise InvalidArgumentError(
                f"finger_positions must have shape (P, N, 3), (N, 3) or (3,), got "
                f"{np.shape(finger_positions)}"
            )
        if arr.shape[0] not in (1, n_poses) and n_poses != 1:
            raise InvalidArgumentError(
                f"finger_positions has {arr.shape[0]} poses but object_poses has {n_poses}; "
                "pass one finger set per pose or (N, 3) shared by all"
            )
        _check_finite(arr, "finger_positions")
        radius = self.finger_radius if radius is None else radius
        if radius.ndim == 1 and len(radius) != arr.shape[1]:
            raise InvalidArgumentError(
                f"finger_radius has {len(radius)} radii but finger_positions has "
                f"{arr.shape[1]} fingers; pass one radius per finger"
            )
        return arr, batched

    def check(
        self, object_poses: np.ndarray, finger_positions: np.ndarray, finger_radius=None
    ) -> CollisionResult:
        """Check object poses against finger spheres and the ground.

        Args:
            object_poses: ``(P, 7)`` or ``(7,)`` world poses of the object.
            finger_positions: finger sphere centres in the world, m: ``(P, N, 3)`` per pose,
                ``(N, 3)`` shared by all poses, or ``(3,)`` for one shared finger. A batch axis
                of 1 on either input broadcasts against the other.
            finger_radius: ``(N,)`` radii (m) of these spheres instead of the checker's, e.g.
                the spheres of :class:`LinkSpheres`; None: the checker's ``finger_radius``.

        Returns:
            :class:`CollisionResult`; if both inputs are unbatched (``(7,)`` and ``(N, 3)`` or
            ``(3,)``), the leading ``P`` axis is dropped.
        """
        poses, single = _poses(object_poses)
        radius = self._radius(finger_radius)
        fingers, batched = self._fingers(finger_positions, len(poses), radius)
        result = self._check(poses, fingers, radius)
        if single and not batched:
            return CollisionResult(*(field[0] for field in result))
        return result

    def check_links(
        self, object_poses: np.ndarray, link_poses: np.ndarray, links: LinkSpheres
    ) -> CollisionResult:
        """Check object poses against every sphere of K links (radii from ``links``).

        Args:
            object_poses: ``(P, 7)`` or ``(7,)`` world poses of the object.
            link_poses: ``(P, K, 7)`` or ``(K, 7)`` world poses of the links (K =
                ``links.n_links``; a batch axis of 1 broadcasts).
            links: the links' spheres.

        Returns:
            :class:`CollisionResult` with one "finger" per real sphere (``M``, link-major, see
            :class:`LinkSpheres`); ``links.per_link(result.finger_contact)`` is per link.
        """
        if not isinstance(links, LinkSpheres):
            raise InvalidArgumentError(f"links must be a LinkSpheres, got {type(links).__name__}")
        return self.check(object_poses, links.centres(link_poses), links.radii)

    def touching(
        self, object_poses: np.ndarray, finger_positions: np.ndarray, finger_radius=None
    ) -> np.ndarray:
        """``(P, N)`` bool: :meth:`check`'s ``finger_contact`` alone (same arguments), for the
        many-pose queries of the KDE's free/collision switch.

        A k-d tree of the surface points (scipy's ``cKDTree``, built once) finds each sphere
        centre's nearest point in ``O(log K)``, bounded by the contact distance, instead of
        :meth:`check`'s dense ``(P, K, N)`` distances; the flags are the same up to rounding at
        exactly ``radius + contact_margin``.
        """
        poses, single = _poses(object_poses)
        radius = self._radius(finger_radius)
        fingers, batched = self._fingers(finger_positions, len(poses), radius)
        poses, fingers = _broadcast(poses, fingers)
        reach = np.broadcast_to(radius, (fingers.shape[1],)) + self.contact_margin  # (N,)
        if reach.size == 0:
            contact = np.zeros((len(poses), 0), dtype=bool)
            return contact[0] if single and not batched else contact
        rot = geometry.rotation_matrices(poses[:, :4])  # (P, 3, 3) body -> world
        local = _to_body(rot, poses[:, 4:], fingers)
        dist, _ = self.surface_tree.query(local.reshape(-1, 3),
                                          distance_upper_bound=float(reach.max()))  # fmt: skip
        contact = dist.reshape(len(poses), -1) < reach
        return contact[0] if single and not batched else contact

    def _check(self, poses: np.ndarray, fingers: np.ndarray, finger_radius) -> CollisionResult:
        """:meth:`check` on validated ``(P, 7)`` poses and ``(P | 1, N, 3)`` sphere centres."""
        poses, fingers = _broadcast(poses, fingers)
        n_fingers = fingers.shape[1]

        rot = geometry.rotation_matrices(poses[:, :4])  # (P, 3, 3)
        trans = poses[:, 4:]
        ground = ground_sphere_centres(trans, self.table_height, self.ground_radius)
        centres = np.concatenate([fingers, ground], axis=1)  # (P, N + 1, 3)
        dist = _sq_distances_body(rot, trans, self._points, self._sq_points, centres)
        dist = np.sqrt(dist, out=dist)  # (P, N + 1, K)
        radii = np.broadcast_to(finger_radius, (n_fingers,))
        f_dist = dist[:, :n_fingers]  # (P, N, K)
        finger_depth = np.maximum(radii[:, None] - f_dist, 0.0)
        ground_depth = np.maximum(self.ground_radius - dist[:, n_fingers], 0.0)  # (P, K)
        min_dist = np.min(f_dist, axis=2)  # (P, N); K >= 1
        result = CollisionResult(
            finger_depth=finger_depth.transpose(0, 2, 1),
            ground_depth=ground_depth,
            max_finger_depth=np.max(finger_depth, axis=(1, 2), initial=0.0),
            max_ground_depth=np.max(ground_depth, axis=1),
            penetrating=np.any(finger_depth > 0.0, axis=1) | (ground_depth > 0.0),
            finger_contact=min_dist < radii + self.contact_margin,
            finger_clearance=min_dist - radii,
        )
        return result
