"""The push benchmark: the paper's four KDE conditions and two physics baselines, per object.

For each object: 50 training and 10 test random pushes (tracker noise on, physical parameters
hidden), open-loop predictions of the test pushes, errors against the tracked and the true
trajectories, penetrations, t-tests with vs without kinematic optimisation, and compute time per
simulated second. Prints markdown tables and the goals, writes JSON and figures (the paper's
Fig. 5 error bars and Figs. 6-8 snapshots). Objects run in parallel processes; each finished
object is saved, so an interrupted run resumes where it stopped (``--fresh`` starts over).

Examples:
    python scripts/bench_push.py                       # default run, about 10 min on 2 cores
    python scripts/bench_push.py --quick --json runs/push_quick.json
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import multiprocessing
import os
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from kopt_gym.envs.push import PUSH_OBJECTS
from kopt_gym.io import atomic_path
from predictors.kde import KDEConfig
from predictors.push_benchmark import CONDITIONS, BenchConfig, run_object

PAPER_P = {"double_cylinder": 0.0041, "cylinder": 0.0021, "polyflap": 0.0081}
SNAPSHOT_FRAMES = (0, 80, 160, 240, 320)


def _run(job: tuple[str, BenchConfig, str]) -> tuple[str, dict]:
    name, config, out_dir = job
    lines: list[str] = []
    result = run_object(name, config, Path(out_dir), log=lines.append)
    result["log"] = lines
    return name, result


def _save_json(path: Path, data: dict) -> None:
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(data, indent=1))


def _table(objects: dict[str, dict]) -> str:
    rows = [
        "| object | condition | err_track | err_true | pos mm | rot deg | ADD-S mm | "
        "pen. median mm (finger / table) | frames > 1 mm | s per sim s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, res in objects.items():
        for cond, c in res["conditions"].items():
            rows.append(
                f"| {name} | {cond} | {c['err_track']:.3f} ± {c['err_track_std']:.3f} | "
                f"{c['err_true']:.3f} ± {c['err_true_std']:.3f} | {c['pos_mm']:.1f} | "
                f"{c['rot_deg']:.1f} | {c['adds_mm']:.1f} | {c['penetration_mm']:.2f} "
                f"({c['penetration_finger_mm']:.2f} / {c['penetration_table_mm']:.2f}) | "
                f"{100 * c['penetrating_share']:.0f} % | {c['seconds_per_sim_second']:.3f} |"
            )
    return "\n".join(rows)


def _tests_table(objects: dict[str, dict]) -> str:
    rows = [
        "| object | comparison | reference | mean without | mean with | p unpaired (paper's) | "
        "p paired | paper p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, res in objects.items():
        for ref, tests in res["t_tests"].items():
            for comparison, p in tests.items():
                a, b = comparison.split("_vs_")
                ca, cb = res["conditions"][a], res["conditions"][b]
                paper = PAPER_P[name] if comparison == "kde_vs_kde_clean_opt" else float("nan")
                rows.append(
                    f"| {name} | {a} vs {b} | {ref.removeprefix('err_')} | {ca[ref]:.3f} | "
                    f"{cb[ref]:.3f} | {p['unpaired']:.4f} | {p['paired']:.4f} | {paper:.4f} |"
                )
    return "\n".join(rows)


def _goals(objects: dict[str, dict]) -> list[tuple[str, bool, str]]:
    goals = []
    for name, res in objects.items():
        c = res["conditions"]
        if "kde" not in c or "kde_clean_opt" not in c:
            continue
        for ref in ("err_track", "err_true"):
            p = res["t_tests"][ref]["kde_vs_kde_clean_opt"]["unpaired"]
            lower = c["kde_clean_opt"][ref] < c["kde"][ref]
            goals.append((
                f"{name}: optimisation lowers the error vs {ref.removeprefix('err_')}, p < 0.01",
                lower and p < 0.01,
                f"kde {c['kde'][ref]:.3f} -> kde_clean_opt {c['kde_clean_opt'][ref]:.3f}, "
                f"p = {p:.4f} (paper {PAPER_P[name]})",
            ))  # fmt: skip
    beats = []
    for n, r in objects.items():
        c = r["conditions"]
        if "physics_tuned" in c and "kde_clean_opt" in c:
            if c["kde_clean_opt"]["err_true"] < c["physics_tuned"]["err_true"]:
                beats.append(n)
    goals.append((
        "kde_clean_opt beats physics_tuned vs the truth on >= 2 of 3 objects",
        len(beats) >= min(2, len(objects)),
        f"beats it on {len(beats)} of {len(objects)}: {beats}",
    ))  # fmt: skip
    opt = [(n, r["conditions"][k]["penetration_mm"]) for n, r in objects.items()
           for k in ("kde_opt", "kde_clean_opt") if k in r["conditions"]]  # fmt: skip
    goals.append((
        "median penetration after optimisation < 1 mm",
        all(v < 1.0 for _, v in opt),
        ", ".join(f"{n} {v:.2f} mm" for n, v in opt),
    ))  # fmt: skip
    speed = [(n, r["conditions"][k]["seconds_per_sim_second"]) for n, r in objects.items()
             for k in ("kde_opt", "kde_clean_opt") if k in r["conditions"]]  # fmt: skip
    goals.append((
        "prediction with the optimiser <= 0.1 s compute per simulated second",
        all(v <= 0.1 for _, v in speed),
        "max " + (f"{max(v for _, v in speed):.3f} s" if speed else "n/a"),
    ))  # fmt: skip
    return goals


def _plot_errors(objects: dict[str, dict], path: Path) -> None:
    from kopt_gym.plotting import plt, save_figure

    fig, axes = plt.subplots(len(objects), 2, figsize=(11, 2.8 * len(objects)), squeeze=False)
    for row, (name, res) in enumerate(objects.items()):
        conds = list(res["conditions"])
        for col, ref in enumerate(("err_track", "err_true")):
            ax = axes[row, col]
            means = [res["conditions"][c][ref] for c in conds]
            stds = [res["conditions"][c][f"{ref}_std"] for c in conds]
            colors = ["tab:blue" if c.startswith("kde") else "tab:gray" for c in conds]
            ax.bar(range(len(conds)), means, yerr=stds, color=colors, capsize=3)
            ax.set_xticks(range(len(conds)), conds, rotation=25, fontsize=7, ha="right")
            ax.set_ylabel("eq. (10) error")
            ax.set_title(f"{name}: vs {'tracked' if ref == 'err_track' else 'true'} trajectory",
                         fontsize=9)  # fmt: skip
    fig.suptitle("Prediction error per condition (mean ± std over test pushes; paper's Fig. 5)")
    fig.tight_layout()
    save_figure(fig, path)


def _plot_snapshots(name: str, res: dict, path: Path) -> None:
    from kopt_gym.geometry import transform_points
    from kopt_gym.plotting import plt, save_figure

    snap = res["snapshot"]
    points = np.asarray(snap["points"])
    shown = [c for c in ("kde", "kde_clean_opt", "physics_tuned") if c in snap["predicted"]]
    frames = [f for f in SNAPSHOT_FRAMES if f < len(snap["tracked"])]
    fig, axes = plt.subplots(len(shown), len(frames), figsize=(2.4 * len(frames), 2.5 * len(shown)),
                             squeeze=False)  # fmt: skip
    for r, cond in enumerate(shown):
        pred = np.asarray(snap["predicted"][cond])
        for c, frame in enumerate(frames):
            ax = axes[r, c]
            for poses, color, label in ((snap["tracked"], "tab:red", "tracked (reference)"),
                                        (snap["true"], "tab:blue", "true"),
                                        (pred, "tab:green", cond)):  # fmt: skip
                world = transform_points(np.asarray(poses[frame]), points)
                ax.scatter(world[:, 0], world[:, 1], s=0.5, color=color, alpha=0.5, label=label)
            finger = np.asarray(snap["finger"])[frame, 4:]
            ax.add_patch(plt.Circle(finger[:2], 0.01, color="k"))
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"frame {frame}", fontsize=8)
            if c == 0:
                ax.set_ylabel(cond, fontsize=8)
    axes[0, 0].legend(fontsize=6, markerscale=8, loc="lower left")
    fig.suptitle(f"{name}: top-down, test push seed {snap['seed']} (paper's Figs. 6-8)")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--objects", nargs="+", default=list(PUSH_OBJECTS),
                        choices=list(PUSH_OBJECTS))  # fmt: skip
    parser.add_argument("--conditions", nargs="+", default=list(CONDITIONS),
                        choices=list(CONDITIONS))  # fmt: skip
    parser.add_argument("--train", type=int, default=50)
    parser.add_argument("--test", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--quick",
        action="store_true",
        help="12 training and 4 test pushes, small tuning budget (~2 min)",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/bench_push"),
                        help="datasets, per-object results and figures")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="results JSON (default OUT/...)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--fresh", action="store_true", help="ignore saved per-object results")
    args = parser.parse_args(argv)

    config = BenchConfig(train=args.train, test=args.test, seed=args.seed,
                         conditions=tuple(args.conditions))  # fmt: skip
    if args.quick:
        config = dataclasses.replace(config, train=12, test=4, physics_tune_pushes=4,
                                     physics_tune_evals=20,
                                     kde=KDEConfig(bandwidth_grid=(0.5, 1.0)))  # fmt: skip
    out = args.out / ("quick" if args.quick else "full") / f"seed{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    config_key = json.dumps(dataclasses.asdict(config), sort_keys=True, default=str)

    objects: dict[str, dict] = {}
    todo = []
    for name in args.objects:
        saved = out / f"result_{name}.json"
        if saved.exists() and not args.fresh:
            data = json.loads(saved.read_text())
            if data.get("config_key") == config_key:
                objects[name] = data["result"]
                continue
        todo.append(name)
    if len(todo) < len(args.objects):
        print(f"resuming: reusing saved results for {sorted(set(args.objects) - set(todo))}")

    start = time.perf_counter()
    workers = max(1, min(args.workers, len(todo)))
    jobs = [(name, config, str(out)) for name in todo]
    bar = tqdm(total=len(jobs), desc="objects", unit="object")
    if workers == 1:
        finished = map(_run, jobs)
    else:
        context = multiprocessing.get_context("spawn")
        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context)
        finished = (f.result() for f in concurrent.futures.as_completed(
            [pool.submit(_run, job) for job in jobs]))  # fmt: skip
    for name, result in finished:
        for line in result.pop("log"):
            tqdm.write(line)
        _save_json(out / f"result_{name}.json", {"config_key": config_key, "result": result})
        objects[name] = result
        bar.update()
    bar.close()
    elapsed = time.perf_counter() - start
    objects = {name: objects[name] for name in args.objects}

    print("\n## Push prediction (eq. 10 errors are mean ± std over test pushes)\n")
    print(_table(objects))
    print("\n## With vs without kinematic optimisation (two-tailed t-tests over test pushes)\n")
    print(_tests_table(objects))
    print("\n## Goals\n")
    goals = _goals(objects)
    for text, met, detail in goals:
        print(f"- [{'met' if met else 'NOT met'}] {text}: {detail}")
    print(f"\nwall time {elapsed:.0f} s for {len(todo)} object(s) on {workers} process(es)")

    report = {
        "objects": {n: {k: v for k, v in r.items() if k != "snapshot"} for n, r in objects.items()},
        "goals": [{"goal": t, "met": m, "detail": d} for t, m, d in goals],
        "config": json.loads(config_key),
        "wall_time_s": elapsed,
    }
    json_path = args.json or out / "bench_push.json"
    _save_json(json_path, report)
    _plot_errors(objects, out / "errors.png")
    for name, res in objects.items():
        _plot_snapshots(name, res, out / f"snapshots_{name}.png")
    print(f"wrote {json_path}, {out / 'errors.png'} and snapshots_<object>.png in {out}")
    return report


if __name__ == "__main__":
    main()
