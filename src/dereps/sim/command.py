"""The check every backend runs on a commanded pose trajectory before executing it.

Its own module, below the backends and the registry of
:mod:`dereps.sim.backend`, so that the registry imports the backends and
no backend imports the registry.
"""

from __future__ import annotations

import numpy as np

from dereps.errors import InvalidInputError
from dereps.sim.rollout import PoseCommand

__all__ = ["validate_command"]


def validate_command(command: PoseCommand, n_arms: int) -> None:
    """Check a command before execution; shared by every backend.

    Checks: ``time`` has shape (G,) with ``G >= 2``, is finite, starts at 0
    and increases strictly; ``pos`` is (K, G, A, 3) and ``quat`` is
    (K, G, A, 4) with ``K >= 1`` and ``A == n_arms``; all entries are finite;
    no quaternion has (near-)zero norm (< 1e-6; quaternions need not be
    exactly unit, backends normalise them).

    Parameters
    ----------
    command : PoseCommand
    n_arms : int
        Number of arms of the backend's rig.

    Raises
    ------
    InvalidInputError
        Naming the first violated condition.
    """
    if not isinstance(command, PoseCommand):
        raise InvalidInputError(f"command must be a PoseCommand, got {type(command).__name__}")
    try:
        t = np.asarray(command.time, dtype=float)
        pos = np.asarray(command.pos, dtype=float)
        quat = np.asarray(command.quat, dtype=float)
    except (TypeError, ValueError) as err:
        raise InvalidInputError("command time, pos and quat must be numeric arrays") from err
    if t.ndim != 1 or t.size < 2:
        raise InvalidInputError(f"command.time must have shape (G,) with G >= 2, got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InvalidInputError("command.time contains NaN or infinite entries")
    if abs(t[0]) > 1e-12:
        raise InvalidInputError(f"command.time must start at 0, got time[0] = {t[0]}")
    if np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise InvalidInputError(
            f"command.time must increase strictly; time[{i + 1}] = {t[i + 1]} <= time[{i}] = {t[i]}"
        )
    G = t.size
    if pos.ndim != 4 or pos.shape[1:] != (G, n_arms, 3) or pos.shape[0] < 1:
        raise InvalidInputError(
            f"command.pos must have shape (K, {G}, {n_arms}, 3) with K >= 1, got {pos.shape}"
        )
    if quat.shape != pos.shape[:3] + (4,):
        raise InvalidInputError(
            f"command.quat must have shape {pos.shape[:3] + (4,)}, got {quat.shape}"
        )
    for name, arr in (("pos", pos), ("quat", quat)):
        if not np.all(np.isfinite(arr)):
            bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=(1, 2, 3)))
            raise InvalidInputError(
                f"command.{name} contains NaN or infinite entries (samples {bad[:10].tolist()})"
            )
    if np.any(np.einsum("...i,...i->...", quat, quat) < 1e-12):
        raise InvalidInputError("command.quat contains (near-)zero quaternions")
