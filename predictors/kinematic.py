"""Kinematic optimisation of object poses against fingers and the table (paper, sec. IV).

A pose from the tracker or from a predictor may put object surface points inside a finger or
below the table. :class:`KinematicOptimizer` finds the correction ``T^{O_t,O'_t}`` (a 7-D pose
``[qw qx qy qz x y z]`` in the object's body frame, so ``O'_t = compose(O_t, T)``) that minimises
eq. (9) with particle swarm optimisation (:func:`predictors.pso.minimize`)::

    E(T) = sum_i c1 pen(d_i, r_i)                         # interpenetration (fingers, ground)
         + sum_n c_n ln(1 + |T_N,n - T_n|)                # stay close to the current pose
         + c_z (O'_t(z) - table height)                   # against gravity (switchable)
         + sum_m c_m |T_m - T^pred_m|                     # along the predicted motion

The same optimiser cleans noisy tracked training trajectories (:meth:`KinematicOptimizer.
clean_track`), the paper's second use of it.

The fingers are spheres with centres in the world. A manipulator of K contact links (a hand) is
given as :class:`kopt_gym.collision.LinkSpheres` (S spheres in each link's frame):
:meth:`KinematicOptimizer.correct_links` and :meth:`~KinematicOptimizer.clean_track_links` take
``(K, 7)`` link poses per frame and penalise every link sphere. For a grasped object the height
term should be off (``KinematicConfig(height_term=False)``, the paper, sec. IV: with it the
optimiser prefers to lower the object, and the robot "loses" it).

Speed: one call costs a single-pose check of all points (tens of microseconds), after which a
pose without penetration is returned as is. Otherwise the swarm is seeded with corrections that
free the deepest points, the search box is shrunk to where those seeds can still be beaten, and
the batched cost is evaluated on only the points that can reach a sphere from inside that box
(the same optimum, far fewer points). The cost is evaluated in the current object frame
``O_t``: for a candidate ``T = (R_T, t)`` the squared distances to the finger centres and the
clearances above the ground sphere are linear in a few per-point features, so the whole swarm
costs one small matrix product per sphere type.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from tqdm.auto import tqdm

from kopt_gym import geometry, quaternion
from kopt_gym.collision import CollisionChecker, LinkSpheres
from kopt_gym.errors import InvalidArgumentError
from predictors.pso import PSOConfig, minimize

__all__ = [
    "PENETRATION_TERMS",
    "KinematicConfig",
    "CorrectionResult",
    "KinematicOptimizer",
]

PENETRATION_TERMS = ("paper", "depth", "depth_squared")
"""Forms of the first term of eq. (9), see :class:`KinematicConfig`."""


_IDENTITY = geometry.IDENTITY_POSE  # (7,) T_N, the neutral transformation of eq. (9)
_EXP_HALF = math.exp(-0.5)
_EXIT_EPS = 1e-6  # m, candidate moves overshoot by this so the deepest point ends outside


@dataclass(frozen=True)
class KinematicConfig:
    """Constants of eq. (9), the search box and the swarm of :class:`KinematicOptimizer`.

    The paper gives no values; these are set on the push scenes (1 cm finger, objects of 7-10 cm,
    tracker errors of a few mm and a few degrees). Costs are in "millimetres of correction":
    moving the object 1 mm along one axis costs about 1.

    Arguments:
        penetration: form of the first term of eq. (9), over every (point, sphere) pair with the
            point inside the sphere (``d_i < r_i``; the ground is a sphere of radius ``R``):

            - ``"paper"``: ``c1 exp(-d_i / (2 r_i))`` as printed, ``d_i`` the distance from the
              point to the sphere centre. We read it literally: inside a finger it grows as the
              point goes deeper, from ``e^-1/2 = 0.61`` at the surface to 1 at the centre (and
              jumps from 0 to 0.61 c1 where a point crosses the surface); for the 1 km ground
              sphere ``d_i / 2R`` is ``1/2`` to within 1e-5, so every point below the table
              costs the same ``0.61 c1`` and the term effectively counts penetrating points. It
              is flat while no point enters or leaves a sphere (an object sunk flat into the
              table costs the same 5 mm or 1 mm deep), so it does not guide the swarm outwards.
            - ``"depth"`` (default): ``c1 depth_i / depth_scale``, ``depth_i = r_i - d_i``. It
              slopes all the way out and is continuous at the surface; as an L1 penalty it is
              exact: since ``c1 / depth_scale`` (2e4 per m and point) exceeds the slope of the
              other terms (below 3e3 per m), the optimum has no penetration at all rather than
              a compromise.
            - ``"depth_squared"``: ``c1 (depth_i / depth_scale)^2``: smooth, but its slope
              vanishes at the surface, so optima keep a residual penetration where its pull
              equals the other terms'.

            Compared on 504 penetrating tracked frames of the three push objects (deepest
            penetration left / share of frames with more than 0.1 mm left): ``"depth"`` 0.06 mm
            / 0%, ``"paper"`` 0.00 mm / 0% (the seeded swarm starts at feasible poses, and any
            penetrating point outweighs any move) but 15% slower (an ``exp`` per pair),
            ``"depth_squared"`` 1.15 mm / 33%. On 45 poses sunk 2.2-3.5 cm, deeper than the box
            can undo, the mean penetration left is 8.6 mm (``"depth"``), 11.9 mm (``"paper"``:
            partial lifts do not lower a count) and 7.6 mm (``"depth_squared"``). ``"depth"`` is
            the default: it removes penetrations as reliably as the paper's term, keeps pulling
            out where it cannot remove them, and is cheaper.
        c_penetration: ``c1``, cost per penetrating point (``"paper"``) or per point and
            ``depth_scale`` of depth. 200 makes one point of the paper term (>= 122) dearer than
            any correction in the box (about 110 at most), so ``"paper"`` too prefers a feasible
            pose to any penetration, and the forms agree (= ``c1``) at the centre of a finger
            when ``depth_scale`` is the finger radius.
        depth_scale: ``r_ref`` of the depth forms, m (the push finger's radius).
        c_position: ``c_n`` of the position components of ``T``, per m: ``ln(1 + |dx|) ~ |dx|``
            for ``|dx| << 1 m``, so 1000 makes 1 mm of correction cost 1. (The logarithm only
            bends at metres, far outside the box; the term is an L1 pull towards ``T_N``, which
            favours corrections along few axes.)
        c_quaternion: ``c_n`` of the quaternion components. A rotation by ``theta`` changes the
            vector part by ``theta / 2``; with 25 it costs as much as a translation by the
            distance it moves a point 1.25 cm from the origin, so undoing a tilt is cheaper than
            lifting the whole object. The tracker's rotation errors (1-6 deg) dip the edges of a
            10 cm object several mm into the table; cleaning six recorded pushes (polyflap,
            cylinder) with 25 gives a mean distance to the true poses of 7.44 mm and 2.75 deg
            (tracked: 8.23 mm, 3.27 deg), with 100 (equal cost 5 cm out) 7.63 mm and 3.01 deg.
        height_term: include the third term (on for push; the paper drops it for multi-finger
            grasps, where it pulls a held object down out of the hand: see
            ``tests/test_k_contacts.py``).
        use_height: the former name of ``height_term`` (kopt-gym 0.1); if given it sets
            ``height_term`` and is then cleared to None.
        c_height: ``c_z``, per m of height of ``O'_t`` above the table. 300 makes lifting cost
            1.3x a sideways move, so a finger penetration is resolved by sliding the object
            rather than lifting it over the finger. It must stay below ``c_position -
            c_direction_position`` (700) or a floating object would be lowered further than
            needed.
        c_direction_position: ``c_m`` of the position components, per m. With ``T^pred`` in the
            direction of motion, moving along it (up to ``|T^pred|``) costs ``c_n - c_m`` and
            against it ``c_n + c_m`` per m: 300 makes the predicted direction 1.9x cheaper. It
            must stay below ``c_position`` or every component would move to ``T^pred`` (doubling
            the predicted motion) whenever the optimiser runs.
        c_direction_quaternion: ``c_m`` of the quaternion components (the same 0.3 ratio).
        max_translation: half-width of the search box of each position component of ``T``, m.
            Tracked poses sink up to 1.5-2.5 cm after tracker jumps; 2 cm (with the rotations)
            resolved every penetration we recorded.
        max_rotation: half-width of the box of ``qx, qy, qz`` of ``T``; ``qw`` lies in
            ``[1 - max_rotation, 1]`` and the quaternion is renormalised (PSO's ``project``), so
            rotations are at most ``2 atan(sqrt(3) max_rotation / (1 - max_rotation))`` (10.4 deg
            for 0.05, about twice the tracker's rotation errors). A wider box costs speed: more
            points can reach a sphere and must be evaluated.
        tolerance: poses whose deepest penetration is at most this (m) are returned unchanged
            without optimising (0: only penetration-free poses).
        allowance: penetration into a finger sphere that eq. (9) does not count, m: every
            sphere's radius is reduced by it (never below 0), so a corrected pose keeps up to
            this much and is moved only by the excess. A squeezing hand sinks into the object
            it holds (MuJoCo's soft contacts, and real finger pads), so a held object pushed to
            zero penetration on every side is pushed out of the grasp; with an allowance the
            grasp is kept. Depths in :class:`CorrectionResult` and ``tolerance`` are measured
            on the reduced spheres (beyond the allowance). The ground is not affected. 0 (the
            default) for pushes, where nothing squeezes.
        margin: safety margin of the point pre-selection, m.
        seed_spread: standard deviation of the swarm particles placed around the candidate
            corrections, m (quaternion components: ``seed_spread / 0.1``, the same motion 5 cm
            from the origin).
        pso: swarm settings. 32 particles, at most 20 iterations, a stop after 3 iterations that
            gain less than 0.005 (5 um of correction) and a speed limit of 10% of the box per
            iteration (the swarm starts next to feasible poses; faster particles fly past the
            optimum) take 1.5-2 ms per penetrating pose on the push objects. Cleaning six
            recorded pushes, the summed cost is 7% above that of 40 particles run for 200
            iterations (30 ms per pose), and the distance to the true poses 7.44 mm instead of
            7.31 mm. More patience (4) or a pattern-search polish after the swarm gained 1-2% for
            20-40% more time.
        polish: rounds of a shrink search after the swarm (0: none, the default): each round
            scores, in one batched call, the swarm's best correction with each rotation
            component ``qx, qy, qz``, each translation component, the whole rotation and the
            whole translation scaled to 0 and to 1/2 (16 corrections nearer the identity) and
            keeps the lowest if it lowers eq. (9); it stops when none does. The swarm ends
            with random components in directions the penetration term hardly sees (a spin
            about a round object's axis, a slide along a flat face); their stay-close cost is
            small, so they survive, and in an open-loop prediction corrected every frame they
            add up instead of cancelling. The shrink removes what the cost does not need.
    """

    penetration: str = "depth"
    c_penetration: float = 200.0
    depth_scale: float = 0.01
    c_position: float = 1000.0
    c_quaternion: float = 25.0
    height_term: bool = True
    c_height: float = 300.0
    c_direction_position: float = 300.0
    c_direction_quaternion: float = 7.5
    max_translation: float = 0.02
    max_rotation: float = 0.05
    tolerance: float = 0.0
    allowance: float = 0.0
    margin: float = 0.001
    seed_spread: float = 0.002
    polish: int = 0
    pso: PSOConfig = field(
        default_factory=lambda: PSOConfig(
            n_particles=32, max_iter=20, tol=0.005, patience=3, velocity_clamp=0.1
        )
    )
    use_height: bool | None = None  # deprecated alias of height_term

    def __post_init__(self) -> None:
        if self.use_height is not None:
            if not isinstance(self.use_height, bool):
                raise InvalidArgumentError(
                    f"KinematicConfig.use_height (now height_term) must be True or False, got "
                    f"{self.use_height!r}"
                )
            object.__setattr__(self, "height_term", self.use_height)
            object.__setattr__(self, "use_height", None)
        if isinstance(self.polish, bool) or not isinstance(self.polish, numbers.Integral) or (
                self.polish < 0):  # fmt: skip
            raise InvalidArgumentError(
                f"KinematicConfig.polish must be an integer >= 0 (rounds of the shrink search; "
                f"0: none), got {self.polish!r}"
            )
        if self.penetration not in PENETRATION_TERMS:
            raise InvalidArgumentError(
                f"KinematicConfig.penetration must be one of {PENETRATION_TERMS}, got "
                f"{self.penetration!r}"
            )
        if not isinstance(self.height_term, bool):
            raise InvalidArgumentError(
                f"KinematicConfig.height_term must be True or False, got {self.height_term!r}"
            )
        if not isinstance(self.pso, PSOConfig):
            raise InvalidArgumentError(
                f"KinematicConfig.pso must be a PSOConfig, got {type(self.pso).__name__}"
            )
        nonneg = (
            "c_penetration",
            "c_position",
            "c_quaternion",
            "c_height",
            "c_direction_position",
            "c_direction_quaternion",
            "tolerance",
            "allowance",
            "margin",
            "seed_spread",
        )
        positive = ("depth_scale", "max_translation", "max_rotation")
        for name in nonneg + positive:
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, numbers.Real)
                or not math.isfinite(value)
                or value < 0.0
                or (name in positive and value == 0.0)
            ):
                bound = "> 0" if name in positive else ">= 0"
                raise InvalidArgumentError(
                    f"KinematicConfig.{name} must be a finite number {bound}, got {value!r}"
                )
        if self.max_rotation >= 0.5:
            raise InvalidArgumentError(
                f"KinematicConfig.max_rotation must be < 0.5 (qw stays in [1 - max_rotation, 1] "
                f"and must stay positive), got {self.max_rotation!r}; use e.g. 0.05"
            )


class CorrectionResult(NamedTuple):
    """Outcome of :meth:`KinematicOptimizer.correct`.

    Attributes:
        pose: ``(7,)`` corrected world pose ``O'_t = compose(O_t, correction)``.
        correction: ``(7,)`` ``T^{O_t,O'_t}`` in the object's body frame (identity if unchanged).
        cost_before: eq. (9) at the identity correction (the input pose).
        cost_after: eq. (9) at ``correction`` (<= ``cost_before``).
        depth_before: deepest penetration of the input pose into a finger (beyond the config's
            ``allowance``) or the ground, m.
        depth_after: the same for the corrected pose, m.
        n_evals: cost rows evaluated (0 on early exit).
        optimized: whether the swarm ran (False: the pose was feasible and returned as is).
    """

    pose: np.ndarray
    correction: np.ndarray
    cost_before: float
    cost_after: float
    depth_before: float
    depth_after: float
    n_evals: int
    optimized: bool


# --------------------------------------------------------------------------------------------
# small helpers


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, numbers.Integral) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise InvalidArgumentError(
        f"rng must be None, an int seed or a np.random.Generator, got {rng!r}"
    )


def _array(value, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"{name} must be a numeric array, got {type(value)!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise InvalidArgumentError(f"{name} contains NaN or infinite values; pass finite numbers")
    return arr


def _unit_quaternion_rows(arr: np.ndarray, name: str) -> np.ndarray:
    """Renormalise the quaternions of ``(..., 7)`` poses in place; zero quaternions raise."""
    norm = np.sqrt(np.einsum("...i,...i->...", arr[..., :4], arr[..., :4]))[..., None]
    if np.any(norm < 1e-9):
        raise InvalidArgumentError(f"{name} has a zero quaternion; pass unit quaternions")
    arr[..., :4] /= norm
    return arr


# OpenBLAS runs a matrix product on several threads once m * n * k reaches 4 * 65536
# (GEMM_MULTITHREAD_THRESHOLD * SMP_THRESHOLD_MIN). For the swarm's small products waking the
# other threads costs more than it saves, and on busy cores it stalls for a scheduler tick:
# measured 15 ms instead of 0.2 ms per cost call on a loaded 2-core machine. Products are split
# into row blocks below that size, which always run on the calling thread.
_SINGLE_THREAD_MNK = 4 * 65536 - 1


def _matmul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``np.matmul(a, b, out=out)`` for ``(M, F) x (F, K)``, in row blocks of < 2^18 m n k."""
    rows = max(1, _SINGLE_THREAD_MNK // max(1, b.shape[0] * b.shape[1]))
    if rows >= a.shape[0]:
        return np.matmul(a, b, out=out)
    for start in range(0, a.shape[0], rows):
        np.matmul(a[start : start + rows], b, out=out[start : start + rows])
    return out


def _shrink_factors() -> np.ndarray:
    """``(16, 7)`` factors of the shrink search: per row one group of components (each of ``qx,
    qy, qz, x, y, z``, then the rotation and the translation) scaled by 0 or 1/2, the others by
    1 (``qw`` is renormalised after)."""
    groups = [[1], [2], [3], [4], [5], [6], [1, 2, 3], [4, 5, 6]]
    rows = np.ones((2 * len(groups), 7))
    for i, (group, factor) in enumerate((g, f) for g in groups for f in (0.0, 0.5)):
        rows[i, group] = factor
    return rows


_SHRINK = _shrink_factors()


def _normalise_quaternions(x: np.ndarray) -> np.ndarray:
    """PSO ``project``: renormalise the quaternion block of ``(P, 7)`` corrections in place.

    It leaves ``qv / qw`` and so the rotation unchanged, which keeps every rotation within the
    bound the point pre-selection assumes.
    """
    q = x[:, :4]
    q /= np.sqrt(np.einsum("pi,pi->p", q, q))[:, None]
    return x


class _Scene(NamedTuple):
    """One pose checked against all its points: what a call starts from."""

    rot: np.ndarray  # (3, 3) body -> world rotation of the pose
    finger_sq: np.ndarray  # (N, C) squared distances of the C points in columns to the centres, m^2
    ground_clear: np.ndarray  # (K,) distance outside the ground sphere (< 0: inside), m
    max_depth: float  # deepest penetration into any sphere, m
    # (C,) the points of finger_sq's columns (indices into the K points), or None: all K. For
    # capsule links only the points some correction in the full box can bring into a link (the
    # others are farther from every sphere centre than any selection below looks).
    columns: np.ndarray | None = None

    def points(self, local: np.ndarray) -> np.ndarray:
        """Indices into the K points of ``local`` column indices of ``finger_sq``."""
        return local if self.columns is None else self.columns[local]


# --------------------------------------------------------------------------------------------
# optimiser


class _Capsules(NamedTuple):
    """K links whose spheres are chains along a segment, each scored as its capsule."""

    first: np.ndarray  # (K,) index (into the M real spheres) of each link's first sphere
    last: np.ndarray  # (K,) of its last
    starts: np.ndarray  # (K,) index of each link's first sphere in link-major order (reduceat)
    radius: np.ndarray  # (K,) m


def _capsule_chains(links: LinkSpheres) -> _Capsules | None:
    """The capsules of ``links`` if every link's spheres are 2 or more equal spheres with
    collinear centres at most a radius apart (their union is the capsule to within a dent of
    ``r - sqrt(r^2 - (s/2)^2)``, s the spacing), else None."""
    link = links.link_of_sphere
    starts = np.flatnonzero(np.diff(link, prepend=-1))
    ends = np.append(starts[1:], len(link)) - 1
    for a, b in zip(starts, ends, strict=True):
        centres, radii = links.offsets[a : b + 1], links.radii[a : b + 1]
        if b - a < 1 or np.ptp(radii) > 1e-12:
            return None
        axis = centres[-1] - centres[0]
        length = float(np.linalg.norm(axis))
        if length == 0.0:
            return None
        along = (centres - centres[0]) @ (axis / length)
        off_axis = np.linalg.norm(centres - centres[0] - np.outer(along, axis / length), axis=1)
        if (
            off_axis.max() > 1e-9
            or np.any(np.diff(along) <= 0.0)
            or np.diff(along).max() > radii[0]
        ):
            return None
    return _Capsules(starts, ends, starts, links.radii[starts].copy())


class KinematicOptimizer:
    """Moves object poses out of fingers and the table with PSO on eq. (9) (paper, sec. IV).

    Args:
        checker: the scene's collision checker (object surface points in the body frame, finger
            radii, table height, ground-sphere radius), e.g.
            :func:`kopt_gym.envs.push.env.make_push_checker`.
        config: constants, search box and swarm settings, see :class:`KinematicConfig`.
        rng: seed or generator of the swarm; the same seed gives the same corrections.
        links: the spheres of K contact links for :meth:`correct_links` (their radii replace
            the checker's finger radii), or None: one sphere of the checker's finger radius at
            each link's origin (a push finger). Links whose spheres are chains of equal spheres
            along a segment (the lift hand's) are scored as those capsules (see
            :meth:`_capsule_term`); other sphere sets sphere by sphere.
    """

    def __init__(
        self,
        checker: CollisionChecker,
        config: KinematicConfig = KinematicConfig(),  # noqa: B008 - frozen, safe to share
        rng: np.random.Generator | int | None = None,
        links: LinkSpheres | None = None,
    ) -> None:
        if not isinstance(checker, CollisionChecker):
            raise InvalidArgumentError(
                f"checker must be a CollisionChecker, got {type(checker).__name__}; build one "
                "with kopt_gym.envs.push.env.make_push_checker(object_name)"
            )
        if not isinstance(config, KinematicConfig):
            raise InvalidArgumentError(
                f"config must be a KinematicConfig, got {type(config).__name__}"
            )
        if links is not None and not isinstance(links, LinkSpheres):
            raise InvalidArgumentError(
                f"links must be a LinkSpheres (K, S, 4) or None, got {type(links).__name__}"
            )
        self.checker = checker
        self.config = config
        self.links = links
        self._capsules = None if links is None else _capsule_chains(links)
        # (L,) the capsules' radii reduced by the allowance, as the spheres' below
        self._capsule_radius = None if self._capsules is None else np.maximum(
            self._capsules.radius - config.allowance, 0.0)  # fmt: skip
        self._rng = _rng(rng)

        points = np.array(checker.surface.points, dtype=np.float64)  # (K, 3) body frame
        self._points = points
        self._sq_points = np.einsum("ki,ki->k", points, points)  # (K,)
        radius = checker.finger_radius if links is None else links.radii
        # () or (N,): one per sphere, reduced by the allowance (see KinematicConfig.allowance)
        self._radius = np.maximum(np.asarray(radius, dtype=np.float64) - config.allowance, 0.0)
        self._table = float(checker.table_height)
        self._ground_radius = float(checker.ground_radius)
        # Clearance above the ground sphere of a point at height h above the table plane and
        # rho from the sphere's axis: ||p - c|| - R = h + rho^2 / 2R to second order, off by
        # rho^2 |h| / 2R^2 (< 1e-9 m for the objects and the box) and exact where h = 0.
        self._half_inv_r = 0.5 / self._ground_radius

        cfg = config
        mq, mt = cfg.max_rotation, cfg.max_translation
        self.lower = np.array([1.0 - mq, -mq, -mq, -mq, -mt, -mt, -mt])  # (7,) search box
        self.upper = np.array([1.0, mq, mq, mq, mt, mt, mt])
        self._point_radius = np.sqrt(self._sq_points)  # (K,) distance from the origin, m
        # Per-point features of the batched cost (see _objective), for all points once.
        pairs = np.array([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)])
        self._pair_i, self._pair_j = pairs.T
        # s^2 = sum_ij w_i w_j p_i p_j over the 6 pairs i <= j (off-diagonal ones twice); the
        # pair features carry that factor and the -1 / 2R of the clearance.
        pair_w = np.where(pairs[:, 0] == pairs[:, 1], 1.0, 2.0) * -self._half_inv_r
        pair_feat = points[:, self._pair_i].T * points[:, self._pair_j].T * pair_w[:, None]
        ones = np.ones(len(points))
        self._feat_f = np.vstack([2.0 * points.T, ones, self._sq_points])  # (5, K)
        self._feat_g = np.vstack(
            [points.T, ones, self._sq_points * self._half_inv_r, pair_feat]
        )  # (11, K)
        # Outward face normals of the points' convex hull (body frame): the faces an object can
        # rest on, for the "settle" seed of _candidates.
        try:
            self._faces = ConvexHull(points).equations[:, :3]  # (F, 3) unit
        except (QhullError, ValueError):  # fewer than 4 points, or all in a plane
            self._faces = np.zeros((0, 3))
        self._c_stay = np.array([cfg.c_quaternion] * 4 + [cfg.c_position] * 3)  # (7,)
        self._c_dir = np.array(
            [cfg.c_direction_quaternion] * 4 + [cfg.c_direction_position] * 3
        )  # (7,)
        # PSO's swarm: a quarter uniform in the box (exploration), the rest at and around the
        # candidate corrections; spread in quaternion units moves points 5 cm out as far.
        self._spread = np.array([0.0] + [cfg.seed_spread / 0.1] * 3 + [cfg.seed_spread] * 3)
        self._n_seeded = cfg.pso.n_particles - cfg.pso.n_particles // 4
        # (K,) how far each point can get towards a finger within the whole box (see _scene)
        self._full_reach = self._reach(self.lower, self.upper, np.zeros(3), math.inf)[0]

    # ----------------------------------------------------------------------------- inputs

    def _pose(self, pose, name: str = "pose") -> np.ndarray:
        arr = _array(pose, name)
        if arr.shape != (7,):
            raise InvalidArgumentError(
                f"{name} must have shape (7,) [qw qx qy qz x y z], got {arr.shape}"
            )
        return _unit_quaternion_rows(arr, name)

    def _fingers(self, finger_positions) -> np.ndarray:
        arr = _array(finger_positions, "finger_positions")
        if arr.ndim == 1 and arr.shape == (3,):
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise InvalidArgumentError(
                f"finger_positions must have shape (N, 3) (finger sphere centres in the world, "
                f"m) or (3,) for one finger, got {arr.shape}"
            )
        if self._radius.ndim == 1 and len(self._radius) != len(arr):
            raise InvalidArgumentError(
                f"the checker has {len(self._radius)} finger radii but finger_positions has "
                f"{len(arr)} fingers; pass one centre per finger"
            )
        return arr

    def _predicted(self, predicted_change) -> np.ndarray | None:
        if predicted_change is None:
            return None
        pred = self._pose(predicted_change, "predicted_change")
        if pred[0] < 0.0:  # q and -q: take qw >= 0, the hemisphere of T_N and of the box
            pred[:4] *= -1.0
        return pred

    # ----------------------------------------------------------------------------- geometry

    def _scene(self, pose: np.ndarray, fingers: np.ndarray) -> _Scene:
        """All points of one pose against the fingers and the ground: two small products with
        the per-point features (see :meth:`_objective`, here for the identity correction)."""
        rot = quaternion.to_matrix(pose[:4])
        centres = (fingers - pose[4:]) @ rot  # (N, 3) finger centres in the body frame
        up = rot[2]  # world z in the body frame
        coef_g = np.concatenate(
            [up, [pose[6] - self._table, 1.0], up[self._pair_i] * up[self._pair_j]]
        )
        ground_clear = coef_g @ self._feat_g  # (K,)
        columns, feat_f = None, self._feat_f
        if self._capsules is not None and len(centres) == self.links.n_spheres:
            columns = self._capsule_columns(centres, ground_clear)
            feat_f = self._feat_f[:, columns]
        coef_f = np.empty((len(centres), 5))
        coef_f[:, :3] = -centres
        coef_f[:, 3] = np.einsum("ni,ni->n", centres, centres)
        coef_f[:, 4] = 1.0
        finger_sq = _matmul(coef_f, feat_f, np.empty((len(centres), feat_f.shape[1])))
        # (N, C) |p - c|^2, on this thread (see _matmul)
        closest = np.sqrt(np.maximum(finger_sq.min(axis=1, initial=np.inf), 0.0))  # (N,)
        depth = max(
            float(np.max(self._radius - closest, initial=0.0)), -float(ground_clear.min()), 0.0
        )
        return _Scene(rot, finger_sq, ground_clear, depth, columns)

    def _capsule_columns(self, centres: np.ndarray, ground_clear: np.ndarray) -> np.ndarray:
        """The points ``(C,)`` any sphere selection of a call can look at, for capsule links
        with sphere centres ``centres`` ``(M, 3)`` (body frame): those within ``r + reach`` of
        a link's segment, ``reach`` the full box's (:meth:`_reach`, the largest of any box) or
        the candidates' lift (:meth:`_candidates`), whichever is larger. A sphere centre lies on
        its segment, so every other point is farther from every centre than that, and no
        selection (``finger_sq < (r + reach)^2``) or depth can include it: the values are the
        same as with all points, from (3, K) segment distances instead of (M, K) products."""
        caps = self._capsules
        start, end = centres[caps.first], centres[caps.last]  # (L, 3)
        axis = end - start
        length = np.linalg.norm(axis, axis=1)  # (L,)
        unit = axis / length[:, None]
        radius = self._capsule_radius  # (L,)
        rel_sq = self._sq_points[:, None] - 2.0 * self._points @ start.T + np.einsum(
            "li,li->l", start, start)  # (K, L) |p - a|^2  # fmt: skip
        along = self._points @ unit.T - np.einsum("li,li->l", start, unit)  # (K, L)
        foot = np.clip(along, 0.0, length)
        seg_sq = rel_sq - foot * (2.0 * along - foot)  # squared distance to the segment
        reach_f = self._full_reach  # (K,)
        lift = max(0.0, -float(ground_clear.min())) + _EXIT_EPS + 1e-6
        # + 1 um: the products round differently from these distances
        bound = radius[None, :] + np.maximum(reach_f, lift)[:, None] + 1e-6  # (K, L)
        return np.flatnonzero(np.any(seg_sq < bound * bound, axis=1))

    def _finger_values(self, dist: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """First term of eq. (9) per (point, finger) pair inside the finger, over ``c1``."""
        cfg = self.config
        if cfg.penetration == "paper":
            return np.exp(dist / (-2.0 * radius))  # from e^-1/2 at the surface to 1 at the centre
        depth = (radius - dist) / cfg.depth_scale
        return depth * depth if cfg.penetration == "depth_squared" else depth

    def _ground_values(self, clear: np.ndarray) -> np.ndarray:
        """First term of eq. (9) per point inside the ground sphere (``clear < 0``), over ``c1``."""
        cfg = self.config
        if cfg.penetration == "paper":
            # d = R + clear, so exp(-d / 2R) = e^-1/2 exp(-clear / 2R): 0.61 per point to 1e-5.
            return _EXP_HALF * np.exp(-clear * self._half_inv_r)
        depth = clear / -cfg.depth_scale
        return depth * depth if cfg.penetration == "depth_squared" else depth

    def _ground_sum(self, clear: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Sum of :meth:`_ground_values` over the pairs inside, per row of ``clear`` ``(P, K)``
        (overwritten), over ``c1``; ``out`` is scratch of the same shape."""
        cfg = self.config
        if cfg.penetration == "paper":
            out.fill(0.0)
            np.multiply(clear, -self._half_inv_r, out=clear)
            np.exp(clear, out=out, where=clear > 0.0)
            return _EXP_HALF * out.sum(axis=1)
        np.minimum(clear, 0.0, out=clear)
        if cfg.penetration == "depth_squared":
            np.multiply(clear, clear, out=clear)
            return clear.sum(axis=1) / cfg.depth_scale**2
        return clear.sum(axis=1) / -cfg.depth_scale

    def _scene_penetration(self, scene: _Scene, radius: np.ndarray) -> float:
        """First term of eq. (9) of the pose of ``scene`` (identity correction)."""
        if scene.max_depth == 0.0:
            return 0.0
        radius = np.broadcast_to(radius[:, None], scene.finger_sq.shape)  # (N, K)
        inside = scene.finger_sq < radius * radius
        finger = self._finger_values(np.sqrt(scene.finger_sq[inside]), radius[inside])
        ground = self._ground_values(scene.ground_clear[scene.ground_clear < 0.0])
        return self.config.c_penetration * float(finger.sum() + ground.sum())

    def _other_terms(self, x: np.ndarray, height: np.ndarray, pred) -> np.ndarray:
        """Terms 2-4 of eq. (9) for corrections ``x`` ``(P, 7)`` and heights ``(P,)``, m."""
        cost = np.log1p(np.abs(x - _IDENTITY)) @ self._c_stay  # eq. (9), second term
        if self.config.height_term:
            cost += self.config.c_height * height  # eq. (9), third term
        if pred is not None:
            cost += np.abs(x - pred) @ self._c_dir  # eq. (9), fourth term
        return cost

    def _reach(self, lower: np.ndarray, upper: np.ndarray, up: np.ndarray, l1_bound: float):
        """How far each point can get towards a finger and towards the table, ``(K,)`` each, m,
        under any correction in ``[lower, upper]`` with ``|t|_1 <= l1_bound``.

        A point moves by at most the translation plus the chord of the rotation, ``2
        sin(theta / 2) |p|``; renormalising keeps ``tan(theta / 2) = |qv| / qw``, so the box
        bounds the rotation. Towards a finger the translation counts with its norm, towards the
        table with its world-vertical part ``|up . t|`` only (``up``: world z in ``O_t``).
        """
        t_max = np.maximum(np.abs(lower[4:]), np.abs(upper[4:]))  # (3,)
        qv_max = np.maximum(np.abs(lower[1:4]), np.abs(upper[1:4]))
        half_angle = math.atan(float(np.linalg.norm(qv_max)) / lower[0])
        rotation = 2.0 * math.sin(half_angle) * self._point_radius + self.config.margin
        to_finger = min(float(np.linalg.norm(t_max)), l1_bound)
        to_table = min(float(np.abs(up) @ t_max), float(np.abs(up).max()) * l1_bound)
        return to_finger + rotation, to_table + rotation

    def _capsule_term(self, pose, fingers, scene: _Scene, near: np.ndarray | None):
        """First term of eq. (9) over ``c1`` for links scored as capsules: ``(P, 3, 3)``
        rotations and ``(P, 3)`` translations of corrections -> ``(P,)``.

        A link's spheres (chains of 20 along each 8 cm finger) are its capsule: each (link,
        point) pair counts once, with the point's depth in the capsule (its distance to the
        segment), instead of once for every sphere around it (a point near a link is near
        several of its 20 spheres), so there are fewer pairs to score. With ``near``
        ``(M, C)`` (which of ``scene``'s points some correction in the search box brings near
        a sphere) only the pairs of a link and the points near any of its spheres are scored
        (the spheres cover the capsule to the 0.25 mm dent, inside the preselection's margin);
        None: all pairs.
        For ``q = R_T p + t`` and a segment from ``a`` along the unit ``e`` (in ``O_t``), both
        ``|q - a|^2 - r^2`` and ``(q - a).e`` are linear in the features ``[2 p, 1, |p|^2]``.
        """
        capsules = self._capsules
        centres = (fingers - pose[4:]) @ scene.rot  # (M, 3) sphere centres in O_t
        start, end = centres[capsules.first], centres[capsules.last]  # (L, 3)
        axis = end - start
        length = np.linalg.norm(axis, axis=1)  # (L,)
        unit = axis / length[:, None]
        radius = self._capsule_radius  # (L,)
        if near is None:
            pair_link, pair_point = (a.ravel() for a in np.indices((len(start), len(self._points))))
        else:
            pair_link, pair_point = np.nonzero(np.logical_or.reduceat(near, capsules.starts, 0))
            pair_point = scene.points(pair_point)
        features = np.ascontiguousarray(self._feat_f[:, pair_point].T)  # (Q, 5)
        bounds = np.searchsorted(pair_link, np.arange(len(start) + 1))
        groups = [(i, bounds[i], bounds[i + 1]) for i in range(len(start))
                  if bounds[i + 1] > bounds[i]]  # fmt: skip
        pair_length = length[pair_link][:, None]  # (Q, 1)
        pair_radius = radius[pair_link]  # (Q,)

        def term(rot_t: np.ndarray, trans: np.ndarray) -> np.ndarray:
            n = len(trans)
            if not groups:
                return np.zeros(n)
            u = trans[:, None, :] - start[None]  # (P, L, 3)
            coef_d = np.empty((n, len(start), 5))  # |q - a|^2 - r^2
            coef_d[..., :3] = np.einsum("pji,pnj->pni", rot_t, u)
            coef_d[..., 3] = np.einsum("pni,pni->pn", u, u) - radius**2
            coef_d[..., 4] = 1.0
            coef_s = np.zeros((n, len(start), 5))  # (q - a).e
            coef_s[..., :3] = 0.5 * np.einsum("pji,nj->pni", rot_t, unit)
            coef_s[..., 3] = np.einsum("pni,ni->pn", u, unit)
            gap = np.empty((len(features), n))  # (Q, P)
            along = np.empty((len(features), n))
            for i, a, b in groups:
                _matmul(features[a:b], coef_d[:, i].T, gap[a:b])
                _matmul(features[a:b], coef_s[:, i].T, along[a:b])
            foot = np.maximum(along, 0.0)  # nearest point of the segment (clip, in place)
            np.minimum(foot, pair_length, out=foot)
            along *= 2.0
            along -= foot
            along *= foot
            gap -= along  # - foot (2 along - foot): squared distance to the segment - r^2
            hits = np.flatnonzero(gap < 0.0)
            if not hits.size:
                return np.zeros(n)
            q, row = np.divmod(hits, n)
            r_hit = pair_radius[q]
            dist = np.sqrt(np.maximum(gap.reshape(-1)[hits] + r_hit * r_hit, 0.0))
            return np.bincount(row, self._finger_values(dist, r_hit), minlength=n)

        return term

    def _objective(
        self,
        pose,
        fingers,
        scene: _Scene,
        pred,
        box: tuple[np.ndarray, np.ndarray, float] | None = None,
    ):
        """Batched eq. (9) ``(P, 7) -> (P,)`` over corrections of ``pose``.

        With ``box = (lower, upper, l1_bound)``, only points that some correction in the box
        (with ``|t|_1 <= l1_bound``) can bring into a sphere are kept, those within ``r + reach
        + margin`` of a finger centre or within ``reach + margin`` of the ground (see
        :meth:`_reach`): the others contribute zero everywhere in the box, so the cost there,
        and the optimum, are the same. ``None`` keeps every point.

        For a correction ``T = (R_T, t)`` (in ``O_t``) and a point ``p`` (body frame), both the
        squared distance to a finger centre ``c`` (in ``O_t``) minus ``r^2`` and the clearance
        above the ground sphere are linear in a few per-point features, so one ``(P, F) x (F,
        K)`` product per sphere type scores the whole swarm:

        - finger: ``|R_T p + t - c|^2 - r^2 = |p|^2 + 2 (R_T^T u).p + |u|^2 - r^2``, ``u = t -
          c``; features ``[2 p, 1, |p|^2]``; the (few) pairs inside get exact distances;
        - ground: with ``s = (R_T^T z).p`` the point's height above the origin of ``O'_t``
          (``z``: world up in ``O_t``) and ``h`` the origin's height above the table, the
          clearance is ``h + s + (|p|^2 - s^2) / 2R`` (see ``_half_inv_r``), and ``s^2 = (w
          w^T) : (p p^T)``, ``w = R_T^T z``; features ``[p, 1, |p|^2 / 2R, -p_i p_j / 2R]``.
        """
        n_fingers = fingers.shape[0]
        radius = np.broadcast_to(self._radius, (n_fingers,))  # (N,)
        rot = scene.rot
        up = rot[2].copy()  # (3,) world z axis in O_t
        # Several spheres (K links): score only the (sphere, point) pairs that can meet in the
        # box instead of every sphere against every point near any sphere (a link's spheres
        # meet a few of the object's points each): the same values, 10-30x fewer products.
        capsules = self._capsules if self.links is not None and (
            n_fingers == self.links.n_spheres) else None  # fmt: skip
        sparse = n_fingers > 1 and box is not None and capsules is None
        pair_sphere = pair_point = None
        if box is not None:
            reach_f, reach_g = self._reach(box[0], box[1], up, box[2])
            reach_col = reach_f if scene.columns is None else reach_f[scene.columns]  # (C,)
            reach_sq = (radius[:, None] + reach_col[None, :]) ** 2  # (N, C)
        if capsules is not None:
            near = None if box is None else scene.finger_sq < reach_sq  # (M, C)
            capsule_term = self._capsule_term(pose, fingers, scene, near)
            n_fingers = 0  # the capsules replace the spheres below
        else:
            capsule_term = None
        if box is not None:
            if sparse:
                pair_sphere, pair_point = np.nonzero(scene.finger_sq < reach_sq)  # (Q,) each
                pair_point = scene.points(pair_point)
            # (the capsules have their own pairs: no sphere points to select)
            idx_f = (scene.points(np.flatnonzero(np.any(scene.finger_sq < reach_sq, axis=0)))
                     if capsule_term is None else np.zeros(0, dtype=int))  # fmt: skip
            idx_g = np.flatnonzero(scene.ground_clear < reach_g)
            feat_f = self._feat_f[:, idx_f]  # (5, Kf): [2p, 1, |p|^2]
            feat_g = self._feat_g[:, idx_g]  # (11, Kg): [p, 1, |p|^2, p_i p_j]
        else:
            feat_f, feat_g = self._feat_f, self._feat_g
        k_f, k_g = feat_f.shape[1], feat_g.shape[1]
        if sparse:  # pairs come sorted by sphere: one (Q_n, 5) x (5, P) product per sphere
            pair_feat = np.ascontiguousarray(self._feat_f[:, pair_point].T)  # (Q, 5)
            bounds = np.searchsorted(pair_sphere, np.arange(n_fingers + 1))
            groups = [(i, bounds[i], bounds[i + 1]) for i in range(n_fingers)
                      if bounds[i + 1] > bounds[i]]  # fmt: skip
            k_f = len(pair_point)
        if k_f == 0:
            n_fingers = 0
        radius = radius[:n_fingers]
        radius_sq = radius * radius
        pair_i, pair_j = self._pair_i, self._pair_j

        centres = (fingers[:n_fingers] - pose[4:]) @ rot  # (N, 3) finger centres in O_t
        base_height = pose[6] - self._table
        c1 = self.config.c_penetration
        buffers: dict[int, tuple[np.ndarray, ...]] = {}

        def objective(x: np.ndarray) -> np.ndarray:
            n = x.shape[0]
            if n not in buffers:
                coef_f = np.empty((n * n_fingers, 5))
                coef_f[:, 4] = 1.0  # times |p|^2
                coef_g = np.empty((n, 11))
                coef_g[:, 4] = 1.0  # times |p|^2 / 2R
                dense_k = 0 if sparse else k_f  # the sparse path needs no (P N, Kf) buffers
                buffers[n] = (
                    coef_f,
                    np.empty((n * n_fingers, dense_k)) if not sparse else np.empty((k_f, n)),
                    np.empty((n * n_fingers, dense_k), dtype=bool),
                    coef_g,
                    np.empty((n, k_g)),
                    np.empty((n, k_g)),
                )
            coef_f, gap_f, inside_f, coef_g, clear, scratch = buffers[n]
            gap_pairs = gap_f  # (Q, P) on the sparse path
            rot_t = quaternion.to_matrix(x[:, :4])  # (P, 3, 3) of the corrections
            trans = x[:, 4:]  # (P, 3) in O_t
            height = base_height + trans @ up  # (P,) height of O'_t above the table
            pen = np.zeros(n) if capsule_term is None else capsule_term(rot_t, trans)

            if n_fingers and sparse:
                u = trans[:, None, :] - centres[None]  # (P, N, 3)
                coef = coef_f.reshape(n, n_fingers, 5)
                coef[:, :, :3] = np.einsum("pji,pnj->pni", rot_t, u)  # R_T^T u
                coef[:, :, 3] = np.einsum("pni,pni->pn", u, u) - radius_sq
                gap = gap_pairs  # d^2 - r^2 of each pair, (Q, P): a sphere's pairs are rows
                for i, a, b in groups:
                    _matmul(pair_feat[a:b], coef[:, i].T, gap[a:b])
                hits = np.flatnonzero(gap < 0.0)
                if hits.size:
                    q, row = np.divmod(hits, n)  # pair, particle
                    r_hit = radius[pair_sphere[q]]
                    dist = np.sqrt(np.maximum(gap.reshape(-1)[hits] + r_hit * r_hit, 0.0))
                    pen += np.bincount(row, self._finger_values(dist, r_hit), minlength=n)
            elif n_fingers:
                u = trans[:, None, :] - centres[None]  # (P, N, 3)
                coef = coef_f.reshape(n, n_fingers, 5)
                coef[:, :, :3] = np.einsum("pji,pnj->pni", rot_t, u)  # R_T^T u
                coef[:, :, 3] = np.einsum("pni,pni->pn", u, u) - radius_sq
                _matmul(coef_f, feat_f, gap_f)  # d^2 - r^2, (P N, Kf)
                np.less(gap_f, 0.0, out=inside_f)
                hits = np.flatnonzero(inside_f)
                if hits.size:
                    row = hits // k_f  # particle * N + finger
                    if n_fingers == 1:
                        r_hit = radius[0]
                    else:
                        r_hit = radius[row % n_fingers]
                        row //= n_fingers
                    dist = np.sqrt(np.maximum(gap_f.reshape(-1)[hits] + r_hit * r_hit, 0.0))
                    values = self._finger_values(dist, r_hit)
                    pen += np.bincount(row, values, minlength=n)

            w = np.einsum("pji,j->pi", rot_t, up)  # (P, 3)
            coef_g[:, :3] = w
            coef_g[:, 3] = height
            np.multiply(w[:, pair_i], w[:, pair_j], out=coef_g[:, 5:])
            _matmul(coef_g, feat_g, clear)  # clearance above the ground sphere, (P, Kg)
            pen += self._ground_sum(clear, scratch)

            pen *= c1  # eq. (9), first term
            return pen + self._other_terms(x, height, pred)

        return objective

    @staticmethod
    def _exit_step(rel: np.ndarray, radius: float, direction: np.ndarray) -> float:
        """Distance along the unit ``direction`` that takes every point at ``rel`` ``(k, 3)``
        from a sphere's centre out of the sphere, m (solves ``|rel + a direction| = radius``)."""
        along = rel @ direction
        disc = np.maximum(along * along - np.einsum("ki,ki->k", rel, rel) + radius * radius, 0.0)
        return float(np.max(-along + np.sqrt(disc)))

    def _finger_pushes(self, rel: np.ndarray, radius: float) -> list[np.ndarray | None]:
        """World moves that free the points at ``rel`` ``(k, 3)`` from a finger centre:
        ``[radial, horizontal]``, along the depth-weighted mean outward direction of the points
        inside and along its horizontal part (which leaves the ground clearances unchanged);
        ``None`` where there is no such direction, ``[]`` if no point is inside."""
        dist = np.sqrt(np.einsum("ki,ki->k", rel, rel))
        inside = dist < radius
        if not inside.any():
            return []
        weights = (radius - dist[inside]) / np.maximum(dist[inside], 1e-12)
        outward = weights @ rel[inside]
        moves: list[np.ndarray | None] = []
        for direction in (outward, outward * [1.0, 1.0, 0.0]):
            norm = float(np.linalg.norm(direction))
            if norm > 1e-9:
                direction = direction / norm
                step = self._exit_step(rel[inside], radius, direction) + _EXIT_EPS
                moves.append(step * direction)
            else:
                moves.append(None)
        return moves

    def _candidates(self, pose: np.ndarray, fingers: np.ndarray, scene: _Scene) -> np.ndarray:
        """Corrections ``(M, 7)`` that free the worst points: identity, a lift out of the table
        by the deepest ground penetration, pushes away from each finger, the lift followed by
        horizontal pushes away from the fingers as they are after the lift (moving the object
        horizontally leaves its ground clearances unchanged, as the ground sphere follows the
        object, so that one is free of both in most cases), and :meth:`_settle`."""
        radius = np.broadcast_to(self._radius, (fingers.shape[0],))
        ground_depth = float(max(0.0, -scene.ground_clear.min()))
        lift = np.array([0.0, 0.0, ground_depth + _EXIT_EPS if ground_depth > 0.0 else 0.0])
        # points that are, or after the lift may be, inside a finger
        reach_sq = ((radius + lift[2] + 1e-6) ** 2)[:, None]  # (N, 1)
        within = scene.finger_sq < reach_sq  # (N, C)
        near = scene.points(np.flatnonzero(np.any(within, axis=0)))
        world = self._points[near] @ scene.rot.T + pose[4:]  # (k, 3)
        moves = [lift] if ground_depth > 0.0 else []
        after_lift = []
        for n in np.flatnonzero(np.any(within, axis=1)):  # the others free no point
            rel = world - fingers[n]
            moves.extend(m for m in self._finger_pushes(rel, float(radius[n])) if m is not None)
            if ground_depth > 0.0:
                pushes = self._finger_pushes(rel + lift, float(radius[n]))
                if pushes and pushes[1] is not None:
                    after_lift.append(pushes[1])
        if ground_depth > 0.0 and after_lift:
            moves.append(lift + np.sum(after_lift, axis=0))
        out = np.tile(_IDENTITY, (len(moves) + 1, 1))
        if moves:
            out[1:, 4:] = np.asarray(moves) @ scene.rot  # world displacement into O_t: R^T d
        if ground_depth > 0.0:
            settle = self._settle(pose, scene)
            if settle is not None:
                out = np.concatenate([out, settle[None]])
        return np.clip(out, self.lower, self.upper)

    def _settle(self, pose: np.ndarray, scene: _Scene) -> np.ndarray | None:
        """Correction that rotates the hull face closest to facing down flat onto the table
        and lifts the object onto it: an object pushed on a table rests on a face, and a
        tracker tilt error dips one edge into the table."""
        if len(self._faces) == 0:
            return None
        up = scene.rot[2]  # world z in the body frame
        face = self._faces[int(np.argmax(self._faces @ -up))]
        axis = np.cross(face, -up)
        sin_angle = float(np.linalg.norm(axis))
        if sin_angle < 1e-9:
            return None
        angle = math.atan2(sin_angle, float(face @ -up))
        quat = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis / sin_angle])
        quat = np.clip(quat, self.lower[:4], self.upper[:4])  # a partial turn if beyond the box
        quat /= np.linalg.norm(quat)
        w = quaternion.to_matrix(quat).T @ up  # world z in the rotated body frame
        s = self._points @ w
        clear = (pose[6] - self._table) + s + (self._sq_points - s * s) * self._half_inv_r
        return np.concatenate([quat, (_EXIT_EPS - float(clear.min())) * up])

    def _trust_box(
        self, pose: np.ndarray, scene: _Scene, pred, best_cost: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """Search box shrunk to where a correction can still beat ``best_cost`` (a seed's).

        Every term of eq. (9) is bounded below by a linear function of ``|t|_1``: the
        penetration term by 0, the stay-close term by ``c_position ln(1 + a) / a |t|_1`` (``a
        = max_translation``, ``ln(1 + x) / x`` falls with ``x``), the height term by ``c_z (h -
        max|up_i| |t|_1)`` and the direction term by 0 or, by the triangle inequality, by its
        value at ``T_N`` minus ``c_m |T - T_N|_1`` (the quaternion part of that is covered by the
        quaternion stay-close term when ``c_quaternion`` is large enough). So a correction with
        a lower cost than the seed has ``|t|_1 <= B``: the optimum lies in the box ``|t_i| <=
        min(max_translation, B)``, and searching only there (and only the points that can
        penetrate with ``|t|_1 <= B``) finds the same optimum faster. Corners of that box with
        ``|t|_1 > B`` may miss some penetrating points, but the other terms alone already put
        them above the best seed, which is in the swarm, so they never win.

        Returns:
            ``(lower, upper, B)``.
        """
        cfg = self.config
        mt = cfg.max_translation
        up = scene.rot[2]
        budget = best_cost
        slope = cfg.c_position * math.log1p(mt) / mt
        if cfg.height_term:
            budget -= cfg.c_height * (pose[6] - self._table)
            slope -= cfg.c_height * float(np.abs(up).max())
        bounds = [budget / slope] if slope > 0.0 else []
        if pred is not None:
            a = 2.0 * cfg.max_rotation  # largest |T_n - T_N,n| of a quaternion component
            if cfg.c_quaternion * math.log1p(a) / a >= cfg.c_direction_quaternion:
                slope_d = slope - cfg.c_direction_position
                at_identity = float(np.abs(_IDENTITY - pred) @ self._c_dir)
                if slope_d > 0.0:
                    bounds.append((budget - at_identity) / slope_d)
        l1_bound = max(0.0, min(bounds, default=math.inf)) * (1.0 + 1e-9) + 1e-12
        lower, upper = self.lower.copy(), self.upper.copy()
        half = min(mt, l1_bound)
        lower[4:], upper[4:] = -half, half
        return lower, upper, l1_bound

    def _shrink(
        self, objective, x: np.ndarray, cost: float, lower: np.ndarray, upper: np.ndarray
    ) -> tuple[np.ndarray, float, int]:
        """``config.polish`` rounds of the shrink search (see :class:`KinematicConfig`) from the
        correction ``x`` ``(7,)`` of cost ``cost``: ``(correction, its cost, rows scored)``."""
        n_rows = 0
        for _ in range(self.config.polish):
            trials = np.clip(x * _SHRINK, lower, upper)  # (16, 7)
            _normalise_quaternions(trials)
            values = objective(trials)
            n_rows += len(trials)
            i = int(np.argmin(values))
            if not values[i] < cost:
                break
            x, cost = trials[i], float(values[i])
        return x, cost, n_rows

    def _swarm_seeds(self, candidates: np.ndarray) -> np.ndarray:
        """Candidates plus Gaussian copies around them, ``n_seeded`` rows in all."""
        n_extra = max(0, self._n_seeded - len(candidates))
        if n_extra == 0:
            return candidates[: self.config.pso.n_particles]
        base = candidates[np.arange(n_extra) % len(candidates)]
        jitter = self._rng.standard_normal(base.shape) * self._spread
        return np.concatenate([candidates, base + jitter])

    # ----------------------------------------------------------------------------- public API

    def cost(
        self,
        pose: np.ndarray,
        finger_positions: np.ndarray,
        corrections: np.ndarray,
        predicted_change: np.ndarray | None = None,
        preselect: bool = True,
    ) -> np.ndarray:
        """Eq. (9) for candidate corrections of one pose.

        Args:
            pose: ``(7,)`` object pose ``O_t`` in the world.
            finger_positions: ``(N, 3)`` finger sphere centres in the world, m.
            corrections: ``(P, 7)`` or ``(7,)`` corrections ``T^{O_t,O'_t}`` (body frame);
                quaternions are renormalised.
            predicted_change: ``(7,)`` ``T^pred`` for the fourth term, or ``None`` to drop it.
            preselect: evaluate only the points that can penetrate within the search box (the
                optimiser's setting; the same values inside the box).

        Returns:
            ``(P,)`` costs (or a float for one correction).
        """
        pose = self._pose(pose)
        fingers = self._fingers(finger_positions)
        pred = self._predicted(predicted_change)
        x = _array(corrections, "corrections")
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[1] != 7:
            raise InvalidArgumentError(
                f"corrections must have shape (P, 7) or (7,), got {np.shape(corrections)}"
            )
        x = _unit_quaternion_rows(x, "corrections")
        scene = self._scene(pose, fingers)
        box = (self.lower, self.upper, math.inf) if preselect else None
        values = self._objective(pose, fingers, scene, pred, box)(x)
        return float(values[0]) if single else values

    def correct(
        self,
        pose: np.ndarray,
        finger_positions: np.ndarray,
        predicted_change: np.ndarray | None = None,
        warm_start: np.ndarray | None = None,
    ) -> CorrectionResult:
        """Find the kinematically feasible pose closest to ``pose`` (eq. (9), PSO).

        The swarm is seeded with corrections that free the deepest points (see
        :meth:`_candidates`), ``(T^pred)^-1`` and its rotation part (back to the previous pose),
        ``warm_start`` and Gaussian copies of these; a quarter of it starts uniformly in the
        box. The box is shrunk first to where the best seed can still be beaten (see
        :meth:`_trust_box`).

        Args:
            pose: ``(7,)`` object pose ``O_t`` in the world ``[qw qx qy qz x y z]`` (m).
            finger_positions: ``(N, 3)`` (or ``(3,)``) finger sphere centres in the world, m.
            predicted_change: ``(7,)`` ``T^pred``, the predicted pose change
                ``T^{O_{t-1},O_t}`` (body frame) from the predictor, or the tracked change when
                cleaning; ``None`` drops the fourth term of eq. (9).
            warm_start: ``(7,)`` a correction to add to the swarm's seeds, e.g. the previous
                frame's (tracker errors drift slowly, so it is often close); clipped to the box.

        Returns:
            :class:`CorrectionResult`. A pose with no penetration deeper than
            ``config.tolerance`` is returned exactly as given, without running the swarm.
        """
        given = _array(pose, "pose")  # returned as is when feasible
        pose = self._pose(given)
        fingers = self._fingers(finger_positions)
        pred = self._predicted(predicted_change)
        warm = None if warm_start is None else self._pose(warm_start, "warm_start")
        scene = self._scene(pose, fingers)
        radius = np.broadcast_to(self._radius, (fingers.shape[0],))
        if self._capsules is not None and fingers.shape[0] == self.links.n_spheres:
            # at the identity only the points near a link can be inside it (see _scene)
            near = np.ones(scene.finger_sq.shape, dtype=bool)
            term = self._capsule_term(pose, fingers, scene, near)
            finger = float(term(np.eye(3)[None], np.zeros((1, 3)))[0])
            ground = float(self._ground_values(scene.ground_clear[scene.ground_clear < 0.0]).sum())
            cost_before = self.config.c_penetration * (finger + ground)
        else:
            cost_before = self._scene_penetration(scene, radius)
        # + eq. (9) terms 3-4 at T_N:
        if self.config.height_term:
            cost_before += self.config.c_height * (pose[6] - self._table)
        if pred is not None:
            cost_before += float(np.abs(_IDENTITY - pred) @ self._c_dir)
        if scene.max_depth <= self.config.tolerance:
            return CorrectionResult(
                pose=given,
                correction=_IDENTITY.copy(),
                cost_before=cost_before,
                cost_after=cost_before,
                depth_before=scene.max_depth,
                depth_after=scene.max_depth,
                n_evals=0,
                optimized=False,
            )

        candidates = [self._candidates(pose, fingers, scene)]
        if pred is not None:
            # Back to where the motion started: O_t T = O_{t-1} for T = (T^pred)^-1, and the
            # rotation part of that alone (undoes a rotation jump of the tracker).
            back = geometry.canonical(quaternion.inverse(pred))
            candidates.append(np.stack([back, np.concatenate([back[:4], [0.0, 0.0, 0.0]])]))
        if warm is not None:
            candidates.append(geometry.canonical(warm)[None])
        candidates = np.clip(np.concatenate(candidates), self.lower, self.upper)
        _normalise_quaternions(candidates)
        # all points, or for K links the pairs that can meet within the box (exact there)
        full = (self.lower, self.upper, math.inf) if fingers.shape[0] > 1 else None
        values = self._objective(pose, fingers, scene, pred, full)(candidates)
        lower, upper, l1_bound = self._trust_box(pose, scene, pred, float(values.min()))
        objective = self._objective(pose, fingers, scene, pred, (lower, upper, l1_bound))
        seeds = np.clip(self._swarm_seeds(candidates), lower, upper)
        res = minimize(
            objective,
            lower,
            upper,
            config=self.config.pso,
            rng=self._rng,
            x0=seeds,
            project=_normalise_quaternions,
        )
        best, best_cost, n_polish = res.x.copy(), float(res.fun), 0
        if self.config.polish:
            best, best_cost, n_polish = self._shrink(objective, best, best_cost, lower, upper)
        correction = _unit_quaternion_rows(best, "correction")
        corrected = _unit_quaternion_rows(quaternion.compose(pose, correction), "pose")
        after = self._scene(corrected, fingers)
        return CorrectionResult(
            pose=corrected,
            correction=correction,
            cost_before=cost_before,
            cost_after=best_cost,
            depth_before=scene.max_depth,
            depth_after=after.max_depth,
            n_evals=len(candidates) + res.n_evals + n_polish,
            optimized=True,
        )

    def clean_track(
        self,
        poses: np.ndarray,
        finger_positions: np.ndarray,
        progress: bool = False,
    ) -> np.ndarray:
        """Clean a noisy tracked trajectory frame by frame (paper, sec. IV, training data).

        Frame 0 is corrected without the fourth term. Frame ``t >= 1`` is corrected with
        ``T^pred = T^{O'_{t-1},O_t} = pose_change(cleaned[t-1], poses[t])``: the motion the
        tracker reports from the already cleaned previous frame to the raw tracked frame ``t``,
        so the correction prefers to move along the tracked direction of motion (the raw change
        ``T^{O_{t-1},O_t}`` would ignore the correction already made to frame ``t - 1``).

        Args:
            poses: ``(T, 7)`` tracked object poses in the world.
            finger_positions: ``(T, N, 3)`` finger sphere centres per frame, or ``(T, 3)`` for
                one finger, world frame, m.
            progress: show a tqdm progress bar.

        Returns:
            ``(T, 7)`` cleaned poses; frames without penetration are returned exactly as given. Each
            optimised frame's correction seeds the next frame's swarm (``warm_start``).
        """
        track = _array(poses, "poses")
        if track.ndim != 2 or track.shape[1] != 7 or len(track) == 0:
            raise InvalidArgumentError(
                f"poses must have shape (T, 7) with T >= 1, got {np.shape(poses)}"
            )
        unit = _unit_quaternion_rows(track.copy(), "poses")
        fingers = _array(finger_positions, "finger_positions")
        if fingers.ndim == 2:
            fingers = fingers[:, None, :]
        if fingers.ndim != 3 or fingers.shape[2] != 3 or len(fingers) != len(track):
            raise InvalidArgumentError(
                f"finger_positions must have shape (T, N, 3) or (T, 3) with T = {len(track)} "
                f"frames like poses, got {np.shape(finger_positions)}"
            )
        frames = range(len(track))
        if progress:
            frames = tqdm(frames, desc="cleaning track", unit="frame")
        cleaned = np.empty_like(track)
        cleaned_unit = unit[0]  # the cleaned previous frame, unit quaternion
        warm = None
        for t in frames:
            pred = None if t == 0 else quaternion.relative(cleaned_unit, unit[t])
            result = self.correct(track[t], fingers[t], pred, warm_start=warm)
            cleaned[t] = result.pose
            cleaned_unit = unit[t] if not result.optimized else result.pose
            warm = result.correction if result.optimized else None
        return cleaned

    def _link_centres(self, link_poses, name: str, frames: int | None) -> np.ndarray:
        """World sphere centres ``(.., M, 3)`` of ``(.., K, 7)`` link poses."""
        arr = _array(link_poses, name)
        lead = () if frames is None else (frames,)
        k = None if self.links is None else self.links.n_links
        if arr.ndim != len(lead) + 2 or arr.shape[-1] != 7 or (k is not None and (
                arr.shape[-2] != k)) or arr.shape[: len(lead)] != lead:  # fmt: skip
            want = ", ".join(map(str, (*lead, "K" if k is None else k, 7)))
            raise InvalidArgumentError(
                f"{name} must have shape ({want}) (one [qw qx qy qz x y z] world pose per "
                f"link), got {arr.shape}"
            )
        if self.links is None:
            return arr[..., 4:]
        return self.links.centres(arr)

    def correct_links(
        self,
        pose: np.ndarray,
        link_poses: np.ndarray,
        predicted_change: np.ndarray | None = None,
        warm_start: np.ndarray | None = None,
    ) -> CorrectionResult:
        """:meth:`correct` against every sphere of K links at ``link_poses`` ``(K, 7)`` (world
        ``[qw qx qy qz x y z]``, m), the spheres from ``links`` (see the constructor)."""
        centres = self._link_centres(link_poses, "link_poses", None)
        return self.correct(pose, centres, predicted_change, warm_start)

    def clean_track_links(
        self, poses: np.ndarray, link_poses: np.ndarray, progress: bool = False
    ) -> np.ndarray:
        """:meth:`clean_track` against K links: ``link_poses`` ``(T, K, 7)`` per frame."""
        track = _array(poses, "poses")
        frames = len(track) if track.ndim == 2 else None
        return self.clean_track(poses, self._link_centres(link_poses, "link_poses", frames),
                                progress)  # fmt: skip
