"""Pool push-benchmark runs over seeds: per-seed medians, pooled medians and paired tests.

Each seed of ``scripts/bench_push.py`` draws its own hidden physics and its own 50 / 10 pushes,
so the test pushes of several seeds are independent samples of the same experiment. This script
reads their JSON files and, per world, object and condition, prints the median error vs truth
(eq. 10) of every seed, the median over all pooled test pushes with a bootstrap 95 % interval,
and paired Wilcoxon tests over the pooled pushes (each push predicted by both conditions) for the
comparisons the benchmark's goals are about. Writes JSON and a figure (median per seed and
pooled, per condition).

Example:
    python scripts/summarise_push.py runs/push_s0/bench_push_paper.json \
        runs/push_s1/bench_push_paper.json runs/push_s2/bench_push_paper.json --out runs/push_seeds
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from kopt_gym.errors import DatasetError
from kopt_gym.io import atomic_path, to_jsonable
from kopt_gym.plotting import plt, save_figure
from kopt_gym.stats import median_ci, paired_tests

# (without, with): the pairs the benchmark's goals compare.
COMPARISONS = (
    ("kde", "kde_clean_opt"),
    ("kde", "kde_opt"),
    ("kde", "kde_clean"),
    ("kde_paper", "kde_paper_clean_opt"),
    ("constant", "kde"),
    ("physics_tuned", "kde"),
)


def load_runs(paths: list[Path]) -> list[dict]:
    """The benchmark JSONs, checked to be push-benchmark results of one protocol and tracker."""
    runs = []
    for path in paths:
        try:
            run = json.loads(Path(path).read_text())
        except FileNotFoundError as error:
            raise DatasetError(f"{path}: no such file; run scripts/bench_push.py first") from error
        except json.JSONDecodeError as error:
            raise DatasetError(f"{path}: not valid JSON ({error}); rerun the benchmark") from error
        if "worlds" not in run or "seed" not in run:
            raise DatasetError(f"{path}: not a bench_push.py result (no 'worlds' or 'seed')")
        runs.append(run)
    settings = {(run.get("protocol"), run.get("tracker")) for run in runs}
    if len(settings) > 1:
        raise DatasetError(f"runs mix protocols / trackers {sorted(settings)}; pool like with like")
    seeds = [run["seed"] for run in runs]
    if len(set(seeds)) != len(seeds):
        raise DatasetError(f"the same seed appears twice in {seeds}; each seed counts once")
    return runs


def summarise(runs: list[dict]) -> dict:
    """``{world: {object: {"conditions": {cond: {...}}, "comparisons": {...}}}}``."""
    summary: dict = {}
    for world in runs[0]["worlds"]:
        for name in runs[0]["worlds"][world]["objects"]:
            per_seed = [run["worlds"][world]["objects"][name]["conditions"] for run in runs]
            conditions = [c for c in per_seed[0] if all(c in seed for seed in per_seed)]
            pooled = {
                c: np.concatenate([seed[c]["per_push"]["err_true"] for seed in per_seed])
                for c in conditions
            }
            entry = {"conditions": {}, "comparisons": {}}
            for c in conditions:
                median, low, high = median_ci(pooled[c])
                entry["conditions"][c] = {
                    "seed_medians": [seed[c]["err_true_median"] for seed in per_seed],
                    "pooled_median": median,
                    "pooled_ci": [low, high],
                    "pushes": int(pooled[c].size),
                }
            for without, with_ in COMPARISONS:
                if without in pooled and with_ in pooled:
                    test = paired_tests(pooled[without], pooled[with_])
                    entry["comparisons"][f"{without} vs {with_}"] = test
            summary.setdefault(world, {})[name] = entry
    return summary


def markdown(summary: dict, seeds: list[int]) -> str:
    lines = []
    for world, objects in summary.items():
        lines += [f"\n## {world} world, seeds {seeds}: median error vs truth (eq. 10)\n"]
        header = " | ".join(f"seed {s}" for s in seeds)
        lines += [f"| object | condition | {header} | pooled median [95% CI] | pushes |"]
        lines += ["|---|---|" + "---|" * len(seeds) + "---|---|"]
        for name, entry in objects.items():
            for c, row in entry["conditions"].items():
                cells = " | ".join(f"{m:.3f}" for m in row["seed_medians"])
                low, high = row["pooled_ci"]
                lines += [
                    f"| {name} | {c} | {cells} | {row['pooled_median']:.3f} [{low:.3f}, "
                    f"{high:.3f}] | {row['pushes']} |"
                ]
        lines += [f"\n### Paired comparisons over the pooled test pushes ({world})\n"]
        lines += ["| object | A vs B | median B - A | share B lower | p Wilcoxon | p paired t |"]
        lines += ["|---|---|---|---|---|---|"]
        for name, entry in objects.items():
            for label, test in entry["comparisons"].items():
                lines += [
                    f"| {name} | {label} | {test['median_difference']:+.3f} | "
                    f"{test['share_lower']:.0%} | {test['wilcoxon_p']:.4f} | "
                    f"{test['paired_t_p']:.4f} |"
                ]
    return "\n".join(lines)


def plot(summary: dict, seeds: list[int], path: Path) -> Path:
    worlds = list(summary)
    objects = list(summary[worlds[0]])
    fig, axes = plt.subplots(len(worlds), len(objects), figsize=(5 * len(objects), 4 * len(worlds)),
                             squeeze=False)  # fmt: skip
    for i, world in enumerate(worlds):
        for j, name in enumerate(objects):
            ax, rows = axes[i, j], summary[world][name]["conditions"]
            labels = list(rows)
            y = np.arange(len(labels))
            for k, seed in enumerate(seeds):
                ax.scatter([rows[c]["seed_medians"][k] for c in labels], y, s=14, alpha=0.6,
                           label=f"seed {seed}")  # fmt: skip
            med = np.array([rows[c]["pooled_median"] for c in labels])
            ci = np.array([rows[c]["pooled_ci"] for c in labels]).T
            ax.errorbar(med, y, xerr=[med - ci[0], ci[1] - med], fmt="k|", capsize=3,
                        label="pooled, 95% CI")  # fmt: skip
            ax.set_yticks(y, labels, fontsize=7)
            ax.set_xlabel("median eq. (10) error vs truth")
            ax.set_title(f"{world}: {name}")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="bench_push.py JSON files, one per seed")
    parser.add_argument("--out", type=Path, default=Path("runs/push_seeds"))
    args = parser.parse_args(argv)
    runs = load_runs(args.runs)
    seeds = [run["seed"] for run in runs]
    summary = summarise(runs)
    text = markdown(summary, seeds)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / "push_seeds.json") as tmp:
        tmp.write_text(json.dumps(to_jsonable({"seeds": seeds, "protocol": runs[0]["protocol"],
                                               "worlds": summary}), indent=1))  # fmt: skip
    with atomic_path(args.out / "push_seeds.md") as tmp:
        tmp.write_text(text + "\n")
    figure = plot(summary, seeds, args.out / "push_seeds.png")
    print(f"\nwrote {args.out / 'push_seeds.json'}, push_seeds.md and {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
