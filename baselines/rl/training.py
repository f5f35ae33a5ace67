"""Training SB3 agents on kopt-gym envs: vector envs, checkpoints that resume, evaluation log,
learning curve, and loading a trained policy back (for evaluation or video).

A run directory holds::

    config.json           experiment, seed and SB3 arguments of the run
    checkpoint.json       the latest consistent checkpoint: env steps, wall time, file names
    ckpt_<steps>*.zip/pkl model, replay buffer (off-policy) and VecNormalize statistics
    model.zip, vecnormalize.pkl   the final policy (written when training completes)
    best_model.zip        the policy of the best evaluation (SB3's EvalCallback)
    eval.csv              env steps, wall s, success rate, mean return of every evaluation
    progress.csv          SB3's training log of the latest session (losses, fps, rollout stats)
    learning_curve.png    success rate and return against env steps

Every file is written atomically, so an interrupted run resumes from the last checkpoint.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize
from tqdm.auto import tqdm

import kopt_gym  # noqa: F401  (registers the envs, also in SubprocVecEnv workers)
from baselines.rl.config import RLExperiment
from kopt_gym.errors import CheckpointError
from kopt_gym.io import atomic_path, to_jsonable

__all__ = [
    "TrainResult",
    "algorithm_class",
    "make_env",
    "train",
    "load_policy",
    "read_eval_log",
    "plot_learning_curve",
    "record_video",
]

EVAL_SEED_OFFSET = 10_000  # evaluation env seeds during training: seed + 10_000 + i
_EVAL_FIELDS = ("timesteps", "wall_s", "success_rate", "mean_return", "episodes")


@dataclasses.dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    timesteps: int  # env steps trained, all sessions
    wall_s: float  # training wall time, all sessions (evaluations included)
    steps_per_s: float  # env steps per wall second of training


def algorithm_class(algo: str) -> type[BaseAlgorithm]:
    """The SB3 (or sb3-contrib) class of ``algo``."""
    if algo == "tqc":
        from sb3_contrib import TQC

        return TQC
    import stable_baselines3

    return getattr(stable_baselines3, algo.upper())


def make_env(
    exp: RLExperiment, n_envs: int, seed: int, subprocess: bool = True, **env_kwargs: Any
) -> VecEnv:
    """``n_envs`` copies of the experiment's env (seeds ``seed .. seed + n_envs - 1``), in worker
    processes (``SubprocVecEnv``) when ``subprocess`` and ``n_envs > 1``."""
    kwargs = {**exp.env_kwargs, **env_kwargs}
    vec_cls = SubprocVecEnv if subprocess and n_envs > 1 else DummyVecEnv
    vec_kwargs = {"start_method": "spawn"} if vec_cls is SubprocVecEnv else None
    return make_vec_env(
        functools.partial(_make_registered, exp.env_id),
        n_envs=n_envs,
        seed=seed,
        env_kwargs=kwargs,
        vec_env_cls=vec_cls,
        vec_env_kwargs=vec_kwargs,
    )


def _make_registered(env_id: str, **kwargs: Any) -> gym.Env:
    """``gym.make`` by a module-level function: a spawned worker unpickling it imports this
    module, hence kopt_gym, which registers the envs (``gym.make(id)`` alone would not)."""
    return gym.make(env_id, **kwargs)


def _normalized(exp: RLExperiment, env: VecEnv, training: bool) -> VecEnv:
    if exp.normalize is None:
        return env
    kwargs = {"norm_reward": False, **exp.normalize}
    if "gamma" in exp.hyperparams:
        kwargs.setdefault("gamma", exp.hyperparams["gamma"])
    if not training:
        kwargs["norm_reward"] = False
    return VecNormalize(env, training=training, **kwargs)


class _Progress(BaseCallback):
    """tqdm bar over env steps (SB3's own bar needs ``rich``)."""

    def __init__(self, total: int, initial: int) -> None:
        super().__init__()
        self._bar = tqdm(total=total, initial=initial, unit="step", desc="train", smoothing=0.05)
        self._last = initial

    def _on_step(self) -> bool:
        self._bar.update(self.num_timesteps - self._last)
        self._last = self.num_timesteps
        return True

    def _on_training_end(self) -> None:
        self._bar.close()


class _Checkpoint(BaseCallback):
    """Every ``freq`` env steps: model, replay buffer and normaliser under step-stamped names,
    then ``checkpoint.json`` pointing at them (so a crash mid-way keeps the previous set)."""

    def __init__(self, run_dir: Path, freq: int, clock: Callable[[], float]) -> None:
        super().__init__()
        self.run_dir, self.freq, self.clock = run_dir, freq, clock
        self._next = 0

    def _on_training_start(self) -> None:
        self._next = (self.model.num_timesteps // self.freq + 1) * self.freq

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.freq
            save_checkpoint(self.model, self.run_dir, self.clock())
        return True


class _StepEval(EvalCallback):
    """SB3's EvalCallback at every multiple of ``every`` env steps (its own ``eval_freq`` counts
    calls of this session, so evaluations would shift after a resume)."""

    def __init__(self, *args: Any, every: int, **kwargs: Any) -> None:
        super().__init__(*args, eval_freq=1, **kwargs)
        self.every = every
        self._next = 0

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next:
            return True
        self._next += self.every
        return super()._on_step()  # eval_freq=1: evaluates now


class _EvalLog(BaseCallback):
    """Appends a row to ``eval.csv`` after each of the parent EvalCallback's evaluations."""

    def __init__(self, path: Path, clock: Callable[[], float]) -> None:
        super().__init__()
        self.path, self.clock = path, clock

    def _on_step(self) -> bool:
        parent = self.parent
        successes = parent._is_success_buffer  # noqa: SLF001 (SB3 keeps the episode outcomes here)
        row = {
            "timesteps": parent.num_timesteps,
            "wall_s": round(self.clock(), 2),
            "success_rate": float(np.mean(successes)) if successes else float("nan"),
            "mean_return": parent.last_mean_reward,
            "episodes": parent.n_eval_episodes,
        }
        rows = [r for r in read_eval_log(self.path) if r["timesteps"] < row["timesteps"]]
        _write_eval_log(self.path, [*rows, row])
        return True


def save_checkpoint(model: BaseAlgorithm, run_dir: Path, wall_s: float) -> None:
    """Write the model (and buffer, normaliser) at its current step and point to it."""
    steps = model.num_timesteps
    files = {"model": f"ckpt_{steps}.zip"}
    with atomic_path(run_dir / files["model"], suffix=".zip") as tmp:
        model.save(tmp)
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        files["replay_buffer"] = f"ckpt_{steps}_buffer.pkl"
        with atomic_path(run_dir / files["replay_buffer"], suffix=".pkl") as tmp:
            model.save_replay_buffer(tmp)
    normalizer = model.get_vec_normalize_env()
    if normalizer is not None:
        files["vecnormalize"] = f"ckpt_{steps}_vecnormalize.pkl"
        with atomic_path(run_dir / files["vecnormalize"], suffix=".pkl") as tmp:
            normalizer.save(tmp)
    previous = _read_checkpoint(run_dir)
    state = {"timesteps": steps, "wall_s": wall_s, "files": files}
    with atomic_path(run_dir / "checkpoint.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(state, indent=2))
    if previous is not None:
        for name in previous["files"].values():
            if name not in files.values():
                (run_dir / name).unlink(missing_ok=True)


def _read_checkpoint(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / "checkpoint.json"
    if not path.is_file():
        return None
    try:
        state = json.loads(path.read_text())
        missing = [n for n in state["files"].values() if not (run_dir / n).is_file()]
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise CheckpointError(
            f"{path} is corrupt ({error}); delete {run_dir} to start over"
        ) from None
    if missing:
        raise CheckpointError(
            f"{path} names missing files {missing}; delete {run_dir} to start over"
        )
    return state


def read_eval_log(path: str | os.PathLike) -> list[dict[str, float]]:
    """Rows of an ``eval.csv`` (empty if there is none yet)."""
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [
            {k: (int(v) if k in ("timesteps", "episodes") else float(v)) for k, v in row.items()}
            for row in csv.DictReader(f)
        ]


def _write_eval_log(path: Path, rows: list[dict[str, float]]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=_EVAL_FIELDS)
    writer.writeheader()
    writer.writerows(rows)
    with atomic_path(path, suffix=".csv") as tmp:
        tmp.write_text(buffer.getvalue())


def train(
    exp: RLExperiment,
    run_dir: str | os.PathLike,
    seed: int = 0,
    total_timesteps: int | None = None,
    resume: bool = False,
    progress: bool = True,
    subprocess: bool = True,
    verbose: int = 0,
) -> TrainResult:
    """Train ``exp``'s agent for ``total_timesteps`` env steps (default: the config's) into
    ``run_dir``; with ``resume``, continue from the run's last checkpoint up to that total."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    total = int(total_timesteps if total_timesteps is not None else exp.n_timesteps)
    state = _read_checkpoint(run_dir) if resume else None
    if not resume and (run_dir / "checkpoint.json").is_file():
        raise CheckpointError(
            f"{run_dir} already holds a run; pass --resume to continue it or choose another --out"
        )
    n_envs = exp.n_envs
    env = _normalized(exp, make_env(exp, n_envs, seed, subprocess), training=True)
    eval_env = _normalized(exp, make_env(exp, 1, seed + EVAL_SEED_OFFSET, False), training=False)
    algo_cls = algorithm_class(exp.algo)
    done, wall_before = 0, 0.0
    if state is not None:
        files = state["files"]
        if "vecnormalize" in files:
            env = VecNormalize.load(str(run_dir / files["vecnormalize"]), env.venv)
        model = algo_cls.load(run_dir / files["model"], env=env, device="cpu")
        if "replay_buffer" in files:
            model.load_replay_buffer(run_dir / files["replay_buffer"])
        done, wall_before = int(state["timesteps"]), float(state["wall_s"])
    else:
        model = algo_cls(
            exp.policy, env, seed=seed, device="cpu", verbose=verbose, **exp.algo_kwargs()
        )
        config = {
            "experiment": dataclasses.asdict(exp),
            "seed": seed,
            "total_timesteps": total,
            "algo_kwargs": {k: repr(v) for k, v in exp.algo_kwargs().items()},
        }
        with atomic_path(run_dir / "config.json", suffix=".json") as tmp:
            tmp.write_text(json.dumps(to_jsonable(config), indent=2))
    model.set_logger(configure(str(run_dir), ["csv"]))

    start = time.perf_counter()

    def clock() -> float:
        return wall_before + time.perf_counter() - start

    evaluation = _StepEval(
        eval_env,
        every=exp.eval_freq,
        n_eval_episodes=exp.eval_episodes,
        best_model_save_path=str(run_dir),
        deterministic=True,
        verbose=0,
        callback_after_eval=_EvalLog(run_dir / "eval.csv", clock),
    )
    callbacks = [evaluation, _Checkpoint(run_dir, exp.checkpoint_freq, clock)]
    if progress:
        callbacks.append(_Progress(total, done))
    remaining = total - done
    if remaining > 0:
        model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=False)
    wall = clock()
    if remaining > 0 or not (run_dir / "model.zip").is_file():
        save_checkpoint(model, run_dir, wall)
        with atomic_path(run_dir / "model.zip", suffix=".zip") as tmp:
            model.save(tmp)
        if model.get_vec_normalize_env() is not None:
            with atomic_path(run_dir / "vecnormalize.pkl", suffix=".pkl") as tmp:
                model.get_vec_normalize_env().save(tmp)
    env.close()
    eval_env.close()
    plot_learning_curve(
        read_eval_log(run_dir / "eval.csv"),
        run_dir / "learning_curve.png",
        title=f"{exp.algo.upper()} on {exp.env_id} (seed {seed})",
    )
    steps = int(model.num_timesteps)
    return TrainResult(run_dir, steps, wall, steps / wall if wall > 0 else float("nan"))


class LoadedPolicy:
    """A trained policy as a function of one env's (unnormalised) observation."""

    def __init__(self, model: BaseAlgorithm, normalizer: VecNormalize | None) -> None:
        self.model, self.normalizer = model, normalizer

    def __call__(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        if self.normalizer is not None:
            observation = self.normalizer.normalize_obs(observation)
        action, _ = self.model.predict(observation, deterministic=True)
        return action


def load_policy(run_dir: str | os.PathLike, exp: RLExperiment) -> LoadedPolicy:
    """The final (``model.zip``) policy of a run, with its observation normaliser."""
    run_dir = Path(run_dir)
    path = run_dir / "model.zip"
    if not path.is_file():
        raise CheckpointError(f"{path} does not exist: train first (scripts/train_rl.py)")
    env = DummyVecEnv([functools.partial(_make_registered, exp.env_id, **exp.env_kwargs)])
    # An env even for inference: SB3 rebuilds a HerReplayBuffer at load, which needs one.
    model = algorithm_class(exp.algo).load(path, env=env, device="cpu")
    normalizer = None
    if (run_dir / "vecnormalize.pkl").is_file():
        normalizer = VecNormalize.load(str(run_dir / "vecnormalize.pkl"), env)
        normalizer.training = False
    return LoadedPolicy(model, normalizer)


def plot_learning_curve(
    rows: list[dict[str, float]],
    path: str | os.PathLike,
    title: str = "",
    references: dict[str, float] | None = None,
    curves: dict[str, list[dict[str, float]]] | None = None,
) -> Path:
    """Success rate (and mean return) against env steps; ``references`` are horizontal lines
    (e.g. random and scripted success), ``curves`` more labelled runs (e.g. other seeds)."""
    from kopt_gym.plotting import plt, save_figure

    curves = dict(curves or {"learned": rows})
    fig, (ax, ax_return) = plt.subplots(1, 2, figsize=(10, 3.8))
    for label, run in curves.items():
        steps = [r["timesteps"] for r in run]
        ax.plot(steps, [r["success_rate"] for r in run], marker=".", label=label)
        ax_return.plot(steps, [r["mean_return"] for r in run], marker=".", label=label)
    for i, (label, value) in enumerate((references or {}).items()):
        ax.axhline(value, ls="--", lw=1, color=f"C{i + len(curves)}", label=label)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate (evaluation)")
    ax_return.set_xlabel("env steps")
    ax_return.set_ylabel("mean episode return")
    for a in (ax, ax_return):
        a.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(title)
    return save_figure(fig, path)


def record_video(
    run_dir: str | os.PathLike,
    exp: RLExperiment,
    video_dir: str | os.PathLike,
    episodes: int = 2,
    seed: int = 0,
    width: int = 320,
    height: int = 240,
) -> list[Path]:
    """Run the trained policy with ``render_mode="rgb_array"`` under Gymnasium's
    ``RecordVideo`` (needs moviepy); returns the mp4 files."""
    from gymnasium.wrappers import RecordVideo

    policy = load_policy(run_dir, exp)
    env = gym.make(
        exp.env_id, render_mode="rgb_array", width=width, height=height, **exp.env_kwargs
    )
    video_dir = Path(video_dir)
    env = RecordVideo(
        env,
        str(video_dir),
        episode_trigger=lambda _: True,
        name_prefix=exp.env_id.replace("/", "-"),
    )
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            done = terminated or truncated
    env.close()
    return sorted(video_dir.glob("*.mp4"))
