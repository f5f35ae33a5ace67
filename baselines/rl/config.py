"""RL experiment configs: per env, RL Zoo hyperparameters plus what training and benchmarking
need (``baselines/rl/experiments.yml`` and ``baselines/rl/hyperparams/<algo>.yml``)."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path
from typing import Any

import yaml

from kopt_gym.errors import InvalidArgumentError

__all__ = ["CONFIG_DIR", "ALGOS", "RLExperiment", "load_experiment", "experiment_ids"]

CONFIG_DIR = Path(__file__).resolve().parent
EXPERIMENTS_FILE = CONFIG_DIR / "experiments.yml"
ALGOS = ("sac", "tqc", "ppo")
_OFF_POLICY = ("sac", "tqc")
# Keys of an RL Zoo entry that are not arguments of the algorithm's constructor.
_ZOO_KEYS = ("n_timesteps", "n_envs", "normalize", "policy", "env_wrapper", "frame_stack")
_EXPERIMENT_KEYS = {
    "algo", "env_kwargs", "eval_freq", "eval_episodes", "checkpoint_freq", "scripted_policy",
    "bench_episodes", "quick_timesteps",
}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class RLExperiment:
    """One env's RL set-up. Steps count env steps of all training envs together."""

    env_id: str
    algo: str
    hyperparams: dict[str, Any]  # the RL Zoo entry as read (strings not yet parsed)
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    eval_freq: int = 5000
    eval_episodes: int = 20
    checkpoint_freq: int = 5000
    scripted_policy: str | None = None
    bench_episodes: int = 100
    quick_timesteps: int = 3000

    @property
    def off_policy(self) -> bool:
        return self.algo in _OFF_POLICY

    @property
    def n_envs(self) -> int:
        return int(self.hyperparams.get("n_envs", 1))

    @property
    def n_timesteps(self) -> int:
        return int(float(self.hyperparams["n_timesteps"]))

    @property
    def policy(self) -> str:
        return str(self.hyperparams.get("policy", "MultiInputPolicy"))

    @property
    def normalize(self) -> dict[str, Any] | None:
        """``VecNormalize`` keyword arguments, or None (RL Zoo's ``normalize`` key)."""
        value = self.hyperparams.get("normalize", False)
        if value is True:
            return {}
        if not value:
            return None
        return _zoo_value("normalize", value)

    def algo_kwargs(self) -> dict[str, Any]:
        """Constructor arguments of the SB3 algorithm, RL Zoo conventions resolved: ``"dict(...)"``
        strings parsed (as literals, never evaluated), ``replay_buffer_class`` names looked up,
        ``lin_<x>`` learning rates as linear schedules."""
        import stable_baselines3
        from stable_baselines3.common.utils import LinearSchedule

        kwargs = {k: v for k, v in self.hyperparams.items() if k not in _ZOO_KEYS}
        for key in ("policy_kwargs", "replay_buffer_kwargs"):
            if key in kwargs:
                kwargs[key] = _zoo_value(key, kwargs[key])
        if "replay_buffer_class" in kwargs:
            name = kwargs["replay_buffer_class"]
            if not hasattr(stable_baselines3, name):
                raise InvalidArgumentError(
                    f"replay_buffer_class {name!r} is not a stable_baselines3 class "
                    f"(e.g. 'HerReplayBuffer')"
                )
            kwargs["replay_buffer_class"] = getattr(stable_baselines3, name)
        for key in ("learning_rate", "clip_range"):
            value = kwargs.get(key)
            if isinstance(value, str) and value.startswith("lin_"):
                kwargs[key] = LinearSchedule(float(value[4:]), 0.0, 1.0)
        if isinstance(kwargs.get("train_freq"), list):
            kwargs["train_freq"] = tuple(kwargs["train_freq"])
        return kwargs


def experiment_ids(path: str | Path = EXPERIMENTS_FILE) -> list[str]:
    """Env ids that have an RL experiment."""
    return list(_read_yaml(Path(path)))


def load_experiment(env_id: str, path: str | Path = EXPERIMENTS_FILE) -> RLExperiment:
    """The experiment of ``env_id`` from ``path`` and its algorithm's RL Zoo file beside it."""
    path = Path(path)
    experiments = _read_yaml(path)
    if env_id not in experiments:
        raise InvalidArgumentError(
            f"no RL experiment for {env_id!r} in {path}; configured: {', '.join(experiments)}"
        )
    entry = dict(experiments[env_id])
    unknown = set(entry) - _EXPERIMENT_KEYS
    if unknown:
        raise InvalidArgumentError(
            f"unknown keys {sorted(unknown)} for {env_id!r} in {path}; valid keys: "
            f"{sorted(_EXPERIMENT_KEYS)}"
        )
    algo = entry.pop("algo", None)
    if algo not in ALGOS:
        raise InvalidArgumentError(f"algo of {env_id!r} must be one of {ALGOS}, got {algo!r}")
    zoo_file = path.parent / "hyperparams" / f"{algo}.yml"
    zoo = _read_yaml(zoo_file)
    if env_id not in zoo:
        raise InvalidArgumentError(f"no {algo} hyperparameters for {env_id!r} in {zoo_file}")
    return RLExperiment(env_id=env_id, algo=algo, hyperparams=dict(zoo[env_id]), **entry)


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise InvalidArgumentError(f"RL config file {path} does not exist")
    with open(path) as f:
        data = yaml.safe_load(f)
    if not isinstance(data, dict):
        raise InvalidArgumentError(f"{path} must map env ids to settings")
    return data


def _zoo_value(key: str, value: Any) -> dict[str, Any]:
    """An RL Zoo keyword-argument value: a mapping, or the string ``"dict(a=1, b=[2, 3])"``
    (RL Zoo evaluates it as Python; here only literal arguments are accepted)."""
    if isinstance(value, dict):
        return dict(value)
    try:
        call = ast.parse(str(value).strip(), mode="eval").body
        if not (isinstance(call, ast.Call) and getattr(call.func, "id", None) == "dict"):
            raise ValueError("not a dict(...) call")
        if call.args:
            raise ValueError("positional arguments")
        return {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
    except (SyntaxError, ValueError) as error:
        raise InvalidArgumentError(
            f"{key} must be a mapping or a 'dict(name=literal, ...)' string, got {value!r} "
            f"({error})"
        ) from None
