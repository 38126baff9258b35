"""Whether the compiled fast paths run: numba installed and ``DEREPS_NUMBA`` not ``0``.

The kinematic backend's IK, FK and joint tracking have a numpy reference
and a compiled (numba) twin that agrees with it to rounding.  The twin runs
when numba imports (the ``fast`` extra) unless the environment variable
``DEREPS_NUMBA`` is ``0``; each fast path asks :func:`numba_enabled` once
per process and caches its answer.
"""

from __future__ import annotations

import os

__all__ = ["numba_enabled"]


def numba_enabled() -> bool:
    """True when numba imports and ``DEREPS_NUMBA`` is not ``0``."""
    if os.environ.get("DEREPS_NUMBA", "1").strip() == "0":
        return False
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True
