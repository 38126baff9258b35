"""The compiled tracking model (numba, the ``fast`` extra) against the numpy reference.

The kernel does the reference's operations element by element, each
correctly rounded, so the two agree bit for bit (tolerance 0): the backend's
``track`` and the stepper's ``track_interval`` stay the same arithmetic
whichever path runs.
"""

from __future__ import annotations

import numpy as np
import pytest

from dereps.robots import Rig
from dereps.robots.panda import Q_HOME, Q_MAX, Q_MIN
from dereps.sim import kinematic
from dereps.sim.kinematic import KinematicBackend, track_interval
from dereps.sim.scene import Scene

pytestmark = pytest.mark.skipif(kinematic._fast_track() is None, reason="numba is not installed or DEREPS_NUMBA=0")


def numpy_only(m: pytest.MonkeyPatch) -> None:
    m.setattr(kinematic, "_fast_track", lambda: None)
    m.setattr(kinematic, "_fast_track_grid", lambda: None)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("substeps", [1, 4])
@pytest.mark.parametrize("spread", [0.02, 0.6])
def test_compiled_track_equals_the_numpy_reference(
    monkeypatch: pytest.MonkeyPatch, seed: int, substeps: int, spread: float
) -> None:
    # spread 0.6: random walks that leave the limits (braking bounds, clipping);
    # 0.02: small motions around Q_HOME (far from every limit)
    rng = np.random.default_rng(seed)
    G = 60
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.08, G - 1))])
    walk = np.cumsum(spread * 0.2 * rng.standard_normal((5, 2, G, 7)), axis=2)
    start = Q_HOME + spread * rng.standard_normal((5, 2, 1, 7))
    target = start + walk
    be = KinematicBackend(Rig.dual_panda(), Scene(objects=(), grasps=()), substeps=substeps)
    fast = be.track(t, target)
    with monkeypatch.context() as m:
        numpy_only(m)
        ref = be.track(t, target)
    np.testing.assert_array_equal(fast[0], ref[0])
    np.testing.assert_array_equal(fast[1], ref[1])
    if spread > 0.1:
        assert np.any(fast[0] == Q_MIN) or np.any(fast[0] == Q_MAX)


@pytest.mark.parametrize("order", ["C", "F"])
def test_compiled_track_interval_equals_the_numpy_reference(
    monkeypatch: pytest.MonkeyPatch, order: str
) -> None:
    # a Fortran-ordered state cannot be written through flat views: numpy runs
    rng = np.random.default_rng(3)
    q = np.asarray(np.clip(Q_HOME + 0.8 * rng.standard_normal((4, 3, 7)), Q_MIN, Q_MAX), order=order)
    qd = np.asarray(rng.uniform(-1.0, 1.0, (4, 3, 7)), order=order)
    r_prev = np.clip(q + 0.1 * rng.standard_normal(q.shape), Q_MIN, Q_MAX)
    r_next = np.clip(r_prev + 0.3 * rng.standard_normal(q.shape), Q_MIN, Q_MAX)
    q_fast, qd_fast = q.copy(order=order), qd.copy(order=order)
    track_interval(q_fast, qd_fast, r_prev, r_next, 0.04, 0.1, 4)
    q_ref, qd_ref = q.copy(order=order), qd.copy(order=order)
    with monkeypatch.context() as m:
        numpy_only(m)
        track_interval(q_ref, qd_ref, r_prev, r_next, 0.04, 0.1, 4)
    assert not np.array_equal(q_fast, q)  # updated in place
    np.testing.assert_array_equal(q_fast, q_ref)
    np.testing.assert_array_equal(qd_fast, qd_ref)
