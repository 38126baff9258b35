"""A skill: the ProMP of a task executed on a backend.

This is where a weight vector becomes a reward::

    weights (K, D) --ProMP--> commanded TCP poses (K, G, A, 7)
                   --backend--> Rollout --task--> rewards (K,), metrics

The search never sees the backend or the task; the backend never sees the
search.  :class:`Skill` is the only place where they meet.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.demos.demonstration import Demonstration
from dereps.errors import InvalidInputError
from dereps.layout import dofs_to_poses, pose_layout
from dereps.promp import GaussianBasis, ProMP, ViaPoint
from dereps.sim.backend import Backend
from dereps.sim.rollout import PoseCommand, Rollout
from dereps.tasks.reward import Evaluation, evaluate
from dereps.tasks.spec import TaskSpec

__all__ = ["Skill", "synthesize_demos", "condition_on_task", "broad_prior", "shape_metrics"]


@dataclass(frozen=True)
class Skill:
    """A task, the ProMP layout its weights live in, and a backend to execute them.

    Attributes
    ----------
    task : TaskSpec
    promp : ProMP
        Provides the basis, layout and the reproduction ``Psi Omega``.
    backend : dereps.sim.backend.Backend or None
        None for a skill that only commands (no :meth:`rollout`).
    """

    task: TaskSpec
    promp: ProMP
    backend: Backend | None

    @property
    def phases(self) -> NDArray[np.float64]:
        """Phase of each command step, ``(G,)``."""
        return self.task.time / self.task.duration

    def command(self, weights: ArrayLike) -> PoseCommand:
        """Commanded TCP poses of weight vectors ``(K, D)``."""
        W = np.atleast_2d(np.asarray(weights, dtype=float))
        if W.shape[-1] != self.promp.dim:
            raise InvalidInputError(f"weights must be (K, {self.promp.dim}), got {W.shape}")
        dofs, _ = self.promp.trajectories(W, self.phases, self.task.duration)  # (K, G, 7A)
        pos, quat = dofs_to_poses(dofs)
        return PoseCommand(time=self.task.time, pos=pos, quat=quat)

    def rollout(self, weights: ArrayLike) -> Rollout:
        """Execute weight vectors ``(K, D)`` on the backend.

        Raises
        ------
        InvalidInputError
            The skill has no backend.
        """
        if self.backend is None:
            raise InvalidInputError("this skill has no backend to execute weights on")
        return self.backend.execute(self.command(weights))

    def evaluate(self, weights: ArrayLike) -> tuple[Evaluation, Rollout]:
        """Rewards, metrics and success of weight vectors ``(K, D)``, and their rollout."""
        ro = self.rollout(weights)
        return evaluate(self.task, ro), ro


def synthesize_demos(
    task: TaskSpec, rng: np.random.Generator, n_demos: int | None = None
) -> tuple[Demonstration, ...]:
    """The task's synthetic demonstrations (its ``[demonstrator]`` table).

    ``n_demos`` (if given and not 0) overrides the table's number of demonstrations.
    """
    return task.demonstrator.demonstrate(rng, n_demos or None)


def condition_on_task(promp: ProMP, task: TaskSpec, noise: float = 1e-10) -> ProMP:
    """LfD only: the ProMP conditioned on every target point of the task.

    Each target (arm ``a``'s desired TCP position at time ``t``) becomes a
    via-point on ``arm{a}.pos`` at phase ``t / duration``.
    """
    vps: Sequence[ViaPoint] = [
        ViaPoint(phase=p.time / task.duration, dofs=f"arm{p.arm}.pos", pos=p.pos, noise=noise)
        for p in task.targets
    ]
    return promp.condition(vps)


def broad_prior(
    task: TaskSpec,
    initial_pos: NDArray[np.float64],
    initial_quat: NDArray[np.float64],
    *,
    n_basis: int = 30,
    pos_std: float = 0.05,
    quat_std: float = 0.05,
) -> ProMP:
    """The "without LfD" prior: a broad white Gaussian around a constant neutral pose.

    Parameters
    ----------
    initial_pos : ndarray, shape (A, 3)
        The rig's initial TCP positions, m.
    initial_quat : ndarray, shape (A, 4)
    pos_std : float
        Std of every position weight, m.
    quat_std : float
        Std of every quaternion-component weight.
    """
    A = initial_pos.shape[0]
    values = np.concatenate([initial_pos, initial_quat], axis=-1).reshape(-1)
    std = np.tile(np.r_[np.full(3, pos_std), np.full(4, quat_std)], A)
    return ProMP.from_constant(values, std, basis=GaussianBasis(n_basis),
                               layout=pose_layout(A), duration=task.duration)


def shape_metrics(demo_promp: ProMP, skill: Skill, weights: np.ndarray) -> dict[str, float]:
    """How much the learned mean keeps the demonstrations' shape.

    ``mahalanobis``: distance of the learned mean weights under the
    demonstrations' ProMP.  ``shape_distance_m``: RMS distance between the
    learned and the demonstration-mean position trajectories after removing
    each arm's mean offset (the task offset), m.
    """
    z = skill.phases
    learned, _ = demo_promp.trajectories(weights, z)
    demo_mean, _ = demo_promp.mean_trajectory(z)
    pos_idx = list(demo_promp.layout.groups["pos"])
    a = learned[:, pos_idx].reshape(len(z), -1, 3)
    b = demo_mean[:, pos_idx].reshape(len(z), -1, 3)
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    return {
        "mahalanobis": float(demo_promp.mahalanobis(weights)),
        "shape_distance_m": float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1)))),
    }
