"""The multi-contact lift env's parts: ``objects`` (catalogue), ``hand`` (the three-finger hand,
link spheres), ``reference`` (the randomised reference lift), ``scene`` (model, scan viewpoints),
``env`` (:class:`LiftEnv`, ``kopt_gym/MultiContactLift-v0``) and ``collect`` (lift data)."""

from kopt_gym.envs.lift.env import LiftEnv
from kopt_gym.envs.lift.hand import LINK_NAMES, link_spheres
from kopt_gym.envs.lift.objects import LIFT_OBJECTS, LiftObject
from kopt_gym.envs.lift.reference import PHASES, LiftReference, sample_reference

__all__ = [
    "LiftEnv",
    "LIFT_OBJECTS",
    "LiftObject",
    "LiftReference",
    "LINK_NAMES",
    "PHASES",
    "link_spheres",
    "sample_reference",
]
