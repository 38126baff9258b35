"""What a learning run achieved: the record of ``summary.json`` and the history columns."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from dereps import history
from dereps.tasks.reward import metric_names
from dereps.tasks.spec import TaskSpec

__all__ = ["LearnResult", "HISTORY_BASE", "history_fields", "history_columns"]


@dataclass(frozen=True)
class LearnResult:
    """What a run achieved (the content of ``summary.json``).

    Attributes
    ----------
    task, backend, method : str
    seed : int
    updates : int
        Updates performed.
    rollouts : int
        Rollouts performed in all (``K`` per update plus one per mean test).
    success : bool
        Whether the final mean meets every threshold.
    updates_to_threshold : int or None
        First update whose mean met the thresholds (0: the initial policy).
    metrics : dict
        Task metrics of the final mean (SI, names end in ``_m``/``_rad``).
    reward : float
        Reward of the final mean.
    wall_s : float
        Wall time of the run, s (summed over resumed segments).
    max_kl : float
        Largest realised sample KL of any update (0 for optimisers without one).
    warnings : tuple of str
        What the run warned about (a start beyond the joint limits, ...).
    joint_limits : tuple of dict
        The final mean's largest use of each joint limit (position,
        velocity, acceleration, jerk; :meth:`~dereps.robots.joint_limits.LimitUsage.worst`):
        arm, joint (1..7), time (s), value, limit, unit and ``usage``
        (value / limit; above 1 is beyond it).
    shape : dict
        Shape preservation of the final mean (:func:`shape_metrics`).
    out_dir : str or None
    history_header, history
        The rows of ``history.csv`` (not part of ``summary.json``).
    trajectory : ndarray, shape (G, A, 3), or None
        Commanded TCP positions of the final mean, m.
    initial_trajectory : ndarray, shape (G, A, 3), or None
        Commanded TCP positions of the initial mean (the LfD reproduction), m.
    """

    task: str
    backend: str
    method: str
    seed: int
    updates: int
    rollouts: int
    success: bool
    updates_to_threshold: int | None
    metrics: dict[str, float]
    reward: float
    wall_s: float
    max_kl: float
    shape: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    joint_limits: tuple[dict[str, Any], ...] = ()
    out_dir: str | None = field(default=None, compare=False)
    history_header: tuple[str, ...] = field(default=(), compare=False, repr=False)
    history: tuple[tuple[float, ...], ...] = field(default=(), compare=False, repr=False)
    trajectory: Any = field(default=None, compare=False, repr=False)
    initial_trajectory: Any = field(default=None, compare=False, repr=False)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("out_dir", "history_header", "history", "trajectory", "initial_trajectory"):
            d.pop(k)
        return d


#: The fixed columns of a run's ``history.csv`` (the task's metrics follow).
HISTORY_BASE = history.base_columns(history.SEARCH_COLUMNS)


def history_columns(task: TaskSpec) -> list[str]:
    """Header of ``history.csv`` for ``task``: :data:`HISTORY_BASE`, then the task's metrics."""
    return history.header(history.SEARCH_COLUMNS, metric_names(task))


def history_fields() -> tuple[str, ...]:
    """Names of the fixed history columns (metrics follow)."""
    return HISTORY_BASE
