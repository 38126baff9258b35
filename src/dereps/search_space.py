"""The task-shaped search space: prior variance where the task's errors are measured.

A ProMP fitted to ``M`` demonstrations has ``M - 1`` directions of real
variance; every other direction of its ``D``-dimensional weight space has
only the fit's regulariser (:meth:`dereps.promp.ProMP.fit`), a standard
deviation far below a millimetre.  A search whose steps are bounded in KL
from that prior (REPS, the Gauss-Newton search) moves a few standard
deviations per update, so it cannot reach what the demonstrations do not
vary: a board that the demonstrations carry 2 mrad tilted stays tilted,
because levelling it needs a motion of one hand that no demonstration made.

This module adds, to the prior's covariance, variance in the directions the
task's own errors depend on: the position and orientation of every arm's
end-effector around the task's *key instants*, the times at which the
reward measures something (every target point's time, and the ``[attitude]``
window sampled every ``spacing`` seconds).  For each key instant ``t_j``
and each DoF, the direction is the weight vector whose trajectory best fits
(least squares over the task's duration) the bump
``b_j(t) = exp(-(t - t_j)^2 / (2 spacing^2))``::

    v_j   = (Phi^T Phi + gamma I)^-1 Phi^T b_j            (N,)  per DoF
    C_1   = sum_j v_j v_j^T / max_j (phi(t_j)^T (sum_i v_i v_i^T) phi(t_j))
    Sigma = Sigma_demo + blockdiag_dof( s_dof^2 C_1 )

so the added trajectory standard deviation is at most ``s_dof`` at the key
instants (the normalisation) and smooth in between (neighbouring bumps
overlap by design when the window is sampled every ``spacing``).  ``s_dof``
is ``pos_std`` (m) for the position DoFs and ``rot_std / 2`` for the
quaternion components: a rotation by a small angle ``theta`` changes the
quaternion's vector part by ``theta / 2``.

The demonstrations' directions are kept as they are (the covariance is
added to, not replaced), so the search still moves first where the
demonstrations vary; the added directions are each a few millimetres wide,
the scale of the errors that remain once the demonstrations' shape is
adapted to the task.  It is the counterpart, for a search, of what
conditioning (:func:`dereps.skill.condition_on_task`) does for the mean: it
acts where and when the task is measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dereps.errors import ConfigError, InvalidInputError
from dereps.limits import MAX_SEARCH_POS_STD, MAX_SEARCH_ROT_STD, check_key_instants
from dereps.promp import ProMP
from dereps.tasks.spec import TaskSpec

__all__ = ["SearchSpace", "key_instants", "task_covariance"]


@dataclass(frozen=True)
class SearchSpace:
    """Settings of the task-shaped search space (module docstring).

    Attributes
    ----------
    pos_std : float
        Added trajectory standard deviation of every arm's TCP position at
        the key instants, m (>= 0, bounded; 0 with ``rot_std`` 0: the demonstrations'
        prior unchanged).
    rot_std : float
        Added standard deviation of every arm's TCP orientation at the key
        instants, rad (>= 0).
    spacing : float
        Spacing of the key instants over a window and width (standard
        deviation) of each instant's bump, s (> 0; the key instants it puts
        in the task's window are bounded by :data:`dereps.limits.MAX_KEY_INSTANTS`).

    ``pos_std`` is at most :data:`dereps.limits.MAX_SEARCH_POS_STD` and
    ``rot_std`` :data:`dereps.limits.MAX_SEARCH_ROT_STD`.
    """

    pos_std: float = 0.0
    rot_std: float = 0.0
    spacing: float = 0.5

    def __post_init__(self) -> None:
        for name, hi, unit in (("pos_std", MAX_SEARCH_POS_STD, " m"),
                               ("rot_std", MAX_SEARCH_ROT_STD, " rad")):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= hi):  # squared: a huge one overflows
                raise ConfigError(f"search_{name} must be finite and >= 0, at most {hi:.4g}{unit}, "
                                  f"got {v!r}")
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise ConfigError(f"spacing must be finite and > 0, got {self.spacing!r}")

    @property
    def active(self) -> bool:
        """Whether anything is added to the prior."""
        return self.pos_std > 0 or self.rot_std > 0


def key_instants(task: TaskSpec, spacing: float) -> tuple[float, ...]:
    """The times (s) at which ``task``'s reward measures something, sorted and unique.

    Every target point's time, and the ``[attitude]`` window ``[start, end]``
    sampled at ``ceil((end - start) / spacing) + 1`` evenly spaced instants.
    """
    if not (math.isfinite(spacing) and spacing > 0):
        raise ConfigError(f"spacing must be finite and > 0, got {spacing!r}")
    times = {float(p.time) for p in task.targets}
    att = task.attitude
    if att is not None:
        steps = (att.end - att.start) / spacing
        check_key_instants(int(min(steps, 1e18)) + 2, spacing, att.end - att.start)
        n = int(math.ceil(steps - 1e-9)) + 1
        times.update(float(t) for t in np.linspace(att.start, att.end, max(n, 2)))
    return tuple(sorted(times))


def task_covariance(promp: ProMP, task: TaskSpec, space: SearchSpace) -> NDArray[np.float64]:
    """The covariance the task-shaped search space adds to the prior, shape ``(D, D)``.

    Parameters
    ----------
    promp : ProMP
        Provides the basis and the layout (``pos`` and ``quat`` groups:
        :func:`dereps.layout.pose_layout`).
    task : TaskSpec
        Provides the key instants and the duration.
    space : SearchSpace

    Returns
    -------
    ndarray, shape (D, D)
        Symmetric positive semi-definite, DoF-major like the ProMP's
        weights; zero where ``space`` is not :attr:`~SearchSpace.active`.

    Raises
    ------
    InvalidInputError
        The layout has no ``pos``/``quat`` groups (not a pose layout), or the
        task has no key instant.
    """
    D, N = promp.dim, promp.n_basis
    out = np.zeros((D, D))
    if not space.active:
        return out
    groups = promp.layout.groups
    if "pos" not in groups or "quat" not in groups:
        raise InvalidInputError("a task-shaped search space needs a pose layout (groups 'pos' and 'quat')")
    instants = key_instants(task, space.spacing)
    if not instants:
        raise InvalidInputError(f"task {task.name!r} has no key instant (no target, no [attitude])")
    t = np.linspace(0.0, task.duration, 20 * N)  # fine grid for the least-squares fits, s
    phi, _ = promp.basis(t / task.duration)       # (T, N)
    gram = phi.T @ phi
    gram[np.diag_indices(N)] += 1e-9 * np.trace(gram) / N  # gamma: a ridge relative to the basis scale
    bumps = np.exp(-0.5 * ((t[:, None] - np.asarray(instants)[None, :]) / space.spacing) ** 2)  # (T, J)
    V = np.linalg.solve(gram, phi.T @ bumps)      # (N, J): the v_j
    C1 = V @ V.T
    phi_k, _ = promp.basis(np.asarray(instants) / task.duration)  # (J, N)
    C1 /= np.max(np.einsum("jn,nm,jm->j", phi_k, C1, phi_k))      # unit std at the widest instant
    for dofs, std in ((groups["pos"], space.pos_std), (groups["quat"], 0.5 * space.rot_std)):
        for d in dofs:
            out[d * N:(d + 1) * N, d * N:(d + 1) * N] = std**2 * C1
    return out
