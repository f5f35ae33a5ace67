"""A learned generator of grasp hypotheses for the parallel gripper, in the spirit of Kopicki et
al. (2016), the planner the handover paper uses (sec. 3.1, 4.1).

Training (sec. 4.1): grasps are demonstrated on the scanned partial clouds of the two training
objects (``wooden_block``, ``train_can``) — here scripted, of the paper's two kinds: *power*
(the object deep between the jaws, contacts along the whole pads) and *pinch* (fingertip
contacts, at the object's top and at its sides). For each demonstrated grip and each finger pad,
the cloud points touching the pad give samples of the **contact model**: local surface features
expressed in the gripper's frame,

    f = [n . facing, |t . z|, z, x, kappa]

(how squarely the surface normal ``n`` faces the pad, how the surface's principal direction
``t`` lies along the fingers ``z``, where on the pad the contact is — depth ``z`` and lateral
``x`` in the tool frame, m — and the surface variation ``kappa`` of the point's neighbourhood, a
curvature measure). The model is a kernel density over these samples, one per grasp kind
(Gaussian product kernel with fixed per-feature bandwidths, :data:`BANDWIDTHS`: the features mix
cosines, metres and curvature, so one bandwidth matrix from the data covariance, as
``scipy.stats.gaussian_kde`` uses, would smear the metres).

Generation on a test object's partial cloud (never seen in training): a candidate puts a pad on
a random cloud point (jaw axis along its normal), turns the approach direction randomly about
the jaw axis, takes where on the pad that contact sits from the contact model's samples, centres
the jaws on the cloud slab between them and sets the opening to its width. Candidates whose
slab is wider than the stroke, or whose palm would enter the cloud, are rejected; the rest are
ranked by the log-likelihood of both pads' contacts under the model (mean density over each
pad's contact points, logs summed: the product of the per-finger contact likelihoods), thinned so
no two are closer than ``min_separation``, and turned into trajectories (eq. 3): approach
waypoint ``approach_distance`` back along the approach axis with the gripper open, to the grip.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from baselines.grasp_planner.hypotheses import GraspHypotheses, backed_off
from kopt_gym import geometry
from kopt_gym.envs.handover.objects import HANDOVER_OBJECTS, TRAIN_OBJECTS, check_object
from kopt_gym.envs.handover.robot import MAX_OPENING
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.scanner import DepthScan

__all__ = [
    "GRASP_KINDS",
    "BANDWIDTHS",
    "PadGeometry",
    "SurfaceFeatures",
    "surface_features",
    "Demonstration",
    "scripted_demonstrations",
    "ContactModel",
    "GraspGenerator",
    "training_scans",
    "default_generator",
]

GRASP_KINDS = ("pinch", "power")
# Kernel bandwidths of the contact features [facing, along, z (m), x (m), kappa].
BANDWIDTHS = np.array([0.15, 0.2, 0.006, 0.004, 0.02])


@dataclasses.dataclass(frozen=True)
class PadGeometry:
    """The Panda finger pads in the tool frame (m): z along the fingers, y the jaw axis; pads at
    ``y = +-opening / 2``, spanning ``z_range`` and ``|x| <= half_width``. The palm starts
    ``palm_z`` behind the tool centre."""

    z_range: tuple[float, float] = (-0.025, 0.0275)
    half_width: float = 0.01
    palm_z: float = -0.045
    contact_distance: float = 0.006
    clearance: float = 0.004  # opening margin per side when approaching


PADS = PadGeometry()
ANTIPODAL_BAND = 0.006  # m: cloud points this close to a jaw's contact face are its contacts
ANTIPODAL_ANGLE = math.radians(60.0)  # largest angle of their mean normal from the jaw axis
ANTIPODAL_SPAN = 0.015  # m: the contacts must span this much of each pad's length (not an edge)


@dataclasses.dataclass(frozen=True, eq=False)
class SurfaceFeatures:
    """Per point of a cloud ``(K, 3)``: outward ``normals`` ``(K, 3)``, principal directions
    ``tangents`` ``(K, 3)`` and surface variation ``curvature`` ``(K,)`` (object frame)."""

    points: np.ndarray
    normals: np.ndarray
    tangents: np.ndarray
    curvature: np.ndarray


def surface_features(
    points: np.ndarray, viewpoints: np.ndarray | None = None, neighbours: int = 16
) -> SurfaceFeatures:
    """Normals, principal directions and surface variation ``l0 / (l0 + l1 + l2)`` from a PCA
    of each point's ``neighbours`` nearest points. Normals point towards the viewpoint that saw
    the point (``viewpoints`` ``(K, 3)``, object frame), else away from the cloud's centroid."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < neighbours:
        raise InvalidArgumentError(
            f"the cloud must be (K, 3) with K >= {neighbours} points, got {points.shape}"
        )
    _, index = cKDTree(points).query(points, k=neighbours)
    patch = points[index] - points[index].mean(axis=1, keepdims=True)  # (K, n, 3)
    cov = np.einsum("kni,knj->kij", patch, patch) / neighbours
    values, vectors = np.linalg.eigh(cov)  # ascending
    normals = vectors[:, :, 0]
    tangents = vectors[:, :, 2]
    outward = viewpoints if viewpoints is not None else 2 * points - points.mean(axis=0)
    flip = np.einsum("ki,ki->k", normals, outward - points) < 0
    normals[flip] *= -1
    curvature = values[:, 0] / np.maximum(values.sum(axis=1), 1e-12)
    return SurfaceFeatures(points, normals, tangents, curvature)


def scan_features(scan: DepthScan) -> SurfaceFeatures:
    """Surface features of a scan, normals towards the camera that saw each point."""
    cameras = geometry.compose(geometry.inverse(scan.frame_pose), scan.camera_poses)[:, 4:]
    return surface_features(scan.points, cameras[scan.view])


def _frames(z: np.ndarray, y: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Tool poses ``(C, 7)`` from approach axes ``z``, jaw axes ``y`` (orthogonalised) and
    centres ``(C, 3)``."""
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    y = y - np.sum(y * z, axis=-1, keepdims=True) * z
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    x = np.cross(y, z)
    quat = Rotation.from_matrix(np.stack([x, y, z], axis=-1)).as_quat(scalar_first=True)
    return np.concatenate([quat, centre], axis=-1)


@dataclasses.dataclass(frozen=True)
class Demonstration:
    """A demonstrated grip on a training object: tool pose ``(7,)`` (object frame) and kind."""

    object_name: str
    pose: np.ndarray
    kind: str


def scripted_demonstrations(object_name: str) -> list[Demonstration]:
    """The scripted pinch and power grips of a training object (see the module docstring):
    power grips from the side at several heights and azimuths (jaws across the object, tool
    centre on its axis), pinch grips from the top across the rim and fingertip grips from the
    side (the pads' tips 12-15 mm over the surface)."""
    obj = check_object(object_name)
    if obj.role != "train":
        raise InvalidArgumentError(
            f"demonstrations exist for the training objects only ({', '.join(TRAIN_OBJECTS)}); "
            f"{object_name!r} is a test object"
        )
    hx, hy, hz = obj.half_extents
    radius = max(hx, hy)
    demos: list[Demonstration] = []
    n_azimuth = 4 if object_name == "wooden_block" else 8
    azimuths = np.arange(n_azimuth) * 2 * math.pi / n_azimuth
    for azimuth in azimuths:
        inward = -np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
        jaw = np.array([-inward[1], inward[0], 0.0])
        for height in np.linspace(-0.2 * hz, 0.7 * hz, 4):
            for kind, depth in (("power", 0.0), ("pinch", radius + 0.013)):
                centre = np.array([0.0, 0.0, height]) - inward * depth
                demos.append(Demonstration(object_name, _frames(inward, jaw, centre), kind))
    for yaw in np.arange(4) * math.pi / 4:
        jaw = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        centre = np.array([0.0, 0.0, hz - 0.012])
        down = np.array([0.0, 0.0, -1.0])
        demos.append(Demonstration(object_name, _frames(down, jaw, centre), "pinch"))
    return demos


def _jaw_slab(local: np.ndarray, pads: PadGeometry) -> np.ndarray:
    """``(C, K)`` points (tool frames, ``(C, K, 3)``) inside the slab swept by the pads."""
    return (
        (np.abs(local[..., 0]) <= pads.half_width)
        & (local[..., 2] >= pads.z_range[0])
        & (local[..., 2] <= pads.z_range[1])
    )


def _to_tool(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Object-frame points ``(K, 3)`` in tool frames ``(C, 7)``: ``(C, K, 3)``."""
    rot = geometry.rotation_matrices(poses[:, :4])  # (C, 3, 3)
    return (points[None] - poses[:, None, 4:]) @ rot  # = einsum("cji,ckj->cki"), BLAS-batched


def _contact_features(
    poses: np.ndarray, opening: np.ndarray, features: SurfaceFeatures, pads: PadGeometry
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per pad (left +y, right -y): ``(Q, 5)`` features of the contact points of all
    candidates and ``(Q,)`` the candidate each belongs to."""
    local = _to_tool(poses, features.points)  # (C, K, 3)
    rot = geometry.rotation_matrices(poses[:, :4])
    normals = features.normals @ rot  # (C, K, 3) in the tool frames
    tangents = features.tangents @ rot
    slab = _jaw_slab(local, pads)
    out_f, out_c = [], []
    for sign in (1.0, -1.0):
        gap = opening[:, None] / 2 - sign * local[..., 1]
        touching = slab & (gap >= -0.002) & (gap <= pads.contact_distance)
        cand, point = np.nonzero(touching)
        f = np.column_stack([
            sign * normals[cand, point, 1],
            np.abs(tangents[cand, point, 2]),
            local[cand, point, 2],
            local[cand, point, 0],
            features.curvature[point],
        ])  # fmt: skip
        out_f.append(f)
        out_c.append(cand)
    return out_f, out_c


def _fit_jaws(poses: np.ndarray, features: SurfaceFeatures, pads: PadGeometry):
    """Centre each tool pose ``(C, 7)`` on the cloud slab between its jaws (shift along y);
    returns the shifted poses, the slab widths ``(C,)`` (inf: empty slab), whether the palm
    or a finger's back would enter the cloud, and whether the grip is antipodal.

    Antipodal (the standard force-closure test of grasp detectors such as GPD and Dex-Net): the
    cloud points within ``ANTIPODAL_BAND`` of each jaw face outwards towards that jaw (mean
    normal within ``ANTIPODAL_ANGLE`` of the jaw axis) and span ``ANTIPODAL_SPAN`` along the
    pad (a rim or an edge caught by the pads' tips slips). On a partial scan this also rejects
    jaws closing across a single visible wall (the far side unseen, all normals one way),
    which would pinch the surface's edge and slip."""
    local = _to_tool(poses, features.points)
    slab = _jaw_slab(local, pads)
    y = np.where(slab, local[..., 1], np.nan)
    has = slab.any(axis=1)
    with np.errstate(all="ignore"):
        low = np.where(has, np.nanmin(np.where(has[:, None], y, 0.0), axis=1), 0.0)
        high = np.where(has, np.nanmax(np.where(has[:, None], y, 0.0), axis=1), 0.0)
    middle = (low + high) / 2
    shift = np.zeros((len(poses), 7))
    shift[:, 0] = 1.0
    shift[:, 5] = middle
    shifted = geometry.compose(poses, shift)
    width = np.where(has, high - low, np.inf)
    centred = local[..., 1] - middle[:, None]
    palm = (local[..., 2] < pads.palm_z) & (local[..., 2] > pads.palm_z - 0.05)
    palm &= (np.abs(local[..., 0]) < 0.03) & (np.abs(centred) < MAX_OPENING / 2 + 0.012)
    rot = geometry.rotation_matrices(poses[:, :4])  # (C, 3, 3)
    normal_y = rot[:, :, 1] @ features.normals.T  # (C, K) along the jaw
    cos = math.cos(ANTIPODAL_ANGLE)
    sides = []
    for face, sign in ((high, 1.0), (low, -1.0)):
        near = slab & (np.abs(local[..., 1] - face[:, None]) <= ANTIPODAL_BAND)
        count = near.sum(axis=1)
        mean = np.where(near, sign * normal_y, 0.0).sum(axis=1) / np.maximum(count, 1)
        z = np.where(near, local[..., 2], np.nan)
        with np.errstate(all="ignore"):
            span = np.nanmax(np.where(count[:, None] > 0, z, 0.0), axis=1) - np.nanmin(
                np.where(count[:, None] > 0, z, 0.0), axis=1
            )
        sides.append((count > 0) & (mean >= cos) & (span >= ANTIPODAL_SPAN))
    return shifted, width, palm.any(axis=1), sides[0] & sides[1]


class ContactModel:
    """Kernel densities of contact features per grasp kind (see the module docstring).

    Args:
        samples: ``{kind: (S, 5) features}`` from demonstrations.
        bandwidths: ``(5,)`` kernel bandwidths.
        pad_positions: ``{kind: (S, 2)}`` where on the pad (z, x) the samples touched, used to
            place pads when generating.
    """

    def __init__(self, samples: dict[str, np.ndarray], bandwidths: np.ndarray = BANDWIDTHS):
        missing = [k for k in GRASP_KINDS if k not in samples or len(samples[k]) == 0]
        if missing:
            raise InvalidArgumentError(f"the contact model needs samples of kinds {missing}")
        self.samples = {k: np.asarray(v, dtype=float) for k, v in samples.items()}
        self.bandwidths = np.asarray(bandwidths, dtype=float)

    @classmethod
    def learn(
        cls,
        demonstrations: list[Demonstration],
        clouds: dict[str, SurfaceFeatures],
        pads: PadGeometry = PADS,
        max_samples: int = 600,
        seed: int = 0,
    ) -> ContactModel:
        """Contact samples of every demonstrated grip on the training clouds."""
        rng = np.random.default_rng(seed)
        collected: dict[str, list[np.ndarray]] = {k: [] for k in GRASP_KINDS}
        for demo in demonstrations:
            if demo.kind not in GRASP_KINDS:
                raise InvalidArgumentError(f"unknown grasp kind {demo.kind!r}: {GRASP_KINDS}")
            cloud = clouds[demo.object_name]
            pose, width, *_ = _fit_jaws(demo.pose[None], cloud, pads)
            if not np.isfinite(width[0]) or width[0] > MAX_OPENING:
                continue
            feats, _ = _contact_features(pose, width, cloud, pads)
            collected[demo.kind].extend(f for f in feats if len(f))
        samples = {}
        for kind, parts in collected.items():
            data = np.concatenate(parts) if parts else np.zeros((0, 5))
            if len(data) > max_samples:
                data = data[rng.choice(len(data), max_samples, replace=False)]
            samples[kind] = data
        return cls(samples)

    def log_density(self, features: np.ndarray, kind: str) -> np.ndarray:
        """``(Q,)`` log kernel density of contact features ``(Q, 5)`` under one kind."""
        data = self.samples[kind] / self.bandwidths
        query = np.asarray(features, dtype=float) / self.bandwidths
        sq = (
            np.sum(query**2, axis=1)[:, None] + np.sum(data**2, axis=1)[None] - 2.0 * query @ data.T
        )
        log_k = -0.5 * np.maximum(sq, 0.0)
        peak = log_k.max(axis=1, keepdims=True)
        return peak[:, 0] + np.log(np.mean(np.exp(log_k - peak), axis=1))

    def grasp_log_likelihood(
        self, poses: np.ndarray, opening: np.ndarray, kinds: np.ndarray,
        cloud: SurfaceFeatures, pads: PadGeometry = PADS, min_contacts: int = 2,
    ) -> np.ndarray:  # fmt: skip
        """``(C,)`` log-likelihood of grips (tool poses ``(C, 7)``, openings ``(C,)``, kind
        index per grip into :data:`GRASP_KINDS`): per pad the log of the mean contact density
        over its contact points, summed over both pads; ``-inf`` with fewer than
        ``min_contacts`` contacts on a pad."""
        feats, owners = _contact_features(poses, opening, cloud, pads)
        total = np.zeros(len(poses))
        for f, owner in zip(feats, owners, strict=True):
            count = np.bincount(owner, minlength=len(poses))
            density = np.zeros(len(poses))
            for k, kind in enumerate(GRASP_KINDS):
                mine = kinds[owner] == k
                if mine.any():
                    np.add.at(density, owner[mine], np.exp(self.log_density(f[mine], kind)))
            with np.errstate(divide="ignore"):
                pad = np.log(density / np.maximum(count, 1))
            total += np.where(count >= min_contacts, pad, -np.inf)
        return total


class GraspGenerator:
    """Generates and ranks grasp trajectories on a partial cloud (see the module docstring).

    Args:
        model: the learned contact model.
        candidates: random candidates drawn per call.
        waypoints: ``m``, waypoints per trajectory (>= 2: approach ... grip).
        approach_distance: m between the approach and the grip waypoints.
        min_separation: ``(m, rad)`` two kept grips must differ by at least one of these.
        antipodal: rank antipodal grips before the others (see :func:`_fit_jaws`; the
            paper's generator has no such test: False reproduces it).
        seed: seed of the candidates.
    """

    def __init__(
        self,
        model: ContactModel,
        candidates: int = 3000,
        waypoints: int = 2,
        approach_distance: float = 0.10,
        min_separation: tuple[float, float] = (0.015, math.radians(25.0)),
        pads: PadGeometry = PADS,
        antipodal: bool = True,
        seed: int = 0,
    ) -> None:
        if not (isinstance(waypoints, int) and waypoints >= 2):
            raise InvalidArgumentError("waypoints must be an int >= 2 (approach ... grip)")
        if not (isinstance(candidates, int) and candidates >= 10):
            raise InvalidArgumentError("candidates must be an int >= 10")
        self.model = model
        self.candidates = candidates
        self.waypoints = waypoints
        self.approach_distance = float(approach_distance)
        self.min_separation = min_separation
        self.pads = pads
        self.antipodal = bool(antipodal)
        self.antipodal_fallback = False
        self.seed = seed

    def generate(
        self,
        cloud: SurfaceFeatures,
        n: int | None = None,
        chunk: int = 500,
        antipodal: bool | None = None,
    ) -> GraspHypotheses:
        """Ranked trajectories on the cloud (object frame); ``n`` keeps the first n;
        ``antipodal`` overrides the generator's setting for this call: antipodal grips are
        ranked before the others (if none fits, the others alone and :attr:`antipodal_fallback`
        is set); each trajectory's :attr:`GraspHypotheses.antipodal` says which it is."""
        antipodal = self.antipodal if antipodal is None else bool(antipodal)
        rng = np.random.default_rng(self.seed)
        c = self.candidates
        point = rng.integers(0, len(cloud.points), c)
        jaw = cloud.normals[point]  # the +y pad touches this point; the jaw axis is its normal
        helper = np.where(np.abs(jaw[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        u = np.cross(jaw, helper)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v = np.cross(jaw, u)
        angle = rng.uniform(0, 2 * math.pi, c)[:, None]
        approach = np.cos(angle) * u + np.sin(angle) * v
        kinds = rng.integers(0, len(GRASP_KINDS), c)
        pad_z = np.empty(c)
        pad_x = np.empty(c)
        for k, kind in enumerate(GRASP_KINDS):
            mine = kinds == k
            pick = rng.integers(0, len(self.model.samples[kind]), int(mine.sum()))
            pad_z[mine] = self.model.samples[kind][pick, 2]
            pad_x[mine] = self.model.samples[kind][pick, 3]
        x_axis = np.cross(jaw, approach)
        centre = cloud.points[point] - pad_z[:, None] * approach - pad_x[:, None] * x_axis
        centre -= 0.02 * jaw  # provisional: half a typical width; the jaws are centred next
        poses = _frames(approach, jaw, centre)
        scores = np.full(c, -np.inf)
        widths = np.full(c, np.inf)
        antipodal_ok = np.zeros(c, dtype=bool)
        for lo in range(0, c, chunk):
            part = slice(lo, lo + chunk)
            shifted, width, palm, is_antipodal = _fit_jaws(poses[part], cloud, self.pads)
            poses[part], widths[part] = shifted, width
            antipodal_ok[part] = is_antipodal
            ok = np.isfinite(width) & (width + 2 * self.pads.clearance <= MAX_OPENING) & ~palm
            if ok.any():
                idx = np.flatnonzero(ok)
                ll = self.model.grasp_log_likelihood(
                    shifted[idx], width[idx], kinds[part][idx], cloud, self.pads
                )
                scores[lo + idx] = ll
        # antipodal grips first, each group by the learned ranking. The others follow: a
        # partial scan may show only one or two antipodal grips (on a lego toy or a dishwash
        # held at some angles, 1-8 of 3000 candidates) and a planner needs alternatives. If the
        # scan shows none (a side never seen, e.g. a box's far face), the learned ranking alone,
        # as the paper, and ``antipodal_fallback``
        self.antipodal_fallback = antipodal and not np.any(np.isfinite(scores) & antipodal_ok)
        if antipodal and not self.antipodal_fallback:
            order = np.lexsort((-scores, ~antipodal_ok))  # antipodal first, then by score
        else:
            order = np.argsort(-scores)
        order = order[np.isfinite(scores[order])]
        keep: list[int] = []
        # greedy thinning, best first: a grip is dropped if a kept one is within min_separation
        # in position and in angle (angle < t  <=>  |<q_i, q_k>| > cos(t / 2), unit quaternions)
        quats = poses[:, :4] / np.linalg.norm(poses[:, :4], axis=1, keepdims=True)
        min_d2 = self.min_separation[0] ** 2
        min_dot = math.cos(self.min_separation[1] / 2)
        kept_q = np.empty((len(order), 4))
        kept_p = np.empty((len(order), 3))
        for i in order:
            k = len(keep)
            if k:
                d2 = np.sum((kept_p[:k] - poses[i, 4:]) ** 2, axis=1)
                dot = np.abs(kept_q[:k] @ quats[i])
                if np.any((d2 < min_d2) & (dot > min_dot)):
                    continue
            keep.append(int(i))
            kept_q[k], kept_p[k] = quats[i], poses[i, 4:]
            if n is not None and len(keep) >= n:
                break
        if not keep:
            raise InvalidArgumentError(
                "no grasp fits the cloud (every candidate is wider than the gripper's stroke or "
                "has no contacts); is the cloud the object's, in its body frame?"
            )
        keep_arr = np.asarray(keep)
        grip = poses[keep_arr]
        fractions = np.linspace(1.0, 0.0, self.waypoints)  # approach (1) ... grip (0)
        local = np.stack([backed_off(grip, self.approach_distance * f) for f in fractions], 1)
        openings = np.empty((len(keep_arr), self.waypoints))
        openings[:, :-1] = MAX_OPENING
        openings[:, -1] = widths[keep_arr]
        return GraspHypotheses(
            local=local,
            openings=openings,
            scores=scores[keep_arr],
            kinds=tuple(GRASP_KINDS[k] for k in kinds[keep_arr]),
            antipodal=antipodal_ok[keep_arr],
        )


def training_scans(seed: int = 0) -> dict[str, DepthScan]:
    """The training objects' partial clouds, scanned by Handover-v0 at reset (seeded)."""
    from kopt_gym.envs.handover.env import HandoverEnv

    scans = {}
    for name in TRAIN_OBJECTS:
        env = HandoverEnv(object=name, motion="track_rotate")
        env.reset(seed=seed)
        scans[name] = env.object_scan
        env.close()
    return scans


@functools.cache
def default_generator(seed: int = 0, candidates: int = 3000) -> GraspGenerator:
    """The generator trained on the scripted demonstrations on both training objects' scans
    (cached per process)."""
    scans = training_scans(seed)
    clouds = {name: scan_features(scan) for name, scan in scans.items()}
    demos = [d for name in TRAIN_OBJECTS for d in scripted_demonstrations(name)]
    model = ContactModel.learn(demos, clouds, seed=seed)
    return GraspGenerator(model, candidates=candidates, seed=seed)


assert set(TRAIN_OBJECTS) <= set(HANDOVER_OBJECTS)
