"""The moving-object grasp planner on Handover-v0: the paper's Tables 1-3, success vs speed
(Akinola et al.), baselines, DE vs Jacobian IK and the planning cycle rate.

- Table 1: ``--episodes`` trials per test object on ``random`` motion (nominal speed of
  ``baselines.handover_benchmark.MOTION_SETTINGS``): switches (global plans, eq. 11) in the first
  three trials, success rate (pooled over objects with a Wilson 95 % interval), failure
  categories with the planner's phase at each failure (``track``, ``approach``, ``close``,
  ``hold``, ``retreat``; JSON ``failure_phases``), regrasps (reopened holds) and rejected
  grips (closed off their expected width or never settled: reopened before the release); the
  baselines (scripted reference policy with the true pose, ``paper`` = Algorithm 1 as published
  (pure DE IK on the raw tracked pose, the generator's first N, no antipodal / executability /
  jaw-symmetry / width tests), fixed grasp = never switch, always switch = delta_w 0, Jacobian
  IK) on ``--baseline-episodes`` trials per object, each with an exact McNemar p against the
  planner on the same (object, seed) trials and what it cost (median policy ms per step and
  ``track`` cycle ms; the env waits for the policy, so a success rate alone does not say a
  policy keeps up with 30 Hz: mink's Jacobian IK solves the N x m waypoints one at a time).
- Table 2: N = 10 / 20 / 30 on the semi-controlled tracks (``track_translate`` +
  ``track_rotate``, tracking only for ``--track-seconds``, ``--track-seeds`` seeded
  episodes per track) of big can, dishwash, lego toy: switches (summed over the cell's tracks)
  and average task-space error (eq. 9 of the followed trajectory; JSON adds its median). One
  seed per track (the default, for the 20-min budget) leaves the trends to a few transients:
  on seeds 3000-3003 (8 tracks per cell, ~20 min for Tables 2-3 alone) big can's switches fell
  59 / 50 / 44 / 37 with delta_c, on seed 1's two tracks they did not (12 / 13 / 14 / 10).
- Table 3: delta_c = 0.2 / 0.4 / 0.6 / 0.8 at N = 20, same tracks.
- ``--sections ... tables_paper`` (not in the default run, ~8 min more on 2 cores): Tables 2-3
  once more with Algorithm 1 as published (the ``paper`` variant: pure DE IK). The planner's
  Gauss-Newton polish brings eq. (9) to its floor (~1e-4-1e-2) whatever N, so its Table 2
  ranks transients; the published IK leaves 0.2-0.7, the paper's range, for N to act on (JSON
  ``table2_paper``, ``table3_paper``; their own goal lines; figure ``*_table2.png``).
- Speed: success and time to the release against object speed for linear, sinusoid, circular.
- IK: DE (paper / with Gauss-Newton polish) vs mink Jacobian IK on the first 20 grasps.
- Global planner: the seeded lazy roadmap (the policy's default) vs OMPL's PRM (0.5 s budget)
  on 5 blocked joint-space queries per tracked object's reset scene (1 object in ``--quick``),
  each planned twice by new planners: solved, seconds per query (and per env step), path
  length, a 4x finer collision re-check, and whether the second plan repeats the first.
- Cycle rate: the median ``track`` cycle (Algorithm 1 proper: IK for all N = 20 hypotheses,
  selection, planning) of the Table 1 episodes and of Table 2's N = 20 episodes (continuous
  tracking), the slower of the two judged, against the env step in the same processes; beside
  it the median over every cycle of the Table 1 episodes (the approach, close and hold cycles
  are cheaper), the figure reported before Dec 23.

Prints markdown, ending with issue 10's goals, each ``[met]`` or ``[NOT met]`` with its numbers
(:func:`baselines.planner_benchmark.handover_goals`: Table 1 success >= 95 %, the planner's
success above every baseline's on the same trials, Table 2's error and Table 3's switches
falling on every object, i.e. never rising and lower at the end than at the start, and a cycle
of at least 30 Hz); writes ``--json`` (layout of issue 10, plus ``"goals"``) and figures (task
error vs time with switches; success vs speed) next to it. Jobs run in ``--workers`` processes
and are cached under ``--out`` (resume).

Examples:
    python scripts/bench_handover.py --quick --seed 0 --json runs/bench_handover_quick.json
    python scripts/bench_handover.py --seed 0 --json runs/bench_handover.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small GEMMs; one process per core

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy import stats as scipy_stats  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

from baselines.handover_benchmark import MOTION_SETTINGS  # noqa: E402
from baselines.planner_benchmark import (  # noqa: E402
    PAPER_TABLES,
    SAME_TRIALS,
    global_planner_comparison,
    handover_goals,
    ik_comparison,
    outcome_counts,
    run_jobs,
)
from kopt_gym.envs.handover import TEST_OBJECTS  # noqa: E402
from kopt_gym.io import atomic_path, to_jsonable  # noqa: E402

TRACK_OBJECTS = ("big_can", "dishwash", "lego_toy")
TRACKS = ("track_translate", "track_rotate")
SECTIONS = (
    "table1",
    "baselines",
    "table2",
    "table3",
    "speed",
    "ik",
    "global_planner",
    "tables_paper",
)
# tables_paper (Tables 2-3 with Algorithm 1 as published) adds ~8 min on 2 cores: the default
# run keeps to its 20-min budget without it
DEFAULT_SECTIONS = tuple(s for s in SECTIONS if s != "tables_paper")
# Tables 2-3 per policy variant: (variant, suffix of its tables' tags and JSON keys)
TABLE_VARIANTS = (("planner", ""), ("paper", "_paper"))
TABLES = tuple(f"table{k}{suffix}" for _, suffix in TABLE_VARIANTS for k in (2, 3))
BASELINES = ("scripted", "paper", "fixed_grasp", "always_switch", "jacobian_ik")


def _track_stats(results: list[dict]) -> dict:
    switches = sum(e["summary"]["switches"] for r in results for e in r["episodes"])
    errors = [e["summary"]["task_error"] for r in results for e in r["episodes"]
              if e["summary"]["task_error"] is not None]  # fmt: skip
    return {
        "switches": int(switches),
        "task_error": float(np.mean(errors)) if errors else None,
        "task_error_median": float(np.median(errors)) if errors else None,
        "tracks": sum(len(r["episodes"]) for r in results),
    }


def table_jobs(sections: set, tracks: tuple, seeds: list[int], seconds: float) -> list[tuple]:
    """Tables 2-3's jobs (tracking only, the grasp never permitted): the planner's when
    ``table2`` or ``table3`` is wanted (Table 3's deltas only for ``table3``), Algorithm 1 as
    published (``paper``, tags ``table2_paper`` / ``table3_paper``) for ``tables_paper``;
    Table 3's delta_c = 0.2 is Table 2's N = 20 run."""
    wanted = {  # variant: (Table 2, Table 3)
        "planner": (bool({"table2", "table3"} & sections), "table3" in sections),
        "paper": ("tables_paper" in sections,) * 2,
    }
    jobs = []
    for obj in TRACK_OBJECTS:
        for track in tracks:
            for variant, suffix in TABLE_VARIANTS:
                table2, table3 = wanted[variant]
                for n in (10, 20, 30) if table2 else ():
                    jobs.append((variant, obj, track, {},
                                 {"n_hypotheses": n, "permit_grasp": False}, seeds, seconds,
                                 f"table2{suffix}:{n}"))  # fmt: skip
                for delta in (0.4, 0.6, 0.8) if table3 else ():
                    jobs.append((variant, obj, track, {},
                                 {"delta_c": delta, "permit_grasp": False}, seeds, seconds,
                                 f"table3{suffix}:{delta}"))  # fmt: skip
    return jobs


def track_tables(by_tag: dict[str, list]) -> dict[str, dict]:
    """``{table: {object: {value: _track_stats}}}`` for each of :data:`TABLES` from the
    finished ``(job, result)`` pairs by tag; a Table 3 that ran gets delta_c = 0.2 from its
    Table 2's N = 20 cell (empty objects where a table did not run)."""
    tables: dict = {name: {o: {} for o in TRACK_OBJECTS} for name in TABLES}
    for tag, items in by_tag.items():
        name, _, value = tag.partition(":")
        if name not in tables:
            continue
        for obj in TRACK_OBJECTS:
            tables[name][obj][value] = _track_stats([r for job, r in items if job[1] == obj])
    for _, suffix in TABLE_VARIANTS:
        table2, table3 = tables[f"table2{suffix}"], tables[f"table3{suffix}"]
        for obj in TRACK_OBJECTS:
            if table3[obj]:
                cells = {**table3[obj], "0.2": table2[obj]["20"]}
                table3[obj] = {k: cells[k] for k in ("0.2", "0.4", "0.6", "0.8")}
    return tables


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="episode seeds are 1000 * seed + i")
    parser.add_argument("--quick", action="store_true", help="fewer trials, shorter tracks")
    parser.add_argument("--episodes", type=int, default=None, help="Table 1 trials per object")
    parser.add_argument("--baseline-episodes", type=int, default=None)
    parser.add_argument("--track-seconds", type=float, default=None)
    parser.add_argument("--track-seeds", type=int, default=1,
                        help="Tables 2-3: seeded episodes per track and cell")  # fmt: skip
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--out", type=Path, default=Path("runs/bench_handover"))
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--objects", nargs="+", default=list(TEST_OBJECTS),
                        help="Table 1 / baseline objects")  # fmt: skip
    parser.add_argument("--sections", nargs="+", default=list(DEFAULT_SECTIONS), choices=SECTIONS,
                        help="experiments to run (default all but tables_paper)")  # fmt: skip
    args = parser.parse_args(argv)
    sections = set(args.sections)
    quick = args.quick
    episodes = args.episodes or (1 if quick else 10)
    base_episodes = args.baseline_episodes or (1 if quick else 3)
    track_seconds = args.track_seconds or (4.0 if quick else 20.0)
    if args.track_seeds < 1:
        parser.error(f"--track-seeds must be >= 1, got {args.track_seeds}")
    track_seeds = [1000 * args.seed + i for i in range(args.track_seeds)]
    seeds = [1000 * args.seed + i for i in range(episodes)]
    speeds = (0.05, 0.1) if quick else (0.05, 0.1, 0.2)
    speed_objects = ("big_can",) if quick else TRACK_OBJECTS
    random_kwargs = dict(MOTION_SETTINGS["random"])
    jobs = []
    objects = tuple(args.objects)
    baseline_objects = tuple(o for o in objects if o in TRACK_OBJECTS) if quick else objects
    tracks = TRACKS[:1] if quick else TRACKS
    for obj in objects:
        if "table1" in sections or "baselines" in sections:
            jobs.append(("planner", obj, "random", random_kwargs, {}, seeds, 30.0, "table1"))
        if obj not in baseline_objects or "baselines" not in sections:
            continue
        for variant in BASELINES:
            jobs.append((variant, obj, "random", random_kwargs, {}, seeds[:base_episodes], 30.0,
                         "baseline"))  # fmt: skip
    jobs += table_jobs(sections, tracks, track_seeds, track_seconds)
    for motion in ("linear", "sinusoid", "circular") if "speed" in sections else ():
        for speed in speeds:
            for obj in speed_objects:
                jobs.append(("planner", obj, motion, {"speed": speed}, {},
                             seeds[: 1 if quick else 3], 30.0, f"speed:{speed}"))  # fmt: skip
    bar = tqdm(total=len(jobs), desc="handover jobs")
    results = run_jobs(jobs, args.out / f"seed{args.seed}", args.workers,
                       progress=lambda _: bar.update())  # fmt: skip
    bar.close()
    by_tag: dict = {}
    for job, result in zip(jobs, results, strict=True):
        by_tag.setdefault(job[7], []).append((job, result))

    table1 = {}
    lines = ["## Table 1: random motion, success and switches",
             "", "| object | switches T-1 / T-2 / T-3 | success % | failures | regrasps | "
             "rejected grips |", "|---|---|---|---|---|---|"]  # fmt: skip
    for job, result in by_tag.get("table1", []):
        eps = result["episodes"]
        counts = outcome_counts(eps)
        sw = [e["summary"]["switches"] for e in eps[:3]]
        rate = counts["success"] / len(eps)
        fails = {o: c for o, c in counts.items() if o != "success" and c}
        phases = _failure_phases(eps)
        regrasps = sum(e["summary"].get("regrasps", 0) for e in eps)
        rejected = sum(e["summary"].get("grip_rejections", 0) for e in eps)
        table1[job[1]] = {"success_rate": rate, "switches": sw, "failures": fails,
                          "failure_phases": phases, "regrasps": regrasps,
                          "grip_rejections": rejected}  # fmt: skip
        lines.append(f"| {job[1]} | {' / '.join(map(str, sw))} | {100 * rate:.0f} | "
                     f"{_format_failures(fails, phases)} | {regrasps} | {rejected} |")  # fmt: skip
    table1_overall = None
    if table1:
        trials = [e for _, r in by_tag["table1"] for e in r["episodes"]]
        wins = sum(e["outcome"] == "success" for e in trials)
        ci = scipy_stats.binomtest(wins, len(trials)).proportion_ci(method="wilson")
        table1_overall = {"success_rate": wins / len(trials), "trials": len(trials),
                          "success_ci95": [float(ci.low), float(ci.high)]}  # fmt: skip
        lines.append(f"| **all** ({wins} / {len(trials)}) | | **{100 * wins / len(trials):.1f}** "
                     f"(95 % CI {100 * ci.low:.1f}-{100 * ci.high:.1f}) | | |")  # fmt: skip

    baselines = {}
    lines += ["", "## Baselines (random motion, same objects and seeds)", "",
              "The env waits for the policy (lockstep): compute costs no simulated time, so a "
              "success rate does not say the policy keeps up with the 30 Hz control rate; the "
              "last two columns say what it cost (median over the episodes).", "",
              "| policy | success % | episodes | failures | McNemar p vs planner "
              "| policy ms per step | `track` cycle ms |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
    groups: dict = {}
    for job, result in by_tag.get("baseline", []):
        groups.setdefault(job[0], []).extend({**e, "object": job[1]} for e in result["episodes"])
    planner_same = [
        {**e, "object": job[1]}
        for job, r in by_tag.get("table1", [])
        if job[1] in baseline_objects
        for e in r["episodes"][:base_episodes]
    ]
    groups = {SAME_TRIALS: planner_same, **groups} if groups else {}
    for name, eps in groups.items():
        counts = outcome_counts(eps)
        rate = counts["success"] / len(eps)
        fails = {o: c for o, c in counts.items() if o != "success" and c}
        p = None if name == SAME_TRIALS else _mcnemar(planner_same, eps)
        policy_ms = _median_of(eps, lambda e: e.get("policy_ms"))
        track_ms = _track_cycles({name: eps}).get(name, (None,))[0]  # None: no track cycle
        baselines[name] = {"success_rate": rate, "episodes": len(eps), "failures": fails,
                           "mcnemar_p": p, "policy_ms": policy_ms,
                           "track_cycle_ms": track_ms}  # fmt: skip
        lines.append(f"| {name} | {100 * rate:.0f} | {len(eps)} | {fails or '-'} | "
                     f"{'-' if p is None else f'{p:.3g}'} | {_ms(policy_ms)} | "
                     f"{_ms(track_ms)} |")  # fmt: skip

    tables = track_tables(by_tag)
    table2, table3 = tables["table2"], tables["table3"]
    paper_ran = any(tables["table2_paper"].values())
    per_cell = f"{len(tracks) * args.track_seeds} tracks of {track_seconds:g} s per cell"
    titled = [
        (f"Table 2: hypotheses N ({per_cell})", table2, "N"),
        (f"Table 3: switching threshold delta_c, N = 20 ({per_cell})", table3, "delta_c"),
    ]
    if paper_ran:
        titled += [(f"Table 2, {PAPER_TABLES} (`paper`): hypotheses N ({per_cell})",
                    tables["table2_paper"], "N"),
                   (f"Table 3, {PAPER_TABLES} (`paper`): switching threshold delta_c, N = 20 "
                    f"({per_cell})", tables["table3_paper"], "delta_c")]  # fmt: skip
    for title, table, label in titled:
        lines += ["", f"## {title}", "", f"| object | {label} | switches | avg task-space error |",
                  "|---|---|---|---|"]  # fmt: skip
        for obj, rows in table.items():
            for value, stats in rows.items():
                err = "-" if stats["task_error"] is None else f"{stats['task_error']:.3g}"
                lines.append(f"| {obj} | {value} | {stats['switches']} | {err} |")

    speed: dict = {}
    lines += ["", "## Success vs object speed (Akinola-style)", "",
              "| motion | speed m/s | success % | median time to release s |",
              "|---|---|---|---|"]  # fmt: skip
    for tag, items in by_tag.items():
        if not tag.startswith("speed"):
            continue
        for job, result in items:
            cell = speed.setdefault(job[2], {}).setdefault(tag.split(":")[1], [])
            cell.extend(result["episodes"])
    for motion, cells in speed.items():
        for value, eps in list(cells.items()):
            counts = outcome_counts(eps)
            times = [e["release_time"] for e in eps if e["outcome"] == "success"]
            cells[value] = {"success_rate": counts["success"] / len(eps),
                            "time_s": float(np.median(times)) if times else None}  # fmt: skip
            t = "-" if not times else f"{np.median(times):.1f}"
            lines.append(f"| {motion} | {value} | {100 * cells[value]['success_rate']:.0f} | {t} |")

    planner_eps = [e for _, r in by_tag.get("table1", []) for e in r["episodes"]]
    table2_eps = [e for _, r in by_tag.get("table2:20", []) for e in r["episodes"]]
    track_ms = _track_cycles({"Table 1": planner_eps, "Table 2, N = 20": table2_eps})
    cycle_ms = env_ms = cycle_hz = all_cycle_ms = None
    if track_ms:
        cycle_ms = max(v[0] for v in track_ms.values())  # the goal takes the slower
        cycle_hz = 1e3 / cycle_ms
        env_ms = float(np.median([e["env_ms"] for e in planner_eps + table2_eps]))
        lines += ["", "## Cycle rate (N = 20)", "",
                  "`track` cycles (Algorithm 1 proper: IK for all N, selection, planning), median "
                  "of the episodes' medians:"]  # fmt: skip
        lines += [f"- {name}: {m:.1f} ms = {1e3 / m:.1f} Hz ({lo:.1f}-{hi:.1f} ms, {n} episodes)"
                  for name, (m, lo, hi, n) in track_ms.items()]  # fmt: skip
        lines.append(f"- the slower: **{cycle_hz:.1f} Hz**; env step {env_ms:.2f} ms in the same "
                     f"processes (cycle / env step = {cycle_ms / env_ms:.1f})")  # fmt: skip
        if planner_eps:
            all_cycle_ms = float(np.median([e["policy_ms"] for e in planner_eps]))
            lines.append(
                f"- every cycle of the Table 1 episodes (approach, close and hold included): "
                f"{all_cycle_ms:.1f} ms = {1e3 / all_cycle_ms:.1f} Hz"
            )
        summaries = [e["summary"] for e in planner_eps + table2_eps]
        if summaries and all("global_queries" in s for s in summaries):
            longest = [s["global_plan_ms_max"] for s in summaries if s["global_plan_ms_max"]]
            calls = sum(s["global_queries"] for s in summaries)
            built = sum(s["global_roadmap_queries"] for s in summaries)
            lines.append(
                f"- global planner over these episodes: {calls} calls, {built} with a blocked "
                f"straight segment (a roadmap built), the longest "
                + (f"{max(longest):.0f} ms" if longest else "-")
            )
    ik = ik_comparison(seed=args.seed) if "ik" in sections else {}
    if ik:
        lines += ["", "## IK: DE vs Jacobian (mink), approach + grip waypoints of 20 grasps", "",
                  f"env step in the same process: {ik['env_step_ms']:.2f} ms", "",
                  "| IK | ms per cycle | position cm (median) | rotation deg (median) | "
                  "eq. 8 error | colliding |", "|---|---|---|---|---|---|"]  # fmt: skip
        for name in ("de_paper", "de_polish", "jacobian_mink"):
            row = ik[name]
            lines.append(
                f"| {name} | {row['ms_per_cycle']:.1f} | {row['position_cm_median']:.2f} | "
                f"{row['rotation_deg_median']:.1f} | {row['task_error_median']:.4f} | "
                f"{100 * row['colliding']:.0f} % |"
            )
    prm = (global_planner_comparison(speed_objects, seed=args.seed)
           if "global_planner" in sections else {})  # fmt: skip
    if prm:
        lines += ["", f"## Global planner: {prm['queries']} blocked queries, each planned twice",
                  "", f"env step in the same process: {prm['env_step_ms']:.2f} ms", "",
                  "| planner | solved | s per query (median, max) | median / env step | "
                  "path rad (median) | free at 0.005 rad | second plan identical |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for name in ("roadmap", "ompl"):
            if name in prm:
                row = prm[name]
                path = "-" if row["path_rad_median"] is None else f"{row['path_rad_median']:.2f}"
                fine = "-" if row["fine_free"] is None else f"{100 * row['fine_free']:.0f} %"
                lines.append(
                    f"| {name} | {100 * row['solved']:.0f} % | {row['seconds_median']:.3f}, "
                    f"{row['seconds_max']:.3f} | "
                    f"{1e3 * row['seconds_median'] / prm['env_step_ms']:.0f} | {path} | {fine} | "
                    f"{100 * row['repeatable']:.0f} % |"
                )
    out = {"table1": table1, "table1_overall": table1_overall, "table2": table2,
           "table3": table3,
           **({name: tables[name] for name in ("table2_paper", "table3_paper")}
              if paper_ran else {}),
           "speed": speed,
           "cycle_hz": cycle_hz, "env_step_ms": env_ms, "cycle_ms": cycle_ms,
           "cycle_ms_all_phases": all_cycle_ms,
           "cycle_ms_track": {name: v[0] for name, v in track_ms.items()},
           "baselines": baselines, "ik": ik, "global_planner": prm,
           "settings": {"seed": args.seed, "quick": quick, "episodes": episodes,
                        "baseline_episodes": base_episodes, "track_seconds": track_seconds,
                        "track_seeds": args.track_seeds,
                        "machine": platform.platform(), "load": os.getloadavg()}}  # fmt: skip
    out["goals"] = handover_goals(out)
    lines += ["", "## Goals (issue 10)", ""]
    lines += [f"- [{'met' if g['met'] else 'NOT met'}] {g['goal']}: {g['detail']}"
              for g in out["goals"]]  # fmt: skip
    print("\n".join(lines))
    if args.json is not None:
        with atomic_path(args.json, suffix=".json") as tmp:
            tmp.write_text(json.dumps(to_jsonable(out), indent=1))
        _figures(by_tag, speed, args.json.with_suffix(""), args.seed, tables)
    return out


def _track_cycles(groups: dict[str, list[dict]]) -> dict[str, tuple[float, float, float, int]]:
    """Per group of planner episodes: the median, lowest and highest of the episodes' median
    ``track`` cycle (ms) and how many episodes had one (groups without any are left out)."""
    out = {}
    for name, eps in groups.items():
        values = [e["summary"].get("track_cycle_ms_median") for e in eps if "summary" in e]
        values = [v for v in values if v is not None]
        if values:
            out[name] = (float(np.median(values)), min(values), max(values), len(values))
    return out


def _failure_phases(episodes: list[dict]) -> dict[str, dict[str, int]]:
    """``{outcome: {phase: count}}`` of the failed episodes: the planner's phase at the last
    cycle (``final_phase`` of its summary; ``unknown`` for results cached before it was
    recorded)."""
    phases: dict[str, dict[str, int]] = {}
    for e in episodes:
        if e["outcome"] != "success":
            phase = e["summary"].get("final_phase") or "unknown"
            cell = phases.setdefault(e["outcome"], {})
            cell[phase] = cell.get(phase, 0) + 1
    return phases


def _format_failures(fails: dict[str, int], phases: dict[str, dict[str, int]]) -> str:
    """``collided_person 2 (approach 1, close 1); dropped 1 (hold 1)`` or ``-``."""
    if not fails:
        return "-"
    parts = []
    for outcome, count in fails.items():
        where = ", ".join(f"{p} {c}" for p, c in sorted(phases.get(outcome, {}).items()))
        parts.append(f"{outcome} {count}" + (f" ({where})" if where else ""))
    return "; ".join(parts)


def _median_of(episodes: list[dict], value) -> float | None:
    """Median of ``value(episode)`` over the episodes that record it (None if none does)."""
    values = [v for v in map(value, episodes) if v is not None]
    return float(np.median(values)) if values else None


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _mcnemar(ours: list[dict], theirs: list[dict]) -> float | None:
    """Exact McNemar p (two-sided binomial test on the discordant pairs) of success on the same
    trials, paired by (object, seed); None when no trial pairs."""
    mine = {(e["object"], e["seed"]): e["outcome"] == "success" for e in ours}
    pairs = [(mine[k], e["outcome"] == "success") for e in theirs
             if (k := (e["object"], e["seed"])) in mine]  # fmt: skip
    if not pairs:
        return None
    only_ours = sum(a and not b for a, b in pairs)
    only_theirs = sum(b and not a for a, b in pairs)
    if only_ours + only_theirs == 0:
        return 1.0
    return float(scipy_stats.binomtest(only_ours, only_ours + only_theirs).pvalue)


def _figures(by_tag: dict, speed: dict, stem: Path, seed: int = 0,
             tables: dict | None = None) -> None:  # fmt: skip
    import gymnasium as gym

    from baselines.grasp_planner.contact_model import default_generator, scan_features
    from baselines.grasp_planner.rendering import plot_hypotheses
    from kopt_gym.plotting import plt, save_figure

    for obj in TRACK_OBJECTS:  # Fig. 6-like: the top hypotheses on each test cloud
        env = gym.make("kopt_gym/Handover-v0", object=obj)
        _, info = env.reset(seed=seed)
        scan = info["object_scan"]
        hyp = default_generator().generate(scan_features(scan), 10)
        title = f"{obj}: top 10 grasp hypotheses (red best, blue second)"
        plot_hypotheses(scan.points, hyp, f"{stem}_hypotheses_{obj}.png", title=title)
        env.close()

    items = [(job, r) for job, r in by_tag.get("table2:20", [])][:3]
    if items:
        fig, axes = plt.subplots(len(items), 1, figsize=(8, 2.4 * len(items)), squeeze=False)
        for ax, (job, result) in zip(axes[:, 0], items, strict=False):
            trace = np.array(result["episodes"][0]["trace"], dtype=float)
            ax.plot(trace[:, 0], trace[:, 1], color="tab:red", lw=1, label="current trajectory")
            sw = trace[:, 2] > 0
            ax.plot(trace[sw, 0], trace[sw, 1], "D", color="k", ms=4, label="global switch")
            ax.set_title(f"{job[1]} {job[2]}", fontsize=9)
            ax.set_ylabel("eps_r (eq. 9)")
        axes[-1, 0].set_xlabel("time (s)")
        axes[0, 0].legend(fontsize=7)
        save_figure(fig, f"{stem}_task_error.png")
    plot_table2(tables or {}, f"{stem}_table2.png")
    if speed:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for motion, cells in speed.items():
            xs = sorted(cells, key=float)
            ax.plot([float(x) for x in xs], [100 * cells[x]["success_rate"] for x in xs], "o-",
                    label=motion)  # fmt: skip
        ax.set_xlabel("object speed (m/s)")
        ax.set_ylabel("success %")
        ax.legend()
        save_figure(fig, f"{stem}_speed.png")


def plot_table2(tables: dict, path: str) -> None:
    """Table 2 as a figure: the average task-space error (eq. 9, log scale) against N per
    object, for the planner and (where it ran) Algorithm 1 as published."""
    from kopt_gym.plotting import plt, save_figure

    rows = [(name, label, style) for name, label, style in
            (("table2", "planner", "o-"), ("table2_paper", PAPER_TABLES, "s--"))
            if any((tables.get(name) or {}).values())]  # fmt: skip
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, label, style in rows:
        for obj, color in zip(TRACK_OBJECTS, ("tab:blue", "tab:orange", "tab:green"), strict=True):
            cells = tables[name].get(obj) or {}
            ns = [n for n in sorted(cells, key=float) if cells[n]["task_error"] is not None]
            if ns:
                ax.plot([int(n) for n in ns], [cells[n]["task_error"] for n in ns], style,
                        color=color, label=f"{obj}, {label}")  # fmt: skip
    ax.set_yscale("log")
    ax.set_xticks([10, 20, 30])
    ax.set_xlabel("grasp hypotheses N")
    ax.set_ylabel("average task-space error (eq. 9)")
    ax.legend(fontsize=7)
    save_figure(fig, path)


if __name__ == "__main__":
    main()
