"""The compiled IK loop and FK (numba, the ``fast`` extra) against the numpy reference.

:func:`dereps.robots.panda.ik_trajectory` and :func:`~dereps.robots.panda.fk`
run compiled code when numba is installed; the numpy code is the reference.
The IK runs the same algorithm, so on well-conditioned batches the two agree
to rounding: here within 1e-9 rad on a seeded batch that clamps joints at
their limits, hits the trust region, runs the extra iterations of hard rows
and starts beyond the large-angle branch of the rotation error.  The FK does
the reference's operations one by one (within a few ulps).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

import dereps.robots
from dereps.robots import panda
from dereps.robots.panda import Q_HOME, Q_MAX, Q_MIN, fk, ik_trajectory
from dereps.rotations import quat_angle, quat_exp, quat_multiply

needs_numba = pytest.mark.skipif(panda._fast_ik() is None, reason="numba is not installed or DEREPS_NUMBA=0")

TOL_FK = 1e-14  # m, and quaternion components: a few ulps

TOL_Q = 1e-9  # rad
TOL_RESIDUAL = 1e-9  # m and rad: residuals move with q


def hard_batch(seed: int, K: int = 24, G: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets (K, G, 3|4) and initial joints (K, 7) that exercise every branch of the loop.

    Rows 0-5 drive the elbow into its lower limit (clamping), rows 9-14 jump
    by up to 26 cm halfway (trust region, extra iterations), rows 15-17 start
    166 deg from their target orientation (the large-angle rotation error).
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, G)[:, None]
    amp = rng.uniform(0.1, 0.5, (K, 1, 7))
    f = rng.uniform(0.3, 1.2, (K, 1, 7))
    ph = rng.uniform(0, 2 * np.pi, (K, 1, 7))
    q = Q_HOME + amp * (np.sin(2 * np.pi * f * t + ph) - np.sin(ph))
    q[:6, :, 3] = np.minimum(q[:6, :, 3], Q_MIN[3] + 0.05 * np.sin(2 * np.pi * t[:, 0]))
    q = np.clip(q, Q_MIN, Q_MAX)
    pos, quat = fk(q)
    pos[9:15, G // 2 :] += rng.uniform(-0.15, 0.15, (6, 1, 3))
    quat[15:18] = quat_multiply(quat[15:18], quat_exp(np.array([0.0, 0.0, 2.9])))
    return pos, quat, q[:, 0]


def reference(monkeypatch: pytest.MonkeyPatch, *args, **kw) -> panda.IKResult:
    """``ik_trajectory`` by the numpy loop (and numpy FK)."""
    with monkeypatch.context() as m:
        m.setattr(panda, "_fast_ik", lambda: None)
        m.setattr(panda, "_fast_fk", lambda: None)
        return ik_trajectory(*args, **kw)


def test_the_batch_exercises_every_branch() -> None:
    pos, quat, q0 = hard_batch(12)
    res = ik_trajectory(pos, quat, q0)
    assert np.sum(res.q[:6] == Q_MIN) > 10  # clamped exactly to the limit
    jump = np.linalg.norm(pos[9:15, 20] - pos[9:15, 19], axis=-1)
    assert np.any(jump > 0.1)  # beyond max_task_step: the trust region
    assert np.all(jump > 3e-3)  # beyond 3 tol_pos: extra iterations
    assert np.all(quat_angle(fk(q0[15:18])[1], quat[15:18, 0]) > np.deg2rad(150))


@needs_numba
@pytest.mark.parametrize("seed", [12, 13])
@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"iters_extra": 0},
        {"extrapolate": False, "iters_per_step": 2},
        {"damping": 0.05, "nullspace_gain": 0.0, "max_joint_step": 0.05},
    ],
)
def test_compiled_ik_equals_the_numpy_reference(
    monkeypatch: pytest.MonkeyPatch, seed: int, kw: dict
) -> None:
    pos, quat, q0 = hard_batch(seed)
    fast = ik_trajectory(pos, quat, q0, **kw)
    ref = reference(monkeypatch, pos, quat, q0, **kw)
    assert np.max(np.abs(fast.q - ref.q)) <= TOL_Q
    np.testing.assert_allclose(fast.pos_error, ref.pos_error, rtol=0, atol=TOL_RESIDUAL)
    np.testing.assert_allclose(fast.rot_error, ref.rot_error, rtol=0, atol=TOL_RESIDUAL)
    np.testing.assert_array_equal(fast.ok, ref.ok)
    assert np.all(fast.q >= Q_MIN) and np.all(fast.q <= Q_MAX)


@needs_numba
def test_compiled_ik_handles_unreachable_targets_as_the_reference(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # far out of reach the damped steps are ill-conditioned and rounding
    # grows; the solutions still agree closely and fail alike
    pos = np.array([[[0.3, 0.0, 0.5], [2.0, 0.0, 0.5], [1.5, 0.5, 0.2]]])
    quat = np.broadcast_to(fk(Q_HOME)[1], (1, 3, 4))
    fast = ik_trajectory(pos, quat, Q_HOME)
    ref = reference(monkeypatch, pos, quat, Q_HOME)
    assert np.max(np.abs(fast.q - ref.q)) <= 1e-6
    np.testing.assert_array_equal(fast.ok, ref.ok)
    assert not fast.ok[0]


@needs_numba
def test_compiled_fk_equals_the_numpy_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    # joints beyond the limits too: every branch of Shepperd's method, both signs of w
    rng = np.random.default_rng(21)
    q = rng.uniform(Q_MIN - 1.0, Q_MAX + 1.0, (3, 500, 7))
    q[0, :5] = 0.0  # the stretched posture: exact zeros and ones in the rotation
    pos, quat = fk(q)
    with monkeypatch.context() as m:
        m.setattr(panda, "_fast_fk", lambda: None)
        pos_ref, quat_ref = fk(q)
    assert pos.shape == (3, 500, 3) and quat.shape == (3, 500, 4)
    np.testing.assert_allclose(pos, pos_ref, rtol=0, atol=TOL_FK)
    np.testing.assert_allclose(quat, quat_ref, rtol=0, atol=TOL_FK)
    assert np.all(quat[..., 0] >= 0)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_row_does_not_depend_on_the_batch_on_either_path(
    monkeypatch: pytest.MonkeyPatch, compiled: bool
) -> None:
    if compiled and panda._fast_ik() is None:
        pytest.skip("numba is not installed or DEREPS_NUMBA=0")
    if not compiled:
        monkeypatch.setattr(panda, "_fast_ik", lambda: None)
        monkeypatch.setattr(panda, "_fast_fk", lambda: None)
    pos, quat, q0 = hard_batch(14)
    batch = ik_trajectory(pos, quat, q0)
    for k in (0, 10, 16):
        one = ik_trajectory(pos[k : k + 1], quat[k : k + 1], q0[k : k + 1])
        np.testing.assert_array_equal(one.q[0], batch.q[k])
        np.testing.assert_array_equal(one.pos_error[0], batch.pos_error[k])


def test_the_numpy_loop_runs_without_numba_or_when_disabled(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pos, quat = fk(Q_HOME + 0.05)
    expected = reference(monkeypatch, pos[None, None], quat[None, None], Q_HOME)
    try:
        with monkeypatch.context() as m:
            m.setenv("DEREPS_NUMBA", "0")
            panda._fast_ik.cache_clear()
            panda._fast_fk.cache_clear()
            assert panda._fast_ik() is None and panda._fast_fk() is None
        with monkeypatch.context() as m:
            m.setitem(sys.modules, "numba", None)  # import numba raises ImportError
            m.delitem(sys.modules, "dereps.robots._panda_numba", raising=False)
            m.delattr(dereps.robots, "_panda_numba", raising=False)
            panda._fast_ik.cache_clear()
            panda._fast_fk.cache_clear()
            assert panda._fast_ik() is None and panda._fast_fk() is None
            res = ik_trajectory(pos[None, None], quat[None, None], Q_HOME)
            np.testing.assert_array_equal(res.q, expected.q)
    finally:
        panda._fast_ik.cache_clear()
        panda._fast_fk.cache_clear()
