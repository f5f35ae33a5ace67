"""kopt-gym: MuJoCo environments and learned predictors from Kopicki, Belter, Wyatt et al.

Importing the package registers the environments, so ``gymnasium.make("kopt_gym/Push-v0")``
works after ``import kopt_gym``.
"""

from importlib.metadata import PackageNotFoundError, version

from kopt_gym import geometry
from kopt_gym.errors import (
    CheckpointError,
    DatasetError,
    InvalidArgumentError,
    KoptGymError,
    NotFittedError,
)
from kopt_gym.registration import ENV_IDS, register_envs
from kopt_gym.tracker import SimulatedTracker, TrackerNoise
from kopt_gym.wrappers import PredictionObserver

try:
    __version__ = version("kopt-gym")
except PackageNotFoundError:  # running from a checkout that is not installed
    __version__ = "0.0.0+unknown"

register_envs()

__all__ = [
    "__version__",
    "ENV_IDS",
    "register_envs",
    "geometry",
    "TrackerNoise",
    "SimulatedTracker",
    "PredictionObserver",
    "KoptGymError",
    "InvalidArgumentError",
    "DatasetError",
    "CheckpointError",
    "NotFittedError",
]
