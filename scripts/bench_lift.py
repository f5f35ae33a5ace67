"""The lift benchmark: the paper's multi-contact experiment (sec. V, Fig. 9) on all 12 splits.

Per object (stapler, box, bottle): 12 lifts of the scripted policy on MultiContactLift-v0, each
with its own randomised reference, the object's physics hidden; train on 11, predict the 12th
open loop over 15 s from the tracked start and the recorded finger links, for every split. The
conditions, metrics and goals are in :mod:`predictors.lift_benchmark`. Prints markdown tables
and the goals (met / NOT met, with the numbers), writes JSON (``--json``) and figures (Fig. 9
clouds, error vs time) under ``--out``. The work runs as jobs on ``--workers`` processes
(default 2): per object the collection, then each lift's cleaning and each physics fit, then one
job per split and the lag sweep, so both cores stay busy to the end. Each split's result is
saved when done, so a rerun with the same settings resumes (``--fresh`` starts over).

Examples:
    python scripts/bench_lift.py                 # default run: 3 objects x 12 splits
    python scripts/bench_lift.py --quick --json runs/bench_lift_quick.json
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from kopt_gym.io import atomic_path, to_jsonable
from predictors.lift_benchmark import (
    CONDITIONS,
    LEARNED,
    PHYSICS,
    LiftBenchConfig,
    ObjectLifts,
    clean_lift,
    collect_object,
    fit_physics,
    goals,
    lag_sweep,
    learned_predictors,
    paired,
    physics_key,
    physics_keys,
    plot_error_curves,
    plot_final_clouds,
    run_split,
    split_line,
    summarise_object,
)

SCHEMA_KEYS = ("final_pos_mm", "final_rot_deg", "mean_err", "lag_s", "penetration_mm", "held_s")


# ------------------------------------------------------------------------------ jobs
# The run is split into jobs that two processes share evenly: per object its collection, then
# the cleaning of each lift and each physics fit, then one job per split (the lag sweep beside
# them). Every job is seeded on its own (lifts by their seeds, optimisers and KDEs by the
# config's seed per split), so the layout does not change the numbers: ``run_object`` in one
# process gives the same results (tests/test_lift_benchmark.py).


def _timed(fn, *args):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    tic = time.perf_counter()
    value = fn(*args)
    return value, time.perf_counter() - tic


def _split_job(lifts: ObjectLifts, index: int, config: LiftBenchConfig) -> dict:
    return to_jsonable(run_split(lifts, index, config, learned=learned_predictors))


def _lag_job(lifts: ObjectLifts, config: LiftBenchConfig) -> tuple[list, list[str]]:
    lines: list[str] = []
    return to_jsonable(lag_sweep(lifts.name, config, log=lines.append, lifts=lifts)), lines


class _InlineExecutor:
    """``submit`` runs the job at once (``--workers 1``), for the same scheduler."""

    def submit(self, fn, *args) -> concurrent.futures.Future:
        future: concurrent.futures.Future = concurrent.futures.Future()
        future.set_result(fn(*args))
        return future

    def shutdown(self, cancel_futures: bool = False) -> None:
        pass


def _needs_lag(obj: str, config: LiftBenchConfig) -> bool:
    return obj in config.lag_objects and "kde" in config.conditions and bool(config.lag_scales)


def _train_lifts(indices, config: LiftBenchConfig) -> set[int]:
    """The lifts some split of ``indices`` trains on."""
    return {i for index in indices for i in range(config.episodes) if i != index}


def run_objects(todo: list[str], config: LiftBenchConfig, workers: int, out: Path, key: dict,
                bar, fresh: bool = False) -> dict:  # fmt: skip
    """Every object of ``todo`` (JSON-ready results), as jobs on ``workers`` processes; each
    split's row and the lag sweep are saved as they finish (under ``out``), and a rerun with the
    same config only runs what is missing (``fresh``: everything)."""
    executor = (concurrent.futures.ProcessPoolExecutor(workers) if workers > 1
                else _InlineExecutor())  # fmt: skip
    rows: dict[str, dict[int, dict]] = {obj: {} for obj in todo}
    lags: dict[str, list] = {}
    for obj in todo:
        for index in config.split_indices:
            saved = None if fresh else _load(out / f"{obj}_split{index}.json", key)
            if saved is not None:
                rows[obj][index] = saved
                bar.update()
        lag = [] if not _needs_lag(obj, config) else None if fresh else (
            _load(out / f"{obj}_lag.json", key))  # fmt: skip
        if lag is not None:
            lags[obj] = lag
    lifts: dict[str, ObjectLifts] = {}
    waiting: dict[str, int] = {}  # jobs an object's splits wait for
    pending: dict[concurrent.futures.Future, tuple] = {}

    def submit(job: tuple, fn, *args) -> None:
        pending[executor.submit(_timed, fn, *args)] = job

    def start_splits(obj: str) -> None:
        if obj not in lags:
            submit(("lag", obj), _lag_job, lifts[obj], config)
        for index in config.split_indices:
            if index not in rows[obj]:
                # only the physics fits this split uses (each pickles a MuJoCo model)
                physics = {k: v for k, v in lifts[obj].physics.items()
                           if k in ("default", physics_key(index, config))}  # fmt: skip
                job_lifts = dataclasses.replace(lifts[obj], physics=physics)
                submit(("split", obj, index), _split_job, job_lifts, index, config)

    try:
        for obj in todo:
            submit(("collect", obj), collect_object, obj, config)
        while pending:
            done, _ = concurrent.futures.wait(pending, return_when="FIRST_COMPLETED")
            for future in done:
                job = pending.pop(future)
                kind, obj = job[:2]
                value, seconds = future.result()
                if kind == "collect":
                    lifts[obj] = value
                    tqdm.write(f"{obj}: {len(value.episodes)} lifts in {value.collect_s:.1f} s "
                               f"(hidden physics {value.hidden_physics})")  # fmt: skip
                    missing = [i for i in config.split_indices if i not in rows[obj]]
                    needed = set()  # the lifts whose cleaned tracks a learned condition uses
                    if set(config.conditions) & set(LEARNED):
                        needed = _train_lifts(missing, config)
                    if obj not in lags:
                        needed |= _train_lifts(config.split_indices[: config.lag_splits], config)
                    keys = physics_keys(config, missing) if missing else []
                    for i in sorted(needed):
                        submit(("clean", obj, i), clean_lift, value.episodes[i], config)
                    for k in keys:
                        submit(("physics", obj, k), fit_physics, obj, value.episodes, k, config)
                    waiting[obj] = len(needed) + len(keys)
                elif kind == "clean":
                    episode = lifts[obj].episodes[job[2]]
                    lifts[obj].cleaned[episode.trajectory.seed] = value
                    lifts[obj].clean_s += seconds
                elif kind == "physics":
                    lifts[obj].physics[job[2]] = value
                    lifts[obj].physics_s += seconds
                elif kind == "split":
                    rows[obj][job[2]] = value
                    _save_json(out / f"{obj}_split{job[2]}.json", {"config": key, "result": value})
                    tqdm.write(split_line(obj, value))
                    bar.update()
                elif kind == "lag":
                    lags[obj], lines = value
                    for line in lines:
                        tqdm.write(line)
                    _save_json(out / f"{obj}_lag.json", {"config": key, "result": lags[obj]})
                if kind in ("clean", "physics"):
                    waiting[obj] -= 1
                if kind in ("collect", "clean", "physics") and waiting[obj] == 0:
                    start_splits(obj)  # everything its splits need is there
    except BaseException:
        executor.shutdown(cancel_futures=True)
        raise
    executor.shutdown()
    results = {}
    for obj in todo:
        if obj not in lifts:  # every split was saved: the summary still needs the lifts
            lifts[obj] = collect_object(obj, config)
        result = summarise_object(lifts[obj], [rows[obj][i] for i in config.split_indices],
                                  config)  # fmt: skip
        if _needs_lag(obj, config):
            result["lag_vs_bandwidth"] = lags[obj]
        results[obj] = to_jsonable(result)
    return results


def _load(path: Path, key: dict):
    """A saved job result if it was made with the same config, else None."""
    if not path.exists():
        return None
    try:
        saved = json.loads(path.read_text())
    except (json.JSONDecodeError, OSError):
        return None  # unreadable: redo it
    return saved["result"] if saved.get("config") == key else None


def _rotation_weight(text: str) -> float | None:
    """``--optimizer-c-quaternion``: a number, or None for 'per-object'."""
    if text == "per-object":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number or 'per-object', got {text!r}"
        ) from None


def config_from_args(args: argparse.Namespace) -> LiftBenchConfig:
    kwargs = {"seed": args.seed}
    if args.objects:
        kwargs["objects"] = tuple(args.objects)
    if args.conditions:
        kwargs["conditions"] = tuple(args.conditions)
    for name in ("surface_subdivisions", "surface_curvature_neighbours", "surface_snap_distance",
                 "optimizer_allowance", "optimizer_tolerance", "optimizer_seeds",
                 "optimizer_polish"):  # fmt: skip
        if getattr(args, name) is not None:
            kwargs[name] = getattr(args, name)
    kwargs["optimizer_c_quaternion"] = args.optimizer_c_quaternion
    # The KDE's own bandwidth selection (held-out rollouts of training lifts) is opt-in: it
    # multiplies the fitting cost, and the default run must fit 15 min on 2 cores.
    if not args.select_bandwidths:
        kwargs["kde"] = dataclasses.replace(LiftBenchConfig().kde, bandwidth="fixed",
                                            bandwidth_scale=1.0)  # fmt: skip
    if args.quick:  # the stapler, 3 splits: about 2 CPU min
        kwargs.update(splits=(0, 4, 8), physics_tune_evals=6, physics_tune_trajectories=2,
                      lag_scales=(0.5, 1.0, 2.0), lag_splits=1)  # fmt: skip
        kwargs.setdefault("objects", ("stapler",))
    return LiftBenchConfig(**kwargs)


def _save_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(data), indent=1))


def _fmt(summary: dict, key: str, digits: int) -> str:
    value = summary.get(key)
    if value is None:
        return "-"
    ci = summary.get(f"{key}_ci")
    text = f"{value:.{digits}f}"
    return f"{text} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else text


def _parts(summary: dict) -> str:
    """eq. (10)'s parts: mean position error (mm) / rotation error (deg), and in brackets the
    rotation blind to a spin about a symmetry axis where the object has one (results written
    before Dec 20 have neither: "-")."""
    if "mean_pos_mm" not in summary:
        return "-"
    text = f"{summary['mean_pos_mm']:.1f} / {summary['mean_rot_deg']:.1f}"
    sym = summary["mean_rot_sym_deg"]
    return text if sym == summary["mean_rot_deg"] else f"{text} ({sym:.1f})"


def swarm_spread(result: dict) -> dict[str, tuple[float, float]]:
    """Per optimised condition run on several swarm seeds: the median and the maximum over the
    splits of (largest / smallest eq. (10) error of the split's rollouts)."""
    ratios: dict[str, list[float]] = {}
    for split in result["splits"]:
        for cond, score in split["conditions"].items():
            errors = score.get("swarm_mean_err")
            if errors and len(errors) > 1:
                ratios.setdefault(cond, []).append(max(errors) / max(min(errors), 1e-12))
    return {c: (float(np.median(r)), float(max(r))) for c, r in ratios.items()}


def tables(results: dict, config: LiftBenchConfig) -> str:
    lines = []
    for obj, result in results.items():
        n = len(result["splits"])
        held_true = sorted(s["held_s_true"] for s in result["splits"])
        lines += [
            f"### {obj} ({n} splits, seed {config.seed}; hidden physics "
            f"mass {result['hidden_physics']['mass']:.3f} kg, friction "
            f"{result['hidden_physics']['friction']:.2f}; recorded grasps held "
            f"{held_true[len(held_true) // 2]:.1f} s median)",
            "",
            "| condition | final pos mm [95% CI] | final rot deg | eq. (10) vs true | vs tracked "
            "| mean pos mm / rot deg (sym.) | lag s | penetration mm median / max | held s (min) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, s in result["conditions"].items():
            held = "-" if s["held_s"] is None else f"{s['held_s']:.1f} ({s['held_s_min']:.1f})"
            lines.append(
                f"| {name} | {_fmt(s, 'final_pos_mm', 1)} | {s['final_rot_deg']:.1f} | "
                f"{_fmt(s, 'mean_err', 3)} | {s['err_track']:.3f} | {_parts(s)} | "
                f"{s['lag_s']:+.2f} | "
                f"{s['penetration_mm']:.2f} / {s['penetration_max_mm_all']:.2f} | {held} |"
            )
        spread = swarm_spread(result)
        if spread:
            lines += [
                "",
                f"Optimised conditions scored by the median over "
                f"{config.optimizer_seeds} swarm seeds per split; per split the largest "
                "over the smallest eq. (10) error of its rollouts, median (max): "
                + ", ".join(f"{c} {m:.2f} ({x:.2f})" for c, (m, x) in spread.items()),
            ]
        chosen = [s["kde_residual_scale"] for s in result["splits"] if "kde_residual_scale" in s]
        if chosen:
            counts = {a: chosen.count(a) for a in sorted(set(chosen))}
            lines += [
                "",
                "KDE carried-residual scale chosen on held-out training lifts "
                "(scale: splits): " + ", ".join(f"{a:g}: {c}" for a, c in counts.items()),
            ]
        lines.append("")
        pairs = [(a, b) for a, b in (("kde", "kde_opt"), ("kde_opt", "kde_opt_height"),
                                     ("kde", "kde_clean"), ("kde_clean", "kde_clean_opt"),
                                     ("kde", "kde_clean_opt"), ("kde_object", "kde"),
                                     ("kde_object", "kde_object_opt"),
                                     ("rigid_grasp", "kde"), ("rigid_grasp", "kde_opt"),
                                     ("physics_tuned", "kde_opt"))
                 if a in result["conditions"] and b in result["conditions"]]  # fmt: skip
        if pairs:
            lines += ["| A vs B (eq. 10 vs true) | median B - A | B lower | p Wilcoxon |",
                      "|---|---|---|---|"]  # fmt: skip
            for a, b in pairs:
                t = paired(result, a, b)
                share = 100 * t["share_lower"]
                lines.append(f"| {a} vs {b} | {t['median_difference']:+.3f} | {share:.0f}% | "
                             f"{t['wilcoxon_p']:.2g} |")  # fmt: skip
            lines.append("")
        if "lag_vs_bandwidth" in result:
            lines += ["| KDE bandwidth x | lag s (median) | eq. (10) vs true | final pos mm |",
                      "|---|---|---|---|"]  # fmt: skip
            for row in result["lag_vs_bandwidth"]:
                lines.append(f"| {row['scale']:g} | {row['lag_s']:+.2f} | {row['mean_err']:.3f} "
                             f"| {row['final_pos_mm']:.1f} |")  # fmt: skip
            lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="the stapler (or --objects), 3 splits, fixed bandwidths",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_lift"))
    parser.add_argument("--objects", nargs="+", default=None)
    parser.add_argument(
        "--conditions", nargs="+", default=None, choices=CONDITIONS,
        help="default: all but kde_object_opt (the paper's object-frame output optimised: "
             "6-8 s more per split)",
    )  # fmt: skip
    parser.add_argument("--fresh", action="store_true", help="ignore saved per-object results")
    parser.add_argument(
        "--surface-subdivisions", type=int, default=None,
        help="the object model: splats per side laid on the scan's local planes (odd; default "
             "3; 1: the scanned points as captured, as before Dec 17)",
    )  # fmt: skip
    parser.add_argument(
        "--surface-curvature-neighbours", type=int, default=None,
        help="points of the quadric each point's splats are laid on (default 30; 0: the plane "
             "of its 12 neighbours alone, the model before the quadric)",
    )  # fmt: skip
    parser.add_argument(
        "--surface-snap-distance", type=float, default=None,
        help="m: a scanned point along an edge is densified on its nearest flat neighbour's "
             "plane if this near it (default 0.002; 0: kept as measured)",
    )  # fmt: skip
    parser.add_argument(
        "--optimizer-c-quaternion", type=_rotation_weight, metavar="C",
        default=LiftBenchConfig.optimizer_c_quaternion,
        help="the optimiser's rotation weight for every object (default 25), or 'per-object': "
             "2000 x each object's grasp half-width in m (stapler 36, box 45, bottle 60)",
    )  # fmt: skip
    parser.add_argument(
        "--optimizer-allowance", type=float, default=None,
        help="m of link penetration the optimiser keeps (a squeezing hand's sink; default 0.001)",
    )  # fmt: skip
    parser.add_argument(
        "--optimizer-tolerance", type=float, default=None,
        help="m beyond the allowance below which a pose is left as is (default 0; before Dec "
             "17: allowance 0, tolerance 0.002, subdivisions 1)",
    )  # fmt: skip
    parser.add_argument(
        "--optimizer-polish", type=int, default=None,
        help="rounds of the optimiser's shrink search after the swarm (default 5; 0: none, "
             "the runs before Dec 19's second session; see KinematicConfig.polish)",
    )  # fmt: skip
    parser.add_argument(
        "--optimizer-seeds", type=int, default=None,
        help="rollouts per optimised condition and split, each on its own swarm seed; the "
             "split's score is their median (default 1: one rollout; each more costs that "
             "condition's prediction time again)",
    )  # fmt: skip
    parser.add_argument(
        "--select-bandwidths", action="store_true",
        help="let the KDE choose its bandwidths by held-out rollouts (slower; default: fixed)",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=int, default=min(2, os.cpu_count() or 1),
        help="processes sharing the jobs (default: 2, or 1 on a single core)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    config = config_from_args(args)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = args.out / (f"seed{config.seed}" + ("_quick" if args.quick else ""))
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
    results: dict = {}
    key = to_jsonable(dataclasses.asdict(config))
    todo = []
    for obj in config.objects:
        cache = out / f"{obj}.json"
        if cache.exists() and not args.fresh:
            saved = json.loads(cache.read_text())
            if saved.get("config") == key:
                results[obj] = saved["result"]
                continue
        todo.append(obj)
    bar = tqdm(total=len(todo) * len(config.split_indices), desc="lift splits")
    for obj, result in run_objects(todo, config, args.workers, out, key, bar, args.fresh).items():
        results[obj] = result
        _save_json(out / f"{obj}.json", {"config": key, "result": result})
    results = {obj: results[obj] for obj in config.objects}
    bar.close()
    wall = time.perf_counter() - t0
    goal_rows = goals(results)
    report = {
        "objects": {
            obj: {
                "splits": r["splits"],
                "conditions": r["conditions"],  # every SCHEMA_KEYS entry and more
                **{k: v for k, v in r.items() if k not in ("splits", "conditions")},
            }
            for obj, r in results.items()
        },
        "goals": goal_rows,
        "config": to_jsonable(dataclasses.asdict(config)),
        "quick": args.quick,
        "wall_s": wall,
        "load_average": [load0, os.getloadavg()[0]],
    }
    load1 = os.getloadavg()[0]
    print(f"## Lift benchmark (seed {config.seed}{', --quick' if args.quick else ''}; "
          f"{wall / 60:.1f} min, load average {load0:.1f} -> {load1:.1f})\n")  # fmt: skip
    print(tables(results, config))
    print("## Goals\n")
    for g in goal_rows:
        print(f"- **{'met' if g['met'] else 'NOT met'}**: {g['goal']}: {g['detail']}")
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    plot_error_curves(results, figures / "error_vs_time.png")
    for obj, result in results.items():
        learned = [c for c in LEARNED if c in result["conditions"]]
        others = [c for c in result["conditions"] if c not in PHYSICS]
        best = min(learned or others, key=lambda c: result["conditions"][c]["mean_err"])
        plot_final_clouds(result, best, figures / f"final_{obj}.png",
                          f"{obj}: {best} (green) vs true (red)")  # fmt: skip
    print(f"\nfigures: {figures}")
    if args.json:
        _save_json(args.json, report)
        print(f"JSON: {args.json}")
    return report


if __name__ == "__main__":
    main()
