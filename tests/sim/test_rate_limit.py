"""Tests of :mod:`dereps.sim.rate_limit`."""

from __future__ import annotations

import numpy as np

from dereps.sim.rate_limit import rate_limit


def test_within_the_limits_the_stream_is_unchanged() -> None:
    """A command within the limits passes unchanged (to rounding)."""
    dt = 0.002
    t = np.arange(0.0, 1.0, dt)
    pos = np.stack([0.2 * (1 - np.cos(2 * t)), -0.1 * t**2], axis=1)  # starts at rest
    out, vel = rate_limit(pos, dt, np.array([2.0, 2.0]), np.array([10.0, 10.0]))
    np.testing.assert_allclose(out, pos, atol=1e-12)
    np.testing.assert_allclose(vel[1:], np.diff(pos, axis=0) / dt, atol=1e-9)


def test_speed_and_acceleration_stay_within_the_limits() -> None:
    """A step of 1 rad: |v| <= qd_max, |dv| <= qdd_max dt at every step, and it arrives."""
    rng = np.random.default_rng(0)
    dt = 0.002
    N = 2000
    pos = np.zeros((N, 3))
    pos[10:] = rng.uniform(-1.0, 1.0, size=3)
    vmax, amax = np.array([2.0, 1.0, 2.6]), np.array([10.0, 5.0, 20.0])
    out, vel = rate_limit(pos, dt, vmax, amax)
    assert np.all(np.abs(vel) <= vmax + 1e-12)
    assert np.all(np.abs(np.diff(vel, axis=0)) <= amax * dt + 1e-12)
    np.testing.assert_allclose(np.diff(out, axis=0), vel[1:] * dt, atol=1e-12)
    # no braking ahead: it overshoots, then settles on the target
    np.testing.assert_allclose(out[-1], pos[-1], atol=1e-3)
