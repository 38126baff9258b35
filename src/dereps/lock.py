"""One writer per output directory: an exclusive ``flock`` on ``DIR/.lock``.

``dereps learn`` and ``dereps bench`` hold it while they write.  The lock
file is opened without following links (``O_NOFOLLOW``): a ``.lock`` that is
a symbolic link, dangling or not, is refused instead of creating or locking
its target outside the directory.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from collections.abc import Iterator
from pathlib import Path

from dereps.errors import OutputDirError

__all__ = ["LOCK_NAME", "directory_lock"]

#: Name of the lock file inside the directory.
LOCK_NAME = ".lock"


@contextlib.contextmanager
def directory_lock(directory: str | Path, what: str = "output directory") -> Iterator[None]:
    """Hold an exclusive advisory lock on ``directory/.lock`` (which must exist as a directory).

    Raises
    ------
    OutputDirError
        Another process holds the lock, or ``.lock`` is a symbolic link or
        not a regular file.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    d = Path(directory)
    path = d / LOCK_NAME
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags | os.O_NONBLOCK, 0o644)  # O_NONBLOCK: a FIFO must not hang us
    except OSError as exc:
        if exc.errno == errno.ELOOP or path.is_symlink():
            raise OutputDirError(
                f"{what} {d}: {LOCK_NAME} is a symbolic link; dereps does not follow it "
                f"(remove {path})"
            ) from None
        raise
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OutputDirError(f"{what} {d}: {LOCK_NAME} is not a regular file (remove {path})")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputDirError(f"{what} {d} is in use by another dereps process") from None
        yield
    finally:
        os.close(fd)  # releases the lock
