"""Train an SB3 agent (TQC or SAC with HER for the goal envs, PPO where it fits) on a kopt-gym env.

Hyperparameters come from ``baselines/rl/hyperparams/<algo>.yml`` (RL Zoo's format, so
``python -m rl_zoo3.train --gym-packages kopt_gym --env ID -conf FILE`` trains the same agent) and
the run settings from ``baselines/rl/experiments.yml``. Several envs step in a ``SubprocVecEnv``;
an evaluation every ``eval_freq`` env steps logs the success rate (``eval.csv``, a learning-curve
plot); checkpoints are atomic and ``--resume`` continues an interrupted run. ``--video`` records
the trained policy with ``RecordVideo`` and ``render_mode="rgb_array"``.

Examples:
    python scripts/train_rl.py --env kopt_gym/PushGoal-v0 --seed 0 --out runs/rl/push_goal_s0
    python scripts/train_rl.py --env kopt_gym/PushGoal-v0 --out runs/rl/push_goal_s0 --resume
    python scripts/train_rl.py --env kopt_gym/PushGoal-v0 --out runs/rl/push_goal_s0 --video-only
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")  # headless rendering for --video
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import torch  # noqa: E402

from baselines.rl.config import EXPERIMENTS_FILE, experiment_ids, load_experiment  # noqa: E402
from baselines.rl.training import record_video, train  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--env",
        default="kopt_gym/PushGoal-v0",
        help=f"env id with an experiment in {EXPERIMENTS_FILE.name}",
    )
    parser.add_argument("--config", type=Path, default=EXPERIMENTS_FILE)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="total env steps (default: n_timesteps of the hyperparameters)",
    )
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument(
        "--no-subprocess", action="store_true", help="step the envs in this process (DummyVecEnv)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument(
        "--video",
        type=int,
        default=0,
        metavar="N",
        help="after training, record N episodes to OUT/videos",
    )
    parser.add_argument(
        "--video-only",
        action="store_true",
        help="only record --video episodes (default 2) of a trained run",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.env not in experiment_ids(args.config):
        parser.error(f"--env must be one of {experiment_ids(args.config)}, got {args.env!r}")
    torch.set_num_threads(args.threads)
    exp = load_experiment(args.env, args.config)
    if not args.video_only:
        result = train(
            exp,
            args.out,
            seed=args.seed,
            total_timesteps=args.timesteps,
            resume=args.resume,
            progress=not args.quiet,
            subprocess=not args.no_subprocess,
        )
        print(
            f"trained {result.timesteps} env steps in {result.wall_s:.0f} s "
            f"({result.steps_per_s:.0f} steps/s); run in {result.run_dir}"
        )
    episodes = args.video or (2 if args.video_only else 0)
    if episodes:
        for path in record_video(args.out, exp, args.out / "videos", episodes, seed=args.seed):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
