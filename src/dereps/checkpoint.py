"""Checksummed checkpoints: named arrays plus JSON metadata, with a SHA-256.

Written atomically by :mod:`dereps.atomic` (which also provides
:func:`atomic_write_bytes`, :func:`atomic_write_text` and :func:`npz_bytes`,
re-exported here).  A corrupted or truncated checkpoint is detected on load,
and the previous good checkpoint (``*.prev.npz``) is kept beside it.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dereps.atomic import atomic_write_bytes, atomic_write_text, npz_bytes
from dereps.errors import CheckpointError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "save_checkpoint",
    "load_checkpoint",
    "npz_bytes",
    "previous_path",
]


def _digest(arrays: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def previous_path(path: str | Path) -> Path:
    """Where :func:`save_checkpoint` keeps the previous checkpoint of ``path``."""
    path = Path(path)
    return path.with_name(path.stem + ".prev" + path.suffix)


def _keep_as_previous(path: Path, prev: Path) -> None:
    """Make ``prev`` a copy of ``path`` without ever leaving ``path`` missing.

    A hard link to a temporary name renamed over ``prev`` (no copy; atomic);
    where hard links are not supported, an atomic copy.
    """
    tmp = prev.with_name(f".{prev.name}.{os.getpid()}.link")
    try:
        tmp.unlink(missing_ok=True)
        os.link(path, tmp)
        os.replace(tmp, prev)
    except OSError:
        tmp.unlink(missing_ok=True)
        atomic_write_bytes(prev, path.read_bytes())


def save_checkpoint(path: str | Path, arrays: Mapping[str, Any], meta: Mapping[str, Any]) -> Path:
    """Save a checkpoint: named arrays plus JSON metadata, with a SHA-256.

    The current file at ``path`` (if any, and valid) is first kept as
    ``<stem>.prev.npz``; an invalid one never replaces a valid previous one.
    At every instant ``path`` holds a complete checkpoint (the old or the
    new one), so a process killed at any point loses at most the update it
    was writing.
    """
    path = Path(path)
    data = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in data.items():
        if k.startswith("__"):
            raise CheckpointError(f"checkpoint array name {k!r} is reserved")
        if v.dtype == object:
            raise CheckpointError(f"checkpoint array {k!r} has object dtype")
    data["__meta__"] = np.array(json.dumps(dict(meta), sort_keys=True))
    data["__sha256__"] = np.array(_digest(data))
    blob = npz_bytes(data)  # serialise before touching any file
    if path.exists():
        try:
            load_checkpoint(path)
        except CheckpointError:
            pass  # never replace a good previous checkpoint by a bad one
        else:
            _keep_as_previous(path, previous_path(path))
    return atomic_write_bytes(path, blob)


def load_checkpoint(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Load and verify a checkpoint written by :func:`save_checkpoint`.

    Raises
    ------
    CheckpointError
        Missing, unreadable, truncated, or checksum mismatch.
    """
    from dereps.readers import load_npz

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        if path.is_file():
            with open(path, "rb") as f:
                magic = f.read(4)
            if magic != b"PK\x03\x04":  # numpy would guess at pickle and suggest allow_pickle
                raise ValueError("not an .npz archive (no zip header)")
        # the checked loader: regular files only, a size cap, headers checked before allocation
        data = load_npz(path, error=CheckpointError, what="checkpoint")
    except (OSError, ValueError, CheckpointError) as exc:
        text = " ".join(str(exc).split()) or type(exc).__name__
        text = text.removeprefix(f"{path}: ")
        raise CheckpointError(f"checkpoint {path} is unreadable or truncated ({text})") from None
    if "__sha256__" not in data or "__meta__" not in data:
        raise CheckpointError(f"checkpoint {path} has no checksum")
    want = str(data.pop("__sha256__"))
    if _digest(data) != want:
        raise CheckpointError(f"checkpoint {path} is corrupted (checksum mismatch)")
    try:
        meta = json.loads(str(data.pop("__meta__")))
    except ValueError as exc:  # pragma: no cover - the checksum covers the metadata
        raise CheckpointError(f"checkpoint {path} has unreadable metadata ({exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint {path} has unreadable metadata")
    return data, meta
