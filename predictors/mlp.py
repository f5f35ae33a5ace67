"""MLP that tracks an object in the hand from proprioception alone (report, sections 3-6).

The network learns eq. (1), ``Δp_obj^{t-1:t} = f(Δp_man^{t-1:t}, p_man^{t-1}, p_obj^{t-1})``:
inputs are the joint-angle change (24, rad), the previous joint angles (24, rad), the previous
object pose and optional extras; two hidden layers of 500 tanh units; linear outputs, the pose
change (section 5.1). How the pose enters and leaves is an
:class:`predictors.hand_encoding.Encoding`: the report's world 7-vector with the additive
update eq. (3) (``inputs="world", update="add"``, the defaults), or the palm frame with a
continuous 6-D rotation and a rotation-vector update (``inputs="palm", update="rotvec"``),
optionally with joint velocities and actuator targets. Inputs and targets are standardised
with training statistics stored with the model.

Training (Adam, lr 1e-3, ``batch_size`` sequences per iteration):

* ``unroll=1``, ``noise=(0, 0)``: the report's one-step training on true previous poses
  (teacher forcing). At test time the network is fed its own estimates, which drift off the
  training distribution (exposure bias).
* ``noise=(metres, radians)``: noise injection. The previous pose of every training row is
  perturbed by a random isotropic pose error whose RMS size is ``s`` times the given values,
  with ``s ~ U(0, 1)`` per row (small and large drifts alike), and the target is recomputed
  from the perturbed pose, so the network learns to move a drifted estimate back towards the
  truth (as in Sanchez-Gonzalez et al. 2020).
* ``unroll=k``: multi-step training. Each sequence of k consecutive steps starts from the true
  (optionally noisy) pose and feeds the network its own estimates, differentiably through the
  pose update; the loss is the mean over all k steps (backpropagation through time).
  ``unroll_from`` trains one step at a time before that iteration (a cheaper warm-up).

Loss (``loss=``): ``"smooth_l1"`` is the report's (section 5.2) on every standardised output;
``"geodesic"`` is smooth-L1 on the standardised position change plus smooth-L1 of the geodesic
angle between the estimated and the true orientation, in units of the training data's RMS
rotation per step. With ``symmetry_axis`` (an object symmetric about a body axis: the
egg, the pen) the rotation term is the angle between the estimated and the true axis, the
symmetry-aware error the benchmark scores (a spin about the axis, which the hand can hardly
feel, no longer dilutes the gradient of the tilt it can), plus ``spin_weight`` times the full
geodesic angle, which keeps the spin anchored (the palm-frame input carries it). Measured
(Dec 24, scratch, ``mlp_palm_unroll_vt`` options, 20k iterations, 200 held-out episodes, t =
100, axis angle): **worse on the egg** (32.34 against 20.45 deg with the full angle, paired p
1.1e-08; 400k pairs, seed 12) and no different on the pen (19.17 against 21.57 deg, p 0.73; 300k
pairs, seed 7). A guess, not checked: with a tenth of the weight on it the spin drifts, and
the drifted palm-frame input costs the tilt more than the loss gains. The benchmark keeps the
full angle.
``sigma`` sets the smooth-L1 transition: a number is the report's sigma (quadratic below
``|r| = 1 / sigma^2`` standard deviations; the report's 0.3 puts that at 11 standard deviations,
where almost no residual reaches, so it is effectively L2);
``"auto"`` sets the transition per output to Huber's 95 %-efficiency constant 1.345 times the
residuals' robust scale (1.4826 x the median absolute residual, re-estimated every iteration and
smoothed with an EMA of 0.99): the loss turns linear exactly where residuals become outliers,
as the model improves.

Batches follow :func:`kopt_gym.envs.shadow_hand.pairs.sequence_batches` with one generator per
epoch seeded by ``(seed, epoch)`` and noise seeded by ``(seed, iteration)``, so the batch of
iteration ``i`` depends only on ``seed`` and ``i``: training is deterministic on CPU and a resumed
run is bit-identical to an uninterrupted one.

Inference runs on numpy (no torch, no scipy ``Rotation`` in the loop): batched for many hands,
and for one hand a path on MuJoCo's own pose functions (``mju_mulPose`` etc.), which costs a
few microseconds where numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch
from torch import nn

from kopt_gym import quaternion as Q
from kopt_gym.envs.shadow_hand.kinematics import PalmKinematics, shadow_palm
from kopt_gym.envs.shadow_hand.pairs import (
    BASE_FIELDS,
    N_JOINTS,
    N_TOUCH,
    PairDataset,
    sequence_batches,
    sequence_starts,
)
from kopt_gym.errors import CheckpointError, InvalidArgumentError
from kopt_gym.io import atomic_path
from predictors.checkpoint import check_header
from predictors.hand_encoding import Encoding, contact_flags
from predictors.pose_estimator import HandReading, InHandEstimator

__all__ = [
    "INPUT_DIM",
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "LOSSES",
    "rotation_residuals",
    "MLPPredictor",
    "smooth_l1",
    "huber_beta",
    "features",
    "targets",
    "apply_update",
]

INPUT_DIM = 2 * N_JOINTS + 7  # 55: the report's input
CHECKPOINT_FORMAT = "kopt_gym.torch_checkpoint"
CHECKPOINT_KIND = "mlp"
CHECKPOINT_VERSION = 2
LOSSES = ("smooth_l1", "geodesic")
HUBER_K = 1.345  # Huber's tuning constant: 95 % efficiency at the normal
MAD_TO_SIGMA = 1.4826  # median |r| of a zero-mean normal times this is its sigma
BETA_DECAY = 0.99
_DEFAULT_BLOCK_ROWS = 65536  # shuffle block of in-memory arrays (PairWriter's default chunk)
_EVAL_CHUNK = 8192
_STATS_ROWS = 1_000_000  # rows the normalisation is estimated from (the first ones)
_SIXD = np.array([0, 3, 6, 1, 4, 7])  # row-major 3x3 -> the first two columns


def smooth_l1(x: torch.Tensor, sigma: float = 0.3, beta=None) -> torch.Tensor:
    """Generic smooth L1 loss (Girshick's form cited as [8] in section 5.2), mean over elements.

    ``0.5 (sigma x)^2`` where ``|x| < 1 / sigma^2``, else ``|x| - 0.5 / sigma^2``. Both branches
    equal ``0.5 / sigma^2`` and have slope 1 at the threshold, so the loss is C^1; sigma = 1 is
    eq. (2). ``beta`` (a number or a tensor broadcast against ``x``, e.g. one per column) gives
    the threshold ``1 / sigma^2`` directly instead.
    """
    if beta is None:
        if not sigma > 0:
            raise InvalidArgumentError(f"sigma={sigma}; pass a positive number")
        beta = 1.0 / (sigma * sigma)
    ax = x.abs()
    return torch.where(ax < beta, 0.5 * x * x / beta, ax - 0.5 * beta).mean()


def huber_beta(residuals: torch.Tensor) -> torch.Tensor:
    """Per-column smooth-L1 threshold ``1.345 * 1.4826 * median |r|`` of ``(N, C)`` residuals."""
    return HUBER_K * MAD_TO_SIGMA * residuals.detach().abs().median(dim=0).values


def rotation_residuals(estimate, truth, symmetry_axis=None):
    """The geodesic loss's rotation residuals (rad) of ``(B, 4)`` quaternion tensors: ``(B, 1)`` the
    full angle, or with ``symmetry_axis`` ``(3,)`` (body frame, symmetric end to end) ``(B, 2)``
    the axis's angle, then the full angle."""
    full = Q.angle_between(estimate, truth)
    if symmetry_axis is None:
        return full[:, None]
    tilt = Q.axis_angle_between(estimate, truth, symmetry_axis)
    return torch.stack([tilt, full], dim=1)


# -- the report's 55-D encoding as plain functions (eq. (1) inputs, eq. (3) update) -----------

_REPORT = {u: Encoding("world", u) for u in ("add", "se3")}


def _report(update: str) -> Encoding:
    if update not in _REPORT:
        raise InvalidArgumentError(f"update={update!r}; use 'add' or 'se3'")
    return _REPORT[update]


def features(joints_prev: np.ndarray, joints: np.ndarray, object_prev: np.ndarray) -> np.ndarray:
    """Eq. (1) inputs ``(B, 55)``: joint change, previous joints (rad), canonical previous pose."""
    pairs = {"joints_prev": np.asarray(joints_prev, float), "joints": np.asarray(joints, float)}
    return _REPORT["add"].features(pairs, np.asarray(object_prev, float))


def targets(object_prev: np.ndarray, obj: np.ndarray, update: str) -> np.ndarray:
    """Training targets ``(B, 7)`` of the world encodings (``"add"``, ``"se3"``)."""
    prev, obj = np.asarray(object_prev, float), np.asarray(obj, float)
    return _report(update).targets(prev, obj)


def apply_update(object_prev: np.ndarray, delta: np.ndarray, update: str) -> np.ndarray:
    """Next object poses ``(B, 7)`` from previous poses and predicted changes (world updates)."""
    prev, delta = np.asarray(object_prev, float), np.asarray(delta, float)
    return _report(update).apply(prev, delta)


# -- data --------------------------------------------------------------------------------------


def _network(inputs: int, hidden: tuple[int, ...], outputs: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = inputs
    for h in hidden:
        layers += [nn.Linear(width, h), nn.Tanh()]
        width = h
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


def _resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise InvalidArgumentError(f"device={device!r}; use 'auto', 'cpu' or 'cuda'") from e


_Data = PairDataset | Mapping[str, np.ndarray]


class _Source:
    """Training rows, either in memory or read from a PairDataset window by window."""

    def __init__(
        self,
        data: _Data,
        rows: np.ndarray | None,
        in_memory_rows: int,
        fields: tuple[str, ...],
        encoding: Encoding | None = None,
        kinematics: PalmKinematics | None = None,
    ) -> None:
        self.fields, self.encoding, self.kinematics = fields, encoding, kinematics
        if isinstance(data, PairDataset):
            missing = [k for k in fields if k not in data.fields]
            n_all, self.block_rows = len(data), data.block_rows
        else:
            missing = [k for k in (*fields, "episode", "step") if k not in data]
            n_all = len(data["joints"]) if "joints" in data else 0
            self.block_rows = _DEFAULT_BLOCK_ROWS
        if missing == ["touch"]:
            raise InvalidArgumentError(
                "data lacks touch, which extras=('touch', ...) reads; collect pairs with "
                "scripts/collect_hand.py --touch (or drop 'touch' from extras)"
            )
        if missing:
            raise InvalidArgumentError(
                f"data lacks {missing}; pass a PairDataset (format 2 has joint velocities and "
                f"actuator targets) or a dict with {list(fields) + ['episode', 'step']}"
            )
        rows = np.arange(n_all) if rows is None else np.asarray(rows, dtype=np.int64)
        self.rows = np.unique(rows)
        if len(self.rows) == 0:
            raise InvalidArgumentError("no training rows: pass a non-empty dataset or rows")
        if self.rows[0] < 0 or self.rows[-1] >= n_all:
            raise InvalidArgumentError(f"rows out of range for data of {n_all} rows")
        self.dataset: PairDataset | None = None
        if isinstance(data, PairDataset):
            self.episode, self.step = data.episode_ids, data.steps
            if len(self.rows) > in_memory_rows:
                self.dataset = data
                return
            arrays = data.read(self.rows, fields=fields)
        else:
            arrays = {}
            for k in fields:
                arr = np.asarray(data[k])
                if arr.ndim < 1 or len(arr) != n_all:
                    raise InvalidArgumentError(f"data[{k!r}] has {len(arr)} rows, not {n_all}")
                if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                    raise InvalidArgumentError(f"data[{k!r}] contains NaN or inf")
                arrays[k] = arr[self.rows]
            self.episode, self.step = np.asarray(data["episode"]), np.asarray(data["step"])
        self.arrays = arrays

    def __len__(self) -> int:
        return len(self.rows)

    def _read(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Rows with the object poses in the encoding's frame added (``state_prev``,
        ``state``), computed here in float64 once per window rather than per batch."""
        if self.dataset is not None:
            out = self.dataset.read(rows, fields=self.fields)
        else:
            pos = np.searchsorted(self.rows, rows)  # global row id -> position in self.arrays
            out = {k: v[pos] for k, v in self.arrays.items()}
        if self.encoding is not None:
            enc, kin = self.encoding, self.kinematics
            for side, j in (("state_prev", "joints_prev"), ("state", "joints")):
                pose = out["object" + side[5:]].astype(np.float64)
                palm = kin.poses(out[j].astype(np.float64)) if enc.inputs == "palm" else None
                out[side] = enc.state(pose, palm)
        return out

    def sample(self, limit: int) -> dict[str, np.ndarray]:
        """The first ``limit`` rows (for statistics; episodes are independent draws, and the
        first rows of a file are a few storage blocks where spread rows would touch all)."""
        return self._read(self.rows[:limit])

    def starts(self, length: int) -> np.ndarray:
        return sequence_starts(self.episode, self.step, self.rows, length)

    def sequences(
        self, starts: np.ndarray, length: int, batch_size: int, rng, window_blocks: int, start: int
    ) -> Iterator[dict[str, np.ndarray]]:
        yield from sequence_batches(self._read, starts, length, batch_size, self.block_rows,
                                    window_blocks, rng, start)  # fmt: skip


class MLPPredictor(InHandEstimator):
    """In-hand object tracker: a tanh MLP on an :class:`Encoding` (report, section 5.1).

    Args:
        inputs, update, extras: the :class:`predictors.hand_encoding.Encoding`; the defaults
            are the report's 55-500-500-7 network with the additive update.
        loss: ``"smooth_l1"`` (report) or ``"geodesic"`` (see the module docstring).
        sigma: smooth-L1 parameter (report: 0.3) or ``"auto"`` (Huber scale, per output).
        noise: ``(position m, rotation rad)``: the largest RMS size of the error injected into
            the previous pose during training; ``(0, 0)`` for none.
        symmetry_axis: with ``loss="geodesic"``, the object's symmetry axis ``(3,)`` in its
            body frame (symmetric end to end): the rotation loss on that axis's angle (see the
            module docstring); None scores the full rotation.
        spin_weight: the weight of the full geodesic angle beside the axis angle.
        unroll: steps per training sequence (1: one-step, the report's).
        unroll_from: train one step at a time (``batch_size * unroll`` rows per iteration, the
            same number of pairs) until this iteration, unrolled afterwards (0: unrolled from
            the start). The one-step warm-up costs a quarter as much per iteration.
        hidden: hidden layer widths.
        lr: Adam learning rate.
        batch_size: sequences per iteration (``batch_size * unroll`` pairs).
        iterations: default number of training iterations of :meth:`fit`.
        seed: seeds the weights, the batch order and the noise.
        device: training device, "auto" (CUDA when present), "cpu" or "cuda"; inference runs
            on the CPU in numpy.
        in_memory_rows: a PairDataset with at most this many training rows is read into memory;
            larger ones are streamed from disk window by window.
        window_blocks: shuffle window, in storage blocks (see :func:`shuffled_order`).
        kinematics: the palm's forward kinematics (default: the Shadow hand of
            ``kopt_gym/ShadowHandTrack-v0``); saved with the model.
    """

    name = "mlp"

    def __init__(
        self,
        inputs: str = "world",
        update: str = "add",
        extras: tuple[str, ...] = (),
        loss: str = "smooth_l1",
        sigma: float | str = 0.3,
        noise: tuple[float, float] = (0.0, 0.0),
        unroll: int = 1,
        unroll_from: int = 0,
        symmetry_axis: tuple[float, float, float] | None = None,
        spin_weight: float = 0.1,
        hidden: tuple[int, ...] = (500, 500),
        lr: float = 1e-3,
        batch_size: int = 128,
        iterations: int = 100_000,
        seed: int = 0,
        device: str = "auto",
        in_memory_rows: int = 2_000_000,
        window_blocks: int = 4,
        kinematics: PalmKinematics | None = None,
    ) -> None:
        self.encoding = Encoding(inputs, update, tuple(extras))
        if loss not in LOSSES:
            raise InvalidArgumentError(f"loss={loss!r}; use one of {LOSSES}")
        if not (sigma == "auto" or (isinstance(sigma, int | float) and sigma > 0)):
            raise InvalidArgumentError(f"sigma={sigma!r}; pass a positive number or 'auto'")
        noise = tuple(float(v) for v in noise)
        if len(noise) != 2 or min(noise) < 0 or not all(math.isfinite(v) for v in noise):
            raise InvalidArgumentError(f"noise={noise}; pass (metres >= 0, radians >= 0)")
        if symmetry_axis is not None:
            axis = np.asarray(symmetry_axis, dtype=float)
            if loss != "geodesic" or axis.shape != (3,) or not np.linalg.norm(axis) > 0:
                raise InvalidArgumentError(
                    f"symmetry_axis={symmetry_axis!r} with loss={loss!r}; pass a non-zero "
                    "3-vector with loss='geodesic'"
                )
            symmetry_axis = [float(v) for v in axis / np.linalg.norm(axis)]
        if not (math.isfinite(float(spin_weight)) and float(spin_weight) >= 0):
            raise InvalidArgumentError(f"spin_weight={spin_weight}; pass a number >= 0")
        hidden = tuple(int(h) for h in hidden)
        if not hidden or min(hidden) < 1:
            raise InvalidArgumentError(f"hidden={hidden}; pass positive layer widths")
        for name, value in (
            ("batch_size", batch_size),
            ("window_blocks", window_blocks),
            ("unroll", unroll),
        ):
            if int(value) < 1:
                raise InvalidArgumentError(f"{name}={value}; pass an int >= 1")
        if int(iterations) < 0 or int(unroll_from) < 0:
            raise InvalidArgumentError(
                f"iterations={iterations}, unroll_from={unroll_from}; pass ints >= 0"
            )
        if not lr > 0:
            raise InvalidArgumentError(f"lr={lr}; pass a positive number")
        self.config: dict[str, Any] = dict(
            **self.encoding.as_dict(),
            loss=loss,
            sigma=sigma if sigma == "auto" else float(sigma),
            noise=list(noise),
            unroll=int(unroll),
            unroll_from=int(unroll_from),
            symmetry_axis=symmetry_axis,
            spin_weight=float(spin_weight),
            hidden=list(hidden),
            lr=float(lr),
            batch_size=int(batch_size),
            iterations=int(iterations),
            seed=int(seed),
            window_blocks=int(window_blocks),
        )
        self.requires = self.encoding.extras
        self.device = _resolve_device(device)
        self.in_memory_rows = int(in_memory_rows)
        self.kinematics = kinematics
        self._net: nn.Sequential | None = None
        self._optimizer: torch.optim.Adam | None = None
        self._norm_np: dict[str, np.ndarray] = {}
        self._norm: dict[str, torch.Tensor] = {}
        self._beta: torch.Tensor | None = None  # smooth-L1 thresholds of "auto"
        self._layers: list[tuple[np.ndarray, np.ndarray]] = []  # numpy copy for inference
        self.iteration = 0
        self.history: list[dict[str, float]] = []
        self.train_seconds = 0.0
        self.n_train_rows = 0
        self._single: dict[str, np.ndarray] | None = None

    @property
    def update(self) -> str:
        return self.encoding.update

    @property
    def is_fitted(self) -> bool:
        return self._net is not None

    @property
    def sigma_effective(self) -> np.ndarray:
        """The smooth-L1 sigma per loss column now (``1 / sqrt(threshold)``)."""
        if self.config["sigma"] != "auto":
            return np.full(self._loss_width, self.config["sigma"])
        if self._beta is None:
            return np.full(self._loss_width, np.nan)
        return 1.0 / np.sqrt(self._beta.cpu().numpy())

    def _phases(self) -> list[tuple[int, int, int]]:
        """``(first iteration, sequence length, sequences per batch)`` of each training phase:
        with ``unroll_from > 0``, one-step training on ``batch_size * unroll`` rows first."""
        cfg = self.config
        k, bs, start = cfg["unroll"], cfg["batch_size"], cfg["unroll_from"]
        if k == 1 or start == 0:
            return [(0, k, bs)]
        return [(0, 1, bs * k), (start, k, bs)]

    @property
    def _loss_width(self) -> int:
        if self.config["loss"] != "geodesic":
            return self.encoding.target_dim
        return 4 if self.config["symmetry_axis"] is None else 5  # position, rotation (, full)

    def to(self, device: str) -> MLPPredictor:
        """Move training to ``device`` ("cpu", "cuda", "auto"); returns ``self``."""
        self.device = _resolve_device(device)
        if self._net is not None:
            self._net.to(self.device)
            self._set_norm(self._norm_np)
            if self._beta is not None:
                self._beta = self._beta.to(self.device)
            if self._optimizer is not None:
                state = self._optimizer.state_dict()
                self._make_optimizer()
                self._optimizer.load_state_dict(state)
        return self

    # -- training ----------------------------------------------------------------------------

    def _build(self) -> None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config["seed"])
            net = _network(self.encoding.feature_dim, tuple(self.config["hidden"]),
                           self.encoding.target_dim)  # fmt: skip
        self._net = net.to(self.device)
        self._make_optimizer()
        self._beta = None

    def _make_optimizer(self) -> None:
        # foreach: one fused kernel per step over all parameters (faster on CPU, deterministic)
        self._optimizer = torch.optim.Adam(
            self._net.parameters(), lr=self.config["lr"], foreach=True
        )

    def _set_norm(self, norm: Mapping[str, np.ndarray]) -> None:
        self._norm_np = {k: np.asarray(v, dtype=np.float64) for k, v in norm.items()}
        self._norm = {
            k: torch.as_tensor(v, dtype=torch.float32, device=self.device)
            for k, v in self._norm_np.items()
        }

    def _refresh_inference(self) -> None:
        """numpy float32 copies of the weights (inference runs without torch)."""
        linears = [m for m in self._net if isinstance(m, nn.Linear)]
        self._layers = [
            (m.weight.detach().cpu().numpy().T.copy(), m.bias.detach().cpu().numpy().copy())
            for m in linears
        ]
        nm = self._norm_np
        self._x_inv = (1.0 / nm["x_std"]).astype(np.float64)

    def _statistics(self, source: _Source) -> dict[str, np.ndarray]:
        enc = self.encoding
        batch = source.sample(_STATS_ROWS)
        x, y, angle = [], [], []
        for a in range(0, len(batch["joints"]), 65536):
            b = {k: v[a : a + 65536].astype(np.float64) for k, v in batch.items()}
            x.append(enc.features(b, b["state_prev"]))
            y.append(enc.targets(b["state_prev"], b["state"]))
            angle.append(Q.angle_between(b["state_prev"][:, :4], b["state"][:, :4]))
        x, y, angle = np.concatenate(x), np.concatenate(y), np.concatenate(angle)
        std_x, std_y = x.std(axis=0), y.std(axis=0)
        return dict(
            x_mean=x.mean(axis=0),
            x_std=np.where(std_x > 1e-8, std_x, 1.0),  # constant columns pass unscaled
            y_mean=y.mean(axis=0),
            y_std=np.where(std_y > 1e-12, std_y, 1.0),
            rot_scale=np.array([max(float(np.sqrt(np.mean(angle**2))), 1e-9)]),
        )

    def _tensors(self, batch: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
        return {
            k: torch.as_tensor(np.asarray(v), dtype=torch.float32, device=self.device)
            for k, v in batch.items()
        }

    def _noisy(self, pose: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        """``pose`` ``(B, 7)`` moved by a random pose error (noise injection)."""
        pos_max, rot_max = self.config["noise"]
        if pos_max == 0 and rot_max == 0:
            return pose
        b = pose.shape[0]
        scale = rng.uniform(0.0, 1.0, (b, 1))
        dp = scale * pos_max * rng.normal(size=(b, 3)) / math.sqrt(3.0)  # RMS |dp| = s pos_max
        dr = scale * rot_max * rng.normal(size=(b, 3)) / math.sqrt(3.0)  # RMS angle = s rot_max
        dp, dr = (torch.as_tensor(a, dtype=pose.dtype, device=pose.device) for a in (dp, dr))
        q = Q.normalize(Q.multiply(Q.from_rotvec(dr), pose[:, :4]))
        return torch.cat([q, pose[:, 4:] + dp], dim=-1)

    def _sequence_loss(
        self, batch: Mapping[str, np.ndarray], rng: np.random.Generator | None, update_beta: bool
    ) -> torch.Tensor:
        """Mean loss over the steps of ``(B, L, ...)`` sequences, fed their own estimates."""
        enc, nm, cfg = self.encoding, self._norm, self.config
        t = self._tensors(batch)
        truth = torch.cat([t["state_prev"][:, :1], t["state"]], dim=1)  # (B, L+1, 7)
        est = truth[:, 0] if rng is None else self._noisy(truth[:, 0], rng)
        residuals = []
        for s in range(t["joints"].shape[1]):
            step = {k: v[:, s] for k, v in t.items()}
            x = (enc.features(step, est) - nm["x_mean"]) / nm["x_std"]
            out = self._net(x)
            if cfg["loss"] == "geodesic":  # position change and the angle to the true pose
                pos = enc.position_slice
                shift = (enc.targets(est, truth[:, s + 1])[:, pos] if enc.update == "se3"
                         else truth[:, s + 1, 4:] - est[:, 4:])  # fmt: skip
                target = (shift - nm["y_mean"][pos]) / nm["y_std"][pos]
                est = enc.apply(est, out * nm["y_std"] + nm["y_mean"])
                angle = rotation_residuals(est[:, :4], truth[:, s + 1, :4],
                                           cfg["symmetry_axis"]) / nm["rot_scale"]  # fmt: skip
                r = torch.cat([out[:, pos] - target, angle], dim=1)
            else:
                target = (enc.targets(est, truth[:, s + 1]) - nm["y_mean"]) / nm["y_std"]
                est = enc.apply(est, out * nm["y_std"] + nm["y_mean"])
                r = out - target
            residuals.append(r)
        r = torch.cat(residuals, dim=0)  # (B L, C)
        if cfg["sigma"] != "auto":
            return self._weighted(r, None)
        if update_beta:
            beta = huber_beta(r).clamp_min(1e-6)
            self._beta = beta if self._beta is None else (
                BETA_DECAY * self._beta + (1 - BETA_DECAY) * beta
            )  # fmt: skip
        return self._weighted(r, self._beta)

    def _weighted(self, r: torch.Tensor, beta: torch.Tensor | None) -> torch.Tensor:
        sigma = self.config["sigma"]
        if self.config["loss"] == "geodesic":  # position and rotation weigh the same
            b = [None] * 5 if beta is None else [beta[:3], *beta[3:]]
            loss = 0.5 * (smooth_l1(r[:, :3], sigma, b[0]) + smooth_l1(r[:, 3:4], sigma, b[1]))
            if r.shape[1] == 5:  # the full angle beside the symmetry axis's
                loss = loss + 0.5 * self.config["spin_weight"] * smooth_l1(r[:, 4:], sigma, b[2])
            return loss
        return smooth_l1(r, sigma, beta)

    def _validate(self, val: list[dict[str, np.ndarray]]) -> dict[str, float]:
        """One-step (teacher-forced) loss, position (mm) and rotation (deg) error on held-out
        pairs; the loss uses the current thresholds and updates nothing."""
        if not val:
            return {"val_loss": float("nan"), "val_pos_mm": float("nan"),
                    "val_rot_deg": float("nan")}  # fmt: skip
        total = pos = rot = 0.0
        n = 0
        with torch.no_grad():
            for chunk in val:
                m = len(chunk["joints"])
                total += float(self._sequence_loss(chunk, None, False)) * m
                pred = self.predict_batch(
                    HandReading.from_pairs({k: v[:, 0] for k, v in chunk.items()}, "prev"),
                    HandReading.from_pairs({k: v[:, 0] for k, v in chunk.items()}, "next"),
                    chunk["object_prev"][:, 0],
                )
                truth = chunk["object"][:, 0]
                pos += 1000 * float(np.linalg.norm(pred[:, 4:] - truth[:, 4:], axis=1).sum())
                rot += float(np.degrees(Q.angle_between(pred[:, :4], truth[:, :4])).sum())
                n += m
        return {"val_loss": total / n, "val_pos_mm": pos / n, "val_rot_deg": rot / n}

    def fit(
        self,
        data: _Data,
        rows: np.ndarray | None = None,
        *,
        val_data: _Data | None = None,
        val_rows: np.ndarray | None = None,
        iterations: int | None = None,
        eval_every: int = 1000,
        max_val_rows: int = 20_000,
        resume: bool = False,
        callback: Callable[[MLPPredictor], None] | None = None,
        progress: bool = False,
    ) -> MLPPredictor:
        """Train on pairs; returns ``self``.

        Args:
            data: a :class:`PairDataset` or a dict of its arrays (``joints_prev``, ``joints``
                (N, 24), ``object_prev``, ``object`` (N, 7), ``episode``, ``step`` (N,) and the
                extras' fields).
            rows: training row indices of ``data`` (all rows if None).
            val_data, val_rows: held-out pairs (``val_data`` defaults to ``data``); no
                validation if both are None. The first ``max_val_rows`` rows are used.
            iterations: total number of iterations to reach (default ``config["iterations"]``).
            eval_every: append a history entry (iteration, train and validation loss, one-step
                validation errors, seconds, sigma) and call ``callback(self)`` every this many
                iterations and at the end.
            max_val_rows: cap on validation rows (read into memory once).
            resume: continue from the current iteration of a loaded or fitted model (same
                data and rows) instead of starting afresh; the normalisation is kept.
            callback: called as ``callback(self)`` after each history entry (checkpointing).
            progress: show a tqdm progress bar.
        """
        iterations = self.config["iterations"] if iterations is None else int(iterations)
        if iterations < 0 or eval_every < 1:
            raise InvalidArgumentError(f"iterations={iterations}, eval_every={eval_every}")
        fields = (*[k for k in BASE_FIELDS if k not in ("episode", "step")], *self.encoding.needs)
        if self.kinematics is None:
            self.kinematics = shadow_palm()
        source = _Source(data, rows, self.in_memory_rows, fields, self.encoding, self.kinematics)
        if resume and self.is_fitted:
            if self._optimizer is None:
                raise InvalidArgumentError("this model has no optimizer state; fit without resume")
            if self.n_train_rows != len(source):
                raise InvalidArgumentError(
                    f"resume=True with {len(source)} training rows but the model was trained on "
                    f"{self.n_train_rows}; pass the same data, rows and split seed"
                )
        else:
            self._set_norm(self._statistics(source))
            self._build()
            self.iteration, self.history, self.train_seconds = 0, [], 0.0
            self.n_train_rows = len(source)
        val = self._validation(data, val_data, val_rows, max_val_rows, fields)

        cfg = self.config
        seed = cfg["seed"]
        phases = self._phases()
        starts = {length: source.starts(length) for _, length, _ in phases}
        if any(len(v) == 0 for v in starts.values()):
            raise InvalidArgumentError(
                f"no run of unroll={cfg['unroll']} consecutive steps in the training rows; "
                "lower unroll"
            )
        net, opt = self._net, self._optimizer
        net.train()
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=iterations, initial=self.iteration, unit="it", dynamic_ncols=True)
        batches: Iterator | None = None
        loss_sum, loss_n = 0.0, 0
        t0 = time.perf_counter()
        try:
            while self.iteration < iterations:
                # the phase (one-step warm-up, then unrolled) and the epoch of this iteration
                p = max(i for i, (first, _, _) in enumerate(phases) if self.iteration >= first)
                first, length, bs = phases[p]
                per_epoch = math.ceil(len(starts[length]) / bs)
                epoch, k = divmod(self.iteration - first, per_epoch)
                if batches is None or k == 0 or self.iteration == first:
                    rng = np.random.default_rng([seed, epoch] if p == 0 else [seed, p, epoch])
                    batches = source.sequences(starts[length], length, bs, rng,
                                               cfg["window_blocks"], k)  # fmt: skip
                noise_rng = np.random.default_rng([seed, self.iteration, 1])
                loss = self._sequence_loss(next(batches), noise_rng, True)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                self.iteration += 1
                loss_sum, loss_n = loss_sum + loss.item(), loss_n + 1
                if bar is not None:
                    bar.update(1)
                if self.iteration % eval_every == 0 or self.iteration == iterations:
                    self.train_seconds += time.perf_counter() - t0
                    self._refresh_inference()
                    net.eval()
                    entry = dict(iteration=self.iteration, train_loss=loss_sum / loss_n,
                                 **self._validate(val), seconds=self.train_seconds,
                                 sigma=float(np.mean(self.sigma_effective)))  # fmt: skip
                    net.train()
                    self.history.append(entry)
                    loss_sum, loss_n = 0.0, 0
                    if bar is not None:
                        bar.set_postfix(train=f"{entry['train_loss']:.4g}",
                                        val_mm=f"{entry['val_pos_mm']:.3g}")  # fmt: skip
                    if callback is not None:
                        callback(self)
                    t0 = time.perf_counter()
        finally:
            if bar is not None:
                bar.close()
        net.eval()
        self._refresh_inference()
        return self

    def _validation(self, data, val_data, val_rows, max_val_rows, fields) -> list[dict]:
        if val_rows is None and val_data is None:
            return []
        vdata = val_data if val_data is not None else data
        n_v = len(vdata) if isinstance(vdata, PairDataset) else len(vdata["joints"])
        vrows = np.unique(np.arange(n_v) if val_rows is None else np.asarray(val_rows))
        vrows = vrows[:max_val_rows]  # the first held-out rows: few storage blocks to read
        if not len(vrows):
            return []
        vsrc = _Source(vdata, vrows, len(vrows), fields, self.encoding, self.kinematics)
        arrays = vsrc.sample(len(vrows))
        return [
            {k: v[a : a + _EVAL_CHUNK, None] for k, v in arrays.items()}
            for a in range(0, len(vrows), _EVAL_CHUNK)
        ]

    # -- inference (numpy) -------------------------------------------------------------------

    def _forward(self, x: np.ndarray) -> np.ndarray:
        """Network outputs ``(B, K)`` (de-standardised) for features ``(B, D)``."""
        nm = self._norm_np
        h = ((x - nm["x_mean"]) * self._x_inv).astype(np.float32)
        last = len(self._layers) - 1
        for i, (w, b) in enumerate(self._layers):
            h = h @ w + b
            if i < last:
                np.tanh(h, out=h)
        return h * nm["y_std"] + nm["y_mean"]

    def predict_batch(self, previous, current, object_prev: np.ndarray) -> np.ndarray:
        """Teacher-forced one-step estimates: next object poses ``(B, 7)``.

        Args:
            previous, current: :class:`HandReading` of ``B`` hands at t-1 and t (or ``(B, 24)``
                joint-angle arrays when the model reads no extras).
            object_prev: ``(B, 7)`` object world poses at t-1 (NaN rows give NaN).
        """
        self._require_fitted()
        prev, cur = HandReading.coerce(previous), HandReading.coerce(current)
        op = np.asarray(object_prev, dtype=np.float64)
        if op.ndim != 2 or op.shape[1] != 7:
            raise InvalidArgumentError(
                f"object_prev must have shape (B, 7), got {op.shape}: expected 7 columns"
            )
        for reading in (prev, cur):
            reading.check(self.requires if reading is cur else self._prev_requires, (len(op),))
        pairs = cur.pairs(prev)
        kin, enc = self.kinematics, self.encoding
        out = np.empty((len(op), 7))
        for a in range(0, len(op), _EVAL_CHUNK):
            sl = slice(a, a + _EVAL_CHUNK)
            p = {k: v[sl] for k, v in pairs.items()}
            palm_prev = kin.poses(p["joints_prev"]) if enc.inputs == "palm" else None
            palm = kin.poses(p["joints"]) if enc.inputs == "palm" else None
            with np.errstate(invalid="ignore"):
                state = enc.state(op[sl], palm_prev)
                nxt = enc.apply(state, self._forward(enc.features(p, state)))
                out[sl] = enc.world(nxt, palm)
        return out

    @property
    def _prev_requires(self) -> tuple[str, ...]:
        return ("velocities",) if "velocities" in self.encoding.extras else ()

    def reset(self, object_pose: np.ndarray, hand: Any) -> None:
        """Start tracking from pose ``(7,)`` (or ``(B, 7)``) and the hand reading then."""
        super().reset(object_pose, hand)
        pose, reading, single = self._track_state
        self._single = None
        if single:
            joints = reading.joints[0].astype(np.float64)
            s = {"joints": joints, "buf": np.empty(self.encoding.feature_dim)}
            s["state"], s["palm"] = pose[0].copy(), None
            if self.encoding.inputs == "palm":
                s["palm"] = self.kinematics.pose(joints)
                s["state"] = Q.relative_one(s["palm"], pose[0])
            if "velocities" in self.encoding.extras:
                s["velocities"] = reading.velocities[0].astype(np.float64)
            self._single = s

    def correct(self, object_pose: np.ndarray) -> None:
        """Replace the current estimate (see :meth:`InHandEstimator.correct`), on the batch-1
        path too."""
        super().correct(object_pose)
        s = self._single
        if s is not None:  # the batch-1 path's state: the pose in the last palm frame
            pose = self._track_state[0][0]
            s["state"] = pose.copy() if s["palm"] is None else Q.relative_one(s["palm"], pose)

    def predict(self, hand: Any) -> np.ndarray:
        """The next pose ``(7,)`` (or ``(B, 7)``); open loop (the estimate is fed back)."""
        if self._single is None:
            return super().predict(hand)
        reading = HandReading.coerce(hand)
        reading.check(self.requires, ())
        return self._step_single(reading)

    def _step_single(self, reading: HandReading) -> np.ndarray:
        """One open-loop step for one hand on MuJoCo's pose functions (the batch-1 path)."""
        s, enc = self._single, self.encoding
        j = np.asarray(reading.joints, dtype=np.float64)
        buf, jp, state = s["buf"], s["joints"], s["state"]
        np.subtract(j, jp, out=buf[:24])
        buf[24:48] = jp
        if enc.inputs == "world":
            buf[48:55] = state
            if state[0] < 0:
                buf[48:52] *= -1
            i = 55
        else:
            buf[48:51] = state[4:]
            mat = np.empty(9)
            mujoco.mju_quat2Mat(mat, state[:4])
            buf[51:57] = mat[_SIXD]
            i = 57
        if "velocities" in enc.extras:
            v = np.asarray(reading.velocities, dtype=np.float64)
            buf[i : i + 24] = s["velocities"]
            buf[i + 24 : i + 48] = v
            s["velocities"] = v
            i += 48
        if "targets" in enc.extras:
            buf[i : i + 20] = reading.targets
            i += 20
        if "touch" in enc.extras:
            buf[i : i + N_TOUCH] = contact_flags(np.asarray(reading.touch))
        delta = self._forward(buf[None])[0]
        nxt = np.empty(7)
        if enc.update == "rotvec":
            turn = np.array([1.0, 0.0, 0.0, 0.0])
            angle = math.sqrt(delta[3] ** 2 + delta[4] ** 2 + delta[5] ** 2)
            if angle > 0:
                mujoco.mju_axisAngle2Quat(turn, delta[3:6] / angle, angle)
            mujoco.mju_mulQuat(nxt[:4], turn, state[:4])
            mujoco.mju_normalize4(nxt[:4])
            nxt[4:] = state[4:] + delta[:3]
        else:
            prev = state.copy()
            if prev[0] < 0:
                prev[:4] *= -1
            if enc.update == "add":
                nxt[:] = prev + delta  # eq. (3)
                mujoco.mju_normalize4(nxt[:4])
            else:
                dq = delta[:4].copy()
                mujoco.mju_normalize4(dq)
                mujoco.mju_mulPose(nxt[4:], nxt[:4], prev[4:], prev[:4], delta[4:], dq)
        s["state"], s["joints"] = nxt, j
        if enc.inputs == "world":
            return nxt.copy()
        palm, world = self.kinematics.pose(j), np.empty(7)
        s["palm"] = palm
        mujoco.mju_mulPose(world[4:], world[:4], palm[4:], palm[:4], nxt[4:], nxt[:4])
        return world

    # -- persistence -------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write model, optimizer, normalisation, kinematics, iteration and history atomically.

        Only tensors and plain Python types are stored, so :meth:`load` uses
        ``torch.load(weights_only=True)`` (no arbitrary pickles are executed).
        """
        self._require_fitted()
        ckpt = {
            "format": CHECKPOINT_FORMAT,
            "kind": CHECKPOINT_KIND,
            "version": CHECKPOINT_VERSION,
            "config": dict(self.config),
            "norm": {k: torch.as_tensor(v) for k, v in self._norm_np.items()},
            "kinematics": {k: torch.as_tensor(v) for k, v in self.kinematics.state().items()},
            "beta": None if self._beta is None else self._beta.detach().cpu(),
            "state_dict": {k: v.detach().cpu() for k, v in self._net.state_dict().items()},
            "optimizer": self._optimizer.state_dict() if self._optimizer is not None else None,
            "iteration": int(self.iteration),
            "history": [dict(h) for h in self.history],
            "train_seconds": float(self.train_seconds),
            "n_train_rows": int(self.n_train_rows),
        }
        path = Path(path)
        with atomic_path(path, suffix=".pt") as tmp:
            torch.save(ckpt, tmp)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> MLPPredictor:
        """Read a model written by :meth:`save` (training continues on the CPU; see :meth:`to`);
        raises CheckpointError if missing or corrupt."""
        path = Path(path)
        fix = "re-create it with `python scripts/train_mlp.py` or MLPPredictor.fit(...).save()"
        if not path.is_file():
            raise CheckpointError(f"checkpoint {path} not found; {fix}")
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
            raise CheckpointError(f"checkpoint {path} is corrupt or truncated ({e}); {fix}") from e
        check_header(path, ckpt, CHECKPOINT_FORMAT, CHECKPOINT_KIND, CHECKPOINT_VERSION, fix)
        try:
            cfg = dict(ckpt["config"])
            cfg["extras"], cfg["noise"] = tuple(cfg["extras"]), tuple(cfg["noise"])
            kin = PalmKinematics.from_state({k: v.numpy() for k, v in ckpt["kinematics"].items()})
            model = cls(**cfg, device="cpu", kinematics=kin)
            model._set_norm({k: v.numpy() for k, v in ckpt["norm"].items()})
            model._build()
            model._net.load_state_dict(ckpt["state_dict"])
            model._beta = ckpt["beta"]
            if ckpt["optimizer"] is not None:
                model._optimizer.load_state_dict(ckpt["optimizer"])
            else:
                model._optimizer = None
            model.iteration = int(ckpt["iteration"])
            model.history = [dict(h) for h in ckpt["history"]]
            model.train_seconds = float(ckpt["train_seconds"])
            model.n_train_rows = int(ckpt["n_train_rows"])
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as e:
            raise CheckpointError(
                f"checkpoint {path} has missing or malformed fields ({e}); {fix}"
            ) from e
        if set(model._norm_np) != {"x_mean", "x_std", "y_mean", "y_std", "rot_scale"}:
            raise CheckpointError(f"checkpoint {path} has malformed normalisation; {fix}")
        model._net.eval()
        model._refresh_inference()
        return model
