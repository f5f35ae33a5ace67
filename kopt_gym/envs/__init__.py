"""The kopt-gym environments (registered in :mod:`kopt_gym.registration`), one subpackage each
with its own helpers: :mod:`.push`, :mod:`.shadow_hand`, :mod:`.lift`, :mod:`.handover`."""

from kopt_gym.envs.handover import HANDOVER_OBJECTS, HandoverEnv
from kopt_gym.envs.lift import LIFT_OBJECTS, LiftEnv
from kopt_gym.envs.push import PUSH_OBJECTS, PushEnv, PushGoalEnv
from kopt_gym.envs.shadow_hand import HAND_OBJECTS, ShadowHandTrackEnv

__all__ = [
    "PushEnv",
    "PushGoalEnv",
    "PUSH_OBJECTS",
    "ShadowHandTrackEnv",
    "HAND_OBJECTS",
    "HandoverEnv",
    "HANDOVER_OBJECTS",
    "LiftEnv",
    "LIFT_OBJECTS",
]
