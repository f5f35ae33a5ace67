"""A per-frame in-hand pose regressor: the object's pose in the palm from one hand reading.

The recurrent estimators (the MLP of :mod:`predictors.mlp`, the regressions) move the previous
estimate by a predicted change, so their error only grows (open loop). :class:`FrameRegressor`
reads no previous pose: an MLP maps the current reading (joint angles, joint velocities and the
actuator targets: a position servo's error is the load on its joint, a proxy for the contact
forces) to the object's position (m) and orientation in the palm frame. Its error does not grow
with time, but each estimate is noisy; :class:`predictors.fused_estimator.FusedEstimator` pulls a
recurrent estimate towards it (a complementary filter).

For an object symmetric about a body axis (egg, pen) the spin about that axis is not
observable, and the regressor predicts the axis only (``(3,)`` unit, palm frame; the loss
``1 - |cos|`` between the predicted and the true axis, blind to head and tail); the pose it
returns keeps the previous estimate's spin (the smallest rotation that carries the previous axis
onto the predicted one). Otherwise it predicts the continuous 6-D rotation (Zhou et al. 2019)
with a chordal loss on the Gram-Schmidt rotation matrix. For an object whose shape has a finite
group of self-rotations (the block, a cube: the 24 rotations of the octahedral group) a reading
cannot tell those apart either, so ``symmetry_group`` makes the loss the least chordal distance
to any of the equivalent rotations (the "min over symmetries" loss of symmetric-object pose
estimation; PoseCNN's ShapeMatch-Loss is blind to the same ambiguity by matching closest
points); the estimate then takes the equivalent nearest to the previous one, so the full rotation
stays tracked.

With ``uncertainty`` the network also predicts a log-precision of its position and of its
rotation for each reading (heteroscedastic regression, Kendall and Gal 2017): the Gaussian
negative log-likelihood of the detached errors trains those two outputs only through the errors'
size, so hard readings do not lose weight in the mean's own loss (the pitfall of a plain
Gaussian NLL that Seitzer et al. 2022 describe). The fused estimator then trusts each reading in
proportion to its predicted precision, as a Kalman gain would.

Written by hand (torch for training, numpy for inference) because no library fits a network to
this target structure; the forward pass is three float32 matrix products.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from kopt_gym import quaternion as Q
from kopt_gym.envs.shadow_hand.kinematics import PalmKinematics, shadow_palm
from kopt_gym.envs.shadow_hand.pairs import PairDataset
from kopt_gym.errors import DatasetError, InvalidArgumentError
from predictors.checkpoint import load_checkpoint, save_checkpoint
from predictors.hand_encoding import contact_flags
from predictors.pose_estimator import HandReading, InHandEstimator

__all__ = [
    "FrameRegressor",
    "pull_towards",
    "symmetry_rotations",
    "nearest_equivalent",
]

_VERSION = 1
_FIELDS = ("joints", "velocities", "targets", "object")
_LABEL_BLOCK = 500_000  # rows per forward-kinematics call while labelling


def _sixd_to_matrix(six):
    """Gram-Schmidt rotation matrices ``(..., 3, 3)`` of 6-D vectors (numpy or torch)."""
    xp = Q._xp(six)
    a, b = six[..., :3], six[..., 3:6]
    a = a / ((a * a).sum(-1, keepdims=True) + 1e-12) ** 0.5
    b = b - (a * b).sum(-1, keepdims=True) * a
    b = b / ((b * b).sum(-1, keepdims=True) + 1e-12) ** 0.5
    c = Q._cross(a, b)
    return xp.stack([a, b, c], axis=-1)


def symmetry_rotations(group: str) -> np.ndarray:
    """The rotations ``(G, 4) [w x y z]`` of a finite rotation group in scipy's naming
    (``Rotation.create_group``: ``"O"`` the cube's 24, ``"T"``, ``"I"``, ``"Cn"``, ``"Dn"``), about
    the body frame's axes."""
    from scipy.spatial.transform import Rotation

    try:
        rotations = Rotation.create_group(group)
    except (ValueError, TypeError) as err:
        raise InvalidArgumentError(
            f"symmetry_group={group!r} is not a rotation group scipy knows ({err}); pass 'O' "
            "(a cube), 'T', 'I', 'Cn' or 'Dn' (n a positive integer), or None"
        ) from None
    return Q.canonical(rotations.as_quat(scalar_first=True))


def nearest_equivalent(reference: np.ndarray, rotation: np.ndarray, symmetries: np.ndarray):
    """Of the rotations ``rotation g`` (``rotation`` ``(B, 4)``, ``g`` each of ``symmetries``
    ``(G, 4)``, body-side), the one nearest to ``reference`` ``(B, 4)``: ``(B, 4)``."""
    candidates = Q.multiply(rotation[:, None, :], symmetries[None])  # (B, G, 4)
    best = np.argmax(np.abs((candidates * reference[:, None, :]).sum(-1)), axis=1)
    return candidates[np.arange(len(candidates)), best]


def pull_towards(
    state: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    position_gain: float,
    rotation_gain: float,
    symmetry_axis: Sequence[float] | None,
    symmetries: np.ndarray | None = None,
) -> np.ndarray:
    """Palm-frame poses ``(B, 7)`` moved a share of the way towards per-frame estimates.

    ``state`` ``(B, 7)`` palm-frame poses; ``position`` ``(B, 3)`` m; ``rotation`` ``(B, 3)``
    the body's symmetry axis in the palm frame (with ``symmetry_axis``) or ``(B, 4)`` a
    quaternion. Gains in [0, 1] (scalars, or ``(B, 1)`` per row): 0 keeps ``state``, 1 takes
    the estimate (with a symmetry axis the spin about it stays ``state``'s). ``symmetries``
    ``(G, 4)``: the shape's self-rotations (body frame); the quaternion is first replaced by its
    equivalent nearest to ``state``'s.
    """
    x = (1.0 - position_gain) * state[:, 4:] + position_gain * position
    q = state[:, :4]
    if symmetry_axis is not None:
        a = Q.rotate(q, np.asarray(symmetry_axis, dtype=float))
        b = rotation * np.sign((rotation * a).sum(-1, keepdims=True) + 1e-300)  # head/tail
        c = np.cross(a, b)
        s = np.linalg.norm(c, axis=-1, keepdims=True)
        angle = np.arctan2(s, (a * b).sum(-1, keepdims=True))
        turn = np.where(s > 1e-12, c / np.maximum(s, 1e-300), 0.0) * angle * rotation_gain
        q = Q.multiply(Q.from_rotvec(turn), q)
    else:
        if symmetries is not None:
            rotation = nearest_equivalent(q, rotation, symmetries)
        d = Q.canonical(Q.multiply(rotation, Q.conjugate(q)))  # world-side turn q -> rotation
        q = Q.multiply(Q.from_rotvec(Q.to_rotvec(d) * rotation_gain), q)
    return np.concatenate([Q.normalize(q), x], axis=-1)


class FrameRegressor(InHandEstimator):
    """The object's palm-frame pose from the current hand reading alone (see the module).

    Args:
        symmetry_axis: the object's symmetry axis in its body frame (``(0, 0, 1)`` for the egg
            and pen of :data:`kopt_gym.envs.shadow_hand.env.HAND_OBJECTS`), or None (block).
        symmetry_group: with ``symmetry_axis=None``, the shape's finite group of
            self-rotations in scipy's naming (``"O"`` for the block, see
            :func:`symmetry_rotations`), or None (every rotation told apart).
        hidden: hidden layer widths (tanh). 256 x 256 by a scratch A/B on a 400k-pair egg
            file (20k iterations, 300 held-out episodes, t = 100): the regressor alone 10.12
            mm / 24.53 deg against 11.70 / 27.13 with 512 x 512 (rotation p 0.004, position
            p 0.27), a third of the fitting time and a quarter of the weights per estimate.
        iterations: Adam steps of ``batch_size`` rows; lr ``lr`` with a cosine decay.
        seed: initial weights and batch order.
        threads: torch CPU threads while fitting (None: torch's default).
        progress: show a tqdm bar while fitting.
        kinematics: the palm's kinematic chain (default the Shadow hand's).
        uncertainty: also predict each reading's precision (see the module); read it with
            :meth:`palm_estimate` ``(..., precision=True)``.
        touch: also read the 97 touch sensors (``HandReading.touch``: pairs collected with
            ``scripts/collect_hand.py --touch``, an env made with ``touch_sensors=True``) as
            contact flags (force > 0). A scratch A/B (192k egg frames, seed 21, 20 % of the
            episodes held out, 8k iterations; median per-frame axis error / position error):
            without touch 19.4 deg / 8.5 mm, flags 15.8 / 5.6, ``log(1 + force)`` 16.5 / 6.0,
            both 15.9 / 5.8: where the fingers touch matters, not how hard.
    """

    name = "frame_regressor"
    kind = "frame_regressor"
    requires = ("velocities", "targets")

    def __init__(
        self,
        symmetry_axis: Sequence[float] | None = (0.0, 0.0, 1.0),
        symmetry_group: str | None = None,
        hidden: Sequence[int] = (256, 256),
        iterations: int = 20_000,
        batch_size: int = 1024,
        lr: float = 1e-3,
        seed: int = 0,
        threads: int | None = None,
        progress: bool = False,
        kinematics: PalmKinematics | None = None,
        uncertainty: bool = False,
        touch: bool = False,
    ) -> None:
        if symmetry_axis is not None:
            axis = np.asarray(symmetry_axis, dtype=float)
            if axis.shape != (3,) or not np.isfinite(axis).all() or not np.linalg.norm(axis) > 0:
                raise InvalidArgumentError(
                    f"symmetry_axis must be a non-zero 3-vector or None, got {symmetry_axis!r}"
                )
            symmetry_axis = tuple(float(v) for v in axis / np.linalg.norm(axis))
        if symmetry_group is not None and symmetry_axis is not None:
            raise InvalidArgumentError(
                f"symmetry_group={symmetry_group!r} with symmetry_axis={symmetry_axis}: an object "
                "has one or the other; pass symmetry_axis=None with a group"
            )
        self.symmetries = None if symmetry_group is None else symmetry_rotations(symmetry_group)
        self.symmetry_group = symmetry_group
        hidden = tuple(int(h) for h in hidden)
        if not hidden or min(hidden) < 1:
            raise InvalidArgumentError(f"hidden={hidden}; pass one or more positive widths")
        for name, value in (("iterations", iterations), ("batch_size", batch_size)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise InvalidArgumentError(f"{name}={value!r}; pass a positive integer")
        if not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
            raise InvalidArgumentError(f"lr={lr!r}; pass a positive number")
        self.symmetry_axis = symmetry_axis
        self.uncertainty = bool(uncertainty)
        self.touch = bool(touch)
        self.requires = ("velocities", "targets", "touch") if self.touch else self.requires
        self.hidden = hidden
        self.iterations, self.batch_size, self.lr = int(iterations), int(batch_size), float(lr)
        self.seed, self.threads, self.progress = int(seed), threads, progress
        self.kinematics = kinematics if kinematics is not None else shadow_palm()
        self._group_matrices = None  # torch (G, 3, 3) while fitting
        self._weights: list[np.ndarray] | None = None  # float64 (the files' copy)
        self._layers: list[tuple[np.ndarray, np.ndarray]] = []  # float32 (W^T, b) for inference
        self._norm: dict[str, np.ndarray] = {}
        self.history: list[float] = []

    @property
    def rotation_dim(self) -> int:
        return 3 if self.symmetry_axis is not None else 6

    @property
    def is_fitted(self) -> bool:
        return self._weights is not None

    # -- data ---------------------------------------------------------------------------------

    def _inputs(self, reading: HandReading) -> np.ndarray:
        """The network's raw inputs ``(..., 68)`` (joints, velocities, targets), ``(..., 165)``
        with the touch sensors' contact flags (1 where a zone feels a force, else 0)."""
        parts = [reading.joints, reading.velocities, reading.targets]
        if self.touch:
            parts.append(contact_flags(reading.touch))
        return np.concatenate(parts, axis=-1)

    def _read(self, data: Any, rows: np.ndarray | None) -> dict[str, np.ndarray]:
        if isinstance(data, (str, os.PathLike)):
            with PairDataset.open(data) as ds:
                return self._read(ds, rows)
        if isinstance(data, PairDataset):
            if not data.has_extras:
                raise DatasetError(
                    f"{data.path} has no joint velocities / actuator targets, which the frame "
                    "regressor reads; collect it again with scripts/collect_hand.py"
                )
            if self.touch and not data.has_touch:
                raise DatasetError(
                    f"{data.path} has no touch sensors, which FrameRegressor(touch=True) reads; "
                    "collect pairs with scripts/collect_hand.py --touch (or pass touch=False)"
                )
            rows = np.arange(len(data)) if rows is None else np.sort(np.asarray(rows))
            return data.read(rows, fields=self._fields)
        if isinstance(data, Mapping):
            missing = [k for k in self._fields if k not in data]
            if missing:
                raise InvalidArgumentError(
                    f"pair arrays lack {missing}; pass a PairDataset or a dict with {self._fields}"
                )
            n = len(data["joints"])
            rows = np.arange(n) if rows is None else np.asarray(rows)
            return {k: np.asarray(data[k])[rows] for k in self._fields}
        raise InvalidArgumentError(
            f"data is a {type(data).__name__}; pass a PairDataset, its path or a dict of arrays"
        )

    @property
    def _fields(self) -> tuple[str, ...]:
        return (*_FIELDS, "touch") if self.touch else _FIELDS

    def _labels(self, joints: np.ndarray, objects: np.ndarray) -> np.ndarray:
        """Targets ``(N, 3 + rotation_dim)`` (float32): palm-frame position (m) and axis / 6-D
        rotation, computed in blocks of ``_LABEL_BLOCK`` rows (the kinematics' temporaries)."""
        out = np.empty((len(joints), 3 + self.rotation_dim), dtype=np.float32)
        for i in range(0, len(joints), _LABEL_BLOCK):
            block = slice(i, i + _LABEL_BLOCK)
            palm = self.kinematics.poses(np.asarray(joints[block], dtype=np.float64))
            rel = Q.relative(palm, np.asarray(objects[block], dtype=np.float64))
            if self.symmetry_axis is not None:
                rot = Q.rotate(rel[:, :4], np.asarray(self.symmetry_axis))
            else:
                rot = Q.to_sixd(rel[:, :4])
            out[block] = np.concatenate([rel[:, 4:], rot], axis=-1)
        return out

    # -- fitting ------------------------------------------------------------------------------

    def fit(self, data: Any, rows: np.ndarray | None = None) -> FrameRegressor:
        """Fit on hand pairs (their ``joints``, ``velocities``, ``targets`` and ``object``: the
        reading and the pose at the same step); ``rows`` of them (all if None)."""
        import torch

        pairs = self._read(data, rows)
        reading = HandReading(pairs["joints"], pairs["velocities"], pairs["targets"],
                              pairs.get("touch"))  # fmt: skip
        reading.check(self.requires, (len(pairs["joints"]),))
        x = self._inputs(reading).astype(np.float32)
        y = self._labels(pairs["joints"], pairs["object"])
        finite = np.isfinite(x).all(1) & np.isfinite(y).all(1)
        x, y = x[finite], y[finite]
        if len(x) < 2:
            raise InvalidArgumentError(f"{len(x)} finite pairs to fit on; pass more rows")
        x_mean, x_std = x.mean(0), x.std(0) + 1e-6
        pos_std = y[:, :3].std(0) + 1e-6
        self._norm = {"x_mean": x_mean, "x_std": x_std, "pos_std": pos_std}
        threads = torch.get_num_threads()
        if self.threads is not None:
            torch.set_num_threads(int(self.threads))
        try:
            self._train(torch, (x - x_mean) / x_std, y, pos_std)
        finally:
            torch.set_num_threads(threads)
        return self

    def _train(self, torch, x: np.ndarray, y: np.ndarray, pos_std: np.ndarray) -> None:
        torch.manual_seed(self.seed)
        widths = (x.shape[1], *self.hidden, 3 + self.rotation_dim + 2 * self.uncertainty)
        layers: list[Any] = []
        for i in range(len(widths) - 1):
            layers.append(torch.nn.Linear(widths[i], widths[i + 1]))
            if i < len(widths) - 2:
                layers.append(torch.nn.Tanh())
        net = torch.nn.Sequential(*layers)
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, self.iterations)
        xt, yt = torch.from_numpy(x), torch.from_numpy(y)
        scale = torch.from_numpy(pos_std)
        rng = np.random.default_rng(self.seed)
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.iterations, unit="it", desc="frame regressor", dynamic_ncols=True)
        self.history = []
        # the NLL's log-precision weights: half the error's dimensions (3-D position; a 2-D
        # tangent for an axis, 3-D for a full rotation)
        dims = torch.tensor([1.5, 1.0 if self.symmetry_axis is not None else 1.5])
        rd = self.rotation_dim
        for it in range(self.iterations):
            batch = torch.from_numpy(rng.integers(0, len(xt), self.batch_size))
            out, target = net(xt[batch]), yt[batch]
            loss = torch.nn.functional.smooth_l1_loss(out[:, :3], target[:, :3] / scale)
            rotation = self._rotation_loss(torch, out[:, 3 : 3 + rd], target[:, 3:])
            loss = loss + rotation.mean()
            if self.uncertainty:  # Gaussian NLL of the detached errors: trains the precisions
                log_precision = out[:, 3 + rd :].clamp(-15.0, 15.0)
                errors = torch.stack([0.5 * ((out[:, :3] - target[:, :3] / scale) ** 2).sum(-1),
                                      rotation], -1).detach()  # fmt: skip
                loss = loss + (log_precision.exp() * errors - dims * log_precision).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            if it % 100 == 0 or it == self.iterations - 1:
                self.history.append(float(loss.detach()))
            if bar is not None:
                bar.update()
        if bar is not None:
            bar.close()
        self._set_weights([p.detach().numpy().astype(np.float64) for p in net.parameters()])
        if self.uncertainty:  # the median precision of the fit rows: weights are relative to it
            sample = x[rng.choice(len(x), min(len(x), 50_000), replace=False)]
            log_precision = np.clip(self._forward(sample)[:, -2:], -15.0, 15.0)
            self._norm["precision_median"] = np.median(np.exp(log_precision), 0)

    def _rotation_loss(self, torch, out, target):
        """Per-row rotation loss ``(B,)``."""
        if self.symmetry_axis is not None:  # 1 - |cos| of the axes, blind to head and tail
            a = torch.nn.functional.normalize(out, dim=-1)
            return 1.0 - (a * target).sum(-1).abs()
        r_hat, r = _sixd_to_matrix(out), _sixd_to_matrix(target)
        if self.symmetries is None:
            return ((r_hat - r) ** 2).sum((-2, -1)) / 8.0  # chordal: 1 at 90 deg
        if self._group_matrices is None or self._group_matrices.dtype != r.dtype:
            self._group_matrices = torch.as_tensor(Q.to_matrix(self.symmetries), dtype=r.dtype)
        equivalents = r[:, None] @ self._group_matrices[None]  # (B, G, 3, 3): R g
        chordal = ((r_hat[:, None] - equivalents) ** 2).sum((-2, -1))
        return chordal.min(1).values / 8.0

    # -- inference ----------------------------------------------------------------------------

    def _set_weights(self, weights: list[np.ndarray]) -> None:
        """Keep the fitted weights (float64, for files) and their float32 layers (the network
        was trained in float32, so inference in it loses nothing and costs half)."""
        self._weights = [np.array(w, dtype=np.float64) for w in weights]
        pairs = zip(self._weights[::2], self._weights[1::2], strict=True)
        self._layers = [
            (np.ascontiguousarray(w.T, dtype=np.float32), b.astype(np.float32)) for w, b in pairs
        ]

    def _forward(self, h: np.ndarray) -> np.ndarray:
        """The network's raw outputs ``(B, K)`` for standardised inputs ``(B, D)`` (D = 68, or
        165 with touch)."""
        h = h.astype(np.float32)
        last = len(self._layers) - 1
        for i, (w, b) in enumerate(self._layers):
            h = h @ w + b
            if i < last:
                np.tanh(h, out=h)
        return h.astype(np.float64)

    def palm_estimate(self, reading: Any, precision: bool = False) -> tuple[np.ndarray, ...]:
        """Per-frame estimates for readings ``(B, ...)``: palm-frame position ``(B, 3)`` (m) and
        the symmetry axis ``(B, 3)`` (unit) or the orientation quaternion ``(B, 4)`` (with a
        symmetry group: one of the equivalent rotations). With ``precision`` (a regressor
        fitted with ``uncertainty``) also ``(B, 2)``: the predicted precision of the position
        and of the rotation, relative to their medians over the fit rows (2: twice as sure)."""
        self._require_fitted()
        reading = HandReading.coerce(reading)
        if reading.joints.ndim != 2:
            raise InvalidArgumentError(
                f"readings must be batched (B, 24); got joints of shape {reading.joints.shape}"
            )
        if precision and not self.uncertainty:
            raise InvalidArgumentError(
                "this regressor predicts no precision; fit one with FrameRegressor(..., "
                "uncertainty=True)"
            )
        reading.check(self.requires)
        out = self._forward((self._inputs(reading) - self._norm["x_mean"]) / self._norm["x_std"])
        rd = self.rotation_dim
        position = out[:, :3] * self._norm["pos_std"]
        rot = out[:, 3 : 3 + rd]
        if self.symmetry_axis is not None:
            rot = rot / (np.linalg.norm(rot, axis=-1, keepdims=True) + 1e-300)
        else:
            rot = Q.from_matrix(_sixd_to_matrix(rot))
        if not precision:
            return position, rot
        relative = np.exp(np.clip(out[:, 3 + rd :], -15.0, 15.0)) / self._norm["precision_median"]
        return position, rot, relative

    def _estimate_one(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`palm_estimate` of one reading's inputs ``x`` ``(D,)`` (:meth:`_inputs`;
        finite), for a controller's batch-1 loop: the position ``(3,)``, the axis
        ``(3,)`` or quaternion ``(4,)`` and the relative precisions ``(2,)`` (ones without
        ``uncertainty``)."""
        nm = self._norm
        out = self._forward(((x - nm["x_mean"]) / nm["x_std"])[None])[0]
        rd = self.rotation_dim
        position, rot = out[:3] * nm["pos_std"], out[3 : 3 + rd]
        if self.symmetry_axis is not None:
            rot = rot / (math.sqrt(rot @ rot) + 1e-300)
        else:  # Gram-Schmidt as _sixd_to_matrix, on MuJoCo's 3-vector functions
            m = np.empty((3, 3))
            a, b = rot[:3] / (math.sqrt(rot[:3] @ rot[:3]) + 1e-12), rot[3:6]
            b = b - (a @ b) * a
            b = b / (math.sqrt(b @ b) + 1e-12)
            c = np.empty(3)
            mujoco.mju_cross(c, a, b)
            m[:, 0], m[:, 1], m[:, 2] = a, b, c
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, m.ravel())
            rot = quat if quat[0] >= 0 else -quat
        if not self.uncertainty:
            return position, rot, np.ones(2)
        log_p = [min(15.0, max(-15.0, v)) for v in out[3 + rd :]]
        return position, rot, np.exp(log_p) / nm["precision_median"]

    def predict_batch(self, previous, current, object_prev: np.ndarray) -> np.ndarray:
        """The per-frame pose at ``current`` ``(B, 7)``; ``object_prev`` gives only the spin
        about a symmetry axis, or which of a symmetry group's equivalent rotations (the nearest),
        and NaN rows stay NaN."""
        current = HandReading.coerce(current)
        op = np.asarray(object_prev, dtype=np.float64)
        if op.ndim != 2 or op.shape[1] != 7:
            raise InvalidArgumentError(f"object_prev must have shape (B, 7), got {op.shape}")
        current.check(self.requires, (len(op),))
        position, rotation = self.palm_estimate(current)
        palm = self.kinematics.poses(current.joints)
        state = Q.relative(palm, op)
        with np.errstate(invalid="ignore"):
            return Q.compose(palm, pull_towards(state, position, rotation, 1.0, 1.0,
                                                self.symmetry_axis, self.symmetries))  # fmt: skip

    # -- files --------------------------------------------------------------------------------

    def config(self) -> dict[str, Any]:
        return {
            "symmetry_axis": None if self.symmetry_axis is None else list(self.symmetry_axis),
            "symmetry_group": self.symmetry_group, "uncertainty": self.uncertainty,
            "touch": self.touch, "hidden": list(self.hidden), "iterations": self.iterations,
            "batch_size": self.batch_size, "lr": self.lr, "seed": self.seed,
        }  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        """The fitted state as named arrays (weights, normalisation, palm kinematics)."""
        self._require_fitted()
        out = {f"w{i}": w for i, w in enumerate(self._weights)}
        out.update({f"norm_{k}": v for k, v in self._norm.items()})
        out.update({f"kin_{k}": v for k, v in self.kinematics.state().items()})
        return out

    @classmethod
    def from_arrays(cls, config: Mapping[str, Any], arrays: Mapping[str, np.ndarray]):
        kin = PalmKinematics.from_state(
            {k[4:]: v for k, v in arrays.items() if k.startswith("kin_")}
        )
        out = cls(**config, kinematics=kin)
        n = sum(1 for k in arrays if k[0] == "w" and k[1:].isdigit())
        out._set_weights([np.asarray(arrays[f"w{i}"]) for i in range(n)])
        out._norm = {k[5:]: np.asarray(v) for k, v in arrays.items() if k.startswith("norm_")}
        return out

    def save(self, path: str | os.PathLike) -> Path:
        return save_checkpoint(path, self.kind, _VERSION, self.config(), self.arrays())

    @classmethod
    def load(cls, path: str | os.PathLike) -> FrameRegressor:
        config, arrays = load_checkpoint(path, cls.kind, _VERSION)
        return cls.from_arrays(config, arrays)
