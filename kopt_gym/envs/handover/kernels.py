"""The compiled inner loops of the arm's batched kinematics and collision query
(:mod:`kopt_gym.envs.handover.arm`).

:func:`joint_frames` is the forward recursion of :class:`~.arm.ArmKinematics` (per
configuration, per chain body: parent frame times a constant, then the joint's rotation about z
or shift along z), :func:`tool_poses` the tool poses from its output.

:func:`sphere_clearances` is :class:`~kopt_gym.envs.handover.arm.ArmCollisionChecker`'s query. One
pass over configurations and link spheres computes, per sphere, its world centre from the
joint frames, its signed clearance to the table box and the floor, to the person's hand and
forearm (capsules and boxes, after a bounding-sphere test) and, over the sphere pairs kept for
self-collision, the arm's clearance to itself; it reduces them to a minimum per chain body on
the way. The object's clearance is the distance to the nearest point of its cloud, exact, from a
kd-tree searched inside the loop (:class:`PointTree`), each search started from the previous
sphere's nearest point and bounded by the body's clearance so far (only a nearer point can lower
the per-body minimum that is returned).

Why compiled (numba) and not numpy: the IK scores several hundred configurations x 42 spheres
five times per control cycle, and numpy's version built about 30 temporary ``(S, B)`` arrays,
boolean gathers and small GEMMs per call, and a ``cKDTree`` query from Python. Fused into one
loop per configuration, 400 calls recorded from a Table 2 track ran 3.6-4.0x faster (1.32-1.41
against 5.09-5.29 ms per call, forward pass included; ``scripts/bench_handover_arm.py``
measures the query against a Python loop over ``mj_kinematics``). The arithmetic is float64
throughout (the float32 numpy version agreed to 1.4e-7 m on those calls); the kernels compile
on first use and are cached on disk.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

__all__ = [
    "joint_frames",
    "tool_poses",
    "PointTree",
    "point_tree",
    "nearest_distances",
    "sphere_clearances",
    "person_sdf",
]


@numba.njit(cache=True, nogil=True)
def joint_frames(joints, qpos0, parent, hinge, const_rot, const_pos, anchor):
    """Joint frames ``(L, B, 3, 3)`` and their origins ``(L, B, 3)`` (world, m) of
    configurations ``joints`` ``(B, L)`` (rad or m per chain body), for chain bodies with
    ``parent`` ``(L,)`` (-1: the base), ``hinge`` ``(L,)`` (else slide), the recursion's
    constants ``C_i`` ``(L, 3, 3)``, ``p_i`` ``(L, 3)`` and anchors ``(L, 3)`` in the joint
    frame (see ``ArmKinematics._precompute_joint_frames``)."""
    n_links, batch = parent.shape[0], joints.shape[0]
    rot = np.empty((n_links, batch, 3, 3))
    pos = np.empty((n_links, batch, 3))
    r = np.empty((3, 3))  # this body's frame, then written out
    t = np.empty(3)
    for b in range(batch):
        for i in range(n_links):
            up = parent[i]
            if up < 0:
                r[:] = const_rot[i]
                t[:] = const_pos[i]
            else:
                for row in range(3):
                    p0, p1, p2 = rot[up, b, row, 0], rot[up, b, row, 1], rot[up, b, row, 2]
                    for col in range(3):
                        r[row, col] = (p0 * const_rot[i, 0, col] + p1 * const_rot[i, 1, col]
                                       + p2 * const_rot[i, 2, col])  # fmt: skip
                    t[row] = pos[up, b, row] + (p0 * const_pos[i, 0] + p1 * const_pos[i, 1]
                                                + p2 * const_pos[i, 2])  # fmt: skip
            value = joints[b, i] - qpos0[i]
            if hinge[i]:
                ax, ay = anchor[i, 0], anchor[i, 1]  # z stays: its term cancels
                c, s = math.cos(value), math.sin(value)
                for row in range(3):
                    x, y = r[row, 0], r[row, 1]
                    # J Rz(q): columns x and y turn, z stays; about the anchor: + J a - J' a
                    r[row, 0] = c * x + s * y
                    r[row, 1] = c * y - s * x
                    t[row] += (x - r[row, 0]) * ax + (y - r[row, 1]) * ay
            else:
                for row in range(3):
                    t[row] += r[row, 2] * value
            rot[i, b] = r
            pos[i, b] = t
    return rot, pos


@numba.njit(cache=True, nogil=True)
def tool_poses(frame, origin, tool_rot, tool_pos):
    """Tool poses ``(B, 7)`` ``[qw qx qy qz x y z]`` (world, m; ``w >= 0``) of the tool fixed at
    ``tool_rot`` ``(3, 3)``, ``tool_pos`` ``(3,)`` in the last link's joint frame ``frame``
    ``(B, 3, 3)`` at ``origin`` ``(B, 3)``; the quaternion by Shepperd's method, as
    :func:`kopt_gym.quaternion.from_matrix`."""
    batch = frame.shape[0]
    out = np.empty((batch, 7))
    m = np.empty((3, 3))
    for b in range(batch):
        f = frame[b]
        for row in range(3):
            for col in range(3):
                m[row, col] = (f[row, 0] * tool_rot[0, col] + f[row, 1] * tool_rot[1, col]
                               + f[row, 2] * tool_rot[2, col])  # fmt: skip
            out[b, 4 + row] = origin[b, row] + (f[row, 0] * tool_pos[0] + f[row, 1] * tool_pos[1]
                                                + f[row, 2] * tool_pos[2])  # fmt: skip
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        d21, d02, d10 = m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]
        s01, s02, s12 = m[0, 1] + m[1, 0], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1]
        dw, dx, dy, dz = 1 + tr, 1 + 2 * m[0, 0] - tr, 1 + 2 * m[1, 1] - tr, 1 + 2 * m[2, 2] - tr
        if dw >= dx and dw >= dy and dw >= dz:  # the first largest, as numpy's argmax
            w, x, y, z = dw, d21, d02, d10
        elif dx >= dy and dx >= dz:
            w, x, y, z = d21, dx, s01, s02
        elif dy >= dz:
            w, x, y, z = d02, s01, dy, s12
        else:
            w, x, y, z = d10, s02, s12, dz
        norm = (w * w + x * x + y * y + z * z) ** 0.5
        if w < 0:
            norm = -norm
        out[b, 0], out[b, 1], out[b, 2], out[b, 3] = w / norm, x / norm, y / norm, z / norm
    return out


class PointTree(NamedTuple):
    """A kd-tree of a point cloud for exact nearest-point queries inside compiled loops (scipy's
    ``cKDTree`` cannot be called from them). Node ``n`` bounds its points by the box
    ``low[n]``-``high[n]`` ``(N, 3)``; an inner node has children ``left[n]``, ``right[n]``, a
    leaf (``left[n] == -1``) holds ``points[start[n]:stop[n]]`` (``points`` ``(K, 3)`` sorted by
    leaf; m, the cloud's frame)."""

    points: np.ndarray
    low: np.ndarray
    high: np.ndarray
    left: np.ndarray
    right: np.ndarray
    start: np.ndarray
    stop: np.ndarray


def point_tree(points: np.ndarray, leaf_size: int = 8) -> PointTree:
    """Build a :class:`PointTree` of ``points`` ``(K, 3)``: each node splits its points at the
    median of its box's longest side, down to leaves of at most ``leaf_size`` points."""
    points = np.asarray(points, dtype=float)
    order = np.arange(len(points))
    low, high, left, right, start, stop = [], [], [], [], [], []

    def build(lo: int, hi: int) -> int:
        node = len(low)
        chunk = points[order[lo:hi]]
        low.append(chunk.min(axis=0))
        high.append(chunk.max(axis=0))
        left.append(-1)
        right.append(-1)
        start.append(lo)
        stop.append(hi)
        if hi - lo > leaf_size:
            axis = int(np.argmax(high[node] - low[node]))
            mid = (hi - lo) // 2
            order[lo:hi] = order[lo:hi][np.argpartition(chunk[:, axis], mid)]
            left[node] = build(lo, lo + mid)
            right[node] = build(lo + mid, hi)
        return node

    build(0, len(points))
    return PointTree(
        np.ascontiguousarray(points[order]), np.array(low), np.array(high),
        np.array(left, dtype=np.int64), np.array(right, dtype=np.int64),
        np.array(start, dtype=np.int64), np.array(stop, dtype=np.int64),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _box_gap2(x, y, z, low, high, n) -> float:
    """Squared distance from (x, y, z) to node ``n``'s box (0 inside)."""
    gx = max(low[n, 0] - x, 0.0, x - high[n, 0])
    gy = max(low[n, 1] - y, 0.0, y - high[n, 1])
    gz = max(low[n, 2] - z, 0.0, z - high[n, 2])
    return gx * gx + gy * gy + gz * gz


@numba.njit(cache=True, nogil=True)
def _nearest(x, y, z, points, low, high, left, right, start, stop, guess, stack, within):
    """Distance (m) from (x, y, z) to the nearest point of the tree and that point's index, if
    it is nearer than ``within`` (m; else ``within`` and ``guess``). ``guess``: a point index
    whose distance starts the search (the previous query's nearest: consecutive queries are
    neighbouring spheres, so it prunes most of the tree at once); ``stack``: int64 scratch
    space of twice the tree's depth + 1."""
    best2 = (x - points[guess, 0]) ** 2 + (y - points[guess, 1]) ** 2 + (z - points[guess, 2]) ** 2
    best2 = min(best2, within * within)
    nearest = guess
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        n = stack[top]
        if _box_gap2(x, y, z, low, high, n) >= best2:
            continue
        if left[n] < 0:
            for k in range(start[n], stop[n]):
                d2 = (x - points[k, 0]) ** 2 + (y - points[k, 1]) ** 2 + (z - points[k, 2]) ** 2
                if d2 < best2:
                    best2, nearest = d2, k
            continue
        a, b = left[n], right[n]  # the nearer child on top, so it is searched first
        if _box_gap2(x, y, z, low, high, a) < _box_gap2(x, y, z, low, high, b):
            a, b = b, a
        stack[top], stack[top + 1] = a, b
        top += 2
    return math.sqrt(best2), nearest


@numba.njit(cache=True, nogil=True)
def nearest_distances(queries, points, low, high, left, right, start, stop):
    """Distance ``(N,)`` (m) from each of ``queries`` ``(N, 3)`` to the nearest cloud point
    (the arrays of a :class:`PointTree`, same frame)."""
    out = np.empty(queries.shape[0])
    stack = np.empty(2 * low.shape[0] + 1, dtype=np.int64)
    nearest = 0
    for n in range(queries.shape[0]):
        out[n], nearest = _nearest(queries[n, 0], queries[n, 1], queries[n, 2], points, low,
                                   high, left, right, start, stop, nearest, stack,
                                   np.inf)  # fmt: skip
    return out


@numba.njit(cache=True, nogil=True)
def _box_sdf(x: float, y: float, z: float, hx: float, hy: float, hz: float) -> float:
    """Signed distance of point (x, y, z) (box frame) to an axis-aligned box of half sizes h."""
    qx, qy, qz = abs(x) - hx, abs(y) - hy, abs(z) - hz
    outside = math.sqrt(max(qx, 0.0) ** 2 + max(qy, 0.0) ** 2 + max(qz, 0.0) ** 2)
    return outside + min(max(qx, max(qy, qz)), 0.0)


@numba.njit(cache=True, nogil=True)
def _person_sdf(x, y, z, cap_a, cap_ab, cap_len2, cap_r, box_centre, box_half) -> float:
    """Signed distance of point (x, y, z) (the person's grip frame) to the union of capsules
    (start ``cap_a``, segment ``cap_ab``, its squared length, radius) and axis-aligned boxes."""
    d = np.inf
    for c in range(cap_a.shape[0]):
        rx, ry, rz = x - cap_a[c, 0], y - cap_a[c, 1], z - cap_a[c, 2]
        t = (rx * cap_ab[c, 0] + ry * cap_ab[c, 1] + rz * cap_ab[c, 2]) / cap_len2[c]
        t = min(max(t, 0.0), 1.0)  # along the segment
        rx -= cap_ab[c, 0] * t
        ry -= cap_ab[c, 1] * t
        rz -= cap_ab[c, 2] * t
        d = min(d, math.sqrt(rx * rx + ry * ry + rz * rz) - cap_r[c])
    for k in range(box_centre.shape[0]):
        d = min(d, _box_sdf(x - box_centre[k, 0], y - box_centre[k, 1], z - box_centre[k, 2],
                            box_half[k, 0], box_half[k, 1], box_half[k, 2]))  # fmt: skip
    return d


@numba.njit(cache=True, nogil=True)
def person_sdf(points, cap_a, cap_ab, cap_r, box_centre, box_half):
    """Signed distance ``(N,)`` (m) of points ``(N, 3)`` (the person's grip frame) to the
    person's hand and forearm, as :func:`sphere_clearances` computes it."""
    cap_len2 = np.sum(cap_ab**2, axis=1)
    out = np.empty(points.shape[0])
    for n in range(points.shape[0]):
        out[n] = _person_sdf(points[n, 0], points[n, 1], points[n, 2], cap_a, cap_ab, cap_len2,
                             cap_r, box_centre, box_half)  # fmt: skip
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _in_frame(x, y, z, rot, pos):
    """World point (x, y, z) in the frame at ``rot`` (3, 3), ``pos`` (3,): ``R^T (p - t)``."""
    px, py, pz = x - pos[0], y - pos[1], z - pos[2]
    return (rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz,
            rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz,
            rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz)  # fmt: skip


@numba.njit(cache=True, nogil=True, inline="always")
def _within(x, y, z, centre, reach) -> bool:
    """Is (x, y, z) closer than ``reach`` to ``centre`` (3,)?"""
    return (x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2 < reach * reach


@numba.njit(cache=True, nogil=True)
def sphere_clearances(
    frames,  # (L, B, 3, 3) joint frames J_i (world)
    origins,  # (L, B, 3) joint-frame origins (world, m)
    local,  # (S, 3) sphere centres in their body's joint frame (m)
    link,  # (S,) int64 chain body of each sphere, grouped in chain order
    radius,  # (S,) sphere radii (m)
    table_centre,  # (3,) table box centre (world, m)
    table_half,  # (3,) table box half sizes (m)
    floor_height,  # z of the floor plane (m)
    hand_rot,  # (H, 3, 3) person's grip frame in the world, H = 1 (shared) or B
    hand_pos,  # (H, 3)
    check_person,  # bool: the person still holds the object
    person_centre,  # (3,) bounding sphere of the person's hand (grip frame)
    person_radius,  # its radius (m)
    cap_a,  # (C, 3) capsule start points (grip frame)
    cap_ab,  # (C, 3) capsule segment vectors
    cap_r,  # (C,) capsule radii (m)
    box_centre,  # (X, 3) person box centres (grip frame, axis-aligned)
    box_half,  # (X, 3) half sizes (m)
    object_rot,  # (O, 3, 3) object pose in the world, O = 1 (shared) or B
    object_pos,  # (O, 3)
    object_centre,  # (3,) bounding sphere of the object's points (object frame)
    object_radius,  # its radius (m)
    tree_points,  # PointTree of the object's points (object frame), as arrays
    tree_low,
    tree_high,
    tree_left,
    tree_right,
    tree_start,
    tree_stop,
    pair_a,  # (P,) self-collision sphere pairs
    pair_b,  # (P,)
    pair_r,  # (P,) sum of the pair's radii (m)
    check_self,  # bool
):
    """Returns ``table``, ``person``, ``object`` ``(B, L)`` and ``self_collision`` ``(B,)``
    clearances (m; ``inf`` where nothing is near or a body has no spheres)."""
    n_links, batch = frames.shape[0], frames.shape[1]
    n_spheres = local.shape[0]
    table = np.full((batch, n_links), np.inf)
    person = np.full((batch, n_links), np.inf)
    self_d = np.full(batch, np.inf)
    obj = np.full((batch, n_links), np.inf)
    nearest = 0  # the last query's nearest object point, to start the next query's search
    stack = np.empty(2 * tree_low.shape[0] + 1, dtype=np.int64)
    world = np.empty((n_spheres, 3))
    cap_len2 = np.sum(cap_ab**2, axis=1)
    for b in range(batch):
        h = b if hand_rot.shape[0] > 1 else 0
        o = b if object_rot.shape[0] > 1 else 0
        for s in range(n_spheres):
            i = link[s]
            lx, ly, lz = local[s, 0], local[s, 1], local[s, 2]
            rot = frames[i, b]
            x = rot[0, 0] * lx + rot[0, 1] * ly + rot[0, 2] * lz + origins[i, b, 0]
            y = rot[1, 0] * lx + rot[1, 1] * ly + rot[1, 2] * lz + origins[i, b, 1]
            z = rot[2, 0] * lx + rot[2, 1] * ly + rot[2, 2] * lz + origins[i, b, 2]
            world[s, 0], world[s, 1], world[s, 2] = x, y, z
            r = radius[s]
            # table box and floor
            d = _box_sdf(x - table_centre[0], y - table_centre[1], z - table_centre[2],
                         table_half[0], table_half[1], table_half[2])  # fmt: skip
            d = min(d, z - floor_height) - r
            if d < table[b, i]:
                table[b, i] = d
            # the person's hand, in its grip frame: R^T (p - t)
            if check_person:
                gx, gy, gz = _in_frame(x, y, z, hand_rot[h], hand_pos[h])
                if _within(gx, gy, gz, person_centre, person_radius + r):
                    d = _person_sdf(gx, gy, gz, cap_a, cap_ab, cap_len2, cap_r, box_centre,
                                    box_half) - r  # fmt: skip
                    if d < person[b, i]:
                        person[b, i] = d
            # the object's points, after its bounding sphere
            ox, oy, oz = _in_frame(x, y, z, object_rot[o], object_pos[o])
            if _within(ox, oy, oz, object_centre, object_radius + r):
                # only a point that lowers this body's clearance matters: search within it
                d, nearest = _nearest(ox, oy, oz, tree_points, tree_low, tree_high,
                                      tree_left, tree_right, tree_start, tree_stop, nearest,
                                      stack, obj[b, i] + r)  # fmt: skip
                d -= r
                if d < obj[b, i]:
                    obj[b, i] = d
        if check_self:
            least = np.inf
            for k in range(pair_a.shape[0]):
                sa, sb = pair_a[k], pair_b[k]
                gap = math.sqrt((world[sa, 0] - world[sb, 0]) ** 2
                                + (world[sa, 1] - world[sb, 1]) ** 2
                                + (world[sa, 2] - world[sb, 2]) ** 2)  # fmt: skip
                least = min(least, gap - pair_r[k])
            self_d[b] = least
    return table, person, obj, self_d
