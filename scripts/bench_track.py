"""In-hand tracking benchmark: open-loop object tracking from Shadow-hand joint angles alone.

Pipeline (each stage is reused when its output exists, so a rerun resumes):
1. pairs: ``scripts/collect_hand.py`` data (``--pairs``, default 1 million) of random hand motions;
2. MLPs: ``scripts/train_mlp.py`` runs for both pose updates (``add``: the report's, ``se3``),
   checkpoints at 5k and 100k iterations (the report's Figs. 9-15);
3. evaluation on held-out episodes (split by episode): from the true initial pose, 100 steps of
   open-loop tracking (each prediction fed back, never the true pose) and one-step
   teacher-forced errors; position (mm), rotation (deg) and ADD-S (mm) at t = 1, 10, 50, 100,
   median and interquartile range; the MLPs against the baselines (constant pose, rigid grasp,
   linear, polynomial 2-5); inference latency per step at batch 1 on CPU against the env's own
   step time measured in the same run.

Prints a markdown table and the goals, writes JSON and an error-vs-step plot.

Examples:
    python scripts/bench_track.py --quick
    python scripts/bench_track.py --json runs/bench_track.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import kopt_gym
from baselines.hand_regressors import (
    ConstantPose,
    LinearRegression,
    PolynomialRegression,
    RigidGrasp,
)
from kopt_gym import metrics
from kopt_gym.collision import SurfacePoints
from kopt_gym.hand_collection import HAND_ENV_ID, collect_hand_pairs
from kopt_gym.hand_pairs import PairDataset
from kopt_gym.io import atomic_path
from predictors.mlp import MLPPredictor

HORIZONS = (1, 10, 50, 100)
GOALS = {"pos_mm": 10.0, "rot_deg": 5.7, "latency_ms": 0.2}


def _held_out_episodes(dataset: PairDataset, rows: np.ndarray, steps: int, limit: int):
    """Joint angles (E, steps+1, 24) and object poses (E, steps+1, 7) of held-out episodes."""
    data = dataset.read(np.sort(rows))
    joints, poses = [], []
    for episode in np.unique(data["episode"]):
        sel = np.flatnonzero(data["episode"] == episode)
        if len(sel) < steps:
            continue
        sel = sel[np.argsort(data["step"][sel])][:steps]
        joints.append(np.concatenate([data["joints_prev"][sel[:1]], data["joints"][sel]]))
        poses.append(np.concatenate([data["object_prev"][sel[:1]], data["object"][sel]]))
        if len(joints) == limit:
            break
    if not joints:
        raise SystemExit(f"no held-out episode has {steps} steps; collect longer episodes")
    return np.stack(joints), np.stack(poses)


def _track(model, joints: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop and teacher-forced predictions (E, T+1, 7), batched over episodes.

    An episode whose open-loop prediction diverges (non-finite) stays NaN from then on.
    """
    open_loop = np.full_like(poses, np.nan)
    forced = np.empty_like(poses)
    open_loop[:, 0] = forced[:, 0] = poses[:, 0]
    for t in range(1, poses.shape[1]):
        alive = np.isfinite(open_loop[:, t - 1]).all(axis=1)
        if alive.any():
            open_loop[alive, t] = model.predict_batch(
                joints[alive, t - 1], joints[alive, t], open_loop[alive, t - 1]
            )
        forced[:, t] = model.predict_batch(joints[:, t - 1], joints[:, t], poses[:, t - 1])
    return open_loop, forced


def _errors(truth: np.ndarray, pred: np.ndarray, points: np.ndarray) -> dict[str, dict]:
    """Per horizon: median and IQR over episodes of position, rotation and ADD-S errors
    (a diverged episode counts as an infinite error)."""
    out: dict[str, dict] = {"pos_mm": {}, "rot_deg": {}, "adds_mm": {}}
    for t in HORIZONS:
        ok = np.isfinite(pred[:, t]).all(axis=1)
        values = {key: np.full(len(pred), np.inf) for key in out}
        if ok.any():
            values["pos_mm"][ok] = metrics.position_error_mm(truth[ok, t], pred[ok, t])
            values["rot_deg"][ok] = metrics.rotation_error_deg(truth[ok, t], pred[ok, t])
            values["adds_mm"][ok] = metrics.adds_mm(truth[ok, t], pred[ok, t], points)
        for key, v in values.items():
            q25, q50, q75 = np.percentile(v, [25, 50, 75], method="nearest")  # inf-safe
            out[key][str(t)] = {"median": float(q50), "iqr": [float(q25), float(q75)],
                                "diverged": int((~ok).sum())}  # fmt: skip
    return out


def _curve(truth: np.ndarray, pred: np.ndarray) -> list[float]:
    """Median open-loop position error (mm) per step; diverged episodes count as infinite."""
    error = np.full(pred.shape[:2], np.inf)
    ok = np.isfinite(pred).all(axis=2)
    error[ok] = metrics.position_error_mm(truth[ok], pred[ok])
    return np.median(error, axis=0).tolist()


def _latency_ms(model, joints: np.ndarray, poses: np.ndarray, calls: int = 2000) -> float:
    """Median time of one batch-1 prediction on the CPU (ms)."""
    j0, j1, p0 = joints[:1, 0], joints[:1, 1], poses[:1, 0]
    for _ in range(50):
        model.predict_batch(j0, j1, p0)
    times = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter()
        model.predict_batch(j0, j1, p0)
        times[i] = time.perf_counter() - start
    return float(np.median(times) * 1e3)


def _env_step_ms(seed: int, steps: int = 500) -> float:
    env = gym.make(HAND_ENV_ID)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    times = []
    for _ in range(steps):
        action = env.action_space.sample() * 0.1
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        times.append(time.perf_counter() - start)
        if terminated or truncated:
            env.reset()
    return float(np.median(times) * 1e3)


def _train(data: Path, out: Path, update: str, iterations: int, every: int, seed: int) -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("train_mlp", Path(__file__).with_name(
        "train_mlp.py"))  # fmt: skip
    train_mlp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train_mlp)
    argv = ["--data", str(data), "--out", str(out), "--iterations", str(iterations),
            "--checkpoint-every", str(every), "--seed", str(seed), "--update", update]  # fmt: skip
    if (out / "last.pt").exists():
        argv.append("--resume")
    train_mlp.main(argv)


def _plot(curves: dict[str, list[float]], path: Path, dt: float) -> None:
    from kopt_gym.plotting import plt, save_figure

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, curve in curves.items():
        style = "-" if name.startswith("mlp") else "--"
        ax.plot(np.arange(len(curve)) * dt, curve, style, label=name, lw=1.4)
    ax.set_xlabel("time since the true initial pose (s)")
    ax.set_ylabel("median position error (mm), open loop")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("In-hand tracking from joint angles alone (held-out episodes)")
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("runs/bench_track"))
    parser.add_argument("--object", default="egg")
    parser.add_argument("--pairs", type=int, default=1_000_000)
    parser.add_argument("--iterations", type=int, nargs=2, default=(5_000, 100_000),
                        metavar=("EARLY", "FINAL"), help="checkpoints compared")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=200, help="held-out episodes evaluated")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true",
                        help="30k pairs, checkpoints at 1k and 4k iterations (~3 min)")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.quick:
        args.pairs, args.iterations, args.episodes = 30_000, (1_000, 4_000), 60
    early, final = args.iterations
    out = args.out / ("quick" if args.quick else "full") / f"seed{args.seed}"
    torch.set_num_threads(1)  # latency at batch 1 on one CPU thread, as a controller would run

    data = out / f"pairs_{args.object}.h5"
    if not data.exists():
        print(f"collecting {args.pairs} pairs into {data}")
        summary = collect_hand_pairs(data, pairs=args.pairs, object_name=args.object,
                                     seed=args.seed)  # fmt: skip
        print(json.dumps(summary))
    models = {}
    for update in ("add", "se3"):
        run = out / f"mlp_{update}"
        if not (run / f"ckpt_iter{final}.pt").exists():
            print(f"training the MLP ({update} update) for {final} iterations in {run}")
            _train(data, run, update, final, early, args.seed)
        for iters in (early, final):
            label = f"{iters // 1000}k"
            checkpoint = run / f"ckpt_iter{iters}.pt"
            models[f"mlp_{update}_{label}"] = MLPPredictor.load(checkpoint, device="cpu")

    dataset = PairDataset.open(data)
    train_rows, val_rows = dataset.split_by_episode(0.1, args.seed)
    fit_rows = np.sort(train_rows)[: min(len(train_rows), 200_000)]  # regressors: in memory
    pairs = dataset.read(fit_rows)
    env = gym.make(HAND_ENV_ID, object=args.object)
    hand_model = env.unwrapped.model
    baselines = [ConstantPose(), RigidGrasp(hand_model), LinearRegression()]
    baselines += [PolynomialRegression(d) for d in (2, 3, 4, 5)]
    for model in baselines:
        models[model.name] = model.fit(pairs)
    points = SurfacePoints.from_body(hand_model, "object", rng=args.seed).points
    joints, poses = _held_out_episodes(dataset, val_rows, max(HORIZONS), args.episodes)
    print(f"evaluating {len(models)} models on {len(joints)} held-out episodes")

    results: dict[str, dict] = {}
    curves: dict[str, list[float]] = {}
    latency: dict[str, float] = {}
    for name, model in models.items():
        open_loop, forced = _track(model, joints, poses)
        results[name] = _errors(poses, open_loop, points)
        results[name]["one_step"] = _errors(poses, forced, points)
        curves[name] = _curve(poses, open_loop)
        latency[name] = _latency_ms(model, joints, poses, calls=500)
    env_step_ms = _env_step_ms(args.seed)

    header = ("| model | pos mm t=1 / 10 / 50 / 100 (median) | IQR at 100 | rot deg t=100 | "
              "ADD-S mm t=100 | one-step pos mm t=100 | latency ms |")  # fmt: skip
    print("\n" + header + "\n|---|---|---|---|---|---|---|")
    for name, r in results.items():
        pos = " / ".join(f"{r['pos_mm'][str(t)]['median']:.1f}" for t in HORIZONS)
        iqr = r["pos_mm"]["100"]["iqr"]
        print(f"| {name} | {pos} | {iqr[0]:.1f}-{iqr[1]:.1f} | "
              f"{r['rot_deg']['100']['median']:.1f} | {r['adds_mm']['100']['median']:.1f} | "
              f"{r['one_step']['pos_mm']['100']['median']:.2f} | "
              f"{latency[name]:.3f} |")  # fmt: skip
    print(f"\nenv step (same run): {env_step_ms:.3f} ms")

    mlp_final = {k: v for k, v in results.items() if k.startswith("mlp") and k.endswith(
        f"{final // 1000}k")}  # fmt: skip
    best = min(mlp_final, key=lambda k: mlp_final[k]["pos_mm"]["100"]["median"])
    b = results[best]
    base_best = min((k for k in results if not k.startswith("mlp")),
                    key=lambda k: results[k]["pos_mm"]["100"]["median"])  # fmt: skip
    goals = [
        (f"{best}: median position error at t=100 <= 10 mm",
         b["pos_mm"]["100"]["median"] <= GOALS["pos_mm"], f"{b['pos_mm']['100']['median']:.1f} mm"),
        (f"{best}: median rotation error at t=100 <= 5.7 deg",
         b["rot_deg"]["100"]["median"] <= GOALS["rot_deg"],
         f"{b['rot_deg']['100']['median']:.1f} deg"),
        (f"{best} beats every baseline at t=100 (best baseline {base_best})",
         b["pos_mm"]["100"]["median"] < results[base_best]["pos_mm"]["100"]["median"],
         f"{b['pos_mm']['100']['median']:.1f} vs "
         f"{results[base_best]['pos_mm']['100']['median']:.1f} mm"),
        (f"{best}: inference <= 0.2 ms per step at batch 1 on CPU", latency[best] <= 0.2,
         f"{latency[best]:.3f} ms (env step {env_step_ms:.3f} ms)"),
    ]  # fmt: skip
    print("\n## Goals\n")
    for text, met, detail in goals:
        print(f"- [{'met' if met else 'NOT met'}] {text}: {detail}")

    report = {
        "models": results,
        "latency_ms": latency,
        "env_step_ms": env_step_ms,
        "goals": [{"goal": t, "met": m, "detail": d} for t, m, d in goals],
        "episodes": int(len(joints)),
        "pairs": int(len(dataset)),
        "iterations": [early, final],
        "kopt_gym": kopt_gym.__version__,
    }
    json_path = args.json or out / "bench_track.json"
    with atomic_path(json_path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(report, indent=1))
    _plot(curves, out / "tracking_error.png", dt=float(env.unwrapped.dt))
    print(f"wrote {json_path} and {out / 'tracking_error.png'}")
    return report


if __name__ == "__main__":
    main()
