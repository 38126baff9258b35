"""The inputs of a learning run: task checks, demonstrations, ProMP, skill and prior.

:func:`build_skill` validates the task and the demonstrations of a
:class:`~dereps.learn.config.LearnConfig` and builds what the loop needs,
deterministically in the seed, before anything is written.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from dereps.demos.demonstration import Demonstration
from dereps.errors import (
    DemonstrationError,
    TaskFileError,
)
from dereps.learn.config import LearnConfig
from dereps.limits import check_learning
from dereps.promp import GaussianBasis, ProMP
from dereps.search import Gaussian
from dereps.search_space import task_covariance
from dereps.skill import Skill, broad_prior, synthesize_demos
from dereps.tasks.reach import check_reachable
from dereps.tasks.reward import check_thresholds
from dereps.tasks.spec import TaskSpec, load_task

__all__ = ["build_skill", "check_timing", "check_reachable", "demos_digest", "MIN_DEMO_STEPS"]


#: Fewest samples of a demonstration the ProMP is fitted to (two samples give a
#: degenerate fit whose quaternions vanish; a motion's shape needs more).
MIN_DEMO_STEPS = 10


def build_skill(
    config: LearnConfig,
    demos: Sequence[Demonstration] | None = None,
    task: TaskSpec | None = None,
) -> tuple[Skill, ProMP, tuple[Demonstration, ...], Gaussian]:
    """Task, backend, demonstrations, ProMP and prior of a run (deterministic in the seed).

    Returns
    -------
    skill : Skill
    demo_promp : ProMP
        The ProMP fitted to the demonstrations (the LfD prior and the
        reference of the shape metrics).
    demos : tuple of Demonstration
    prior : Gaussian
        The initial search distribution (LfD prior, or the broad prior;
        with ``config.start = "conditioned"`` its mean conditioned on the
        task's targets), its covariance scaled by ``config.prior_scale**2``, with the
        task-shaped search space's covariance added where the
        config asks for it (:mod:`dereps.search_space`).
    """
    from dereps.demos.io import load_demonstrations
    from dereps.sim.backend import make_backend

    task = task or load_task(config.task)
    check_learning(rollouts=config.rollouts, n_basis=config.n_basis, n_arms=task.n_arms,
                   n_steps=task.n_steps)
    check_thresholds(task)
    rig = task.rig.build()
    check_timing(task)
    check_reachable(task, rig)
    options: dict[str, Any] = {}
    if config.backend == "mujoco":
        if config.threads:
            options["nthread"] = config.threads
        if task.rig.reaction_lead:
            options["reaction_lead"] = task.rig.reaction_lead  # the task's controller, [rig]
    backend = make_backend(config.backend, rig, task.scene, **options)
    root = np.random.default_rng(config.seed)
    demo_rng = np.random.default_rng(root.integers(2**63))
    source = f"{config.demos}: " if demos is None and config.demos else ""
    if demos is None and not config.demos:
        demos = synthesize_demos(task, demo_rng, config.n_demos)  # in the world frame
    else:
        if demos is None:
            demos = load_demonstrations(config.demos)
        if task.timing.frame == "base":  # each arm in its own base frame (Franka's O_T_EE)
            from dereps.demos.frames import to_world

            if demos and demos[0].n_arms == rig.n_arms:
                demos = to_world(demos, rig)
    from dereps.demos.timing import apply_timing

    demos = apply_timing(tuple(demos), task.timing.timing, task.timing.idle_speed,
                         task.timing.max_duration_ratio)
    if len(demos) < 2:
        raise DemonstrationError(f"at least 2 demonstrations are needed, got {len(demos)}")
    short = [i for i, d in enumerate(demos) if d.n_steps < MIN_DEMO_STEPS]
    if short:
        shown = ", ".join(f"{i} ({demos[i].n_steps})" for i in short[:10])
        more = "" if len(short) <= 10 else f" (+{len(short) - 10} more)"
        raise DemonstrationError(
            f"{source}demonstration(s) {shown}{more} have fewer than {MIN_DEMO_STEPS} samples (in "
            "parentheses); a ProMP fit needs samples spread over the motion: record them finer"
        )
    if demos[0].n_arms != rig.n_arms:
        raise DemonstrationError(
            f"demonstrations have {demos[0].n_arms} arms, task {task.name!r} has {rig.n_arms}"
        )
    promp = ProMP.fit_poses(demos, basis=GaussianBasis(config.n_basis))
    if config.optimizer == "condition":
        from dereps.skill import condition_on_task

        prior_promp = condition_on_task(promp, task)
    elif config.lfd:
        prior_promp = promp
    else:
        p0, q0 = rig.initial_tcp()
        prior_promp = broad_prior(task, p0, q0, n_basis=config.n_basis)
    cov = config.prior_scale**2 * prior_promp.cov  # the exploration scale (LearnConfig.prior_scale)
    if config.search_space.active:  # the task-shaped search space (dereps.search_space)
        cov = cov + task_covariance(prior_promp, task, config.search_space)
    mean = prior_promp.mean
    if config.start == "conditioned" and config.optimizer != "condition":
        from dereps.skill import condition_on_task

        mean = condition_on_task(prior_promp, task).mean  # LfD's mean, the prior's spread
    return Skill(task, prior_promp, backend), promp, demos, Gaussian(mean, cov)


def check_timing(task: TaskSpec) -> None:
    """Refuse a docking target at or before its arm's grasp (``t2 <= t1``).

    Raises
    ------
    TaskFileError
        Naming the target, its time and the grasp time.
    """
    grasp_t = {g.arm: g.time for g in task.scene.grasps}
    for i, tp in enumerate(task.targets):
        t1 = grasp_t.get(tp.arm)
        if tp.label == "dock" and t1 is not None and not tp.time > t1:
            raise TaskFileError(
                f"task {task.name!r}: targets[{i}] (dock, arm {tp.arm}) at t2 = {tp.time:g} s must "
                f"come after arm {tp.arm}'s grasp at t1 = {t1:g} s"
            )


def demos_digest(demos: Sequence[Demonstration]) -> str:
    """SHA-256 (hex) of demonstrations' arrays: the same for the same data in any file format."""
    h = hashlib.sha256()
    for d in demos:
        for a in (d.time, d.poses):
            a = np.ascontiguousarray(a, dtype=float)
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()
