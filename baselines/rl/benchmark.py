"""The RL benchmark: success of a trained policy against a random and a scripted one on the same
held-out episodes (``scripts/bench_rl.py`` is the command line)."""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from scipy import stats

from baselines.rl.config import RLExperiment
from kopt_gym.errors import InvalidArgumentError

__all__ = ["HELD_OUT_SEED", "episode_successes", "policy_factories", "compare"]

# Held-out episodes: reset seeds HELD_OUT_SEED + i, never used in training (training envs use
# seed .. seed + n_envs - 1 once and then continue their RNG; evaluations during training use
# seed + 10_000).
HELD_OUT_SEED = 1_000_000

# A policy factory takes (env, episode seed) and returns (reset(obs) or None, act(obs)).
PolicyFactory = Callable[[gym.Env, int], tuple[Callable | None, Callable]]


def scripted_factory(spec: str) -> PolicyFactory:
    """Factory of a ``"module:Class"`` scripted policy (``Class.for_env(env, seed)``)."""
    module, _, name = spec.partition(":")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as error:
        raise InvalidArgumentError(
            f"scripted_policy {spec!r} must name an importable 'module:Class' ({error})"
        ) from None

    def make(env: gym.Env, seed: int):
        policy = cls.for_env(env, seed=seed)
        return policy.reset, policy

    return make


def random_factory(env: gym.Env, seed: int):
    """Uniform random actions from the env's action space, seeded per episode."""
    env.action_space.seed(seed)
    return None, lambda _obs: env.action_space.sample()


def policy_factories(exp: RLExperiment, learned: Callable | None) -> dict[str, PolicyFactory]:
    """``learned`` (a function of the observation), ``random`` and ``scripted`` factories."""
    factories: dict[str, PolicyFactory] = {}
    if learned is not None:
        factories["learned"] = lambda env, seed: (None, learned)
    factories["random"] = random_factory
    if exp.scripted_policy:
        factories["scripted"] = scripted_factory(exp.scripted_policy)
    return factories


def episode_successes(
    exp: RLExperiment, factory: PolicyFactory, seeds: Sequence[int]
) -> np.ndarray:
    """``(E,)`` bool: ``info["is_success"]`` at the end of each episode (reset with each seed)."""
    env = gym.make(exp.env_id, **exp.env_kwargs)
    out = np.zeros(len(seeds), dtype=bool)
    for i, seed in enumerate(seeds):
        obs, info = env.reset(seed=int(seed))
        reset, act = factory(env, int(seed))
        if reset is not None:
            reset(obs)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs))
            done = terminated or truncated
        out[i] = bool(info.get("is_success", False))
    env.close()
    return out


def compare(successes: dict[str, np.ndarray], rng: int | np.random.Generator = 0) -> dict:
    """Success rate with a 95 % bootstrap interval per policy, and for ``learned`` against each
    other policy an exact McNemar test on the same episodes (paired: same seeds)."""
    rng = np.random.default_rng(rng)
    out: dict[str, Any] = {"rate": {}, "ci95": {}, "paired": {}}
    for name, s in successes.items():
        s = np.asarray(s, dtype=float)
        out["rate"][name] = float(s.mean())
        boot = rng.choice(s, size=(2000, len(s)), replace=True).mean(axis=1)
        out["ci95"][name] = [float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))]
    if "learned" in successes:
        learned = np.asarray(successes["learned"], dtype=bool)
        for name, s in successes.items():
            if name == "learned":
                continue
            other = np.asarray(s, dtype=bool)
            wins, losses = int(np.sum(learned & ~other)), int(np.sum(~learned & other))
            p = stats.binomtest(wins, wins + losses).pvalue if wins + losses else 1.0
            out["paired"][name] = {"learned_only": wins, "other_only": losses, "p": float(p)}
    return out


def load_average() -> list[float]:
    return list(os.getloadavg())
