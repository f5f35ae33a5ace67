"""``kopt_gym/PushGoal-v0``: the push scene as a goal task short enough for RL on a CPU."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import utils

from kopt_gym.envs.push.env import TABLE_HALF_SIZE, PushEnv
from kopt_gym.errors import InvalidArgumentError

__all__ = ["PushGoalEnv"]


class PushGoalEnv(PushEnv):
    """:class:`~kopt_gym.envs.push.env.PushEnv` with goals ahead of the object, seen from the
    finger.

    ## Description
    The same scene, tracker, actions, observations and rewards as ``Push-v0``; only the goal
    distribution differs. The goal lies ``goal_distance`` m from the object's start position in
    a direction within ``+-goal_cone`` rad of the line from the finger's start to the object
    (``Push-v0``: any direction). Every goal can then be reached by pushing forwards in a short
    episode, as FetchPush's goals near the object can; going round the object is the harder
    ``Push-v0`` task. A ``goal`` given to ``reset(options=...)`` is used as is.

    ## Arguments
    ``goal_cone`` (float, pi/3 rad): half-angle of the goal directions, in (0, pi] (pi gives
    ``Push-v0``'s distribution); every other keyword is :class:`PushEnv`'s.

    ## Version History
    - v0: initial version.
    """

    def __init__(self, goal_cone: float = math.pi / 3, **kwargs: Any) -> None:
        if not (isinstance(goal_cone, int | float) and 0 < goal_cone <= math.pi):
            raise InvalidArgumentError(f"goal_cone must be in (0, pi] rad, got {goal_cone!r}")
        super().__init__(**kwargs)
        utils.EzPickle.__init__(self, goal_cone=goal_cone, **kwargs)
        self.goal_cone = float(goal_cone)

    def reset_model(self) -> dict[str, np.ndarray]:
        obs = super().reset_model()
        if "goal" in self._reset_options:
            return obs
        qpos = self.data.qpos
        start = qpos[self._object_qpos : self._object_qpos + 2]  # (2,) m, world x-y
        finger = qpos[self._finger_qpos : self._finger_qpos + 2]
        rng = self.np_random
        angle = math.atan2(*(start - finger)[::-1]) + rng.uniform(-self.goal_cone, self.goal_cone)
        distance = rng.uniform(*self.goal_distance)
        goal = start + distance * np.array([math.cos(angle), math.sin(angle)])
        self._goal = np.clip(goal, -TABLE_HALF_SIZE + 0.05, TABLE_HALF_SIZE - 0.05)
        return self._get_obs()
