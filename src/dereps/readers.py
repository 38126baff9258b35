"""The checked file loader of run, bench and export directories.

Every file dereps reads back from a directory it wrote (a run's
``summary.json``, ``policy.npz`` and checkpoints, a benchmark's
``runs/METHOD/seedNNN.json`` and ``results.json``, an export's
``export.json``) is read here, so that what a user (or a damaged disk) put
in its place gives one line naming the file instead of a hang, a traceback
or a machine out of memory:

* only regular files are read: the file is opened without blocking
  (``O_NONBLOCK``: a FIFO would block the reader forever) and the *opened*
  file is checked (``fstat``), so a link to a device (``/dev/zero``, read
  until memory runs out) or a file swapped in meanwhile is refused too;
* at most ``max_bytes`` are read (:data:`MAX_JSON_BYTES`, :data:`MAX_NPZ_BYTES`);
* ``.npz`` archives are read without pickle: a pickle, a bare ``.npy`` and
  an object array are refused by their first bytes or their header, and
  every member's shape and dtype are read from its ``.npy`` header and
  checked (against ``shapes`` and against the bytes the archive holds)
  before its data is allocated.

The demonstration loaders (:mod:`dereps.demos.io`) apply the same rules to
``--demos`` files.  Every failure raises the error class the caller names
(:class:`~dereps.errors.CheckpointError` for run directories,
:class:`~dereps.errors.OutputDirError` for benchmark directories).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import stat
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from dereps.errors import DerepsError
from dereps.limits import MEMORY_LIMIT_BYTES

__all__ = ["MAX_JSON_BYTES", "MAX_NPZ_BYTES", "file_kind", "open_checked", "read_bytes",
           "read_json", "load_npz"]

#: Largest JSON file read back, bytes (a benchmark's run record with its history is ~1 MB).
MAX_JSON_BYTES = 256 * 2**20
#: Largest ``.npz`` read back, bytes (and most bytes its arrays may hold): the memory limit
#: of a run (:data:`dereps.limits.MEMORY_LIMIT_BYTES`), which bounds the arrays it writes.
MAX_NPZ_BYTES = MEMORY_LIMIT_BYTES

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"


def file_kind(mode: int) -> str:
    """What a file of ``st_mode`` ``mode`` is, for a message ("a FIFO", "a device", ...)."""
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISDIR(mode):
        return "a directory"
    return "not a regular file"


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror
    return text or type(exc).__name__


@contextlib.contextmanager
def open_checked(path: str | Path, *, max_bytes: int, error: type[DerepsError],
                 what: str = "file") -> Iterator[IO[bytes]]:
    """Open ``path`` for reading if it is a regular file of at most ``max_bytes``.

    Parameters
    ----------
    path : path
    max_bytes : int
    error : subclass of DerepsError
        Raised, with one line naming ``path``, for a file that cannot be
        opened, is not a regular file or is larger than ``max_bytes``.
    what : str
        What the file is, for the message ("run file", ...).

    Yields
    ------
    file
        The opened file (binary, blocking reads).
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{p}: cannot read this {what}: {_describe(exc)}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{p}: is {file_kind(st.st_mode)}; dereps reads a {what} from a "
                        "regular file only (remove it)")
        if st.st_size > max_bytes:
            raise error(f"{p}: {st.st_size} bytes is more than the {max_bytes} bytes a {what} "
                        "may have")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        f = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with f:
        yield f


def read_bytes(path: str | Path, *, max_bytes: int, error: type[DerepsError],
               what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (:func:`open_checked`)."""
    with open_checked(path, max_bytes=max_bytes, error=error, what=what) as f:
        try:
            data = f.read(max_bytes + 1)  # bounded even if the file grows meanwhile
        except OSError as exc:
            raise error(f"{path}: cannot read this {what}: {_describe(exc)}") from None
    if len(data) > max_bytes:
        raise error(f"{path}: more than the {max_bytes} bytes a {what} may have")
    return data


def read_json(path: str | Path, *, error: type[DerepsError], what: str = "JSON file",
              max_bytes: int = MAX_JSON_BYTES) -> Any:
    """The parsed content of a JSON file (UTF-8, at most ``max_bytes``).

    Raises
    ------
    error
        Not a regular file, too large, not UTF-8 or not JSON (one line
        naming the file).
    """
    data = read_bytes(path, max_bytes=max_bytes, error=error, what=what)
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except RecursionError:
        raise error(f"{path}: not valid JSON (nested too deeply)") from None
    except ValueError as exc:
        raise error(f"{path}: not valid JSON ({_describe(exc)})") from None


def _member_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> tuple[tuple[int, ...], np.dtype[Any], int]:
    """Shape, dtype and data offset of a member's ``.npy`` header (the data is not read)."""
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"unsupported .npy format version {version}")
        return tuple(int(n) for n in shape), dtype, f.tell()


def _shape_fits(shape: tuple[int, ...], want: tuple[int | None, ...]) -> bool:
    return len(shape) == len(want) and all(w is None or s == w for s, w in zip(shape, want, strict=True))


def load_npz(path: str | Path, *, error: type[DerepsError], what: str = "array file",
             shapes: Mapping[str, tuple[int | None, ...]] | None = None,
             required: tuple[str, ...] = (), max_bytes: int = MAX_NPZ_BYTES) -> dict[str, NDArray[Any]]:
    """The arrays of an ``.npz`` archive, read without pickle and checked before allocation.

    Parameters
    ----------
    path : path
    error : subclass of DerepsError
        Raised (one line naming ``path`` and the member) on any problem.
    what : str
        What the file is, for the message.
    shapes : mapping of str to tuple, optional
        Expected shapes of members (``None`` in a tuple: any length there);
        checked from the ``.npy`` headers before any data is read.
    required : tuple of str
        Members that must be present.
    max_bytes : int
        Largest file, and most bytes its arrays may hold in all.

    Returns
    -------
    dict of str to ndarray
        Every member, by its name without ``.npy``.

    Raises
    ------
    error
        Not a regular file, too large, a pickle, a ``.npy`` or no zip
        archive, a member that is not a ``.npy``, an object array, a header
        promising more data than the archive holds, a missing member or a
        member of another shape.
    """
    p = Path(path)
    with open_checked(p, max_bytes=max_bytes, error=error, what=what) as f:
        head = f.read(6)
        if head[:1] == b"\x80":
            raise error(f"{p}: is a pickle; dereps never unpickles (a {what} is an .npz archive)")
        if head == _NPY_MAGIC:
            raise error(f"{p}: is a single .npy array, not the .npz archive a {what} is")
        if head[:4] not in _ZIP_MAGIC:
            raise error(f"{p}: not an .npz archive (no zip signature)")
        f.seek(0)
        try:
            with zipfile.ZipFile(f) as zf:
                infos: dict[str, zipfile.ZipInfo] = {}
                for info in zf.infolist():
                    if not info.filename.endswith(".npy"):
                        raise error(f"{p}: member {info.filename!r} is not a .npy array")
                    key = info.filename[:-4]
                    if key in infos:
                        raise error(f"{p}: member {info.filename!r} appears twice")
                    infos[key] = info
                for key in required:
                    if key not in infos:
                        raise error(f"{p}: has no array {key!r} (it holds "
                                    f"{', '.join(sorted(infos)) or 'none'})")
                total = 0
                for key, info in infos.items():
                    shape, dtype, offset = _member_header(zf, info)
                    if dtype.hasobject:
                        raise error(f"{p}: array {key!r} is an object array, which asks for "
                                    "pickle; dereps never unpickles")
                    need = math.prod(shape) * dtype.itemsize
                    if need > info.file_size - offset:
                        raise error(f"{p}: array {key!r} is truncated: its header promises "
                                    f"{need} bytes of data ({shape}, {dtype}), the archive holds "
                                    f"{max(info.file_size - offset, 0)}")
                    total += need
                    if total > max_bytes:
                        raise error(f"{p}: its arrays would take more than {max_bytes} bytes")
                    want = (shapes or {}).get(key)
                    if want is not None and not _shape_fits(shape, want):
                        shown = "(" + ", ".join("N" if w is None else str(w) for w in want) + \
                            ("," if len(want) == 1 else "") + ")"
                        raise error(f"{p}: array {key!r} has shape {shape}; expected {shown}")
                out: dict[str, NDArray[Any]] = {}
                for key, info in infos.items():
                    with zf.open(info) as m:
                        data = m.read()
                    out[key] = np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
                return out
        except DerepsError:
            raise
        except (OSError, ValueError, EOFError, KeyError, IndexError, OverflowError, MemoryError,
                zipfile.BadZipFile, zlib.error, NotImplementedError) as exc:
            raise error(f"{p}: unreadable or truncated {what} ({_describe(exc)})") from None
