"""The kopt-gym environments (registered in :mod:`kopt_gym.registration`)."""

from kopt_gym.envs.push import PUSH_OBJECTS, PushEnv

__all__ = ["PushEnv", "PUSH_OBJECTS"]
