"""Compiled fast paths of :mod:`dereps.robots.panda` (needs numba): IK and TCP FK.

The numpy implementation in :mod:`dereps.robots.panda` is the reference.
:func:`ik_rows` runs the same algorithm as
:func:`~dereps.robots.panda.ik_trajectory` (the same chain, error, damping,
trust region, clamping and iteration schedule, operation by operation) row
by row in compiled loops instead of vectorised over rows, which removes
numpy's per-call overhead on small arrays; :func:`fk_rows` is
:func:`~dereps.robots.panda.fk`.  Two things differ at rounding level only:
the 6 x 6 system ``(J J^T + lambda^2 I) x = r`` is solved by Cholesky (the
reference calls LAPACK's LU solver), and sums of products and the sine and
cosine may be rounded differently.  A row's result never depends on the
other rows (each row is a separate loop).

Importing this module imports numba; :mod:`dereps.robots.panda` imports it
lazily and falls back to numpy when numba is missing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_EPS = 1e-12  # as dereps.rotations._EPS


@njit(cache=True, error_model="numpy")
def _chain(q, dh_a, dh_d, ca, sa, c_hand, s_hand, d_tcp, zs, ps, tcp):  # pragma: no cover
    """Joint axes ``zs`` (7, 3), origins ``ps`` (7, 3) m and TCP frame ``tcp`` (4, 3).

    ``tcp`` rows are the TCP x, y, z axes and origin (m), base frame; the
    operations are those of :func:`dereps.robots.panda._chain`.
    """
    x0, x1, x2 = 1.0, 0.0, 0.0
    y0, y1, y2 = 0.0, 1.0, 0.0
    z0, z1, z2 = 0.0, 0.0, 1.0
    p0, p1, p2 = 0.0, 0.0, 0.0
    for i in range(7):
        a = dh_a[i]
        if a != 0.0:
            p0 = p0 + a * x0
            p1 = p1 + a * x1
            p2 = p2 + a * x2
        c_a = ca[i]
        s_a = sa[i]
        if s_a == 1.0:
            y0, y1, y2, z0, z1, z2 = z0, z1, z2, -y0, -y1, -y2
        elif s_a == -1.0:
            y0, y1, y2, z0, z1, z2 = -z0, -z1, -z2, y0, y1, y2
        elif s_a != 0.0 or c_a != 1.0:
            y0, y1, y2, z0, z1, z2 = (
                c_a * y0 + s_a * z0, c_a * y1 + s_a * z1, c_a * y2 + s_a * z2,
                c_a * z0 - s_a * y0, c_a * z1 - s_a * y1, c_a * z2 - s_a * y2,
            )
        ci = math.cos(q[i])
        si = math.sin(q[i])
        x0, x1, x2, y0, y1, y2 = (
            ci * x0 + si * y0, ci * x1 + si * y1, ci * x2 + si * y2,
            ci * y0 - si * x0, ci * y1 - si * x1, ci * y2 - si * x2,
        )
        d = dh_d[i]
        if d != 0.0:
            p0 = p0 + d * z0
            p1 = p1 + d * z1
            p2 = p2 + d * z2
        zs[i, 0] = z0
        zs[i, 1] = z1
        zs[i, 2] = z2
        ps[i, 0] = p0
        ps[i, 1] = p1
        ps[i, 2] = p2
    tcp[0, 0] = c_hand * x0 + s_hand * y0
    tcp[0, 1] = c_hand * x1 + s_hand * y1
    tcp[0, 2] = c_hand * x2 + s_hand * y2
    tcp[1, 0] = c_hand * y0 - s_hand * x0
    tcp[1, 1] = c_hand * y1 - s_hand * x1
    tcp[1, 2] = c_hand * y2 - s_hand * x2
    tcp[2, 0] = z0
    tcp[2, 1] = z1
    tcp[2, 2] = z2
    tcp[3, 0] = p0 + d_tcp * z0
    tcp[3, 1] = p1 + d_tcp * z1
    tcp[3, 2] = p2 + d_tcp * z2


@njit(cache=True, error_model="numpy")
def _quat_matrix(qv, R):  # pragma: no cover
    """Rotation matrix ``R`` (3, 3) of the quaternion ``qv`` (4,), as :func:`dereps.rotations.quat_to_matrix`."""
    n = max(math.sqrt(qv[0] * qv[0] + qv[1] * qv[1] + qv[2] * qv[2] + qv[3] * qv[3]), _EPS)
    w, x, y, z = qv[0] / n, qv[1] / n, qv[2] / n, qv[3] / n
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True, error_model="numpy")
def _log_parts(R_t, tcp, v):  # pragma: no cover
    """Skew part ``v`` of ``R_e = R_t R_c^T`` (written), ``|v|`` and ``tr R_e``.

    ``R_c`` has the columns ``tcp[0], tcp[1], tcp[2]``: ``R_c[b, k] = tcp[k, b]``.
    As :func:`dereps.robots.panda._log_parts`.
    """
    # R_e[a, b] = sum_k R_t[a, k] R_c[b, k]
    e00 = R_t[0, 0] * tcp[0, 0] + R_t[0, 1] * tcp[1, 0] + R_t[0, 2] * tcp[2, 0]
    e11 = R_t[1, 0] * tcp[0, 1] + R_t[1, 1] * tcp[1, 1] + R_t[1, 2] * tcp[2, 1]
    e22 = R_t[2, 0] * tcp[0, 2] + R_t[2, 1] * tcp[1, 2] + R_t[2, 2] * tcp[2, 2]
    e21 = R_t[2, 0] * tcp[0, 1] + R_t[2, 1] * tcp[1, 1] + R_t[2, 2] * tcp[2, 1]
    e12 = R_t[1, 0] * tcp[0, 2] + R_t[1, 1] * tcp[1, 2] + R_t[1, 2] * tcp[2, 2]
    e02 = R_t[0, 0] * tcp[0, 2] + R_t[0, 1] * tcp[1, 2] + R_t[0, 2] * tcp[2, 2]
    e20 = R_t[2, 0] * tcp[0, 0] + R_t[2, 1] * tcp[1, 0] + R_t[2, 2] * tcp[2, 0]
    e10 = R_t[1, 0] * tcp[0, 0] + R_t[1, 1] * tcp[1, 0] + R_t[1, 2] * tcp[2, 0]
    e01 = R_t[0, 0] * tcp[0, 1] + R_t[0, 1] * tcp[1, 1] + R_t[0, 2] * tcp[2, 1]
    tr = e00 + e11 + e22
    v[0] = e21 - e12
    v[1] = e02 - e20
    v[2] = e10 - e01
    sn = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return sn, tr


@njit(cache=True, error_model="numpy")
def _matrix_quat(tcp):  # pragma: no cover
    """Unit quaternion (w, x, y, z), ``w >= 0``, of the TCP rotation (columns ``tcp[0:3]``).

    As :func:`dereps.rotations.matrix_to_quat` (Shepperd's branch selection)
    of ``R_c[b, k] = tcp[k, b]``.
    """
    m00, m11, m22 = tcp[0, 0], tcp[1, 1], tcp[2, 2]
    r21, r12 = tcp[1, 2], tcp[2, 1]  # R_c[2, 1], R_c[1, 2]
    r02, r20 = tcp[2, 0], tcp[0, 2]
    r10, r01 = tcp[0, 1], tcp[1, 0]
    tr = m00 + m11 + m22
    best = 0
    top = tr
    if m00 > top:
        best, top = 1, m00
    if m11 > top:
        best, top = 2, m11
    if m22 > top:
        best = 3
    if best == 0:
        w, x, y, z = 1 + tr, r21 - r12, r02 - r20, r10 - r01
    elif best == 1:
        w, x, y, z = r21 - r12, 1 + m00 - m11 - m22, r01 + r10, r02 + r20
    elif best == 2:
        w, x, y, z = r02 - r20, r01 + r10, 1 - m00 + m11 - m22, r12 + r21
    else:
        w, x, y, z = r10 - r01, r02 + r20, r12 + r21, 1 - m00 - m11 + m22
    nq = max(math.sqrt(w * w + x * x + y * y + z * z), _EPS)
    w, x, y, z = w / nq, x / nq, y / nq, z / nq
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return w, x, y, z


@njit(cache=True, error_model="numpy")
def _rot_error_big(q_t, tcp, v):  # pragma: no cover
    """``quat_log(q_t * conj(matrix_to_quat(R_c)))`` into ``v`` (large angles).

    As :func:`dereps.rotations.matrix_to_quat`, :func:`~dereps.rotations.quat_multiply`
    and :func:`~dereps.rotations.quat_log`.
    """
    w, x, y, z = _matrix_quat(tcp)
    # conj(q_c) and a * b, a = q_t
    bw, bx, by, bz = w, -x, -y, -z
    aw, ax, ay, az = q_t[0], q_t[1], q_t[2], q_t[3]
    dw = aw * bw - ax * bx - ay * by - az * bz
    dx = aw * bx + ax * bw + ay * bz - az * by
    dy = aw * by - ax * bz + ay * bw + az * bx
    dz = aw * bz + ax * by - ay * bx + az * bw
    nd = max(math.sqrt(dw * dw + dx * dx + dy * dy + dz * dz), _EPS)
    dw, dx, dy, dz = dw / nd, dx / nd, dy / nd, dz / nd
    if dw < 0:
        dw, dx, dy, dz = -dw, -dx, -dy, -dz
    s = math.sqrt(dx * dx + dy * dy + dz * dz)
    angle = 2.0 * math.atan2(s, dw)
    scale = angle / max(s, _EPS) if s > 1e-8 else 2.0 / max(dw, _EPS)
    v[0] = dx * scale
    v[1] = dy * scale
    v[2] = dz * scale


@njit(cache=True, error_model="numpy")
def _dls_step(J, u, z, lam2, max_joint, A, L, x, dq):  # pragma: no cover
    """``dq = clip(z + J^T (J J^T + lam2 I)^-1 (u - J z), +-max_joint)``, by Cholesky.

    ``J`` (6, nj), ``u`` (6,), ``z`` (nj,); ``A``, ``L`` (6, 6) and ``x`` (6,)
    are work space; the result goes to ``dq`` (nj,).
    """
    nj = J.shape[1]
    for i in range(6):
        s = 0.0
        for k in range(nj):
            s += J[i, k] * z[k]
        x[i] = u[i] - s
        for j in range(i + 1):
            s = 0.0
            for k in range(nj):
                s += J[i, k] * J[j, k]
            A[i, j] = s
        A[i, i] += lam2
    # A = L L^T (A is symmetric positive definite: lam2 > 0)
    for j in range(6):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    for i in range(6):  # L y = b
        s = x[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(5, -1, -1):  # L^T x = y
        s = x[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    for k in range(nj):
        s = 0.0
        for i in range(6):
            s += J[i, k] * x[i]
        d = s + z[k]
        d = min(d, max_joint)
        dq[k] = max(d, -max_joint)


@njit(cache=True, error_model="numpy")
def _task_error(p_t, q_t, R_t, tcp, e, v):  # pragma: no cover
    """The pose error ``e`` (6,) of the TCP frame ``tcp`` against target ``p_t``, ``q_t``/``R_t``.

    Position error, then the rotation error's axis-angle vector (the
    quaternion route beyond ~148 deg); returns the squared norms of both.
    """
    for i in range(3):
        e[i] = p_t[i] - tcp[3, i]
    sn, tr = _log_parts(R_t, tcp, v)
    theta = math.atan2(sn, tr - 1.0)
    f = theta / max(sn, 1e-300) if sn > 1e-9 else 0.5
    for i in range(3):
        e[3 + i] = v[i] * f
    if tr < -0.7:  # theta > ~148 deg
        _rot_error_big(q_t, tcp, v)
        for i in range(3):
            e[3 + i] = v[i]
    sq0 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
    sq1 = e[3] * e[3] + e[4] * e[4] + e[5] * e[5]
    return sq0, sq1


@njit(cache=True, error_model="numpy")
def _geometric_jacobian(tcp, zs, ps, J):  # pragma: no cover
    """``J`` (6, nj): the TCP's geometric Jacobian from joint axes ``zs`` and anchors ``ps`` (nj, 3)."""
    for k in range(J.shape[1]):
        r0 = tcp[3, 0] - ps[k, 0]
        r1 = tcp[3, 1] - ps[k, 1]
        r2 = tcp[3, 2] - ps[k, 2]
        J[0, k] = zs[k, 1] * r2 - zs[k, 2] * r1
        J[1, k] = zs[k, 2] * r0 - zs[k, 0] * r2
        J[2, k] = zs[k, 0] * r1 - zs[k, 1] * r0
        J[3, k] = zs[k, 0]
        J[4, k] = zs[k, 1]
        J[5, k] = zs[k, 2]


@njit(cache=True, error_model="numpy")
def _clamped_step(J, e, z, lam2, max_joint, q, qmin, qmax, A, L, x, u, zk, dq, dq_c, q_new,
                  hi, lo):  # pragma: no cover
    """One damped-least-squares update of ``q`` (nj,) in place, within ``[qmin, qmax]``.

    Joints the step would push past a limit go exactly to it and the others
    re-solve the remaining error; returns whether any joint was clamped.
    The other arrays are work space.
    """
    nj = q.shape[0]
    _dls_step(J, e, z, lam2, max_joint, A, L, x, dq)
    clamped = False
    for j in range(nj):
        q_new[j] = q[j] + dq[j]
        hi[j] = q_new[j] > qmax[j]
        lo[j] = q_new[j] < qmin[j]
        clamped = clamped or hi[j] or lo[j]
    if clamped:
        # clamped joints go exactly to their limit, the others re-solve
        for j in range(nj):
            dq_c[j] = (qmax[j] - q[j] if hi[j] else 0.0) + (
                qmin[j] - q[j] if lo[j] else 0.0
            )
        for i in range(6):
            s = 0.0
            for k in range(nj):
                s += J[i, k] * dq_c[k]
            u[i] = e[i] - s
        for j in range(nj):
            keep = 0.0 if (hi[j] or lo[j]) else 1.0
            for i in range(6):
                J[i, j] *= keep
            zk[j] = z[j] * keep
        _dls_step(J, u, zk, lam2, max_joint, A, L, x, dq)
        for j in range(nj):
            q_new[j] = q[j] + (dq[j] + dq_c[j])
    for j in range(nj):
        q[j] = min(max(q_new[j], qmin[j]), qmax[j])
    return clamped


@njit(cache=True, error_model="numpy")
def _residual(p_t, q_t, tcp, R_t, v):  # pragma: no cover
    """Position (m) and rotation (rad) residual of the TCP frame ``tcp`` against the target."""
    d0 = p_t[0] - tcp[3, 0]
    d1 = p_t[1] - tcp[3, 1]
    d2 = p_t[2] - tcp[3, 2]
    _quat_matrix(q_t, R_t)
    sn, tr = _log_parts(R_t, tcp, v)
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), math.atan2(sn, tr - 1.0)


@njit(cache=True, error_model="numpy")
def ik_rows(
    p_t, q_t, q0, q_rest, qmin, qmax, dh_a, dh_d, ca, sa, c_hand, s_hand, d_tcp,
    lam02, iters_first, iters_per_step, iters_extra, k_null, max_task, max_joint,
    conv2, conv2_extra, far2, extrapolate, out, pos_err, rot_err,
):  # pragma: no cover
    """The loop of :func:`dereps.robots.panda.ik_trajectory`, row by row.

    Parameters
    ----------
    p_t : ndarray, shape (n, G, 3)
        Target TCP positions, m.
    q_t : ndarray, shape (n, G, 4)
        Target unit quaternions (w, x, y, z).
    q0 : ndarray, shape (n, 7)
        Initial joints of step 0, rad, within the limits.
    q_rest : ndarray, shape (n, 7)
        Posture of the null-space term, rad.
    qmin, qmax : ndarray, shape (7,)
        Joint limits, rad.
    dh_a, dh_d, ca, sa : ndarray, shape (7,)
        DH lengths (m) and cos/sin of the DH twists.
    c_hand, s_hand, d_tcp : float
        cos/sin of the hand yaw and the TCP offset along link 7's z (m).
    lam02, iters_first, iters_per_step, iters_extra, k_null, max_task, max_joint
        The validated options of ``ik_trajectory`` (``lam02`` = damping squared).
    conv2, conv2_extra, far2 : ndarray, shape (2,)
        Squared position (m^2) and rotation (rad^2) thresholds of the schedule.
    extrapolate : bool
    out : ndarray, shape (n, G, 7)
        Written: the solutions, rad.
    pos_err, rot_err : ndarray, shape (n, G)
        Written: the residuals of ``out``, m and rad.
    """
    n, G = p_t.shape[0], p_t.shape[1]
    zs = np.empty((7, 3))
    ps = np.empty((7, 3))
    tcp = np.empty((4, 3))
    J = np.empty((6, 7))
    e = np.empty(6)
    u = np.empty(6)
    v = np.empty(3)
    q = np.empty(7)
    z = np.empty(7)
    zk = np.empty(7)
    dq = np.empty(7)
    dq_c = np.empty(7)
    q_new = np.empty(7)
    hi = np.zeros(7, dtype=np.bool_)
    lo = np.zeros(7, dtype=np.bool_)
    A = np.empty((6, 6))
    L = np.empty((6, 6))
    x = np.empty(6)
    R_t = np.empty((3, 3))  # target rotation of the current step
    for r in range(n):
        for j in range(7):
            q[j] = q0[r, j]
        for g in range(G):
            if g >= 2 and extrapolate:
                for j in range(7):
                    qj = max(2.0 * out[r, g - 1, j] - out[r, g - 2, j], qmin[j])
                    q[j] = min(qj, qmax[j])
            if g == 0:
                n_fixed = iters_first
                n_total = n_fixed
            else:
                n_fixed = iters_per_step + (1 if (g == 1 and extrapolate) else 0)
                n_total = n_fixed + iters_extra
            _quat_matrix(q_t[r, g], R_t)
            hard = False
            for it in range(n_total):
                _chain(q, dh_a, dh_d, ca, sa, c_hand, s_hand, d_tcp, zs, ps, tcp)
                sq0, sq1 = _task_error(p_t[r, g], q_t[r, g], R_t, tcp, e, v)
                if g == 0:
                    if not (sq0 > conv2[0] or sq1 > conv2[1]):
                        break  # converged: the row stops updating
                elif it >= n_fixed:
                    if not (hard and (sq0 > conv2_extra[0] or sq1 > conv2_extra[1])):
                        break
                s0 = min(1.0, max_task / math.sqrt(max(sq0, 1e-24)))
                s1 = min(1.0, max_task / math.sqrt(max(sq1, 1e-24)))
                for i in range(3):
                    e[i] *= s0
                    e[3 + i] *= s1
                lam2 = lam02 + 0.5 * (sq0 * (s0 * s0) + sq1 * (s1 * s1))
                _geometric_jacobian(tcp, zs, ps, J)
                for j in range(7):
                    z[j] = k_null * (q_rest[r, j] - q[j])
                clamped = _clamped_step(J, e, z, lam2, max_joint, q, qmin, qmax, A, L, x, u, zk,
                                        dq, dq_c, q_new, hi, lo)
                if g > 0 and it == n_fixed - 1:
                    if iters_extra == 0:
                        break
                    hard = s0 < 1.0 or s1 < 1.0 or sq0 > far2[0] or sq1 > far2[1] or clamped
                    if not hard:
                        break
            for j in range(7):
                out[r, g, j] = q[j]
        # residuals of the final solutions
        for g in range(G):
            _chain(out[r, g], dh_a, dh_d, ca, sa, c_hand, s_hand, d_tcp, zs, ps, tcp)
            pos_err[r, g], rot_err[r, g] = _residual(p_t[r, g], q_t[r, g], tcp, R_t, v)


@njit(cache=True, error_model="numpy")
def fk_rows(q, dh_a, dh_d, ca, sa, c_hand, s_hand, d_tcp, pos, quat):  # pragma: no cover
    """TCP poses of joint rows, as :func:`dereps.robots.panda.fk`.

    Parameters
    ----------
    q : ndarray, shape (n, 7)
        Joint angles, rad.
    dh_a, dh_d, ca, sa, c_hand, s_hand, d_tcp
        As for :func:`ik_rows`.
    pos : ndarray, shape (n, 3)
        Written: TCP positions, m.
    quat : ndarray, shape (n, 4)
        Written: TCP orientations (w, x, y, z), ``w >= 0``.
    """
    zs = np.empty((7, 3))
    ps = np.empty((7, 3))
    tcp = np.empty((4, 3))
    for r in range(q.shape[0]):
        _chain(q[r], dh_a, dh_d, ca, sa, c_hand, s_hand, d_tcp, zs, ps, tcp)
        pos[r, 0] = tcp[3, 0]
        pos[r, 1] = tcp[3, 1]
        pos[r, 2] = tcp[3, 2]
        w, x, y, z = _matrix_quat(tcp)
        quat[r, 0] = w
        quat[r, 1] = x
        quat[r, 2] = y
        quat[r, 3] = z
