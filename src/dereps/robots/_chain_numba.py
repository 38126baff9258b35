"""Compiled fast paths of :class:`dereps.robots.arm_model.ArmModel` (needs numba): IK and FK.

The numpy code of :mod:`dereps.robots.arm_model` (its ``_chain`` and
:func:`dereps.robots.dls_ik.dls_ik_rows`) is the reference.  These are the
Panda's compiled loops (:mod:`dereps.robots._panda_numba`: the same error,
damping, trust region, clamping and iteration schedule, and the same shared
steps ``_task_error``, ``_geometric_jacobian``, ``_clamped_step``,
``_residual``) with the Panda's DH step replaced by the chain of an
:class:`ArmModel`: joint ``i`` moves the frame by its fixed transform
``F_i`` and turns it about its axis by ``q_i - r_i`` (Rodrigues, with the
constant ``[F_R | F_R K | F_R K^2]`` of ``ArmModel._B``), for any number of
joints.  Results agree with the numpy reference at rounding level (sums of
products and the 6 x 6 solve are ordered differently); a row's result never
depends on the other rows.

Importing this module imports numba; :mod:`dereps.robots.arm_model` imports
it lazily and falls back to numpy when numba is missing or ``DEREPS_NUMBA=0``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dereps.robots._panda_numba import (
    _clamped_step,
    _geometric_jacobian,
    _matrix_quat,
    _quat_matrix,
    _residual,
    _task_error,
)


@njit(cache=True, error_model="numpy")
def _chain(q, jpos, B, axis, ref, ee_pos, ee_R, R, M, zs, ps, tcp):  # pragma: no cover
    """Joint axes ``zs`` (n, 3), anchors ``ps`` (n, 3) m and end-effector frame ``tcp`` (4, 3).

    ``tcp`` rows are the end effector's x, y, z axes and origin (m), base
    frame, as in :mod:`dereps.robots._panda_numba`.  ``R`` (3, 3) and ``M``
    (3, 9) are work space.  The operations of ``ArmModel._chain``.
    """
    n = q.shape[0]
    for a in range(3):
        for b in range(3):
            R[a, b] = 1.0 if a == b else 0.0
    p0, p1, p2 = 0.0, 0.0, 0.0
    for i in range(n):
        p0 += R[0, 0] * jpos[i, 0] + R[0, 1] * jpos[i, 1] + R[0, 2] * jpos[i, 2]
        p1 += R[1, 0] * jpos[i, 0] + R[1, 1] * jpos[i, 1] + R[1, 2] * jpos[i, 2]
        p2 += R[2, 0] * jpos[i, 0] + R[2, 1] * jpos[i, 1] + R[2, 2] * jpos[i, 2]
        for a in range(3):
            for k in range(9):
                M[a, k] = R[a, 0] * B[i, 0, k] + R[a, 1] * B[i, 1, k] + R[a, 2] * B[i, 2, k]
        th = q[i] - ref[i]
        s = math.sin(th)
        c1 = 1.0 - math.cos(th)
        for a in range(3):
            for b in range(3):
                R[a, b] = M[a, b] + s * M[a, 3 + b] + c1 * M[a, 6 + b]
        for a in range(3):
            zs[i, a] = R[a, 0] * axis[i, 0] + R[a, 1] * axis[i, 1] + R[a, 2] * axis[i, 2]
        ps[i, 0] = p0
        ps[i, 1] = p1
        ps[i, 2] = p2
    for a in range(3):
        tcp[3, a] = ((p0, p1, p2)[a] + R[a, 0] * ee_pos[0] + R[a, 1] * ee_pos[1]
                     + R[a, 2] * ee_pos[2])
        for k in range(3):  # tcp[k, a] = R_ee[a, k], R_ee = R ee_R
            tcp[k, a] = R[a, 0] * ee_R[0, k] + R[a, 1] * ee_R[1, k] + R[a, 2] * ee_R[2, k]


@njit(cache=True, error_model="numpy")
def ik_rows(
    p_t, q_t, q0, q_rest, qmin, qmax, jpos, B, axis, ref, ee_pos, ee_R,
    lam02, iters_first, iters_per_step, iters_extra, k_null, max_task, max_joint,
    conv2, conv2_extra, far2, extrapolate, out, pos_err, rot_err,
):  # pragma: no cover
    """The loop of :meth:`ArmModel.ik`, row by row, for a chain of ``nj`` joints.

    Parameters
    ----------
    p_t : ndarray, shape (n, G, 3)
        Target end-effector positions, m, base frame.
    q_t : ndarray, shape (n, G, 4)
        Target unit quaternions (w, x, y, z).
    q0, q_rest : ndarray, shape (n, nj)
        Initial joints of step 0 (within the limits) and the null-space posture, rad.
    qmin, qmax : ndarray, shape (nj,)
        Joint limits, rad.
    jpos, B, axis, ref, ee_pos, ee_R
        The chain: ``ArmModel.joint_pos`` (nj, 3), ``_B`` (nj, 3, 9),
        ``joint_axis`` (nj, 3), ``joint_ref`` (nj,), ``ee_pos`` (3,), ``_ee_R`` (3, 3).
    lam02, iters_first, iters_per_step, iters_extra, k_null, max_task, max_joint
        The validated options of :meth:`ArmModel.ik` (``lam02`` = damping
        squared; ``k_null`` 0 for ``nj <= 6``).
    conv2, conv2_extra, far2 : ndarray, shape (2,)
        Squared position (m^2) and rotation (rad^2) thresholds of the schedule.
    extrapolate : bool
    out : ndarray, shape (n, G, nj)
        Written: the solutions, rad.
    pos_err, rot_err : ndarray, shape (n, G)
        Written: the residuals of ``out``, m and rad.
    """
    n, G = p_t.shape[0], p_t.shape[1]
    nj = q0.shape[1]
    R = np.empty((3, 3))
    M = np.empty((3, 9))
    zs = np.empty((nj, 3))
    ps = np.empty((nj, 3))
    tcp = np.empty((4, 3))
    J = np.empty((6, nj))
    e = np.empty(6)
    u = np.empty(6)
    v = np.empty(3)
    q = np.empty(nj)
    z = np.empty(nj)
    zk = np.empty(nj)
    dq = np.empty(nj)
    dq_c = np.empty(nj)
    q_new = np.empty(nj)
    hi = np.zeros(nj, dtype=np.bool_)
    lo = np.zeros(nj, dtype=np.bool_)
    A = np.empty((6, 6))
    L = np.empty((6, 6))
    x = np.empty(6)
    R_t = np.empty((3, 3))  # target rotation of the current step
    for r in range(n):
        for j in range(nj):
            q[j] = q0[r, j]
        for g in range(G):
            if g >= 2 and extrapolate:
                for j in range(nj):
                    q[j] = min(max(2.0 * out[r, g - 1, j] - out[r, g - 2, j], qmin[j]), qmax[j])
            n_fixed = iters_first if g == 0 else iters_per_step + (1 if (g == 1 and extrapolate) else 0)
            n_total = n_fixed if g == 0 else n_fixed + iters_extra
            _quat_matrix(q_t[r, g], R_t)
            hard = False
            for it in range(n_total):
                _chain(q, jpos, B, axis, ref, ee_pos, ee_R, R, M, zs, ps, tcp)
                sq0, sq1 = _task_error(p_t[r, g], q_t[r, g], R_t, tcp, e, v)
                if g == 0 and not (sq0 > conv2[0] or sq1 > conv2[1]):
                    break  # converged: the row stops updating
                if g > 0 and it >= n_fixed and not (
                        hard and (sq0 > conv2_extra[0] or sq1 > conv2_extra[1])):
                    break
                s0 = min(1.0, max_task / math.sqrt(max(sq0, 1e-24)))
                s1 = min(1.0, max_task / math.sqrt(max(sq1, 1e-24)))
                for i in range(3):
                    e[i] *= s0
                    e[3 + i] *= s1
                lam2 = lam02 + 0.5 * (sq0 * (s0 * s0) + sq1 * (s1 * s1))
                _geometric_jacobian(tcp, zs, ps, J)
                for j in range(nj):
                    z[j] = k_null * (q_rest[r, j] - q[j])
                clamped = _clamped_step(J, e, z, lam2, max_joint, q, qmin, qmax, A, L, x, u, zk,
                                        dq, dq_c, q_new, hi, lo)
                if g > 0 and it == n_fixed - 1:
                    hard = iters_extra > 0 and (s0 < 1.0 or s1 < 1.0 or sq0 > far2[0]
                                                or sq1 > far2[1] or clamped)
                    if not hard:
                        break
            for j in range(nj):
                out[r, g, j] = q[j]
        for g in range(G):  # residuals of the final solutions
            _chain(out[r, g], jpos, B, axis, ref, ee_pos, ee_R, R, M, zs, ps, tcp)
            pos_err[r, g], rot_err[r, g] = _residual(p_t[r, g], q_t[r, g], tcp, R_t, v)


@njit(cache=True, error_model="numpy")
def fk_rows(q, jpos, B, axis, ref, ee_pos, ee_R, pos, quat):  # pragma: no cover
    """End-effector poses of joint rows (n, nj): ``pos`` (n, 3) m, ``quat`` (n, 4), ``w >= 0``."""
    nj = q.shape[1]
    R = np.empty((3, 3))
    M = np.empty((3, 9))
    zs = np.empty((nj, 3))
    ps = np.empty((nj, 3))
    tcp = np.empty((4, 3))
    for r in range(q.shape[0]):
        _chain(q[r], jpos, B, axis, ref, ee_pos, ee_R, R, M, zs, ps, tcp)
        for a in range(3):
            pos[r, a] = tcp[3, a]
        w, x, y, z = _matrix_quat(tcp)
        quat[r, 0] = w
        quat[r, 1] = x
        quat[r, 2] = y
        quat[r, 3] = z
