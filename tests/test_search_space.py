"""The task-shaped search space: key instants, added variance where and when the task is measured."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dereps.errors import ConfigError
from dereps.layout import pose_layout
from dereps.promp import GaussianBasis, ProMP
from dereps.search_space import SearchSpace, key_instants, task_covariance
from dereps.tasks.spec import load_task


def _promp(task, n_basis: int = 30) -> ProMP:
    layout = pose_layout(task.n_arms)
    values = np.tile(np.r_[0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0], task.n_arms)
    return ProMP.from_constant(values, np.full(values.size, 1e-3), basis=GaussianBasis(n_basis),
                               layout=layout, duration=task.duration)


def test_the_key_instants_are_the_targets_and_the_sampled_transport() -> None:
    grasp = load_task("grasp")
    # the grasp at 2.0 s, then the transport [2.4, 5.0] s every <= spacing
    assert key_instants(grasp, 0.5) == pytest.approx(
        (2.0,) + tuple(2.4 + 2.6 * np.arange(7) / 6))  # ceil(2.6 / 0.5) + 1 = 7
    assert key_instants(grasp, 0.7) == pytest.approx(
        (2.0,) + tuple(2.4 + 2.6 * np.arange(5) / 4))  # ceil(2.6 / 0.7) + 1 = 5
    asm = load_task("assembly")
    assert key_instants(asm, 0.5) == tuple(sorted({p.time for p in asm.targets}))
    with pytest.raises(ConfigError, match="spacing must be finite and > 0"):
        key_instants(grasp, 0.0)


@pytest.mark.parametrize("task_name", ["grasp", "assembly"])
def test_the_added_std_is_the_set_one_at_the_key_instants_and_vanishes_far_from_them(task_name: str) -> None:
    task = load_task(task_name)
    promp = _promp(task)
    space = SearchSpace(pos_std=2e-3, rot_std=5e-3, spacing=0.3)
    C = task_covariance(promp, task, space)
    np.testing.assert_allclose(C, C.T, atol=0)
    assert np.linalg.eigvalsh(C).min() > -1e-18
    N = promp.n_basis
    instants = np.asarray(key_instants(task, space.spacing))
    t = np.linspace(0.0, task.duration, 401)
    phi, _ = promp.basis(t / task.duration)
    phi_k, _ = promp.basis(instants / task.duration)
    for dof, std in ((0, 2e-3), (2, 2e-3), (4, 2.5e-3), (7 + 1, 2e-3), (7 + 6, 2.5e-3)):
        blk = C[dof * N:(dof + 1) * N, dof * N:(dof + 1) * N]
        sd = np.sqrt(np.einsum("tn,nm,tm->t", phi, blk, phi))  # trajectory std of that DoF, m | quat unit
        at = np.sqrt(np.einsum("tn,nm,tm->t", phi_k, blk, phi_k))  # at the key instants
        assert at.max() == pytest.approx(std, rel=1e-9)  # normalised at the widest instant
        assert at.min() > 0.5 * std                      # every key instant gets variance
        far = np.min(np.abs(t[:, None] - instants[None, :]), axis=1) > 4 * space.spacing
        assert far.any()                                 # the task's start is far from every instant
        assert sd[far].max() < 0.02 * std                # nothing there
    # DoFs are independent: no cross-DoF blocks
    assert np.all(C[:N, N:2 * N] == 0)


def test_an_inactive_space_adds_nothing_and_bad_values_are_refused() -> None:
    task = load_task("grasp")
    assert not np.any(task_covariance(_promp(task), task, SearchSpace()))
    with pytest.raises(ConfigError, match="rot_std must be finite and >= 0"):
        SearchSpace(rot_std=float("nan"))
    with pytest.raises(ConfigError, match="spacing must be finite and > 0"):
        SearchSpace(pos_std=1e-3, spacing=-1.0)
    assert dataclasses.replace(SearchSpace(), pos_std=1e-3).active
