"""Experiment tracking: a run's history as TensorBoard scalars.

``dereps learn --tensorboard DIR`` (``learn(..., tensorboard=DIR)``) writes
every row of ``history.csv`` to TensorBoard event files in ``DIR``, as the
row is appended: each column of :mod:`dereps.history` (the reward of the
mean, the samples' reward mean and 95 % half-width, the optimiser's KL and
other diagnostics, ``success`` and every task metric) twice,

- ``update/<column>``: against the update ``k`` (the ``update`` column), and
- ``rollouts/<column>``: against the rollouts executed so far (the
  ``rollouts`` column), the axis on which methods are compared.

A column that does not apply to a row (NaN in ``history.csv``, e.g. the
sample statistics of row 0) is not written.  Values are stored as float64
tensors (TensorBoard's ``scalars`` plugin), so they equal ``history.csv``
exactly.  Tracking only reads the rows: a run's numbers, files and
checkpoints are the same with it or without it.  A resumed run adds a new
event file with the updates it performs.

The writer is ``tensorboardX`` (numpy and protobuf only), the ``track``
extra: ``pip install 'dereps[track]'``; view with ``tensorboard --logdir DIR``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from dereps.errors import ConfigError

__all__ = ["HistoryTracker", "TensorBoardTracker", "NullTracker", "history_tracker"]


class NullTracker:
    """The tracker of a run without tracking: every call does nothing."""

    def add_row(self, header: Sequence[str], row: Sequence[float]) -> None:
        """Ignore one history row."""

    def close(self) -> None:
        """Nothing to close."""

    def __enter__(self) -> NullTracker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TensorBoardTracker:
    """Writes history rows as TensorBoard scalars into one directory.

    Parameters
    ----------
    logdir : path
        Directory of the event files; created at the first row.

    Raises
    ------
    ConfigError
        When ``tensorboardX`` (the ``track`` extra) is not installed.
    """

    def __init__(self, logdir: str | Path) -> None:
        try:
            import tensorboardX
            from tensorboardX.proto import summary_pb2, tensor_pb2, tensor_shape_pb2, types_pb2
        except ImportError:
            raise ConfigError(
                "--tensorboard needs tensorboardX: pip install 'dereps[track]'"
            ) from None
        self.logdir = Path(logdir)
        self._tbx = tensorboardX
        self._summary = summary_pb2
        self._tensor = tensor_pb2
        self._shape = tensor_shape_pb2
        self._double = types_pb2.DT_DOUBLE
        self._writer: Any = None

    def _value(self, tag: str, value: float) -> Any:
        s = self._summary
        return s.Summary.Value(
            tag=tag,
            tensor=self._tensor.TensorProto(
                dtype=self._double, tensor_shape=self._shape.TensorShapeProto(), double_val=[value]),
            metadata=s.SummaryMetadata(plugin_data=s.SummaryMetadata.PluginData(plugin_name="scalars")),
        )

    def add_row(self, header: Sequence[str], row: Sequence[float]) -> None:
        """Write one history row (``header`` as in ``history.csv``) and flush it to disk.

        Parameters
        ----------
        header : sequence of str
            Column names; must include ``update`` and ``rollouts``.
        row : sequence of float
            The row's values, in the order of ``header``.
        """
        values = dict(zip(header, map(float, row), strict=True))
        update, rollouts = int(values["update"]), int(values["rollouts"])
        if self._writer is None:
            # the writer names its file by the second and the host: a second writer in the
            # same second (a resumed run) would overwrite the first one's file
            suffix = f".{time.time_ns()}.{os.getpid()}"
            self._writer = self._tbx.FileWriter(str(self.logdir), filename_suffix=suffix)
        s = self._summary
        by_update = [self._value(f"update/{c}", v) for c, v in values.items()
                     if c != "update" and math.isfinite(v)]
        by_rollouts = [self._value(f"rollouts/{c}", v) for c, v in values.items()
                       if c not in ("update", "rollouts") and math.isfinite(v)]
        self._writer.add_summary(s.Summary(value=by_update), global_step=update)
        self._writer.add_summary(s.Summary(value=by_rollouts), global_step=rollouts)
        self._writer.flush()

    def close(self) -> None:
        """Flush and close the event file (a tracker that wrote nothing has none)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> TensorBoardTracker:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


#: What :func:`history_tracker` returns.
HistoryTracker = NullTracker | TensorBoardTracker


def history_tracker(tensorboard: str | Path | None) -> HistoryTracker:
    """The tracker of a run: TensorBoard scalars in ``tensorboard``, or none when it is None.

    Parameters
    ----------
    tensorboard : path or None
        Directory of the event files.

    Returns
    -------
    NullTracker or TensorBoardTracker
        A context manager with ``add_row(header, row)``.

    Raises
    ------
    ConfigError
        When a directory is given and ``tensorboardX`` is not installed.
    """
    return NullTracker() if tensorboard is None else TensorBoardTracker(tensorboard)
