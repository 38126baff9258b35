"""The compiled IK loop of :class:`ArmModel` (numba, the ``fast`` extra) against the numpy reference.

:meth:`ArmModel.ik` runs :func:`dereps.robots._chain_numba.ik_rows` when numba
is installed; the numpy loop (:func:`dereps.robots.dls_ik.dls_ik_rows`) is the
reference.  Same algorithm, so on rows both solve they agree to rounding
(here within 1e-9 rad) on seeded batches that clamp joints at their limits,
hit the trust region and run the extra iterations; rows neither solves may
end anywhere, but both flag them.  The FK does the chain's operations (a few
ulps).  Each built-in arm from a model file, a 6- and two 7-joint chains.
"""

from __future__ import annotations

import numpy as np
import pytest

import dereps.robots.arm_model as arm_model
from dereps.compiled import numba_enabled
from dereps.robots.arms import builtin_arm

from ..robosuite_models import needs_robosuite

needs_numba = pytest.mark.skipif(not numba_enabled(), reason="numba is not installed or DEREPS_NUMBA=0")

TOL_Q = 1e-9  # rad
TOL_RESIDUAL = 1e-9  # m and rad
TOL_FK = 1e-13  # m and quaternion components

TOOLS = {"ur5e": ([0.0, 0.0, 0.15], [0.0, 0.0, 0.0, 1.0]),
         "iiwa": ([0.0, 0.0, 0.1034], [1.0, 0.0, 0.0, 0.0]),
         "xarm7": ([0.0, 0.0, 0.12], [1.0, 0.0, 0.0, 0.0])}


def hard_batch(arm, seed: int, K: int = 16, G: int = 40):
    """Targets (K, G, 3|4) from joint motions, some pushed into a limit or made to jump 20 cm."""
    rng = np.random.default_rng(seed)
    lo, hi = np.maximum(arm.limits.q_min, -2.5), np.minimum(arm.limits.q_max, 2.5)
    mid = 0.5 * (lo + hi)
    t = np.linspace(0.0, 1.0, G)[:, None]
    n = arm.n_joints
    amp = rng.uniform(0.1, 0.4, (K, 1, n))
    ph = rng.uniform(0, 2 * np.pi, (K, 1, n))
    q = np.clip(mid + 0.3 + amp * (np.sin(2 * np.pi * t + ph) - np.sin(ph)), lo, hi)
    pos, quat = arm.fk(q)
    pos[4:8, G // 2:] += rng.uniform(-0.12, 0.12, (4, 1, 3))  # trust region, extra iterations
    return pos, quat, q[:, 0]


def _numpy(monkeypatch, arm, *args, **kw):
    with monkeypatch.context() as m:
        m.setattr(arm_model, "numba_enabled", lambda: False)
        return arm.ik(*args, **kw)


@needs_robosuite
@needs_numba
@pytest.mark.parametrize("name", sorted(TOOLS))
@pytest.mark.parametrize("kw", [{}, {"iters_extra": 0}, {"damping": 0.05, "max_joint_step": 0.05}],
                         ids=["defaults", "no-extra", "damped"])
def test_the_compiled_ik_is_the_numpy_ik(monkeypatch, name: str, kw: dict) -> None:
    arm = builtin_arm(name, tcp_offset=TOOLS[name])
    pos, quat, q0 = hard_batch(arm, seed=5)
    fast = arm.ik(pos, quat, q0, **kw)
    ref = _numpy(monkeypatch, arm, pos, quat, q0, **kw)
    np.testing.assert_array_equal(fast.ok, ref.ok)
    both = fast.ok & ref.ok
    assert both.sum() >= 4  # rows both solve: the comparison has weight
    np.testing.assert_allclose(fast.q[both], ref.q[both], atol=TOL_Q, rtol=0)
    np.testing.assert_allclose(fast.pos_error[both], ref.pos_error[both], atol=TOL_RESIDUAL, rtol=0)
    np.testing.assert_allclose(fast.rot_error[both], ref.rot_error[both], atol=TOL_RESIDUAL, rtol=0)
    assert np.all(fast.q >= arm.limits.q_min) and np.all(fast.q <= arm.limits.q_max)


@needs_robosuite
@needs_numba
@pytest.mark.parametrize("name", sorted(TOOLS))
def test_the_compiled_fk_is_the_chain(name: str) -> None:
    from dereps.robots import _chain_numba

    arm = builtin_arm(name, tcp_offset=TOOLS[name])
    rng = np.random.default_rng(1)
    q = rng.uniform(np.maximum(arm.limits.q_min, -3), np.minimum(arm.limits.q_max, 3), (50, arm.n_joints))
    pos, quat = np.empty((50, 3)), np.empty((50, 4))
    _chain_numba.fk_rows(q, arm.joint_pos, np.ascontiguousarray(arm._B), arm.joint_axis,
                         arm.joint_ref, arm.ee_pos, np.ascontiguousarray(arm._ee_R), pos, quat)
    p_ref, q_ref = arm.fk(q)
    np.testing.assert_allclose(pos, p_ref, atol=TOL_FK, rtol=0)
    sign = np.sign(np.sum(quat * q_ref, axis=-1, keepdims=True))
    np.testing.assert_allclose(quat, sign * q_ref, atol=TOL_FK, rtol=0)
