"""The demonstration record: time-stamped end-effector poses of every arm."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.errors import DemonstrationError

__all__ = ["Demonstration", "validate_demonstrations"]


@dataclass(frozen=True)
class Demonstration:
    """One demonstration of all arms.

    Attributes
    ----------
    time : ndarray, shape (T,)
        Time stamps, seconds, strictly increasing.  Only their relative
        spacing matters: the ProMP maps each demonstration onto the phase
        ``z = (t - t[0]) / (t[-1] - t[0])``.
    poses : ndarray, shape (T, A, 7)
        TCP pose of each arm ``(x, y, z, qw, qx, qy, qz)``, metres and unit
        quaternion (w, x, y, z), world frame.
    """

    time: NDArray[np.float64]
    poses: NDArray[np.float64]

    @classmethod
    def from_arrays(cls, time: ArrayLike, poses: ArrayLike) -> Demonstration:
        """Validate and copy ``time`` (T,) and ``poses`` (T, A, 7) into a demonstration.

        Raises
        ------
        DemonstrationError
            On wrong shapes or dtype, non-finite values, non-increasing time,
            fewer than 2 samples, or quaternions of (near) zero norm.

        Notes
        -----
        Quaternions are scaled to unit norm; those already unit to within
        ``1e-12`` are kept bit-for-bit, so ``from_arrays(d.time, d.poses)``
        reproduces ``d`` exactly.
        """
        try:
            t = np.array(time, dtype=np.float64, copy=True)
            p = np.array(poses, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as exc:
            raise DemonstrationError(f"demonstration arrays are not numeric: {exc}") from None
        if t.ndim != 1:
            raise DemonstrationError(f"time must have shape (T,), got {t.shape}")
        if p.ndim != 3 or p.shape[2] != 7 or p.shape[0] != t.shape[0]:
            raise DemonstrationError(
                f"poses must have shape (T, A, 7) with T = {t.shape[0]}, got {p.shape}"
            )
        if t.shape[0] < 2:
            raise DemonstrationError("a demonstration needs at least 2 time steps")
        if p.shape[1] < 1:
            raise DemonstrationError("a demonstration needs at least 1 arm")
        if not np.all(np.isfinite(t)):
            raise DemonstrationError("time contains NaN or inf")
        bad = ~np.isfinite(p)
        if bad.any():
            step = int(np.argwhere(bad)[0][0])
            raise DemonstrationError(f"poses contain NaN or inf (first at step {step})")
        far = np.abs(p[..., :3]) > MAX_POSITION_M
        if far.any():  # huge finite positions overflow the ProMP fit
            step = int(np.argwhere(far)[0][0])
            raise DemonstrationError(f"position beyond +-{MAX_POSITION_M:g} m at step {step} "
                                     "(a robot cell is a few metres across; wrong units?)")
        dt = np.diff(t)
        if np.any(dt <= 0):
            step = int(np.argmax(dt <= 0)) + 1
            raise DemonstrationError(
                f"time must be strictly increasing (step {step} is not after step {step - 1})"
            )
        # scale by the largest component first: huge finite components must
        # not overflow the norm (and normalise to zero)
        qmax = np.max(np.abs(p[..., 3:]), axis=-1, keepdims=True)
        qs = p[..., 3:] / np.where(qmax > 0, qmax, 1.0)
        qs_norm = np.linalg.norm(qs, axis=-1)
        with np.errstate(over="ignore"):
            qn = qmax[..., 0] * qs_norm
        if np.any(qn < 1e-6):
            step = int(np.argwhere(qn < 1e-6)[0][0])
            raise DemonstrationError(f"quaternion of zero norm at step {step}")
        # Normalise, but leave quaternions that are already unit to within
        # 1e-12 bit-for-bit, so that re-validating a demonstration (as the
        # loaders do after a save) is the identity.
        renorm = np.abs(qn - 1.0) > 1e-12
        if renorm.any():
            p[..., 3:] = np.where(renorm[..., None], qs / qs_norm[..., None], p[..., 3:])
        t.setflags(write=False)
        p.setflags(write=False)
        return cls(time=t, poses=p)

    @property
    def n_arms(self) -> int:
        return int(self.poses.shape[1])

    @property
    def n_steps(self) -> int:
        return int(self.poses.shape[0])

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])


#: Largest magnitude of a demonstrated position coordinate, m.
MAX_POSITION_M = 1e3


def validate_demonstrations(
    demos: Sequence[Demonstration], min_count: int = 2
) -> tuple[Demonstration, ...]:
    """Check a set of demonstrations for use together.

    Parameters
    ----------
    demos : sequence of Demonstration
    min_count : int
        Smallest number of demonstrations accepted (a Gaussian over weights
        needs at least 2).

    Returns
    -------
    tuple of Demonstration

    Raises
    ------
    DemonstrationError
        Fewer than ``min_count`` demonstrations, or different arm counts.
    """
    demos = tuple(demos)
    if len(demos) < min_count:
        raise DemonstrationError(
            f"need at least {min_count} demonstrations, got {len(demos)}"
        )
    for i, d in enumerate(demos):
        if not isinstance(d, Demonstration):
            raise DemonstrationError(f"demonstration {i} is a {type(d).__name__}, not a Demonstration")
    arms = {d.n_arms for d in demos}
    if len(arms) != 1:
        counts = ", ".join(f"{i}: {d.n_arms}" for i, d in enumerate(demos))
        raise DemonstrationError(f"demonstrations have different arm counts ({counts})")
    return demos
