"""RL benchmark: for each goal env of ``baselines/rl/experiments.yml``, train (or resume) the
configured SB3 agent, then compare its success rate with a random and a scripted policy on the
same held-out episodes.

Per env: success over ``bench_episodes`` (100) episodes reset with held-out seeds (never seen in
training), 95 % bootstrap intervals, exact McNemar tests learned vs random and learned vs
scripted on the paired episodes, training env steps, wall time and steps/s, the machine's load
average; a learning-curve plot with the random and scripted success as reference lines. Goal:
the learned policy beats both by a clear margin, defined as at least 0.2 more success than the
better of the two with McNemar p < 0.01. A new goal env is a new config entry, not code.

Examples:
    python scripts/bench_rl.py --seed 0 --json runs/bench_rl/seed0.json
    python scripts/bench_rl.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import torch  # noqa: E402

import kopt_gym  # noqa: E402
from baselines.rl.benchmark import (  # noqa: E402
    HELD_OUT_SEED,
    compare,
    episode_successes,
    load_average,
    policy_factories,
)
from baselines.rl.config import EXPERIMENTS_FILE, experiment_ids, load_experiment  # noqa: E402
from baselines.rl.training import (  # noqa: E402
    load_policy,
    plot_learning_curve,
    read_eval_log,
    train,
)
from kopt_gym.io import atomic_path, to_jsonable  # noqa: E402

MARGIN = 0.2  # success-rate lead over the better of random and scripted
ALPHA = 0.01  # McNemar p-value the lead must reach


def bench_env(env_id: str, args: argparse.Namespace) -> dict:
    exp = load_experiment(env_id, args.config)
    run_dir = args.out / env_id.replace("/", "_") / f"seed{args.seed}"
    total = args.timesteps or (exp.quick_timesteps if args.quick else exp.n_timesteps)
    load_before = load_average()
    # resume=True: continues a run cut short, or starts one; a finished run is only loaded.
    result = train(
        exp, run_dir, seed=args.seed, total_timesteps=total, resume=True, progress=not args.quiet
    )
    episodes = args.episodes or (10 if args.quick else exp.bench_episodes)
    seeds = [HELD_OUT_SEED + i for i in range(episodes)]
    factories = policy_factories(exp, load_policy(run_dir, exp))
    successes, eval_s = {}, {}
    for name, factory in factories.items():
        start = time.perf_counter()
        successes[name] = episode_successes(exp, factory, seeds)
        eval_s[name] = time.perf_counter() - start
    stats = compare(successes, rng=args.seed)
    others = [v for k, v in stats["rate"].items() if k != "learned"]
    lead = stats["rate"]["learned"] - max(others)
    p_worst = max(v["p"] for v in stats["paired"].values())
    curve = read_eval_log(run_dir / "eval.csv")
    plot_learning_curve(
        curve,
        args.out / f"{env_id.replace('/', '_')}_seed{args.seed}_learning_curve.png",
        title=f"{exp.algo.upper()} on {env_id}, seed {args.seed}, {result.timesteps} steps",
        references={f"{k} (held-out)": v for k, v in stats["rate"].items() if k != "learned"},
    )
    return {
        "algo": exp.algo,
        "success": stats["rate"],
        "success_ci95": stats["ci95"],
        "paired": stats["paired"],
        "goal_met": bool(lead >= MARGIN and p_worst < ALPHA),
        "lead": lead,
        "steps": result.timesteps,
        "steps_per_s": result.steps_per_s,
        "wall_s": result.wall_s,
        "episodes": episodes,
        "held_out_seeds": [seeds[0], seeds[-1]],
        "eval_s": eval_s,
        "load_average_before": load_before,
        "load_average_after": load_average(),
        "learning_curve": curve,
        "run_dir": str(run_dir),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--env",
        action="append",
        default=None,
        help="env id (repeatable; default: every env in the config)",
    )
    parser.add_argument("--config", type=Path, default=EXPERIMENTS_FILE)
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument(
        "--quick", action="store_true", help="quick_timesteps of training, 10 evaluation episodes"
    )
    parser.add_argument("--timesteps", type=int, default=None, help="override training length")
    parser.add_argument("--episodes", type=int, default=None, help="override held-out episodes")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_rl"))
    parser.add_argument("--json", type=Path, default=None, help="default: OUT/seed<N>.json")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    configured = experiment_ids(args.config)
    env_ids = args.env or configured
    for env_id in env_ids:
        if env_id not in configured:
            parser.error(f"--env must be one of {configured}, got {env_id!r}")

    results = {env_id: bench_env(env_id, args) for env_id in env_ids}

    print(
        f"\nseed {args.seed}{' (quick)' if args.quick else ''}; success on held-out episodes "
        "[95 % bootstrap interval]; p: exact McNemar, learned vs that policy\n"
    )
    print(
        "| env | algo | train steps | wall min | steps/s | load | learned | random | scripted "
        "| p vs random | p vs scripted | goal |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for env_id, r in results.items():
        cells = []
        for name in ("learned", "random", "scripted"):
            if name in r["success"]:
                lo, hi = r["success_ci95"][name]
                cells.append(f"{r['success'][name]:.2f} [{lo:.2f}, {hi:.2f}]")
            else:
                cells.append("-")
        p = [
            f"{r['paired'][k]['p']:.1e}" if k in r["paired"] else "-"
            for k in ("random", "scripted")
        ]
        load = (r["load_average_before"][1] + r["load_average_after"][1]) / 2
        print(
            f"| {env_id} | {r['algo']} | {r['steps']} | {r['wall_s'] / 60:.1f} | "
            f"{r['steps_per_s']:.1f} | {load:.1f} | {' | '.join(cells)} | {' | '.join(p)} | "
            f"{'met' if r['goal_met'] else 'NOT met'} |"
        )
    print(
        f"\nGoal: learned success >= best of random/scripted + {MARGIN} with McNemar p < "
        f"{ALPHA}. Load: 5-min load average on {os.cpu_count()} CPUs (training niced)."
    )

    report = {
        "envs": results,
        "seed": args.seed,
        "quick": args.quick,
        "goal": {"margin": MARGIN, "alpha": ALPHA},
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "kopt_gym": kopt_gym.__version__,
        },
    }
    json_path = args.json or args.out / f"seed{args.seed}{'_quick' if args.quick else ''}.json"
    with atomic_path(json_path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(report), indent=2))
    print(f"wrote {json_path}")
    return report


if __name__ == "__main__":
    main()
