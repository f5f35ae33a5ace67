"""The push benchmark: the paper's experiment in two worlds, with trivial and oracle references.

For each object and world: 50 training and 10 test random pushes (tracker noise on, physical
parameters hidden), open-loop predictions of the test pushes by every condition of
:mod:`predictors.push_benchmark`, errors against the tracked and the true trajectories (eq. 10,
position, rotation, ADD-S), exact penetrations, the optimiser's effect on the frames it changed,
statistical tests with vs without kinematic optimisation, and compute time per simulated second.

Protocols:
- ``paper`` (default): one draw of hidden physics per object, 50 / 10 pushes, the paper's
  unpaired two-tailed t-test on the 10 test pushes (plus paired tests).
- ``powered``: ``--draws`` (5) draws of hidden physics per object, each with its own 50 / 10
  pushes: 50 paired test pushes per object, the Wilcoxon signed-rank test on per-push errors.

Worlds (``--world``, default both): ``matched`` (the object is the nominal model up to mass,
friction and centre of mass) and ``gap`` (a reality gap the physics baselines cannot fit; see
:mod:`kopt_gym.envs.push.worlds`). ``--tracker`` picks the tracker preset; ``--sweep-tracker``
runs the paper protocol for every preset (none, low, default, high) and plots error vs preset.

Prints markdown tables and the goals, writes JSON and figures. Jobs (object x world x draw) run in
parallel processes, one per core; each finished job is saved, so an interrupted run resumes
where it stopped (``--fresh`` starts over).

Examples:
    python scripts/bench_push.py                       # default run: paper protocol, both worlds
    python scripts/bench_push.py --quick --json runs/push_quick.json
    python scripts/bench_push.py --protocol powered --world gap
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

from kopt_gym import stats
from kopt_gym.envs.push.env import PUSH_OBJECTS
from kopt_gym.envs.push.worlds import WORLDS
from kopt_gym.io import atomic_path, to_jsonable
from kopt_gym.tracker import PRESETS
from predictors.push_benchmark import (
    ABLATION,
    COMPARISONS,
    CONDITIONS,
    LEARNED,
    OPTIMISED,
    BenchConfig,
    run_job,
)

PAPER_P = {"double_cylinder": 0.0041, "cylinder": 0.0021, "polyflap": 0.0081}
SNAPSHOT_FRAMES = (0, 80, 160, 240, 320)
SWEEP_PRESETS = ("none", "low", "default", "high")
TIME_BUDGET_S = 20 * 60


def _run(job: tuple[str, BenchConfig, str]) -> tuple[str, BenchConfig, dict]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # one process per core: no BLAS threads
    name, config, out_dir = job
    lines: list[str] = []
    cpu = time.process_time()
    result = run_job(name, config, Path(out_dir), log=lines.append)
    result["cpu_s"] = time.process_time() - cpu
    result["log"] = lines
    return name, config, result


def _save_json(path: Path, data: dict) -> None:
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(data), indent=1))


def quick_config(config: BenchConfig) -> BenchConfig:
    """12 / 4 pushes, small selection and tuning budgets (about 3 minutes on 2 cores)."""
    small = {"selection_pushes": 3, "selection_horizon": 90, "bandwidth_grid": (0.5, 1.0)}
    return dataclasses.replace(
        config, train=12, test=4, physics_tune_pushes=4, physics_tune_evals=20,
        optimizer_grid=(25.0, 400.0),
        kde=dataclasses.replace(config.kde, velocity_windows=(2, 4), **small),
        kde_paper=dataclasses.replace(config.kde_paper, **small),
    )  # fmt: skip


# ------------------------------------------------------------------------ aggregation


def aggregate(jobs: list[dict]) -> dict:
    """One object in one world from its jobs (draws): per-condition statistics over all test
    pushes (paired across conditions), comparisons, and what the jobs chose."""
    first = jobs[0]
    per_push: dict[str, dict[str, np.ndarray]] = {}
    conditions: dict[str, dict] = {}
    for cond in first["conditions"]:
        runs = [job["conditions"][cond] for job in jobs]
        arrays = {k: np.concatenate([r["per_push"][k] for r in runs]) for k in
                  ("err_track", "err_true", "pos_mm", "rot_deg")}  # fmt: skip
        per_push[cond] = arrays
        summary = dict(runs[0]) if len(runs) == 1 else {}
        for key, values in arrays.items():
            median, low, high = stats.median_ci(values)
            summary[key] = float(np.mean(values))
            summary[f"{key}_median"], summary[f"{key}_ci"] = median, [low, high]
            if key in ("err_track", "err_true"):
                summary[f"{key}_std"] = float(np.std(values, ddof=1))
        for key in ("penetration_mm", "penetration_finger_mm", "penetration_table_mm",
                    "penetrating_share", "seconds_per_sim_second", "penetration_max_finger_mm",
                    "adds_mm"):  # fmt: skip
            summary[key] = float(np.median([r[key] for r in runs])) if len(runs) > 1 else runs[
                0][key]  # fmt: skip
        if "corrections" in runs[0]:
            summary["corrections"] = runs[0]["corrections"] if len(runs) == 1 else [
                r["corrections"] for r in runs]  # fmt: skip
        summary["per_push"] = {k: v.tolist() for k, v in arrays.items()}
        conditions[cond] = summary
    from predictors.push_benchmark import compare

    comparisons = {
        f"{a}_vs_{b}": {ref: compare(per_push, a, b, ref) for ref in ("err_track", "err_true")}
        for a, b in COMPARISONS
        if a in per_push and b in per_push
    }
    out = {"conditions": conditions, "comparisons": comparisons, "draws": len(jobs)}
    if "kde_vs_kde_clean_opt" in comparisons:
        out["p_value_opt"] = comparisons["kde_vs_kde_clean_opt"]["err_track"]["unpaired_t_p"]
        out["p_value_opt_true"] = comparisons["kde_vs_kde_clean_opt"]["err_true"]["unpaired_t_p"]
        out["p_wilcoxon_opt_true"] = comparisons["kde_vs_kde_clean_opt"]["err_true"]["wilcoxon_p"]
    for key in ("hidden_physics", "kde_selection", "kde_paper_selection", "optimizer_choice",
                "cleaning_effect", "cleaning_effect_exp", "kde_label_agreement",
                "physics_tuned_params", "true_penetration", "timings_s", "cpu_s"):  # fmt: skip
        values = [job[key] for job in jobs if key in job]
        if values:
            out[key] = values[0] if len(values) == 1 else values
    out["snapshot"] = first["snapshot"]
    out["curves"] = first["curves"]
    return out


# ------------------------------------------------------------------------ tables


def _fmt_ci(c: dict, key: str) -> str:
    low, high = c[f"{key}_ci"]
    return f"{c[f'{key}_median']:.3f} [{low:.3f}, {high:.3f}]"


def results_table(objects: dict[str, dict]) -> str:
    rows = [
        "| object | condition | err_true median [95% CI] | err_true mean ± std | "
        "err_track median | pos mm | rot deg | ADD-S mm | pen. median mm (finger / table) | "
        "frames > 1 mm | CPU s per sim s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, res in objects.items():
        for cond, c in res["conditions"].items():
            rows.append(
                f"| {name} | {cond} | {_fmt_ci(c, 'err_true')} | {c['err_true']:.3f} ± "
                f"{c['err_true_std']:.3f} | {c['err_track_median']:.3f} | "
                f"{c['pos_mm_median']:.1f} | {c['rot_deg_median']:.1f} | {c['adds_mm']:.1f} | "
                f"{c['penetration_mm']:.2f} ({c['penetration_finger_mm']:.2f} / "
                f"{c['penetration_table_mm']:.2f}) | {100 * c['penetrating_share']:.0f} % | "
                f"{c['seconds_per_sim_second']:.3f} |"
            )
    return "\n".join(rows)


def tests_table(objects: dict[str, dict]) -> str:
    rows = [
        "| object | comparison | reference | median without | median with | share lower | "
        "p unpaired t (paper's) | p Wilcoxon | p paired t | paper p |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, res in objects.items():
        for comparison, refs in res["comparisons"].items():
            a, b = comparison.split("_vs_")
            for ref, p in refs.items():
                ca, cb = res["conditions"][a], res["conditions"][b]
                paper = PAPER_P[name] if comparison == "kde_vs_kde_clean_opt" else float("nan")
                rows.append(
                    f"| {name} | {a} vs {b} | {ref.removeprefix('err_')} | "
                    f"{ca[f'{ref}_median']:.3f} | {cb[f'{ref}_median']:.3f} | "
                    f"{100 * p['share_lower']:.0f} % | {p['unpaired_t_p']:.4f} | "
                    f"{p['wilcoxon_p']:.4f} | {p['paired_t_p']:.4f} | {paper:.4f} |"
                )
    return "\n".join(rows)


def corrections_table(objects: dict[str, dict]) -> str:
    rows = [
        "| object | use | frames changed | eq. (10) step error vs truth, median before -> after "
        "| share improved | median change pos mm | median change rot deg |",
        "|---|---|---|---|---|---|---|",
    ]

    def row(name: str, use: str, eff) -> None:
        effects = eff if isinstance(eff, list) else [eff]
        effects = [e for e in effects if e.get("frames", 0)]
        if not effects:
            rows.append(f"| {name} | {use} | 0 | - | - | - | - |")
            return
        mean = {k: float(np.mean([e[k] for e in effects])) for k in effects[0] if k != "frames"}
        frames = sum(e["frames"] for e in effects)
        rows.append(
            f"| {name} | {use} | {frames} | {mean['l1_before_median']:.4f} -> "
            f"{mean['l1_after_median']:.4f} | {100 * mean['l1_share_improved']:.0f} % | "
            f"{mean['pos_mm_change_median']:+.2f} | {mean['rot_deg_change_median']:+.2f} |"
        )

    for name, res in objects.items():
        if "cleaning_effect" in res:
            row(name, "cleaning training tracks", res["cleaning_effect"])
        if "cleaning_effect_exp" in res:
            row(name, "cleaning, paper's exp term", res["cleaning_effect_exp"])
        for cond in OPTIMISED:
            if cond in res["conditions"] and "corrections" in res["conditions"][cond]:
                row(name, f"after prediction: {cond}", res["conditions"][cond]["corrections"])
    return "\n".join(rows)


def choices_table(objects: dict[str, dict]) -> str:
    rows = ["| object | model | velocity window | bandwidth scales | held-out rollout eq. (10) |",
            "|---|---|---|---|---|"]  # fmt: skip
    for name, res in objects.items():
        for key in ("kde_selection", "kde_paper_selection"):
            for sel in res[key] if isinstance(res.get(key), list) else [res.get(key)]:
                if sel:
                    scales = ", ".join(f"{b} {v:.2g}" for b, v in sel["scales"].items())
                    rows.append(f"| {name} | {key.removesuffix('_selection')} | "
                                f"{sel.get('window', '-')} | {scales} | "
                                f"{sel['rollout_l1']:.3f} |")  # fmt: skip
        for choice in (res["optimizer_choice"] if isinstance(res.get("optimizer_choice"), list)
                       else [res.get("optimizer_choice")]):  # fmt: skip
            if choice:
                errors = ", ".join(f"{k}: {v:.3f}" for k, v in choice["rollout_l1"].items())
                rows.append(f"| {name} | optimiser c_quaternion | - | chosen "
                            f"{choice['c_quaternion']:g} | {errors} |")  # fmt: skip
    return "\n".join(rows)


# ------------------------------------------------------------------------ goals


def goals(worlds: dict[str, dict], protocol: str, wall_s: float | None) -> list:
    out = []
    for world, objects in worlds.items():
        for name, res in objects.items():
            c = res["conditions"]
            if "constant" in c:
                const = c["constant"]["err_true_median"]
                learned = {k: c[k]["err_true_median"] for k in LEARNED if k in c}
                losers = [k for k, v in learned.items() if v >= const]
                out.append((f"[{world}] {name}: every learned condition beats constant (median "
                            "err_true)", not losers,
                            f"constant {const:.3f}; losing: {losers or 'none'}"))  # fmt: skip
                if learned:
                    best = min(learned, key=learned.get)
                    out.append((f"[{world}] {name}: best learned <= half of constant", learned[
                        best] <= 0.5 * const, f"{best} {learned[best]:.3f} vs constant "
                        f"{const:.3f} (ratio {learned[best] / const:.2f})"))  # fmt: skip
            if "kde" in c and "kde_clean_opt" in c:
                a, b = c["kde"]["err_true_median"], c["kde_clean_opt"]["err_true_median"]
                comp = res["comparisons"]["kde_vs_kde_clean_opt"]["err_true"]
                out.append((f"[{world}] {name}: kde_clean_opt below kde vs truth ({protocol})",
                            b < a, f"kde {a:.3f} -> kde_clean_opt {b:.3f}; Wilcoxon p = "
                            f"{comp['wilcoxon_p']:.4f}, unpaired t p = {comp['unpaired_t_p']:.4f}"
                            f" (paper {PAPER_P[name]})"))  # fmt: skip
                if protocol == "powered":
                    out.append((f"[{world}] {name}: powered Wilcoxon p < 0.01", b < a and comp[
                        "wilcoxon_p"] < 0.01, f"p = {comp['wilcoxon_p']:.2g}"))  # fmt: skip
        if world == "gap":
            beats = []
            for name, res in objects.items():
                c = res["conditions"]
                learned = {k: c[k]["err_true_median"] for k in LEARNED if k in c}
                if learned and "physics_tuned" in c:
                    best = min(learned, key=learned.get)
                    if learned[best] < c["physics_tuned"]["err_true_median"]:
                        beats.append(f"{name} ({best})")
            out.append(
                (
                    "[gap] best learned beats physics_tuned on >= 2 of 3 objects",
                    len(beats) >= min(2, len(objects)),
                    f"on {len(beats)}: {beats}",
                )
            )
    pens = [(w, n, k, r["conditions"][k]["penetration_mm"]) for w, objs in worlds.items()
            for n, r in objs.items() for k in OPTIMISED if k in r["conditions"]]  # fmt: skip
    if pens:
        out.append(("median penetration after optimisation < 1 mm (exact geom distances)",
                    all(v < 1.0 for *_, v in pens),
                    "max " + ", ".join(f"{w}/{n}/{k} {v:.2f} mm" for w, n, k, v in
                                       sorted(pens, key=lambda x: -x[3])[:3])))  # fmt: skip
    speed = [(w, n, k, r["conditions"][k]["seconds_per_sim_second"]) for w, objs in worlds.items()
             for n, r in objs.items() for k in OPTIMISED if k in r["conditions"]]  # fmt: skip
    if speed:
        worst = max(speed, key=lambda x: x[3])
        out.append(
            (
                "optimiser on: <= 0.1 s of compute (CPU) per simulated second",
                worst[3] <= 0.1,
                f"max {worst[3]:.3f} s ({worst[0]}/{worst[1]}/{worst[2]})",
            )
        )
    if wall_s is not None:
        out.append((f"run within {TIME_BUDGET_S // 60} min on this machine", wall_s <=
                    TIME_BUDGET_S, f"{wall_s / 60:.1f} min"))  # fmt: skip
    return out


# ------------------------------------------------------------------------ figures


def plot_errors(objects: dict[str, dict], world: str, path: Path) -> None:
    from kopt_gym.plotting import plt, save_figure

    fig, axes = plt.subplots(len(objects), 1, figsize=(11, 2.9 * len(objects)), squeeze=False)
    for row, (name, res) in enumerate(objects.items()):
        ax = axes[row, 0]
        conds = list(res["conditions"])
        med = np.array([res["conditions"][c]["err_true_median"] for c in conds])
        ci = np.array([res["conditions"][c]["err_true_ci"] for c in conds]).T
        colors = ["tab:gray" if c.startswith(("constant", "physics")) else
                  "tab:orange" if c == "kde_oracle" else "tab:blue" for c in conds]  # fmt: skip
        ax.bar(range(len(conds)), med, yerr=np.abs(ci - med), color=colors, capsize=3)
        ax.set_xticks(range(len(conds)), conds, rotation=25, fontsize=7, ha="right")
        ax.set_ylabel("eq. (10) error vs truth")
        ax.set_title(f"{name} ({world} world)", fontsize=9)
    fig.suptitle("Prediction error per condition: median and 95 % bootstrap interval over test "
                 "pushes (paper's Fig. 5)")  # fmt: skip
    fig.tight_layout()
    save_figure(fig, path)


def plot_curves(objects: dict[str, dict], world: str, path: Path) -> None:
    from kopt_gym.plotting import plt, save_figure

    fig, axes = plt.subplots(1, len(objects), figsize=(5 * len(objects), 3.6), squeeze=False)
    for col, (name, res) in enumerate(objects.items()):
        ax = axes[0, col]
        for cond, curve in res["curves"].items():
            style = "--" if cond.startswith(("constant", "physics")) else "-"
            ax.plot(np.arange(len(curve)) / 30.0, curve, style, label=cond, lw=1)
        ax.set_xlabel("time s")
        ax.set_ylabel("median eq. (10) step error vs truth")
        ax.set_title(f"{name} ({world})", fontsize=9)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path)


def plot_snapshots(name: str, res: dict, world: str, path: Path) -> None:
    from kopt_gym.geometry import transform_points
    from kopt_gym.plotting import plt, save_figure

    snap = res["snapshot"]
    points = np.asarray(snap["points"])
    shown = [c for c in ("kde", "kde_clean_opt", "physics_tuned") if c in snap["predicted"]]
    shown = shown or list(snap["predicted"])[:3]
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
                world_points = transform_points(np.asarray(poses[frame]), points)
                ax.scatter(world_points[:, 0], world_points[:, 1], s=0.5, color=color,
                           alpha=0.5, label=label)  # fmt: skip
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
    fig.suptitle(f"{name} ({world}): top-down, test push seed {snap['seed']} (paper's Figs. 6-8)")
    fig.tight_layout()
    save_figure(fig, path)


def plot_sweep(sweep: dict[str, dict], path: Path) -> None:
    from kopt_gym.plotting import plt, save_figure

    presets = list(sweep)
    objects = list(next(iter(sweep.values())))
    fig, axes = plt.subplots(1, len(objects), figsize=(5 * len(objects), 3.6), squeeze=False)
    for col, name in enumerate(objects):
        ax = axes[0, col]
        for cond in sweep[presets[0]][name]["conditions"]:
            values = [sweep[p][name]["conditions"][cond]["err_true_median"] for p in presets]
            ax.plot(presets, values, "o-", label=cond, lw=1, ms=3)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("tracker preset")
        ax.set_ylabel("median eq. (10) error vs truth")
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path)


# ------------------------------------------------------------------------ main


def _run_jobs(jobs: list[tuple[str, BenchConfig]], out: Path, workers: int, fresh: bool) -> dict:
    """Run (or reuse) every job; returns ``{(world, tracker, draw, object): result}``."""
    results: dict[tuple, dict] = {}
    todo = []
    for name, config in jobs:
        key = (config.world, config.tracker, config.draw, name)
        saved = out / f"result_{config.world}_{config.tracker}_d{config.draw}_{name}.json"
        config_key = json.dumps(to_jsonable(dataclasses.asdict(config)), sort_keys=True)
        if saved.exists() and not fresh:
            data = json.loads(saved.read_text())
            if data.get("config_key") == config_key:
                results[key] = data["result"]
                continue
        todo.append((name, config, str(out)))
    if len(todo) < len(jobs):
        print(f"resuming: reusing {len(jobs) - len(todo)} saved job result(s)")
    workers = max(1, min(workers, len(todo)))
    bar = tqdm(total=len(todo), desc="jobs (object x world x draw)", unit="job")
    if workers == 1:
        finished = map(_run, todo)
    else:
        context = multiprocessing.get_context("spawn")
        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context)
        finished = (f.result() for f in concurrent.futures.as_completed(
            [pool.submit(_run, job) for job in todo]))  # fmt: skip
    for name, config, result in finished:
        for line in result.pop("log"):
            tqdm.write(line)
        config_key = json.dumps(to_jsonable(dataclasses.asdict(config)), sort_keys=True)
        saved = out / f"result_{config.world}_{config.tracker}_d{config.draw}_{name}.json"
        _save_json(saved, {"config_key": config_key, "result": result})
        results[(config.world, config.tracker, config.draw, name)] = result
        bar.update()
    bar.close()
    return results


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--objects", nargs="+", default=list(PUSH_OBJECTS),
                        choices=list(PUSH_OBJECTS))  # fmt: skip
    parser.add_argument("--conditions", nargs="+", default=list(CONDITIONS),
                        choices=list(CONDITIONS))  # fmt: skip
    parser.add_argument("--world", default="both", choices=[*WORLDS, "both"])
    parser.add_argument("--protocol", default="paper", choices=["paper", "powered"])
    parser.add_argument("--draws", type=int, default=5, help="hidden-physics draws (powered)")
    parser.add_argument("--tracker", default="default", choices=list(PRESETS))
    parser.add_argument("--ablation", action="store_true",
                        help="the KDE from the paper's settings to ours, one change at a time "
                        "(conditions constant, abl_*; not in the default run)")  # fmt: skip
    parser.add_argument(
        "--sweep-tracker",
        action="store_true",
        help=f"paper protocol for each tracker preset {SWEEP_PRESETS}",
    )
    parser.add_argument("--train", type=int, default=50)
    parser.add_argument("--test", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--quick", action="store_true", help="12 training and 4 test pushes, small budgets (~3 min)"
    )
    parser.add_argument("--out", type=Path, default=Path("runs/bench_push"),
                        help="datasets, per-job results and figures")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="results JSON (default OUT/...)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--fresh", action="store_true", help="ignore saved job results")
    args = parser.parse_args(argv)
    if args.draws < 1 or args.train < 5 or args.test < 1:
        parser.error("--draws >= 1, --train >= 5 and --test >= 1 are needed")

    conditions = ("constant", *ABLATION) if args.ablation else tuple(args.conditions)
    base = BenchConfig(train=args.train, test=args.test, seed=args.seed, conditions=conditions)
    if args.quick:
        base = quick_config(base)
    worlds = list(WORLDS) if args.world == "both" else [args.world]
    if args.sweep_tracker:
        worlds = worlds[:1] if args.world != "both" else ["matched"]
    trackers = list(SWEEP_PRESETS) if args.sweep_tracker else [args.tracker]
    draws = range(args.draws) if args.protocol == "powered" else range(1)
    tag = ("quick" if args.quick else "full") + ("_ablation" if args.ablation else "")
    out = args.out / tag / f"seed{args.seed}"
    out.mkdir(parents=True, exist_ok=True)

    jobs = [(name, dataclasses.replace(base, world=w, tracker=t, draw=d))
            for t in trackers for w in worlds for d in draws for name in args.objects]  # fmt: skip
    start = time.perf_counter()
    results = _run_jobs(jobs, out, args.workers, args.fresh)
    elapsed = time.perf_counter() - start

    by_tracker: dict[str, dict[str, dict]] = {}
    for t in trackers:
        by_tracker[t] = {
            w: {name: aggregate([results[(w, t, d, name)] for d in draws])
                for name in args.objects}
            for w in worlds
        }  # fmt: skip
    report_worlds = by_tracker[args.tracker if args.tracker in by_tracker else trackers[0]]
    protocol = args.protocol
    for world, objects in report_worlds.items():
        print(f"\n## {world} world, {protocol} protocol, tracker '{args.tracker}'\n")
        print(results_table(objects))
        print(f"\n### With vs without kinematic optimisation ({world})\n")
        print(tests_table(objects))
        print(f"\n### The optimiser on the frames it changed: error vs truth ({world})\n")
        print(corrections_table(objects))
        print(f"\n### What the training pushes chose ({world})\n")
        print(choices_table(objects))
    if args.sweep_tracker:
        print("\n## Error vs tracker preset (median err_true)\n")
        header = "| object | condition | " + " | ".join(trackers) + " |"
        print(header + "\n|---|---|" + "---|" * len(trackers))
        for name in args.objects:
            for cond in conditions:
                values = [by_tracker[t][worlds[0]][name]["conditions"][cond]["err_true_median"]
                          for t in trackers]  # fmt: skip
                print(f"| {name} | {cond} | " + " | ".join(f"{v:.3f}" for v in values) + " |")
    print("\n## Goals\n")
    goal_list = goals(report_worlds, protocol, None if args.quick else elapsed)
    for text, met, detail in goal_list:
        print(f"- [{'met' if met else 'NOT met'}] {text}: {detail}")
    print(f"\nwall time {elapsed:.0f} s for {len(jobs)} job(s) on {args.workers} process(es)")

    def strip(objects: dict) -> dict:
        return {n: {k: v for k, v in r.items() if k not in ("snapshot",)} for n, r in
                objects.items()}  # fmt: skip

    report = {
        "protocol": protocol,
        "tracker": args.tracker,
        "seed": args.seed,
        "worlds": {w: {"objects": strip(objs)} for w, objs in report_worlds.items()},
        "goals": [{"goal": t, "met": bool(m), "detail": d} for t, m, d in goal_list],
        "config": to_jsonable(dataclasses.asdict(base)),
        "wall_time_s": elapsed,
    }
    if args.sweep_tracker:
        report["sweep_tracker"] = {t: {w: {"objects": strip(o)} for w, o in ws.items()}
                                   for t, ws in by_tracker.items()}  # fmt: skip
        plot_sweep({t: ws[worlds[0]] for t, ws in by_tracker.items()}, out / "sweep_tracker.png")
    json_path = args.json or out / f"bench_push_{protocol}.json"
    _save_json(json_path, report)
    for world, objects in report_worlds.items():
        plot_errors(objects, world, out / f"errors_{world}.png")
        plot_curves(objects, world, out / f"curves_{world}.png")
        for name, res in objects.items():
            plot_snapshots(name, res, world, out / f"snapshots_{world}_{name}.png")
    print(f"wrote {json_path} and figures (errors_*, curves_*, snapshots_*) in {out}")
    return report


if __name__ == "__main__":
    main()
