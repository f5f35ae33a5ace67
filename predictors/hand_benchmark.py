"""The in-hand tracking benchmark behind ``scripts/bench_track.py``: data, conditions, jobs,
tables and goals.

Per object (egg, block, pen) a pair file is collected if missing (``pairs_<object>.h5``; the
local process pool or Ray). Whole episodes are held out (``split_by_episode(0.1, seed)``); the
MLPs and the baselines are fitted on the same training rows and evaluated on the same held-out
episodes (:mod:`predictors.hand_evaluation`).

Conditions (MLP runs, each resumable in its own folder; a 5k-iteration checkpoint of the
report's model is evaluated too, as in its Figs. 9-15):

* ``mlp_report``: the report's model, the faithful condition: world 7-D pose input, additive
  update, smooth L1 with sigma 0.3, one-step (teacher-forced) training;
* ``mlp_palm``: palm-frame input with the 6-D rotation, rotation-vector update, geodesic loss,
  Huber-scaled smooth L1 (``sigma="auto"``), still one-step;
* ``mlp_palm_noise``: + noise injection on the previous pose;
* ``mlp_palm_unroll``: + unrolled multi-step training (noise kept);
* ``mlp_palm_unroll_vt``: + joint velocities and actuator targets as inputs;
* the data-size curve: ``mlp_palm_unroll_vt`` on the first 0.1 M and 1 M training pairs (the
  full set is the 10 M run); block and pen: ``mlp_report`` and ``mlp_palm_unroll_vt``;
* ``frame_regressor``: the object's palm-frame pose from the current reading alone
  (:class:`predictors.frame_regressor.FrameRegressor`; no previous pose, so no drift), and
  ``mlp_fused``: ``mlp_palm_unroll_vt`` pulled towards it each step
  (:class:`predictors.fused_estimator.FusedEstimator`), fitted in the same job as the full
  ``mlp_palm_unroll_vt`` (every object): the regressor on the training rows, the gains on the
  held-out episodes that are not test episodes (up to 500; neither estimator trained on them),
  or, where every held-out episode is a test one (``--quick``), on a tenth of the training
  episodes kept out of the regressor's fit (which the MLP has seen); the regressor predicts its
  precision per reading and the fusion weighs each step by it (``uncertainty=True``,
  ``weighted``), the block's loss and estimate are blind to the cube's 24 self-rotations
  (``symmetry_group="O"``);
* ``mlp_palm_unroll_vt_touch``, ``frame_regressor_touch`` and ``mlp_fused_touch``: the same
  three reading the touch sensors' contact flags too (``extras`` with ``"touch"``,
  ``FrameRegressor(touch=True)``), in a job of their own, where the pair file holds them (the
  benchmark collects new files with ``touch_sensors=True``: the same episodes, the sensors do
  not change the dynamics). Beyond the report, which reads joint angles only: the goals are
  judged on the estimators without touch, and the touch rows are printed beside them.

Every condition trains for the same number of iterations (50k by default, half the report's
100k, to keep the run practical on two cores) on the same number of (pair, step) evaluations
per iteration (128, the report's batch; unrolled runs train one step at a time for the first
three quarters of the iterations, then on 128 / k sequences of k = 8 steps).

Baselines: constant pose, rigid grasp, linear and polynomial (degree 2-5, the same term
structure at every degree) ridge regressions on the palm encoding, on all training rows.

Jobs run one after the other in this process, on a local process pool (``workers``), or on
Ray actors (``ray``; the data folder must be visible to every node).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import multiprocessing
import time
from pathlib import Path
from typing import Any

import numpy as np

from kopt_gym.envs.shadow_hand.collection import HAND_ENV_ID
from kopt_gym.envs.shadow_hand.env import HAND_OBJECTS
from kopt_gym.errors import InvalidArgumentError
from kopt_gym.io import atomic_path, to_jsonable

__all__ = [
    "Settings",
    "DEFAULT",
    "QUICK",
    "MLP_CONDITIONS",
    "BEST",
    "FUSED",
    "TOUCH",
    "TOUCH_MLP",
    "jobs",
    "run_job",
    "run_jobs",
    "GOALS",
]

HORIZONS = (1, 10, 50, 100)
GOALS = {"pos_mm": 10.0, "rot_sym_deg": 5.7, "latency_ms": 0.2}
UNROLL = 8  # steps per training sequence of the unrolled conditions
UNROLL_SHARE = 0.25  # the last quarter of the iterations unrolled, after a one-step warm-up
NOISE = (0.007, 0.08)  # m, rad: largest RMS size of the injected previous-pose error
_PALM = dict(inputs="palm", update="rotvec", loss="geodesic", sigma="auto")
_UNROLLED = dict(_PALM, noise=NOISE, unroll=UNROLL, batch_size=128 // UNROLL)
MLP_CONDITIONS: dict[str, dict[str, Any]] = {
    "mlp_report": {},
    "mlp_palm": dict(_PALM),
    "mlp_palm_noise": dict(_PALM, noise=NOISE),
    "mlp_palm_unroll": dict(_UNROLLED),
    "mlp_palm_unroll_vt": dict(_UNROLLED, extras=("velocities", "targets")),
}
BEST = "mlp_palm_unroll_vt"  # the configuration of the data-size curve and the other objects
FUSED = ("frame_regressor", "mlp_fused")  # fitted in BEST's full-data job
TOUCH_MLP = f"{BEST}_touch"  # BEST reading touch too (where the pair file holds it)
TOUCH = ("frame_regressor_touch", "mlp_fused_touch")  # fitted in TOUCH_MLP's job
BASELINES = ("constant", "rigid_grasp", "linear", "poly2", "poly3", "poly4", "poly5")


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes of a benchmark run."""

    pairs: dict[str, int]  # pairs to collect per object
    iterations: int  # training iterations of every MLP
    early: int  # the report model's early checkpoint (5k in the report)
    episodes: int  # held-out episodes evaluated per object
    sizes: tuple[int, ...]  # training pairs of the data-size curve (besides the full set)
    scaling_pairs: int  # pairs per worker count of the 1-vs-2-worker collection measurement
    frame_iterations: int = 20_000  # the per-frame regressor's Adam steps (1024 rows each)
    latency_calls: int = 1000
    latency_repeats: int = 7
    touch_objects: tuple[str, ...] = ("egg", "block", "pen")  # the touch job's objects


DEFAULT = Settings(pairs={"egg": 10_000_000, "block": 1_000_000, "pen": 1_000_000},
                   iterations=50_000, early=5_000, episodes=200, sizes=(100_000, 1_000_000),
                   scaling_pairs=20_000)  # fmt: skip
QUICK = Settings(pairs={"egg": 20_000, "block": 8_000, "pen": 8_000}, iterations=600,
                 early=200, episodes=30, sizes=(8_000,), scaling_pairs=1_500,
                 frame_iterations=300, latency_calls=300, latency_repeats=3,
                 touch_objects=("egg",))  # fmt: skip


def size_label(pairs: int) -> str:
    """``100000 -> "0.1M"``, ``1000000 -> "1M"``."""
    return f"{pairs / 1e6:g}M"


def model_options(name: str, iterations: int) -> dict[str, Any]:
    """MLPPredictor options of a condition trained for ``iterations``."""
    if name == TOUCH_MLP:
        return dict(model_options(BEST, iterations), extras=("velocities", "targets", "touch"))
    options = dict(MLP_CONDITIONS[name])
    if options.get("unroll", 1) > 1:
        options["unroll_from"] = int(round(iterations * (1 - UNROLL_SHARE)))
    return options


def jobs(settings: Settings, data: dict[str, Path], out: Path, seed: int) -> list[dict]:
    """The benchmark's jobs (plain dicts, so they travel to worker processes and Ray); the pair
    files exist (a file with touch sensors adds the touch conditions)."""
    from kopt_gym.envs.shadow_hand.pairs import PairDataset

    out_jobs = []
    for obj, path in data.items():
        with PairDataset.open(path) as ds:
            touch = ds.has_touch and obj in settings.touch_objects
        names = list(MLP_CONDITIONS) if obj == "egg" else ["mlp_report", BEST]
        for name in names + ([TOUCH_MLP] if touch else []):
            fused = settings.frame_iterations if name in (BEST, TOUCH_MLP) else 0
            # the regressor's symmetry group and precision are in the job, so a cached run
            # without them is redone
            group = HAND_OBJECTS[obj].symmetry_group if fused else None
            evaluate = [settings.iterations]
            if name == "mlp_report":
                evaluate.insert(0, settings.early)
            job = dict(kind="mlp", object=obj, name=name, data=str(path),
                       run=str(out / obj / name), model=model_options(name, settings.iterations),
                       iterations=settings.iterations, evaluate=evaluate, train_pairs=None,
                       seed=seed, episodes=settings.episodes, fused=fused, symmetry_group=group,
                       frame_uncertainty=bool(fused),
                       fused_tuning="validation" if fused else None)  # fmt: skip
            if name == TOUCH_MLP:
                job["touch"] = True
            out_jobs.append(job)
        if obj == "egg":
            for pairs in settings.sizes:
                label = f"{BEST}_{size_label(pairs)}"
                out_jobs.append(dict(kind="mlp", object=obj, name=label, data=str(path),
                                     run=str(out / obj / label),
                                     model=model_options(BEST, settings.iterations),
                                     iterations=settings.iterations,
                                     evaluate=[settings.iterations], train_pairs=pairs,
                                     seed=seed, episodes=settings.episodes))  # fmt: skip
        out_jobs.append(dict(kind="baselines", object=obj, data=str(path),
                             run=str(out / obj / "baselines"), seed=seed,
                             episodes=settings.episodes))  # fmt: skip

    # longest first, so a pool ends together: unrolled runs cost the most, then the egg's
    # normal equations over every training row
    def cost(job: dict) -> float:
        if job["kind"] == "baselines":
            return 1.5 if job["object"] == "egg" else 0.5
        extra = (job["object"] == "egg") + bool(job.get("fused"))
        return 2.0 + extra if job["model"].get("unroll", 1) > 1 else 1.0

    return sorted(out_jobs, key=lambda j: -cost(j))


def _checkpoint(job: dict, iterations: int) -> Path:
    return Path(job["run"]) / f"ckpt_iter{iterations}.pt"


def model_files(job: dict) -> dict[str, Path]:
    """Evaluated model name -> its saved estimator."""
    if job["kind"] == "baselines":
        return {name: Path(job["run"]) / f"{name}.npz" for name in BASELINES}
    final = job["evaluate"][-1]
    files = {
        (job["name"] if it == final else f"{job['name']}@{it // 1000}k"): _checkpoint(job, it)
        for it in job["evaluate"]
    }
    if job.get("fused"):
        names = TOUCH if job.get("touch") else FUSED
        files.update({name: Path(job["run"]) / f"{name}.npz" for name in names})
    return files


def _fit_fused(job: dict, train: np.ndarray) -> None:
    """The per-frame regressor and the fused estimator on ``train`` rows (see the module), both
    reading touch in the touch job."""
    from predictors.frame_regressor import FrameRegressor
    from predictors.fused_estimator import SELECTION, FusedEstimator
    from predictors.pose_estimator import load_estimator

    files = model_files(job)
    group, uncertainty = job.get("symmetry_group"), job.get("frame_uncertainty", False)
    tune = _tuning_rows(job) if job.get("fused_tuning") == "validation" else None
    tuned_on = "carved" if tune is None else "tune_rows"
    touch = bool(job.get("touch"))
    frame_name, fused_name = TOUCH if touch else FUSED
    frame = FrameRegressor(HAND_OBJECTS[job["object"]].symmetry_axis, group,
                           iterations=job["fused"], seed=job["seed"], threads=1,
                           uncertainty=uncertainty, touch=touch)  # fmt: skip
    if files[frame_name].is_file() and files[fused_name].is_file():  # kept if made as asked
        cached = FusedEstimator.load(files[fused_name])
        made = (cached.frame.config(), cached.tuned_on, cached.selection)
        if made == (frame.config(), tuned_on, SELECTION):
            return
    base = load_estimator(_checkpoint(job, job["iterations"]))
    fused = FusedEstimator(base, frame, seed=job["seed"]).fit(job["data"], train, tune)
    frame.save(files[frame_name])
    fused.save(files[fused_name])


def _tuning_rows(job: dict, least: int = 20) -> np.ndarray | None:
    """Rows of the held-out episodes that are not test episodes (the test episodes are the
    first ``job["episodes"]`` of them, as :func:`_evaluate_context` takes them), or None if
    fewer than ``least`` such episodes exist."""
    from kopt_gym.envs.shadow_hand.pairs import PairDataset

    with PairDataset.open(job["data"]) as ds:
        _, val = ds.split_by_episode(0.1, job["seed"])
        ids = ds.episode_ids[val]
    spare = np.unique(ids)[job["episodes"] :]
    return val[np.isin(ids, spare)] if len(spare) >= least else None


def _evaluate_context(job: dict):
    import gymnasium as gym

    from kopt_gym.collision import SurfacePoints
    from kopt_gym.envs.shadow_hand.pairs import PairDataset
    from predictors.hand_evaluation import held_out_episodes

    with PairDataset.open(job["data"]) as ds:
        train, val = ds.split_by_episode(0.1, job["seed"])
        episodes = held_out_episodes(ds, val, max(HORIZONS), job["episodes"])
    env = gym.make(HAND_ENV_ID, object=job["object"])
    points = SurfacePoints.from_body(env.unwrapped.model, "object", rng=job["seed"]).points
    env.close()
    return train, episodes, points


def _fit_baselines(job: dict, train: np.ndarray) -> None:
    from baselines.hand_regressors import ConstantPose, RigidGrasp, fit_regressions
    from kopt_gym.envs.shadow_hand.pairs import PairDataset

    files = model_files(job)
    ConstantPose().save(files["constant"])
    RigidGrasp().save(files["rigid_grasp"])
    if all(files[f"poly{d}"].is_file() for d in (2, 3, 4, 5)) and files["linear"].is_file():
        return
    with PairDataset.open(job["data"]) as ds:
        fits = fit_regressions(ds, train, (1, 2, 3, 4, 5))
    for degree, model in fits.items():
        model.save(files["linear" if degree == 1 else f"poly{degree}"])


def run_job(job: dict) -> dict[str, Any]:
    """Train or fit what ``job`` needs (resuming what exists), evaluate it; returns
    ``{"models": {name: metrics}, "seconds": ...}`` (cached in the run folder)."""
    import torch

    from predictors.hand_evaluation import error_curve, horizon_errors, track_episodes
    from predictors.mlp_run import train_run
    from predictors.pose_estimator import load_estimator

    torch.set_num_threads(1)  # one core per job: jobs run side by side
    run = Path(job["run"])
    cache = run / "result.json"
    if cache.is_file():
        cached = json.loads(cache.read_text())
        if cached.get("job") == to_jsonable(job):
            return cached
    start = time.perf_counter()
    train, episodes, points = _evaluate_context(job)
    if job["kind"] == "mlp":
        if not _checkpoint(job, job["iterations"]).is_file():
            every = min(job["evaluate"][0], 5000)
            train_run(job["data"], run, job["model"], job["iterations"], checkpoint_every=every,
                      eval_every=min(1000, every), seed=job["seed"], resume=True,
                      train_pairs=job["train_pairs"], progress=False, device="cpu")  # fmt: skip
        if job.get("fused"):
            _fit_fused(job, train)
    else:
        run.mkdir(parents=True, exist_ok=True)
        _fit_baselines(job, train)
    fitted = time.perf_counter()
    axis = HAND_OBJECTS[job["object"]].symmetry_axis
    models = {}
    for name, path in model_files(job).items():
        estimator = load_estimator(path)
        open_loop, forced = track_episodes(estimator, episodes)
        result = horizon_errors(episodes, open_loop, points, axis, HORIZONS, job["seed"])
        result["one_step"] = horizon_errors(episodes, forced, points, axis, HORIZONS,
                                            job["seed"])  # fmt: skip
        result["curve_pos_mm"] = error_curve(episodes, open_loop)
        result["file"] = str(path)
        result["train_seconds"] = float(getattr(estimator, "train_seconds", 0.0))
        if isinstance(getattr(estimator, "tuning", None), list):  # the fused gains' grid
            result["gains"] = [estimator.position_gain, estimator.rotation_gain]
            result["tuned_on"] = estimator.tuned_on
        models[name] = result
    out = {"job": to_jsonable(job), "models": models, "fit_seconds": fitted - start,
           "eval_seconds": time.perf_counter() - fitted, "episodes": len(episodes),
           "dropped": episodes.dropped, "lengths": [int(x) for x in episodes.lengths]}  # fmt: skip
    with atomic_path(cache, ".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(out)))
    return out


class BenchWorker:
    """A Ray actor that runs benchmark jobs (one core each)."""

    def run(self, job: dict) -> dict:
        return run_job(job)


def run_jobs(
    job_list: list[dict], workers: int = 1, ray_address: str | None = None, use_ray: bool = False
):
    """Yield ``(job, result)`` as jobs finish: in this process (``workers=1``), on a local
    process pool, or on Ray actors (``use_ray``; ``ray_address`` None starts a local instance)."""
    if workers < 1:
        raise InvalidArgumentError(f"workers={workers}; pass an int >= 1")
    if use_ray:
        from kopt_gym.distributed import RayPool

        with RayPool(BenchWorker, (), workers, ray_address, in_flight=1) as pool:
            yield from zip(job_list, pool.imap("run", job_list), strict=True)
        return
    if workers == 1:
        for job in job_list:
            yield job, run_job(job)
        return
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        futures = {pool.submit(run_job, job): job for job in job_list}
        for future in concurrent.futures.as_completed(futures):
            yield futures[future], future.result()


def strip_values(result: Any) -> Any:
    """``result`` without the per-episode value lists (kept out of the JSON)."""
    if isinstance(result, dict):
        return {k: strip_values(v) for k, v in result.items() if k != "values"}
    return result
