"""Reinforcement-learning baselines on SB3: experiment configs, training, evaluation."""

from baselines.rl.config import ALGOS, RLExperiment, experiment_ids, load_experiment

__all__ = ["ALGOS", "RLExperiment", "experiment_ids", "load_experiment"]
