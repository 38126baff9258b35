"""Franka Emika Panda kinematics: forward kinematics, Jacobian and batched IK.

Every function is vectorised over arbitrary leading dimensions (samples,
time steps, arms, ...); joint vectors are on the last axis.

Kinematic model
---------------
Modified (Craig) Denavit-Hartenberg parameters published by Franka Emika in
*Robot and interface specifications* / *Control parameters*
(https://frankaemika.github.io/docs/control_parameters.html, table
"Denavit-Hartenberg parameters", file ``dh-parameters.csv``).  Each row ``i``
gives the transform of link frame ``i`` in frame ``i - 1``::

    T_{i-1,i} = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)

========  ========  ========  ==========
joint     a (m)     d (m)     alpha (rad)
========  ========  ========  ==========
1         0         0.333     0
2         0         0         -pi/2
3         0         0.316     pi/2
4         0.0825    0         pi/2
5         -0.0825   0.384     -pi/2
6         0         0         pi/2
7         0.088     0         pi/2
flange    0         0.107     0
========  ========  ========  ==========

The Franka Hand is mounted on the flange rotated by ``-pi/4`` about the
flange z axis; its tool centre point (TCP, between the fingertips) lies at
``z = 0.1034`` m in the hand frame.  The TCP frame is the hand frame
translated to the TCP, i.e. ``T_tcp = T_flange RotZ(-pi/4) TransZ(0.1034)``.
Joint angles use the official Franka zero (``q = 0`` stretched upwards).

Limits are the current revision of Franka's *control parameters* (joint
space): ``Q_MIN``/``Q_MAX`` (rad), ``QD_MAX`` (rad/s), ``QDD_MAX`` (rad/s^2),
``TAU_MAX`` (N m).

All poses are in the **arm base frame** (link 0); quaternions are
(w, x, y, z) as everywhere in dereps (see :mod:`dereps.rotations`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dereps.compiled import numba_enabled
from dereps.errors import ConfigError, InvalidInputError
from dereps.robots.dls_ik import (  # noqa: F401 - the IK helpers, shared with dereps.robots.arm_model
    _dls_step,
    _log_parts,
    _rot_angle,
    _rot_error,
    dls_ik_rows,
    schedule_thresholds,
)
from dereps.rotations import (
    matrix_to_quat,
)

__all__ = [
    "N_JOINTS",
    "Q_MIN",
    "Q_MAX",
    "QD_MAX",
    "QDD_MAX",
    "TAU_MAX",
    "Q_HOME",
    "DH_A",
    "DH_D",
    "DH_ALPHA",
    "FLANGE_D",
    "HAND_YAW",
    "TCP_Z",
    "fk",
    "fk_frames",
    "jacobian",
    "IKResult",
    "ik_trajectory",
]

N_JOINTS = 7

# Modified DH parameters (Craig), Franka "Denavit-Hartenberg parameters" table.
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088])  # m
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0])  # m
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2])
FLANGE_D = 0.107  # m, flange along z of link 7
HAND_YAW = -np.pi / 4  # rad, Franka Hand rotation about the flange z axis
TCP_Z = 0.1034  # m, TCP along z of the hand frame

# Joint-space limits, Franka "control parameters" (current revision).
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])  # rad
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])  # rad
QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # rad/s
QDD_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # rad/s^2
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # N m
# "Ready" posture of libfranka's examples; TCP at about (0.307, 0, 0.487) m, pointing down.
Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])  # rad

for _arr in (DH_A, DH_D, DH_ALPHA, Q_MAX, Q_MIN, QD_MAX, QDD_MAX, TAU_MAX, Q_HOME):
    _arr.setflags(write=False)

# cos/sin of alpha, rounded so that pi/2 gives exactly 0 / +-1.
_CA = np.round(np.cos(DH_ALPHA), 15)
_SA = np.round(np.sin(DH_ALPHA), 15)
_C_HAND = np.cos(HAND_YAW)
_S_HAND = np.sin(HAND_YAW)
_D_TCP = FLANGE_D + TCP_Z  # m, TCP along z of link 7 (RotZ commutes with TransZ)
_CHUNK = 2048  # rows per chunk for large FK batches


# --------------------------------------------------------------------------- FK core


def _chain(q: NDArray[np.float64]) -> tuple[list, list, list, list, tuple]:
    """Propagate the DH chain in a component-major layout (fast for small batches).

    Parameters
    ----------
    q : ndarray, shape (..., 7)
        Joint angles, rad.

    Returns
    -------
    xs, ys, zs, ps : lists of 7 ndarrays, shape (3, ...)
        x, y, z axes and origin (m) of link frames 1..7 in the base frame,
        component axis first (so that per-joint scalars broadcast without
        reshaping).
    tcp : tuple of 4 ndarrays, shape (3, ...)
        x, y, z axes and origin (m) of the TCP frame.
    """
    c = np.cos(q)  # (..., 7), trig precomputed once per call
    s = np.sin(q)
    lead = q.shape[:-1]
    X = np.zeros((3,) + lead)
    X[0] = 1.0
    Y = np.zeros((3,) + lead)
    Y[1] = 1.0
    Z = np.zeros((3,) + lead)
    Z[2] = 1.0
    P = np.zeros((3,) + lead)
    xs, ys, zs, ps = [], [], [], []
    for i in range(N_JOINTS):
        # RotX(alpha_i) TransX(a_i): origin moves along the old x axis, y/z rotate.
        if DH_A[i] != 0.0:
            P = P + DH_A[i] * X
        ca, sa = _CA[i], _SA[i]
        if sa == 1.0:
            Y, Z = Z, -Y
        elif sa == -1.0:
            Y, Z = -Z, Y
        elif sa != 0.0 or ca != 1.0:  # generic alpha (not used by the Panda)
            Y, Z = ca * Y + sa * Z, ca * Z - sa * Y
        # RotZ(q_i): x/y rotate about z.
        ci, si = c[..., i], s[..., i]
        X, Y = ci * X + si * Y, ci * Y - si * X
        # TransZ(d_i): origin moves along the z axis.
        if DH_D[i] != 0.0:
            P = P + DH_D[i] * Z
        xs.append(X)
        ys.append(Y)
        zs.append(Z)
        ps.append(P)
    # flange: TransZ(0.107); hand: RotZ(-pi/4); TCP: TransZ(0.1034).
    Xt = _C_HAND * X + _S_HAND * Y
    Yt = _C_HAND * Y - _S_HAND * X
    Pt = P + _D_TCP * Z
    return xs, ys, zs, ps, (Xt, Yt, Z, Pt)


def _rotmat(x: NDArray, y: NDArray, z: NDArray) -> NDArray[np.float64]:
    """Rotation matrices with columns ``x, y, z`` given as (3, ...) -> (..., 3, 3)."""
    return np.moveaxis(np.stack([x, y, z]), (0, 1), (-1, -2))


def _last(v: NDArray) -> NDArray[np.float64]:
    """(3, ...) component-major vector -> (..., 3)."""
    return np.moveaxis(v, 0, -1)


def _check_q(q: ArrayLike, name: str = "q") -> NDArray[np.float64]:
    try:
        arr = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a numeric array, got {type(q).__name__}") from exc
    if arr.ndim < 1 or arr.shape[-1] != N_JOINTS:
        raise InvalidInputError(f"{name} must have shape (..., 7), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{name} contains NaN or infinite entries")
    return arr


def fk(q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """TCP pose of the Franka Hand.

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles, rad (official Franka convention).

    Returns
    -------
    pos : ndarray, shape (..., 3)
        TCP position, metres, arm base frame.
    quat : ndarray, shape (..., 4)
        TCP orientation, unit quaternion (w, x, y, z), arm base frame, ``w >= 0``.

    Raises
    ------
    InvalidInputError
        If ``q`` does not end in 7 or is not finite.

    Notes
    -----
    With numba installed (the ``fast`` extra) a compiled loop does the numpy
    code's operations row by row, which is faster for large batches such as
    a kinematic rollout's; ``DEREPS_NUMBA=0`` runs the numpy code.
    """
    q = _check_q(q)
    rows = q.reshape(-1, N_JOINTS)
    fast = _fast_fk()
    if fast is None:
        p, R = _tcp_chunked(rows)
        quat = matrix_to_quat(R)
    else:
        p, quat = fast(rows)
    lead = q.shape[:-1]
    return p.reshape(lead + (3,)), quat.reshape(lead + (4,))


@functools.cache
def _fast_fk() -> Callable[[NDArray[np.float64]], tuple[NDArray, NDArray]] | None:
    """The compiled :func:`fk` of joint rows (n, 7), or None to run the numpy reference.

    Chosen as :func:`_fast_ik` is: numba installed and ``DEREPS_NUMBA`` not ``0``.
    """
    if not numba_enabled():
        return None
    from dereps.robots import _panda_numba

    def run(rows: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        """TCP positions (n, 3) m and quaternions (n, 4), ``w >= 0``, of joints (n, 7)."""
        pos = np.empty((rows.shape[0], 3))
        quat = np.empty((rows.shape[0], 4))
        _panda_numba.fk_rows(
            np.ascontiguousarray(rows), np.array(DH_A), np.array(DH_D), _CA, _SA,
            float(_C_HAND), float(_S_HAND), float(_D_TCP), pos, quat,
        )
        return pos, quat

    return run


def fk_frames(q: ArrayLike) -> NDArray[np.float64]:
    """Homogeneous transforms of link frames 1..7, the flange and the TCP.

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles, rad.

    Returns
    -------
    frames : ndarray, shape (..., 9, 4, 4)
        ``frames[..., i, :, :]`` is the pose of link frame ``i + 1`` (``i < 7``),
        the flange (``i = 7``) and the TCP (``i = 8``) in the arm base frame;
        translations in metres.  Link frame ``i`` has its z axis on joint ``i``.
    """
    q = _check_q(q)
    xs, ys, zs, ps, (Xt, Yt, Zt, Pt) = _chain(q)
    xs = [*xs, xs[-1], Xt]
    ys = [*ys, ys[-1], Yt]
    zs = [*zs, zs[-1], Zt]
    ps = [*ps, ps[-1] + FLANGE_D * zs[-1], Pt]
    out = np.zeros(q.shape[:-1] + (9, 4, 4))
    for col, vecs in enumerate((xs, ys, zs, ps)):
        out[..., :3, col] = np.moveaxis(np.stack(vecs, axis=-1), 0, -1)  # (..., 9, 3)
    out[..., 3, 3] = 1.0
    return out


def _jac6(zs: list, ps: list, p_tcp: NDArray, J: NDArray | None = None) -> NDArray[np.float64]:
    """Geometric TCP Jacobian in layout (6, 7, ...) from joint axes and origins (3, ...).

    Written into ``J`` (a (6, 7, ...) array or view) if given.
    """
    Z = np.stack(zs, axis=1)  # (3, 7, ...) unit joint axes, base frame
    R = p_tcp[:, None] - np.stack(ps, axis=1)  # (3, 7, ...) m, joint origin -> TCP
    if J is None:
        J = np.empty((6,) + Z.shape[1:])
    # linear rows: z_i x (p_tcp - p_i); angular rows: z_i
    J[0] = Z[1] * R[2] - Z[2] * R[1]
    J[1] = Z[2] * R[0] - Z[0] * R[2]
    J[2] = Z[0] * R[1] - Z[1] * R[0]
    J[3:] = Z
    return J


def jacobian(q: ArrayLike) -> NDArray[np.float64]:
    """Geometric Jacobian at the TCP.

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles, rad.

    Returns
    -------
    J : ndarray, shape (..., 6, 7)
        Rows 0-2: TCP linear velocity (m/s per rad/s), rows 3-5: angular
        velocity (rad/s per rad/s), both in the arm base frame.
    """
    q = _check_q(q)
    _, _, zs, ps, (_, _, _, Pt) = _chain(q)
    return np.ascontiguousarray(np.moveaxis(_jac6(zs, ps, Pt), (0, 1), (-2, -1)))


def _tcp_chunked(q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """TCP position (n, 3) m and rotation matrix (n, 3, 3) of joints (n, 7), in chunks.

    Chunks of ``_CHUNK`` rows keep the temporaries in cache (about 2x faster
    than one pass for ~10^4 rows).
    """
    n = q.shape[0]
    pos = np.empty((n, 3))
    rot = np.empty((n, 3, 3))
    for i in range(0, n, _CHUNK):
        *_, (Xt, Yt, Zt, Pt) = _chain(q[i : i + _CHUNK])
        pos[i : i + _CHUNK] = Pt.T
        rot[i : i + _CHUNK] = _rotmat(Xt, Yt, Zt)
    return pos, rot


# --------------------------------------------------------------------------- IK


_IKLoop = Callable[..., tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]


@functools.cache
def _fast_ik() -> _IKLoop | None:
    """The compiled loop of :func:`ik_trajectory`, or None to run :func:`_ik_numpy`.

    The compiled loop (:mod:`dereps.robots._panda_numba`) is used when numba is
    installed (the ``fast`` extra) and the environment variable
    ``DEREPS_NUMBA`` is not ``0``; both are read once per process.
    """
    if not numba_enabled():
        return None
    from dereps.robots import _panda_numba

    def run(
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
        q_min: NDArray[np.float64],
        q_max: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """As :func:`_ik_numpy` (same arguments and results), compiled."""
        n, G = pos.shape[:2]
        out = np.empty((n, G, N_JOINTS))
        pos_err = np.empty((n, G))
        rot_err = np.empty((n, G))
        _panda_numba.ik_rows(
            pos, quat, np.ascontiguousarray(q0), q_rest,
            np.ascontiguousarray(q_min), np.ascontiguousarray(q_max), np.array(DH_A),
            np.array(DH_D), _CA, _SA,
            float(_C_HAND), float(_S_HAND), float(_D_TCP),
            float(lam02), int(iters_first), int(iters_per_step), int(iters_extra),
            float(k_null), float(max_task), float(max_joint),
            *schedule_thresholds(tol_pos, tol_rot), bool(extrapolate), out, pos_err, rot_err,
        )
        return out, pos_err, rot_err

    return run


@dataclass(frozen=True, eq=False)
class IKResult:
    """Solution of a batch of IK trajectories.

    Attributes
    ----------
    q : ndarray, shape (..., G, 7)
        Joint angles, rad, always within ``[Q_MIN, Q_MAX]``.
    pos_error : ndarray, shape (..., G)
        Residual ``|target - fk(q)|`` of the TCP position, metres.
    rot_error : ndarray, shape (..., G)
        Residual geodesic angle between target and achieved TCP orientation, rad.
    ok : ndarray of bool, shape (...)
        True where every step is within ``tol_pos`` and ``tol_rot``.
    """

    q: NDArray[np.float64]
    pos_error: NDArray[np.float64]
    rot_error: NDArray[np.float64]
    ok: NDArray[np.bool_]


def _positive(name: str, value: Any, *, integer: bool = False, allow_zero: bool = False) -> Any:
    if isinstance(value, bool):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    try:
        v = int(value) if integer else float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a number, got {value!r}") from exc
    if integer and v != value:
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{name} must be finite and {bound}, got {value!r}")
    return v


def ik_trajectory(
    pos: ArrayLike,
    quat: ArrayLike,
    q_init: ArrayLike,
    *,
    q_rest: ArrayLike = Q_HOME,
    damping: float = 5e-3,
    iters_first: int = 40,
    iters_per_step: int = 1,
    iters_extra: int = 4,
    nullspace_gain: float = 0.01,
    extrapolate: bool = True,
    max_task_step: float = 0.1,
    max_joint_step: float = 0.5,
    tol_pos: float = 1e-3,
    tol_rot: float = 1e-2,
    q_min: ArrayLike = Q_MIN,
    q_max: ArrayLike = Q_MAX,
) -> IKResult:
    """Damped-least-squares IK of TCP pose trajectories, batched and warm-started.

    Each iteration minimises ``|J dq - e|^2 + lambda^2 |dq - z|^2``, i.e.
    (Buss, "Introduction to inverse kinematics with Jacobian transpose,
    pseudoinverse and damped least squares methods", 2009, Eq. 11, with the
    regulariser centred on a posture step ``z`` instead of 0)::

        e        = [p* - p(q);  log(q* conj(q(q)))]     (6,)  m | rad, base frame (*)
        z        = k (q_rest - q)                        (7,)  rad
        lambda^2 = damping^2 + |e|^2 / 2                 (Sugihara 2011, T-RO 27(5))
        dq       = z + J^T (J J^T + lambda^2 I)^-1 (e - J z)
        q       <- clip(q + dq, Q_MIN, Q_MAX)

    The component of ``dq`` in the null space of ``J`` is exactly that of
    ``z`` (posture control), while the task residual it leaves is bounded by
    ``lambda |z| / 2`` and vanishes with ``damping`` (the error-dependent part
    of ``lambda`` keeps steps bounded near singularities and for unreachable
    targets).  The task error norms (position m, rotation rad) are clipped to
    ``max_task_step`` and each joint step to ``max_joint_step`` (rad) as a
    trust region.  Joint limits by clamping: if a step would take joints out
    of ``[Q_MIN, Q_MAX]``, those joints move exactly to their limit, their
    Jacobian columns and posture terms are zeroed and the other joints
    re-solve the remaining task error in the same iteration (a final clip
    guarantees the limits).

    (*) The rotation vector is computed from the rotation matrices
    skew part (identical to the quaternion log, cheaper); beyond ~148 deg it
    is taken from :func:`dereps.rotations.quat_log`.

    Warm start: step 0 starts from ``q_init`` and runs ``iters_first``
    iterations (a row stops updating once its error is below 1e-3 of the
    tolerances); step ``g >= 1`` starts from the solution of step ``g - 1``
    (linearly extrapolated from steps ``g - 2, g - 1`` if ``extrapolate``,
    then clipped to the limits) and runs ``iters_per_step`` iterations (one
    more at step 1, which has no extrapolation yet), plus up to
    ``iters_extra`` iterations for the rows that needed clamping, whose error
    was clipped by the trust region or started beyond 3 tolerances (a plain
    Newton step from a guess within a few mm is accurate to ~1e-5 m).
    Whether a row takes part in an optional iteration depends on its own
    error only (the others are frozen), so a sample's result does not depend
    on the rest of the batch.

    Two implementations run this loop.  The reference is numpy: a Python
    loop over time steps and iterations, everything else vectorised over
    the leading (batch) dimensions.  When numba is installed (the ``fast``
    extra) a compiled loop runs the same algorithm row by row instead (it
    is much faster for batches of a few hundred rows, where numpy's per-call
    overhead dominates); it differs from the reference at rounding level only
    (it solves the 6 x 6 damped system by Cholesky rather than LU).  Set the
    environment variable ``DEREPS_NUMBA=0`` to run the reference.

    Parameters
    ----------
    pos : array_like, shape (..., G, 3)
        Target TCP positions, metres, arm base frame.
    quat : array_like, shape (..., G, 4)
        Target TCP orientations (w, x, y, z), arm base frame; normalised here.
    q_init : array_like, shape (..., 7) or (7,)
        Initial guess for step 0, rad, within the joint limits; broadcast over
        the leading dimensions.
    q_rest : array_like, shape (..., 7) or (7,)
        Posture the null-space term pulls toward, rad.
    damping : float
        Constant part of the DLS damping ``lambda`` (> 0), in task-error units
        (m and rad).
    iters_first : int
        Iterations at step 0 (>= 1).
    iters_per_step : int
        Iterations at each later step (>= 1).
    iters_extra : int
        Up to this many further iterations (>= 0) at a step where some row
        clamped a joint, hit the trust region or started more than 3
        tolerances from its target in its last regular iteration; only those
        rows move, each until it is within 0.1 of the tolerances.
    nullspace_gain : float
        Gain ``k`` (>= 0) of the posture step per iteration.
    extrapolate : bool
        Warm-start from a linear extrapolation of the two previous solutions.
    max_task_step : float
        Clip of the position (m) and rotation (rad) error norms per iteration (> 0).
    max_joint_step : float
        Clip of each joint update per iteration, rad (> 0).
    tol_pos : float
        Position tolerance for ``ok``, metres.
    tol_rot : float
        Orientation tolerance for ``ok``, rad.
    q_min, q_max : array_like, shape (7,)
        The joint range the solutions stay in, rad (default the Panda's;
        :mod:`dereps.robots.joint_limits` has the FR3's).

    Returns
    -------
    IKResult
        ``q`` (..., G, 7), ``pos_error`` (..., G), ``rot_error`` (..., G),
        ``ok`` (...).  Failures (unreachable or singular targets) are reported
        in ``ok`` and the residuals, never raised.

    Raises
    ------
    InvalidInputError
        Wrong shapes, non-finite entries, zero quaternions, ``q_init`` outside
        the joint limits.
    ConfigError
        Non-positive damping, tolerances, trust region or iteration counts.
    """
    try:
        pos_a = np.asarray(pos, dtype=float)
        quat_a = np.asarray(quat, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError("pos and quat must be numeric arrays") from exc
    if pos_a.ndim < 2 or pos_a.shape[-1] != 3:
        raise InvalidInputError(f"pos must have shape (..., G, 3), got {pos_a.shape}")
    if quat_a.shape != pos_a.shape[:-1] + (4,):
        raise InvalidInputError(
            f"quat must have shape {pos_a.shape[:-1] + (4,)} to match pos {pos_a.shape}, "
            f"got {quat_a.shape}"
        )
    if pos_a.shape[-2] < 1:
        raise InvalidInputError("pos must have at least one time step (G >= 1)")
    if not (np.all(np.isfinite(pos_a)) and np.all(np.isfinite(quat_a))):
        raise InvalidInputError("pos or quat contains NaN or infinite entries")
    qn = np.linalg.norm(quat_a, axis=-1, keepdims=True)
    if np.any(qn < 1e-6):
        raise InvalidInputError("quat contains (near-)zero quaternions")
    quat_a = quat_a / qn
    lead, G = pos_a.shape[:-2], pos_a.shape[-2]
    q0 = _check_q(q_init, "q_init")
    qr = _check_q(q_rest, "q_rest")
    try:
        q0 = np.broadcast_to(q0, lead + (N_JOINTS,))
        qr = np.broadcast_to(qr, lead + (N_JOINTS,))
    except ValueError:
        raise InvalidInputError(
            f"q_init {np.shape(q_init)} and q_rest {np.shape(q_rest)} must broadcast to "
            f"{lead + (N_JOINTS,)}"
        ) from None
    lo, hi = _check_q(q_min, "q_min"), _check_q(q_max, "q_max")
    if lo.shape != (N_JOINTS,) or hi.shape != (N_JOINTS,) or np.any(hi <= lo):
        raise InvalidInputError("q_min and q_max must be (7,) with q_min < q_max")
    if np.any(q0 < lo - 1e-9) or np.any(q0 > hi + 1e-9):
        raise InvalidInputError("q_init is outside the joint limits [q_min, q_max]")
    lam02 = _positive("damping", damping) ** 2
    iters_first = _positive("iters_first", iters_first, integer=True)
    iters_per_step = _positive("iters_per_step", iters_per_step, integer=True)
    iters_extra = _positive("iters_extra", iters_extra, integer=True, allow_zero=True)
    k_null = _positive("nullspace_gain", nullspace_gain, allow_zero=True)
    max_task = _positive("max_task_step", max_task_step)
    max_joint = _positive("max_joint_step", max_joint_step)
    tol_pos = _positive("tol_pos", tol_pos)
    tol_rot = _positive("tol_rot", tol_rot)

    n = int(np.prod(lead, dtype=int))
    options = dict(
        lam02=lam02, iters_first=iters_first, iters_per_step=iters_per_step,
        iters_extra=iters_extra, k_null=k_null, max_task=max_task, max_joint=max_joint,
        tol_pos=tol_pos, tol_rot=tol_rot, extrapolate=bool(extrapolate),
        q_min=np.array(lo), q_max=np.array(hi),
    )
    args = (
        np.ascontiguousarray(pos_a.reshape(n, G, 3)),
        np.ascontiguousarray(quat_a.reshape(n, G, 4)),
        np.clip(q0.reshape(n, N_JOINTS), lo, hi),
        np.ascontiguousarray(qr.reshape(n, N_JOINTS)),
    )
    fast = _fast_ik()
    q_out, pos_err, rot_err = (_ik_numpy if fast is None else fast)(*args, **options)
    ok = np.all((pos_err <= tol_pos) & (rot_err <= tol_rot), axis=-1)
    return IKResult(
        q=q_out.reshape(lead + (G, N_JOINTS)),
        pos_error=pos_err.reshape(lead + (G,)),
        rot_error=rot_err.reshape(lead + (G,)),
        ok=ok.reshape(lead),
    )


def _ik_numpy(
    pos: NDArray[np.float64],
    quat: NDArray[np.float64],
    q0: NDArray[np.float64],
    q_rest: NDArray[np.float64],
    *,
    q_min: NDArray[np.float64] = Q_MIN,
    q_max: NDArray[np.float64] = Q_MAX,
    **options: Any,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The loop of :func:`ik_trajectory` in numpy, vectorised over rows (the reference).

    :func:`dereps.robots.dls_ik.dls_ik_rows` with the Panda's DH chain:
    ``pos`` (n, G, 3) m and ``quat`` (n, G, 4) targets, ``q0`` (n, 7) starts
    within the limits, ``q_rest`` (n, 7) the null-space posture, rad; the
    validated ``options`` of :func:`ik_trajectory` and the joint range
    ``q_min``, ``q_max`` (7,) rad.  Returns ``q`` (n, G, 7) rad and the
    residuals (n, G), m and rad.
    """
    J = np.empty((q0.shape[0], 6, N_JOINTS))
    J_view = J.transpose(1, 2, 0)  # (6, 7, n) view for _jac6, rewritten at every call

    def pose(q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], Any]:
        _, _, zs, ps, (Xt, Yt, Zt, Pt) = _chain(q)
        return Pt.T, _rotmat(Xt, Yt, Zt), (zs, ps, Pt)

    def jacobian(ctx: Any) -> NDArray[np.float64]:
        _jac6(*ctx, J_view)
        return J

    return dls_ik_rows(pos, quat, q0, q_rest, pose=pose, jacobian=jacobian, pose_rows=_tcp_chunked,
                       q_min=q_min, q_max=q_max, **options)
