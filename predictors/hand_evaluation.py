"""Evaluation of in-hand pose estimators on held-out episodes (for ``scripts/bench_track.py``).

* :func:`held_out_episodes`: up to ``limit`` held-out episodes of at most ``steps`` steps,
  **whatever their length**: an episode whose object fell off the palm after ``T_i < steps``
  steps is kept and counts at every horizon up to its drop (arrays are NaN-padded beyond it).
* :func:`track_episodes`: open-loop tracking from the true first pose (each estimate fed back,
  never the true pose) and teacher-forced one-step estimates, batched over episodes.
* :func:`horizon_errors`: per horizon, the median, IQR and a bootstrap 95 % interval of the
  median over the episodes still running, of position (mm), full rotation (deg), symmetry-aware
  rotation (deg: the symmetry-axis angle for the egg and pen, the full rotation for the block)
  and ADD-S (mm); a diverged estimate counts as an infinite error.
* :func:`latency`: time per estimate at batch 1 on the calling thread (repeats, median and
  spread), :func:`batched_cost` per hand at larger batches, :func:`env_step_ms` the env's own
  step in the same run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from kopt_gym import metrics
from kopt_gym.envs.shadow_hand.pairs import N_TOUCH, PairDataset
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.stats import median_ci, paired_tests
from predictors.pose_estimator import HandReading, InHandEstimator

__all__ = [
    "Episodes",
    "HORIZONS",
    "held_out_episodes",
    "track_episodes",
    "horizon_errors",
    "error_curve",
    "paired_test",
    "latency",
    "batched_cost",
    "env_step_ms",
]

HORIZONS = (1, 10, 50, 100)
METRICS = ("pos_mm", "rot_deg", "rot_sym_deg", "adds_mm")


@dataclass
class Episodes:
    """Held-out episodes, NaN-padded to ``steps + 1`` frames.

    Attributes:
        hands: readings with arrays ``(E, steps + 1, ...)`` (joints, velocities, targets).
        poses: ``(E, steps + 1, 7)`` true object world poses.
        lengths: ``(E,)`` steps of each episode (``< steps`` when the object was dropped).
    """

    hands: HandReading
    poses: np.ndarray
    lengths: np.ndarray

    def __len__(self) -> int:
        return len(self.lengths)

    @property
    def dropped(self) -> int:
        return int((self.lengths < self.poses.shape[1] - 1).sum())


def held_out_episodes(
    dataset: PairDataset, rows: np.ndarray, steps: int = 100, limit: int = 200
) -> Episodes:
    """The first ``limit`` episodes among ``rows`` (their whole episodes), up to ``steps``
    steps each, dropped ones included (NaN beyond their end)."""
    ids = dataset.episode_ids[np.asarray(rows, dtype=np.int64)]
    chosen = np.unique(ids)[:limit]
    if len(chosen) == 0:
        raise InvalidArgumentError("no held-out episodes: hold out a fraction of the episodes")
    sel = np.flatnonzero(np.isin(dataset.episode_ids, chosen))
    data = dataset.read(sel)
    fields = {"joints": 24, "velocities": 24}
    e, width = len(chosen), steps + 1
    arrays = {k: np.full((e, width, w), np.nan) for k, w in fields.items()}
    arrays["targets"] = np.full((e, width, 20), np.nan)
    touch = dataset.has_touch
    if touch:
        arrays["touch"] = np.full((e, width, N_TOUCH), np.nan)
    poses = np.full((e, width, 7), np.nan)
    lengths = np.zeros(e, dtype=np.int64)
    extras = dataset.has_extras
    order = np.searchsorted(chosen, data["episode"])
    for i in range(e):
        rows_i = np.flatnonzero(order == i)
        rows_i = rows_i[np.argsort(data["step"][rows_i])][:steps]
        n = len(rows_i)
        lengths[i] = n
        arrays["joints"][i, 0] = data["joints_prev"][rows_i[0]]
        arrays["joints"][i, 1 : n + 1] = data["joints"][rows_i]
        poses[i, 0] = data["object_prev"][rows_i[0]]
        poses[i, 1 : n + 1] = data["object"][rows_i]
        if extras:
            arrays["velocities"][i, 0] = data["velocities_prev"][rows_i[0]]
            arrays["velocities"][i, 1 : n + 1] = data["velocities"][rows_i]
            arrays["targets"][i, 1 : n + 1] = data["targets"][rows_i]
            arrays["targets"][i, 0] = data["targets"][rows_i[0]]  # unused (no step into 0)
        if touch:  # frame 0's reading is not stored: its first pair's (unused, as the target)
            arrays["touch"][i, 1 : n + 1] = data["touch"][rows_i]
            arrays["touch"][i, 0] = data["touch"][rows_i[0]]
    hands = HandReading(arrays["joints"], arrays["velocities"] if extras else None,
                        arrays["targets"] if extras else None,
                        arrays["touch"] if touch else None)  # fmt: skip
    return Episodes(hands, poses, lengths)


def _alive(episodes: Episodes) -> np.ndarray:
    """``(E, T+1)``: whether each episode still runs at each frame."""
    return np.arange(episodes.poses.shape[1])[None] <= episodes.lengths[:, None]


def track_episodes(estimator: InHandEstimator, episodes: Episodes) -> tuple[np.ndarray, ...]:
    """Open-loop and teacher-forced estimates ``(E, T+1, 7)`` (NaN after an episode's end)."""
    with np.errstate(invalid="ignore", over="ignore"):
        open_loop = estimator.track(episodes.poses[:, 0], episodes.hands)
        forced = np.full_like(episodes.poses, np.nan)
        forced[:, 0] = episodes.poses[:, 0]
        for t in range(1, episodes.poses.shape[1]):
            forced[:, t] = estimator.predict_batch(
                episodes.hands.take((slice(None), t - 1)), episodes.hands.take((slice(None), t)),
                episodes.poses[:, t - 1],
            )  # fmt: skip
    alive = _alive(episodes)
    open_loop[~alive] = np.nan
    forced[~alive] = np.nan
    return open_loop, forced


def _frame_errors(truth: np.ndarray, pred: np.ndarray, points, axis) -> dict[str, np.ndarray]:
    """Per-frame errors ``(F,)`` of finite predictions."""
    return {
        "pos_mm": metrics.position_error_mm(truth, pred),
        "rot_deg": metrics.rotation_error_deg(truth, pred),
        "rot_sym_deg": metrics.symmetric_rotation_error_deg(truth, pred, axis),
        "adds_mm": metrics.adds_mm(truth, pred, points),
    }


def _ci(values: np.ndarray, seed: int) -> list[float]:
    """Bootstrap 95 % interval of the median (:func:`kopt_gym.stats.median_ci`; a diverged,
    infinite error counts above every finite one), NaN for fewer than two episodes."""
    if len(values) < 2:
        return [float("nan"), float("nan")]
    with np.errstate(invalid="ignore"):  # inf - inf inside the bootstrap's spread estimate
        _, low, high = median_ci(values, n_resamples=1000, seed=seed)
    return [low, high]


def horizon_errors(
    episodes: Episodes,
    pred: np.ndarray,
    points: np.ndarray,
    axis=None,
    horizons=HORIZONS,
    seed: int = 0,
) -> dict[str, dict]:
    """``{metric: {str(t): {median, iqr, ci, n, diverged, values}}}`` over the episodes still
    running at ``t`` (a non-finite estimate of a running episode counts as infinite)."""
    alive = _alive(episodes)
    out: dict[str, dict] = {m: {} for m in METRICS}
    for t in horizons:
        run = alive[:, t]
        ok = run & np.isfinite(pred[:, t]).all(axis=1)
        values = {m: np.full(int(run.sum()), np.inf) for m in METRICS}
        if ok.any():
            errs = _frame_errors(episodes.poses[ok, t], pred[ok, t], points, axis)
            keep = ok[run]
            for m in METRICS:
                values[m][keep] = errs[m]
        for m, v in values.items():
            q25, q50, q75 = (np.percentile(v, [25, 50, 75], method="nearest") if len(v)
                             else (np.nan,) * 3)  # fmt: skip
            out[m][str(t)] = {"median": float(q50), "iqr": [float(q25), float(q75)],
                              "ci": _ci(v, seed), "n": int(run.sum()),
                              "diverged": int((run & ~ok).sum()),
                              "values": [float(x) for x in v]}  # fmt: skip
    return out


def error_curve(episodes: Episodes, pred: np.ndarray, metric: str = "pos_mm") -> list[float]:
    """Median of a per-step error over the episodes running at each step (diverged: inf)."""
    alive = _alive(episodes)
    errors = np.full(pred.shape[:2], np.inf)
    ok = alive & np.isfinite(pred).all(axis=2)
    if metric != "pos_mm":
        raise InvalidArgumentError("error_curve supports metric='pos_mm'")
    errors[ok] = metrics.position_error_mm(episodes.poses[ok], pred[ok])
    errors[~alive] = np.nan
    with np.errstate(invalid="ignore"):
        return [float(np.median(col[~np.isnan(col)])) if (~np.isnan(col)).any() else
                float("nan") for col in errors.T]  # fmt: skip


def paired_test(a: list[float], b: list[float]) -> dict[str, float]:
    """Two-sided paired tests (:func:`kopt_gym.stats.paired_tests`: Wilcoxon signed-rank and
    paired t) of per-episode errors, and the median of the differences ``a - b``.

    A diverged (infinite) error ranks above every finite one (it is replaced by a value larger
    than every finite error, so the rank test sees the order and no NaN); two diverged errors
    tie. ``p`` is the Wilcoxon p-value.
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(invalid="ignore"):
        diff = np.where(np.isinf(x) & np.isinf(y), 0.0, x - y)
    if len(diff) == 0:
        return {"p": float("nan"), "median_diff": float("nan")}
    both = np.concatenate([x, y])
    finite = both[np.isfinite(both)]
    big = 2.0 * (np.abs(finite).max() if len(finite) else 1.0) + 1.0
    tests = paired_tests(np.where(np.isinf(y), big, y), np.where(np.isinf(x), big, x))
    return {"p": tests["wilcoxon_p"], "paired_t_p": tests["paired_t_p"],
            "median_diff": float(np.median(diff))}  # fmt: skip


def latency(
    estimator: InHandEstimator, episodes: Episodes, repeats: int = 7, calls: int = 1000
) -> dict[str, float]:
    """Time (ms) of one open-loop estimate at batch 1 (``predict(HandReading)``, including the
    pose update and normalisation), over ``repeats`` runs of ``calls`` steps along a held-out
    episode: the median of all calls, their IQR and the spread of the runs' medians."""
    i = int(np.argmax(episodes.lengths))
    n = int(episodes.lengths[i])
    reading = episodes.hands.take(i)
    steps = [reading.take(t) for t in range(n + 1)]
    estimator.reset(episodes.poses[i, 0], steps[0])
    for t in range(1, 51):  # warm-up
        estimator.predict(steps[1 + (t - 1) % n])
    times = np.empty((repeats, calls))
    for r in range(repeats):
        estimator.reset(episodes.poses[i, 0], steps[0])
        for c in range(calls):
            hand = steps[1 + c % n]
            if c % n == 0 and c:
                estimator.reset(episodes.poses[i, 0], steps[0])
            start = time.perf_counter()
            estimator.predict(hand)
            times[r, c] = time.perf_counter() - start
    ms = times * 1e3
    runs = np.median(ms, axis=1)
    q25, q50, q75 = np.percentile(ms, [25, 50, 75])
    return {"median": float(q50), "iqr": [float(q25), float(q75)],
            "run_medians": [float(x) for x in runs], "min_run": float(runs.min()),
            "max_run": float(runs.max())}  # fmt: skip


def batched_cost(
    estimator: InHandEstimator, episodes: Episodes, batches=(16, 256, 4096), steps: int = 20
) -> dict[str, float]:
    """Time per hand (ms) of one open-loop step for ``B`` hands at once, for each ``B``."""
    out = {}
    e = len(episodes)
    live = np.flatnonzero(episodes.lengths >= steps)
    if len(live) == 0:
        live = np.arange(e)
    for b in batches:
        pick = live[np.arange(b) % len(live)]
        hands = episodes.hands.take(pick)
        start_pose = episodes.poses[pick, 0]
        estimator.reset(start_pose, hands.take((slice(None), 0)))
        estimator.predict(hands.take((slice(None), 1)))  # warm-up
        estimator.reset(start_pose, hands.take((slice(None), 0)))
        begin = time.perf_counter()
        for t in range(1, steps + 1):
            estimator.predict(hands.take((slice(None), t)))
        out[str(b)] = float((time.perf_counter() - begin) / steps / b * 1e3)
    return out


def env_step_ms(env_id: str, seed: int, steps: int = 300, repeats: int = 5, **kwargs) -> dict:
    """Median time (ms) of ``env.step`` with small random actions, repeated."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    runs = []
    for _ in range(repeats):
        times = []
        for _ in range(steps):
            action = env.action_space.sample() * 0.1
            start = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            times.append(time.perf_counter() - start)
            if terminated or truncated:
                env.reset()
        runs.append(np.median(times) * 1e3)
    env.close()
    return {"median": float(np.median(runs)), "min_run": float(min(runs)),
            "max_run": float(max(runs))}  # fmt: skip
