"""The paper's push experiment (sec. V) with trivial and oracle references, in two worlds.

One *job* is one object in one world with one draw of hidden physics: record ``train + test``
random pushes of an object whose mass, friction and centre of mass are hidden from every
predictor (drawn from the env's randomisation ranges), predict each test push open loop from its
first two frames and the recorded finger trajectory, and score the predictions against the
tracked (the paper's reference) and the true trajectory.

Conditions (each with its own optimiser and random generator):

============================  =================================================================
``constant``                  the object never moves (trivial reference)
``constant_velocity``         it keeps the change of the two start frames (trivial reference)
``kde``                       our KDE (:class:`KDEConfig` defaults) on the raw tracks
``kde_opt``                   + kinematic optimisation after every predicted step
``kde_clean``                 our KDE trained on tracks cleaned by the kinematic optimiser (with
                              kde's window and bandwidths: only the treatment differs)
``kde_clean_opt``             both (the paper's full method, with our KDE)
``kde_clean_opt_exp``         kde_clean_opt with the paper's ``exp(-d / 2r)`` penetration term
                              (cleaning and prediction; bandwidths of ``kde_clean``)
``kde_paper``                 the paper-faithful KDE (:meth:`KDEConfig.paper`, kopt-gym 0.1)
``kde_paper_clean_opt``       the paper-faithful KDE and kopt-gym 0.1's optimiser, both uses
``kde_oracle``                our KDE trained and started on the true poses (the ceiling; kde's
                              window and bandwidths)
``physics_default``           MuJoCo with the object's nominal parameters
``physics_tuned``             MuJoCo with mass, friction and centre of mass fitted to training
============================  =================================================================

The optimiser's rotation weight ``c_quaternion`` is chosen on the training pushes only, by the
open-loop error of ``kde_opt`` on held-out training pushes (see :func:`choose_optimizer`).
Penetrations are measured exactly with MuJoCo's geom distances on the world's real shape
(:class:`kopt_gym.envs.push.contact.PenetrationProbe`), never on the optimiser's points. On the
frames the optimiser changed, the error against the truth before and after the change is
recorded (``corrections``), for predictions and for the cleaned training tracks.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from kopt_gym import metrics, stats
from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.envs.push.collection import collect_pushes, push_dataset_path
from kopt_gym.envs.push.contact import PenetrationProbe
from kopt_gym.envs.push.env import PUSH_OBJECTS, make_push_checker
from kopt_gym.errors import DatasetError, InvalidArgumentError
from kopt_gym.io import to_jsonable
from kopt_gym.tracker import PRESETS
from predictors.base import MotionPredictor
from predictors.kde import KDEConfig, KDEPredictor
from predictors.kinematic import KinematicConfig, KinematicOptimizer
from predictors.physics import PhysicsPredictor
from predictors.reference import ConstantPredictor, ConstantVelocityPredictor

__all__ = [
    "CONDITIONS",
    "OPTIMISED",
    "BenchConfig",
    "hidden_physics",
    "choose_optimizer",
    "run_job",
    "compare",
]

CONDITIONS = (
    "constant",
    "constant_velocity",
    "kde",
    "kde_opt",
    "kde_clean",
    "kde_clean_opt",
    "kde_clean_opt_exp",
    "kde_paper",
    "kde_paper_clean_opt",
    "kde_oracle",
    "physics_default",
    "physics_tuned",
)
OPTIMISED = ("kde_opt", "kde_clean_opt", "kde_clean_opt_exp", "kde_paper_clean_opt")


def _ablation_configs() -> dict[str, KDEConfig]:
    """The KDE from the paper's settings to ours, one change at a time (``--ablation``); every
    step on the raw tracks, without the optimiser, the same selection budget throughout."""
    ours = KDEConfig()
    step = KDEConfig.paper(selection_horizon=ours.selection_horizon,
                           selection_segments=ours.selection_segments,
                           selection_pushes=ours.selection_pushes)  # fmt: skip
    out = {"abl_paper": step}
    changes = (
        ("abl_gravity", {"orientation": "gravity"}),
        ("abl_heading", {"frame": "heading", "change": "rotvec"}),
        ("abl_window", {"velocity_window": 4, "velocity_windows": ours.velocity_windows}),
        ("abl_labels", {"labels": "cleaned"}),
        ("abl_blocks", {"bandwidth": "blocks"}),
        ("abl_mean_shift", {"argmax": "mean_shift"}),
    )
    for name, change in changes:
        step = dataclasses.replace(step, **change)
        out[name] = step
    return out


ABLATION = _ablation_configs()
"""``abl_*`` conditions: each adds one change to the previous (the last is :class:`KDEConfig`)."""
LEARNED = tuple(c for c in CONDITIONS if c.startswith("kde") and c != "kde_oracle")
DT = 1 / 30


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Sizes and settings of one job (see the module docstring)."""

    train: int = 50  # training pushes per object (paper: 50)
    test: int = 10  # test pushes per object (paper: 10)
    seed: int = 0
    draw: int = 0  # which draw of hidden physics (the powered protocol uses several)
    world: str = "matched"
    tracker: str = "default"
    kde: KDEConfig = KDEConfig()
    kde_paper: KDEConfig = KDEConfig.paper()
    optimizer_grid: tuple[float, ...] = (25.0, 100.0, 400.0)  # c_quaternion candidates
    physics_tune_pushes: int = 10
    physics_tune_evals: int = 60
    conditions: tuple[str, ...] = CONDITIONS

    def __post_init__(self) -> None:
        unknown = set(self.conditions) - set(CONDITIONS) - set(ABLATION)
        if unknown:
            raise InvalidArgumentError(
                f"unknown conditions {sorted(unknown)}; valid conditions: "
                f"{', '.join((*CONDITIONS, *ABLATION))}"
            )
        if self.tracker not in PRESETS:
            raise InvalidArgumentError(
                f"unknown tracker preset {self.tracker!r}; valid presets: {', '.join(PRESETS)}"
            )


def hidden_physics(object_name: str, seed: int, draw: int = 0) -> dict[str, Any]:
    """The object's "real" parameters, unknown to the predictors: one draw from the env's
    randomisation ranges (mass x U(0.6, 1.4), friction U(0.25, 0.8), COM offset U(+-1 cm)).
    ``draw=0`` is the paper protocol's draw; the powered protocol adds draws 1, 2, ..."""
    import gymnasium as gym

    key = [seed, list(PUSH_OBJECTS).index(object_name), 7] + ([draw] if draw else [])
    rng = np.random.default_rng(key)
    env = gym.make("kopt_gym/Push-v0", object=object_name)
    base = env.unwrapped
    physics = {
        "mass": float(base.default_physics["mass"] * rng.uniform(*base.mass_scale_range)),
        "friction": float(rng.uniform(*base.friction_range)),
        "com": [float(v) for v in rng.uniform(-base.com_offset_range, base.com_offset_range, 3)],
    }
    env.close()
    return physics


def _dataset(out_dir: Path, object_name: str, config: BenchConfig, physics: dict) -> list:
    """The job's pushes, collected once and reused (datasets are written atomically)."""
    tag = f"{config.world}_{config.tracker}_d{config.draw}"
    path = push_dataset_path(out_dir / tag, object_name)
    episodes = config.train + config.test
    env_kwargs = {"physics": physics, "world": config.world, "tracker_noise": config.tracker}
    seed = config.seed * 1000 + config.draw
    if path.exists():
        try:
            with TrajectoryDataset.open(path) as dataset:
                meta = dataset.metadata
                same = (
                    len(dataset) == episodes
                    and meta.extra.get("seed") == seed
                    and meta.env_kwargs == to_jsonable(env_kwargs)
                )
                if same:
                    return list(dataset)
        except DatasetError:
            pass  # re-collect below
    collect_pushes(path, object_name, episodes=episodes, seed=seed, env_kwargs=env_kwargs,
                   workers=1, progress=False)  # fmt: skip
    with TrajectoryDataset.open(path) as dataset:
        return list(dataset)


def _start(push: Trajectory, condition: str) -> np.ndarray:
    """The two start frames a condition is given: tracked, or true for the oracle."""
    poses = push.object_pose if condition == "kde_oracle" else push.tracked_object_pose
    return poses[:2]


def _rollouts(predictor: MotionPredictor, pushes: list[Trajectory], condition: str):
    """Predictions ``[(T, 7)]``, the optimiser's corrections per push, and the compute (CPU
    seconds of this process, so other load on the machine does not count) and wall-clock seconds
    per simulated second."""
    predictions, corrections = [], []
    cpu, wall = time.process_time(), time.perf_counter()
    for push in pushes:
        predictions.append(predictor.rollout(_start(push, condition), push.finger_pose))
        corrections.append(list(getattr(predictor, "corrections", [])))
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    simulated = sum((len(p) - 2) * DT for p in pushes)
    return predictions, corrections, (cpu / simulated, wall / simulated)


def correction_effect(corrections: list[list], truths: list[np.ndarray]) -> dict[str, Any]:
    """Error against the truth on the frames the optimiser changed, before and after.

    Args:
        corrections: per push, ``(frame, pose before, pose after)`` of every changed frame.
        truths: per push, ``(T, 7)`` true poses.
    """
    rows = []
    for changed, truth in zip(corrections, truths, strict=True):
        for frame, before, after in changed:
            true = truth[frame]
            rows.append([
                metrics.pose_l1_per_step(true, before), metrics.pose_l1_per_step(true, after),
                metrics.position_error_mm(true, before), metrics.position_error_mm(true, after),
                metrics.rotation_error_deg(true, before), metrics.rotation_error_deg(true, after),
            ])  # fmt: skip
    if not rows:
        return {"frames": 0}
    r = np.asarray(rows, dtype=float)
    return {
        "frames": int(len(r)),
        "l1_before_median": float(np.median(r[:, 0])),
        "l1_after_median": float(np.median(r[:, 1])),
        "l1_share_improved": float(np.mean(r[:, 1] < r[:, 0])),
        "pos_mm_change_median": float(np.median(r[:, 3] - r[:, 2])),
        "rot_deg_change_median": float(np.median(r[:, 5] - r[:, 4])),
        "rot_deg_change_mean": float(np.mean(r[:, 5] - r[:, 4])),
    }


def _cleaning_effect(raw: list[Trajectory], cleaned: list[np.ndarray]) -> dict[str, Any]:
    corrections = []
    for push, track in zip(raw, cleaned, strict=True):
        changed = np.flatnonzero(np.any(track != push.tracked_object_pose, axis=1))
        corrections.append([(t, push.tracked_object_pose[t], track[t]) for t in changed])
    return correction_effect(corrections, [p.object_pose for p in raw])


def _fixed(kde: KDEPredictor, **changes: Any) -> KDEConfig:
    """``kde``'s configuration with its chosen window and bandwidths fixed (no selection)."""
    return dataclasses.replace(
        kde.config, bandwidth="fixed", bandwidth_scale=kde.scales["global"],
        block_scales=tuple((b, v) for b, v in kde.scales.items() if b != "global"),
        velocity_window=kde.features.window, velocity_windows=None, **changes,
    )  # fmt: skip


def choose_optimizer(kde: KDEPredictor, train: list[Trajectory], config: BenchConfig,
                     checker_seed: int) -> tuple[KinematicConfig, dict[str, float]]:  # fmt: skip
    """``c_quaternion`` from ``config.optimizer_grid`` by the training pushes alone.

    Per fold of ``kde``'s bandwidth selection, a copy of ``kde`` (its chosen window and
    bandwidths, no new selection) is fitted on the fold's training pushes; the held-out pushes
    are rolled out with each candidate optimiser over the same segments as the selection, and
    the lowest mean eq. (10) error against their tracked poses wins.
    """
    cfg = kde.config
    folds = kde.validation_folds(train)
    validations = [KDEPredictor(kde.object_name, _fixed(kde)).fit([train[i] for i in fit])
                   for fit, _ in folds]  # fmt: skip
    errors: dict[str, float] = {}
    for c_quaternion in config.optimizer_grid:
        opt_config = KinematicConfig(c_quaternion=c_quaternion)
        per_segment = []
        for validation, (_, segments) in zip(validations, folds, strict=True):
            optimizer = KinematicOptimizer(make_push_checker(kde.object_name, seed=checker_seed),
                                           opt_config, rng=cfg.seed)  # fmt: skip
            per_segment += validation.with_optimizer(optimizer).segment_error(segments)
        errors[str(c_quaternion)] = float(np.mean(per_segment))
    best = min(config.optimizer_grid, key=lambda c: errors[str(c)])
    return KinematicConfig(c_quaternion=best), errors


def _summary(push_scores: dict[str, np.ndarray], pen, seconds: tuple) -> dict[str, Any]:
    summary: dict[str, Any] = {}
    for key in ("err_track", "err_true", "pos_mm", "rot_deg", "adds_mm"):
        values = push_scores[key]
        summary[key] = float(np.mean(values))
        median, low, high = stats.median_ci(values)
        summary[f"{key}_median"] = median
        summary[f"{key}_ci"] = [low, high]
        if key in ("err_track", "err_true"):
            summary[f"{key}_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    finger = np.concatenate([p.finger_object_mm for p in pen])
    table = np.concatenate([p.object_table_mm for p in pen])
    either = np.maximum(finger, table)
    summary.update(
        penetration_mm=float(np.median(either)),
        penetration_finger_mm=float(np.median(finger)),
        penetration_table_mm=float(np.median(table)),
        penetration_p90_mm=float(np.percentile(either, 90)),
        penetration_max_finger_mm=float(finger.max()),
        penetrating_share=float(np.mean(either > 1.0)),
        seconds_per_sim_second=float(seconds[0]),
        wall_seconds_per_sim_second=float(seconds[1]),
        per_push={
            k: push_scores[k].tolist() for k in ("err_track", "err_true", "pos_mm", "rot_deg")
        },  # fmt: skip
    )
    return summary


def _fit_predictors(object_name: str, config: BenchConfig, train: list[Trajectory],
                    log: Callable[[str], None]) -> tuple[dict, dict]:  # fmt: skip
    """Every wanted condition's predictor, fitted; and what the fitting chose and cost."""
    wanted = set(config.conditions)
    seed = config.seed
    info: dict[str, Any] = {"timings_s": {}}
    timings = info["timings_s"]
    out: dict[str, MotionPredictor] = {}

    def optimizer(kinematic: KinematicConfig) -> KinematicOptimizer:
        return KinematicOptimizer(make_push_checker(object_name, seed=seed), kinematic,
                                  rng=seed)  # fmt: skip

    def clean(kinematic: KinematicConfig) -> list[np.ndarray]:
        cleaner = optimizer(kinematic)
        return [cleaner.clean_track(p.tracked_object_pose, p.finger_pose[:, 4:]) for p in train]

    def replaced(tracks: list[np.ndarray]) -> list[Trajectory]:
        return [dataclasses.replace(p, tracked_object_pose=c) for p, c in
                zip(train, tracks, strict=True)]  # fmt: skip

    tic = time.perf_counter()
    if "constant" in wanted:
        out["constant"] = ConstantPredictor().fit(train)
    if "constant_velocity" in wanted:
        out["constant_velocity"] = ConstantVelocityPredictor().fit(train)
    # Cleaned tracks with today's optimiser defaults label our KDE's training frames.
    need_ours = wanted & {"kde", "kde_opt", "kde_clean", "kde_clean_opt", "kde_clean_opt_exp"}
    need_labels = need_ours or wanted & {"kde_paper_clean_opt", "abl_labels", "abl_blocks",
                                         "abl_mean_shift"}  # fmt: skip
    labels = clean(KinematicConfig()) if need_labels else None
    timings["clean_default_s"] = time.perf_counter() - tic
    chosen = KinematicConfig()
    if need_ours:
        tic = time.perf_counter()
        kde = KDEPredictor(object_name, config.kde).fit(train, cleaned=labels)
        timings["fit_kde_s"] = time.perf_counter() - tic
        info["kde_selection"] = {k: v for k, v in kde.selection.items() if k != "tried"}
        info["kde_label_agreement"] = kde.label_agreement
        out["kde"] = kde
        tic = time.perf_counter()
        chosen, errors = choose_optimizer(kde, train, config, seed)
        timings["choose_optimizer_s"] = time.perf_counter() - tic
        info["optimizer_choice"] = {"c_quaternion": chosen.c_quaternion, "rollout_l1": errors}
        log(f"{object_name}: window {kde.features.window}, scales {kde.scales}, "
            f"c_quaternion {chosen.c_quaternion} ({errors})")  # fmt: skip
        out["kde_opt"] = kde.with_optimizer(optimizer(chosen))
    if wanted & {"kde_clean", "kde_clean_opt", "kde_clean_opt_exp"}:
        tic = time.perf_counter()
        cleaned = labels if chosen == KinematicConfig() else clean(chosen)
        timings["clean_chosen_s"] = time.perf_counter() - tic
        info["cleaning_effect"] = _cleaning_effect(train, cleaned)
        # The same window and bandwidths as kde: the conditions differ only in the treatment
        # (cleaned training data), as in the paper's four-condition design.
        tic = time.perf_counter()
        clean_config = _fixed(kde) if "kde" in out else config.kde
        kde_clean = KDEPredictor(object_name, clean_config).fit(replaced(cleaned), cleaned=cleaned)
        timings["fit_kde_clean_s"] = time.perf_counter() - tic
        out["kde_clean"] = kde_clean
        out["kde_clean_opt"] = kde_clean.with_optimizer(optimizer(chosen))
        if "kde_clean_opt_exp" in wanted:
            tic = time.perf_counter()
            exp_config = dataclasses.replace(chosen, penetration="paper")
            cleaned_exp = clean(exp_config)
            info["cleaning_effect_exp"] = _cleaning_effect(train, cleaned_exp)
            kde_exp = KDEPredictor(object_name, _fixed(kde_clean)).fit(replaced(cleaned_exp),
                                                           cleaned=cleaned_exp)  # fmt: skip
            out["kde_clean_opt_exp"] = kde_exp.with_optimizer(optimizer(exp_config))
            timings["fit_kde_clean_exp_s"] = time.perf_counter() - tic
    if wanted & {"kde_paper", "kde_paper_clean_opt"}:
        tic = time.perf_counter()
        out["kde_paper"] = KDEPredictor(object_name, config.kde_paper).fit(train)
        timings["fit_kde_paper_s"] = time.perf_counter() - tic
        info["kde_paper_selection"] = {k: v for k, v in out["kde_paper"].selection.items()
                                       if k != "tried"}  # fmt: skip
    if "kde_paper_clean_opt" in wanted:
        tic = time.perf_counter()
        paper_clean = KDEPredictor(object_name, _fixed(out["kde_paper"])).fit(replaced(labels))
        out["kde_paper_clean_opt"] = paper_clean.with_optimizer(optimizer(KinematicConfig()))
        timings["fit_kde_paper_clean_s"] = time.perf_counter() - tic
    for name, kde_config in ABLATION.items():
        if name in wanted:
            tic = time.perf_counter()
            out[name] = KDEPredictor(object_name, kde_config).fit(train, cleaned=labels)
            timings[f"fit_{name}_s"] = time.perf_counter() - tic
            info.setdefault("ablation_selection", {})[name] = {
                k: v for k, v in out[name].selection.items() if k != "tried"
            }
    if "kde_oracle" in wanted:
        # The oracle keeps kde's window and bandwidths when kde ran (it differs in the data).
        tic = time.perf_counter()
        oracle_config = (_fixed(out["kde"], pose_source="true") if "kde" in out else
                         dataclasses.replace(config.kde, pose_source="true"))  # fmt: skip
        out["kde_oracle"] = KDEPredictor(object_name, oracle_config).fit(train)
        timings["fit_kde_oracle_s"] = time.perf_counter() - tic
    if "physics_default" in wanted:
        out["physics_default"] = PhysicsPredictor(object_name).fit(train)
    if "physics_tuned" in wanted:
        tic = time.perf_counter()
        out["physics_tuned"] = PhysicsPredictor(
            object_name, tune=True, tune_pushes=config.physics_tune_pushes,
            tune_max_evals=config.physics_tune_evals, seed=seed,
        ).fit(train)  # fmt: skip
        timings["tune_physics_s"] = time.perf_counter() - tic
        info["physics_tuned_params"] = to_jsonable(out["physics_tuned"].physics)
    return out, info


def compare(per_push: dict[str, dict[str, np.ndarray]], a: str, b: str,
            reference: str = "err_true") -> dict[str, float]:  # fmt: skip
    """``a`` vs ``b`` on the same test pushes: the paper's unpaired t-test and paired tests."""
    x, y = per_push[a][reference], per_push[b][reference]
    return {"unpaired_t_p": stats.unpaired_t(x, y), **stats.paired_tests(x, y)}


COMPARISONS = (
    ("kde", "kde_clean_opt"),
    ("kde", "kde_opt"),
    ("kde", "kde_clean"),
    ("kde_paper", "kde_paper_clean_opt"),
    ("kde_clean_opt", "kde_clean_opt_exp"),
    ("kde_paper", "kde"),
    ("abl_paper", "abl_mean_shift"),
)


def run_job(object_name: str, config: BenchConfig, out_dir: Path,
            log: Callable[[str], None] = print) -> dict[str, Any]:  # fmt: skip
    """The whole experiment for one object, world and hidden-physics draw (JSON-ready)."""
    out_dir = Path(out_dir)
    tic = time.perf_counter()
    physics = hidden_physics(object_name, config.seed, config.draw)
    pushes = _dataset(out_dir, object_name, config, physics)
    train, test = pushes[: config.train], pushes[config.train :]
    collect_s = time.perf_counter() - tic
    log(f"{object_name} [{config.world}, draw {config.draw}]: {len(train)} training and "
        f"{len(test)} test pushes (hidden physics {physics})")  # fmt: skip
    predictors, info = _fit_predictors(object_name, config, train, log)
    info["timings_s"]["collect_s"] = collect_s

    points = make_push_checker(object_name, seed=config.seed).surface.points
    probe = PenetrationProbe(object_name, config.world)
    results: dict[str, Any] = {"conditions": {}}
    per_push: dict[str, dict[str, np.ndarray]] = {}
    snapshots: dict[str, list] = {}
    curves: dict[str, list] = {}
    for condition in config.conditions:
        predictions, corrections, cost = _rollouts(predictors[condition], test, condition)
        scores = {k: [] for k in ("err_track", "err_true", "pos_mm", "rot_deg", "adds_mm")}
        pen = []
        for push, pred in zip(test, predictions, strict=True):
            scores["err_track"].append(metrics.pose_l1_error(push.tracked_object_pose, pred))
            scores["err_true"].append(metrics.pose_l1_error(push.object_pose, pred))
            scores["pos_mm"].append(metrics.position_error_mm(push.object_pose, pred).mean())
            scores["rot_deg"].append(metrics.rotation_error_deg(push.object_pose, pred).mean())
            scores["adds_mm"].append(metrics.adds_mm(push.object_pose, pred, points).mean())
            pen.append(probe.measure(pred, push.finger_pose[:, 4:]))
        arrays = {k: np.asarray(v, dtype=float) for k, v in scores.items()}
        per_push[condition] = arrays
        summary = _summary(arrays, pen, cost)
        if condition in OPTIMISED:
            summary["corrections"] = correction_effect(corrections,
                                                       [p.object_pose for p in test])  # fmt: skip
        results["conditions"][condition] = summary
        snapshots[condition] = predictions[0].tolist()
        # median over test pushes of the eq. (10) per-step error vs the truth (error vs horizon)
        curves[condition] = _median_curve(
            [
                metrics.pose_l1_per_step(p.object_pose, pred)
                for p, pred in zip(test, predictions, strict=True)
            ]
        )
        log(f"{object_name} [{config.world}]: {condition} err_true mean "
            f"{summary['err_true']:.3f} median {summary['err_true_median']:.3f} "
            f"({cost[0]:.3f} CPU s per simulated s)")  # fmt: skip

    results["comparisons"] = {
        f"{a}_vs_{b}": {ref: compare(per_push, a, b, ref) for ref in ("err_track", "err_true")}
        for a, b in COMPARISONS
        if a in per_push and b in per_push
    }
    if "kde_vs_kde_clean_opt" in results["comparisons"]:
        paper_test = results["comparisons"]["kde_vs_kde_clean_opt"]
        results["p_value_opt"] = paper_test["err_track"]["unpaired_t_p"]
        results["p_value_opt_true"] = paper_test["err_true"]["unpaired_t_p"]
    results["hidden_physics"] = physics
    results.update(info)
    results["true_penetration"] = _summary_truth(probe, test)
    results["curves"] = curves
    results["snapshot"] = {
        "seed": test[0].seed,
        "tracked": test[0].tracked_object_pose.tolist(),
        "true": test[0].object_pose.tolist(),
        "finger": test[0].finger_pose.tolist(),
        "predicted": snapshots,
        "points": points.tolist(),
    }
    return results


def _median_curve(curves: list[np.ndarray]) -> list[float]:
    """Per-step median over curves of different lengths (pushes that ended early)."""
    out = np.full((len(curves), max(len(c) for c in curves)), np.nan)
    for row, curve in zip(out, curves, strict=True):
        row[: len(curve)] = curve
    return np.nanmedian(out, axis=0).tolist()


def _summary_truth(probe: PenetrationProbe, pushes: list[Trajectory]) -> dict[str, float]:
    """The exact penetrations of the true test trajectories (soft contacts let a pressed finger
    sink into the object by a few mm): the floor an optimised prediction is compared to."""
    pen = [probe.measure(p.object_pose, p.finger_pose[:, 4:]) for p in pushes]
    either = np.concatenate([p.either_mm for p in pen])
    return {"median_mm": float(np.median(either)), "p90_mm": float(np.percentile(either, 90)),
            "share_above_1mm": float(np.mean(either > 1.0))}  # fmt: skip
