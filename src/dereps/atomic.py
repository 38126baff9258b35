"""Atomic writes: every file (and CSV directory) dereps writes goes through here.

A file is written to a temporary sibling (``.NAME.XXXXXXXX.tmp`` in the same
directory), flushed, ``fsync``-ed and renamed over the target, so a killed
process, a full disk or a crash of the writing library leaves either the old
file or the new one, never half of one, and no temporary (it is removed on
any exception; one left by a SIGKILL matches :func:`is_temporary` and is
removed by the next run).

:func:`npz_bytes` is the one ``.npz`` writer: pickle-free (object arrays are
refused) and byte-for-byte deterministic.  :func:`replace_dir` swaps a
directory into place in one step (Linux ``renameat2(RENAME_EXCHANGE)``), so a
replaced CSV demonstration set is never missing from its path.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import io
import os
import re
import secrets
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dereps.errors import InvalidInputError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_path",
    "atomic_savefig",
    "npz_bytes",
    "replace_dir",
    "is_temporary",
    "temporary_target",
    "remove_temporaries",
    "fsync_dir",
    "temporary_dir",
]


def _file_mode() -> int:
    """``0o666`` minus the process umask: what ``open(path, "w")`` would give."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_MODE = _file_mode()

#: Names of the temporaries this module creates (``.NAME.RANDOM.tmp`` / ``.tmpdir`` / ``.old``).
_TEMP_NAME = re.compile(r"\.(.+)\.[A-Za-z0-9_]+\.(tmp|tmpdir|old|link)(\.[A-Za-z0-9]{1,8})?")


def temporary_target(name: str) -> str | None:
    """The file a temporary named ``name`` was to replace, or None if it is no temporary.

    A process killed while writing leaves its temporary; the next run
    removes those of the files it owns.
    """
    m = _TEMP_NAME.fullmatch(name)
    return m.group(1) if m else None


def remove_temporaries(directory: Path, owns: Callable[[str], bool]) -> None:
    """Delete the temporaries in ``directory`` of the files ``owns`` names (links not followed)."""
    if not directory.is_dir() or directory.is_symlink():
        return
    for f in directory.iterdir():
        target = temporary_target(f.name)
        if target is not None and owns(target):
            f.unlink(missing_ok=True)


def is_temporary(name: str) -> bool:
    """Whether ``name`` is a temporary left by a writer of this module that was killed."""
    return temporary_target(name) is not None


def fsync_dir(path: Path) -> None:
    """Make the entries of directory ``path`` durable (best effort: not every system allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path, *, keep_suffix: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is fsync-ed and renamed over ``path``.

    For writers that insist on a file name (ffmpeg).  On any exception (a
    full disk, an interrupt) the temporary is removed and ``path`` keeps its
    previous content.  ``keep_suffix`` ends the temporary's name with
    ``path``'s suffix, for writers that choose the format by it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = ".tmp" + (path.suffix if keep_suffix else "")
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fchmod(fd, _MODE)  # mkstemp creates 0600; results are meant to be shared
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_savefig(fig: Any, path: str | Path, **kwargs: Any) -> Path:
    """``fig.savefig(path, **kwargs)`` (matplotlib), atomically; the format is ``path``'s suffix."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".").lower() or "png", **kwargs)
    return atomic_write_bytes(path, buf.getvalue())


def npz_bytes(arrays: Mapping[str, Any]) -> bytes:
    """The bytes of an ``.npz`` of ``arrays`` (numeric, bool or unicode arrays only).

    Byte-for-byte deterministic: unlike :func:`numpy.savez`, the zip entries
    carry a fixed time stamp (1980-01-01), so the same arrays always give the
    same file (a resumed run's ``policy.npz`` is bitwise the uninterrupted
    one's).  Never pickles; readable by :func:`numpy.load` with
    ``allow_pickle=False``.

    Raises
    ------
    InvalidInputError
        An array has object dtype (it would need pickle).
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for k, v in arrays.items():
            a = np.asarray(v)
            if a.dtype.hasobject:
                raise InvalidInputError(f"array {k!r} has object dtype (it would need pickle)")
            info = zipfile.ZipInfo(f"{k}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=False)
    return buf.getvalue()


def temporary_dir(path: Path) -> Path:
    """A new empty directory beside ``path`` to build its replacement in (see :func:`replace_dir`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmpdir"
        try:
            os.mkdir(tmp, 0o777)
        except FileExistsError:
            continue
        return tmp


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap the directory entries ``a`` and ``b`` in one step; False where unsupported."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False  # this file system (or kernel) cannot exchange
    raise OSError(err, os.strerror(err), str(b))


def replace_dir(tmp: Path, path: Path) -> None:
    """Put the finished directory ``tmp`` at ``path``, replacing a directory there.

    With ``renameat2(RENAME_EXCHANGE)`` (Linux) the swap is one step: at
    every instant ``path`` holds the old set or the new one.  Elsewhere the
    old directory is renamed aside first (a crash between the two renames
    leaves it beside ``path`` as ``.NAME.*.old``).
    """
    for f in tmp.iterdir():
        fd = os.open(f, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    fsync_dir(tmp)
    if not path.exists():
        os.rename(tmp, path)
    elif _exchange(tmp, path):
        shutil.rmtree(tmp, ignore_errors=True)  # now the old set
    else:
        old = path.parent / f".{path.name}.{secrets.token_hex(6)}.old"
        os.rename(path, old)
        try:
            os.rename(tmp, path)
        except BaseException:
            os.rename(old, path)
            raise
        shutil.rmtree(old, ignore_errors=True)
    fsync_dir(path.parent)
