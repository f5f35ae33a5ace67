"""Single-finger pushing (``kopt_gym/Push-v0``, ``kopt_gym/PushGoal-v0``) and its parts.

One concept a module: :mod:`.env` (the env, its objects and the finger's collision checker),
:mod:`.worlds` (the "real" object: the nominal model or one with a reality gap), :mod:`.goal`
(the short goal task for RL), :mod:`.contact` (exact penetration depths from MuJoCo's geom
distances) and :mod:`.collection` (recording pushes into trajectory datasets on several cores).
"""

from kopt_gym.envs.push.env import (
    FINGER_RADIUS,
    PUSH_OBJECTS,
    TABLE_HEIGHT,
    PushEnv,
    PushObject,
    make_push_checker,
)
from kopt_gym.envs.push.goal import PushGoalEnv

__all__ = [
    "PushEnv",
    "PushGoalEnv",
    "PushObject",
    "PUSH_OBJECTS",
    "FINGER_RADIUS",
    "TABLE_HEIGHT",
    "make_push_checker",
]
