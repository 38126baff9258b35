"""Shared fixtures of the MuJoCo backend tests."""

from __future__ import annotations

import pytest

pytest.importorskip("mujoco")

from dereps.robots.rig import Rig  # noqa: E402

from ._helpers import Q_START, board_scene  # noqa: E402


@pytest.fixture(scope="session")
def dual_rig() -> Rig:
    return Rig.dual_panda(q_init=Q_START)


@pytest.fixture(scope="session")
def board_backend(dual_rig):
    from dereps.sim.mujoco import MujocoBackend

    be = MujocoBackend(dual_rig, board_scene(), nthread=2)
    yield be
    be.close()
