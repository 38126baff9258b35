"""Old import paths of moved modules: they keep working and say where the code went.

A module that moved leaves a stub at its old path whose module-level
``__getattr__`` (PEP 562) is :func:`moved_to`'s forwarder: the first use of
a name through the old path issues a :class:`DeprecationWarning` naming the
new module and returns the object from there.  The stub imports nothing
itself, so the old path does not pull the new module's floor into the
package it sat in.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from typing import Any

__all__ = ["moved_to", "warn_moved"]


def warn_moved(old: str, new: str, stacklevel: int = 3) -> None:
    """Issue the :class:`DeprecationWarning` of a use of ``old`` that moved to ``new``."""
    warnings.warn(
        f"{old} is deprecated: it moved to {new} (the old name will be removed)",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def moved_to(old: str, new: str) -> Callable[[str], Any]:
    """A module ``__getattr__`` for the stub left at ``old`` that forwards to module ``new``.

    Parameters
    ----------
    old : str
        Dotted name of the stub module (for the messages).
    new : str
        Dotted name of the module the code moved to.

    Returns
    -------
    callable
        ``__getattr__(name)``: warns and returns ``new.name``; raises
        :class:`AttributeError` for names ``new`` lacks and for dunder names
        (which tools probe without meaning to use the module).
    """

    def __getattr__(name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        target = importlib.import_module(new)
        try:
            value = getattr(target, name)
        except AttributeError:
            raise AttributeError(
                f"module {old!r} has no attribute {name!r} (it moved to {new!r}, which has none)"
            ) from None
        warn_moved(f"{old}.{name}", f"{new}.{name}")
        return value

    return __getattr__
