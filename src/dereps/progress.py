"""Progress of a run as plain text lines, for output that is not a terminal.

A progress bar redraws one line with control characters: in a log file
(``nohup``, CI, a pipe) it is noise, so it is shown only on a terminal.
Without a terminal a long run would print nothing until it ends; these
classes write one self-contained line per update instead (at most one per
``interval`` seconds, and always the last), which a log keeps readable.
"""

from __future__ import annotations

import sys
import time as _time
from collections.abc import Callable, Sequence
from typing import IO

import numpy as np

__all__ = ["PlainProgress", "PlainBenchProgress"]


class PlainProgress:
    """One line per policy update: update count, reward of the mean, thresholded metrics, time.

    Parameters
    ----------
    label : str
        Printed at the start of each line (task, method, backend).
    total : int
        Most updates of the run.
    metrics : sequence of str
        History columns printed after the reward (the task's thresholded metrics).
    stream : file, optional
        Default ``sys.stderr``.
    interval : float
        Least time between two lines, s (>= 0; 0 prints every update).  The
        first line, the last update and the update that meets the
        thresholds are always printed.
    clock : callable, optional
        Monotonic clock, s (tests pass their own).
    """

    def __init__(self, label: str, total: int, metrics: Sequence[str], *,
                 stream: IO[str] | None = None, interval: float = 2.0,
                 clock: Callable[[], float] = _time.monotonic) -> None:
        self.label = label
        self.total = int(total)
        self.metrics = tuple(metrics)
        self.stream = stream
        self.interval = float(interval)
        self.clock = clock
        self.t0 = clock()
        self.last = -np.inf

    def _line(self, done: int, row: Sequence[float], header: Sequence[str]) -> str:
        d = dict(zip(header, row, strict=True))
        parts = [f"{self.label}: update {done}/{self.total}",
                 f"reward of the mean {d['mean_reward']:.4g}"]
        parts += [f"{m} {d[m]:.3g}" for m in self.metrics if m in d]
        if d.get("success"):
            parts.append("thresholds met")
        parts.append(f"{self.clock() - self.t0:.1f} s")
        return ", ".join(parts)

    def _write(self, text: str) -> None:
        stream = self.stream if self.stream is not None else sys.stderr
        stream.write(text + "\n")
        stream.flush()

    def start(self, done: int, row: Sequence[float], header: Sequence[str]) -> None:
        """The line of the initial policy (or of the update a resumed run starts from)."""
        self.last = self.clock()
        self._write(self._line(done, row, header))

    def advance(self, done: int, row: Sequence[float], header: Sequence[str]) -> None:
        """After update ``done``: a line unless one was written less than ``interval`` ago."""
        now = self.clock()
        success = bool(dict(zip(header, row, strict=True)).get("success"))
        if now - self.last >= self.interval or done >= self.total or success:
            self.last = now
            self._write(self._line(done, row, header))

    def stop(self) -> None:
        """Nothing to clean up (kept for the interface of the progress bar)."""


class PlainBenchProgress:
    """One line per finished benchmark run: count, method, seed, outcome."""

    def __init__(self, total: int, done: int, *, stream: IO[str] | None = None,
                 clock: Callable[[], float] = _time.monotonic) -> None:
        self.total = int(total)
        self.done = int(done)
        self.stream = stream
        self.clock = clock
        self.t0 = clock()

    def finished(self, record: dict) -> None:
        """Report the run of ``record`` (a run record of :func:`dereps.bench.run_one`)."""
        self.done += 1
        if "error" in record:
            outcome = f"failed: {record['error']}"
        elif record.get("updates_to_threshold") is not None:
            outcome = f"threshold at update {record['updates_to_threshold']}"
        else:
            outcome = f"threshold not reached in {record.get('updates')} updates"
        stream = self.stream if self.stream is not None else sys.stderr
        stream.write(f"bench: {self.done}/{self.total} runs done ({record.get('method')} seed "
                     f"{record.get('seed')}: {outcome}), {self.clock() - self.t0:.1f} s\n")
        stream.flush()
