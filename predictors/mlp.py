"""MLP that tracks an object from the Shadow hand's joint angles (report, sections 3-6).

The network learns eq. (1), ``Δp_obj^{t-1:t} = f(Δp_man^{t-1:t}, p_man^{t-1}, p_obj^{t-1})``:
its 55 inputs are the joint-angle change (24, rad), the previous joint angles (24, rad) and the
previous object pose (7, ``[qw qx qy qz x y z]``, world frame, m); two hidden layers of 500 tanh
units; 7 linear outputs, the object pose change (section 5.1). Inputs and targets are
standardised with the training data's mean and std, which are stored with the model.

Two pose updates (``update=``):

* ``"add"``: the report's eq. (3), ``p^t = p^{t-1} + Δp`` on the 7-D vector, then the quaternion
  is renormalised. The target is ``p^t - p^{t-1}`` with ``q^t`` first flipped to ``q^{t-1}``'s
  hemisphere.
* ``"se3"``: the target is the body-frame pose change ``T^{X_{t-1},X_t}``
  (:func:`kopt_gym.geometry.pose_change`), applied by composition with a renormalised
  quaternion; unlike "add" it does not depend on where the object is in the world.

The previous object pose is made canonical (``qw >= 0``) before it enters the network, so q and
-q give the same input. Training minimises :func:`smooth_l1` (section 5.2, sigma = 0.3) of the
standardised residual with Adam (batch 128, lr 1e-3). Because targets are standardised, sigma =
0.3 puts the L1 branch beyond 11 standard deviations: the loss is quadratic for almost all rows
and linear only on outliers, which is what keeps gradients bounded.

Batches follow :func:`kopt_gym.hand_pairs.shuffled_order` with one generator per epoch seeded by
``(seed, epoch)``, so the batch of iteration ``i`` depends only on ``seed`` and ``i``: training
is deterministic on CPU and a run resumed from a checkpoint is bit-identical to an
uninterrupted one.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from kopt_gym import geometry
from kopt_gym.errors import CheckpointError, InvalidArgumentError
from kopt_gym.hand_pairs import N_JOINTS, PairDataset, shuffled_order
from kopt_gym.io import atomic_path
from predictors.base import MotionPredictor
from predictors.checkpoint import check_header

__all__ = [
    "INPUT_DIM",
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "MLPPredictor",
    "smooth_l1",
    "features",
    "targets",
    "apply_update",
]

INPUT_DIM = 2 * N_JOINTS + 7  # 55
CHECKPOINT_FORMAT = "kopt_gym.torch_checkpoint"
CHECKPOINT_KIND = "mlp"
CHECKPOINT_VERSION = 1
_UPDATES = ("add", "se3")
_DEFAULT_BLOCK_ROWS = 65536  # shuffle block of in-memory arrays (PairWriter's default chunk)
_EVAL_CHUNK = 8192


def smooth_l1(x: torch.Tensor, sigma: float = 0.3) -> torch.Tensor:
    """Generic smooth L1 loss (Girshick's form cited as [8] in section 5.2), mean over elements.

    ``0.5 (sigma x)^2`` where ``|x| < 1 / sigma^2``, else ``|x| - 0.5 / sigma^2``. Both branches
    equal ``0.5 / sigma^2`` and have slope 1 at the threshold, so the loss is C^1; sigma = 1 is
    eq. (2).
    """
    if not sigma > 0:
        raise InvalidArgumentError(f"sigma={sigma}; pass a positive number")
    s2 = sigma * sigma
    ax = x.abs()
    return torch.where(ax < 1.0 / s2, 0.5 * s2 * x * x, ax - 0.5 / s2).mean()


def features(joints_prev: np.ndarray, joints: np.ndarray, object_prev: np.ndarray) -> np.ndarray:
    """Eq. (1) inputs ``(B, 55)``: joint change, previous joints (rad), canonical previous pose."""
    joints_prev = np.asarray(joints_prev, dtype=np.float64)
    joints = np.asarray(joints, dtype=np.float64)
    prev = geometry.canonical(object_prev)
    return np.concatenate([joints - joints_prev, joints_prev, prev], axis=-1)


def targets(object_prev: np.ndarray, obj: np.ndarray, update: str) -> np.ndarray:
    """Training targets ``(B, 7)``: the pose change the network predicts for ``update``."""
    prev = geometry.canonical(object_prev)
    if update == "add":
        return geometry.align_quaternion_sign(obj, prev) - prev
    return geometry.canonical(geometry.pose_change(prev, obj))


def apply_update(object_prev: np.ndarray, delta: np.ndarray, update: str) -> np.ndarray:
    """Next object poses ``(B, 7)`` from previous poses and predicted changes."""
    prev = geometry.canonical(object_prev)
    delta = np.asarray(delta, dtype=np.float64)
    if update == "add":
        return geometry.normalize(prev + delta)  # eq. (3), quaternion renormalised
    return geometry.compose(prev, geometry.normalize(delta))


def _network(hidden: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = INPUT_DIM
    for h in hidden:
        layers += [nn.Linear(width, h), nn.Tanh()]
        width = h
    layers.append(nn.Linear(width, 7))
    return nn.Sequential(*layers)


def _resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise InvalidArgumentError(f"device={device!r}; use 'auto', 'cpu' or 'cuda'") from e


def _check_width(name: str, value: Any, width: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InvalidArgumentError(
            f"{name} must have shape (B, {width}), got {arr.shape}: expected {width} columns"
        )
    if not np.isfinite(arr).all():
        raise InvalidArgumentError(f"{name} contains NaN or inf")
    return arr


_Data = PairDataset | Mapping[str, np.ndarray]


class _Source:
    """Training rows, either in memory or read from a PairDataset batch by batch."""

    def __init__(self, data: _Data, rows: np.ndarray | None, in_memory_rows: int) -> None:
        if isinstance(data, PairDataset):
            n_all, self.block_rows = len(data), data.block_rows
        else:
            missing = [
                k for k in ("joints_prev", "joints", "object_prev", "object") if k not in data
            ]
            if missing:
                raise InvalidArgumentError(
                    f"data lacks arrays {missing}; pass a PairDataset or a dict with joints_prev "
                    "(N, 24), joints (N, 24), object_prev (N, 7) and object (N, 7)"
                )
            n_all, self.block_rows = len(data["joints"]), _DEFAULT_BLOCK_ROWS
        rows = np.arange(n_all) if rows is None else np.asarray(rows, dtype=np.int64)
        self.rows = np.unique(rows)
        if len(self.rows) == 0:
            raise InvalidArgumentError("no training rows: pass a non-empty dataset or rows")
        if self.rows[0] < 0 or self.rows[-1] >= n_all:
            raise InvalidArgumentError(f"rows out of range for data of {n_all} rows")
        self.dataset: PairDataset | None = None
        self.arrays: dict[str, np.ndarray] | None = None
        if isinstance(data, PairDataset) and len(self.rows) > in_memory_rows:
            self.dataset = data
        elif isinstance(data, PairDataset):
            self.arrays = data.read(self.rows)
        else:
            arrays = {
                "joints_prev": _check_width("joints_prev", data["joints_prev"], N_JOINTS),
                "joints": _check_width("joints", data["joints"], N_JOINTS),
                "object_prev": _check_width("object_prev", data["object_prev"], 7),
                "object": _check_width("object", data["object"], 7),
            }
            lengths = {len(v) for v in arrays.values()}
            if len(lengths) != 1:
                raise InvalidArgumentError(f"data arrays have different lengths {lengths}")
            self.arrays = {k: v[self.rows] for k, v in arrays.items()}

    def __len__(self) -> int:
        return len(self.rows)

    def chunks(self, size: int = 65536) -> Iterator[dict[str, np.ndarray]]:
        """All rows in storage order, ``size`` at a time (for statistics and evaluation)."""
        for a in range(0, len(self.rows), size):
            if self.arrays is not None:
                yield {k: v[a : a + size] for k, v in self.arrays.items()}
            else:
                yield self.dataset.read(self.rows[a : a + size])

    def epoch(
        self, seed: int, epoch: int, batch_size: int, window_blocks: int, start: int
    ) -> Iterator[dict[str, np.ndarray]]:
        rng = np.random.default_rng([seed, epoch])
        if self.dataset is not None:
            yield from self.dataset.batches(
                self.rows, batch_size, rng, window_blocks=window_blocks, start=start
            )
            return
        order = shuffled_order(self.rows, self.block_rows, window_blocks, rng)
        pos = np.searchsorted(self.rows, order)  # global row id -> position in self.arrays
        for a in range(start * batch_size, len(pos), batch_size):
            idx = pos[a : a + batch_size]
            yield {k: v[idx] for k, v in self.arrays.items()}


class MLPPredictor(MotionPredictor):
    """Object-pose tracker from joint angles: a 55-500-500-7 tanh MLP (report, section 5.1).

    Unlike the push predictors it learns from hand pairs (:class:`PairDataset` or arrays), not
    push trajectories, and the manipulator state is the ``(24,)`` joint-angle vector (rad):
    ``reset(object_start (2, 7), joints_start (2, 24))``, ``predict(joints_next (24,))``,
    ``rollout(object_start (2, 7), joints (T, 24))``. Weights are float32 on ``device``.

    Args:
        update: "add" (eq. (3)) or "se3" (body-frame pose change, composed).
        hidden: hidden layer widths.
        sigma: smooth L1 parameter (section 5.2).
        lr: Adam learning rate.
        batch_size: rows per iteration.
        iterations: default number of training iterations of :meth:`fit`.
        seed: seeds the weights (torch) and the batch order (numpy).
        device: "auto" (CUDA when present, else CPU), "cpu" or "cuda".
        in_memory_rows: a PairDataset with at most this many training rows is read into memory;
            larger ones are streamed from disk with :meth:`PairDataset.batches`.
        window_blocks: shuffle window, in storage blocks (see :func:`shuffled_order`).
    """

    name = "mlp"

    def __init__(
        self,
        update: Literal["add", "se3"] = "add",
        hidden: tuple[int, ...] = (500, 500),
        sigma: float = 0.3,
        lr: float = 1e-3,
        batch_size: int = 128,
        iterations: int = 100_000,
        seed: int = 0,
        device: str = "auto",
        in_memory_rows: int = 2_000_000,
        window_blocks: int = 4,
    ) -> None:
        if update not in _UPDATES:
            raise InvalidArgumentError(f"update={update!r}; use one of {_UPDATES}")
        hidden = tuple(int(h) for h in hidden)
        if not hidden or min(hidden) < 1:
            raise InvalidArgumentError(f"hidden={hidden}; pass positive layer widths")
        for name, value in (("batch_size", batch_size), ("window_blocks", window_blocks)):
            if int(value) < 1:
                raise InvalidArgumentError(f"{name}={value}; pass an int >= 1")
        if int(iterations) < 0:
            raise InvalidArgumentError(f"iterations={iterations}; pass an int >= 0")
        if not (sigma > 0 and lr > 0):
            raise InvalidArgumentError(f"sigma={sigma}, lr={lr}; both must be positive")
        self.config: dict[str, Any] = dict(
            update=update,
            hidden=list(hidden),
            sigma=float(sigma),
            lr=float(lr),
            batch_size=int(batch_size),
            iterations=int(iterations),
            seed=int(seed),
            window_blocks=int(window_blocks),
        )
        self.device = _resolve_device(device)
        self.in_memory_rows = int(in_memory_rows)
        self._net: nn.Sequential | None = None
        self._optimizer: torch.optim.Adam | None = None
        self._norm: dict[str, torch.Tensor] = {}
        self._norm_np: dict[str, np.ndarray] = {}
        self.iteration = 0
        self.history: list[dict[str, float]] = []
        self.train_seconds = 0.0
        self.n_train_rows = 0
        self._state: tuple[np.ndarray, np.ndarray] | None = None  # (object (7,), joints (24,))
        # torch's global RNG state at save time; training itself draws no torch random numbers
        # after the seeded initialisation (batches come from numpy), so resume does not need it
        self.rng_state: torch.Tensor | None = None

    @property
    def update(self) -> str:
        return self.config["update"]

    @property
    def is_fitted(self) -> bool:
        return self._net is not None

    # -- training ----------------------------------------------------------------------------

    def _build(self) -> None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config["seed"])
            net = _network(tuple(self.config["hidden"]))
        self._net = net.to(self.device)
        # foreach: one fused kernel per step over all parameters (~5 % faster on CPU than the
        # per-tensor loop, and just as deterministic)
        self._optimizer = torch.optim.Adam(
            self._net.parameters(), lr=self.config["lr"], foreach=True
        )

    def _set_norm(self, norm: Mapping[str, np.ndarray]) -> None:
        self._norm_np = {k: np.asarray(v, dtype=np.float64) for k, v in norm.items()}
        self._norm = {
            k: torch.as_tensor(v, dtype=torch.float32, device=self.device)
            for k, v in self._norm_np.items()
        }

    def _statistics(self, source: _Source) -> dict[str, np.ndarray]:
        # streamed sums in float64: memory O(chunk) for datasets that do not fit in memory
        n, sums = 0, np.zeros((2, INPUT_DIM + 7))
        for chunk in source.chunks():
            z = np.concatenate(
                [
                    features(chunk["joints_prev"], chunk["joints"], chunk["object_prev"]),
                    targets(chunk["object_prev"], chunk["object"], self.update),
                ],
                axis=1,
            )
            sums += [z.sum(axis=0), (z * z).sum(axis=0)]
            n += len(z)
        mean = sums[0] / n
        std = np.sqrt(np.maximum(sums[1] / n - mean**2, 0.0))
        std = np.where(std > 1e-8, std, 1.0)  # constant columns (a fixed joint) pass unscaled
        return dict(
            x_mean=mean[:INPUT_DIM],
            x_std=std[:INPUT_DIM],
            y_mean=mean[INPUT_DIM:],
            y_std=std[INPUT_DIM:],
        )

    def _xy(self, batch: Mapping[str, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
        x = features(batch["joints_prev"], batch["joints"], batch["object_prev"])
        y = targets(batch["object_prev"], batch["object"], self.update)
        nm = self._norm_np
        x = (x - nm["x_mean"]) / nm["x_std"]
        y = (y - nm["y_mean"]) / nm["y_std"]
        return (
            torch.as_tensor(x, dtype=torch.float32, device=self.device),
            torch.as_tensor(y, dtype=torch.float32, device=self.device),
        )

    def _val_loss(self, val: list[tuple[torch.Tensor, torch.Tensor]]) -> float:
        if not val:
            return float("nan")
        total, count = 0.0, 0
        with torch.no_grad():
            for x, y in val:
                total += float(smooth_l1(self._net(x) - y, self.config["sigma"])) * y.numel()
                count += y.numel()
        return total / count

    def fit(
        self,
        data: _Data,
        rows: np.ndarray | None = None,
        *,
        val_data: _Data | None = None,
        val_rows: np.ndarray | None = None,
        iterations: int | None = None,
        eval_every: int = 1000,
        max_val_rows: int = 100_000,
        resume: bool = False,
        callback: Callable[[MLPPredictor], None] | None = None,
        progress: bool = False,
    ) -> MLPPredictor:
        """Train on pairs; returns ``self``.

        Args:
            data: a :class:`PairDataset` or a dict of arrays ``joints_prev`` (N, 24),
                ``joints`` (N, 24), ``object_prev`` (N, 7), ``object`` (N, 7).
            rows: training row indices of ``data`` (all rows if None).
            val_data, val_rows: held-out pairs (``val_data`` defaults to ``data``); no
                validation if both are None. At most ``max_val_rows`` evenly spaced rows are used.
            iterations: total number of iterations to reach (default ``config["iterations"]``).
            eval_every: append ``(iteration, train_loss, val_loss, seconds)`` to ``history``
                and call ``callback(self)`` every this many iterations and at the end.
            max_val_rows: cap on validation rows (read into memory once).
            resume: continue from the current iteration of a loaded or fitted model (same
                data and rows) instead of starting afresh; the normalisation is kept.
            callback: called as ``callback(self)`` after each history entry (checkpointing).
            progress: show a tqdm progress bar.
        """
        iterations = self.config["iterations"] if iterations is None else int(iterations)
        if iterations < 0 or eval_every < 1:
            raise InvalidArgumentError(f"iterations={iterations}, eval_every={eval_every}")
        source = _Source(data, rows, self.in_memory_rows)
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
        val: list[tuple[torch.Tensor, torch.Tensor]] = []
        if val_rows is not None or val_data is not None:
            vdata = val_data if val_data is not None else data
            n_v = len(vdata) if isinstance(vdata, PairDataset) else len(vdata["joints"])
            vrows = np.unique(np.arange(n_v) if val_rows is None else np.asarray(val_rows))
            if len(vrows) > max_val_rows:  # a fixed evenly spaced subset keeps evaluation cheap
                vrows = vrows[np.linspace(0, len(vrows) - 1, max_val_rows).round().astype(int)]
            if len(vrows):
                vsrc = _Source(vdata, vrows, in_memory_rows=len(vrows))
                val = [self._xy(c) for c in vsrc.chunks(_EVAL_CHUNK)]

        bs, seed, sigma = self.config["batch_size"], self.config["seed"], self.config["sigma"]
        per_epoch = math.ceil(len(source) / bs)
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
                epoch, k = divmod(self.iteration, per_epoch)
                if batches is None or k == 0:
                    batches = source.epoch(seed, epoch, bs, self.config["window_blocks"], k)
                x, y = self._xy(next(batches))
                loss = smooth_l1(net(x) - y, sigma)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                self.iteration += 1
                loss_sum, loss_n = loss_sum + loss.item(), loss_n + 1
                if bar is not None:
                    bar.update(1)
                if self.iteration % eval_every == 0 or self.iteration == iterations:
                    now = time.perf_counter()
                    self.train_seconds += now - t0
                    entry = dict(
                        iteration=self.iteration,
                        train_loss=loss_sum / loss_n,
                        val_loss=self._val_loss(val),
                        seconds=self.train_seconds,
                    )
                    self.history.append(entry)
                    loss_sum, loss_n = 0.0, 0
                    if bar is not None:
                        bar.set_postfix(
                            train=f"{entry['train_loss']:.4g}", val=f"{entry['val_loss']:.4g}"
                        )
                    if callback is not None:
                        callback(self)
                    t0 = time.perf_counter()
        finally:
            if bar is not None:
                bar.close()
        net.eval()
        return self

    # -- prediction --------------------------------------------------------------------------

    def predict_batch(
        self, joints_prev: np.ndarray, joints: np.ndarray, object_prev: np.ndarray
    ) -> np.ndarray:
        """Teacher-forced one-step predictions: next object poses ``(B, 7)``.

        Args:
            joints_prev: ``(B, 24)`` joint angles at t-1, rad.
            joints: ``(B, 24)`` joint angles at t, rad.
            object_prev: ``(B, 7)`` object world poses at t-1.
        """
        self._require_fitted()
        jp = _check_width("joints_prev", joints_prev, N_JOINTS)
        j = _check_width("joints", joints, N_JOINTS)
        op = _check_width("object_prev", object_prev, 7)
        if not len(jp) == len(j) == len(op):
            raise InvalidArgumentError(
                f"joints_prev, joints and object_prev have {len(jp)}, {len(j)} and {len(op)} rows"
            )
        nm = self._norm_np
        x = (features(jp, j, op) - nm["x_mean"]) / nm["x_std"]
        out = np.empty((len(x), 7))
        with torch.no_grad():
            for a in range(0, len(x), _EVAL_CHUNK):
                xt = torch.as_tensor(
                    x[a : a + _EVAL_CHUNK], dtype=torch.float32, device=self.device
                )
                out[a : a + _EVAL_CHUNK] = self._net(xt).cpu().numpy()
        delta = out * nm["y_std"] + nm["y_mean"]
        return apply_update(op, delta, self.update)

    def reset(self, object_start: np.ndarray, joints_start: np.ndarray) -> None:
        """Start tracking from frames 0 and 1: object poses ``(2, 7)``, joint angles ``(2, 24)``."""
        self._require_fitted()
        obj = np.asarray(object_start, dtype=np.float64)
        joints = np.asarray(joints_start, dtype=np.float64)
        if obj.shape != (2, 7):
            raise InvalidArgumentError(f"object_start must have shape (2, 7), got {obj.shape}")
        if joints.shape != (2, N_JOINTS):
            raise InvalidArgumentError(
                f"joints_start must have shape (2, {N_JOINTS}), got {joints.shape}"
            )
        if not (np.isfinite(obj).all() and np.isfinite(joints).all()):
            raise InvalidArgumentError("object_start and joints_start must be finite")
        self._state = (obj[1].copy(), joints[1].copy())

    def predict(self, joints_next: np.ndarray) -> np.ndarray:
        """Object pose ``(7,)`` at the next frame from the joint angles ``(24,)`` there.

        Open loop: the prediction becomes the previous pose of the next call.
        """
        self._require_fitted()
        if self._state is None:
            raise InvalidArgumentError("call reset(object_start, joints_start) before predict()")
        j = np.asarray(joints_next, dtype=np.float64)
        if j.shape != (N_JOINTS,):
            raise InvalidArgumentError(f"joints_next must have shape ({N_JOINTS},), got {j.shape}")
        obj, jp = self._state
        nxt = self.predict_batch(jp[None], j[None], obj[None])[0]
        self._state = (nxt, j.copy())
        return nxt

    def rollout(self, object_start: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """Open-loop object trajectory ``(T, 7)`` from frames 0-1 and joint angles ``(T, 24)``.

        Rows 0 and 1 are ``object_start``.
        """
        self._require_fitted()
        joints = np.asarray(joints, dtype=np.float64)
        if joints.ndim != 2 or joints.shape[1] != N_JOINTS or len(joints) < 2:
            raise InvalidArgumentError(
                f"joints must have shape (T, {N_JOINTS}) with T >= 2, got {joints.shape}"
            )
        self.reset(object_start, joints[:2])
        out = np.empty((len(joints), 7))
        out[:2] = np.asarray(object_start, dtype=np.float64)
        for t in range(2, len(joints)):
            out[t] = self.predict(joints[t])
        return out

    # -- persistence -------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write model, optimizer, normalisation, iteration, RNG state and history atomically.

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
            "state_dict": {k: v.detach().cpu() for k, v in self._net.state_dict().items()},
            "optimizer": self._optimizer.state_dict() if self._optimizer is not None else None,
            "iteration": int(self.iteration),
            "rng": {"torch": torch.get_rng_state()},
            "history": [dict(h) for h in self.history],
            "train_seconds": float(self.train_seconds),
            "n_train_rows": int(self.n_train_rows),
        }
        path = Path(path)
        with atomic_path(path, suffix=".pt") as tmp:
            torch.save(ckpt, tmp)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, device: str = "auto") -> MLPPredictor:
        """Read a model written by :meth:`save`; raises CheckpointError if missing or corrupt."""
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
            model = cls(**cfg, device=device)
            model._set_norm({k: v.numpy() for k, v in ckpt["norm"].items()})
            model._build()
            model._net.load_state_dict(ckpt["state_dict"])
            if ckpt["optimizer"] is not None:
                model._optimizer.load_state_dict(ckpt["optimizer"])
            else:
                model._optimizer = None
            model.iteration = int(ckpt["iteration"])
            model.history = [dict(h) for h in ckpt["history"]]
            model.train_seconds = float(ckpt["train_seconds"])
            model.n_train_rows = int(ckpt["n_train_rows"])
            model.rng_state = ckpt["rng"]["torch"]
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as e:
            raise CheckpointError(
                f"checkpoint {path} has missing or malformed fields ({e}); {fix}"
            ) from e
        if set(model._norm_np) != {"x_mean", "x_std", "y_mean", "y_std"}:
            raise CheckpointError(f"checkpoint {path} has malformed normalisation; {fix}")
        model._net.eval()
        return model
