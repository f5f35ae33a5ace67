"""A simulated depth camera that scans objects into partial point clouds (``mujoco.mj_multiRay``).

The handover paper (sec. 2.2) builds each object's model by moving a wrist-mounted RGB-D camera
to four poses around it, taking one depth image at each, removing everything but the object and
stitching the clouds with the camera poses known from the robot's kinematics. This module does
the same in simulation:

- :class:`DepthCamera` is a pinhole depth camera (one ray per pixel, MuJoCo's camera convention:
  it looks along its frame's -z axis, y up, x right) with a PrimeSense-like working range;
- :class:`DepthNoise` is the axial noise model of Nguyen, Izadi and Lovell (2012) for
  structured-light depth sensors, ``sigma(z) = a + b (z - z0)^2`` with the Kinect v1 values
  (a = 1.2 mm, b = 1.9 mm/m^2, z0 = 0.4 m), applied along each ray, plus the loss of returns
  at grazing incidence and optional random drop-outs;
- :class:`DepthScanner` casts the rays into a model's current state, keeps the points that land
  on chosen bodies (segmentation by geom id: the simulation's stand-in for the paper's removal
  of the dominant plane and of everything that is not the object), stitches several viewpoints
  and expresses the points in any frame (world, or an object's body frame), optionally
  voxel-downsampled (the paper's 0.5 cm, sec. 2.3).

Rays see only the geom groups in ``geomgroup`` (e.g. not the robot itself), but every geom of
those groups occludes: a point behind the person's hand is not returned.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import mujoco
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from kopt_gym import geometry
from kopt_gym.errors import InvalidArgumentError

__all__ = [
    "DepthNoise",
    "DepthCamera",
    "DepthScan",
    "DepthScanner",
    "look_at",
    "orbit_viewpoints",
    "densify_surface",
    "voxel_downsample",
]


@dataclasses.dataclass(frozen=True)
class DepthNoise:
    """Depth errors. Lengths in m, angles in rad.

    ``sigma(z) = axial_base + axial_quadratic (z - axial_reference)^2`` is the standard deviation
    of the depth (distance along the optical axis) at depth ``z``; returns whose ray meets the
    surface more obliquely than ``max_incidence`` from its normal are lost, and each remaining
    pixel is lost with probability ``dropout``.
    """

    axial_base: float = 0.0012
    axial_quadratic: float = 0.0019
    axial_reference: float = 0.4
    max_incidence: float = math.radians(80.0)
    dropout: float = 0.0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise InvalidArgumentError(
                    f"DepthNoise.{field.name} must be a finite number >= 0, got {value!r}"
                )
        if self.dropout >= 1.0:
            raise InvalidArgumentError("DepthNoise.dropout must be in [0, 1)")
        if self.max_incidence > math.pi / 2:
            raise InvalidArgumentError("DepthNoise.max_incidence must be in [0, pi/2] rad")

    @classmethod
    def noiseless(cls) -> DepthNoise:
        """Exact depths, every return kept."""
        return cls(0.0, 0.0, 0.0, math.pi / 2, 0.0)

    def std(self, depth: np.ndarray) -> np.ndarray:
        """Depth standard deviation (m) at depths ``depth`` (m)."""
        depth = np.asarray(depth, dtype=float)
        return self.axial_base + self.axial_quadratic * (depth - self.axial_reference) ** 2


@dataclasses.dataclass(frozen=True)
class DepthCamera:
    """Pinhole depth camera. ``fovy`` is the vertical field of view (rad); depths outside
    ``[min_range, max_range]`` (m) give no return. Defaults: a PrimeSense Carmine 1.09 (the
    paper's sensor: 45 deg vertical field, 0.35-1.4 m) at a quarter of its 640 x 480 pixels."""

    width: int = 160
    height: int = 120
    fovy: float = math.radians(45.0)
    min_range: float = 0.35
    max_range: float = 1.4
    noise: DepthNoise = dataclasses.field(default_factory=DepthNoise)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if not (isinstance(value, int) and 1 <= value <= 4096):
                raise InvalidArgumentError(f"DepthCamera.{name} must be an int in [1, 4096]")
        if not (0 < self.fovy < math.pi):
            raise InvalidArgumentError("DepthCamera.fovy must be in (0, pi) rad")
        if not (0 <= self.min_range < self.max_range and math.isfinite(self.max_range)):
            raise InvalidArgumentError("DepthCamera needs 0 <= min_range < max_range < inf (m)")
        if not isinstance(self.noise, DepthNoise):
            raise InvalidArgumentError("DepthCamera.noise must be a DepthNoise")

    def ray_directions(self) -> np.ndarray:
        """Unit ray directions ``(H * W, 3)`` in the camera frame (row-major pixels)."""
        focal = (self.height / 2) / math.tan(self.fovy / 2)  # pixels
        u = (np.arange(self.width) + 0.5 - self.width / 2) / focal
        v = (self.height / 2 - np.arange(self.height) - 0.5) / focal
        uu, vv = np.meshgrid(u, v)
        rays = np.stack([uu.ravel(), vv.ravel(), -np.ones(uu.size)], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)


@dataclasses.dataclass(frozen=True, eq=False)
class DepthScan:
    """A stitched partial point cloud.

    Attributes:
        points: ``(N, 3)`` points in the frame ``frame_pose`` (m).
        geom_ids: ``(N,)`` geom each point's ray hit.
        body_ids: ``(N,)`` body of that geom.
        view: ``(N,)`` index of the viewpoint that saw the point.
        camera_poses: ``(V, 7)`` world poses of the viewpoints.
        frame_pose: ``(7,)`` world pose of the frame the points are expressed in.
    """

    points: np.ndarray
    geom_ids: np.ndarray
    body_ids: np.ndarray
    view: np.ndarray
    camera_poses: np.ndarray
    frame_pose: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def __eq__(self, other: object) -> bool:
        """Equal when every array is equal (so same-seed scans compare equal)."""
        if not isinstance(other, DepthScan):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name))
            for f in dataclasses.fields(self)
        )

    __hash__ = None  # type: ignore[assignment]  (holds arrays)

    def world_points(self) -> np.ndarray:
        """The points in the world frame ``(N, 3)``."""
        return geometry.transform_points(self.frame_pose, self.points)


def look_at(eye: Sequence[float], target: Sequence[float], up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World pose ``(7,)`` of a camera at ``eye`` looking at ``target`` (MuJoCo convention: the
    camera looks along its -z axis, with its y axis towards ``up``)."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    back = eye - target
    if np.linalg.norm(back) < 1e-9:
        raise InvalidArgumentError("look_at: eye and target must differ")
    z = back / np.linalg.norm(back)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:
        raise InvalidArgumentError("look_at: the view direction is parallel to up; pick another up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = Rotation.from_matrix(np.stack([x, y, z], axis=1)).as_quat(scalar_first=True)
    return np.concatenate([quat, eye])


def orbit_viewpoints(
    target: Sequence[float], distance: float, azimuths: Sequence[float], elevation: float
) -> np.ndarray:
    """Camera poses ``(V, 7)`` on a sphere of radius ``distance`` (m) about ``target``, at the
    given azimuths (rad, from the world +x axis about +z) and elevation (rad), looking at it."""
    target = np.asarray(target, dtype=float)
    poses = []
    for azimuth in azimuths:
        direction = np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        poses.append(look_at(target + distance * direction, target))
    return np.stack(poses)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per occupied voxel of side ``voxel`` (m): the point nearest its
    voxel's centroid of points, so that every kept point is a measured one."""
    points = np.asarray(points, dtype=float)
    if not (voxel > 0):
        raise InvalidArgumentError(f"voxel size must be > 0 m, got {voxel!r}")
    if len(points) == 0:
        return np.zeros(0, dtype=int)
    keys = np.floor(points / voxel).astype(np.int64)
    _, cell, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cell = cell.ravel()
    centroid = np.zeros((len(counts), 3))
    np.add.at(centroid, cell, points)
    centroid /= counts[:, None]
    distance = np.linalg.norm(points - centroid[cell], axis=1)
    order = np.lexsort((distance, cell))  # by cell, nearest first
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    return np.sort(order[first])


def densify_surface(
    points: np.ndarray,
    spacing: float,
    subdivisions: int = 3,
    neighbours: int = 12,
    planarity: float = 0.035,
    curvature_neighbours: int | None = 30,
    snap_distance: float | None = 0.002,
    normal_agreement: float = math.radians(30.0),
    min_inliers: int = 10,
) -> np.ndarray:
    """A denser, denoised surface sample ``(M, 3)`` of a voxel-downsampled cloud ``(N, 3)`` (m,
    any frame), for sphere-to-point checks that must not let a sphere sink between points.

    A sphere of radius ``r`` resting between points ``d`` apart sinks ``r - sqrt(r^2 - d^2 /
    2)`` deeper into the true surface than into the points (3 mm for a 9 mm finger link on a
    6 mm grid), and each point carries the scan's depth noise. For each point whose ``neighbours``
    nearest points lie on a plane (smallest covariance eigenvalue below ``planarity`` of their
    sum), the point is projected onto that plane (averaging the noise over the neighbourhood)
    and a ``subdivisions`` x ``subdivisions`` grid of splats ``spacing / subdivisions`` apart is
    laid on the plane around it, ``spacing`` the cloud's voxel size. A splat is kept only inside
    the convex hull of the neighbours on that plane (seen from the splat, the neighbours leave
    no angular gap of 180 deg or more), so the surface does not grow past an edge. Points on
    non-planar neighbourhoods (edges, corners) are kept as measured, without splats. On the lift
    scans (5 mm voxels) the points lie 0.64 mm (std) off the true box and the densified ones
    0.27 mm.

    On a curved face a plane through the neighbours lies inside a convex surface (by a third of
    the sagitta across them: 0.4 mm on the 3 cm bottle), so with ``curvature_neighbours`` the
    point and its splats are instead placed on a quadric height field ``h(u, v) = c0 + c1 u +
    c2 v + c3 u^2 + c4 u v + c5 v^2`` over that plane, least-squares fitted to the point's
    ``curvature_neighbours`` nearest points (more than ``neighbours``: six coefficients must
    average the noise). On three seed-0 lifts per object (450 perturbed held poses), the median
    gap between the true depth of a link and its depth in the model went from +0.37 to +0.04
    mm on the bottle (max +0.87 -> +0.52), -0.04 -> -0.02 on the box, +0.08 -> +0.11 on the
    stapler. None: the plane alone.

    Near an edge a point's neighbours straddle two faces, so the point is not flat: it would be
    kept as measured (with the scan's full noise and no splats), and its flat neighbours'
    quadrics are fitted to both faces: a band along every edge where a link sinks unseen
    (on a seed-2 box lift: a link 3.5 mm from a vertical edge 2.15 mm into the true box, 1.29 mm
    into the model). With ``snap_distance`` such a point takes the plane of its flat neighbour
    whose plane it lies closest to, if within ``snap_distance``, and is densified on it; and the
    quadric is fitted only to the flat (or snapped) neighbours whose normals lie within
    ``normal_agreement`` of the point's, falling back to the plane below ``min_inliers`` of
    them. On three seed-0 lifts per object, spheres of the link's radius placed 0.3-2.5 mm into
    the true surface anywhere near the scan are more than 1 mm deeper than the model says in
    1.6 % of places on the box (2.7 % before), 2.6 % on the bottle (4.3 %), 11.0 % on the
    stapler (12.4 %; 84 % of those places lie on the base plate under the top arm, which the
    cameras see only at its rims).
    (Hand-written: a moving-least-squares surface in a library such as Open3D or PCL would do
    this, and neither is a dependency here.)

    Args:
        points: ``(N, 3)`` cloud, N >= ``neighbours``.
        spacing: the cloud's point spacing (its voxel size), m.
        subdivisions: splats per side, odd (1: only the projection, no new points).
        neighbours: the points that define each point's plane, flatness and edge test.
        planarity: largest share of the neighbours' variance off their plane for a flat point.
        curvature_neighbours: points of the quadric fit (>= 6; at most the cloud's), or None:
            project on the plane.
        snap_distance: largest distance (m) of a non-flat point from a flat neighbour's plane
            for it to be densified on that plane, or None: keep non-flat points as measured.
        normal_agreement: largest angle (rad, in (0, pi/2)) between a point's normal and a
            neighbour's for the neighbour to enter the point's quadric fit.
        min_inliers: fewest such neighbours (>= 6) for a quadric; below it, the plane.

    Returns:
        ``(M, 3)`` points, ``N <= M <= N subdivisions^2``.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise InvalidArgumentError(f"points must be a finite (N, 3) array, got {pts.shape}")
    if not (isinstance(subdivisions, int) and subdivisions >= 1 and subdivisions % 2 == 1):
        raise InvalidArgumentError(
            f"subdivisions must be an odd int >= 1 (the centre splat is the point itself), got "
            f"{subdivisions!r}"
        )
    if not (isinstance(neighbours, int) and neighbours >= 3):
        raise InvalidArgumentError(f"neighbours must be an int >= 3, got {neighbours!r}")
    if len(pts) < neighbours:
        raise InvalidArgumentError(
            f"densify_surface needs at least {neighbours} points (neighbours), got {len(pts)}"
        )
    if not (spacing > 0 and math.isfinite(spacing)):
        raise InvalidArgumentError(
            f"spacing must be > 0 m (the cloud's voxel size), got {spacing!r}"
        )
    if curvature_neighbours is not None and not (
        isinstance(curvature_neighbours, int) and curvature_neighbours >= 6
    ):
        raise InvalidArgumentError(
            f"curvature_neighbours must be None or an int >= 6 (the quadric has 6 "
            f"coefficients), got {curvature_neighbours!r}"
        )
    if snap_distance is not None and not (snap_distance > 0 and math.isfinite(snap_distance)):
        raise InvalidArgumentError(
            f"snap_distance must be None or > 0 m (about three times the depth noise), got "
            f"{snap_distance!r}"
        )
    if not (0.0 < normal_agreement < math.pi / 2):
        raise InvalidArgumentError(
            f"normal_agreement must be an angle in (0, pi/2) rad, got {normal_agreement!r}"
        )
    if not (isinstance(min_inliers, int) and min_inliers >= 6):
        raise InvalidArgumentError(
            f"min_inliers must be an int >= 6 (the quadric has 6 coefficients), got {min_inliers!r}"
        )
    tree = cKDTree(pts)
    _, index = tree.query(pts, k=neighbours)
    near = pts[index]  # (N, k, 3), the point itself first
    mean = near.mean(axis=1)
    centred = near - mean[:, None]
    values, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred) / neighbours)
    normal, axis_u, axis_v = vectors[:, :, 0], vectors[:, :, 2], vectors[:, :, 1]  # (N, 3) each
    flat = values[:, 0] < planarity * values.sum(axis=1)  # (N,)
    if snap_distance is not None:  # an edge point takes the nearest plane of a flat neighbour
        rows = np.arange(len(pts))
        other = index[:, 1:]  # (N, k - 1)
        distance = np.abs(np.einsum("nki,nki->nk", pts[:, None] - mean[other], normal[other]))
        best = np.argmin(np.where(flat[other], distance, np.inf), axis=1)  # (N,)
        snap = ~flat & flat[other[rows, best]] & (distance[rows, best] < snap_distance)
        source = np.where(snap, other[rows, best], rows)
        mean, normal = mean[source], normal[source]
        axis_u, axis_v = axis_u[source], axis_v[source]
        flat = flat | snap
    offset = np.einsum("ni,ni->n", pts - mean, normal)
    base = pts - np.where(flat, offset, 0.0)[:, None] * normal  # (N, 3) projected onto the plane
    steps = (np.arange(subdivisions) - (subdivisions - 1) / 2.0) * (spacing / subdivisions)
    step_u, step_v = (g.ravel() for g in np.meshgrid(steps, steps))  # (S,)
    lift = np.zeros((len(pts), len(step_u)))  # (N, S) heights of the splats over the plane
    if curvature_neighbours is not None:
        # quadric height field over the point's plane, in plane coordinates about the point
        _, index_q = tree.query(pts, k=min(curvature_neighbours, len(pts)))
        rel_q = pts[index_q] - pts[:, None]  # (N, q, 3)
        u, v, h = (np.einsum("nki,ni->nk", rel_q, a) for a in (axis_u, axis_v, normal))
        basis = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=2)  # (N, q, 6)
        # only neighbours on the point's own face: flat, with a normal close to the point's
        agree = np.abs(np.einsum("nki,ni->nk", normal[index_q], normal))
        inlier = (flat[index_q] & (agree > math.cos(normal_agreement))).astype(float)  # (N, q)
        gram = np.einsum("nki,nkj,nk->nij", basis, basis, inlier) + 1e-15 * np.eye(6)
        coef = np.linalg.solve(gram, np.einsum("nki,nk,nk->ni", basis, h, inlier)[..., None])
        quadric = flat & (inlier.sum(axis=1) >= min_inliers)  # (N,)
        at_splats = np.stack([np.ones_like(step_u), step_u, step_v, step_u * step_u,
                              step_u * step_v, step_v * step_v], axis=1)  # (S, 6)  # fmt: skip
        base = np.where(quadric[:, None], pts, base)  # splats are placed from the point itself
        lift = np.where(quadric[:, None], coef[..., 0] @ at_splats.T, 0.0)
    # neighbours in plane coordinates relative to each splat, (N, S, k)
    rel = near - base[:, None]  # (N, k, 3)
    du = np.einsum("nki,ni->nk", rel, axis_u)[:, None, :] - step_u[None, :, None]
    dv = np.einsum("nki,ni->nk", rel, axis_v)[:, None, :] - step_v[None, :, None]
    angle = np.sort(np.arctan2(dv, du), axis=2)
    gaps = np.diff(angle, axis=2, append=angle[:, :, :1] + 2.0 * np.pi)
    inside = gaps.max(axis=2) < np.pi  # (N, S)
    centre = (step_u == 0.0) & (step_v == 0.0)  # (S,)
    keep = centre[None, :] | (inside & flat[:, None])
    splat = step_u[None, :, None] * axis_u[:, None] + step_v[None, :, None] * axis_v[:, None]
    return (base[:, None] + splat + lift[..., None] * normal[:, None])[keep]


class DepthScanner:
    """Casts a :class:`DepthCamera`'s rays into a MuJoCo model's current state.

    Args:
        model: the compiled model the data belongs to.
        camera: the depth camera.
        geomgroup: ``(6,)`` 0/1 flags of the geom groups rays can hit (None: all groups).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: DepthCamera | None = None,
        geomgroup: Sequence[int] | None = None,
    ) -> None:
        self.model = model
        self.camera = camera if camera is not None else DepthCamera()
        if geomgroup is None:
            self.geomgroup = None
        else:
            group = np.asarray(geomgroup, dtype=np.uint8).reshape(-1)
            if group.shape != (6,):
                raise InvalidArgumentError("geomgroup must be 6 flags (0/1), one per geom group")
            self.geomgroup = group
        self._rays = self.camera.ray_directions()  # (R, 3) camera frame
        n = len(self._rays)
        self._geom = np.empty(n, dtype=np.int32)
        self._dist = np.empty(n)
        self._normal = np.empty((n, 3))

    def capture(
        self, data: mujoco.MjData, camera_pose: np.ndarray, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One depth image from ``camera_pose`` ``(7,)`` (world): the valid returns as world points
        ``(M, 3)`` and the geom ids ``(M,)`` they hit. Needs current ``geom_xpos``/``xmat`` in
        ``data`` (after ``mj_forward`` or ``mj_kinematics``)."""
        pose = _pose(camera_pose, "camera_pose")
        rng = np.random.default_rng() if rng is None else rng
        rotation = geometry.rotation_matrices(pose[:4])[0]
        origin = pose[4:].copy()
        directions = self._rays @ rotation.T  # (R, 3) world
        cam = self.camera
        mujoco.mj_multiRay(
            self.model, data, origin, directions.ravel(), self.geomgroup, 1, -1,
            self._geom, self._dist, self._normal.ravel(), len(directions), cam.max_range * 2,
        )  # fmt: skip
        hit = self._geom >= 0
        cos_axis = -self._rays[:, 2]  # cos of the ray's angle to the optical axis
        depth = self._dist * cos_axis
        noise = cam.noise
        keep = hit & (depth >= cam.min_range) & (depth <= cam.max_range)
        if noise.max_incidence < math.pi / 2:
            # normals point out of the surface: the ray meets it at acos(-d.n) from the normal
            cos_incidence = -np.einsum("ij,ij->i", directions, self._normal.reshape(-1, 3))
            keep &= cos_incidence >= math.cos(noise.max_incidence)
        if noise.dropout > 0:
            keep &= rng.random(len(keep)) >= noise.dropout
        depth = depth[keep]
        noisy = depth + noise.std(depth) * rng.standard_normal(len(depth))
        points = origin + directions[keep] * (noisy / cos_axis[keep])[:, None]
        return points, self._geom[keep].copy()

    def scan(
        self,
        data: mujoco.MjData,
        camera_poses: np.ndarray,
        bodies: Sequence[int | str] | None = None,
        frame_pose: np.ndarray | None = None,
        voxel: float | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> DepthScan:
        """Capture from every viewpoint and stitch.

        Args:
            data: the state to scan (its kinematics must be current).
            camera_poses: ``(V, 7)`` or ``(7,)`` world poses of the viewpoints.
            bodies: keep only points on these bodies (names or ids); None keeps all.
            frame_pose: ``(7,)`` world pose of the frame to express the points in (None: world).
            voxel: voxel size (m) to downsample the stitched cloud to, or None.
            rng: seed or generator of the depth noise.
        """
        poses = np.asarray(camera_poses, dtype=float)
        poses = poses[None] if poses.ndim == 1 else poses
        if poses.ndim != 2 or poses.shape[1] != 7 or len(poses) == 0:
            raise InvalidArgumentError(
                f"camera_poses must have shape (V, 7) or (7,) [qw qx qy qz x y z], got "
                f"{np.shape(camera_poses)}"
            )
        frame = geometry.IDENTITY_POSE if frame_pose is None else _pose(frame_pose, "frame_pose")
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        keep_bodies = None if bodies is None else self._body_ids(bodies)
        points, geoms, views = [], [], []
        for v, pose in enumerate(poses):
            p, g = self.capture(data, pose, rng)
            if keep_bodies is not None:
                on = np.isin(self.model.geom_bodyid[g], keep_bodies)
                p, g = p[on], g[on]
            points.append(p)
            geoms.append(g)
            views.append(np.full(len(g), v))
        world = np.concatenate(points)
        geom_ids = np.concatenate(geoms)
        view = np.concatenate(views)
        if voxel is not None:
            index = voxel_downsample(world, voxel)
            world, geom_ids, view = world[index], geom_ids[index], view[index]
        inverse = geometry.inverse(frame)
        local = geometry.transform_points(inverse, world) if len(world) else world
        return DepthScan(
            points=local,
            geom_ids=geom_ids,
            body_ids=self.model.geom_bodyid[geom_ids],
            view=view,
            camera_poses=poses.copy(),
            frame_pose=np.asarray(frame, dtype=float).copy(),
        )

    def _body_ids(self, bodies: Sequence[int | str]) -> np.ndarray:
        ids = []
        for body in bodies:
            if isinstance(body, str):
                bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
                if bid < 0:
                    names = [self.model.body(i).name for i in range(self.model.nbody)]
                    raise InvalidArgumentError(f"no body named {body!r}; bodies: {names}")
                ids.append(bid)
            elif isinstance(body, int | np.integer) and 0 <= body < self.model.nbody:
                ids.append(int(body))
            else:
                raise InvalidArgumentError(
                    f"bodies must be names or ids in [0, {self.model.nbody}), got {body!r}"
                )
        return np.asarray(ids)


def _pose(value, name: str) -> np.ndarray:
    pose = np.asarray(value, dtype=float).reshape(-1)
    if pose.shape != (7,) or not np.isfinite(pose).all():
        raise InvalidArgumentError(f"{name} must be 7 finite numbers [qw qx qy qz x y z]")
    norm = np.linalg.norm(pose[:4])
    if norm < 1e-9:
        raise InvalidArgumentError(f"{name} has a zero quaternion")
    pose[:4] /= norm
    return pose
