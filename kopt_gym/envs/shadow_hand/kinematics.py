"""Forward kinematics of one body of a MuJoCo model, batched over configurations.

MuJoCo's ``mj_kinematics`` computes every body for one configuration at a time; an estimator
that needs the Shadow hand's palm pose for a batch of joint vectors (every training batch, and
every step of a tracker) would loop over it. :class:`PalmKinematics` reads the chain from the
world to one body out of the model once (fixed offsets and hinge joints), folds the constant
parts together, and evaluates the chain on numpy arrays or torch tensors of any batch shape
with :mod:`kopt_gym.quaternion`. Its constants are plain arrays, so it is saved with a model and
needs no MuJoCo model afterwards. ``tests/test_hand_kinematics.py`` checks it against
``mj_kinematics``.
"""

from __future__ import annotations

from collections.abc import Mapping

import mujoco
import numpy as np

from kopt_gym import quaternion
from kopt_gym.errors import InvalidArgumentError

__all__ = ["PalmKinematics", "shadow_palm"]


class PalmKinematics:
    """World pose of one body as a function of the model's joint positions.

    The chain is: a constant pose, then per hinge ``i`` a constant offset followed by a rotation
    of ``joints[..., qpos[i]]`` rad about ``axis[i]``, then a constant pose. Hinges must sit at
    their body's origin (``jnt_pos = 0``, true for the Shadow hand's wrist).

    Args:
        prefix: ``(7,)`` pose of the frame before the first hinge (world).
        offsets: ``(H, 7)`` constant pose between hinge ``i - 1`` and hinge ``i``.
        axes: ``(H, 3)`` unit hinge axes (in the frame after the offset).
        qpos: ``(H,)`` index of each hinge angle in the joint vector.
        suffix: ``(7,)`` pose of the body in the frame after the last hinge.
    """

    def __init__(self, prefix, offsets, axes, qpos, suffix) -> None:
        self.prefix = np.asarray(prefix, dtype=float).reshape(7)
        self.offsets = np.asarray(offsets, dtype=float).reshape(-1, 7)
        self.axes = np.asarray(axes, dtype=float).reshape(-1, 3)
        self.qpos = np.asarray(qpos, dtype=np.int64).reshape(-1)
        self.suffix = np.asarray(suffix, dtype=float).reshape(7)
        if not len(self.offsets) == len(self.axes) == len(self.qpos):
            raise InvalidArgumentError("offsets, axes and qpos must have one row per hinge")
        # Hinge i turns the frame by C_q (c + s a) with c, s = cos, sin of half its angle:
        # linear in (c, s), so the constant rotation and the axis fold into a (4, 2) matrix.
        first = quaternion.compose(self.prefix, self.offsets[0]) if len(self.qpos) else None
        rotations = [first[:4] if first is not None else None] + list(self.offsets[1:, :4])
        self._fold = np.stack(
            [
                np.stack([q, quaternion.multiply(q, np.r_[0.0, a])], axis=-1)
                for q, a in zip(rotations, self.axes, strict=True)
            ]
        ) if len(self.qpos) else np.zeros((0, 4, 2))  # fmt: skip
        self._first_position = first[4:] if first is not None else None
        self._first = first
        self._identity_suffix = bool(np.allclose(self.suffix, [1, 0, 0, 0, 0, 0, 0]))
        # pose()'s chain as contiguous (position, quaternion, axis, index) per hinge, and its
        # one-entry cache: a tracker asks for the same joints' pose more than once a step
        self._steps = [
            (np.ascontiguousarray(off[4:]), np.ascontiguousarray(off[:4]),
             np.ascontiguousarray(axis), int(index))
            for off, axis, index in zip([first, *self.offsets[1:]] if first is not None else [],
                                        self.axes, self.qpos, strict=True)
        ]  # fmt: skip
        self._last: tuple[bytes, np.ndarray] | None = None

    @classmethod
    def from_model(cls, model: mujoco.MjModel, body: str = "robot0:palm") -> PalmKinematics:
        """The chain from the world to ``body`` in ``model`` (fixed bodies and hinge joints)."""
        try:
            body_id = model.body(body).id
        except KeyError as e:
            raise InvalidArgumentError(f"the model has no body {body!r}") from e
        chain = []
        b = body_id
        while b != 0:
            chain.append(b)
            b = model.body_parentid[b]
        pose = np.array([1.0, 0, 0, 0, 0, 0, 0])  # constant part since the last hinge
        prefix, offsets, axes, qpos = None, [], [], []
        for b in reversed(chain):
            pose = quaternion.compose(pose, np.r_[model.body_quat[b], model.body_pos[b]])
            n = model.body_jntnum[b]
            if n == 0:
                continue
            j = model.body_jntadr[b]
            if n > 1 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise InvalidArgumentError(
                    f"body {model.body(b).name!r} has {n} joints of type {model.jnt_type[j]}; "
                    "PalmKinematics supports one hinge per body"
                )
            if np.abs(model.jnt_pos[j]).max() > 1e-12:
                raise InvalidArgumentError(
                    f"hinge {model.joint(j).name!r} is not at its body's origin"
                )
            prefix = np.array([1.0, 0, 0, 0, 0, 0, 0])  # the constants go into offsets[0]
            offsets.append(pose)
            axes.append(model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j]))
            qpos.append(model.jnt_qposadr[j])
            pose = np.array([1.0, 0, 0, 0, 0, 0, 0])
        if prefix is None:  # a body fixed to the world: its pose is the constant suffix
            return cls([1.0, 0, 0, 0, 0, 0, 0], np.zeros((0, 7)), np.zeros((0, 3)), [], pose)
        return cls(prefix, offsets, axes, qpos, pose)

    def poses(self, joints):
        """World poses ``(..., 7)`` of the body for joint vectors ``(..., n)`` (rad; numpy or
        torch, the output is of the same kind)."""
        xp = quaternion._xp(joints)
        if len(self.qpos) == 0:
            const = quaternion._constant(self.suffix, joints)
            return xp.broadcast_to(const, tuple(joints.shape[:-1]) + (7,))
        angles = joints[..., self.qpos]  # (..., H)
        half = angles[..., None] / 2
        cs = xp.concatenate([xp.cos(half), xp.sin(half)], axis=-1)  # (..., H, 2)
        fold = quaternion._constant(self._fold, joints)
        q = (fold[0] @ cs[..., 0, :, None])[..., 0]
        p = xp.broadcast_to(
            quaternion._constant(self._first_position, joints), tuple(q.shape[:-1]) + (3,)
        )
        for i in range(1, len(self.qpos)):
            p = p + quaternion.rotate(q, quaternion._constant(self.offsets[i, 4:], joints))
            q = quaternion.multiply(q, (fold[i] @ cs[..., i, :, None])[..., 0])
        pose = xp.concatenate([q, p], axis=-1)
        if not self._identity_suffix:
            pose = quaternion.compose(pose, quaternion._constant(self.suffix, joints))
        return pose

    def pose(self, joints: np.ndarray) -> np.ndarray:
        """World pose ``(7,)`` for one joint vector ``(n,)`` (rad), on MuJoCo's own pose
        functions: the same value as :meth:`poses` at a fraction of numpy's per-call cost (the
        last joints' pose is kept, so asking again for the same joints costs a copy)."""
        joints = np.asarray(joints)
        key = joints.dtype.str.encode() + joints.tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1].copy()
        out = np.empty(7)
        pos, quat = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
        p2, q2, turn = out[4:], out[:4], np.empty(4)
        for off_pos, off_quat, axis, index in self._steps:
            mujoco.mju_mulPose(p2, q2, pos, quat, off_pos, off_quat)
            mujoco.mju_axisAngle2Quat(turn, axis, float(joints[index]))
            mujoco.mju_mulQuat(quat, q2, turn)
            pos[:] = p2
        if self._steps and self._identity_suffix:
            out[:4], out[4:] = quat, pos
        else:
            mujoco.mju_mulPose(p2, q2, pos, quat, self.suffix[4:], self.suffix[:4])
        self._last = (key, out.copy())
        return out

    def state(self) -> dict[str, np.ndarray]:
        """The chain's constants (for saving with a model); :meth:`from_state` restores it."""
        return dict(prefix=self.prefix, offsets=self.offsets, axes=self.axes, qpos=self.qpos,
                    suffix=self.suffix)  # fmt: skip

    @classmethod
    def from_state(cls, state: Mapping[str, np.ndarray]) -> PalmKinematics:
        return cls(**{k: np.asarray(state[k]) for k in ("prefix", "offsets", "axes", "qpos",
                                                       "suffix")})  # fmt: skip


_SHADOW: list[PalmKinematics] = []


def shadow_palm() -> PalmKinematics:
    """The palm of ``kopt_gym/ShadowHandTrack-v0``'s Shadow hand (the same for every object)."""
    if not _SHADOW:
        from kopt_gym.envs.shadow_hand.env import _hand_model, _scene_path

        _SHADOW.append(PalmKinematics.from_model(_hand_model(_scene_path("egg"))))
    return _SHADOW[0]
