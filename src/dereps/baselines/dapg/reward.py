"""The per-step reward of the DAPG baseline: a dense reaching term plus the task reward.

hand_dapg's environments (``mj_envs``' ``relocate-v0``, ``door-v0``, ...)
reward every step: a dense term for the distance of the hand to what it
must reach next (``-0.1 |palm - object|``, then ``-0.5 |palm - target|``)
plus bonuses for task progress.  The tasks here score a whole episode at
its end (:func:`dereps.tasks.reward.evaluate`), so the shaped reward adds to
that task reward a dense term of the same kind::

    r_g = -w_d * sum_a || x_a(t_{g+1}) - x*_a(t_{g+1}) ||        g = 0 .. T-1
    r_{T-1} += R_task

with ``x_a(t)`` arm ``a``'s achieved TCP position at grid time ``t`` (the
state the ``g``-th action leads to) and ``x*_a(t)`` its *next key target*:
the position of the first of the arm's task targets (``[[targets]]``: the
grip point at ``t1``, the docking point at ``t2``, ...) whose time is not
before ``t``.  After an arm's last target the arm adds nothing (the task
reward measures the targets at their instants; what follows them is for the
task reward alone, e.g. a grasp task's transport to its goal).  ``w_d``
(1/m) is :attr:`DAPGConfig.dense_weight`; ``R_task`` is the task's own
reward of the episode (failed episodes: the batch's lowest,
as :func:`~dereps.tasks.reward.evaluate` gives them), so the episode's return
``sum_g r_g`` is the task reward minus ``w_d`` times the summed distances.

The dense term only shapes: success is still the task's thresholds on the
mean-action episode, and the benchmark's reward columns are the task reward.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.errors import InvalidInputError
from dereps.sim.rollout import Rollout
from dereps.tasks.spec import TaskSpec

__all__ = ["next_targets", "dense_distances", "shaped_rewards", "terminal_rewards"]


def next_targets(task: TaskSpec, time: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Each arm's next key target at each time.

    Parameters
    ----------
    task : TaskSpec
    time : array_like, shape (G,)
        Times, s.

    Returns
    -------
    pos : ndarray, shape (G, A, 3)
        Position of the first target of arm ``a`` whose time is ``>= t``
        (m, world frame); zero where there is none.
    active : ndarray of bool, shape (G, A)
        Where the arm has such a target (False after its last target, and
        for arms without targets).
    """
    t = np.asarray(time, dtype=float)
    if t.ndim != 1:
        raise InvalidInputError(f"time must be 1-D, got shape {t.shape}")
    A = task.n_arms
    pos = np.zeros((t.size, A, 3))
    active = np.zeros((t.size, A), dtype=bool)
    for a in range(A):
        # latest target first, so that earlier ones overwrite the times before them
        for tp in sorted((p for p in task.targets if p.arm == a), key=lambda p: -p.time):
            # a 1e-9 s slack: a target at a grid instant counts at that instant
            sel = t <= tp.time + 1e-9
            pos[sel, a] = np.asarray(tp.pos, dtype=float)
            active[sel, a] = True
    return pos, active


def dense_distances(task: TaskSpec, rollout: Rollout) -> NDArray[np.float64]:
    """Summed distance of the grippers to their next key targets after each control step.

    Parameters
    ----------
    task : TaskSpec
    rollout : Rollout
        ``N`` finished episodes of ``G`` grid steps (``ee_pos`` (N, G, A, 3), m).

    Returns
    -------
    ndarray, shape (N, G - 1)
        ``sum_a |x_a(t_{g+1}) - x*_a(t_{g+1})|`` over the arms with a next
        target (m).  A non-finite distance (an episode whose state blew up)
        is replaced by the largest finite one of its step in the batch (0 if
        none is finite).
    """
    ee = np.asarray(rollout.ee_pos, dtype=float)
    if ee.ndim != 4 or ee.shape[2] != task.n_arms or ee.shape[1] != np.size(rollout.time):
        raise InvalidInputError(
            f"rollout.ee_pos must have shape (N, G, {task.n_arms}, 3), got {ee.shape}")
    tgt, active = next_targets(task, rollout.time)
    d = np.linalg.norm(ee[:, 1:] - tgt[None, 1:], axis=-1)  # (N, G-1, A)
    d = np.where(active[None, 1:], d, 0.0)
    d = np.sum(d, axis=-1)
    bad = ~np.isfinite(d)
    if bad.any():
        worst = np.max(np.where(bad, -np.inf, d), axis=0)
        worst = np.where(np.isfinite(worst), worst, 0.0)
        d = np.where(bad, worst[None], d)
    return d


def terminal_rewards(final: ArrayLike, horizon: int) -> NDArray[np.float64]:
    """The task reward at the last of ``horizon`` steps, 0 before: shape (N, horizon)."""
    R = np.asarray(final, dtype=float)
    if R.ndim != 1 or not np.all(np.isfinite(R)):
        raise InvalidInputError(f"final rewards must be finite with shape (N,), got {R.shape}")
    out = np.zeros((R.size, int(horizon)))
    out[:, -1] = R
    return out


def shaped_rewards(
    task: TaskSpec, rollout: Rollout, final: ArrayLike, dense_weight: float
) -> NDArray[np.float64]:
    """The per-step shaped reward (module docstring) of ``N`` episodes.

    Parameters
    ----------
    task : TaskSpec
    rollout : Rollout
        The episodes (``G`` grid steps, ``T = G - 1`` control steps).
    final : array_like, shape (N,)
        Task reward of each episode (:func:`dereps.tasks.reward.evaluate`).
    dense_weight : float
        ``w_d`` >= 0, 1/m.

    Returns
    -------
    ndarray, shape (N, T)
        ``r_g = -w_d * dense_distances[:, g]``, plus ``final`` at ``g = T - 1``.
    """
    w = float(dense_weight)
    if not (np.isfinite(w) and w >= 0):
        raise InvalidInputError(f"dense_weight must be finite and >= 0, got {dense_weight!r}")
    d = dense_distances(task, rollout)
    R = terminal_rewards(final, d.shape[1])
    if R.shape[0] != d.shape[0]:
        raise InvalidInputError(
            f"final has {R.shape[0]} rewards for a rollout of {d.shape[0]} episodes")
    return R - w * d
