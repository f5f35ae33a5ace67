"""The moving-object handover environment (``kopt_gym/Handover-v0``) and its parts.

One concept a module: :mod:`.robot` (the Franka Panda from gymnasium-robotics' assets),
:mod:`.objects` (the object catalogue), :mod:`.motions` (the person's paths), :mod:`.scene` (the
composed MuJoCo scene), :mod:`.arm` (batched kinematics and collision query for planners),
:mod:`.env` (the env).
"""

from kopt_gym.envs.handover.arm import (
    ArmClearance,
    ArmCollisionChecker,
    ArmKinematics,
    make_arm_checker,
)
from kopt_gym.envs.handover.env import CONTROL_MODES, OBS_SLICES, OUTCOMES, HandoverEnv
from kopt_gym.envs.handover.motions import MOTIONS, MotionParams
from kopt_gym.envs.handover.objects import (
    HANDOVER_OBJECTS,
    TEST_OBJECTS,
    TRAIN_OBJECTS,
    HandoverObject,
)

__all__ = [
    "HandoverEnv",
    "OUTCOMES",
    "OBS_SLICES",
    "CONTROL_MODES",
    "MOTIONS",
    "MotionParams",
    "HANDOVER_OBJECTS",
    "TEST_OBJECTS",
    "TRAIN_OBJECTS",
    "HandoverObject",
    "ArmKinematics",
    "ArmCollisionChecker",
    "ArmClearance",
    "make_arm_checker",
]
