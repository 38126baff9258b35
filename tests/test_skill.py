"""Tests of the meeting point (dereps.skill): commands, execution, shape metrics."""

from __future__ import annotations

import numpy as np
import pytest

from dereps.errors import InvalidInputError
from dereps.promp import GaussianBasis, ProMP
from dereps.skill import Skill, shape_metrics, synthesize_demos
from dereps.tasks.spec import load_task

TASK = load_task("assembly")
DEMOS = synthesize_demos(TASK, np.random.default_rng(0), 5)
PROMP = ProMP.fit_poses(DEMOS, basis=GaussianBasis(10))


def test_a_skill_without_backend_commands_but_does_not_execute() -> None:
    skill = Skill(TASK, PROMP, backend=None)
    cmd = skill.command(PROMP.mean[None])
    assert cmd.pos.shape == (1, TASK.n_steps, TASK.n_arms, 3)
    with pytest.raises(InvalidInputError, match="no backend"):
        skill.rollout(PROMP.mean[None])


def test_shape_metrics_are_zero_at_the_demonstrations_mean_and_ignore_an_offset() -> None:
    skill = Skill(TASK, PROMP, backend=None)
    at_mean = shape_metrics(PROMP, skill, PROMP.mean)
    assert at_mean["mahalanobis"] == pytest.approx(0.0, abs=1e-9)
    assert at_mean["shape_distance_m"] == pytest.approx(0.0, abs=1e-12)
    # the same weights shifted: the trajectory moves by a constant where the basis sums to 1
    shifted = PROMP.mean.copy()
    x0 = PROMP.layout.groups["arm0.pos"][0]
    n = PROMP.basis.n_basis
    shifted[x0 * n:(x0 + 1) * n] += 0.01
    offset, _ = PROMP.trajectories(shifted, skill.phases)
    base, _ = PROMP.trajectories(PROMP.mean, skill.phases)
    moved = offset[:, x0] - base[:, x0]
    m = shape_metrics(PROMP, skill, shifted)
    assert m["mahalanobis"] > 1.0
    # what remains after removing the mean offset is the basis' ripple, not the 1 cm shift
    ripple = np.sqrt(np.mean((moved - moved.mean()) ** 2) / TASK.n_arms)
    assert m["shape_distance_m"] == pytest.approx(ripple, rel=1e-6, abs=1e-12)
    assert m["shape_distance_m"] < 0.01 / np.sqrt(TASK.n_arms)
