"""Shadow-hand in-hand tracking (``kopt_gym/ShadowHandTrack-v0``) and its parts.

One concept a module: :mod:`.env` (the hand loosely holding an object, the object pose hidden),
:mod:`.kinematics` (the palm's forward kinematics batched over configurations),
:mod:`.pairs` (the on-disk (previous, next) pairs dataset), :mod:`.collection` (collecting pairs
on a process pool or on Ray) and :mod:`.observer` (an estimator run beside the env, drawn as a
ghost).
"""

from kopt_gym.envs.shadow_hand.env import (
    DROP_HEIGHT,
    HAND_JOINTS,
    HAND_OBJECTS,
    HandObject,
    ShadowHandTrackEnv,
    touch_sensor_ids,
)

__all__ = [
    "ShadowHandTrackEnv",
    "HandObject",
    "HAND_OBJECTS",
    "HAND_JOINTS",
    "DROP_HEIGHT",
    "touch_sensor_ids",
]
