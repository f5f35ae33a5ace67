"""Registers every kopt-gym environment with Gymnasium, in one place."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS", "register_envs"]

# id -> (entry point, max_episode_steps[, kwargs])
_ENVS = {
    "kopt_gym/Push-v0": ("kopt_gym.envs.push.env:PushEnv", 330),  # 11 s at 30 Hz, the paper's push
    # The goal task RL learns on a CPU (Fetch-style: short episodes, goals near the object and
    # ahead of it, finger starting 1-3 cm from the polyflap); the README's "RL baselines" says why.
    "kopt_gym/PushGoal-v0": (
        "kopt_gym.envs.push.goal:PushGoalEnv",
        50,  # 1.67 s at 30 Hz, as FetchPush's 50 steps
        {
            "object": "polyflap",
            "approach_distance": (0.08, 0.10),
            "goal_distance": (0.06, 0.12),
            "distance_threshold": 0.05,  # FetchPush's
        },
    ),
    # 8 s at 25 Hz: twice the hand report's 100-step (4 s) sequences.
    "kopt_gym/ShadowHandTrack-v0": ("kopt_gym.envs.shadow_hand.env:ShadowHandTrackEnv", 200),
    # 30 s at 30 Hz: the paper's handover trials ran about half a minute.
    "kopt_gym/Handover-v0": ("kopt_gym.envs.handover.env:HandoverEnv", 900),
    # 15 s at 30 Hz: the paper's multi-contact lift (sec. V).
    "kopt_gym/MultiContactLift-v0": ("kopt_gym.envs.lift.env:LiftEnv", 450),
}
ENV_IDS = tuple(_ENVS)


def register_envs() -> None:
    """Register the envs (idempotent: importing kopt_gym calls it)."""
    for env_id, (entry_point, max_steps, *kwargs) in _ENVS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=entry_point,
                max_episode_steps=max_steps,
                kwargs=kwargs[0] if kwargs else {},
            )
