"""In-hand tracking benchmark: open-loop object tracking from Shadow-hand proprioception alone.

Pipeline (each stage reuses what exists, so a rerun resumes; see predictors/hand_benchmark.py):
1. pairs per object (egg 10 M, block and pen 1 M; collected if missing, on the local process
   pool or with --ray on Ray), and the collection's pairs/s with 1 and 2 workers measured in
   this run (--scaling PAIRS, 0 to skip);
2. the MLP conditions (the report's one-step model, palm-frame 6-D input with a geodesic loss,
   + noise injection, + unrolled training, + joint velocities and actuator targets), the
   per-frame regressor (the palm-frame pose from the current reading alone) and the last MLP
   pulled towards it each step (mlp_fused), the same three reading the touch sensors too
   (mlp_palm_unroll_vt_touch, frame_regressor_touch, mlp_fused_touch; where the pair file holds
   them: files this script collects do), the data-size curve (0.1 M / 1 M / 10 M pairs) and
   the baselines (constant, rigid grasp, linear, polynomial 2-5) on the same training rows, as
   jobs run on --workers processes or Ray actors; the goals are judged without touch (the
   report's proprioception);
3. evaluation on held-out episodes, dropped ones counted up to their drop: 100 steps open loop
   from the true first pose and one-step teacher-forced; position (mm), symmetry-aware rotation
   (deg; symmetry axis for egg and pen, full rotation for the block), full rotation (deg) and
   ADD-S (mm) at t = 1, 10, 50, 100: median, IQR, bootstrap 95 % interval, paired tests;
4. latency per estimate at batch 1 on one CPU thread (torch and BLAS), repeated, against the
   env step measured in the same run, and the per-hand cost of batched estimates.

Prints markdown tables and the goals, writes JSON and plots (error vs time, data-size curve).

Examples:
    python scripts/bench_track.py --quick
    python scripts/bench_track.py --data-dir runs/hand --json runs/bench_track.json --seed 0
    python scripts/bench_track.py --ray --workers 2    # jobs and missing data on Ray
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

import kopt_gym
from kopt_gym.envs.shadow_hand.collection import HAND_ENV_ID, collect_hand_pairs, collection_scaling
from kopt_gym.envs.shadow_hand.pairs import PairDataset
from kopt_gym.io import atomic_path, to_jsonable
from predictors import hand_benchmark as hb
from predictors.hand_evaluation import (
    batched_cost,
    env_step_ms,
    held_out_episodes,
    latency,
    paired_test,
)
from predictors.pose_estimator import load_estimator

LOCAL = "local"
G = hb.GOALS


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/bench_track"))
    p.add_argument("--data-dir", type=Path, default=None,
                   help="folder with pairs_<object>.h5 (default OUT/data; missing files are "
                   "collected)")  # fmt: skip
    p.add_argument("--objects", nargs="+", default=["egg", "block", "pen"])
    p.add_argument("--seed", type=int, default=0,
                   help="collection (of missing files), split, training seed")  # fmt: skip
    p.add_argument("--quick", action="store_true", help="small data and iterations (~3 min)")
    p.add_argument("--iterations", type=int, default=None, help="override the iterations")
    p.add_argument("--workers", type=int, default=2, help="jobs run side by side")
    p.add_argument(
        "--ray",
        nargs="?",
        const=LOCAL,
        default=None,
        metavar="ADDRESS",
        help="run jobs and collection on Ray (a local instance, or ADDRESS)",
    )
    p.add_argument(
        "--scaling",
        type=int,
        default=None,
        metavar="PAIRS",
        help="pairs per worker count for the 1-vs-2-worker measurement (0: skip)",
    )
    p.add_argument("--pairs", nargs="+", default=[], metavar="OBJECT=N",
                   help="pairs to collect for a missing file (default: egg 10 M, block and pen "
                   "1 M; --quick: 20k / 8k / 8k)")  # fmt: skip
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    pairs = {}
    for item in args.pairs:
        obj, _, n = item.partition("=")
        if obj not in hb.HAND_OBJECTS or not n.isdigit() or int(n) < 1:
            p.error(f"--pairs {item}: pass OBJECT=N with OBJECT one of "
                    f"{', '.join(hb.HAND_OBJECTS)} and N >= 1")  # fmt: skip
        pairs[obj] = int(n)
    args.pairs = pairs
    return args


def _collect(data: dict[str, Path], settings: hb.Settings, args) -> dict[str, dict]:
    """Collect missing pair files; the collection summaries (JSON beside the data)."""
    summaries = {}
    for obj, path in data.items():
        summary_path = path.with_name(f"collect_{obj}.json")
        if not path.exists():
            print(f"collecting {settings.pairs[obj]} {obj} pairs into {path}", flush=True)
            summary = collect_hand_pairs(
                path, pairs=settings.pairs[obj], object_name=obj, seed=args.seed,
                workers=args.workers, backend="ray" if args.ray else "local",
                ray_address=None if args.ray in (None, LOCAL) else args.ray, touch_sensors=True,
            )  # fmt: skip
            with atomic_path(summary_path, ".json") as tmp:
                tmp.write_text(json.dumps(summary, indent=1))
        summaries[obj] = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
        with PairDataset.open(path) as ds:
            summaries[obj]["pairs_in_file"] = len(ds)
            summaries[obj]["episodes_in_file"] = len(ds.episodes)
            summaries[obj]["touch"] = ds.has_touch
            summaries[obj]["collection_seed"] = int(ds.metadata.seed)
        if summaries[obj]["collection_seed"] != args.seed:
            print(f"{path} was collected with seed {summaries[obj]['collection_seed']}: --seed "
                  f"{args.seed} sets the split and training only (pass --data-dir for data "
                  "of this seed)", flush=True)  # fmt: skip
        if not summaries[obj]["touch"]:
            print(f"{path} holds no touch sensors: the touch rows are skipped (a file collected "
                  "with scripts/collect_hand.py --touch has them)", flush=True)  # fmt: skip
    return summaries


def _fmt(v: float, digits: int = 1) -> str:
    return "inf" if not np.isfinite(v) else f"{v:.{digits}f}"


def _table(models: dict[str, dict], latency_ms: dict[str, dict]) -> list[str]:
    lines = ["| model | pos mm t=1 / 10 / 50 / 100 (median) | IQR at 100 | 95% CI at 100 | "
             "rot_sym deg t=100 | rot deg t=100 | ADD-S mm t=100 | one-step pos mm t=100 | "
             "latency ms (IQR) |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, r in models.items():
        pos = " / ".join(_fmt(r["pos_mm"][str(t)]["median"]) for t in hb.HORIZONS)
        at = r["pos_mm"]["100"]
        lat = latency_ms.get(name)
        lat_s = f"{lat['median']:.3f} ({lat['iqr'][0]:.3f}-{lat['iqr'][1]:.3f})" if lat else "-"
        lines.append(
            f"| {name} | {pos} | {_fmt(at['iqr'][0])}-{_fmt(at['iqr'][1])} | "
            f"{_fmt(at['ci'][0])}-{_fmt(at['ci'][1])} | {_fmt(r['rot_sym_deg']['100']['median'])}"
            f" | {_fmt(r['rot_deg']['100']['median'])} | {_fmt(r['adds_mm']['100']['median'])} | "
            f"{_fmt(r['one_step']['pos_mm']['100']['median'], 2)} | {lat_s} |"
        )
    return lines


def _plot(
    curves: dict[str, list[float]], sizes: dict[int, dict], path: Path, dt: float, obj: str = "egg"
) -> None:
    from kopt_gym.plotting import plt, save_figure

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.4))
    for name, curve in curves.items():
        style = "-" if name.startswith("mlp") else "--"
        ax.plot(np.arange(len(curve)) * dt, curve, style, label=name, lw=1.3)
    ax.set_xlabel("time since the true initial pose (s)")
    ax.set_ylabel("median position error (mm), open loop")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    ax.set_title(f"{obj.capitalize()}, held-out episodes (dropped ones up to their drop)")
    if sizes:
        n = sorted(sizes)
        for key, label in (("pos_mm", "position (mm)"), ("rot_sym_deg", "symmetry axis (deg)")):
            ax2.plot(n, [sizes[k][key] for k in n], "o-", label=label)
        ax2.set_xscale("log")
        ax2.set_xlabel(f"training pairs ({hb.BEST})")
        ax2.set_ylabel("median error at t = 100 (4 s)")
        ax2.grid(alpha=0.3)
        ax2.legend()
        ax2.set_title("Data-size curve")
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    wall = time.perf_counter()
    settings = hb.QUICK if args.quick else hb.DEFAULT
    if args.pairs:
        settings = hb.dataclasses.replace(settings, pairs={**settings.pairs, **args.pairs})
    if args.iterations is not None:
        settings = hb.dataclasses.replace(settings, iterations=args.iterations,
                                          early=min(settings.early, args.iterations))  # fmt: skip
    unknown = [o for o in args.objects if o not in hb.HAND_OBJECTS]
    if unknown or len(set(args.objects)) != len(args.objects):
        raise SystemExit(f"--objects {args.objects}: pass one or more of "
                         f"{', '.join(hb.HAND_OBJECTS)}, each once")  # fmt: skip
    has_egg = "egg" in args.objects
    # the egg carries the latency, the data-size curve and the report's goals; without it the
    # latency is measured on the first object's models
    ref = "egg" if has_egg else args.objects[0]
    out = args.out / ("quick" if args.quick else "full") / f"seed{args.seed}"
    data_dir = args.data_dir or out.parent / "data"
    load_before = os.getloadavg()
    torch.set_num_threads(1)  # latency at batch 1 on one CPU thread, as a controller would run

    data = {obj: data_dir / f"pairs_{obj}.h5" for obj in args.objects}
    collection = _collect(data, settings, args)
    scaling_pairs = settings.scaling_pairs if args.scaling is None else args.scaling
    scaling = None
    if scaling_pairs > 0:
        print(f"collection scaling: {scaling_pairs} pairs with 1 and with 2 workers", flush=True)
        scaling = collection_scaling(scaling_pairs, (1, 2), "ray" if args.ray else "local",
                                     seed=args.seed, ray_address=None if args.ray in (
                                         None, LOCAL) else args.ray)  # fmt: skip

    n_train = 0  # the egg's training rows: sizes at least the full set would repeat it
    if has_egg:
        with PairDataset.open(data["egg"]) as ds:
            n_train = len(ds.split_by_episode(0.1, args.seed)[0])
    settings = hb.dataclasses.replace(settings, sizes=tuple(n for n in settings.sizes
                                                            if n < n_train))  # fmt: skip
    job_list = hb.jobs(settings, data, out, args.seed)
    print(f"{len(job_list)} jobs on {args.workers} {'Ray actors' if args.ray else 'workers'}",
          flush=True)  # fmt: skip
    results: dict[str, dict[str, dict]] = {obj: {} for obj in args.objects}
    meta: dict[str, dict] = {}
    files: dict[str, dict[str, Path]] = {obj: {} for obj in args.objects}
    for job, result in hb.run_jobs(job_list, args.workers, None if args.ray in (None, LOCAL)
                                   else args.ray, use_ray=args.ray is not None):  # fmt: skip
        print(f"done: {job['object']} {job.get('name', 'baselines')} "
              f"({result['fit_seconds']:.0f} s fit, {result['eval_seconds']:.0f} s eval)",
              flush=True)  # fmt: skip
        results[job["object"]].update(result["models"])
        files[job["object"]].update({k: Path(v["file"]) for k, v in result["models"].items()})
        meta[job["object"]] = {"episodes": result["episodes"], "dropped": result["dropped"]}

    def ours(models: dict) -> str:
        """The best of our estimators (MLP conditions and the fused one) by position at 100;
        from the hand's proprioception, as the report (the touch rows are printed beside)."""
        finals = [n for n in models if n in (*hb.MLP_CONDITIONS, "mlp_fused")]
        return min(finals, key=lambda n: models[n]["pos_mm"]["100"]["median"])

    def best_baseline(obj: str, metric: str) -> str:
        """The baseline with the least median ``metric`` at t=100 on ``obj``."""
        return min(hb.BASELINES, key=lambda n: results[obj][n][metric]["100"]["median"])

    def ordered(models: dict) -> dict:
        """The report's model first, then the conditions in order, sizes, baselines."""
        order = [*hb.MLP_CONDITIONS, *hb.FUSED, hb.TOUCH_MLP, *hb.TOUCH, *hb.BASELINES]

        def key(name: str) -> tuple:
            base = name.split("@")[0]
            base = base if base in order else hb.BEST
            return (order.index(base), "@" not in name, name)

        return {k: models[k] for k in sorted(models, key=key)}

    # latency of every model of the egg (else the first object) at batch 1 on one thread, then
    # the env step, in this run
    from threadpoolctl import threadpool_limits

    with PairDataset.open(data[ref]) as ds:
        _, val = ds.split_by_episode(0.1, args.seed)
        episodes = held_out_episodes(ds, val, 100, min(settings.episodes, 50))
    latency_ms, batched = {}, {}
    with threadpool_limits(limits=1):
        for name in ordered(results[ref]):
            estimator = load_estimator(files[ref][name])
            latency_ms[name] = latency(estimator, episodes, settings.latency_repeats,
                                       settings.latency_calls)  # fmt: skip
        best = ours(results[ref])
        batched = batched_cost(load_estimator(files[ref][best]), episodes)
        env_ms = env_step_ms(HAND_ENV_ID, args.seed, repeats=settings.latency_repeats)

    report: dict = {"models": {}, "latency_ms": {}, "objects": {}}
    for obj in args.objects:
        models = ordered(results[obj])
        print(f"\n### {obj} ({meta[obj]['episodes']} held-out episodes, {meta[obj]['dropped']} "
              f"dropped before t=100 and counted up to the drop; "
              f"{collection[obj]['pairs_in_file']} pairs)\n")  # fmt: skip
        print("\n".join(_table(models, latency_ms if obj == ref else {})))
        report["objects"][obj] = {"models": hb.strip_values(models), **meta[obj],
                                  "pairs": collection[obj]["pairs_in_file"]}  # fmt: skip
    report["models"] = report["objects"][ref]["models"]
    report["latency_ms"] = {k: v["median"] for k, v in latency_ms.items()}
    best_ms = latency_ms[best]["median"]
    print(f"\nenv step (same run): {env_ms['median']:.3f} ms; best MLP ({best}) {best_ms:.3f} "
          f"ms at batch 1, {env_ms['median'] / best_ms:.1f}x faster than the env step")  # fmt: skip
    print("per-hand cost of batched estimates (ms): " + ", ".join(
        f"B={k}: {v:.4f}" for k, v in batched.items()))  # fmt: skip

    # data-size curve (the egg's)
    size_rows: dict[int, dict] = {}
    if has_egg:
        egg = results["egg"]
        sizes = {}
        full = json.loads((out / "egg" / hb.BEST / "config.json").read_text())["n_train_rows"]
        sizes[full] = egg[hb.BEST]
        for pairs in settings.sizes:
            name = f"{hb.BEST}_{hb.size_label(pairs)}"
            n = json.loads((out / "egg" / name / "config.json").read_text())["n_train_rows"]
            sizes[n] = egg[name]
        size_rows = {n: {"pos_mm": r["pos_mm"]["100"]["median"], "rot_sym_deg":
                         r["rot_sym_deg"]["100"]["median"],
                         "rot_deg": r["rot_deg"]["100"]["median"]}
                     for n, r in sorted(sizes.items())}  # fmt: skip
        print(f"\n### data-size curve ({hb.BEST}, egg, t=100)\n")
        print("| training pairs | pos mm | rot_sym deg | rot deg |\n|---|---|---|---|")
        for n, r in size_rows.items():
            print(f"| {n} | {_fmt(r['pos_mm'])} | {_fmt(r['rot_sym_deg'])} | "
                  f"{_fmt(r['rot_deg'])} |")  # fmt: skip

    # paired tests (per-episode error at t=100): the egg's conditions, every object's fusion
    tests = {}
    if has_egg:
        for a, b in ((best, "mlp_report"), (best, best_baseline("egg", "pos_mm")),
                     ("mlp_palm", "mlp_report"), ("mlp_palm_noise", "mlp_palm"),
                     ("mlp_palm_unroll", "mlp_palm_noise"),
                     ("mlp_palm_unroll_vt", "mlp_palm_unroll")):  # fmt: skip
            tests[f"{a} vs {b}"] = paired_test(egg[a]["pos_mm"]["100"]["values"],
                                               egg[b]["pos_mm"]["100"]["values"])  # fmt: skip
    for obj in args.objects:  # the fused estimate against its base, with touch against without
        pairs = [("mlp_fused", hb.BEST)]
        if "mlp_fused_touch" in results[obj]:
            pairs += [(hb.TOUCH_MLP, hb.BEST), ("mlp_fused_touch", "mlp_fused")]
        for (a, b), metric in itertools.product(pairs, ("pos_mm", "rot_sym_deg")):
            key = ("" if obj == "egg" else f"{obj}: ") + f"{a} vs {b}"
            key += "" if metric == "pos_mm" else " (rot_sym deg)"
            tests[key] = paired_test(results[obj][a][metric]["100"]["values"],
                                     results[obj][b][metric]["100"]["values"])  # fmt: skip
    print("\n### paired tests (egg unless named, position at t=100 unless said, Wilcoxon "
          "signed-rank)\n")  # fmt: skip
    for k, v in tests.items():
        unit = "deg" if k.endswith("deg)") else "mm"
        print(f"- {k}: median difference {v['median_diff']:+.2f} {unit}, p = {v['p']:.2g}")
    gains = {obj: results[obj]["mlp_fused"].get("gains") for obj in args.objects}
    where = {"tune_rows": "held-out non-test episodes", "carved": "a tenth of training episodes"}
    print("fused gains (position, rotation per step; chosen on): " + ", ".join(
        f"{obj} {g} ({where.get(results[obj]['mlp_fused'].get('tuned_on'), '?')})"
        for obj, g in gains.items()))  # fmt: skip
    touch_gains = {obj: results[obj]["mlp_fused_touch"].get("gains") for obj in args.objects
                   if "mlp_fused_touch" in results[obj]}  # fmt: skip
    if touch_gains:
        print("fused gains with touch: " + ", ".join(f"{o} {g}" for o, g in touch_gains.items()))

    # goals
    goals = []

    def egg_thresholds(name: str) -> list[tuple[str, bool, str]]:
        """Goal lines: ``name``'s egg errors at t=100 against the issue's thresholds."""
        b = results["egg"][name]
        return [
            (f"{name}: median position error at t=100 <= {G['pos_mm']} mm on the egg",
             b["pos_mm"]["100"]["median"] <= G["pos_mm"],
             f"{b['pos_mm']['100']['median']:.1f} mm"),
            (f"{name}: median symmetry-aware rotation error at t=100 <= {G['rot_sym_deg']} deg",
             b["rot_sym_deg"]["100"]["median"] <= G["rot_sym_deg"],
             f"{b['rot_sym_deg']['100']['median']:.1f} deg (full rotation "
             f"{b['rot_deg']['100']['median']:.1f} deg)"),
        ]  # fmt: skip

    if has_egg:
        goals += egg_thresholds(best)

    metrics = (("pos_mm", "mm", "position"), ("rot_sym_deg", "deg", "symmetry-aware rotation"))

    def beats_baselines(obj: str, mine: str) -> list[tuple[str, bool, str]]:
        """Goal lines: ``mine`` against the best baseline in position and in rotation."""
        lines = []
        for metric, unit, what in metrics:
            rival = best_baseline(obj, metric)
            mine_v = results[obj][mine][metric]["100"]["median"]
            rival_v = results[obj][rival][metric]["100"]["median"]
            lines.append((f"{obj}: {mine} beats every baseline in {what} at t=100 (best baseline "
                          f"{rival})", mine_v < rival_v,
                          f"{mine_v:.1f} vs {rival_v:.1f} {unit}"))  # fmt: skip
        return lines

    for obj in args.objects:  # our best by position, against the best baseline in each metric
        goals += beats_baselines(obj, ours(results[obj]))
    lat = latency_ms[best]["median"]
    goals.append((f"{best}: <= {G['latency_ms']} ms per estimate at batch 1 on one CPU thread",
                  lat <= G["latency_ms"], f"{lat:.3f} ms, env step {env_ms['median']:.3f} ms "
                  f"({env_ms['median'] / lat:.1f}x)"))  # fmt: skip
    ref_pairs = collection[ref]["pairs_in_file"]
    if has_egg:
        coll = collection["egg"]
        detail = f"{ref_pairs} pairs"
        if coll.get("seconds"):
            detail += (f" in {coll['seconds']:.0f} s ({coll['pairs_per_s']:.0f} pairs/s, "
                       f"{coll.get('backend')}, {coll.get('workers')} workers)")  # fmt: skip
        if scaling:
            detail += f"; 2 vs 1 workers: {scaling['speedup']:.2f}x (ideal 2x)"
        goals.append(("10 M egg pairs collected", ref_pairs >= 10_000_000, detail))
    print("\n## Goals\n")
    for text, met, det in goals:
        print(f"- [{'met' if met else 'NOT met'}] {text}: {det}")

    # the same comparisons for the estimator reading touch too (beyond the report's
    # proprioception, so not the goals): the fused touch estimate where the file holds touch
    touch_goals = []
    touched = [obj for obj in args.objects if "mlp_fused_touch" in results[obj]]
    for obj in touched:
        if obj == "egg":
            touch_goals += egg_thresholds("mlp_fused_touch")
        touch_goals += beats_baselines(obj, "mlp_fused_touch")
    if "mlp_fused_touch" in latency_ms:
        lat_t = latency_ms["mlp_fused_touch"]["median"]
        touch_goals.append((f"mlp_fused_touch: <= {G['latency_ms']} ms per estimate at batch 1",
                            lat_t <= G["latency_ms"], f"{lat_t:.3f} ms"))  # fmt: skip
    if touch_goals:
        print("\n### The same with touch (beyond the report's proprioception; not the goals)\n")
        for text, met, det in touch_goals:
            print(f"- [{'met' if met else 'NOT met'}] {text}: {det}")

    wall = time.perf_counter() - wall
    report.update({
        "env_step_ms": env_ms["median"],
        "env_step": env_ms,
        "latency": latency_ms,
        "batched_ms_per_hand": batched,
        "best": best,
        "goals": [{"goal": t, "met": bool(m), "detail": d} for t, m, d in goals],
        "touch_goals": [{"goal": t, "met": bool(m), "detail": d} for t, m, d in touch_goals],
        "episodes": meta[ref]["episodes"],
        "pairs": ref_pairs,
        "iterations": [settings.early, settings.iterations],
        "data_size": {str(k): v for k, v in size_rows.items()},
        "paired_tests": tests,
        "fused_gains": gains,
        "fused_touch_gains": touch_gains,
        "collection": collection,
        "scaling": scaling,
        "settings": hb.dataclasses.asdict(settings),
        "seed": args.seed,
        "wall_seconds": wall,
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
        "torch_threads": torch.get_num_threads(),
        "kopt_gym": kopt_gym.__version__,
    })  # fmt: skip
    json_path = args.json or out / "bench_track.json"
    with atomic_path(json_path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(report), indent=1))
    curves = {k: v["curve_pos_mm"] for k, v in ordered(results[ref]).items()}
    _plot(curves, size_rows, out / "tracking_error.png", dt=0.04, obj=ref)
    print(
        f"\nwall time {wall:.0f} s (load average {load_before[0]:.1f} before, "
        f"{os.getloadavg()[0]:.1f} after); wrote {json_path} and {out / 'tracking_error.png'}"
    )
    return report


if __name__ == "__main__":
    main()
