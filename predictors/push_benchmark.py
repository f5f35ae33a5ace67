"""The paper's push experiment (sec. V): four KDE conditions and two physics baselines.

For one object: record ``train + test`` random pushes of an object whose physical parameters are
hidden from every predictor (drawn once per object from the env's randomisation ranges), then
predict each test push open loop from its first two tracked frames and the recorded finger
trajectory, and score the predictions against the tracked (the paper's reference) and the true
trajectory.

Conditions:

==================  =====================================================================
``kde``             KDE trained on the raw tracked pushes (paper: "KDE")
``kde_opt``         + kinematic optimisation after every predicted step
``kde_clean``       KDE trained on tracks cleaned by the kinematic optimiser
``kde_clean_opt``   both (the paper's full method)
``physics_default`` MuJoCo with the object's nominal parameters
``physics_tuned``   MuJoCo with mass, friction and centre of mass fitted to training pushes
==================  =====================================================================
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from kopt_gym import metrics
from kopt_gym.collection import collect_pushes, push_dataset_path
from kopt_gym.dataset import Trajectory, TrajectoryDataset
from kopt_gym.envs.push import PUSH_OBJECTS, make_push_checker
from kopt_gym.errors import DatasetError
from kopt_gym.io import to_jsonable
from predictors.base import MotionPredictor
from predictors.kde import KDEConfig, KDEPredictor
from predictors.kinematic import KinematicOptimizer
from predictors.physics import PhysicsPredictor

__all__ = ["CONDITIONS", "BenchConfig", "hidden_physics", "run_object", "t_tests"]

CONDITIONS = ("kde", "kde_opt", "kde_clean", "kde_clean_opt", "physics_default", "physics_tuned")
KDE_CONDITIONS = CONDITIONS[:4]
DT = 1 / 30


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Sizes and settings of one benchmark run."""

    train: int = 50  # training pushes per object (paper: 50)
    test: int = 10  # test pushes per object (paper: 10)
    seed: int = 0
    kde: KDEConfig = KDEConfig()
    physics_tune_pushes: int = 10
    physics_tune_evals: int = 60
    conditions: tuple[str, ...] = CONDITIONS


def hidden_physics(object_name: str, seed: int) -> dict[str, Any]:
    """The object's "real" parameters, unknown to the predictors: one draw from the env's
    randomisation ranges (mass x U(0.6, 1.4), friction U(0.25, 0.8), COM offset U(+-1 cm))."""
    import gymnasium as gym

    rng = np.random.default_rng([seed, list(PUSH_OBJECTS).index(object_name), 7])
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
    """The object's pushes, collected once and reused (datasets are written atomically)."""
    path = push_dataset_path(out_dir, object_name)
    episodes = config.train + config.test
    if path.exists():
        try:
            with TrajectoryDataset.open(path) as dataset:
                meta = dataset.metadata
                same = (
                    len(dataset) == episodes
                    and meta.extra.get("seed") == config.seed
                    and meta.env_kwargs.get("physics") == physics
                )
                if same:
                    return list(dataset)
        except DatasetError:
            pass  # re-collect below
    collect_pushes(path, object_name, episodes=episodes, seed=config.seed,
                   env_kwargs={"physics": physics}, workers=1, progress=False)  # fmt: skip
    with TrajectoryDataset.open(path) as dataset:
        return list(dataset)


def _timed_rollouts(predictor: MotionPredictor, pushes: list[Trajectory]) -> tuple[list, float]:
    start = time.perf_counter()
    predictions = [p_rollout(predictor, push) for push in pushes]
    elapsed = time.perf_counter() - start
    simulated = sum((len(p) - 2) * DT for p in pushes)
    return predictions, elapsed / simulated


def p_rollout(predictor: MotionPredictor, push: Trajectory) -> np.ndarray:
    """Open-loop prediction of a push from its first two tracked frames (T, 7)."""
    return predictor.rollout(push.tracked_object_pose[:2], push.finger_pose)


def _scores(pushes, predictions, checker, points) -> dict[str, np.ndarray]:
    """Per test push: eq. (10) vs tracked and true, mean position / rotation / ADD-S errors,
    and per-frame penetrations of the predicted poses."""
    out: dict[str, list] = {k: [] for k in ("err_track", "err_true", "pos_mm", "rot_deg",
                                             "adds_mm", "finger_mm", "table_mm")}  # fmt: skip
    for push, pred in zip(pushes, predictions, strict=True):
        out["err_track"].append(metrics.pose_l1_error(push.tracked_object_pose, pred))
        out["err_true"].append(metrics.pose_l1_error(push.object_pose, pred))
        out["pos_mm"].append(metrics.position_error_mm(push.object_pose, pred).mean())
        out["rot_deg"].append(metrics.rotation_error_deg(push.object_pose, pred).mean())
        out["adds_mm"].append(metrics.adds_mm(push.object_pose, pred, points).mean())
        pen = metrics.penetration_per_frame(checker, pred, push.finger_pose[:, 4:])
        out["finger_mm"].append(pen.finger_object_mm)
        out["table_mm"].append(pen.object_table_mm)
    scores = {k: np.asarray(v, float) for k, v in out.items() if k not in ("finger_mm", "table_mm")}
    scores["finger_mm"] = np.concatenate(out["finger_mm"])
    scores["table_mm"] = np.concatenate(out["table_mm"])
    return scores


def _summary(scores: dict[str, np.ndarray], seconds_per_sim_second: float) -> dict[str, Any]:
    either = np.maximum(scores["finger_mm"], scores["table_mm"])
    summary = {k: float(scores[k].mean()) for k in ("err_track", "err_true", "pos_mm", "rot_deg",
                                                      "adds_mm")}  # fmt: skip
    summary.update(
        {
            f"{k}_std": float(scores[k].std(ddof=1)) if len(scores[k]) > 1 else 0.0
            for k in ("err_track", "err_true")
        }
    )
    summary.update(
        penetration_mm=float(np.median(either)),
        penetration_finger_mm=float(np.median(scores["finger_mm"])),
        penetration_table_mm=float(np.median(scores["table_mm"])),
        penetration_p90_mm=float(np.percentile(either, 90)),
        penetrating_share=float(np.mean(either > 1.0)),
        seconds_per_sim_second=float(seconds_per_sim_second),
        per_push={k: scores[k].tolist() for k in ("err_track", "err_true", "pos_mm")},
    )
    return summary


def t_tests(without: np.ndarray, with_opt: np.ndarray) -> dict[str, float]:
    """Two-tailed unpaired t-test (the paper's) and a paired one, with vs without optimisation."""
    unpaired = stats.ttest_ind(without, with_opt)
    paired = stats.ttest_rel(without, with_opt)
    return {"unpaired": float(unpaired.pvalue), "paired": float(paired.pvalue)}


def run_object(
    object_name: str,
    config: BenchConfig,
    out_dir: Path,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """The whole experiment for one object; returns its JSON-ready results."""
    out_dir = Path(out_dir)
    timings: dict[str, float] = {}
    tic = time.perf_counter()
    physics = hidden_physics(object_name, config.seed)
    pushes = _dataset(out_dir, object_name, config, physics)
    train, test = pushes[: config.train], pushes[config.train :]
    timings["collect_s"] = time.perf_counter() - tic
    log(f"{object_name}: {len(train)} training and {len(test)} test pushes (hidden physics "
        f"{physics})")  # fmt: skip

    checker = make_push_checker(object_name, seed=config.seed)
    points = checker.surface.points
    optimizer = KinematicOptimizer(make_push_checker(object_name, seed=config.seed),
                                   rng=config.seed)  # fmt: skip
    predictors: dict[str, MotionPredictor] = {}
    wanted = set(config.conditions)
    if wanted & {"kde", "kde_opt"}:
        tic = time.perf_counter()
        kde = KDEPredictor(object_name, config.kde).fit(train)
        timings["fit_kde_s"] = time.perf_counter() - tic
        predictors["kde"] = kde
        predictors["kde_opt"] = kde.with_optimizer(optimizer)
    if wanted & {"kde_clean", "kde_clean_opt"}:
        tic = time.perf_counter()
        cleaned = [
            dataclasses.replace(
                push,
                tracked_object_pose=optimizer.clean_track(
                    push.tracked_object_pose, push.finger_pose[:, 4:]
                ),
            )
            for push in train
        ]
        timings["clean_tracks_s"] = time.perf_counter() - tic
        tic = time.perf_counter()
        kde_clean = KDEPredictor(object_name, config.kde).fit(cleaned)
        timings["fit_kde_clean_s"] = time.perf_counter() - tic
        predictors["kde_clean"] = kde_clean
        predictors["kde_clean_opt"] = kde_clean.with_optimizer(optimizer)
    if "physics_default" in wanted:
        predictors["physics_default"] = PhysicsPredictor(object_name).fit(train)
    if "physics_tuned" in wanted:
        tic = time.perf_counter()
        predictors["physics_tuned"] = PhysicsPredictor(
            object_name, tune=True, tune_pushes=config.physics_tune_pushes,
            tune_max_evals=config.physics_tune_evals, seed=config.seed,
        ).fit(train)  # fmt: skip
        timings["tune_physics_s"] = time.perf_counter() - tic
    log(f"{object_name}: fitted {sorted(predictors)}")

    results: dict[str, Any] = {"conditions": {}}
    per_push: dict[str, dict[str, np.ndarray]] = {}
    snapshots: dict[str, list] = {}
    for condition in config.conditions:
        predictions, cost = _timed_rollouts(predictors[condition], test)
        scores = _scores(test, predictions, checker, points)
        per_push[condition] = scores
        results["conditions"][condition] = _summary(scores, cost)
        snapshots[condition] = predictions[0].tolist()
        log(f"{object_name}: {condition} err_true {scores['err_true'].mean():.3f} "
            f"({cost:.3f} s per simulated s)")  # fmt: skip

    tests = {}
    for reference in ("err_track", "err_true"):
        pairs = {
            "kde_vs_kde_clean_opt": ("kde", "kde_clean_opt"),
            "kde_vs_kde_opt": ("kde", "kde_opt"),
            "kde_vs_kde_clean": ("kde", "kde_clean"),
        }
        tests[reference] = {
            name: t_tests(per_push[a][reference], per_push[b][reference])
            for name, (a, b) in pairs.items()
            if a in per_push and b in per_push
        }
    results["t_tests"] = tests
    if "kde_vs_kde_clean_opt" in tests["err_track"]:
        results["p_value_opt"] = tests["err_track"]["kde_vs_kde_clean_opt"]["unpaired"]
        results["p_value_opt_true"] = tests["err_true"]["kde_vs_kde_clean_opt"]["unpaired"]
    results["hidden_physics"] = physics
    results["timings_s"] = timings
    if "physics_tuned" in predictors:
        results["physics_tuned_params"] = to_jsonable(predictors["physics_tuned"].physics)
    kde_fitted = predictors.get("kde")
    if kde_fitted is not None:
        results["kde_bandwidth"] = to_jsonable(kde_fitted.selection)
    results["snapshot"] = {
        "seed": test[0].seed,
        "tracked": test[0].tracked_object_pose.tolist(),
        "true": test[0].object_pose.tolist(),
        "finger": test[0].finger_pose.tolist(),
        "predicted": snapshots,
        "points": points.tolist(),
    }
    return results
