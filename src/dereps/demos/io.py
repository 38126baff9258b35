"""Reading and writing demonstration sets: ``.npz``, CSV directories and HDF5.

Three formats, all lossless for float64 data (see ``docs/demonstrations.md``):

``npz``
    One NumPy archive.  Keys ``format_version`` (int scalar, 1), ``n_demos``
    (int scalar), ``time_{i}`` (T_i,) s and ``poses_{i}`` (T_i, A, 7) for
    ``i < n_demos``, optional ``arm_names`` (A,) unicode.  Loaded with
    ``allow_pickle=False``; an object array is refused before it is read.
``csv``
    A directory of ``demo_000.csv``, ``demo_001.csv``, ... (numbered from 0
    without gaps), one demonstration per file, UTF-8, header
    ``time,arm0_x,arm0_y,arm0_z,arm0_qw,arm0_qx,arm0_qy,arm0_qz,arm1_x,...``.
``hdf5``
    robomimic-style layout: ``/data/demo_{i}/time`` (T,) s and
    ``/data/demo_{i}/obs/robot{k}_eef_pos`` (T, 3) m and
    ``/data/demo_{i}/obs/robot{k}_eef_quat`` (T, 4) in robomimic's
    **(x, y, z, w)** order (converted to and from dereps' (w, x, y, z) here);
    attributes ``format_version`` and ``total`` (number of samples of all
    demonstrations, as in robomimic) on ``/data``, ``num_samples`` on each
    demonstration group.

Every loader validates what it reads and raises :class:`DemonstrationError`
(one line naming the file, demonstration and key or column) on any malformed
input; no other exception escapes.  Only regular files of at most
:data:`MAX_FILE_BYTES` are read (a FIFO would block, ``/dev/zero`` never end).
Every writer goes through :mod:`dereps.atomic`: a file is built in memory
(HDF5 too) and written atomically, and a CSV set is built in a temporary
directory swapped into place in one step, so a crash or a full disk never
leaves a half-written set behind.
"""

from __future__ import annotations

import csv
import io
import lzma
import math
import os
import re
import shutil
import stat
import struct
import zipfile
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps.atomic import atomic_write_bytes, npz_bytes, replace_dir, temporary_dir
from dereps.demos.demonstration import Demonstration, validate_demonstrations
from dereps.errors import ConfigError, DemonstrationError, UnknownNameError

__all__ = [
    "FORMATS",
    "FORMAT_VERSION",
    "load_demonstrations",
    "save_demonstrations",
    "csv_columns",
]

FORMATS: tuple[str, ...] = ("npz", "csv", "hdf5")
"""Names accepted by the ``format`` argument of the loaders and writers."""

FORMAT_VERSION = 1
"""Version written to (and the newest accepted from) ``.npz`` and HDF5 files."""

POSE_FIELDS: tuple[str, ...] = ("x", "y", "z", "qw", "qx", "qy", "qz")

# Exceptions that reading a malformed file can raise from the standard library,
# NumPy or h5py.  They are turned into DemonstrationError with the file named.
_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,  # includes UnicodeDecodeError
    KeyError,
    IndexError,
    TypeError,
    RuntimeError,  # includes NotImplementedError (zip method), RecursionError
    EOFError,
    MemoryError,  # a header promising an absurdly large array
    OverflowError,
    zipfile.BadZipFile,
    zlib.error,
    lzma.LZMAError,
    struct.error,
    csv.Error,
)

_NUMERIC_KINDS = "fiu"  # float, signed and unsigned integer; no bool/complex/str/object


# ---------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------


def csv_columns(n_arms: int) -> tuple[str, ...]:
    """Header of a CSV demonstration file for ``n_arms`` arms.

    Parameters
    ----------
    n_arms : int
        Number of arms ``A``.

    Returns
    -------
    tuple of str, length ``1 + 7 A``
        ``("time", "arm0_x", "arm0_y", "arm0_z", "arm0_qw", "arm0_qx",
        "arm0_qy", "arm0_qz", "arm1_x", ...)``.
    """
    return ("time",) + tuple(f"arm{a}_{f}" for a in range(n_arms) for f in POSE_FIELDS)


def load_demonstrations(
    path: str | os.PathLike[str], format: str | None = None
) -> tuple[Demonstration, ...]:
    """Read and validate a set of demonstrations.

    Parameters
    ----------
    path : str or path-like
        An ``.npz`` file, an ``.h5``/``.hdf5`` file, or a directory of
        ``demo_NNN.csv`` files (a single ``.csv`` file is read as one
        demonstration, which is too few on its own).
    format : {"npz", "csv", "hdf5"}, optional
        Overrides the format inferred from ``path``.

    Returns
    -------
    tuple of Demonstration
        At least 2, all with the same number of arms ``A``; each has
        ``time (T_i,)`` s and ``poses (T_i, A, 7)`` (x, y, z m; qw, qx, qy, qz).

    Raises
    ------
    UnknownNameError
        ``format`` is not one of :data:`FORMATS`.
    DemonstrationError
        The path is missing or cannot be interpreted, the file is unreadable,
        truncated or asks for pickle, keys/columns/groups are wrong, arrays
        have the wrong dtype or shape or hold NaN/inf, time stamps are not
        strictly increasing, a quaternion has zero norm, there are fewer than
        2 demonstrations or their arm counts differ.
    """
    p = Path(os.fspath(path))
    try:
        fmt = _resolve_format(p, format, writing=False)
        exists = p.exists()
    except OSError as exc:  # e.g. a name too long or a permission error on stat
        raise DemonstrationError(f"{p}: cannot access: {_describe(exc)}") from exc
    if not exists:
        raise DemonstrationError(f"{p}: no such file or directory")
    loader: Callable[[Path], tuple[Demonstration, ...]] = {
        "npz": _load_npz,
        "csv": _load_csv,
        "hdf5": _load_hdf5,
    }[fmt]
    try:
        demos = loader(p)
    except DemonstrationError:
        raise
    except _READ_ERRORS as exc:
        raise DemonstrationError(
            f"{p}: cannot read {fmt} demonstrations: {_describe(exc)}"
        ) from exc
    try:
        return validate_demonstrations(demos)
    except DemonstrationError as exc:
        hint = ""
        if fmt == "csv" and p.is_file():
            hint = " (a single CSV file holds one demonstration; pass the directory)"
        raise DemonstrationError(f"{p}: {exc}{hint}") from None


def save_demonstrations(
    demos: Sequence[Demonstration],
    path: str | os.PathLike[str],
    format: str | None = None,
    *,
    arm_names: Sequence[str] | None = None,
) -> Path:
    """Write a set of demonstrations atomically.

    Parameters
    ----------
    demos : sequence of Demonstration
        At least 2, all with the same number of arms ``A``.  Each is
        re-validated first, so nothing is written that could not be read back.
    path : str or path-like
        Target file (``.npz``, ``.h5``/``.hdf5``) or directory (CSV; a path
        without suffix).  Missing parent directories are created.  An existing
        file is replaced; an existing CSV directory is replaced only if it
        holds nothing but ``demo_NNN.csv`` files.
    format : {"npz", "csv", "hdf5"}, optional
        Overrides the format inferred from ``path``.
    arm_names : sequence of str, optional
        ``A`` names stored as ``arm_names`` in ``.npz`` and HDF5 files
        (informational; CSV has no place for them and ignores them).

    Returns
    -------
    pathlib.Path
        The file or directory written.

    Raises
    ------
    UnknownNameError
        ``format`` is not one of :data:`FORMATS`.
    ConfigError
        The format cannot be inferred from ``path``, or ``arm_names`` is not
        ``A`` strings.
    DemonstrationError
        Invalid demonstrations, or the target cannot be written.
    """
    p = Path(os.fspath(path))
    try:
        fmt = _resolve_format(p, format, writing=True)
    except OSError as exc:
        raise DemonstrationError(f"{p}: cannot access: {_describe(exc)}") from exc
    demos = validate_demonstrations(demos)
    demos = tuple(_revalidate(d, i) for i, d in enumerate(demos))
    names = _check_arm_names_arg(arm_names, demos[0].n_arms)
    writer = {"npz": _write_npz, "csv": _write_csv, "hdf5": _write_hdf5}[fmt]
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        writer(demos, p, names)
    except DemonstrationError:
        raise
    except OSError as exc:
        raise DemonstrationError(f"{p}: cannot write {fmt} demonstrations: {_describe(exc)}") from exc
    return p


# ---------------------------------------------------------------------------
# helpers shared by the formats
# ---------------------------------------------------------------------------


def _describe(exc: BaseException) -> str:
    """One-line description of an exception raised while reading."""
    text = " ".join(str(exc).split())
    name = type(exc).__name__
    return f"{name}: {text}" if text else name


def _resolve_format(path: Path, format: str | None, *, writing: bool) -> str:
    if format is not None:
        if not isinstance(format, str) or format.lower() not in FORMATS:
            raise UnknownNameError("format", str(format), FORMATS)
        fmt = format.lower()
    else:
        suffix = path.suffix.lower()
        if suffix == ".npz":
            fmt = "npz"
        elif suffix in (".h5", ".hdf5"):
            fmt = "hdf5"
        elif suffix == ".csv" or path.is_dir() or (writing and suffix == ""):
            fmt = "csv"
        elif not writing and not path.exists():
            raise DemonstrationError(f"{path}: no such file or directory")
        else:
            msg = (
                f"{path}: cannot infer the demonstration format from the suffix "
                f"{suffix!r}; use .npz, .h5/.hdf5 or a directory of CSV files, "
                f"or pass format= one of {', '.join(FORMATS)}"
            )
            raise ConfigError(msg) if writing else DemonstrationError(msg)
    if writing and fmt == "csv" and path.suffix.lower() == ".csv":
        raise ConfigError(
            f"{path}: CSV demonstrations are written as a directory of demo_NNN.csv "
            "files; give a directory path (without the .csv suffix)"
        )
    return fmt


def _revalidate(demo: Demonstration, index: int) -> Demonstration:
    try:
        return Demonstration.from_arrays(demo.time, demo.poses)
    except DemonstrationError as exc:
        raise DemonstrationError(f"demonstration {index}: {exc}") from None


def _check_arm_names_arg(arm_names: Sequence[str] | None, n_arms: int) -> tuple[str, ...] | None:
    if arm_names is None:
        return None
    if isinstance(arm_names, str):
        raise ConfigError("arm_names must be a sequence of strings, not one string")
    names = tuple(arm_names)
    if len(names) != n_arms or not all(isinstance(n, str) for n in names):
        raise ConfigError(
            f"arm_names must be {n_arms} string(s), one per arm; got {names!r}"
        )
    return names


def _check_numeric(arr: NDArray[Any], where: str) -> None:
    if arr.dtype.kind not in _NUMERIC_KINDS:
        raise DemonstrationError(
            f"{where}: dtype {arr.dtype} is not numeric (need float or integer)"
        )


def _make_demo(time: Any, poses: Any, where: str) -> Demonstration:
    try:
        return Demonstration.from_arrays(time, poses)
    except DemonstrationError as exc:
        raise DemonstrationError(f"{where}: {exc}") from None


def _check_arm_names_read(names: Any, n_arms: int, where: str) -> None:
    arr = np.asarray(names)
    ok = arr.shape == (n_arms,) and all(isinstance(n, (str, bytes)) for n in arr.tolist())
    if not ok:
        raise DemonstrationError(
            f"{where}: arm_names must be {n_arms} string(s), got shape {arr.shape}, "
            f"dtype {arr.dtype}"
        )


def _demo_index(name: str, pattern: re.Pattern[str]) -> int | None:
    m = pattern.fullmatch(name)
    return int(m.group(1)) if m else None


#: Largest demonstration file read (bytes): a set of 30 demonstrations of 1000
#: steps and 4 arms is about 7 MB; a bigger file is a mistake (or /dev/zero).
MAX_FILE_BYTES = 1 << 30


def _check_regular_file(path: Path) -> None:
    """Refuse what is not a regular file of at most :data:`MAX_FILE_BYTES`.

    A FIFO would block the reader forever and a device (``/dev/zero``) would
    be read until memory runs out; links are followed to what they name.
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise DemonstrationError(f"{path}: cannot access: {_describe(exc)}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode)
                or stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file")
        raise DemonstrationError(f"{path}: is {kind}; demonstrations are read from regular files only")
    if st.st_size > MAX_FILE_BYTES:
        raise DemonstrationError(
            f"{path}: {st.st_size} bytes is more than the {MAX_FILE_BYTES} bytes a "
            "demonstration file may have"
        )


# ---------------------------------------------------------------------------
# npz
# ---------------------------------------------------------------------------

_NPZ_DEMO_KEY = re.compile(r"(time|poses)_(0|[1-9][0-9]*)")
_NPZ_SCALARS = ("format_version", "n_demos")
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")


def _write_npz(demos: tuple[Demonstration, ...], path: Path, names: tuple[str, ...] | None) -> None:
    arrays: dict[str, NDArray[Any]] = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "n_demos": np.array(len(demos), dtype=np.int64),
    }
    for i, d in enumerate(demos):
        arrays[f"time_{i}"] = np.asarray(d.time, dtype=np.float64)
        arrays[f"poses_{i}"] = np.asarray(d.poses, dtype=np.float64)
    if names is not None:
        arrays["arm_names"] = np.array(names, dtype=np.str_)
    # the layout np.savez writes (uncompressed zip of .npy members), never pickled
    atomic_write_bytes(path, npz_bytes(arrays))


def _npz_member_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> None:
    """Check a member's .npy header: no object dtype, not truncated."""
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise DemonstrationError(f"{where}: unsupported .npy format version {version}")
        offset = f.tell()
    if dtype.hasobject:
        raise DemonstrationError(
            f"{where}: is an object array, which asks for pickle; dereps never unpickles"
        )
    need = math.prod(shape) * dtype.itemsize
    have = info.file_size - offset
    if have < need:
        raise DemonstrationError(
            f"{where}: truncated: the header promises {need} bytes of data, "
            f"the archive holds {max(have, 0)}"
        )


def _load_npz(path: Path) -> tuple[Demonstration, ...]:
    if path.is_dir():
        raise DemonstrationError(f"{path}: is a directory, not an .npz file")
    _check_regular_file(path)
    with open(path, "rb") as f:
        head = f.read(4)
    if head[:1] == b"\x80":
        raise DemonstrationError(
            f"{path}: is a pickle, which asks for pickle; dereps never unpickles"
        )
    if head not in _ZIP_MAGIC:
        raise DemonstrationError(f"{path}: not an .npz archive (no zip signature)")
    with np.load(path, allow_pickle=False) as npz:
        if not isinstance(npz, np.lib.npyio.NpzFile):  # pragma: no cover - magic checked
            raise DemonstrationError(f"{path}: not an .npz archive")
        zf = npz.zip
        if zf is None:  # pragma: no cover - NpzFile always has its zip while open
            raise DemonstrationError(f"{path}: not an .npz archive")
        members: dict[str, zipfile.ZipInfo] = {}
        for info in zf.infolist():
            if not info.filename.endswith(".npy"):
                raise DemonstrationError(
                    f"{path}: member {info.filename!r} is not a .npy array"
                )
            key = info.filename[:-4]
            if key in members:
                raise DemonstrationError(f"{path}: member {info.filename!r} appears twice")
            members[key] = info

        def read(key: str) -> NDArray[Any]:
            where = f"{path}: key {key!r}"
            if key not in members:
                raise DemonstrationError(f"{path}: missing key {key!r}")
            _npz_member_header(zf, members[key], where)
            arr = npz[key]
            if not isinstance(arr, np.ndarray):  # pragma: no cover - header checked
                raise DemonstrationError(f"{where}: not an array")
            return arr

        def read_int(key: str) -> int:
            arr = read(key)
            if arr.shape != () or arr.dtype.kind not in "iu":
                raise DemonstrationError(
                    f"{path}: key {key!r} must be an integer scalar, got dtype "
                    f"{arr.dtype} shape {arr.shape}"
                )
            return int(arr)

        version = read_int("format_version")
        if version < 1 or version > FORMAT_VERSION:
            raise DemonstrationError(
                f"{path}: format_version {version} is not supported (this dereps "
                f"reads 1..{FORMAT_VERSION})"
            )
        n = read_int("n_demos")
        if n < 0:
            raise DemonstrationError(f"{path}: n_demos = {n} is negative")
        indices: dict[str, set[int]] = {"time": set(), "poses": set()}
        unexpected = []
        for key in members:
            m = _NPZ_DEMO_KEY.fullmatch(key)
            if m:
                indices[m.group(1)].add(int(m.group(2)))
            elif key not in _NPZ_SCALARS and key != "arm_names":
                unexpected.append(key)
        if unexpected:
            raise DemonstrationError(
                f"{path}: unexpected key(s) {', '.join(map(repr, sorted(unexpected)))}; "
                "expected format_version, n_demos, time_i, poses_i for i < n_demos "
                "and optionally arm_names"
            )
        for kind in ("time", "poses"):
            extra = sorted(i for i in indices[kind] if i >= n)
            if extra:
                raise DemonstrationError(
                    f"{path}: key '{kind}_{extra[0]}' is beyond n_demos = {n}"
                )
        demos = []
        for i in range(n):
            t = read(f"time_{i}")
            p = read(f"poses_{i}")
            _check_numeric(t, f"{path}: demo {i} (time_{i})")
            _check_numeric(p, f"{path}: demo {i} (poses_{i})")
            demos.append(_make_demo(t, p, f"{path}: demo {i}"))
        if "arm_names" in members and demos:
            names = read("arm_names")
            if names.dtype.kind != "U":
                raise DemonstrationError(
                    f"{path}: key 'arm_names' must be unicode strings, got dtype {names.dtype}"
                )
            _check_arm_names_read(names, demos[0].n_arms, f"{path}: key 'arm_names'")
    return tuple(demos)


# ---------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------

_CSV_NAME = re.compile(r"demo_([0-9]+)\.csv")


def _write_csv_file(demo: Demonstration, path: Path) -> None:
    columns = csv_columns(demo.n_arms)
    table = np.concatenate([demo.time[:, None], demo.poses.reshape(demo.n_steps, -1)], axis=1)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns)
        # repr of a Python float is the shortest string that parses back bit-exactly
        w.writerows([repr(x) for x in row] for row in table.tolist())


def _is_demo_csv_dir(path: Path) -> bool:
    return all(e.is_file() and _CSV_NAME.fullmatch(e.name) for e in path.iterdir())


def _write_csv(demos: tuple[Demonstration, ...], path: Path, names: tuple[str, ...] | None) -> None:
    del names  # the CSV header has no place for arm names
    if path.exists() and not path.is_dir():
        raise DemonstrationError(f"{path}: exists and is not a directory; not replaced")
    if path.is_dir() and not _is_demo_csv_dir(path):
        raise DemonstrationError(
            f"{path}: directory holds files other than demo_NNN.csv; not replaced"
        )
    tmp = temporary_dir(path)
    try:
        for i, d in enumerate(demos):
            _write_csv_file(d, tmp / f"demo_{i:03d}.csv")
        replace_dir(tmp, path)  # one step: the path never lacks a set
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _check_csv_header(header: list[str], where: str) -> int:
    """Return the arm count of a valid header, else raise naming the first bad column."""
    n_arms = max(1, (len(header) - 1 + 6) // 7)
    expected = csv_columns(n_arms)
    listing = ",".join(expected)
    if len(header) != len(expected):
        raise DemonstrationError(
            f"{where}: header has {len(header)} columns; expected 1 + 7 per arm, "
            f"e.g. for {n_arms} arm(s): {listing}"
        )
    for j, (got, want) in enumerate(zip(header, expected, strict=True)):
        if got != want:
            raise DemonstrationError(
                f"{where}: header column {j + 1} is {got[:40]!r}, expected {want!r}; "
                f"expected columns: {listing}"
            )
    return n_arms


def _read_csv_demo(path: Path, index: int) -> Demonstration:
    where = f"{path}"
    _check_regular_file(path)
    with open(path, "rb") as fh:
        raw = fh.read(MAX_FILE_BYTES + 1)  # bounded even if the file grows meanwhile
    if len(raw) > MAX_FILE_BYTES:
        raise DemonstrationError(f"{path}: more than {MAX_FILE_BYTES} bytes")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DemonstrationError(
            f"{where}: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        header = next(reader)
    except StopIteration:
        raise DemonstrationError(f"{where}: empty file (no header)") from None
    except csv.Error as exc:
        raise DemonstrationError(f"{where}: line 1: malformed CSV: {_describe(exc)}") from None
    header = [h.strip() for h in header]
    n_arms = _check_csv_header(header, where)
    try:
        table = _parse_csv_rows(reader, header, where)
    except csv.Error as exc:
        raise DemonstrationError(
            f"{where}: line {reader.line_num}: malformed CSV: {_describe(exc)}"
        ) from None
    n_rows = table.shape[0]
    return _make_demo(
        table[:, 0], table[:, 1:].reshape(n_rows, n_arms, 7), f"{where} (demo {index})"
    )


def _parse_csv_rows(reader: Any, header: list[str], where: str) -> NDArray[np.float64]:
    """Parse the data rows into a (T, len(header)) table, checking every cell."""
    n_cols = len(header)
    rows: list[list[float]] = []
    prev_t = -math.inf
    for row in reader:
        line = reader.line_num
        if not row or (len(row) == 1 and not row[0].strip()):
            continue  # blank line
        if len(row) != n_cols:
            raise DemonstrationError(
                f"{where}: line {line} has {len(row)} fields, the header has {n_cols}"
            )
        values = []
        for col, cell in zip(header, row, strict=True):
            try:
                v = float(cell)
            except ValueError:
                raise DemonstrationError(
                    f"{where}: line {line}, column {col!r}: {cell[:40]!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise DemonstrationError(
                    f"{where}: line {line}, column {col!r}: {cell[:40]!r} is NaN or inf"
                )
            values.append(v)
        t = values[0]
        if t <= prev_t:
            what = "duplicate time stamp" if t == prev_t else "time stamp goes backwards"
            raise DemonstrationError(
                f"{where}: line {line}, column 'time': {what} ({t!r} after {prev_t!r}); "
                "time must be strictly increasing"
            )
        prev_t = t
        rows.append(values)
    return np.array(rows, dtype=np.float64).reshape(len(rows), n_cols)


def _load_csv(path: Path) -> tuple[Demonstration, ...]:
    if not path.is_dir():
        return (_read_csv_demo(path, 0),)
    files: dict[int, Path] = {}
    for entry in sorted(path.iterdir()):
        if entry.suffix.lower() != ".csv":
            continue
        idx = _demo_index(entry.name, _CSV_NAME)
        if idx is None:
            raise DemonstrationError(
                f"{path}: unexpected CSV file {entry.name!r}; demonstration files are "
                "named demo_000.csv, demo_001.csv, ..."
            )
        if idx in files:
            raise DemonstrationError(
                f"{path}: {files[idx].name!r} and {entry.name!r} are both demonstration {idx}"
            )
        files[idx] = entry
    if not files:
        raise DemonstrationError(f"{path}: no demo_NNN.csv files in the directory")
    n = len(files)
    missing = next((i for i in range(n) if i not in files), None)
    if missing is not None:
        raise DemonstrationError(
            f"{path}: demo_{missing:03d}.csv is missing; files must be numbered from "
            f"demo_000.csv without gaps (found {n} file(s), highest {max(files)})"
        )
    return tuple(_read_csv_demo(files[i], i) for i in range(n))


# ---------------------------------------------------------------------------
# HDF5
# ---------------------------------------------------------------------------

_H5_DEMO = re.compile(r"demo_(0|[1-9][0-9]*)")
_H5_OBS = re.compile(r"robot(0|[1-9][0-9]*)_eef_(pos|quat)")
_XYZW_FROM_WXYZ = [1, 2, 3, 0]
_WXYZ_FROM_XYZW = [3, 0, 1, 2]


def _import_h5py() -> Any:
    try:
        import h5py
    except ImportError:
        raise DemonstrationError(
            "HDF5 demonstrations need h5py: pip install 'dereps[io]'"
        ) from None
    return h5py


def _write_hdf5(demos: tuple[Demonstration, ...], path: Path, names: tuple[str, ...] | None) -> None:
    h5py = _import_h5py()
    # built in memory, then written by the one atomic writer: the HDF5 library
    # never sees a full disk (it crashes on one) and never leaves a half file
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        data = f.create_group("data")
        data.attrs["format_version"] = np.int64(FORMAT_VERSION)
        data.attrs["total"] = np.int64(sum(d.n_steps for d in demos))
        if names is not None:
            data.attrs["arm_names"] = np.array(names, dtype=h5py.string_dtype())
        for i, d in enumerate(demos):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = np.int64(d.n_steps)
            g.create_dataset("time", data=np.asarray(d.time, dtype=np.float64))
            obs = g.create_group("obs")
            for a in range(d.n_arms):
                obs.create_dataset(f"robot{a}_eef_pos", data=d.poses[:, a, :3])
                obs.create_dataset(f"robot{a}_eef_quat", data=d.poses[:, a, 3:][:, _XYZW_FROM_WXYZ])
    atomic_write_bytes(path, buf.getvalue())


def _h5_get(h5py: Any, group: Any, name: str, kind: str, where: str) -> Any:
    """Return member ``name`` of ``group``, which must be a hard-linked ``kind``."""
    link = group.get(name, getlink=True)
    if link is None:
        raise DemonstrationError(f"{where}: missing {kind} {name!r}")
    if not isinstance(link, h5py.HardLink):
        raise DemonstrationError(
            f"{where}/{name}: is a {type(link).__name__}; only hard links are followed"
        )
    obj = group[name]
    cls = h5py.Group if kind == "group" else h5py.Dataset
    if not isinstance(obj, cls):
        raise DemonstrationError(f"{where}/{name}: is not a {kind}")
    return obj


def _h5_read(h5py: Any, group: Any, name: str, shape_tail: tuple[int, ...], where: str) -> NDArray[Any]:
    ds = _h5_get(h5py, group, name, "dataset", where)
    where = f"{where}/{name}"
    if ds.is_virtual or ds.external:
        raise DemonstrationError(f"{where}: virtual or external datasets are not read")
    if ds.dtype.kind not in _NUMERIC_KINDS or ds.dtype.fields is not None:
        raise DemonstrationError(
            f"{where}: dtype {ds.dtype} is not numeric (need float or integer)"
        )
    if ds.shape is None or len(ds.shape) != 1 + len(shape_tail) or tuple(ds.shape[1:]) != shape_tail:
        want = "(T" + "".join(f", {s}" for s in shape_tail) + ")"
        raise DemonstrationError(f"{where}: shape {ds.shape}, expected {want}")
    return np.asarray(ds[()])


def _h5_int_attr(attrs: Any, key: str, where: str) -> int:
    if key not in attrs:
        raise DemonstrationError(f"{where}: missing attribute {key!r}")
    v = attrs[key]
    if isinstance(v, np.ndarray) and v.shape == ():
        v = v[()]
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise DemonstrationError(f"{where}: attribute {key!r} must be an integer, got {v!r:.60}")
    return int(v)


def _load_hdf5(path: Path) -> tuple[Demonstration, ...]:
    h5py = _import_h5py()
    if path.is_dir():
        raise DemonstrationError(f"{path}: is a directory, not an HDF5 file")
    _check_regular_file(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DemonstrationError(
            f"{path}: not a readable HDF5 file (truncated or corrupt?): {_describe(exc)}"
        ) from exc
    with f:
        data = _h5_get(h5py, f, "data", "group", str(path))
        where = f"{path}:/data"
        version = _h5_int_attr(data.attrs, "format_version", where)
        if version < 1 or version > FORMAT_VERSION:
            raise DemonstrationError(
                f"{where}: format_version {version} is not supported (this dereps reads "
                f"1..{FORMAT_VERSION})"
            )
        total = _h5_int_attr(data.attrs, "total", where)
        indexed: dict[int, str] = {}
        for name in data:
            idx = _demo_index(name, _H5_DEMO)
            if idx is None:
                raise DemonstrationError(
                    f"{where}: unexpected member {name!r}; /data holds groups demo_0, demo_1, ..."
                )
            indexed[idx] = name
        demos = []
        for idx in sorted(indexed):
            name = indexed[idx]
            g = _h5_get(h5py, data, name, "group", where)
            gw = f"{where}/{name}"
            t = _h5_read(h5py, g, "time", (), gw)
            obs = _h5_get(h5py, g, "obs", "group", gw)
            ow = f"{gw}/obs"
            arms: dict[int, set[str]] = {}
            for key in obs:
                m = _H5_OBS.fullmatch(key)
                if m:  # other observations (robomimic has many) are ignored
                    arms.setdefault(int(m.group(1)), set()).add(m.group(2))
            if not arms:
                raise DemonstrationError(f"{ow}: missing dataset 'robot0_eef_pos'")
            n_arms = max(arms) + 1
            poses = np.empty((t.shape[0], n_arms, 7))
            for a in range(n_arms):
                for part in ("pos", "quat"):
                    if part not in arms.get(a, ()):
                        raise DemonstrationError(f"{ow}: missing dataset 'robot{a}_eef_{part}'")
                pos = _h5_read(h5py, obs, f"robot{a}_eef_pos", (3,), ow)
                quat = _h5_read(h5py, obs, f"robot{a}_eef_quat", (4,), ow)
                for arr, key in ((pos, "pos"), (quat, "quat")):
                    if arr.shape[0] != t.shape[0]:
                        raise DemonstrationError(
                            f"{ow}/robot{a}_eef_{key}: {arr.shape[0]} samples, but "
                            f"{gw}/time has {t.shape[0]}"
                        )
                poses[:, a, :3] = pos
                poses[:, a, 3:] = quat[:, _WXYZ_FROM_XYZW]
            if "num_samples" in g.attrs:
                ns = _h5_int_attr(g.attrs, "num_samples", gw)
                if ns != t.shape[0]:
                    raise DemonstrationError(
                        f"{gw}: attribute num_samples = {ns}, but time has {t.shape[0]} samples"
                    )
            demos.append(_make_demo(t, poses, f"{gw} (demo {idx})"))
        n_samples = sum(d.n_steps for d in demos)
        if total != n_samples:
            raise DemonstrationError(
                f"{where}: attribute total = {total}, but the demonstrations hold "
                f"{n_samples} samples"
            )
        if "arm_names" in data.attrs and demos:
            _check_arm_names_read(data.attrs["arm_names"], demos[0].n_arms, f"{where} arm_names")
    return tuple(demos)
