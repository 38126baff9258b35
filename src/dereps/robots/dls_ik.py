"""The damped-least-squares IK loop every serial arm shares, and its rotation helpers.

:func:`dls_ik_rows` solves pose trajectories for a batch of rows: per step a
warm start (the previous solution, extrapolated), a trust region on the task
error, Sugihara damping, a null-space pull to a rest posture and joint-limit
clamping with a re-solve of the free joints.  The chain enters only through
three callables (its pose, its Jacobian, its pose of many rows), so the
Panda's DH kinematics (:func:`dereps.robots.panda.ik_trajectory`, whose numpy
reference path this is) and any arm read from its model
(:meth:`dereps.robots.arm_model.ArmModel.ik`) run the same loop, bit for bit
the arithmetic each ran before it was shared.  The Panda's compiled path
(:mod:`dereps.robots._panda_numba`) is the same algorithm, checked against
this one by the tests.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dereps.rotations import matrix_to_quat, quat_conjugate, quat_log, quat_multiply, quat_to_matrix

__all__ = ["dls_ik_rows", "schedule_thresholds"]

#: Rows per chunk of the residuals' angle computation.
_CHUNK = 2048


def _log_parts(
    R_t: NDArray[np.float64], R_c: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Skew part ``v = vee(R_e - R_e^T)`` (n, 3), ``|v| = 2 sin(theta)`` and ``tr R_e``.

    ``R_e = R_t R_c^T`` is the rotation from the current to the target
    orientation (base frame); ``tr R_e = 1 + 2 cos(theta)``.
    """
    R_e = R_t @ np.swapaxes(R_c, -1, -2)
    tr = R_e[:, 0, 0] + R_e[:, 1, 1] + R_e[:, 2, 2]
    v = np.empty((R_e.shape[0], 3))
    v[:, 0] = R_e[:, 2, 1] - R_e[:, 1, 2]
    v[:, 1] = R_e[:, 0, 2] - R_e[:, 2, 0]
    v[:, 2] = R_e[:, 1, 0] - R_e[:, 0, 1]
    sn = np.sqrt(np.einsum("ij,ij->i", v, v))
    return v, sn, tr


def _rot_angle(R_t: NDArray[np.float64], R_c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Geodesic angle (rad, in [0, pi]) between rotation matrices, (n, 3, 3) -> (n,).

    ``atan2(2 sin theta, 2 cos theta)`` is accurate over the whole range.
    """
    _, sn, tr = _log_parts(R_t, R_c)
    return np.arctan2(sn, tr - 1.0)


def _rot_error(
    R_t: NDArray[np.float64], R_c: NDArray[np.float64], q_t: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Rotation vector ``log(R_t R_c^T)`` (rad, base frame) of shape (n, 3).

    Equal to ``quat_log(q_t * conj(q_c))``.  Computed from the skew part of
    ``R_e = R_t R_c^T`` (``vee(R_e - R_e^T) = 2 sin(theta) axis``), which is
    exact and cheap for angles below about 150 deg; larger angles, where the
    skew part loses the axis, go through :func:`dereps.rotations.quat_log`.

    Parameters
    ----------
    R_t : ndarray, shape (n, 3, 3)
        Target rotation matrices.
    R_c : ndarray, shape (n, 3, 3)
        Current rotation matrices.
    q_t : ndarray, shape (n, 4)
        Target quaternions (w, x, y, z), used by the large-angle branch.
    """
    v, sn, tr = _log_parts(R_t, R_c)
    theta = np.arctan2(sn, tr - 1.0)
    v *= np.where(sn > 1e-9, theta / np.maximum(sn, 1e-300), 0.5)[:, None]
    big = np.flatnonzero(tr < -0.7)  # theta > ~148 deg
    if big.size:
        q_c = matrix_to_quat(R_c[big])
        v[big] = quat_log(quat_multiply(q_t[big], quat_conjugate(q_c)))
    return v




def _dls_step(
    J: NDArray[np.float64],
    u: NDArray[np.float64],
    z: NDArray[np.float64],
    lam2: NDArray[np.float64],
    max_joint: float,
) -> NDArray[np.float64]:
    """One damped least-squares step ``z + J^T (J J^T + lam2 I)^-1 (u - J z)``.

    Parameters
    ----------
    J : ndarray, shape (n, 6, 7)
        Task Jacobians (columns of clamped joints zeroed).
    u : ndarray, shape (n, 6, 1)
        Task errors, m and rad.
    z : ndarray, shape (n, 7)
        Posture steps (the regulariser's centre), rad.
    lam2 : ndarray, shape (n,)
        Squared damping.
    max_joint : float
        Per-joint clip of the result, rad.

    Returns
    -------
    dq : ndarray, shape (n, 7)
        Joint step, rad.
    """
    n = J.shape[0]
    Jt = J.transpose(0, 2, 1)
    A = J @ Jt  # (n, 6, 6)
    A.reshape(n, 36)[:, ::7] += lam2[:, None]
    dq = (Jt @ np.linalg.solve(A, u - J @ z[:, :, None]))[:, :, 0]
    dq += z
    np.minimum(dq, max_joint, out=dq)
    np.maximum(dq, -max_joint, out=dq)
    return dq


def schedule_thresholds(tol_pos: float, tol_rot: float
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Squared (position m^2, rotation rad^2) thresholds of the iteration schedule, (2,) each.

    ``conv2``: step 0 stops a row converged far below the tolerances (1e-3
    tol); ``conv2_extra``: the extra iterations of a hard row stop within 0.1
    tol; ``far2``: a row farther than 3 tol from its target is hard.
    """
    return (np.array([(1e-3 * tol_pos) ** 2, (1e-3 * tol_rot) ** 2]),
            np.array([(0.1 * tol_pos) ** 2, (0.1 * tol_rot) ** 2]),
            np.array([(3.0 * tol_pos) ** 2, (3.0 * tol_rot) ** 2]))


def dls_ik_rows(
    pos: NDArray[np.float64],
    quat: NDArray[np.float64],
    q0: NDArray[np.float64],
    q_rest: NDArray[np.float64],
    *,
    lam02: float,
    iters_first: int,
    iters_per_step: int,
    iters_extra: int,
    k_null: float,
    max_task: float,
    max_joint: float,
    tol_pos: float,
    tol_rot: float,
    extrapolate: bool,
    pose: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64], Any]],
    jacobian: Callable[[Any], NDArray[np.float64]],
    pose_rows: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]],
    q_min: NDArray[np.float64],
    q_max: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Damped-least-squares IK of pose trajectories, vectorised over rows, for any serial chain.

    Parameters
    ----------
    pos : ndarray, shape (n, G, 3)
        Target end-effector positions, m.
    quat : ndarray, shape (n, G, 4)
        Target unit quaternions (w, x, y, z).
    q0 : ndarray, shape (n, nj)
        Initial joints of step 0, rad, within the limits.
    q_rest : ndarray, shape (n, nj)
        Posture of the null-space term, rad.
    lam02, iters_first, iters_per_step, iters_extra, k_null, max_task, max_joint,
    tol_pos, tol_rot, extrapolate
        The validated options of :func:`dereps.robots.panda.ik_trajectory`
        (``lam02`` is the squared constant damping, ``k_null`` the null-space
        gain, ``max_task`` and ``max_joint`` the trust region).
    pose : callable
        ``pose(q (n, nj)) -> (p (n, 3) m, R (n, 3, 3), ctx)``: the chain's
        forward kinematics; ``ctx`` holds what ``jacobian`` reuses.
    jacobian : callable
        ``jacobian(ctx) -> J (n, 6, nj)``, linear rows first, base frame; the
        loop zeroes the columns of clamped joints in place, so it must return
        a new array or a buffer it rewrites whole at every call.
    pose_rows : callable
        ``pose_rows(q (N, nj)) -> (p (N, 3), R (N, 3, 3))`` for the residuals
        of all solutions (chunked as the chain likes).
    q_min, q_max : ndarray, shape (nj,)
        The joint range, rad.

    Returns
    -------
    q : ndarray, shape (n, G, 7)
        Solutions, rad.
    pos_error, rot_error : ndarray, shape (n, G)
        Their residuals, m and rad.
    """
    n, G = pos.shape[:2]
    # time-major copies: every per-step slice below is contiguous
    p_t = np.ascontiguousarray(pos.transpose(1, 0, 2))  # (G, n, 3)
    q_t = np.ascontiguousarray(quat.transpose(1, 0, 2))  # (G, n, 4)
    R_t = quat_to_matrix(q_t)  # (G, n, 3, 3), once for the whole trajectory
    q = q0
    # limits broadcast to (n, 7) once: same-shape ufuncs are ~3x faster for small n
    qmin = np.ascontiguousarray(np.broadcast_to(q_min, q.shape))
    qmax = np.ascontiguousarray(np.broadcast_to(q_max, q.shape))
    q_rest_flat = q_rest
    out = np.empty((G, n, q0.shape[1]))
    e = np.empty((n, 2, 3))  # task error: [position m; rotation vector rad]
    # step 0: a row stops updating once converged far below the tolerances;
    # extra iterations (g >= 1): only "hard" rows move, until within 0.1 tol
    conv2, conv2_extra, far2 = schedule_thresholds(tol_pos, tol_rot)
    for g in range(G):
        if g >= 2 and extrapolate:
            q = np.minimum(np.maximum(2.0 * out[g - 1] - out[g - 2], qmin), qmax)
        # step 1 has no extrapolated guess yet: one extra iteration
        n_fixed = iters_first if g == 0 else iters_per_step + int(g == 1 and extrapolate)
        n_total = n_fixed if g == 0 else n_fixed + iters_extra
        active = None  # (n, 1) float mask of the rows that move, None: all
        hard = None
        for it in range(n_total):
            p_c, R_c, ctx = pose(q)
            e[:, 0] = p_t[g] - p_c
            e[:, 1] = _rot_error(R_t[g], R_c, q_t[g])
            sq = np.einsum("nij,nij->ni", e, e)  # (n, 2) squared error norms
            if g == 0:
                act = np.any(sq > conv2, axis=1, keepdims=True)
            elif it >= n_fixed:
                act = hard & np.any(sq > conv2_extra, axis=1, keepdims=True)
            else:
                act = None
            if act is not None:
                if not act.any():
                    break
                active = act.astype(float)
            scale = np.minimum(1.0, max_task / np.sqrt(np.maximum(sq, 1e-24)))
            e *= scale[:, :, None]  # trust region
            lam2 = lam02 + 0.5 * np.einsum("ni,ni->n", sq, scale * scale)  # Sugihara damping
            J = jacobian(ctx)
            z = k_null * (q_rest_flat - q)  # posture step
            dq = _dls_step(J, e.reshape(n, 6, 1), z, lam2, max_joint)
            if active is not None:
                dq *= active
            q_new = q + dq
            hi = q_new > qmax
            lo = q_new < qmin
            clamped = hi.any() or lo.any()
            if clamped:
                # clamping: joints that would leave their range go exactly to the
                # limit; the others re-solve the remaining task error
                dq_c = np.where(hi, qmax - q, 0.0) + np.where(lo, qmin - q, 0.0)
                u = e.reshape(n, 6, 1) - J @ dq_c[:, :, None]
                keep = 1.0 - (hi | lo)
                J *= keep[:, None, :]
                dq = _dls_step(J, u, z * keep, lam2, max_joint) + dq_c
                if active is not None:
                    dq *= active
                q_new = q + dq
            q = np.minimum(np.maximum(q_new, qmin), qmax)
            if g > 0 and it == n_fixed - 1:
                if iters_extra == 0:
                    break
                # step truncated by the trust region or started far from the target
                hard = np.any((scale < 1.0) | (sq > far2), axis=1, keepdims=True)
                if clamped:
                    hard |= np.any(hi | lo, axis=1, keepdims=True)
                if not hard.any():
                    break
        out[g] = q

    # residuals of the final solutions, vectorised over all steps
    p_fk, R_fk = pose_rows(out.reshape(G * n, q0.shape[1]))
    pos_err = np.linalg.norm(p_t.reshape(G * n, 3) - p_fk, axis=-1)
    rot_err = np.empty(G * n)
    R_tf = R_t.reshape(G * n, 3, 3)
    for i in range(0, G * n, _CHUNK):
        rot_err[i : i + _CHUNK] = _rot_angle(R_tf[i : i + _CHUNK], R_fk[i : i + _CHUNK])
    return (
        np.ascontiguousarray(out.transpose(1, 0, 2)),
        np.ascontiguousarray(pos_err.reshape(G, n).T),
        np.ascontiguousarray(rot_err.reshape(G, n).T),
    )
