"""What an in-hand pose estimator reads and predicts: its inputs, targets and pose update.

The report's eq. (1) regresses the object's pose change from the hand's joint change, the
previous joints and the previous object pose. :class:`Encoding` fixes how those enter a
regressor and how its output becomes the next pose; the MLP and the regression baselines share
it, so they see the same data the same way. All functions are batched over leading axes and run
on numpy arrays (inference, least squares) or torch tensors (training, differentiable through
the update for unrolled training), via :mod:`kopt_gym.quaternion`.

``inputs`` (the frame the object pose is tracked in, and how it enters the network):

* ``"world"``: the report's 7-D world pose with ``qw >= 0`` (jumps where qw changes sign, e.g.
  at 180 deg of yaw, which the egg's uniform start yaw reaches);
* ``"palm"``: the pose in the palm frame, position (3, m) and the continuous 6-D rotation
  (Zhou et al. 2019): nothing jumps, and the input does not depend on where the wrist has
  turned the palm. The palm pose at each step comes from the joint angles
  (:class:`kopt_gym.envs.shadow_hand.kinematics.PalmKinematics`).

``update`` (what the output is, and how it moves the pose, in that frame):

* ``"add"``: the report's eq. (3), ``p^t = p^{t-1} + Δp`` on the 7-vector, quaternion
  renormalised; the target is ``p^t - p^{t-1}`` with ``q^t`` flipped to ``q^{t-1}``'s side
  (its sign flips with ``qw >= 0``, a jump the 6-D input does not show);
* ``"se3"``: the body-frame pose change ``T^{X_{t-1},X_t}`` (7-D), composed;
* ``"rotvec"``: a position change (3, m) and a rotation vector (3, rad) applied on the left:
  ``x^t = x^{t-1} + Δx``, ``r^t = exp(ω) r^{t-1}``. Small and continuous, with a geodesic
  measure of its error.

The tracked *state* is the object pose in the chosen frame; :meth:`Encoding.state` and
:meth:`Encoding.world` convert with the palm poses of the step. Training unrolls in the state
frame, where no world conversion is needed between steps.

``extras`` (optional inputs the env gives besides joint angles): ``"velocities"`` (joint
velocities at t-1 and t, rad/s), ``"targets"`` (the 20 actuator targets in force during the
step, rad) and ``"touch"`` (which of the 97 touch zones feel a force at t: 1 or 0; an env made
with ``touch_sensors=True``, pairs collected with ``--touch``).

Feature layout ``(..., feature_dim)``: joint change (24), previous joints (24), previous object
pose (7 or 9), then the extras (velocities, targets, touch).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from kopt_gym import quaternion as Q
from kopt_gym.envs.shadow_hand.pairs import N_ACTUATORS, N_JOINTS, N_TOUCH
from kopt_gym.errors import InvalidArgumentError

__all__ = ["Encoding", "INPUTS", "UPDATES", "EXTRAS", "contact_flags"]

INPUTS = ("world", "palm")
UPDATES = ("add", "se3", "rotvec")
EXTRAS = ("velocities", "targets", "touch")
_EXTRA_DIM = {"velocities": 2 * N_JOINTS, "targets": N_ACTUATORS, "touch": N_TOUCH}


def contact_flags(touch):
    """The touch input of every estimator: 1 where a zone feels a force, else 0, ``(..., 97)``
    (numpy or torch, the input's type; NaN reads as 0)."""
    return (touch > 0) * 1.0


@dataclasses.dataclass(frozen=True)
class Encoding:
    """Inputs, targets and pose update of an in-hand estimator (see the module docstring)."""

    inputs: str = "palm"
    update: str = "rotvec"
    extras: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.inputs not in INPUTS:
            raise InvalidArgumentError(f"inputs={self.inputs!r}; use one of {INPUTS}")
        if self.update not in UPDATES:
            raise InvalidArgumentError(f"update={self.update!r}; use one of {UPDATES}")
        extras = tuple(self.extras)
        bad = [e for e in extras if e not in EXTRAS]
        if bad or len(set(extras)) != len(extras):
            raise InvalidArgumentError(
                f"extras={extras}; pass distinct names from {EXTRAS} (or none)"
            )
        object.__setattr__(self, "extras", tuple(e for e in EXTRAS if e in extras))

    # -- sizes and slices ----------------------------------------------------------------------

    @property
    def pose_dim(self) -> int:
        """Width of the previous-pose input (7 world, 9 palm)."""
        return 7 if self.inputs == "world" else 9

    @property
    def feature_dim(self) -> int:
        return 2 * N_JOINTS + self.pose_dim + sum(_EXTRA_DIM[e] for e in self.extras)

    @property
    def target_dim(self) -> int:
        return 6 if self.update == "rotvec" else 7

    @property
    def position_slice(self) -> slice:
        """Output columns holding the position change."""
        return slice(0, 3) if self.update == "rotvec" else slice(4, 7)

    @property
    def rotation_slice(self) -> slice:
        """Output columns holding the rotation change (rotation vector or quaternion)."""
        return slice(3, 6) if self.update == "rotvec" else slice(0, 4)

    @property
    def needs(self) -> tuple[str, ...]:
        """Pair fields beyond joints and poses this encoding reads."""
        out: tuple[str, ...] = ()
        if "velocities" in self.extras:
            out += ("velocities_prev", "velocities")
        if "targets" in self.extras:
            out += ("targets",)
        if "touch" in self.extras:
            out += ("touch",)
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"inputs": self.inputs, "update": self.update, "extras": list(self.extras)}

    # -- maths (in the state frame: world for "world" inputs, palm for "palm") --------------

    def state(self, object_pose, palm):
        """Object poses ``(..., 7)`` in the encoding's frame (palm poses ``(..., 7)`` at the same
        steps; ignored by the world encodings)."""
        return object_pose if self.inputs == "world" else Q.relative(palm, object_pose)

    def world(self, state, palm):
        """World poses ``(..., 7)`` of states."""
        return state if self.inputs == "world" else Q.compose(palm, state)

    def pose_input(self, state):
        """The previous-pose part of the features ``(..., pose_dim)``."""
        xp = Q._xp(state)
        if self.inputs == "world":
            return xp.concatenate([Q.canonical(state[..., :4]), state[..., 4:]], axis=-1)
        return xp.concatenate([state[..., 4:], Q.to_sixd(state[..., :4])], axis=-1)

    def features(self, pairs: dict, state):
        """Features ``(..., feature_dim)`` of pairs (``joints_prev``, ``joints`` and the extras'
        fields) with the previous object state (possibly an estimate)."""
        xp = Q._xp(state)
        jp, j = pairs["joints_prev"], pairs["joints"]
        parts = [j - jp, jp, self.pose_input(state)]
        if "velocities" in self.extras:
            parts += [pairs["velocities_prev"], pairs["velocities"]]
        if "targets" in self.extras:
            parts.append(pairs["targets"])
        if "touch" in self.extras:
            parts.append(contact_flags(pairs["touch"]))
        return xp.concatenate(parts, axis=-1)

    def targets(self, state_prev, state):
        """The output that moves ``state_prev`` exactly onto ``state`` ``(..., target_dim)``."""
        xp = Q._xp(state)
        if self.update == "rotvec":
            turn = Q.to_rotvec(Q.multiply(state[..., :4], Q.conjugate(state_prev[..., :4])))
            return xp.concatenate([state[..., 4:] - state_prev[..., 4:], turn], axis=-1)
        prev = xp.concatenate([Q.canonical(state_prev[..., :4]), state_prev[..., 4:]], -1)
        if self.update == "add":
            q = state[..., :4]
            q = xp.where((q * prev[..., :4]).sum(-1)[..., None] < 0, -q, q)
            return xp.concatenate([q, state[..., 4:]], axis=-1) - prev
        change = Q.relative(prev, state)
        return xp.concatenate([Q.canonical(change[..., :4]), change[..., 4:]], axis=-1)

    def apply(self, state_prev, delta):
        """Next states ``(..., 7)`` from previous states and outputs ``delta``."""
        xp = Q._xp(delta)
        if self.update == "rotvec":
            q = Q.normalize(Q.multiply(Q.from_rotvec(delta[..., 3:6]), state_prev[..., :4]))
            return xp.concatenate([q, state_prev[..., 4:] + delta[..., :3]], axis=-1)
        prev = xp.concatenate([Q.canonical(state_prev[..., :4]), state_prev[..., 4:]], -1)
        if self.update == "add":
            nxt = prev + delta  # eq. (3)
            return xp.concatenate([Q.normalize(nxt[..., :4]), nxt[..., 4:]], axis=-1)
        change = xp.concatenate([Q.normalize(delta[..., :4]), delta[..., 4:]], axis=-1)
        return Q.compose(prev, change)
