"""On-disk trajectory dataset of manipulation episodes (HDF5, format ``kopt_gym.trajectories``).

Poses are ``[qw qx qy qz x y z]`` in the world frame (positions in m). Trajectories are ragged
(T differs), so per-step arrays are concatenated along time; trajectory ``i`` owns rows
``offsets[i]:offsets[i + 1]``. N = total steps, M = number of trajectories.

The manipulator is one finger (push: ``finger_pose`` ``(N, 7)``, format_version 1, as written
by every kopt_gym before K-link support) or K contact links (lift: ``(N, K, 7)``, one pose per
link, format_version 2; the dataset's ``n_links`` attribute holds K). A file holds one layout.

=================================  ==========  =======  ==============================
path                               shape       dtype    meaning
=================================  ==========  =======  ==============================
``/steps/finger_pose``             (N, 7)      float64  finger pose, m; or (N, K, 7): K links
``/steps/object_pose``             (N, 7)      float64  true object pose, m
``/steps/tracked_object_pose``     (N, 7)      float64  visual-tracker object pose, m
``/steps/contact``                 (N,)        bool     any finger/link-object contact
``/trajectories/offsets``          (M + 1,)    int64    row offsets; [0] = 0, [M] = N
``/trajectories/object_name``      (M,)        str      vlen utf-8 object name
``/trajectories/seed``             (M,)        int64    env reset seed
``/trajectories/terminated``       (M,)        bool     object left the table early
``/trajectories/physics/<key>``    (M, ...)    float64  e.g. mass (kg), friction, com (m)
=================================  ==========  =======  ==============================

Root attributes: ``format`` = "kopt_gym.trajectories", ``format_version`` = 1 (one finger) or 2
(K links), ``n_links`` = K (version 2 only), ``env_id``,
``env_version``, ``env_kwargs`` (JSON), ``dt`` (s), ``created`` (ISO 8601), ``extra`` (JSON).

Every dataset is chunked and resizable with the fletcher32 checksum filter and optional gzip/lzf
compression, except ``object_name``: HDF5 allows no filters on variable-length strings. A changed
byte in a chunk raises DatasetError on read (Fletcher-32 catches any single-byte change, not every
multi-byte one). Files are written to a temporary file and renamed on success, so ``path`` is
either absent, the previous file, or complete.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import json
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from kopt_gym.errors import DatasetError, InvalidArgumentError
from kopt_gym.io import atomic_path

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "POSE_FIELDS",
    "STEP_FIELDS",
    "DatasetMetadata",
    "Trajectory",
    "TrajectoryDataset",
    "TrajectoryWriter",
    "write_trajectories",
]

FORMAT = "kopt_gym.trajectories"
FORMAT_VERSION = 2  # the newest; one-finger files are still written as version 1 (see above)
_ONE_FINGER_VERSION = 1
POSE_FIELDS = ("finger_pose", "object_pose", "tracked_object_pose")
STEP_FIELDS = (*POSE_FIELDS, "contact")
_TRAJ_FIELDS = ("offsets", "object_name", "seed", "terminated")
_COMPRESSIONS = ("lzf", "gzip", None)


def _package_version() -> str:
    try:
        return importlib.metadata.version("kopt-gym")
    except importlib.metadata.PackageNotFoundError:
        return "0.0.0+unknown"  # same fallback as kopt_gym.__version__


def _how_to_create(path: Path) -> str:
    return f"with `python scripts/collect.py --out {path.with_suffix('')}`"


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One episode of T steps. Poses (T, 7) ``[qw qx qy qz x y z]``, world frame, m.

    ``finger_pose`` is ``(T, 7)`` for one finger (push) or ``(T, K, 7)`` for K contact links
    (e.g. the finger links of a hand); it is stored as given, and :attr:`link_poses` is always
    ``(T, K, 7)``. ``contact`` is true where any finger or link touches the object.
    ``physics`` maps a name to a float or small float array (mass kg, friction, com m, ...).
    """

    finger_pose: np.ndarray  # (T, 7) one finger, or (T, K, 7) K links
    object_pose: np.ndarray  # (T, 7) true
    tracked_object_pose: np.ndarray  # (T, 7) from the simulated visual tracker
    contact: np.ndarray  # (T,) bool
    object_name: str
    physics: Mapping[str, float | np.ndarray] = field(default_factory=dict)
    seed: int = 0
    terminated: bool = False

    def __post_init__(self) -> None:
        t = None
        for name in POSE_FIELDS:
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if name == "finger_pose":
                if a.ndim not in (2, 3) or a.shape[-1] != 7 or len(a) == 0 or 0 in a.shape:
                    raise InvalidArgumentError(
                        f"Trajectory.finger_pose has shape {a.shape}; pass a (T, 7) array (one "
                        "finger) or a (T, K, 7) array (K contact links) with T >= 1 and K >= 1 "
                        "of [qw qx qy qz x y z] poses"
                    )
            elif a.ndim != 2 or a.shape[-1] != 7 or len(a) == 0:
                raise InvalidArgumentError(
                    f"Trajectory.{name} has shape {a.shape}; pass a (T, 7) array with T >= 1 of "
                    "[qw qx qy qz x y z] poses"
                )
            if t is not None and len(a) != t:
                raise InvalidArgumentError(
                    f"Trajectory.{name} has {len(a)} steps but finger_pose has {t}; "
                    "pass per-step arrays of the same length T"
                )
            if not np.isfinite(a).all():
                raise InvalidArgumentError(
                    f"Trajectory.{name} contains NaN or inf; drop or repair those steps"
                )
            t = len(a)
            object.__setattr__(self, name, a)
        contact = np.asarray(self.contact)
        is_bool = contact.dtype.kind == "b" or (
            contact.dtype.kind in "iu" and np.isin(contact, (0, 1)).all()
        )
        if contact.shape != (t,) or not is_bool:
            raise InvalidArgumentError(
                f"Trajectory.contact has shape {contact.shape} and dtype {contact.dtype}; "
                f"pass a ({t},) bool array"
            )
        object.__setattr__(self, "contact", contact.astype(bool, copy=False))
        if not isinstance(self.object_name, str) or not self.object_name:
            raise InvalidArgumentError(
                f"Trajectory.object_name is {self.object_name!r}; pass a non-empty str"
            )
        physics = {}
        for key, value in dict(self.physics).items():
            v = np.asarray(value, dtype=np.float64)
            if not isinstance(key, str) or not key or "/" in key or key == ".":
                raise InvalidArgumentError(
                    f"physics key {key!r} is not a valid name; use a non-empty str without '/'"
                )
            if not np.isfinite(v).all():
                raise InvalidArgumentError(f"physics[{key!r}] = {value!r} is not finite")
            physics[key] = float(v) if v.ndim == 0 else v
        object.__setattr__(self, "physics", physics)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise InvalidArgumentError(f"Trajectory.seed is {self.seed!r}; pass an int")
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "terminated", bool(self.terminated))

    def __len__(self) -> int:
        return len(self.finger_pose)

    @property
    def n_links(self) -> int:
        """K, the number of contact links (1 for a ``(T, 7)`` finger)."""
        return 1 if self.finger_pose.ndim == 2 else self.finger_pose.shape[1]

    @property
    def link_poses(self) -> np.ndarray:
        """``(T, K, 7)`` view of ``finger_pose`` (``(T, 1, 7)`` for one finger)."""
        return self.finger_pose[:, None] if self.finger_pose.ndim == 2 else self.finger_pose


@dataclass(frozen=True)
class DatasetMetadata:
    """Dataset-wide metadata; ``env_kwargs`` and ``extra`` must be JSON-serialisable."""

    env_id: str
    env_version: str = field(default_factory=_package_version)
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    dt: float = 1.0 / 30.0  # s between steps
    created: str = field(
        default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds")
    )
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise InvalidArgumentError(f"DatasetMetadata.dt = {self.dt!r}; pass a step in s > 0")
        for name in ("env_kwargs", "extra"):
            try:
                json.dumps(dict(getattr(self, name)))
            except (TypeError, ValueError) as e:
                raise InvalidArgumentError(
                    f"DatasetMetadata.{name} is not JSON-serialisable ({e}); "
                    "pass only str/int/float/bool/None/list/dict values"
                ) from e


class TrajectoryWriter:
    """Append trajectories to a new dataset; ``path`` appears only when the ``with`` succeeds.

    ``compression`` is "lzf" (fast, default), "gzip" (``compression_opts`` = level 0-9) or None.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        metadata: DatasetMetadata,
        *,
        compression: str | None = "lzf",
        compression_opts: int | None = None,
        chunk_steps: int = 4096,
    ) -> None:
        if compression not in _COMPRESSIONS:
            raise InvalidArgumentError(
                f"compression={compression!r} is unknown; use one of {_COMPRESSIONS}"
            )
        if chunk_steps < 1:
            raise InvalidArgumentError(f"chunk_steps={chunk_steps}; pass an int >= 1")
        self.path, self.metadata = Path(path), metadata
        self._filters = dict(
            fletcher32=True, compression=compression, compression_opts=compression_opts
        )
        self._chunk = int(chunk_steps)
        self._stack: contextlib.ExitStack | None = None
        self._file: h5py.File | None = None
        self._physics_shapes: dict[str, tuple[int, ...]] | None = None
        self._finger_shape: tuple[int, ...] | None = None  # (7,) or (K, 7), fixed by the first
        self._m = self._n = 0  # trajectories and steps written so far

    def _create(self, group: h5py.Group, name: str, shape: tuple, dtype, chunk: int) -> None:
        filters = {} if h5py.check_string_dtype(np.dtype(dtype)) else self._filters
        group.create_dataset(
            name,
            shape=shape,
            maxshape=(None, *shape[1:]),
            dtype=dtype,
            chunks=(chunk, *shape[1:]),
            **filters,
        )

    def __enter__(self) -> TrajectoryWriter:
        if self._file is not None:
            raise RuntimeError(f"TrajectoryWriter for {self.path} is already open")
        self._physics_shapes, self._finger_shape, self._m, self._n = None, None, 0, 0
        with contextlib.ExitStack() as stack:
            tmp = stack.enter_context(atomic_path(self.path, ".h5"))
            f = self._file = stack.enter_context(h5py.File(tmp, "w"))
            md = self.metadata
            f.attrs.update(
                format=FORMAT,
                format_version=_ONE_FINGER_VERSION,
                env_id=md.env_id,
                env_version=md.env_version,
                env_kwargs=json.dumps(dict(md.env_kwargs)),
                dt=float(md.dt),
                created=md.created,
                extra=json.dumps(dict(md.extra)),
            )
            for name in POSE_FIELDS:  # finger_pose becomes (0, K, 7) at a K-link append
                self._create(f.require_group("steps"), name, (0, 7), np.float64, self._chunk)
            self._create(f["steps"], "contact", (0,), np.bool_, self._chunk)
            tr = f.create_group("trajectories")
            self._create(tr, "offsets", (1,), np.int64, 1024)
            self._create(tr, "object_name", (0,), h5py.string_dtype("utf-8"), 1024)
            self._create(tr, "seed", (0,), np.int64, 1024)
            self._create(tr, "terminated", (0,), np.bool_, 1024)
            tr.create_group("physics")
            self._stack = stack.pop_all()
        return self

    def append(self, traj: Trajectory) -> None:
        """Write one trajectory to the end of the file (resizes every dataset)."""
        if self._file is None:
            raise RuntimeError("TrajectoryWriter is not open; use `with TrajectoryWriter(..) as w`")
        if not isinstance(traj, Trajectory):
            raise InvalidArgumentError(f"append() got {type(traj).__name__}; pass a Trajectory")
        self._set_finger_layout(traj)
        shapes = {k: np.shape(v) for k, v in traj.physics.items()}
        phys = self._file["trajectories/physics"]
        if self._physics_shapes is None:
            self._physics_shapes = shapes
            for k, s in shapes.items():
                self._create(phys, k, (0, *s), np.float64, 1024)
        elif shapes != self._physics_shapes:
            raise InvalidArgumentError(
                f"trajectory {self._m} has physics {shapes} (key: shape) but the file's "
                f"trajectories have {self._physics_shapes}; use the same keys and shapes for all"
            )
        m, n, t = self._m, self._n, len(traj)
        steps, tr = self._file["steps"], self._file["trajectories"]
        for name in STEP_FIELDS:
            steps[name].resize(n + t, axis=0)
            steps[name][n:] = getattr(traj, name)
        tr["offsets"].resize(m + 2, axis=0)
        tr["offsets"][m + 1] = n + t
        values = {"object_name": traj.object_name, "seed": traj.seed, "terminated": traj.terminated}
        values.update({f"physics/{k}": v for k, v in traj.physics.items()})
        for name, value in values.items():
            tr[name].resize(m + 1, axis=0)
            tr[name][m] = value
        self._m, self._n = m + 1, n + t

    def _set_finger_layout(self, traj: Trajectory) -> None:
        """Fix the file's finger layout at the first trajectory: ``(N, 7)`` (version 1, as
        before K-link support) or ``(N, K, 7)`` (version 2); later ones must match it."""
        shape = traj.finger_pose.shape[1:]
        if self._finger_shape is None:
            self._finger_shape = shape
            if len(shape) == 2:
                steps = self._file["steps"]
                del steps["finger_pose"]  # empty (0, 7): recreate as (0, K, 7)
                self._create(steps, "finger_pose", (0, *shape), np.float64, self._chunk)
                self._file.attrs.update(format_version=FORMAT_VERSION, n_links=shape[0])
        elif shape != self._finger_shape:
            have = "(T, 7)" if len(self._finger_shape) == 1 else f"(T, {self._finger_shape[0]}, 7)"
            got = "(T, 7)" if len(shape) == 1 else f"(T, {shape[0]}, 7)"
            raise InvalidArgumentError(
                f"trajectory {self._m} has finger_pose {got} but the file's trajectories have "
                f"{have}; write trajectories with the same number of links to one file"
            )

    def __exit__(self, exc_type, exc, tb) -> None:
        stack, self._stack, self._file = self._stack, None, None
        if stack is not None:
            stack.__exit__(exc_type, exc, tb)

    def close(self) -> None:
        """Finish the file and rename it onto ``path``."""
        self.__exit__(None, None, None)


def write_trajectories(
    path: str | os.PathLike,
    trajectories: Iterable[Trajectory],
    metadata: DatasetMetadata,
    **kwargs: Any,
) -> Path:
    """Write ``trajectories`` to ``path`` atomically; ``kwargs`` go to TrajectoryWriter."""
    with TrajectoryWriter(path, metadata, **kwargs) as writer:
        for traj in trajectories:
            writer.append(traj)
    return Path(path)


class TrajectoryDataset:
    """Lazy read-only view of a dataset file; ``ds[i]`` reads only trajectory ``i``."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise DatasetError(
                f"dataset file {self.path} not found; create it {_how_to_create(self.path)}"
            )
        try:
            self._file: h5py.File | None = h5py.File(self.path, "r")
        except OSError as e:
            raise DatasetError(
                f"dataset file {self.path} is corrupt or truncated ({e}); delete it and "
                f"re-create it {_how_to_create(self.path)}"
            ) from e
        try:
            with self._reading():
                self._validate()
        except BaseException:
            self.close()
            raise

    @classmethod
    def open(cls, path: str | os.PathLike) -> TrajectoryDataset:
        """Open and validate ``path``; raises DatasetError if missing, foreign or corrupt."""
        return cls(path)

    @contextlib.contextmanager
    def _reading(self) -> Iterator[None]:
        if self._file is None:
            raise DatasetError(f"dataset {self.path} is closed; reopen it with .open(path)")
        try:
            yield
        except (OSError, KeyError, InvalidArgumentError) as e:
            if isinstance(e, DatasetError):
                raise
            raise DatasetError(
                f"reading dataset file {self.path} failed ({e}): the file is corrupt (checksum "
                f"mismatch, truncation or invalid values); re-create it {_how_to_create(self.path)}"
            ) from e

    def _bad(self, problem: str) -> DatasetError:
        return DatasetError(
            f"dataset file {self.path} {problem}; re-create it {_how_to_create(self.path)}"
        )

    def _validate(self) -> None:
        f, a = self._file, self._file.attrs
        if a.get("format") != FORMAT:
            raise self._bad(f"has format attribute {a.get('format')!r}, not {FORMAT!r}")
        version = a.get("format_version")
        if np.ndim(version) != 0 or version not in (_ONE_FINGER_VERSION, FORMAT_VERSION):
            raise self._bad(
                f"has format_version {version} but this kopt_gym reads only "
                f"format_version {_ONE_FINGER_VERSION} (one finger) and format_version "
                f"{FORMAT_VERSION} (K links) (written by kopt_gym {a.get('env_version')!r})"
            )
        self.format_version = int(version)
        try:
            self.metadata = DatasetMetadata(
                env_id=str(a["env_id"]),
                env_version=str(a["env_version"]),
                env_kwargs=json.loads(a["env_kwargs"]),
                dt=float(a["dt"]),
                created=str(a["created"]),
                extra=json.loads(a["extra"]),
            )
        except (KeyError, ValueError, TypeError) as e:
            raise self._bad(f"has missing or malformed metadata attributes ({e!r})") from e
        missing = [
            p
            for p in (
                *(f"steps/{s}" for s in STEP_FIELDS),
                *(f"trajectories/{s}" for s in _TRAJ_FIELDS),
                "trajectories/physics",
            )
            if p not in f
        ]
        if missing:
            raise self._bad(f"lacks {missing}")
        self._steps, self._tr = f["steps"], f["trajectories"]
        self._phys = self._tr["physics"]
        self._offsets = self._tr["offsets"][()]  # (M + 1,)
        n, m = len(self._steps["finger_pose"]), len(self._offsets) - 1
        if (
            self._offsets.ndim != 1
            or m < 0
            or self._offsets[0] != 0
            or self._offsets[-1] != n
            or (np.diff(self._offsets) < 1).any()
        ):
            raise self._bad(f"has offsets inconsistent with {n} steps")
        if self.format_version == _ONE_FINGER_VERSION:
            self.n_links, finger_shape = 1, (n, 7)
        else:
            k = a.get("n_links")
            if np.ndim(k) != 0 or not isinstance(k, int | np.integer) or k < 1:
                raise self._bad(f"has format_version 2 but n_links attribute {k!r}, not an int")
            self.n_links, finger_shape = int(k), (n, int(k), 7)
        expected = {s: (n, 7) if s in POSE_FIELDS else (n,) for s in STEP_FIELDS}
        expected["finger_pose"] = finger_shape
        bad = [f"steps/{s}" for s in STEP_FIELDS if self._steps[s].shape != expected[s]] + [
            f"trajectories/{s}"
            for s in (*_TRAJ_FIELDS[1:], *(f"physics/{k}" for k in self._phys))
            if self._tr[s].shape[:1] != (m,)
        ]
        if bad:
            raise self._bad(
                f"has arrays {bad} whose shapes disagree with {n} steps in {m} trajectories"
            )

    def __enter__(self) -> TrajectoryDataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the HDF5 file (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __len__(self) -> int:
        return len(self._offsets) - 1

    @property
    def lengths(self) -> np.ndarray:
        """(M,) int64 number of steps of each trajectory."""
        return np.diff(self._offsets)

    @property
    def physics_keys(self) -> tuple[str, ...]:
        """Names of the per-trajectory physics parameters (same for every trajectory)."""
        with self._reading():
            return tuple(self._phys)

    @property
    def object_names(self) -> list[str]:
        """(M,) object name of each trajectory."""
        with self._reading():
            return list(self._tr["object_name"].asstr()[()])

    def __getitem__(self, i: int) -> Trajectory:
        if not isinstance(i, int | np.integer):
            raise TypeError(f"index must be an int, not {type(i).__name__}; use select() for lists")
        m = len(self)
        if not -m <= i < m:
            raise IndexError(f"trajectory index {i} out of range for {m} trajectories")
        i = int(i) % m
        a, b = self._offsets[i], self._offsets[i + 1]
        with self._reading():
            steps = {s: self._steps[s][a:b] for s in STEP_FIELDS}
            physics = {k: self._phys[k][i] for k in self._phys}
            return Trajectory(
                **steps,
                object_name=self._tr["object_name"].asstr()[i],
                physics=physics,
                seed=int(self._tr["seed"][i]),
                terminated=bool(self._tr["terminated"][i]),
            )

    def __iter__(self) -> Iterator[Trajectory]:
        for i in range(len(self)):
            yield self[i]

    def select(self, indices: Iterable[int]) -> list[Trajectory]:
        """The trajectories at ``indices``, each read by its own slice."""
        return [self[i] for i in indices]

    def column(self, name: str) -> np.ndarray:
        """Concatenated per-step array ``name`` over all trajectories: (N, 7), (N,), or
        ``(N, K, 7)`` for ``finger_pose`` of a K-link file."""
        if name not in STEP_FIELDS:
            raise InvalidArgumentError(f"unknown column {name!r}; use one of {STEP_FIELDS}")
        with self._reading():
            return self._steps[name][()]

    def __repr__(self) -> str:
        state = "closed" if self._file is None else f"{len(self)} trajectories"
        return f"TrajectoryDataset({str(self.path)!r}, {state})"
