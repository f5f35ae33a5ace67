"""The paper's multi-contact lift experiment (sec. V, Fig. 9), on every leave-one-out split.

Per object, 12 lifts of the scripted reference-following policy (each its own randomised
reference, the object's physics hidden and fixed per seed, :mod:`kopt_gym.envs.lift.collect`).
For each of the 12 splits, every condition is fitted on 11 lifts and predicts the 12th open loop
over its 15 s from the tracked frames 0-1 and the recorded finger-link poses ``(T, K, 7)``; the
object model every condition sees is the test lift's own pre-grasp scan (never the true shape),
densified on its local surface patches, planes fitted to 12 neighbours bent by quadrics fitted
to 30 (:func:`kopt_gym.scanner.densify_surface`: between the 5 mm voxels' points a 9 mm link
would sink up to ~1.5 mm unseen, and a plane cuts inside a curved face; points along edges are
snapped onto their faces' planes, each quadric fitted to its own face); the optimiser keeps 1
mm of link penetration, the sink of the squeezing hand (``KinematicConfig.allowance``), and
after its swarm shrinks the correction towards no change while eq. (9) does not rise
(``KinematicConfig.polish``, 5 rounds).

Conditions:

==================  ==========================================================================
``constant``        the object never moves (trivial reference)
``rigid_grasp``     the object moves with the wrist from the closing until the hand opens
                    (:class:`predictors.rigid_grasp.RigidGraspPredictor`)
``physics_default`` the nominal lift scene, hand driven kinematically along the links
                    (:class:`predictors.lift_physics.LiftPhysicsPredictor`)
``physics_tuned``   the same with mass and friction fitted to training lifts
``kde``             the K-link KDE (eq. 4 with N = 3 links) on the raw tracks; its collision
                    model predicts the object's motion relative to being carried by the links
                    (``KDEConfig.collision_output="carried"``), the share of that residual it
                    applies (0, 0.5 or 1) chosen per split by held-out training lifts
``kde_object``      the same predicting the object's own change (the paper's output; ablation)
``kde_opt``         + the kinematic optimiser (eq. 9) after every predicted step, height term
                    off (sec. IV: on for multi-finger contact the robot "loses" the object)
``kde_opt_height``  the same with the height term on (for comparison)
``kde_clean``       the KDE trained on tracks cleaned by the optimiser (kde's bandwidths)
``kde_clean_opt``   both (the paper's full method, on our carried output)
``kde_object_opt``  ``kde_object`` + the optimiser as ``kde_opt``: the paper's output and
                    optimiser (not in the default run: 6-8 s more per split, past the 15 min
                    budget on 2 cores)
==================  ==========================================================================

Per split and condition: the final-pose position (mm) and rotation (deg) error against the true
pose, the eq. (10) error (``mean_err``, against the true trajectory; ``err_track`` against the
tracked one, the paper's reference) and its parts over the 15 s (``mean_pos_mm``,
``mean_rot_deg``, and ``mean_rot_sym_deg``, blind to a spin about the bottle's axis: eq. (10)
counts that spin, which no finger can feel), the position error vs time, the lag (s) of the
predicted behind the true trajectory by cross-correlation (:func:`lag_seconds`), penetrations of
the finger links into the object at the predicted poses measured with MuJoCo's geom distances on
the true shape (:class:`kopt_gym.envs.lift.contact.LinkPenetrationProbe`, never the optimiser's
points), and for the physics conditions ``held_s``, the longest time every link touched the
simulated object (the recorded lifts hold it for ``held_s_true``).

The optimised conditions are stochastic: the swarm's random stream changes which correction a
step gets, and the open loop carries it forward, so one split's eq. (10) error can differ several
fold between swarm seeds (seed 1, kde_opt, 5 seeds: up to 5.5x on a bottle split, 1.8x on a
stapler split before the shrink search; 2.0x and 1.8x with it).
``LiftBenchConfig.optimizer_seeds = R`` rolls each optimised condition out R times per split
and scores the split by the medians (:func:`pooled_scores`), so the paired tests compare the
optimiser's typical effect rather than one draw; the default, 1, is one rollout.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from kopt_gym import metrics, stats
from kopt_gym.collision import CollisionChecker, LinkSpheres
from kopt_gym.envs.lift import hand
from kopt_gym.envs.lift.collect import LiftEpisode, collect_lifts, hidden_physics
from kopt_gym.envs.lift.contact import LinkPenetrationProbe
from kopt_gym.envs.lift.objects import LIFT_OBJECTS, check_object
from kopt_gym.envs.lift.scene import TABLE_HEIGHT
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.scanner import densify_surface
from predictors.base import MotionPredictor
from predictors.kde import KDEConfig, KDEPredictor
from predictors.kinematic import KinematicConfig, KinematicOptimizer
from predictors.lift_physics import LiftPhysicsPredictor, held_seconds
from predictors.reference import ConstantPredictor
from predictors.rigid_grasp import RigidGraspPredictor

__all__ = [
    "CONDITIONS",
    "DEFAULT_CONDITIONS",
    "LEARNED",
    "OPTIMISED",
    "LiftBenchConfig",
    "lag_seconds",
    "ObjectLifts",
    "clean_lift",
    "collect_object",
    "fit_physics",
    "physics_key",
    "physics_keys",
    "run_object",
    "run_split",
    "summarise_object",
    "learned_predictors",
    "lag_sweep",
    "goals",
]

CONDITIONS = (
    "constant",
    "rigid_grasp",
    "physics_default",
    "physics_tuned",
    "kde",
    "kde_opt",
    "kde_opt_height",
    "kde_clean",
    "kde_clean_opt",
    "kde_object",
    "kde_object_opt",
)
DEFAULT_CONDITIONS = tuple(c for c in CONDITIONS if c != "kde_object_opt")
LEARNED = ("kde", "kde_opt", "kde_opt_height", "kde_clean", "kde_clean_opt", "kde_object",
           "kde_object_opt")  # fmt: skip
OPTIMISED = ("kde_opt", "kde_opt_height", "kde_clean_opt", "kde_object_opt")
PHYSICS = ("physics_default", "physics_tuned")
METRICS = ("final_pos_mm", "final_rot_deg", "mean_err", "mean_pos_mm", "mean_rot_deg",
           "mean_rot_sym_deg", "err_track", "lag_s", "penetration_mm")  # fmt: skip
DT = 1 / 30


@dataclasses.dataclass(frozen=True)
class LiftBenchConfig:
    """Sizes and settings of the lift benchmark (see the module docstring).

    ``splits``: which test lifts (indices into the ``episodes`` lifts) to run, None for all;
    ``lag_scales``: KDE bandwidth multipliers of the lag-vs-bandwidth sweep (``lag_objects``,
    ``lag_splits`` first splits); ``physics_tune_*``: the tuner's budget.
    """

    objects: tuple[str, ...] = tuple(LIFT_OBJECTS)
    episodes: int = 12
    seed: int = 0
    splits: tuple[int, ...] | None = None
    conditions: tuple[str, ...] = DEFAULT_CONDITIONS
    physics_tune_trajectories: int = 2
    physics_tune_evals: int = 8
    lag_scales: tuple[float, ...] = (0.5, 1.0, 2.0)
    lag_objects: tuple[str, ...] = ("stapler",)
    lag_splits: int = 3
    # the carried output, its residual scale chosen per split on held-out training lifts
    kde: KDEConfig = KDEConfig(collision_output="carried", residual_scales=(0.0, 0.5, 1.0))
    contact_margin: float = 0.003  # m, checker: a link sphere this near the cloud touches it
    # The object model of the checker and the optimiser: the scan densified and denoised on
    # its local patches (kopt_gym.scanner.densify_surface, splats per side; 1: the scan's points
    # as captured), its voxel size the scan's (MultiContactLift-v0's scan_voxel default).
    # Between the 5 mm voxels' points a 9 mm link sinks up to ~1.5 mm unseen (3 mm at worst),
    # and the points carry the depth noise (1.2 mm).
    surface_subdivisions: int = 3
    surface_spacing: float = 0.005
    # the points of each point's quadric fit, placing the splats on curved faces (the bottle's
    # side) instead of inside them; 0: on the plane of its 12 neighbours alone
    surface_curvature_neighbours: int = 30
    # m: a point whose neighbours straddle an edge is densified on its nearest flat neighbour's
    # plane if it lies this near it (densify_surface's snap_distance, about 3x the scan's
    # normal noise); 0: kept as measured (each quadric is still fitted to its own face)
    surface_snap_distance: float = 0.002
    # m: a squeezing hand sinks ~1 mm into the object it holds (MuJoCo's soft contacts: the true
    # poses of the recorded lifts reach 0.89-1.05 mm); the optimiser keeps that much and removes
    # only what lies deeper (KinematicConfig.allowance), instead of pushing a squeezed object out
    # of the grasp.
    optimizer_allowance: float = 0.001
    optimizer_tolerance: float = 0.0  # m, beyond the allowance
    # Rounds of the optimiser's shrink search after the swarm (KinematicConfig.polish; 0:
    # none): the swarm's best keeps small random components (a spin about the bottle's axis, a
    # slide along a face) that every held frame adds to the open loop; shrinking them lowered
    # the swarm spread and the bottle's loss from the optimiser on seeds 1-3 (Dec 19, five
    # swarm seeds per split, README).
    optimizer_polish: int = 5
    # Rollouts per optimised condition and split, each with its own swarm seed (the config's
    # seed, then seed + 1000 r): the optimiser's random stream changes a split's eq. (10) error
    # by up to 5x (the closed loop carries a different correction forward), so R > 1 scores the
    # split by the median over the R rollouts (the deepest penetration of any of them for the
    # maxima) and keeps each rollout's error under "swarm_mean_err". 1: one rollout, the seed's.
    optimizer_seeds: int = 1
    # The optimiser's rotation weight (KinematicConfig.c_quaternion, its direction weight kept
    # at 0.3 of it), for every object; the default is the push's 25 (a rotation costs as much
    # as the translation of a point 1.25 cm from the origin). None: per object, 2 c_position
    # times the object's grasp half-width, so a rotation that moves the finger contacts by d
    # costs as much as a translation by d (stapler 36, box 45, bottle 60). Dec 20, seeds 1-2
    # over five swarm seeds (README): None removes the bottle's loss from the optimiser and
    # narrows the swarm spread, but shrinks the stapler's gain (its kde_opt 0.055 -> 0.064,
    # 0.048 -> 0.056); not the default.
    optimizer_c_quaternion: float | None = 25.0

    def __post_init__(self) -> None:
        unknown = set(self.conditions) - set(CONDITIONS)
        if unknown:
            raise InvalidArgumentError(
                f"unknown conditions {sorted(unknown)}; valid conditions: {', '.join(CONDITIONS)}"
            )
        bad = set(self.objects) - set(LIFT_OBJECTS)
        if bad:
            raise InvalidArgumentError(
                f"unknown lift objects {sorted(bad)}; valid objects: {', '.join(LIFT_OBJECTS)}"
            )
        if not (isinstance(self.episodes, int) and self.episodes >= 3):
            raise InvalidArgumentError("episodes must be an int >= 3 (train on all but one)")
        if not (isinstance(self.surface_subdivisions, int) and self.surface_subdivisions >= 1
                and self.surface_subdivisions % 2 == 1):  # fmt: skip
            raise InvalidArgumentError(
                f"surface_subdivisions must be an odd int >= 1 (1: the scan as captured), got "
                f"{self.surface_subdivisions!r}"
            )
        curv = self.surface_curvature_neighbours
        if not (isinstance(curv, int) and (curv == 0 or curv >= 6)):
            raise InvalidArgumentError(
                f"surface_curvature_neighbours must be 0 (planes) or an int >= 6, got {curv!r}"
            )
        for name in ("optimizer_allowance", "optimizer_tolerance", "surface_spacing",
                     "surface_snap_distance"):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value >= 0):
                raise InvalidArgumentError(
                    f"{name} must be a finite number >= 0 (m), got {value!r}"
                )
        for name, low, meaning in (
            ("optimizer_polish", 0, "rounds of the shrink search"),
            ("optimizer_seeds", 1, "rollouts per optimised condition"),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, int) and value >= low):
                raise InvalidArgumentError(
                    f"{name} must be an int >= {low} ({meaning}), got {value!r}"
                )
        weight = self.optimizer_c_quaternion
        if weight is not None and (isinstance(weight, bool) or not isinstance(weight, int | float)
                                   or not (np.isfinite(weight) and weight >= 0)):  # fmt: skip
            raise InvalidArgumentError(
                f"optimizer_c_quaternion must be None (per object, from its grasp half-width) or "
                f"a finite number >= 0, got {weight!r}"
            )
        if not self.surface_spacing > 0:
            raise InvalidArgumentError("surface_spacing must be > 0 m (the scans' voxel size)")
        if self.splits is not None and not all(0 <= s < self.episodes for s in self.splits):
            raise InvalidArgumentError(f"splits must be indices in [0, {self.episodes})")

    @property
    def split_indices(self) -> tuple[int, ...]:
        return tuple(range(self.episodes)) if self.splits is None else tuple(self.splits)

    def rotation_weight(self, object_name: str) -> float:
        """The optimiser's ``c_quaternion`` for ``object_name`` (see ``optimizer_c_quaternion``)."""
        if self.optimizer_c_quaternion is not None:
            return float(self.optimizer_c_quaternion)
        return 2.0 * KinematicConfig.c_position * check_object(object_name).grasp_half_width


def lag_seconds(
    reference: np.ndarray, predicted: np.ndarray, dt: float = DT, max_lag: float = 2.0
) -> float:
    """Lag (s) of ``predicted`` behind ``reference`` (``(T, 7)`` poses): the shift of the
    predicted positions that maximises their correlation with the reference's (both relative to
    their start, all three axes pooled), within +-``max_lag``; > 0 means the prediction is late.
    """
    ref = np.asarray(reference, dtype=float)[:, 4:]
    pred = np.asarray(predicted, dtype=float)[:, 4:]
    ref, pred = ref - ref[0], pred - pred[0]
    n = len(ref)
    best, best_lag = -np.inf, 0
    for lag in range(-int(round(max_lag / dt)), int(round(max_lag / dt)) + 1):
        a, b = (ref[: n - lag], pred[lag:]) if lag >= 0 else (ref[-lag:], pred[: n + lag])
        a, b = a - a.mean(0), b - b.mean(0)
        denom = np.sqrt((a * a).sum() * (b * b).sum())
        score = (a * b).sum() / denom if denom > 0 else -np.inf
        if score > best:
            best, best_lag = score, lag
    return float(best_lag * dt)


def _score(test: LiftEpisode, pred: np.ndarray, probe: LinkPenetrationProbe) -> dict[str, Any]:
    traj = test.trajectory
    true = traj.object_pose
    penetration = probe.measure(pred, traj.finger_pose)
    # eq. (10)'s two parts per frame: position (mm) and rotation (deg), the latter also blind
    # to a spin about the object's symmetry axis (the bottle's; without one: the same)
    pos_mm = metrics.position_error_mm(true, pred)  # (T,)
    rot_deg = metrics.rotation_error_deg(true, pred)  # (T,)
    axis = check_object(traj.object_name).symmetry_axis
    rot_sym_deg = rot_deg if axis is None else metrics.symmetric_rotation_error_deg(
        true, pred, axis, head_tail=False)  # fmt: skip
    return {
        "final_pos_mm": float(pos_mm[-1]),
        "final_rot_deg": float(rot_deg[-1]),
        "mean_err": float(metrics.pose_l1_error(true, pred)),
        "mean_pos_mm": float(np.mean(pos_mm)),
        "mean_rot_deg": float(np.mean(rot_deg)),
        "mean_rot_sym_deg": float(np.mean(rot_sym_deg)),
        "err_track": float(metrics.pose_l1_error(traj.tracked_object_pose, pred)),
        "lag_s": lag_seconds(true, pred),
        "penetration_mm": float(np.median(penetration[traj.contact]))
        if traj.contact.any()
        else 0.0,
        "penetration_p95_mm": float(np.percentile(penetration, 95)),
        "penetration_max_mm": float(penetration.max()),
        "pos_mm_curve": pos_mm.tolist(),
    }


def _reseeded(predictor: MotionPredictor, seed: int) -> MotionPredictor:
    """``predictor`` (fitted, with a kinematic optimiser) with the same optimiser on swarm seed
    ``seed``."""
    opt = predictor.optimizer
    return predictor.with_optimizer(KinematicOptimizer(opt.checker, opt.config, rng=seed,
                                                       links=opt.links))  # fmt: skip


def pooled_scores(scores: list[dict[str, Any]]) -> dict[str, Any]:
    """One split's score from the :func:`_score` of R rollouts (R swarm seeds): the median of
    every metric and of the position error at every frame, the maximum of the penetration
    maxima; ``"swarm_mean_err"`` lists each rollout's eq. (10) error (the first: the seed's)."""
    out = {key: float(np.median([s[key] for s in scores])) for key in scores[0]
           if key not in ("penetration_max_mm", "pos_mm_curve")}  # fmt: skip
    out["penetration_max_mm"] = float(max(s["penetration_max_mm"] for s in scores))
    out["pos_mm_curve"] = np.median([s["pos_mm_curve"] for s in scores], axis=0).tolist()
    out["swarm_mean_err"] = [float(s["mean_err"]) for s in scores]
    return out


# learned(object, train, test, config, wanted, clean_cache) -> fitted learned conditions
LearnedFactory = Callable[[str, list[LiftEpisode], LiftEpisode, LiftBenchConfig, set, dict],
                          dict[str, MotionPredictor]]  # fmt: skip


def physics_keys(config: LiftBenchConfig, splits=None) -> list:
    """The physics fits splits ``splits`` (default: all of ``config``'s) need: ``"default"``
    and one tuning per distinct set of tuning lifts (:func:`physics_key`)."""
    wanted = set(config.conditions)
    keys: list = ["default"] if "physics_default" in wanted else []
    if "physics_tuned" in wanted:
        for index in config.split_indices if splits is None else splits:
            if physics_key(index, config) not in keys:
                keys.append(physics_key(index, config))
    return keys


def physics_key(index: int, config: LiftBenchConfig) -> tuple[int, ...]:
    """The tuning lifts of split ``index`` (indices): its first ``physics_tune_trajectories``
    training lifts."""
    train = [i for i in range(config.episodes) if i != index]
    return tuple(train[: config.physics_tune_trajectories])


def fit_physics(
    object_name: str, episodes: list[LiftEpisode], key, config: LiftBenchConfig
) -> LiftPhysicsPredictor:
    """The physics predictor of :func:`physics_keys`' ``key``: the nominal model
    (``"default"``) or mass and friction tuned on the lifts of the indices ``key``."""
    if key == "default":
        return LiftPhysicsPredictor(object_name).fit([e.trajectory for e in episodes])
    return LiftPhysicsPredictor(
        object_name,
        tune=True,
        tune_trajectories=config.physics_tune_trajectories,
        tune_max_evals=config.physics_tune_evals,
    ).fit([episodes[i].trajectory for i in key])


def _references(
    object_name: str,
    episodes: list[LiftEpisode],
    index: int,
    config: LiftBenchConfig,
    physics: dict,
) -> dict[str, MotionPredictor]:
    """The non-learned conditions for split ``index`` (test lift ``episodes[index]``);
    ``physics`` holds the fits of :func:`physics_keys` (filled here when missing)."""
    wanted = set(config.conditions)
    test = episodes[index]
    trajs = [e.trajectory for i, e in enumerate(episodes) if i != index]
    out: dict[str, MotionPredictor] = {}
    if "constant" in wanted:
        out["constant"] = ConstantPredictor().fit(trajs)
    if "rigid_grasp" in wanted:
        out["rigid_grasp"] = RigidGraspPredictor(test.scan.points, test.link_spheres).fit(trajs)
    tuned = physics_key(index, config)
    for name, key in (("physics_default", "default"), ("physics_tuned", tuned)):
        if name in wanted:
            if key not in physics:
                physics[key] = fit_physics(object_name, episodes, key, config)
            out[name] = physics[key]
    return out


@dataclasses.dataclass
class ObjectLifts:
    """One object's recorded lifts and what every split shares (see :func:`run_split`)."""

    name: str
    episodes: list[LiftEpisode]
    hidden_physics: dict[str, float]
    collect_s: float
    cleaned: dict = dataclasses.field(default_factory=dict)  # lift seed -> (T, 7) cleaned track
    physics: dict = dataclasses.field(default_factory=dict)  # physics_keys -> fitted predictor
    clean_s: float = 0.0
    physics_s: float = 0.0


def collect_object(object_name: str, config: LiftBenchConfig) -> ObjectLifts:
    """The object's ``config.episodes`` lifts under its hidden physics."""
    tic = time.perf_counter()
    physics = hidden_physics(object_name, config.seed)
    episodes = collect_lifts(object_name, config.episodes, config.seed, physics="hidden")
    return ObjectLifts(object_name, episodes, physics, time.perf_counter() - tic)


def clean_lift(episode: LiftEpisode, config: LiftBenchConfig) -> np.ndarray:
    """The lift's tracked poses ``(T, 7)`` cleaned by eq. (9) (height term off) against its
    links, on the cloud scanned in that lift."""
    checker, links = _checker_and_links(episode, config)
    cleaner = _optimizer(checker, links, config, False, episode.trajectory.object_name)
    return cleaner.clean_track_links(
        episode.trajectory.tracked_object_pose, episode.trajectory.link_poses
    )


def run_split(
    lifts: ObjectLifts,
    index: int,
    config: LiftBenchConfig,
    learned: LearnedFactory | None = None,
    probe: LinkPenetrationProbe | None = None,
) -> dict[str, Any]:
    """Split ``index`` (test lift ``index``, train on the others): every condition fitted and
    rolled out, scored (JSON-ready row with ``"timings_s"`` and, per condition, the predicted
    pose at :func:`_snapshot_frame` under ``"snapshot"``). Cleaned tracks and physics fits
    missing from ``lifts`` are computed and kept there."""
    name, episodes = lifts.name, lifts.episodes
    probe = probe or LinkPenetrationProbe(name)
    test = episodes[index]
    train = [e for i, e in enumerate(episodes) if i != index]
    t0 = time.perf_counter()
    predictors = _references(name, episodes, index, config, lifts.physics)
    wanted = set(config.conditions) & set(LEARNED)
    if wanted and learned is not None:
        predictors.update(learned(name, train, test, config, wanted, lifts.cleaned))
    timings: dict[str, Any] = {"fit_s": time.perf_counter() - t0, "predict_s": {}}
    row: dict[str, Any] = {"test_index": index, "test_seed": test.trajectory.seed,
                           "conditions": {}, "snapshot": {}}  # fmt: skip
    frame = _snapshot_frame(test)
    for cond in config.conditions:
        if cond not in predictors:
            continue
        traj = test.trajectory
        runs = config.optimizer_seeds if cond in OPTIMISED else 1
        timings["predict_s"][cond], scores = 0.0, []
        for r in range(runs):  # r = 0: the condition as fitted, on the config's swarm seed
            predictor = (
                predictors[cond] if r == 0 else _reseeded(predictors[cond], config.seed + 1000 * r)
            )
            t1 = time.perf_counter()
            pred = predictor.rollout(traj.tracked_object_pose[:2], traj.finger_pose)
            timings["predict_s"][cond] += time.perf_counter() - t1  # rollouts only
            scores.append(_score(test, pred, probe))
            if r == 0:  # the snapshot shows the first rollout
                row["snapshot"][cond] = pred[frame].tolist()
        score = scores[0] if runs == 1 else pooled_scores(scores)
        if cond in PHYSICS:
            score["held_s"] = predictors[cond].held_seconds
        row["conditions"][cond] = score
    row["held_s_true"] = held_seconds(test.link_contacts, DT)
    if "kde" in predictors:  # the carried residual's scale chosen on held-out training lifts
        row["kde_residual_scale"] = float(predictors["kde"].residual_scale)
    row["timings_s"] = timings
    return row


def split_line(name: str, row: dict[str, Any]) -> str:
    """One log line of a split's final position errors."""
    return f"{name} split {row['test_index']}: " + ", ".join(
        f"{n} {s['final_pos_mm']:.0f} mm" for n, s in row["conditions"].items()
    )


def summarise_object(
    lifts: ObjectLifts, rows: list[dict[str, Any]], config: LiftBenchConfig
) -> dict[str, Any]:
    """The object's result (JSON-ready) from its split rows (:func:`run_split`, in
    ``config.split_indices`` order)."""
    episodes = lifts.episodes
    first = episodes[config.split_indices[0]]
    timings: dict[str, Any] = {
        "collect_s": lifts.collect_s, "clean_s": lifts.clean_s, "physics_s": lifts.physics_s,
        "fit_s": 0.0, "predict_s": {},
    }  # fmt: skip
    for row in rows:
        timings["fit_s"] += row["timings_s"]["fit_s"]
        for cond, value in row["timings_s"]["predict_s"].items():
            timings["predict_s"][cond] = timings["predict_s"].get(cond, 0.0) + value
    frame = _snapshot_frame(first)
    result: dict[str, Any] = {
        "hidden_physics": lifts.hidden_physics,
        "splits": [
            {
                **{k: v for k, v in s.items() if k not in ("conditions", "snapshot", "timings_s")},
                "conditions": {
                    c: {m: v for m, v in d.items() if m != "pos_mm_curve"}
                    for c, d in s["conditions"].items()
                },
            }
            for s in rows
        ],  # fmt: skip
        "conditions": _summaries(rows, config.conditions),
        "curves": _curves(rows, config.conditions),
        "timings_s": timings,
        "snapshot": {
            "test_index": config.split_indices[0],
            "frame": frame,
            "true": first.trajectory.object_pose[frame].tolist(),
            "links": first.trajectory.finger_pose[frame].tolist(),
            "link_spheres": first.link_spheres.tolist(),
            "points": first.scan.points.tolist(),
            "predicted": rows[0]["snapshot"],
        },
    }
    if "physics_tuned" in config.conditions:
        result["physics_tuned_params"] = {
            str(k): v.physics for k, v in lifts.physics.items() if k != "default"
        }
    return result


def run_object(
    object_name: str,
    config: LiftBenchConfig,
    learned: LearnedFactory | None = None,
    log: Callable[[str], None] = print,
    progress: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Every split of one object in this process (JSON-ready). ``learned(object, train, test,
    config, wanted, clean_cache)`` returns the fitted learned conditions of a split;
    ``progress`` is called after each split. (``scripts/bench_lift.py`` runs the same parts,
    :func:`collect_object`, :func:`clean_lift`, :func:`fit_physics` and :func:`run_split`, as
    parallel jobs; the results are the same.)"""
    lifts = collect_object(object_name, config)
    log(f"{object_name}: {len(lifts.episodes)} lifts in {lifts.collect_s:.1f} s (hidden "
        f"physics {lifts.hidden_physics})")  # fmt: skip
    probe = LinkPenetrationProbe(object_name)
    rows = []
    for index in config.split_indices:
        row = run_split(lifts, index, config, learned, probe)
        rows.append(row)
        if progress is not None:
            progress()
        log(split_line(object_name, row))
    return summarise_object(lifts, rows, config)


def _snapshot_frame(episode: LiftEpisode) -> int:
    """The frame Fig. 9 shows: the end of the hold, the object still in the hand, ~10 s in."""
    from kopt_gym.envs.lift.reference import PHASES

    end = episode.reference.phase_ends[PHASES.index("hold")]
    return min(int(round(end / DT)), len(episode.trajectory) - 1)


def _summaries(splits: list[dict], conditions: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in conditions:
        rows = [s["conditions"][name] for s in splits if name in s["conditions"]]
        if not rows:
            continue
        summary: dict[str, Any] = {}
        for key in (*METRICS, "penetration_max_mm", "penetration_p95_mm"):
            values = np.array([r[key] for r in rows], dtype=float)
            median, low, high = stats.median_ci(values)
            summary[key] = median
            summary[f"{key}_ci"] = [low, high]
        summary["penetration_max_mm_all"] = float(max(r["penetration_max_mm"] for r in rows))
        if name in PHYSICS:
            summary["held_s"] = float(np.median([r["held_s"] for r in rows]))
            summary["held_s_min"] = float(min(r["held_s"] for r in rows))
        else:
            summary["held_s"] = None
        summary["n_splits"] = len(rows)
        out[name] = summary
    return out


def _curves(splits: list[dict], conditions: tuple[str, ...]) -> dict[str, list[float]]:
    """Median over splits of the position error (mm) at every frame."""
    out = {}
    for name in conditions:
        curves = [s["conditions"][name]["pos_mm_curve"] for s in splits if name in s["conditions"]]
        if curves:
            n = min(len(c) for c in curves)
            out[name] = np.median([c[:n] for c in curves], axis=0).tolist()
    return out


def paired(result: dict[str, Any], a: str, b: str, key: str = "mean_err") -> dict[str, float]:
    """Paired tests of ``a`` vs ``b`` over the object's splits (b - a < 0: b better)."""
    x = [s["conditions"][a][key] for s in result["splits"]]
    y = [s["conditions"][b][key] for s in result["splits"]]
    return stats.paired_tests(x, y)


def goals(results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The issue's four goals, each ``{"goal", "met", "detail"}``, from :func:`run_object`
    results keyed by object."""
    out: list[dict[str, Any]] = []
    staple = results.get("stapler")

    def learned_in(result):
        return [c for c in LEARNED if c in result["conditions"]]

    if staple and learned_in(staple) and {"constant", "rigid_grasp"} <= set(staple["conditions"]):
        cond = staple["conditions"]
        best = min(learned_in(staple), key=lambda c: cond[c]["mean_err"])
        refs = {r: cond[r]["mean_err"] for r in ("constant", "rigid_grasp")}
        tests = {r: paired(staple, r, best) for r in refs}
        met = all(cond[best]["mean_err"] < v for v in refs.values())
        out.append({
            "goal": "best learned beats constant and rigid_grasp on the stapler (median eq. 10)",
            "met": met,
            "detail": f"{best} {cond[best]['mean_err']:.3f} vs constant {refs['constant']:.3f} "
                      f"(Wilcoxon p {tests['constant']['wilcoxon_p']:.2g}), rigid_grasp "
                      f"{refs['rigid_grasp']:.3f} (p {tests['rigid_grasp']['wilcoxon_p']:.2g})",
        })  # fmt: skip
    pairs = (("kde", "kde_opt"), ("kde_clean", "kde_clean_opt"), ("kde", "kde_clean_opt"),
             ("kde_object", "kde_object_opt"))  # fmt: skip
    for a, b in pairs:
        rows = []
        for obj, result in results.items():
            if {a, b} <= set(result["conditions"]):
                t = paired(result, a, b)
                rows.append((obj, t))
        if rows:
            met = all(t["median_difference"] < 0 and t["wilcoxon_p"] < 0.05 for _, t in rows)
            out.append({
                "goal": f"optimisation lowers the error: {a} -> {b} (paired Wilcoxon, splits)",
                "met": met,
                "detail": "; ".join(
                    f"{o} median diff {t['median_difference']:+.3f}, lower in "
                    f"{100 * t['share_lower']:.0f}%, p {t['wilcoxon_p']:.2g}" for o, t in rows
                ),
            })  # fmt: skip
    final = []
    for obj, result in results.items():
        learned = learned_in(result)
        if learned:
            best = min(learned, key=lambda c: result["conditions"][c]["mean_err"])
            final.append((obj, best, result["conditions"][best]["final_pos_mm"]))
    if final:
        out.append({
            "goal": "final position error <= 20 mm after 15 s, best learned (median over splits)",
            "met": all(v <= 20.0 for _, _, v in final),
            "detail": "; ".join(f"{o} {c} {v:.1f} mm" for o, c, v in final),
        })  # fmt: skip
    pen = []
    for obj, result in results.items():
        for c in OPTIMISED:
            if c in result["conditions"]:
                pen.append((obj, c, result["conditions"][c]["penetration_max_mm_all"]))
    if pen:
        out.append({
            "goal": "no finger-object penetration deeper than 2 mm in optimised predictions",
            "met": all(v <= 2.0 for _, _, v in pen),
            "detail": "; ".join(f"{o} {c} max {v:.2f} mm" for o, c, v in pen),
        })  # fmt: skip
    return out


def plot_final_clouds(result: dict[str, Any], condition: str, path, title: str = "") -> Any:
    """Fig. 9: the scanned cloud at the predicted pose (green) and at the true one (red), with
    the finger links' spheres (red), at the end of the hold of the result's snapshot split."""
    from kopt_gym import geometry
    from kopt_gym.plotting import plt, save_figure

    snap = result["snapshot"]
    points = np.asarray(snap["points"])
    true = geometry.transform_points(np.asarray(snap["true"]), points)
    pred = geometry.transform_points(np.asarray(snap["predicted"][condition]), points)
    links = np.asarray(snap["links"])
    spheres = np.asarray(snap["link_spheres"])
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(*true.T, s=2, color="tab:red", alpha=0.5, label="true (reference)")
    ax.scatter(*pred.T, s=2, color="tab:green", alpha=0.5, label=f"predicted ({condition})")
    for k in range(len(links)):
        centres = geometry.transform_points(links[k], spheres[k, :, :3])
        ax.scatter(*centres.T, s=60, color="red", edgecolors="k", depthshade=False)
    ax.scatter([], [], s=60, color="red", edgecolors="k", label="finger links")
    both = np.vstack([true, pred])
    mid, half = both.mean(0), (both.max(0) - both.min(0)).max() / 2 + 0.02
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=7, loc="upper left")
    when = snap["frame"] * DT
    ax.set_title(f"{title} at t = {when:.1f} s (end of the hold), split {snap['test_index']}",
                 fontsize=9)  # fmt: skip
    return save_figure(fig, path)


def plot_error_curves(results: dict[str, dict[str, Any]], path) -> Any:
    """Median (over splits) position error (mm) vs time (s), one panel per object."""
    from kopt_gym.plotting import plt, save_figure

    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 3.8), squeeze=False)
    for ax, (obj, result) in zip(axes[0], results.items(), strict=True):
        for name, curve in result["curves"].items():
            t = np.arange(len(curve)) * DT
            style = "-" if name in LEARNED else "--"
            ax.plot(t, np.maximum(curve, 0.5), style, lw=1.2, label=name)
        ax.set_title(obj)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("position error (mm), median over splits")
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.5)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    return save_figure(fig, path)


def surface_points(episode: LiftEpisode, config: LiftBenchConfig) -> np.ndarray:
    """The object model ``(M, 3)`` (object frame, m) built from a lift's pre-grasp scan: the
    scanned points densified on their local surface patches (``config.surface_subdivisions``,
    ``config.surface_curvature_neighbours``, ``config.surface_snap_distance``)."""
    points = episode.scan.points
    if config.surface_subdivisions == 1:
        return points
    curvature = config.surface_curvature_neighbours or None
    return densify_surface(points, config.surface_spacing, config.surface_subdivisions,
                           curvature_neighbours=curvature,
                           snap_distance=config.surface_snap_distance or None)  # fmt: skip


def _checker_and_links(test: LiftEpisode, config: LiftBenchConfig):
    """The collision checker on the test lift's scanned cloud (the object model acquired before
    that grasp) and the hand's link spheres."""
    checker = CollisionChecker(surface_points(test, config), hand.FINGER_RADIUS, TABLE_HEIGHT,
                               contact_margin=config.contact_margin)  # fmt: skip
    return checker, LinkSpheres(test.link_spheres)


def _optimizer(checker, links, config: LiftBenchConfig, height_term: bool, object_name: str):
    weight = config.rotation_weight(object_name)
    kinematic = KinematicConfig(height_term=height_term, tolerance=config.optimizer_tolerance,
                                allowance=config.optimizer_allowance,
                                polish=config.optimizer_polish, c_quaternion=weight,
                                c_direction_quaternion=0.3 * weight)  # fmt: skip
    return KinematicOptimizer(checker, kinematic, rng=config.seed, links=links)


def _cleaned(episode: LiftEpisode, config: LiftBenchConfig, cache: dict) -> np.ndarray:
    """The lift's tracked poses cleaned by eq. (9) (height term off) against the links, on the
    cloud scanned in that lift; once per lift (cached by seed)."""
    key = episode.trajectory.seed
    if key not in cache:
        cache[key] = clean_lift(episode, config)
    return cache[key]


def _fixed(kde: KDEPredictor, **changes: Any) -> KDEConfig:
    """``kde``'s configuration with its chosen window, bandwidths and residual scale fixed (no
    selection)."""
    return dataclasses.replace(
        kde.config, bandwidth="fixed", bandwidth_scale=kde.scales["global"],
        block_scales=tuple((b, v) for b, v in kde.scales.items() if b != "global"),
        velocity_window=kde.features.window, velocity_windows=None,
        **{"residual_scale": kde.residual_scale, "residual_scales": None, **changes},
    )  # fmt: skip


_CLEAN_CACHE: dict = {}


def _clean_key(object_name: str, config: LiftBenchConfig) -> tuple:
    """What the cleaned training tracks depend on: the data seed, the object model and the
    optimiser (two configs differing only there share no cleaned labels in one process)."""
    model = tuple(
        getattr(config, f.name)
        for f in dataclasses.fields(config)
        if f.name.startswith(("surface_", "optimizer_")) and f.name != "optimizer_seeds"
    )
    return (object_name, config.seed, config.contact_margin, model)


def learned_predictors(
    object_name: str,
    train: list[LiftEpisode],
    test: LiftEpisode,
    config: LiftBenchConfig,
    wanted: set,
    clean_cache: dict | None = None,
) -> dict[str, MotionPredictor]:
    """The learned conditions of one split (see the module docstring), fitted on ``train``.

    The KDE's free/collision switch and the optimiser use the test lift's scanned cloud and the
    links' spheres; training tracks are cleaned against each training lift's own scan (once per
    lift, ``clean_cache``). ``kde_clean`` keeps ``kde``'s window and bandwidths, so the
    conditions differ only in the treatment (as the push benchmark).
    """
    if clean_cache is None:
        clean_cache = _CLEAN_CACHE.setdefault(_clean_key(object_name, config), {})
    cache = clean_cache
    trajs = [e.trajectory for e in train]
    checker, links = _checker_and_links(test, config)
    labels = [_cleaned(e, config, cache) for e in train]
    kde = KDEPredictor(object_name, config.kde, checker=checker, links=links).fit(
        trajs, cleaned=labels
    )
    out: dict[str, MotionPredictor] = {"kde": kde}
    if "kde_opt" in wanted:
        out["kde_opt"] = kde.with_optimizer(_optimizer(checker, links, config, False, object_name))
    if "kde_opt_height" in wanted:
        out["kde_opt_height"] = kde.with_optimizer(
            _optimizer(checker, links, config, True, object_name)
        )
    if wanted & {"kde_clean", "kde_clean_opt"}:
        cleaned = [dataclasses.replace(t, tracked_object_pose=c)
                   for t, c in zip(trajs, labels, strict=True)]  # fmt: skip
        kde_clean = KDEPredictor(object_name, _fixed(kde), checker=checker, links=links).fit(
            cleaned, cleaned=labels
        )
        out["kde_clean"] = kde_clean
        out["kde_clean_opt"] = kde_clean.with_optimizer(
            _optimizer(checker, links, config, False, object_name)
        )
    if wanted & {"kde_object", "kde_object_opt"}:
        kde_object = KDEPredictor(
            object_name,
            _fixed(kde, collision_output="object", residual_scale=1.0),
            checker=checker,
            links=links,
        ).fit(trajs, cleaned=labels)
        out["kde_object"] = kde_object
        if "kde_object_opt" in wanted:
            optimizer = _optimizer(checker, links, config, False, object_name)
            out["kde_object_opt"] = kde_object.with_optimizer(optimizer)
    return out


def lag_sweep(
    object_name: str, config: LiftBenchConfig, log=print, lifts: ObjectLifts | None = None
) -> list[dict[str, float]]:
    """The paper's latency vs the KDE's bandwidth: ``kde`` with its chosen bandwidths scaled by
    each of ``config.lag_scales``, on the first ``config.lag_splits`` splits; per scale the
    median lag (s), eq. (10) error and final position error (mm). ``lifts``: the object's lifts
    and cleaned tracks if collected already (:func:`collect_object`)."""
    if lifts is None:
        episodes = collect_lifts(object_name, config.episodes, config.seed, physics="hidden")
        cache = _CLEAN_CACHE.setdefault(_clean_key(object_name, config), {})
    else:
        episodes, cache = lifts.episodes, lifts.cleaned
    probe = LinkPenetrationProbe(object_name)
    rows = {scale: [] for scale in config.lag_scales}
    for index in config.split_indices[: config.lag_splits]:
        test = episodes[index]
        train = [e for i, e in enumerate(episodes) if i != index]
        trajs = [e.trajectory for e in train]
        checker, links = _checker_and_links(test, config)
        labels = [_cleaned(e, config, cache) for e in train]
        base = KDEPredictor(object_name, config.kde, checker=checker, links=links).fit(
            trajs, cleaned=labels
        )
        for scale in config.lag_scales:
            fixed = _fixed(base)
            scaled = dataclasses.replace(fixed, bandwidth_scale=fixed.bandwidth_scale * scale)
            kde = KDEPredictor(object_name, scaled, checker=checker, links=links).fit(
                trajs, cleaned=labels
            )
            traj = test.trajectory
            pred = kde.rollout(traj.tracked_object_pose[:2], traj.finger_pose)
            rows[scale].append(_score(test, pred, probe))
        log(f"{object_name} lag sweep split {index}: " + ", ".join(
            f"x{s:g} {rows[s][-1]['lag_s']:+.2f} s" for s in config.lag_scales))  # fmt: skip
    return [
        {
            "scale": float(scale),
            "lag_s": float(np.median([r["lag_s"] for r in rs])),
            "mean_err": float(np.median([r["mean_err"] for r in rs])),
            "final_pos_mm": float(np.median([r["final_pos_mm"] for r in rs])),
            "splits": len(rs),
        }
        for scale, rs in rows.items()
        if rs
    ]
