"""Compiled fast path of :func:`dereps.sim.kinematic.track_interval` (needs numba).

The numpy implementation in :mod:`dereps.sim.kinematic` is the reference.
This kernel runs the same operations element by element (the same
reference ramp, lag, braking-aware velocity bounds, acceleration limit and
clipping, and the same batch-wide decision whether the braking bounds are
needed), all of them correctly rounded, so it reproduces the reference to
the last bit.

Importing this module imports numba; :mod:`dereps.sim.kinematic` imports it
lazily and falls back to numpy when numba is missing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def track_rows(
    q, qd, r_prev, r_next, h, k_lag, substeps, vmax, vmin, amax, qmax, qmin
):  # pragma: no cover
    """One grid interval of the tracking model, in place, over flattened joints.

    Parameters
    ----------
    q, qd : ndarray, shape (m,)
        Joint positions (rad) and velocities (rad/s); overwritten.
    r_prev, r_next : ndarray, shape (m,)
        Joint targets at the start and the end of the interval, rad.
    h : float
        Substep, s.
    k_lag : float
        ``(1 - exp(-h / tau)) / h``, 1/s.
    substeps : int
        Substeps in the interval.
    vmax, vmin, amax, qmax, qmin : ndarray, shape (m,)
        The limits of :func:`dereps.sim.kinematic.joint_limit_arrays`.
    """
    m = q.shape[0]
    S = substeps
    near = False
    for i in range(m):
        ah = amax[i] * h
        margin = vmax[i] * ((vmax[i] + ah) / (2.0 * amax[i]) + h * S)
        if (qmax[i] - q[i] < margin) or (q[i] - qmin[i] < margin):
            near = True
            break
    ref = np.empty(m)
    step = np.empty(m)
    ah = np.empty(m)
    half_ah = np.empty(m)
    half_ah2 = np.empty(m)
    two_a = np.empty(m)
    for i in range(m):
        ref[i] = r_prev[i]
        step[i] = (r_next[i] - r_prev[i]) / S
        ah[i] = amax[i] * h
        half_ah[i] = 0.5 * ah[i]
        half_ah2[i] = half_ah[i] * half_ah[i]
        two_a[i] = 2.0 * amax[i]
    # substeps outside, joints inside: the joints are independent, so the
    # inner loop pipelines (and the order does not change any result)
    for _ in range(S):
        for i in range(m):
            ref[i] += step[i]
            qi = q[i]
            v = (ref[i] - qi) * k_lag
            if near:
                hi = math.sqrt(half_ah2[i] + two_a[i] * max(qmax[i] - qi, 0.0)) - half_ah[i]
                lo = math.sqrt(half_ah2[i] + two_a[i] * max(qi - qmin[i], 0.0)) - half_ah[i]
                hi = min(hi, vmax[i])
                lo = min(lo, vmax[i])
                v = min(v, hi)
                v = max(v, -lo)
            else:
                v = min(v, vmax[i])
                v = max(v, vmin[i])
            v = min(v, qd[i] + ah[i])
            v = max(v, qd[i] - ah[i])
            qi += v * h
            if near:
                qi = min(qi, qmax[i])
                qi = max(qi, qmin[i])
            q[i] = qi
            qd[i] = v


@njit(cache=True, error_model="numpy")
def track_grid(
    q_out, qd_out, r, h, k_lag, substeps, vmax, vmin, amax, qmax, qmin
):  # pragma: no cover
    """:func:`track_rows` chained over a grid, as :meth:`KinematicBackend.track`.

    Parameters
    ----------
    q_out, qd_out : ndarray, shape (G, m)
        Written: joint positions (rad) and velocities (rad/s) at the grid
        steps; row 0 must hold the initial state.
    r : ndarray, shape (G, m)
        Joint targets at the grid steps, rad, within the limits.
    h, k_lag : ndarray, shape (G - 1,)
        Substep (s) and lag factor (1/s) of each interval.
    substeps : int
    vmax, vmin, amax, qmax, qmin : ndarray, shape (m,)
    """
    m = r.shape[1]
    q = np.empty(m)
    qd = np.empty(m)
    for i in range(m):
        q[i] = q_out[0, i]
        qd[i] = qd_out[0, i]
    for g in range(1, r.shape[0]):
        track_rows(q, qd, r[g - 1], r[g], h[g - 1], k_lag[g - 1], substeps,
                   vmax, vmin, amax, qmax, qmin)
        for i in range(m):  # explicit copies: cheaper to compile than slice assignment
            q_out[g, i] = q[i]
            qd_out[g, i] = qd[i]
