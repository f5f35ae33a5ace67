"""On-disk dataset of (previous, next) hand-object pairs (HDF5, format ``kopt_gym.hand_pairs`` v2).

One row is one simulator step of the Shadow hand holding an object: the 24 joint angles and the
object's world pose before and after the step (the ordered pairs of the report's section 5.4,
which the MLP of :mod:`predictors.mlp` learns eq. (1) from). N = number of rows.

=================  ==========  =======  ==================================================
path               shape       dtype    meaning
=================  ==========  =======  ==================================================
``/joints_prev``   (N, 24)     float32  joint angles at step t-1, rad
``/joints``        (N, 24)     float32  joint angles at step t, rad
``/object_prev``   (N, 7)      float64  object pose ``[qw qx qy qz x y z]`` at t-1, world, m
``/object``        (N, 7)      float64  object pose at t, world, m
``/episode``       (N,)        int64    episode id (rows of one episode are contiguous)
``/step``          (N,)        int32    step index t within the episode
``/velocities_prev`` (N, 24)   float32  joint velocities at t-1, rad/s (optional, v2)
``/velocities``    (N, 24)     float32  joint velocities at t, rad/s (optional, v2)
``/targets``       (N, 20)     float32  actuator position targets in force from t-1 to t,
                                        rad (optional, v2)
``/touch``         (N, 97)     float32  the touch sensors at step t, N (optional: an env made
                                        with ``touch_sensors=True``; needs the v2 arrays)
=================  ==========  =======  ==================================================

Format version 2 added the three optional proprioceptive arrays (:data:`EXTRA_FIELDS`); a file
holds all of them or none. Version-1 files (without them) are still read. ``touch``
(:data:`TOUCH_FIELD`) came later within version 2: a reader that does not know it ignores it,
and files without it are unchanged.

Joint angles are stored as float32 (resolution below 1e-6 rad for angles up to 4 rad, far finer
than the simulator's joint noise); object poses stay float64 because the per-step pose change the
network learns is a small difference of two large-ish numbers.

Root attributes: ``format`` = "kopt_gym.hand_pairs", ``format_version`` = 2, ``env_id``,
``env_kwargs`` (JSON), ``dt`` (s), ``seed``, ``created`` (ISO 8601), ``complete_rows`` and
``complete_episodes`` (how much of a partial file is usable on resume).

Writing (:class:`PairWriter`) goes to a deterministic temporary file ``<path>.partial.h5`` that
is renamed onto ``path`` only when the ``with`` block succeeds, so ``path`` is absent or complete.
Every dataset is chunked (``chunk_rows`` rows), resizable, with the fletcher32 checksum and lzf
compression; rows are buffered one chunk at a time, so memory stays O(chunk) for 10 million rows.
Whenever a full chunk is written, the file is flushed and the rows and episodes completed so far
(by :meth:`PairWriter.end_episode`) are recorded; an exception inside the ``with`` block also
writes out every complete episode still in the buffer. An interrupted collector then reopens the
partial file with ``resume=True`` and continues after the last complete episode (rows of a
half-written episode are dropped). A hard kill loses at most the last chunk's episodes; a kill
during an HDF5 write can corrupt the partial file, which ``resume=True`` reports.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from kopt_gym.errors import DatasetError, InvalidArgumentError

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "N_JOINTS",
    "N_ACTUATORS",
    "FIELDS",
    "BASE_FIELDS",
    "EXTRA_FIELDS",
    "TOUCH_FIELD",
    "N_TOUCH",
    "READABLE_VERSIONS",
    "PairMetadata",
    "PairWriter",
    "PairDataset",
    "partial_path",
    "shuffled_order",
    "sequence_starts",
    "sequence_batches",
]

FORMAT = "kopt_gym.hand_pairs"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
N_JOINTS = 24
N_ACTUATORS = 20
N_TOUCH = 97  # touch zones of Gym's touch-sensor hand (92 on the segments and palm, 5 tips)
# name -> (row shape, storage dtype)
FIELDS: dict[str, tuple[tuple[int, ...], type]] = {
    "joints_prev": ((N_JOINTS,), np.float32),
    "joints": ((N_JOINTS,), np.float32),
    "object_prev": ((7,), np.float64),
    "object": ((7,), np.float64),
    "episode": ((), np.int64),
    "step": ((), np.int32),
    "velocities_prev": ((N_JOINTS,), np.float32),
    "velocities": ((N_JOINTS,), np.float32),
    "targets": ((N_ACTUATORS,), np.float32),
    "touch": ((N_TOUCH,), np.float32),
}
EXTRA_FIELDS = ("velocities_prev", "velocities", "targets")  # optional, all or none
TOUCH_FIELD = "touch"  # optional, only beside the extras
BASE_FIELDS = tuple(k for k in FIELDS if k not in (*EXTRA_FIELDS, TOUCH_FIELD))  # in every file
_EXTRAS_CHOICES = ((), EXTRA_FIELDS, (*EXTRA_FIELDS, TOUCH_FIELD))


def partial_path(path: str | os.PathLike) -> Path:
    """Temporary file of a :class:`PairWriter` for ``path`` (``x.h5`` -> ``x.partial.h5``)."""
    path = Path(path)
    return path.with_suffix(".partial.h5")


def _how_to_create(path: Path) -> str:
    return (
        "by collecting pairs with "
        f"kopt_gym.envs.shadow_hand.pairs.PairWriter({str(path)!r}, metadata)"
    )


@dataclass(frozen=True)
class PairMetadata:
    """Dataset-wide metadata; ``env_kwargs`` must be JSON-serialisable."""

    env_id: str
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    dt: float = 0.04  # s between the two poses of a pair
    seed: int = 0
    created: str = field(
        default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds")
    )

    def __post_init__(self) -> None:
        if not isinstance(self.env_id, str) or not self.env_id:
            raise InvalidArgumentError(
                f"PairMetadata.env_id = {self.env_id!r}; pass a non-empty str"
            )
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise InvalidArgumentError(f"PairMetadata.dt = {self.dt!r}; pass a step in s > 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise InvalidArgumentError(f"PairMetadata.seed = {self.seed!r}; pass an int")
        try:
            json.dumps(dict(self.env_kwargs))
        except (TypeError, ValueError) as e:
            raise InvalidArgumentError(
                f"PairMetadata.env_kwargs is not JSON-serialisable ({e}); "
                "pass only str/int/float/bool/None/list/dict values"
            ) from e

    def attrs(self) -> dict[str, Any]:
        """The HDF5 root attributes (without format and row counts)."""
        return dict(
            env_id=self.env_id,
            env_kwargs=json.dumps(dict(self.env_kwargs), sort_keys=True),
            dt=float(self.dt),
            seed=int(self.seed),
            created=self.created,
        )

    @classmethod
    def from_attrs(cls, attrs: Mapping[str, Any]) -> PairMetadata:
        return cls(
            env_id=str(attrs["env_id"]),
            env_kwargs=json.loads(attrs["env_kwargs"]),
            dt=float(attrs["dt"]),
            seed=int(attrs["seed"]),
            created=str(attrs["created"]),
        )


def _check_format(f: h5py.File, bad) -> None:
    a = f.attrs
    if a.get("format") != FORMAT:
        raise bad(f"has format attribute {a.get('format')!r}, not {FORMAT!r}")
    version = a.get("format_version")
    if np.ndim(version) != 0 or version not in READABLE_VERSIONS:
        raise bad(
            f"has format_version {version} but this kopt_gym reads only "
            f"format_versions {READABLE_VERSIONS}"
        )


def _stored_fields(f: h5py.File, bad) -> tuple[str, ...]:
    """The fields a file holds: every base field, the extras all or none, then touch."""
    missing = [k for k in BASE_FIELDS if k not in f or not isinstance(f[k], h5py.Dataset)]
    if missing:
        raise bad(f"lacks datasets {missing}")
    extras = [k for k in EXTRA_FIELDS if k in f]
    if extras and len(extras) != len(EXTRA_FIELDS):
        raise bad(f"holds only some of the optional arrays {EXTRA_FIELDS}: {extras}")
    if TOUCH_FIELD in f:
        if not extras:
            raise bad(f"holds {TOUCH_FIELD!r} without the arrays {EXTRA_FIELDS}")
        extras.append(TOUCH_FIELD)
    return (*BASE_FIELDS, *extras)


class PairWriter:
    """Append pairs to a new dataset; ``path`` appears only when the ``with`` block succeeds.

    Use ``append`` with ``(B, ...)`` arrays of one episode (any number of calls), then
    ``end_episode()``. ``extras`` names the optional arrays stored (:data:`EXTRA_FIELDS`, all
    by default; ``()`` for pairs of joint angles and poses only; ``(*EXTRA_FIELDS, "touch")``
    adds the touch sensors); ``append`` then needs them.
    On an exception the partial file :func:`partial_path` is kept (with every complete episode
    written); ``PairWriter(path, metadata, resume=True)`` reopens it,
    drops rows after the last complete episode and continues. ``completed_episodes`` and
    ``completed_rows`` say where a collector should resume; without a partial file ``resume=True``
    starts a new one.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        metadata: PairMetadata,
        chunk_rows: int = 65536,
        *,
        resume: bool = False,
        compression: str | None = "lzf",
        extras: tuple[str, ...] = EXTRA_FIELDS,
    ) -> None:
        extras = tuple(extras)
        if extras not in _EXTRAS_CHOICES:
            raise InvalidArgumentError(
                f"extras={extras}; pass {EXTRA_FIELDS} (the default), () (none) or "
                f"{(*EXTRA_FIELDS, TOUCH_FIELD)} (with the touch sensors)"
            )
        if not isinstance(metadata, PairMetadata):
            raise InvalidArgumentError(
                f"metadata is {type(metadata).__name__}; "
                "pass a kopt_gym.envs.shadow_hand.pairs.PairMetadata"
            )
        if int(chunk_rows) < 1:
            raise InvalidArgumentError(f"chunk_rows={chunk_rows}; pass an int >= 1")
        if compression not in ("lzf", "gzip", None):
            raise InvalidArgumentError(f"compression={compression!r}; use 'lzf', 'gzip' or None")
        self.path, self.metadata = Path(path), metadata
        self.partial = partial_path(self.path)
        self._chunk = int(chunk_rows)
        self._resume = bool(resume)
        self._compression = compression
        self.fields = (*BASE_FIELDS, *extras)
        self._file: h5py.File | None = None
        self._buf = self._buffers()
        self._nbuf = 0  # rows in the buffer
        self._n = 0  # rows in the file
        self.completed_rows = 0
        self.completed_episodes = 0
        self._ends: list[tuple[int, int]] = []  # (rows, episodes) ended but not yet on disk

    def _buffers(self) -> dict[str, np.ndarray]:
        return {k: np.empty((self._chunk, *FIELDS[k][0]), FIELDS[k][1]) for k in self.fields}

    # -- opening -----------------------------------------------------------------------------

    def __enter__(self) -> PairWriter:
        if self._file is not None:
            raise RuntimeError(f"PairWriter for {self.path} is already open")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self._resume and self.partial.is_file():
            self._reopen()
        else:
            self._create()
        return self

    def _create(self) -> None:
        f = self._file = h5py.File(self.partial, "w")
        f.attrs.update(
            format=FORMAT,
            format_version=FORMAT_VERSION,
            complete_rows=0,
            complete_episodes=0,
            **self.metadata.attrs(),
        )
        for name in self.fields:
            shape, dtype = FIELDS[name]
            f.create_dataset(
                name,
                shape=(0, *shape),
                maxshape=(None, *shape),
                dtype=dtype,
                chunks=(self._chunk, *shape),
                fletcher32=True,
                compression=self._compression,
            )
        f.flush()
        self._n = self.completed_rows = self.completed_episodes = 0
        self._ends = []

    def _reopen(self) -> None:
        def bad(problem: str) -> DatasetError:
            return DatasetError(
                f"partial dataset {self.partial} {problem}; delete it and start again with "
                "resume=False"
            )

        try:
            f = h5py.File(self.partial, "a")
        except OSError as e:
            raise bad(f"cannot be reopened ({e}): the interrupted run corrupted it") from e
        try:
            _check_format(f, bad)
            stored = _stored_fields(f, bad)
            if f.attrs["format_version"] != FORMAT_VERSION or stored != self.fields:
                raise InvalidArgumentError(
                    f"resume=True but {self.partial} holds format_version "
                    f"{f.attrs['format_version']} with arrays {stored}, not version "
                    f"{FORMAT_VERSION} with {self.fields}; pass the same extras or delete the "
                    "partial file"
                )
            old = dict(PairMetadata.from_attrs(f.attrs).attrs())
            new = self.metadata.attrs()
            old.pop("created"), new.pop("created")
            if old != new:
                raise InvalidArgumentError(
                    f"resume=True but {self.partial} was written with metadata {old}, not "
                    f"{new}; pass the same metadata or delete the partial file"
                )
            rows = int(f.attrs["complete_rows"])
            if any(len(f[k]) < rows for k in self.fields):
                raise bad(f"has fewer rows than its recorded complete_rows={rows}")
            for k in self.fields:
                f[k].resize(rows, axis=0)  # drop a half-written episode
            self._chunk = int(f["episode"].chunks[0])
            self._buf = self._buffers()
        except BaseException:
            f.close()
            raise
        self._file = f
        self._n = self.completed_rows = rows
        self.completed_episodes = int(f.attrs["complete_episodes"])
        self._nbuf, self._ends = 0, []

    # -- writing -----------------------------------------------------------------------------

    def append(
        self,
        joints_prev: np.ndarray,
        joints: np.ndarray,
        object_prev: np.ndarray,
        object: np.ndarray,
        episode: int | np.ndarray,
        step: np.ndarray,
        velocities_prev: np.ndarray | None = None,
        velocities: np.ndarray | None = None,
        targets: np.ndarray | None = None,
        touch: np.ndarray | None = None,
    ) -> None:
        """Append ``B`` rows: joints ``(B, 24)`` rad, object poses ``(B, 7)`` world m,
        ``episode`` an int or ``(B,)``, ``step`` ``(B,)``; with the writer's ``extras``, joint
        velocities ``(B, 24)`` rad/s, actuator targets ``(B, 20)`` rad and the touch sensors
        ``(B, 97)`` N."""
        if self._file is None:
            raise RuntimeError("PairWriter is not open; use `with PairWriter(...) as writer`")
        arrays = {"joints_prev": joints_prev, "joints": joints, "object_prev": object_prev}
        arrays["object"] = object
        given = {"velocities_prev": velocities_prev, "velocities": velocities, "targets": targets}
        given[TOUCH_FIELD] = touch
        for k, v in given.items():
            if (v is not None) != (k in self.fields):
                raise InvalidArgumentError(
                    f"append(): {k} is {'missing' if v is None else 'given'} but this writer "
                    f"stores {self.fields}; pass exactly those arrays, or create the writer "
                    f"with the extras= that stores yours (one of {_EXTRAS_CHOICES})"
                )
            if v is not None:
                arrays[k] = v
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
        b = len(arrays["joints"]) if arrays["joints"].ndim == 2 else -1
        for k, v in arrays.items():
            want = (b, *FIELDS[k][0])
            if v.shape != want or b < 0:
                raise InvalidArgumentError(
                    f"append(): {k} has shape {v.shape}; pass ({b if b >= 0 else 'B'}, "
                    f"{FIELDS[k][0][0]}) rows like joints"
                )
            if not np.isfinite(v).all():
                raise InvalidArgumentError(f"append(): {k} contains NaN or inf")
        arrays["episode"] = np.broadcast_to(np.asarray(episode), (b,))
        arrays["step"] = np.asarray(step)
        for k in ("episode", "step"):
            if arrays[k].shape != (b,) or arrays[k].dtype.kind not in "iu":
                raise InvalidArgumentError(
                    f"append(): {k} has shape {arrays[k].shape} and dtype {arrays[k].dtype}; "
                    f"pass ({b},) integers"
                )
        start = 0
        while start < b:
            take = min(b - start, self._chunk - self._nbuf)
            for k, v in arrays.items():
                self._buf[k][self._nbuf : self._nbuf + take] = v[start : start + take]
            self._nbuf += take
            start += take
            if self._nbuf == self._chunk:
                self._flush_buffer(self._nbuf)
                self._mark_durable()

    def _flush_buffer(self, m: int) -> None:
        """Write the first ``m`` buffered rows (whole chunks, except when closing)."""
        if m <= 0:
            return
        f, n = self._file, self._n
        for k in self.fields:
            f[k].resize(n + m, axis=0)
            f[k][n:] = self._buf[k][:m]
            self._buf[k][: self._nbuf - m] = self._buf[k][m : self._nbuf]
        self._n, self._nbuf = n + m, self._nbuf - m

    def _mark_durable(self) -> None:
        """Record the last episode end that is on disk and flush the file."""
        durable = None
        while self._ends and self._ends[0][0] <= self._n:
            durable = self._ends.pop(0)
        if durable is not None:
            self._file.attrs.update(complete_rows=durable[0], complete_episodes=durable[1])
            self._file.flush()

    def end_episode(self) -> None:
        """Mark every row appended so far as one complete episode (cheap: no disk write)."""
        if self._file is None:
            raise RuntimeError("PairWriter is not open; use `with PairWriter(...) as writer`")
        self.completed_rows = self.rows
        self.completed_episodes += 1
        self._ends.append((self.completed_rows, self.completed_episodes))
        if self._nbuf == 0:
            self._mark_durable()

    @property
    def rows(self) -> int:
        """Rows appended so far (including buffered ones)."""
        return self._n + self._nbuf

    def __exit__(self, exc_type, exc, tb) -> None:
        f = self._file
        if f is None:
            return
        if exc_type is not None:
            # keep the partial file for resume=True, with every complete episode written out;
            # if that fails too (e.g. the disk is full), the last recorded state stays valid
            try:
                self._flush_buffer(self.completed_rows - self._n)
                self._mark_durable()
            except Exception:  # the original exception is the one to report
                pass
            finally:
                self._file = None
                f.close()
            return
        try:
            self._flush_buffer(self._nbuf)
            f.attrs.update(complete_rows=self._n, complete_episodes=self.completed_episodes)
        finally:
            self._file = None
            f.close()
        with open(self.partial, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(self.partial, self.path)

    def close(self) -> None:
        """Finish the file and rename it onto ``path``."""
        self.__exit__(None, None, None)


def shuffled_order(
    rows: np.ndarray, block_rows: int, window_blocks: int, rng: np.random.Generator
) -> np.ndarray:
    """A permutation of ``rows`` that is cheap to read from chunked storage.

    Rows are grouped into storage blocks (``row // block_rows``), the block order is shuffled,
    and the rows inside each window of ``window_blocks * block_rows`` consecutive positions are
    permuted. A run of positions within one window then touches at most ``window_blocks + 1``
    blocks. For data smaller than one window this is a uniform permutation.
    """
    rows = np.unique(np.asarray(rows, dtype=np.int64))
    if len(rows) == 0:
        return rows
    blocks = rows // block_rows
    starts = np.flatnonzero(np.r_[True, blocks[1:] != blocks[:-1]])
    groups = np.split(rows, starts[1:])
    order = np.concatenate([groups[i] for i in rng.permutation(len(groups))])
    window = block_rows * window_blocks
    for a in range(0, len(order), window):
        order[a : a + window] = rng.permutation(order[a : a + window])
    return order


def sequence_starts(
    episode: np.ndarray, step: np.ndarray, rows: np.ndarray, length: int
) -> np.ndarray:
    """Sorted rows ``r`` of ``rows`` that start a run of ``length`` consecutive steps of one
    episode, ``r .. r + length - 1``, all in ``rows`` (``episode`` and ``step`` of every row)."""
    if length < 1:
        raise InvalidArgumentError(f"length={length}; pass an int >= 1")
    rows = np.unique(np.asarray(rows, dtype=np.int64))
    if length == 1 or len(rows) == 0:
        return rows
    last = rows + (length - 1)
    ok = last < len(episode)
    r, last = rows[ok], last[ok]
    ok = (episode[last] == episode[r]) & (step[last] - step[r] == length - 1)
    r, last = r[ok], last[ok]
    # every row of the run in `rows`: count members of `rows` inside [r, last]
    inside = np.searchsorted(rows, last, side="right") - np.searchsorted(rows, r)
    return r[inside == length]


def sequence_batches(
    read,
    starts: np.ndarray,
    length: int,
    batch_size: int,
    block_rows: int,
    window_blocks: int,
    rng: np.random.Generator,
    start: int = 0,
) -> Iterator[dict[str, np.ndarray]]:
    """One shuffled epoch of ``(B, length, ...)`` batches of consecutive rows.

    The start rows are put in :func:`shuffled_order`; positions are cut into windows of
    ``window_blocks * block_rows`` (rounded down to whole batches), each window's rows are read
    at once with ``read(sorted_rows) -> {field: (n, ...)}``, and its batches are gathered from
    them (the last batch of the epoch may be smaller). So batch ``k`` depends only on the
    order, ``start`` skips the first ``start`` batches without reading them (exact resume), and
    memory holds about one window.
    """
    if batch_size < 1:
        raise InvalidArgumentError(f"batch_size={batch_size}; pass an int >= 1")
    order = shuffled_order(starts, block_rows, window_blocks, rng)
    window = max(batch_size, (block_rows * window_blocks // batch_size) * batch_size)
    offsets = np.arange(length)
    first = start * batch_size
    for w0 in range((first // window) * window, len(order), window):
        lo = max(w0, first)
        chunk = order[lo : w0 + window]  # (n,) start rows
        uniq = np.unique((chunk[:, None] + offsets).ravel())
        data = read(uniq)
        for a in range(0, len(chunk), batch_size):
            idx = np.searchsorted(uniq, chunk[a : a + batch_size, None] + offsets)  # (B, L)
            yield {k: v[idx] for k, v in data.items()}


class PairDataset:
    """Lazy read-only view of a pair file; arrays are read only when asked for."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            hint = ""
            if partial_path(self.path).is_file():
                hint = (
                    f" (an interrupted run left {partial_path(self.path)}; finish it with "
                    "PairWriter(..., resume=True))"
                )
            raise DatasetError(
                f"pair dataset {self.path} not found{hint}; create it {_how_to_create(self.path)}"
            )
        try:
            self._file: h5py.File | None = h5py.File(self.path, "r")
        except OSError as e:
            raise DatasetError(
                f"pair dataset {self.path} is corrupt, truncated or not HDF5 ({e}); delete it "
                f"and re-create it {_how_to_create(self.path)}"
            ) from e
        self._episode: np.ndarray | None = None
        self._step: np.ndarray | None = None
        try:
            self._validate()
        except BaseException:
            self.close()
            raise

    @classmethod
    def open(cls, path: str | os.PathLike) -> PairDataset:
        """Open and validate ``path``; raises DatasetError if missing, foreign or corrupt."""
        return cls(path)

    def _bad(self, problem: str) -> DatasetError:
        return DatasetError(
            f"pair dataset {self.path} {problem}; re-create it {_how_to_create(self.path)}"
        )

    def _validate(self) -> None:
        f = self._file
        _check_format(f, self._bad)
        try:
            self.metadata = PairMetadata.from_attrs(f.attrs)
        except (KeyError, ValueError, TypeError, InvalidArgumentError) as e:
            raise self._bad(f"has missing or malformed metadata attributes ({e!r})") from e
        self.fields = _stored_fields(f, self._bad)
        self.format_version = int(f.attrs["format_version"])
        n = len(f["episode"])
        bad = [k for k in self.fields if f[k].shape != (n, *FIELDS[k][0])]
        if bad:
            raise self._bad(f"has arrays {bad} whose shapes disagree with {n} rows")
        self._n = n
        self.block_rows = int(f["episode"].chunks[0]) if f["episode"].chunks else max(n, 1)

    def _require_open(self) -> h5py.File:
        if self._file is None:
            raise DatasetError(f"pair dataset {self.path} is closed; reopen it with .open(path)")
        return self._file

    def __enter__(self) -> PairDataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the HDF5 file (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        state = "closed" if self._file is None else f"{self._n} rows"
        return f"PairDataset({str(self.path)!r}, {state})"

    @property
    def has_extras(self) -> bool:
        """Whether the file holds joint velocities and actuator targets (:data:`EXTRA_FIELDS`)."""
        return EXTRA_FIELDS[0] in self.fields

    @property
    def has_touch(self) -> bool:
        """Whether the file holds the touch sensors (:data:`TOUCH_FIELD`)."""
        return TOUCH_FIELD in self.fields

    @property
    def episode_ids(self) -> np.ndarray:
        """(N,) int64 episode id of every row (read once, then cached)."""
        if self._episode is None:
            self._episode = self._read_field("episode", slice(0, self._n))
        return self._episode

    @property
    def episodes(self) -> np.ndarray:
        """Sorted unique episode ids."""
        return np.unique(self.episode_ids)

    def split_by_episode(
        self, val_fraction: float = 0.1, seed: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Row indices ``(train_rows, val_rows)`` (sorted int64) with whole episodes held out.

        ``round(val_fraction * n_episodes)`` episodes, at least one when ``val_fraction > 0``
        and there are two or more, are chosen at random with ``seed``.
        """
        if not 0.0 <= val_fraction < 1.0:
            raise InvalidArgumentError(f"val_fraction={val_fraction}; pass a value in [0, 1)")
        eps = self.episodes
        n_val = int(round(val_fraction * len(eps)))
        if val_fraction > 0 and len(eps) >= 2:
            n_val = min(max(n_val, 1), len(eps) - 1)
        val_eps = np.random.default_rng(seed).choice(eps, size=n_val, replace=False)
        is_val = np.isin(self.episode_ids, val_eps)
        return np.flatnonzero(~is_val).astype(np.int64), np.flatnonzero(is_val).astype(np.int64)

    def _read_field(self, name: str, index) -> np.ndarray:
        f = self._require_open()
        try:
            return f[name][index]
        except (OSError, ValueError, KeyError) as e:
            raise DatasetError(
                f"reading {name} from pair dataset {self.path} failed ({e}): the file is corrupt "
                f"(checksum mismatch or truncation); re-create it {_how_to_create(self.path)}"
            ) from e

    def read(
        self, rows: slice | np.ndarray | None = None, fields: tuple[str, ...] | None = None
    ) -> dict[str, np.ndarray]:
        """Arrays of the given rows (all if None), in the given order: ``fields`` (default
        every stored field).

        Index arrays are read chunk by chunk (one contiguous slice per storage block touched),
        which is far faster than HDF5 point selection.
        """
        names = self.fields if fields is None else tuple(fields)
        unknown = [k for k in names if k not in self.fields]
        if unknown:
            hint = " (a format-1 file: re-collect it)" if set(unknown) & set(EXTRA_FIELDS) else ""
            raise InvalidArgumentError(
                f"pair dataset {self.path} has no {unknown}{hint}; it holds {self.fields}"
            )
        if rows is None:
            rows = slice(0, self._n)
        if isinstance(rows, slice):
            return {k: self._read_field(k, rows) for k in names}
        rows = np.asarray(rows)
        if rows.ndim != 1 or (rows.size and rows.dtype.kind not in "iu"):
            raise InvalidArgumentError(f"rows must be a slice or a 1-D int array, got {rows.shape}")
        rows = rows.astype(np.int64)
        if rows.size and (rows.min() < 0 or rows.max() >= self._n):
            raise InvalidArgumentError(f"rows out of range for a dataset of {self._n} rows")
        uniq, inverse = np.unique(rows, return_inverse=True)
        blocks = uniq // self.block_rows
        starts = np.flatnonzero(np.r_[True, blocks[1:] != blocks[:-1]]) if uniq.size else []
        bounds = list(starts) + [len(uniq)]
        out = {}
        for k in names:
            shape, dtype = FIELDS[k]
            vals = np.empty((len(uniq), *shape), dtype=dtype)
            for a, b in zip(bounds[:-1], bounds[1:], strict=True):
                lo, hi = uniq[a], uniq[b - 1] + 1
                vals[a:b] = self._read_field(k, slice(lo, hi))[uniq[a:b] - lo]
            out[k] = vals[inverse]
        return out

    def sequences(
        self,
        rows: np.ndarray,
        length: int,
        batch_size: int,
        rng: np.random.Generator,
        *,
        window_blocks: int = 4,
        start: int = 0,
        fields: tuple[str, ...] | None = None,
    ) -> Iterator[dict[str, np.ndarray]]:
        """One shuffled epoch of ``(B, length, ...)`` batches of ``length`` consecutive steps of
        one episode from ``rows`` (:func:`sequence_batches`), reading ``fields`` (all stored
        fields by default) one window at a time."""
        starts = sequence_starts(self.episode_ids, self.steps, rows, length)
        names = self.fields if fields is None else tuple(fields)

        def read(r: np.ndarray) -> dict[str, np.ndarray]:
            return self.read(r, fields=names)

        yield from sequence_batches(read, starts, length, batch_size, self.block_rows,
                                    window_blocks, rng, start)  # fmt: skip

    @property
    def steps(self) -> np.ndarray:
        """(N,) int32 step index of every row (read once, then cached)."""
        if self._step is None:
            self._step = self._read_field("step", slice(0, self._n))
        return self._step

    def batches(
        self,
        rows: np.ndarray,
        batch_size: int,
        rng: np.random.Generator,
        *,
        window_blocks: int = 4,
        start: int = 0,
    ) -> Iterator[dict[str, np.ndarray]]:
        """One shuffled epoch over ``rows`` in mini-batches (the last one may be smaller).

        The order is :func:`shuffled_order` (shuffled storage blocks, rows permuted within
        windows of ``window_blocks`` blocks), so memory holds about one window
        (``window_blocks * block_rows`` rows) and each block is decompressed once per epoch.
        ``start`` skips the first ``start`` batches without reading them (for exact resume).
        """
        if batch_size < 1:
            raise InvalidArgumentError(f"batch_size={batch_size}; pass an int >= 1")
        order = shuffled_order(rows, self.block_rows, window_blocks, rng)
        window = self.block_rows * window_blocks
        pos = start * batch_size
        carry: dict[str, np.ndarray] | None = None
        while pos < len(order):
            end = min((pos // window + 1) * window, len(order))
            data = self.read(order[pos:end])
            if carry is not None:
                data = {k: np.concatenate([carry[k], data[k]]) for k in data}
            m = len(data["episode"])
            full = m if end == len(order) else (m // batch_size) * batch_size
            for a in range(0, full, batch_size):
                yield {k: v[a : a + batch_size] for k, v in data.items()}
            carry = {k: v[full:] for k, v in data.items()} if full < m else None
            pos = end
