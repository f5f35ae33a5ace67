"""Executable grasps: each hypothesis's gripper checked against the scanned cloud and the
person's hand before it is followed (our addition; the paper's generator does not do this).

The learned generator (:mod:`.contact_model`) places the jaws on the cloud with a thin palm
model; the planner's collision query (:class:`~kopt_gym.envs.handover.arm.ArmCollisionChecker`)
covers the hand with conservative spheres. Without reconciling the two, most grip waypoints put
the hand 1-3 cm "into" the object or onto the person's fingers, the IK then stops short of them
(the grasp can never be executed) and the paper's eq. (9) error hardly notices (4 cm weighs
0.1). So, once per episode:

- the gripper's spheres (hand and fingers at the grip opening) are placed at every grip
  waypoint, in the object frame;
- a grip whose hand (not the fingers, which are meant to touch) is closer than ``margin`` to
  the cloud is backed off along its approach axis in 2.5 mm steps, up to ``max_backoff``;
- a trajectory whose gripper comes within ``person_margin`` of the person's hand at the approach
  or the grip waypoint is set aside;
- the first ``n`` feasible trajectories are kept (if fewer exist, the infeasible ones follow in
  their rank order, so the planner always has ``n``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from baselines.grasp_planner.hypotheses import GraspHypotheses, backed_off
from kopt_gym import geometry
from kopt_gym.envs.handover.arm import ArmCollisionChecker, ArmKinematics
from kopt_gym.errors import InvalidArgumentError

__all__ = ["FeasibilityReport", "gripper_spheres", "executable_hypotheses"]

HAND_BODY = 6  # chain index of link7 (the hand); 7 and 8 are the fingers
BACKOFF_STEP = 0.0025  # m


@dataclasses.dataclass(frozen=True)
class FeasibilityReport:
    """What :func:`executable_hypotheses` did: candidates checked, feasible ones, grips backed
    off (and by how much, m), trajectories set aside for the person's hand or the object."""

    candidates: int
    feasible: int
    backed_off: int
    mean_backoff: float
    near_person: int
    into_object: int


def gripper_spheres(
    kinematics: ArmKinematics, checker: ArmCollisionChecker, opening: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The gripper's collision spheres in the tool frame at ``opening`` (m): centres ``(S, 3)``
    (or ``(K, S, 3)`` for ``K`` openings ``(K,)``, one batched forward pass), radii ``(S,)`` and
    whether each belongs to the hand (not a finger) ``(S,)``. The hand and fingers are rigid in
    the tool frame (the fingers for a given opening), so any arm configuration gives the same
    answer; the zero configuration is used."""
    openings = np.atleast_1d(np.asarray(opening, dtype=float))
    q = np.zeros((len(openings), 7))
    centres = checker.sphere_centres(q, openings).transpose(2, 1, 0).astype(float)  # (K, S, 3)
    tool = kinematics.tool_pose(q, openings)  # (K, 7)
    body = checker.spheres.body
    mine = body >= HAND_BODY
    rot = geometry.rotation_matrices(tool[:, :4])  # (K, 3, 3)
    local = (centres[:, mine] - tool[:, None, 4:]) @ rot  # R^T (c - t), row-wise
    radii, hand = checker.spheres.radius[mine], body[mine] == HAND_BODY
    return (local[0] if np.ndim(opening) == 0 else local), radii, hand


def _clearances(poses, spheres, radii, hand, checker):
    """Object clearance of the hand spheres and person clearance of all gripper spheres, for
    tool poses ``(C, 7)`` in the object frame with their gripper's spheres ``(C, S, 3)``
    (tool frame): ``(C,)`` each."""
    rot = geometry.rotation_matrices(poses[:, :4])  # (C, 3, 3)
    points = np.einsum("cij,csj->csi", rot, spheres) + poses[:, None, 4:]  # (C, S, 3)
    flat = points.reshape(-1, 3)
    obj = (checker.object_distance(flat).reshape(points.shape[:2]) - radii)[:, hand]
    person = checker.person_distance(flat).reshape(points.shape[:2]) - radii
    return obj.min(axis=1), person.min(axis=1)


def executable_hypotheses(
    hypotheses: GraspHypotheses,
    n: int,
    kinematics: ArmKinematics,
    checker: ArmCollisionChecker,
    margin: float = 0.005,
    person_margin: float = 0.02,
    max_backoff: float = 0.025,
) -> tuple[GraspHypotheses, FeasibilityReport]:
    """The first ``n`` executable trajectories of ``hypotheses`` (ranked, object frame), grips
    backed off where the hand would enter the cloud; see the module docstring."""
    if not (isinstance(n, int | np.integer) and n >= 1):
        raise InvalidArgumentError(f"n must be an int >= 1, got {n!r}")
    local = hypotheses.local.copy()  # (C, m, 7)
    openings = hypotheses.openings
    steps = np.arange(0.0, max_backoff + 1e-9, BACKOFF_STEP)
    n_steps = len(steps)
    # every back-off distance of every grip in one query: (C, D, 7), each with its own opening
    grip_spheres, radii, hand = gripper_spheres(kinematics, checker, openings[:, -1])
    trials = backed_off(local[:, -1][:, None].repeat(n_steps, 1), steps[None].repeat(len(local), 0))
    obj, person = _clearances(trials.reshape(-1, 7), grip_spheres.repeat(n_steps, axis=0), radii,
                              hand, checker)  # fmt: skip
    obj, person = obj.reshape(len(local), -1), person.reshape(len(local), -1)
    clear = obj >= margin
    first = np.where(clear.any(axis=1), clear.argmax(axis=1), -1)
    shift = np.where(first >= 0, steps[np.maximum(first, 0)], np.nan)
    person_ok = person[np.arange(len(local)), np.maximum(first, 0)] >= person_margin
    # the approach waypoint, open gripper
    approach_spheres, _, _ = gripper_spheres(kinematics, checker, openings[:, 0])
    _, person = _clearances(local[:, 0], approach_spheres, radii, hand, checker)
    person_ok &= person >= person_margin
    into_object = np.isnan(shift)
    feasible = ~into_object & person_ok
    moved = feasible & (shift > 0)
    local[moved, -1] = backed_off(local[moved, -1], shift[moved])
    order = np.concatenate([np.flatnonzero(feasible), np.flatnonzero(~feasible)])[:n]
    kept = dataclasses.replace(hypotheses, local=local).take(order)
    report = FeasibilityReport(
        candidates=len(local), feasible=int(feasible.sum()), backed_off=int(moved.sum()),
        mean_backoff=float(shift[moved].mean()) if moved.any() else 0.0,
        near_person=int((~person_ok & ~into_object).sum()), into_object=int(into_object.sum()),
    )  # fmt: skip
    return kept, report
