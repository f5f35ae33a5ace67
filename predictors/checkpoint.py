"""Versioned, atomic, validated model files (``.npz`` with a JSON header).

A checkpoint holds a JSON header (``format``, ``kind``, ``version``, ``config``) and named numpy
arrays. It is written to a temporary file and renamed, so an interrupted save leaves the previous
file. Loading checks the file exists, is a readable archive (zip CRCs catch corrupt bytes), and
has the expected format, kind and version; each failure raises :class:`CheckpointError` naming
the file and the fix.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from kopt_gym.errors import CheckpointError
from kopt_gym.io import atomic_path

__all__ = ["CHECKPOINT_FORMAT", "save_checkpoint", "load_checkpoint", "check_header"]

CHECKPOINT_FORMAT = "kopt_gym.checkpoint"


def save_checkpoint(
    path: str | os.PathLike,
    kind: str,
    version: int,
    config: dict[str, Any],
    arrays: dict[str, np.ndarray],
) -> Path:
    """Write ``config`` (JSON-serialisable) and ``arrays`` atomically to ``path``."""
    header = {"format": CHECKPOINT_FORMAT, "kind": kind, "version": version, "config": config}
    payload = {f"array/{k}": np.asarray(v) for k, v in arrays.items()}
    payload["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    path = Path(path)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **payload)
    return path


def load_checkpoint(
    path: str | os.PathLike, kind: str, version: int | tuple[int, ...]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a checkpoint written by :func:`save_checkpoint`: ``(config, arrays)``; ``version``
    is the one version read, or a tuple of the versions read."""
    path = Path(path)
    fix = f"re-create it by fitting the {kind} predictor and calling save()"
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found; {fix}")
    try:
        with np.load(path, allow_pickle=False) as archive:
            header = json.loads(bytes(archive["header"]).decode())
            arrays = {
                name.removeprefix("array/"): archive[name]
                for name in archive.files
                if name.startswith("array/")
            }
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, UnicodeDecodeError) as exc:
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated ({exc}); {fix}") from exc
    check_header(path, header, CHECKPOINT_FORMAT, kind, version, fix)
    return header["config"], arrays


def check_header(
    path: Path, header: Any, fmt: str, kind: str, version: int | tuple[int, ...], fix: str
) -> None:
    """Raise :class:`CheckpointError` unless ``header`` has this format, kind and version."""
    if not isinstance(header, dict) or header.get("format") != fmt:
        raise CheckpointError(f"{path} is not a kopt-gym checkpoint ({fmt}); {fix}")
    if header.get("kind") != kind:
        raise CheckpointError(
            f"{path} holds a {header.get('kind')!r} model, not {kind!r}; load it with that "
            "predictor's load()"
        )
    versions = version if isinstance(version, tuple) else (version,)
    if header.get("version") not in versions:
        readable = " or ".join(map(str, versions))
        raise CheckpointError(
            f"{path} has {kind} checkpoint version {header.get('version')}, this code reads "
            f"version {readable}; {fix}"
        )
