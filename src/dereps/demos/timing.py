"""Putting recorded demonstrations on the task's time axis.

The ProMP maps every demonstration onto the phase ``z = (t - t_0) / (t_end
- t_0)`` and the phase onto the task's time ``z * duration``: a recording is
stretched (or compressed) from its first to its last sample onto the task's
duration, and its clock's origin does not matter.  A recording with idle
time at either end (the operator waits before starting, or after finishing)
is therefore shifted: its moves, and so t1 and t2, arrive at the wrong
moment of the task.  A task file chooses (``[demonstrations] timing``):

``"stretch"`` (default)  use each recording from its first to its last sample;
``"trim"``               first cut each recording's idle ends: the samples
                         before the first and after the last sample interval
                         in which some arm's TCP moves faster than
                         ``idle_speed`` (m/s).

Either way, demonstrations whose durations (after trimming) differ by more
than ``max_duration_ratio`` are refused: stretched onto one duration, their
key instants could not line up.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dereps.demos.demonstration import Demonstration
from dereps.errors import DemonstrationError

__all__ = ["trim_idle", "check_durations", "apply_timing", "task_time"]


def task_time(demo: Demonstration, duration: float) -> np.ndarray:
    """The task time ``(T,)`` s at which the ProMP places each sample of ``demo``.

    ``(t - t_0) / (t_end - t_0) * duration``: how the ProMP fit (and the
    trajectory figure) puts a demonstration on the task's time axis.
    """
    t = np.asarray(demo.time, dtype=float)
    return (t - t[0]) / (t[-1] - t[0]) * float(duration)


def trim_idle(demo: Demonstration, idle_speed: float, index: int = 0) -> Demonstration:
    """``demo`` without its idle ends (see the module docstring).

    The speed of a sample interval is the largest TCP speed of any arm over
    it, ``|p[k+1] - p[k]| / (t[k+1] - t[k])``.  The result keeps the samples
    from the start of the first to the end of the last interval faster than
    ``idle_speed``; trimming it again changes nothing.

    Raises
    ------
    DemonstrationError
        No interval is faster than ``idle_speed`` (``index`` names the
        demonstration in the message).
    """
    p = np.asarray(demo.poses[:, :, :3], dtype=float)
    speed = np.max(np.linalg.norm(np.diff(p, axis=0), axis=-1), axis=-1) / np.diff(demo.time)
    moving = np.flatnonzero(speed > idle_speed)
    if moving.size == 0:
        raise DemonstrationError(
            f"demonstration {index} never moves faster than demonstrations.idle_speed = "
            f"{idle_speed:g} m/s (its fastest TCP speed is {float(np.max(speed)):.3g} m/s)"
        )
    a, b = int(moving[0]), int(moving[-1]) + 2
    if a == 0 and b == demo.n_steps:
        return demo
    return Demonstration.from_arrays(demo.time[a:b], demo.poses[a:b])


def check_durations(demos: Sequence[Demonstration], max_ratio: float) -> None:
    """Refuse demonstrations whose longest lasts more than ``max_ratio`` times the shortest.

    Raises
    ------
    DemonstrationError
        Naming both demonstrations, their durations and the ratio allowed.
    """
    d = np.array([x.duration for x in demos])
    lo, hi = int(np.argmin(d)), int(np.argmax(d))
    if d[hi] > max_ratio * d[lo]:
        raise DemonstrationError(
            f"demonstration durations differ by a factor {d[hi] / d[lo]:.3g}: demonstration {hi} "
            f"lasts {d[hi]:.3g} s, demonstration {lo} {d[lo]:.3g} s (at most "
            f"demonstrations.max_duration_ratio = {max_ratio:g}); each is stretched onto the "
            "task's duration, so their moves would not line up. Trim idle ends "
            "([demonstrations] timing = \"trim\"), drop the outliers, or raise the ratio"
        )


def apply_timing(demos: Sequence[Demonstration], timing: str, idle_speed: float,
                 max_ratio: float) -> tuple[Demonstration, ...]:
    """The demonstrations as the ProMP will use them: trimmed (``timing = "trim"``) and checked."""
    out = tuple(trim_idle(d, idle_speed, i) for i, d in enumerate(demos)) if timing == "trim" \
        else tuple(demos)
    check_durations(out, max_ratio)
    return out
