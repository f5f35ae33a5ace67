"""Scripted policies used for data collection."""

from baselines.random_hand import RandomHandPolicy
from baselines.random_push import RandomPushPolicy

__all__ = ["RandomHandPolicy", "RandomPushPolicy"]
